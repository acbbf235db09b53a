/* uart: see uart.h.
 *
 * Receive: with the ring full the byte stays in DR and the port's interrupt is masked in
 * the NVIC until uart_read makes room: a real USART then overruns on the next byte (ORE,
 * counted when the handler runs again: one or more bytes lost), QEMU's waits (it takes
 * no byte while DR holds one), so the emulator loses nothing. Not by clearing RXNEIE:
 * QEMU 7.2 keeps the line raised until DR is read.
 *
 * Transmit: by DMA where the chip has it (RM0090 30.3.13: the stream writes DR each
 * time TXE asks), a transfer of the ring's bytes up to its end at a time, the next one
 * started from the stream's transfer-complete interrupt. Without (QEMU 7.2 models no
 * DMA): on a real USART TXE clears after a byte or two and the TXE interrupt sends the
 * rest from the ring; on QEMU, whose DR write sends at once and keeps TXE set, the
 * sending loop sends all of it (QEMU 7.2 raises no TXE interrupt). */
#include "uart.h"

#include "stm32f4_regs.h"

static int ring_put(uart_ring_t *r, uint8_t b)
{
    uint32_t next = (r->head + 1u) % UART_RING;
    if (next == r->tail) {
        return 0;
    }
    r->data[r->head] = b;
    r->head = next;
    return 1;
}

static uint32_t ring_free(const uart_ring_t *r)
{
    return (r->tail + UART_RING - r->head - 1u) % UART_RING;
}

static int ring_empty(const uart_ring_t *r)
{
    return r->tail == r->head;
}

static void nvic_enable(uint32_t irq)
{
    NVIC_ISER(irq / 32u) = 1u << (irq % 32u);
}

/* BRR = pclk / baud rounded (oversampling by 16, mantissa and 4-bit fraction together):
 * 84 MHz / 460800 -> 182 (461538 baud, +0.16 %). */
void uart_init(uart_t *u, uint32_t base, uint32_t irq, uart_ring_t *tx, uint32_t pclk_hz, uint32_t baud)
{
    u->base = base;
    u->irq = irq;
    u->tx = tx;
    USART_BRR(base) = (pclk_hz + baud / 2u) / baud;
    USART_CR1(base) = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
    nvic_enable(irq);
}

static void rx_take(uart_t *u)
{
    for (;;) {
        uint32_t sr = USART_SR(u->base);
        if ((sr & (USART_SR_RXNE | USART_SR_ORE)) == 0u) {
            return;
        }
        if (ring_free(&u->rx) == 0u) {
            NVIC_ICER(u->irq / 32u) = 1u << (u->irq % 32u);
            u->rx_masked = 1;
            return;
        }
        if (sr & USART_SR_ORE) {
            u->overruns += 1u;             /* reading SR then DR clears it */
        }
        (void)ring_put(&u->rx, (uint8_t)USART_DR(u->base));
    }
}

/* One byte from the ring if the data register takes it now (TXE); 0 when it does not or
 * nothing waits. Called from the handler, or with interrupts masked. */
static int tx_one(uart_t *u)
{
    uart_ring_t *r = u->tx;
    if (ring_empty(r) || (USART_SR(u->base) & USART_SR_TXE) == 0u) {
        return 0;
    }
    USART_DR(u->base) = r->data[r->tail];
    r->tail = (r->tail + 1u) % UART_RING;
    return 1;
}

/* The TXE interrupt on exactly while bytes wait (same calling rule). */
static void tx_arm(uart_t *u)
{
    if (!ring_empty(u->tx)) {
        USART_CR1(u->base) |= USART_CR1_TXEIE;
    } else {
        USART_CR1(u->base) &= ~USART_CR1_TXEIE;
    }
}

/* A stream's five flags (FEIF, DMEIF, TEIF, HTIF, TCIF) in LISR/HISR: at these bits
 * from its first, streams 0-3 in LISR and 4-7 in HISR (RM0090 10.5.1) */
static const uint8_t dma_flag_shift[4] = {0u, 6u, 16u, 22u};
#define DMA_FLAGS 0x3Du
#define DMA_TEIF 0x08u

int uart_dma_tx(uart_t *u, uint32_t dma, uint32_t stream, uint32_t channel, uint32_t irq)
{
    uint32_t dr = u->base + USART_DR_OFFSET;
    DMA_SCR(dma, stream) = 0u;
    DMA_SPAR(dma, stream) = dr;
    if (u->tx == (uart_ring_t *)0 || DMA_SPAR(dma, stream) != dr) {
        return 0;                            /* nothing there keeps what it is given */
    }
    u->dma = dma;
    u->dma_stream = stream;
    u->dma_cr = DMA_SCR_CHSEL(channel) | DMA_SCR_MINC | DMA_SCR_DIR_M2P | DMA_SCR_TCIE | DMA_SCR_TEIE;
    u->dma_len = 0u;
    USART_CR3(u->base) |= USART_CR3_DMAT;
    nvic_enable(irq);
    return 1;
}

/* The ring's bytes from its tail up to its head or its end, to the stream, when it is
 * idle. Called from the stream's handler, or with interrupts masked. */
static void dma_start(uart_t *u)
{
    uart_ring_t *r = u->tx;
    uint32_t tail = r->tail, head = r->head;
    uint32_t n = head >= tail ? head - tail : UART_RING - tail;
    uint32_t s = u->dma_stream;
    if (u->dma_len != 0u || n == 0u) {
        return;
    }
    DMA_IFCR(u->dma, s) = (uint32_t)DMA_FLAGS << dma_flag_shift[s % 4u];
    DMA_SM0AR(u->dma, s) = (uint32_t)(uintptr_t)&r->data[tail];
    DMA_SNDTR(u->dma, s) = n;
    u->dma_len = n;
    DMA_SCR(u->dma, s) = u->dma_cr | DMA_SCR_EN;
}

void uart_dma_irq(uart_t *u)
{
    uint32_t s = u->dma_stream;
    uint32_t flags = (DMA_ISR(u->dma, s) >> dma_flag_shift[s % 4u]) & DMA_FLAGS;
    DMA_IFCR(u->dma, s) = flags << dma_flag_shift[s % 4u];
    if (flags & DMA_TEIF) {
        u->dma_errors += 1u;                 /* its bytes are given up, as a line's lost bytes */
    }
    u->tx->tail = (u->tx->tail + u->dma_len) % UART_RING;
    u->dma_len = 0u;
    dma_start(u);
}

void uart_irq(uart_t *u)
{
    rx_take(u);
    if (u->tx != NULL && (USART_CR1(u->base) & USART_CR1_TXEIE)) {
        while (tx_one(u)) {
        }
        tx_arm(u);
    }
}

size_t uart_read(uart_t *u, uint8_t *buf, size_t cap)
{
    size_t n = 0;
    uart_ring_t *r = &u->rx;
    while (n < cap && !ring_empty(r)) {
        buf[n++] = r->data[r->tail];
        r->tail = (r->tail + 1u) % UART_RING;
    }
    if (u->rx_masked && n > 0u) {
        u->rx_masked = 0;
        nvic_enable(u->irq);                /* room again */
    }
    return n;
}

size_t uart_write(uart_t *u, const uint8_t *buf, size_t n)
{
    size_t i = 0u;
    if (u->tx == NULL || n > ring_free(u->tx)) {
        return 0u;
    }
    if (u->dma != 0u) {
        for (; i < n; ++i) {
            (void)ring_put(u->tx, buf[i]);
        }
        __asm__ volatile("cpsid i" ::: "memory");
        dma_start(u);
        __asm__ volatile("cpsie i" ::: "memory");
        return n;
    }
    /* Nothing queued and the TXE interrupt off: the handler sends nothing, the data
     * register is this loop's alone and takes the bytes directly while TXE is set, with
     * no interrupt masked (on QEMU all of them; on the chip the first one or two, the
     * TXE interrupt sends the rest from the ring). */
    if (ring_empty(u->tx) && (USART_CR1(u->base) & USART_CR1_TXEIE) == 0u) {
        while (i < n && (USART_SR(u->base) & USART_SR_TXE) != 0u) {
            USART_DR(u->base) = buf[i++];
        }
        if (i == n) {
            return n;
        }
    }
    for (; i < n; ++i) {
        (void)ring_put(u->tx, buf[i]);
    }
    /* a byte at a time with interrupts masked, so that receiving goes on between bytes
     * (QEMU delivers the next received byte only once DR was read) */
    for (;;) {
        int sent;
        __asm__ volatile("cpsid i" ::: "memory");
        sent = tx_one(u);
        if (!sent) {
            tx_arm(u);
        }
        __asm__ volatile("cpsie i" ::: "memory");
        if (!sent) {
            break;
        }
    }
    return n;
}

int uart_rx_empty(const uart_t *u)
{
    return ring_empty(&u->rx);
}
