/* hil_dma: DMA2 of the virtual HIL (see hil_cpu.h), after RM0090 10.5 (the registers)
 * and 10.3 (the transactions): per stream SxCR, SxNDTR, SxPAR, SxM0AR, SxM1AR and SxFCR,
 * the interrupt flags in LISR/HISR cleared through LIFCR/HIFCR, each stream's interrupt.
 *
 * What a transfer does is modelled for the one request the image uses: stream 7,
 * channel 4 (USART1_TX, Table 43), memory to peripheral, bytes, the memory address
 * incremented, direct mode, normal (not circular) mode. Each time the USART's TXE asks
 * (its CR3 DMAT set), the stream moves the next byte from memory to the data register
 * and NDTR counts down; at half the transfer HTIF, at its end TCIF and EN cleared by
 * the hardware (10.3.10 and 10.5.5). A stream enabled with any other configuration is
 * refused by name when EN is written (the host's model raises it); a byte read from
 * outside the RAMs and the flash is a transfer error (TEIF, EN cleared: 10.3.14).
 * Stated simplification: in direct mode the chip reads the first item into its FIFO as
 * soon as the stream is enabled; here each byte is read from memory when the request
 * takes it (the same unless the image changes the buffer under a running transfer). */
#include "hil_cpu.h"

#include <stddef.h>
#include <string.h>

#define CR_EN (1u << 0)
#define CR_DMEIE (1u << 1)
#define CR_TEIE (1u << 2)
#define CR_HTIE (1u << 3)
#define CR_TCIE (1u << 4)
#define CR_PFCTRL (1u << 5)
#define CR_DIR_SHIFT 6u
#define CR_CIRC (1u << 8)
#define CR_PINC (1u << 9)
#define CR_MINC (1u << 10)
#define CR_PSIZE_SHIFT 11u
#define CR_MSIZE_SHIFT 13u
#define CR_DBM (1u << 18)
#define CR_PBURST_SHIFT 21u
#define CR_MBURST_SHIFT 23u
#define CR_CHSEL_SHIFT 25u
#define CR_WRITABLE 0x0FEFFFFFu     /* bit 20 reserved, 31:28 reserved */
#define FCR_DMDIS (1u << 2)
#define FCR_FEIE (1u << 7)
#define FCR_WRITABLE 0x87u          /* FEIE, DMDIS, FTH; FS is read-only */
#define FCR_RESET 0x21u             /* FTH half, FS "empty" (100) */

/* a stream's five flags in its interrupt status register: FEIF, DMEIF, TEIF, HTIF, TCIF
 * at these bits from the stream's first (bit 1 of the six is reserved) */
#define FEIF 0x01u
#define DMEIF 0x04u
#define TEIF 0x08u
#define HTIF 0x10u
#define TCIF 0x20u
#define FLAGS 0x3Du

#define USART1_DR 0x40011004u
#define USART1_TX_STREAM 7u
#define USART1_TX_CHANNEL 4u

static const uint32_t FLAG_SHIFT[4] = {0u, 6u, 16u, 22u};

static uint32_t merge(uint32_t old, uint32_t value, uint32_t mask, uint32_t writable)
{
    return (old & ~(mask & writable)) | (value & mask & writable);
}

static uint32_t flags_of(const hil_dma_t *d, uint32_t stream)
{
    return (d->isr[stream / 4u] >> FLAG_SHIFT[stream % 4u]) & FLAGS;
}

static void set_flags(hil_dma_t *d, uint32_t stream, uint32_t flags)
{
    d->isr[stream / 4u] |= (flags & FLAGS) << FLAG_SHIFT[stream % 4u];
}

static void update_irq(hil_cpu_t *c, const hil_dma_t *d, uint32_t stream)
{
    const hil_dma_stream_t *s = &d->s[stream];
    uint32_t f = flags_of(d, stream);
    int line = ((f & TCIF) && (s->cr & CR_TCIE)) || ((f & HTIF) && (s->cr & CR_HTIE))
               || ((f & TEIF) && (s->cr & CR_TEIE)) || ((f & DMEIF) && (s->cr & CR_DMEIE))
               || ((f & FEIF) && (s->fcr & FCR_FEIE));
    hil_nvic_set_level(c, d->irq[stream], line);
}

void hil_dma_reset(hil_cpu_t *c, hil_dma_t *d)
{
    /* DMA2's stream interrupts (RM0090 Table 61): 56-60 for streams 0-4, 68-70 for 5-7 */
    static const uint32_t IRQ[8] = {56u, 57u, 58u, 59u, 60u, 68u, 69u, 70u};
    uint32_t i;
    d->isr[0] = d->isr[1] = 0u;
    for (i = 0u; i < HIL_DMA_STREAMS; ++i) {
        memset(&d->s[i], 0, sizeof d->s[i]);
        d->s[i].fcr = FCR_RESET;
        d->irq[i] = IRQ[i];
        if (c != NULL) {
            update_irq(c, d, i);
        }
    }
    d->refused = HIL_DMA_REFUSED_NONE;
}

/* What enabling stream `i` with its configuration would do that is not modelled, or 0. */
static uint32_t unmodelled(const hil_dma_stream_t *s, uint32_t i)
{
    uint32_t cr = s->cr;
    if (i != USART1_TX_STREAM || ((cr >> CR_CHSEL_SHIFT) & 7u) != USART1_TX_CHANNEL || s->par != USART1_DR) {
        return HIL_DMA_REFUSED_REQUEST;
    }
    if (((cr >> CR_DIR_SHIFT) & 3u) != 1u || (cr & (CR_PFCTRL | CR_CIRC | CR_PINC | CR_DBM)) || !(cr & CR_MINC)
        || ((cr >> CR_PSIZE_SHIFT) & 3u) != 0u || ((cr >> CR_MSIZE_SHIFT) & 3u) != 0u
        || ((cr >> CR_PBURST_SHIFT) & 3u) != 0u || ((cr >> CR_MBURST_SHIFT) & 3u) != 0u || (s->fcr & FCR_DMDIS)) {
        return HIL_DMA_REFUSED_MODE;
    }
    return HIL_DMA_REFUSED_NONE;
}

static uint32_t stream_reg(const hil_dma_stream_t *s, uint32_t reg)
{
    switch (reg) {
    case 0x00u: return s->cr;
    case 0x04u: return s->ndtr;
    case 0x08u: return s->par;
    case 0x0Cu: return s->m0ar;
    case 0x10u: return s->m1ar;
    default: return s->fcr;
    }
}

int hil_dma_read(hil_cpu_t *c, hil_dma_t *d, uint32_t offset, uint32_t *value)
{
    (void)c;
    if (offset == 0x00u || offset == 0x04u) {
        *value = d->isr[offset / 4u];
        return 1;
    }
    if (offset == 0x08u || offset == 0x0Cu) {
        *value = 0u;                           /* the clear registers read 0 */
        return 1;
    }
    if (offset >= 0x10u && offset < 0x10u + 0x18u * HIL_DMA_STREAMS) {
        uint32_t i = (offset - 0x10u) / 0x18u;
        *value = stream_reg(&d->s[i], (offset - 0x10u) % 0x18u);
        return 1;
    }
    d->refused = HIL_DMA_REFUSED_REGISTER;
    return 0;
}

int hil_dma_write(hil_cpu_t *c, hil_dma_t *d, uint32_t offset, uint32_t value, uint32_t mask)
{
    uint32_t i, reg;
    hil_dma_stream_t *s;
    if (offset == 0x00u || offset == 0x04u) {
        return 1;                              /* LISR, HISR: read-only */
    }
    if (offset == 0x08u || offset == 0x0Cu) {  /* LIFCR, HIFCR: a 1 clears the flag */
        uint32_t h = offset == 0x0Cu ? 1u : 0u;
        d->isr[h] &= ~(value & mask & 0x0F7D0F7Du);
        for (i = 4u * h; i < 4u * h + 4u; ++i) {
            update_irq(c, d, i);
        }
        return 1;
    }
    if (offset < 0x10u || offset >= 0x10u + 0x18u * HIL_DMA_STREAMS) {
        d->refused = HIL_DMA_REFUSED_REGISTER;
        return 0;
    }
    i = (offset - 0x10u) / 0x18u;
    reg = (offset - 0x10u) % 0x18u;
    s = &d->s[i];
    if (s->cr & CR_EN) {
        /* enabled: the configuration is write-protected (10.5.5); EN itself may be cleared */
        if (reg == 0x00u && (mask & CR_EN) && !(value & CR_EN)) {
            s->cr &= ~CR_EN;                   /* the stream stops after the item in flight (none here) */
        }
        return 1;
    }
    switch (reg) {
    case 0x00u: {
        uint32_t cr = merge(s->cr, value, mask, CR_WRITABLE);
        if (cr & CR_EN) {
            hil_dma_stream_t trial = *s;
            trial.cr = cr;
            if ((d->refused = unmodelled(&trial, i)) != HIL_DMA_REFUSED_NONE) {
                d->refused_stream = i;
                return 0;
            }
            s->moved = 0u;
            s->total = s->ndtr;
        }
        s->cr = cr;
        update_irq(c, d, i);
        return 1;
    }
    case 0x04u: s->ndtr = merge(s->ndtr, value, mask, 0xFFFFu); return 1;
    case 0x08u: s->par = merge(s->par, value, mask, 0xFFFFFFFFu); return 1;
    case 0x0Cu: s->m0ar = merge(s->m0ar, value, mask, 0xFFFFFFFFu); return 1;
    case 0x10u: s->m1ar = merge(s->m1ar, value, mask, 0xFFFFFFFFu); return 1;
    default:
        s->fcr = (s->fcr & ~FCR_WRITABLE) | (merge(s->fcr, value, mask, FCR_WRITABLE) & FCR_WRITABLE);
        update_irq(c, d, i);
        return 1;
    }
}

/* A byte of the flash or the RAMs (the bus a stream reads through), or -1. */
static int memory_byte(const hil_cpu_t *c, uint32_t address)
{
    uint32_t i;
    if (address >= c->code_base && (uint64_t)address - c->code_base < c->code_size) {
        return c->code[address - c->code_base];
    }
    for (i = 0u; i < 2u; ++i) {
        if (c->ram[i] != NULL && address - c->ram_base[i] < c->ram_size[i]) {
            return c->ram[i][address - c->ram_base[i]];
        }
    }
    return -1;
}

int hil_dma_tx_byte(hil_cpu_t *c, const hil_usart_t *u, uint8_t *byte)
{
    hil_dma_t *d = c->dma;
    hil_dma_stream_t *s;
    int b;
    if (d == NULL || !d->clocked || u->base != USART1_DR - 4u) {
        return 0;
    }
    s = &d->s[USART1_TX_STREAM];
    if (!(s->cr & CR_EN) || s->ndtr == 0u) {
        return 0;                              /* (enabled with NDTR 0: no transaction is served) */
    }
    b = memory_byte(c, s->m0ar + s->moved);
    if (b < 0) {
        s->cr &= ~CR_EN;
        set_flags(d, USART1_TX_STREAM, TEIF);
        d->transfer_errors += 1u;
        update_irq(c, d, USART1_TX_STREAM);
        return 0;
    }
    *byte = (uint8_t)b;
    s->moved += 1u;
    s->ndtr -= 1u;
    if (s->ndtr == s->total / 2u) {
        set_flags(d, USART1_TX_STREAM, HTIF);
    }
    if (s->ndtr == 0u) {
        set_flags(d, USART1_TX_STREAM, TCIF);
        s->cr &= ~CR_EN;                       /* normal mode: the stream is done */
    }
    update_irq(c, d, USART1_TX_STREAM);
    return 1;
}
