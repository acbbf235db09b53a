/* hil_usart: the USARTs of the virtual HIL (see hil_cpu.h), after RM0090 30.6 (the
 * registers) and 30.3 (the transmitter and receiver): the transmit data register and
 * the shift register behind it (TXE while the data register is free, TC once both
 * are), the receiver with RXNE and the overrun (ORE: a byte arriving while RXNE is set is
 * lost), their interrupts, a byte every frame time at the rate BRR and the bus clock
 * give. The tests (tests/test_hil_models.py) hold it to the manual through the host's
 * model (host/wmrtrack/hil/stm32f4.py Usart). */
#include "hil_cpu.h"

#include <math.h>

#define CORE_HZ 168e6
#define NEVER UINT64_MAX

#define SR_PE (1u << 0)
#define SR_FE (1u << 1)
#define SR_NF (1u << 2)
#define SR_ORE (1u << 3)
#define SR_RXNE (1u << 5)
#define SR_TC (1u << 6)
#define SR_TXE (1u << 7)
#define SR_LBD (1u << 8)
#define SR_CTS (1u << 9)
#define CR1_RE (1u << 2)
#define CR1_TE (1u << 3)
#define CR1_RXNEIE (1u << 5)
#define CR1_TCIE (1u << 6)
#define CR1_TXEIE (1u << 7)
#define CR1_PCE (1u << 10)
#define CR1_M (1u << 12)
#define CR1_UE (1u << 13)
#define CR1_OVER8 (1u << 15)
#define CR1_WRITABLE 0xBFFFu

static uint32_t merge(uint32_t old, uint32_t value, uint32_t mask, uint32_t writable)
{
    return (old & ~(mask & writable)) | (value & mask & writable);
}

void hil_usart_reset(hil_cpu_t *c, hil_usart_t *u)
{
    u->sr = SR_TXE | SR_TC;
    u->dr_rx = u->brr = u->cr1 = u->cr2 = u->cr3 = u->gtpr = 0u;
    u->tdr = u->shifting = -1;
    u->sr_read_with = 0u;
    u->tx_at = u->rx_at = NEVER;
    u->rx_head = u->rx_tail = 0u;
    hil_native_reschedule(c);
}

double hil_usart_baud(const hil_usart_t *u)
{
    uint32_t over8 = (u->cr1 & CR1_OVER8) ? 1u : 0u;
    /* oversampling by 8: the fraction's bit 3 is not used (30.3.4) */
    uint32_t div = over8 ? ((u->brr & ~0xFu) | ((u->brr & 7u) << 1)) : u->brr;
    if (u->brr == 0u || div == 0u) {
        return 0.0;
    }
    return u->pclk_hz * (over8 ? 2.0 : 1.0) / (double)div;
}

uint64_t hil_usart_byte_cycles(const hil_usart_t *u)
{
    double baud = hil_usart_baud(u), cycles;
    uint32_t bits = 1u + ((u->cr1 & CR1_M) ? 9u : 8u) + ((((u->cr2 >> 12) & 3u) == 2u) ? 2u : 1u);
    if (!(baud > 0.0)) {
        return (uint64_t)1u << 40;            /* no rate: nothing moves */
    }
    cycles = nearbyint((double)bits * CORE_HZ / baud);    /* (to nearest, ties to even) */
    return cycles >= 1.0 ? (uint64_t)cycles : 1u;
}

int hil_usart_legible(const hil_usart_t *u)
{
    double baud = hil_usart_baud(u);
    return baud > 0.0 && fabs(baud - u->line_baud) <= 0.025 * u->line_baud && u->routed;
}

void hil_native_reschedule(hil_cpu_t *c)
{
    uint64_t at = NEVER;
    uint32_t i;
    for (i = 0u; i < c->nusarts; ++i) {
        if (c->usart[i].tx_at < at) {
            at = c->usart[i].tx_at;
        }
        if (c->usart[i].rx_at < at) {
            at = c->usart[i].rx_at;
        }
    }
    c->native_at = at;
}

static void schedule(hil_cpu_t *c, uint64_t *slot, uint64_t at)
{
    *slot = at;
    if (at < c->native_at) {
        c->native_at = at;
    }
}

static void update_irq(hil_cpu_t *c, const hil_usart_t *u)
{
    int line = ((u->sr & SR_TXE) && (u->cr1 & CR1_TXEIE)) || ((u->sr & SR_TC) && (u->cr1 & CR1_TCIE))
               || ((u->sr & (SR_RXNE | SR_ORE)) && (u->cr1 & CR1_RXNEIE));
    hil_nvic_set_level(c, u->irq, line);
}

static void start_shift(hil_cpu_t *c, hil_usart_t *u, uint32_t byte, uint64_t now)
{
    u->shifting = (int32_t)byte;
    schedule(c, &u->tx_at, now + hil_usart_byte_cycles(u));
}

#define CR3_DMAT (1u << 7)

/* A byte for the transmitter: straight into the shift register when it is free (TXE
 * stays set), else into the data register (TXE clears). */
static void load(hil_cpu_t *c, hil_usart_t *u, uint32_t byte)
{
    if (u->shifting < 0) {
        u->sr &= ~SR_TC;
        start_shift(c, u, byte & 0xFFu, c->cycles);
    } else if (u->tdr < 0) {
        u->tdr = (int32_t)(byte & 0xFFu);
        u->sr &= ~SR_TXE;
    }
    /* (a write while TXE is clear overwrites nothing on the chip: the byte is lost) */
}

/* DMA for transmission (30.3.13): while TXE asks and CR3's DMAT is set, the stream
 * serving the request writes the data register. */
static void dma_serve(hil_cpu_t *c, hil_usart_t *u)
{
    uint8_t byte;
    while ((u->cr3 & CR3_DMAT) && (u->sr & SR_TXE) && (u->cr1 & CR1_UE) && (u->cr1 & CR1_TE)
           && hil_dma_tx_byte(c, u, &byte)) {
        load(c, u, byte);
    }
}

void hil_usart_dma_look(hil_cpu_t *c)
{
    uint32_t i;
    for (i = 0u; i < c->nusarts; ++i) {
        dma_serve(c, &c->usart[i]);
        update_irq(c, &c->usart[i]);
    }
}

static void shifted(hil_cpu_t *c, hil_usart_t *u, uint64_t now)
{
    uint32_t byte = (uint32_t)u->shifting;
    u->shifting = -1;
    u->tx_at = NEVER;
    if (hil_usart_legible(u)) {
        /* nearly full: the core stops and the host collects; the shift register and the
         * data register can still send their two bytes without the core */
        if (u->tx_len < HIL_USART_TX_OUT) {
            u->tx_out[u->tx_len++] = (uint8_t)byte;
        } else {
            u->tx_lost += 1u;                 /* (never seen: the host refuses to go on) */
        }
        if (u->tx_len >= HIL_USART_TX_OUT - 2u) {
            c->stop_next = 1u;
        }
    } else {
        u->garbled += 1u;
    }
    if (u->tdr >= 0) {
        uint32_t next = (uint32_t)u->tdr;
        u->tdr = -1;
        u->sr |= SR_TXE;
        start_shift(c, u, next, now);
        dma_serve(c, u);
    } else {
        u->sr |= SR_TC;
    }
    update_irq(c, u);
}

uint32_t hil_usart_rx_waiting(const hil_usart_t *u)
{
    return (u->rx_head - u->rx_tail) % HIL_USART_RX_RING;
}

uint32_t hil_usart_receive(hil_cpu_t *c, hil_usart_t *u, const uint8_t *data, uint32_t n)
{
    uint32_t taken = 0u;
    while (taken < n && hil_usart_rx_waiting(u) < HIL_USART_RX_RING - 1u) {
        u->rx_ring[u->rx_head] = data[taken++];
        u->rx_head = (u->rx_head + 1u) % HIL_USART_RX_RING;
    }
    if (u->rx_at == NEVER && hil_usart_rx_waiting(u) > 0u) {
        schedule(c, &u->rx_at, c->cycles + hil_usart_byte_cycles(u));
    }
    return taken;
}

static void arrive(hil_cpu_t *c, hil_usart_t *u, uint64_t now)
{
    uint32_t byte;
    u->rx_at = NEVER;
    if (hil_usart_rx_waiting(u) == 0u) {
        return;
    }
    byte = u->rx_ring[u->rx_tail];
    u->rx_tail = (u->rx_tail + 1u) % HIL_USART_RX_RING;
    if ((u->cr1 & CR1_UE) && (u->cr1 & CR1_RE) && hil_usart_legible(u)) {
        if (u->sr & SR_RXNE) {
            if (!(u->sr & SR_ORE)) {
                u->overrun_events += 1u;
            }
            u->sr |= SR_ORE;                  /* the shift register's byte is lost */
            u->overruns += 1u;
        } else {
            u->dr_rx = byte;
            u->sr |= SR_RXNE;
        }
        update_irq(c, u);
    }
    if (hil_usart_rx_waiting(u) > 0u) {
        schedule(c, &u->rx_at, now + hil_usart_byte_cycles(u));
    }
}

void hil_native_fire(hil_cpu_t *c)
{
    while (c->native_at <= c->cycles) {
        uint64_t at = c->native_at;
        uint32_t i;
        for (i = 0u; i < c->nusarts; ++i) {
            hil_usart_t *u = &c->usart[i];
            if (u->tx_at == at) {
                shifted(c, u, at);
            }
            if (u->rx_at == at) {
                arrive(c, u, at);
            }
        }
        hil_native_reschedule(c);
    }
}

int hil_sleep(hil_cpu_t *c, uint64_t until)
{
    for (;;) {
        hil_native_fire(c);
        if (hil_nvic_candidate(c) != 0u) {
            return 1;                         /* pending and enabled: WFI wakes, PRIMASK or not */
        }
        if (c->native_at >= until) {
            return 0;
        }
        c->cycles = c->native_at;
    }
}

int hil_usart_read(hil_cpu_t *c, hil_usart_t *u, uint32_t offset, uint32_t *value)
{
    switch (offset) {
    case 0x00u:
        u->sr_read_with = u->sr;
        *value = u->sr;
        return 1;
    case 0x04u:
        *value = u->dr_rx;
        u->sr &= ~SR_RXNE;
        if (u->sr_read_with & SR_ORE) {       /* SR then DR clears ORE (and NF, FE, PE) */
            u->sr &= ~(SR_ORE | SR_NF | SR_FE | SR_PE);
        }
        u->sr_read_with = 0u;
        update_irq(c, u);
        return 1;
    case 0x08u:
        *value = u->brr;
        return 1;
    case 0x0Cu:
        *value = u->cr1;
        return 1;
    case 0x10u:
        *value = u->cr2;
        return 1;
    case 0x14u:
        *value = u->cr3;
        return 1;
    case 0x18u:
        *value = u->gtpr;
        return 1;
    default:
        return 0;
    }
}

int hil_usart_write(hil_cpu_t *c, hil_usart_t *u, uint32_t offset, uint32_t value, uint32_t mask)
{
    switch (offset) {
    case 0x00u:                               /* TC, RXNE, LBD, CTS: rc_w0 */
        u->sr &= value | ~(mask & (SR_TC | SR_RXNE | SR_LBD | SR_CTS));
        update_irq(c, u);
        return 1;
    case 0x04u: {
        uint32_t byte = value & 0x1FFu;
        if (u->sr_read_with & SR_TC) {
            u->sr &= ~SR_TC;                  /* SR read then DR write clears TC */
        }
        u->sr_read_with = 0u;
        if ((u->cr1 & CR1_UE) && (u->cr1 & CR1_TE)) {
            load(c, u, byte);
            dma_serve(c, u);
        }
        update_irq(c, u);
        return 1;
    }
    case 0x0Cu: {
        uint32_t cr1 = merge(u->cr1, value, mask, CR1_WRITABLE);
        if (cr1 & CR1_PCE) {
            return 0;                         /* parity: the host's model refuses it by name */
        }
        u->cr1 = cr1;
        update_irq(c, u);
        return 1;
    }
    default:
        return 0;                             /* BRR, CR2, CR3, GTPR: the host's model */
    }
}
