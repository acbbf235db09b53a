/* uart: a USART of the STM32F4 (RM0090 30) at 8N1, interrupt driven, with a receive ring
 * and, for a port that sends, a transmit ring, sent by a DMA stream where the chip has
 * one for it (uart_dma_tx), else by the TXE interrupt. Nothing here waits on the
 * hardware. */
#ifndef UART_H
#define UART_H

#include <stddef.h>
#include <stdint.h>

#define UART_RING 1024u             /* bytes per ring */

typedef struct {
    volatile uint8_t data[UART_RING];
    volatile uint32_t head, tail;   /* head: next write, tail: next read */
} uart_ring_t;

typedef struct {
    uint32_t base, irq;             /* USARTn_BASE and its NVIC line */
    uart_ring_t rx;
    uart_ring_t *tx;                /* NULL: a port that only receives */
    volatile uint32_t overruns;     /* ORE seen: one or more bytes lost each */
    volatile int rx_masked;         /* the receive ring was full: the port's interrupt is off */
    uint32_t dma, dma_stream;       /* the DMA controller and stream sending the ring (dma 0: none) */
    uint32_t dma_cr;                /* the stream's configuration, EN aside */
    volatile uint32_t dma_len;      /* bytes of the ring the running transfer sends (0: idle) */
    volatile uint32_t dma_errors;   /* transfers the controller ended with an error */
} uart_t;

/* 8N1 at baud from the port's bus clock pclk_hz, receive interrupt on, its NVIC line
 * enabled. tx: the port's transmit ring, or NULL. */
void uart_init(uart_t *u, uint32_t base, uint32_t irq, uart_ring_t *tx, uint32_t pclk_hz, uint32_t baud);

/* The transmit ring sent by stream `stream` of the DMA controller at `dma` on request
 * channel `channel` (the controller's clock on), its interrupt line `irq` enabled: one
 * interrupt a transfer instead of one a byte. 1, or 0 when no controller answers there
 * (QEMU's reads 0): the port then sends by its TXE interrupt. */
int uart_dma_tx(uart_t *u, uint32_t dma, uint32_t stream, uint32_t channel, uint32_t irq);

/* The DMA stream's interrupt handler's whole work: the transfer done, the next started. */
void uart_dma_irq(uart_t *u);

/* The port's interrupt handler's whole work: receive, and send from the ring. */
void uart_irq(uart_t *u);

/* Received bytes, at most cap (never blocks). */
size_t uart_read(uart_t *u, uint8_t *buf, size_t cap);

/* Queue n bytes for sending, all of them or none (0 when the ring has no room). */
size_t uart_write(uart_t *u, const uint8_t *buf, size_t n);

/* Nothing received waits in the ring. */
int uart_rx_empty(const uart_t *u);

#endif /* UART_H */
