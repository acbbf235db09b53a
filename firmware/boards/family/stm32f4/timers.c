/* timers: see timers.h. */
#include "timers.h"

#include "gpio.h"
#include "stm32f4_regs.h"

/* At rest a count that moves by more than a wheel could turn by hand in a few
 * microseconds is a timer counting its clock, not in encoder mode. */
#define ENCODER_REST_COUNTS 8u

int pwm_init(uint32_t pin_1, uint32_t pin_2, uint32_t arr)
{
    gpio_mode(pin_1, GPIO_MODE_AF, GPIO_AF_TIM1);
    gpio_mode(pin_2, GPIO_MODE_AF, GPIO_AF_TIM1);
    TIM_PSC(TIM1_BASE) = 0u;
    TIM_ARR(TIM1_BASE) = arr;
    TIM_CCR1(TIM1_BASE) = 0u;
    TIM_CCR2(TIM1_BASE) = 0u;
    TIM_CCMR1(TIM1_BASE) = TIM_CCMR1_OC1M_PWM1 | TIM_CCMR1_OC1PE | TIM_CCMR1_OC2M_PWM1 | TIM_CCMR1_OC2PE;
    TIM_CCER(TIM1_BASE) = TIM_CCER_CC1E | TIM_CCER_CC2E;
    TIM_BDTR(TIM1_BASE) = TIM_BDTR_MOE;
    TIM_CR1(TIM1_BASE) = TIM_CR1_ARPE;
    TIM_EGR(TIM1_BASE) = TIM_EGR_UG;
    TIM_CR1(TIM1_BASE) |= TIM_CR1_CEN;
    return TIM_ARR(TIM1_BASE) == arr;
}

void pwm_set(uint32_t compare_1, uint32_t compare_2)
{
    TIM_CCR1(TIM1_BASE) = compare_1;
    TIM_CCR2(TIM1_BASE) = compare_2;
    TIM_BDTR(TIM1_BASE) |= TIM_BDTR_MOE;
}

/* Plain register writes, no state in RAM: safe from a fault handler. */
void pwm_off(void)
{
    TIM_CCR1(TIM1_BASE) = 0u;
    TIM_CCR2(TIM1_BASE) = 0u;
    TIM_BDTR(TIM1_BASE) &= ~TIM_BDTR_MOE;
}

int encoder_init(uint32_t tim, uint32_t pin_a, uint32_t pin_b)
{
    uint16_t a, b;
    uint32_t n;
    gpio_mode(pin_a, GPIO_MODE_AF, GPIO_AF_TIM3_TIM4);
    gpio_mode(pin_b, GPIO_MODE_AF, GPIO_AF_TIM3_TIM4);
    TIM_ARR(tim) = 0xFFFFu;
    TIM_CCMR1(tim) = TIM_CCMR1_CC1S_TI1 | TIM_CCMR1_CC2S_TI2 | TIM_CCMR1_IC1F_N8 | TIM_CCMR1_IC2F_N8;
    TIM_SMCR(tim) = TIM_SMCR_SMS_ENCODER3;
    TIM_CR1(tim) = TIM_CR1_CEN;
    a = encoder_count(tim);
    for (n = 0; n < 256u; ++n) {
        __asm__ volatile("nop");
    }
    b = encoder_count(tim);
    return (uint16_t)(b - a) <= ENCODER_REST_COUNTS || (uint16_t)(a - b) <= ENCODER_REST_COUNTS;
}

uint16_t encoder_count(uint32_t tim)
{
    return (uint16_t)TIM_CNT(tim);
}

int cycle_counter_init(void)
{
    uint32_t t0, n;
    DEMCR |= DEMCR_TRCENA;
    DWT_CYCCNT = 0u;
    DWT_CTRL |= DWT_CTRL_CYCCNTENA;
    t0 = DWT_CYCCNT;
    for (n = 0; n < 64u; ++n) {
        __asm__ volatile("nop");
    }
    if (DWT_CYCCNT != t0) {
        return 1;
    }
    RCC_APB1ENR |= RCC_APB1ENR_TIM2EN;
    TIM_PSC(TIM2_BASE) = 0u;
    TIM_ARR(TIM2_BASE) = 0xFFFFFFFFu;
    TIM_EGR(TIM2_BASE) = TIM_EGR_UG;
    TIM_CR1(TIM2_BASE) = TIM_CR1_CEN;
    return 0;
}
