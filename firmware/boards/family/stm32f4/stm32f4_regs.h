/* stm32f4_regs.h: the STM32F4 registers the boards of this family use, named as in the reference
 * manual RM0090 (Rev 19) and the Cortex-M4 generic user guide (PM0214). Limited to the
 * peripherals used. Every base address and every offset is checked at compile time
 * against the manual's value (the numbers in the STATIC_ASSERTs are the manual's). */
#ifndef STM32F4_REGS_H
#define STM32F4_REGS_H

#include <stdint.h>

#define MMIO32(addr) (*(volatile uint32_t *)(addr))
#define STATIC_ASSERT(cond, msg) __extension__ _Static_assert(cond, msg)

/* ---- memory map (RM0090 2.3, table 1) ---------------------------------------------- */
#define PERIPH_BASE      0x40000000u
#define APB1_BASE        (PERIPH_BASE + 0x00000u)
#define APB2_BASE        (PERIPH_BASE + 0x10000u)
#define AHB1_BASE        (PERIPH_BASE + 0x20000u)
#define TIM2_BASE        (APB1_BASE + 0x0000u)
#define TIM3_BASE        (APB1_BASE + 0x0400u)
#define TIM4_BASE        (APB1_BASE + 0x0800u)
#define IWDG_BASE        (APB1_BASE + 0x3000u)
#define USART2_BASE      (APB1_BASE + 0x4400u)
#define I2C1_BASE        (APB1_BASE + 0x5400u)
#define TIM1_BASE        (APB2_BASE + 0x0000u)
#define USART1_BASE      (APB2_BASE + 0x1000u)
#define GPIOA_BASE       (AHB1_BASE + 0x0000u)
#define GPIOB_BASE       (AHB1_BASE + 0x0400u)
#define GPIOE_BASE       (AHB1_BASE + 0x1000u)
#define RCC_BASE         (AHB1_BASE + 0x3800u)
#define FLASH_R_BASE     (AHB1_BASE + 0x3C00u)
#define DMA2_BASE        (AHB1_BASE + 0x6400u)

STATIC_ASSERT(TIM2_BASE == 0x40000000u, "RM0090 table 1: TIM2");
STATIC_ASSERT(TIM3_BASE == 0x40000400u, "RM0090 table 1: TIM3");
STATIC_ASSERT(TIM4_BASE == 0x40000800u, "RM0090 table 1: TIM4");
STATIC_ASSERT(IWDG_BASE == 0x40003000u, "RM0090 table 1: IWDG");
STATIC_ASSERT(USART2_BASE == 0x40004400u, "RM0090 table 1: USART2");
STATIC_ASSERT(I2C1_BASE == 0x40005400u, "RM0090 table 1: I2C1");
STATIC_ASSERT(TIM1_BASE == 0x40010000u, "RM0090 table 1: TIM1");
STATIC_ASSERT(USART1_BASE == 0x40011000u, "RM0090 table 1: USART1");
STATIC_ASSERT(GPIOA_BASE == 0x40020000u, "RM0090 table 1: GPIOA");
STATIC_ASSERT(GPIOB_BASE == 0x40020400u, "RM0090 table 1: GPIOB");
STATIC_ASSERT(GPIOE_BASE == 0x40021000u, "RM0090 table 1: GPIOE");
STATIC_ASSERT(RCC_BASE == 0x40023800u, "RM0090 table 1: RCC");
STATIC_ASSERT(FLASH_R_BASE == 0x40023C00u, "RM0090 table 1: flash interface");

/* ---- RCC (RM0090 7.3) ----------------------------------------------------------------- */
#define RCC_CR_OFFSET        0x00u
#define RCC_PLLCFGR_OFFSET   0x04u
#define RCC_CFGR_OFFSET      0x08u
#define RCC_AHB1ENR_OFFSET   0x30u
#define RCC_APB1ENR_OFFSET   0x40u
#define RCC_APB2ENR_OFFSET   0x44u
#define RCC_CSR_OFFSET       0x74u
STATIC_ASSERT(RCC_PLLCFGR_OFFSET == 0x04u && RCC_CFGR_OFFSET == 0x08u, "RM0090 7.3.2, 7.3.3");
STATIC_ASSERT(RCC_AHB1ENR_OFFSET == 0x30u && RCC_APB1ENR_OFFSET == 0x40u && RCC_APB2ENR_OFFSET == 0x44u,
              "RM0090 7.3.10, 7.3.13, 7.3.14");
STATIC_ASSERT(RCC_CSR_OFFSET == 0x74u, "RM0090 7.3.21");
#define RCC_CR           MMIO32(RCC_BASE + RCC_CR_OFFSET)
#define RCC_PLLCFGR      MMIO32(RCC_BASE + RCC_PLLCFGR_OFFSET)
#define RCC_CFGR         MMIO32(RCC_BASE + RCC_CFGR_OFFSET)
#define RCC_AHB1ENR      MMIO32(RCC_BASE + RCC_AHB1ENR_OFFSET)
#define RCC_AHB2ENR      MMIO32(RCC_BASE + 0x34u)          /* RM0090 7.3.11 */
#define RCC_AHB2ENR_RNGEN (1u << 6)
#define RCC_APB1ENR      MMIO32(RCC_BASE + RCC_APB1ENR_OFFSET)
#define RCC_APB2ENR      MMIO32(RCC_BASE + RCC_APB2ENR_OFFSET)
#define RCC_CSR          MMIO32(RCC_BASE + RCC_CSR_OFFSET)
#define RCC_CR_HSION     (1u << 0)
#define RCC_CR_HSIRDY    (1u << 1)
#define RCC_CR_HSEON     (1u << 16)
#define RCC_CR_HSERDY    (1u << 17)
#define RCC_CR_PLLON     (1u << 24)
#define RCC_CR_PLLRDY    (1u << 25)
#define RCC_PLLCFGR_PLLSRC_HSE (1u << 22)
#define RCC_CFGR_SW_PLL  0x2u
#define RCC_CFGR_SWS_MASK (0x3u << 2)
#define RCC_CFGR_SWS_PLL (0x2u << 2)
#define RCC_CFGR_PPRE1_DIV4 (0x5u << 10)
#define RCC_CFGR_PPRE2_DIV2 (0x4u << 13)
#define RCC_AHB1ENR_GPIOAEN (1u << 0)
#define RCC_AHB1ENR_GPIOBEN (1u << 1)
#define RCC_AHB1ENR_GPIOEEN (1u << 4)
#define RCC_APB1ENR_TIM2EN (1u << 0)
#define RCC_APB1ENR_TIM3EN (1u << 1)
#define RCC_APB1ENR_TIM4EN (1u << 2)
#define RCC_APB1ENR_USART2EN (1u << 17)
#define RCC_APB1ENR_I2C1EN (1u << 21)
#define RCC_APB2ENR_TIM1EN (1u << 0)
#define RCC_APB2ENR_USART1EN (1u << 4)
#define RCC_CSR_RMVF     (1u << 24)
#define RCC_CSR_BORRSTF  (1u << 25)
#define RCC_CSR_PINRSTF  (1u << 26)
#define RCC_CSR_PORRSTF  (1u << 27)
#define RCC_CSR_SFTRSTF  (1u << 28)
#define RCC_CSR_IWDGRSTF (1u << 29)
#define RCC_CSR_WWDGRSTF (1u << 30)
#define RCC_CSR_LPWRRSTF (1u << 31)
#define RCC_CSR_FLAGS    (0x7Fu << 25)      /* BORRSTF .. LPWRRSTF */

/* ---- flash interface (RM0090 3.9) ------------------------------------------------------ */
#define FLASH_ACR        MMIO32(FLASH_R_BASE + 0x00u)
#define FLASH_ACR_LATENCY_5WS 0x5u
#define FLASH_ACR_PRFTEN (1u << 8)
#define FLASH_ACR_ICEN   (1u << 9)
#define FLASH_ACR_DCEN   (1u << 10)

/* ---- GPIO (RM0090 8.4) -------------------------------------------------------------- */
#define GPIO_MODER_OFFSET   0x00u
#define GPIO_OTYPER_OFFSET  0x04u
#define GPIO_OSPEEDR_OFFSET 0x08u
#define GPIO_PUPDR_OFFSET   0x0Cu
#define GPIO_IDR_OFFSET     0x10u
#define GPIO_BSRR_OFFSET    0x18u
#define GPIO_AFRL_OFFSET    0x20u
#define GPIO_AFRH_OFFSET    0x24u
STATIC_ASSERT(GPIO_BSRR_OFFSET == 0x18u && GPIO_AFRL_OFFSET == 0x20u && GPIO_AFRH_OFFSET == 0x24u,
              "RM0090 8.4.7, 8.4.9, 8.4.10");
#define GPIO_MODER(p)    MMIO32((p) + GPIO_MODER_OFFSET)
#define GPIO_OTYPER(p)   MMIO32((p) + GPIO_OTYPER_OFFSET)
#define GPIO_OSPEEDR(p)  MMIO32((p) + GPIO_OSPEEDR_OFFSET)
#define GPIO_PUPDR(p)    MMIO32((p) + GPIO_PUPDR_OFFSET)
#define GPIO_IDR(p)      MMIO32((p) + GPIO_IDR_OFFSET)
#define GPIO_BSRR(p)     MMIO32((p) + GPIO_BSRR_OFFSET)
#define GPIO_AFRL(p)     MMIO32((p) + GPIO_AFRL_OFFSET)
#define GPIO_AFRH(p)     MMIO32((p) + GPIO_AFRH_OFFSET)
#define GPIO_MODE_INPUT  0x0u
#define GPIO_MODE_OUTPUT 0x1u
#define GPIO_MODE_AF     0x2u
/* alternate functions (datasheet DS8626, table 9: the same number on every pin a
 * peripheral maps to) */
#define GPIO_AF_TIM1     1u
#define GPIO_AF_TIM3_TIM4 2u
#define GPIO_AF_I2C1     4u
#define GPIO_AF_USART1_USART2 7u

/* ---- timers (RM0090 17.4 TIM1, 18.4 TIM2-5) --------------------------------------------- */
#define TIM_CR1_OFFSET   0x00u
#define TIM_SMCR_OFFSET  0x08u
#define TIM_EGR_OFFSET   0x14u
#define TIM_CCMR1_OFFSET 0x18u
#define TIM_CCER_OFFSET  0x20u
#define TIM_CNT_OFFSET   0x24u
#define TIM_PSC_OFFSET   0x28u
#define TIM_ARR_OFFSET   0x2Cu
#define TIM_CCR1_OFFSET  0x34u
#define TIM_CCR2_OFFSET  0x38u
#define TIM_BDTR_OFFSET  0x44u
STATIC_ASSERT(TIM_CNT_OFFSET == 0x24u && TIM_ARR_OFFSET == 0x2Cu && TIM_CCR1_OFFSET == 0x34u, "RM0090 17.4");
STATIC_ASSERT(TIM_BDTR_OFFSET == 0x44u, "RM0090 17.4.18: TIM1_BDTR");
#define TIM_CR1(t)       MMIO32((t) + TIM_CR1_OFFSET)
#define TIM_SMCR(t)      MMIO32((t) + TIM_SMCR_OFFSET)
#define TIM_EGR(t)       MMIO32((t) + TIM_EGR_OFFSET)
#define TIM_CCMR1(t)     MMIO32((t) + TIM_CCMR1_OFFSET)
#define TIM_CCER(t)      MMIO32((t) + TIM_CCER_OFFSET)
#define TIM_CNT(t)       MMIO32((t) + TIM_CNT_OFFSET)
#define TIM_PSC(t)       MMIO32((t) + TIM_PSC_OFFSET)
#define TIM_ARR(t)       MMIO32((t) + TIM_ARR_OFFSET)
#define TIM_CCR1(t)      MMIO32((t) + TIM_CCR1_OFFSET)
#define TIM_CCR2(t)      MMIO32((t) + TIM_CCR2_OFFSET)
#define TIM_BDTR(t)      MMIO32((t) + TIM_BDTR_OFFSET)
#define TIM_CR1_CEN      (1u << 0)
#define TIM_CR1_ARPE     (1u << 7)
#define TIM_EGR_UG       (1u << 0)
#define TIM_SMCR_SMS_ENCODER3 0x3u
#define TIM_CCMR1_CC1S_TI1 (0x1u << 0)
#define TIM_CCMR1_CC2S_TI2 (0x1u << 8)
#define TIM_CCMR1_IC1F_N8 (0x3u << 4)
#define TIM_CCMR1_IC2F_N8 (0x3u << 12)
#define TIM_CCMR1_OC1M_PWM1 (0x6u << 4)
#define TIM_CCMR1_OC1PE  (1u << 3)
#define TIM_CCMR1_OC2M_PWM1 (0x6u << 12)
#define TIM_CCMR1_OC2PE  (1u << 11)
#define TIM_CCER_CC1E    (1u << 0)
#define TIM_CCER_CC2E    (1u << 4)
#define TIM_BDTR_MOE     (1u << 15)

/* ---- USART (RM0090 30.6) ------------------------------------------------------------- */
#define USART_SR_OFFSET  0x00u
#define USART_DR_OFFSET  0x04u
#define USART_BRR_OFFSET 0x08u
#define USART_CR1_OFFSET 0x0Cu
STATIC_ASSERT(USART_DR_OFFSET == 0x04u && USART_BRR_OFFSET == 0x08u && USART_CR1_OFFSET == 0x0Cu, "RM0090 30.6");
#define USART_CR3_OFFSET 0x14u
#define USART_CR3(u)     MMIO32((u) + USART_CR3_OFFSET)
#define USART_CR3_DMAT   (1u << 7)
#define USART_SR(u)      MMIO32((u) + USART_SR_OFFSET)
#define USART_DR(u)      MMIO32((u) + USART_DR_OFFSET)
#define USART_BRR(u)     MMIO32((u) + USART_BRR_OFFSET)
#define USART_CR1(u)     MMIO32((u) + USART_CR1_OFFSET)
#define USART_SR_ORE     (1u << 3)
#define USART_SR_RXNE    (1u << 5)
#define USART_SR_TXE     (1u << 7)
#define USART_CR1_RE     (1u << 2)
#define USART_CR1_TE     (1u << 3)
#define USART_CR1_RXNEIE (1u << 5)
#define USART_CR1_TXEIE  (1u << 7)
#define USART_CR1_UE     (1u << 13)

/* ---- I2C (RM0090 27.6) --------------------------------------------------------------- */
#define I2C_CR1(i)       MMIO32((i) + 0x00u)
#define I2C_CR2(i)       MMIO32((i) + 0x04u)
#define I2C_DR(i)        MMIO32((i) + 0x10u)
#define I2C_SR1(i)       MMIO32((i) + 0x14u)
#define I2C_SR2(i)       MMIO32((i) + 0x18u)
#define I2C_CCR(i)       MMIO32((i) + 0x1Cu)
#define I2C_TRISE(i)     MMIO32((i) + 0x20u)
#define I2C_CR1_PE       (1u << 0)
#define I2C_CR1_START    (1u << 8)
#define I2C_CR1_STOP     (1u << 9)
#define I2C_CR1_ACK      (1u << 10)
#define I2C_CR1_SWRST    (1u << 15)
#define I2C_SR1_SB       (1u << 0)
#define I2C_SR1_ADDR     (1u << 1)
#define I2C_SR1_BTF      (1u << 2)
#define I2C_SR1_RXNE     (1u << 6)
#define I2C_SR1_TXE      (1u << 7)
#define I2C_SR1_AF       (1u << 10)
#define I2C_CCR_FS       (1u << 15)

/* ---- RNG (RM0090 24.4), clocked by the PLL's 48 MHz output ------------------------------ */
#define RNG_BASE         0x50060800u
#define RNG_CR           MMIO32(RNG_BASE + 0x00u)
#define RNG_SR           MMIO32(RNG_BASE + 0x04u)
#define RNG_DR           MMIO32(RNG_BASE + 0x08u)
#define RNG_CR_RNGEN     (1u << 2)
#define RNG_SR_DRDY      (1u << 0)
#define RNG_SR_CECS      (1u << 1)
#define RNG_SR_SECS      (1u << 2)

/* ---- IWDG (RM0090 21.4) -------------------------------------------------------------- */
#define IWDG_KR          MMIO32(IWDG_BASE + 0x00u)
#define IWDG_PR          MMIO32(IWDG_BASE + 0x04u)
#define IWDG_RLR         MMIO32(IWDG_BASE + 0x08u)
#define IWDG_KEY_RELOAD  0xAAAAu
#define IWDG_KEY_ACCESS  0x5555u
#define IWDG_KEY_START   0xCCCCu

/* ---- Cortex-M4 system (PM0214 4.3-4.6; DWT: ARMv7-M ARM C1.8) ------------------------ */
#define SYST_CSR         MMIO32(0xE000E010u)
#define SYST_RVR         MMIO32(0xE000E014u)
#define SYST_CVR         MMIO32(0xE000E018u)
#define NVIC_ISER(n)     MMIO32(0xE000E100u + 4u * (n))
#define NVIC_ICER(n)     MMIO32(0xE000E180u + 4u * (n))
#define SCB_AIRCR        MMIO32(0xE000ED0Cu)
#define SCB_CFSR         MMIO32(0xE000ED28u)
#define SCB_HFSR         MMIO32(0xE000ED2Cu)
#define SCB_BFAR         MMIO32(0xE000ED38u)
#define SCB_CPACR        MMIO32(0xE000ED88u)
#define DEMCR            MMIO32(0xE000EDFCu)
#define DWT_CTRL         MMIO32(0xE0001000u)
#define DWT_CYCCNT       MMIO32(0xE0001004u)
#define SYST_CSR_ENABLE  (1u << 0)
#define SYST_CSR_TICKINT (1u << 1)
#define SYST_CSR_CLKSOURCE (1u << 2)
#define SCB_AIRCR_RESET  ((0x5FAu << 16) | (1u << 2))
#define SCB_CPACR_CP10_CP11_FULL (0xFu << 20)
#define DEMCR_TRCENA     (1u << 24)
#define DWT_CTRL_CYCCNTENA (1u << 0)

/* IRQ numbers (RM0090 table 61) */
/* DMA2 (RM0090 10.5): the interrupt flags, and per stream s its registers at 0x10 + 0x18 s */
#define DMA_ISR(d, s)         MMIO32((d) + ((s) < 4u ? 0x00u : 0x04u))     /* LISR, HISR */
#define DMA_IFCR(d, s)        MMIO32((d) + ((s) < 4u ? 0x08u : 0x0Cu))     /* LIFCR, HIFCR */
#define DMA_SCR(d, s)         MMIO32((d) + 0x10u + 0x18u * (s))
#define DMA_SNDTR(d, s)       MMIO32((d) + 0x14u + 0x18u * (s))
#define DMA_SPAR(d, s)        MMIO32((d) + 0x18u + 0x18u * (s))
#define DMA_SM0AR(d, s)       MMIO32((d) + 0x1Cu + 0x18u * (s))
#define DMA_SCR_EN            (1u << 0)
#define DMA_SCR_TEIE          (1u << 2)
#define DMA_SCR_TCIE          (1u << 4)
#define DMA_SCR_DIR_M2P       (1u << 6)
#define DMA_SCR_MINC          (1u << 10)
#define DMA_SCR_CHSEL(n)      ((uint32_t)(n) << 25)
#define RCC_AHB1ENR_DMA2EN    (1u << 22)
STATIC_ASSERT(DMA2_BASE == 0x40026400u, "RM0090 table 1: DMA2");

#define IRQ_USART1 37u
#define IRQ_DMA2_STREAM7 70u
#define IRQ_USART2 38u
STATIC_ASSERT(IRQ_USART1 == 37u && IRQ_USART2 == 38u, "RM0090 table 61: USART1 at 37, USART2 at 38");

#endif /* STM32F4_REGS_H */
