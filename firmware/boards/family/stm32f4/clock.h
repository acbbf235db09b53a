/* clock: the STM32F4's system clock (RM0090 6, 7.3): 168 MHz from the PLL, fed by the
 * board's crystal (HSE) or, when the crystal does not start, by the 16 MHz HSI; APB1 at
 * a quarter of it, APB2 at half. */
#ifndef CLOCK_H
#define CLOCK_H

#include <stdint.h>

#define CLOCK_NOMINAL_HZ 168000000u

typedef struct {
    uint32_t core_hz;          /* SYSCLK (= HCLK): APB1 is core_hz / 4, APB2 core_hz / 2 */
    uint8_t rcc_missing;       /* no RCC answers (HSIRDY reads 0: QEMU); core_hz nominal */
    uint8_t hse_failed;        /* the crystal did not start: the PLL runs from the HSI */
} clock_state_t;

/* Start the crystal of hse_hz (a whole number of MHz, 2 to 26: the PLL input is 1 MHz),
 * the PLL and the flash wait states, and switch to the PLL. Every wait is bounded: a dead
 * PLL leaves the core on the 16 MHz HSI, which core_hz says. */
clock_state_t clock_init(uint32_t hse_hz);

/* Poll reg until a bit of mask is set, at most bound times: 1 when one was. */
int wait_bounded(volatile uint32_t *reg, uint32_t mask, uint32_t bound);

#endif /* CLOCK_H */
