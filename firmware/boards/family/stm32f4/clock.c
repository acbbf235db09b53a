/* clock: see clock.h. */
#include "clock.h"

#include "stm32f4_regs.h"

#define CLOCK_TIMEOUT 100000u       /* polls before a ready bit is given up on */
#define HSI_HZ 16000000u

int wait_bounded(volatile uint32_t *reg, uint32_t mask, uint32_t bound)
{
    uint32_t n;
    for (n = 0; n < bound; ++n) {
        if ((*reg & mask) != 0u) {
            return 1;
        }
    }
    return 0;
}

clock_state_t clock_init(uint32_t hse_hz)
{
    clock_state_t c = {CLOCK_NOMINAL_HZ, 0u, 0u};
    uint32_t m = hse_hz / 1000000u, n;
    if ((RCC_CR & RCC_CR_HSIRDY) == 0u) {
        /* the HSI runs out of every reset: an RCC that does not say so is not there */
        c.rcc_missing = 1u;
        return c;
    }
    RCC_CR |= RCC_CR_HSEON;
    if (!wait_bounded(&RCC_CR, RCC_CR_HSERDY, CLOCK_TIMEOUT)) {
        c.hse_failed = 1u;           /* no crystal: run from the 16 MHz HSI */
        RCC_CR &= ~RCC_CR_HSEON;
        RCC_CR |= RCC_CR_HSION;
        (void)wait_bounded(&RCC_CR, RCC_CR_HSIRDY, CLOCK_TIMEOUT);
        m = HSI_HZ / 1000000u;
    }
    FLASH_ACR = FLASH_ACR_LATENCY_5WS | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    RCC_CFGR |= RCC_CFGR_PPRE1_DIV4 | RCC_CFGR_PPRE2_DIV2;       /* APB1 42 MHz, APB2 84 MHz */
    /* VCO = 1 MHz x 336, SYSCLK = VCO / 2 = 168 MHz, USB and RNG = VCO / 7 = 48 MHz */
    RCC_PLLCFGR = m | (336u << 6) | (0u << 16) | (7u << 24) | (c.hse_failed ? 0u : RCC_PLLCFGR_PLLSRC_HSE);
    RCC_CR |= RCC_CR_PLLON;
    if (!wait_bounded(&RCC_CR, RCC_CR_PLLRDY, CLOCK_TIMEOUT)) {
        /* PLL dead: the system clock was never switched, it is still the 16 MHz HSI
         * (it was taken for the crystal's here once: every baud rate and the tick off by
         * two, found on the virtual HIL) */
        c.core_hz = HSI_HZ;
        return c;
    }
    RCC_CFGR = (RCC_CFGR & ~0x3u) | RCC_CFGR_SW_PLL;
    for (n = 0; n < CLOCK_TIMEOUT && (RCC_CFGR & RCC_CFGR_SWS_MASK) != RCC_CFGR_SWS_PLL; ++n) {
    }
    return c;
}
