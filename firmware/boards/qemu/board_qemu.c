/* The QEMU board: board.h for the emulated STM32F405 of QEMU's netduinoplus2 machine
 * (same Cortex-M4F core and USART/TIM2-5 map as the F407), for processor-in-the-loop.
 *
 * QEMU does not model RCC, GPIO, I2C, TIM1, the watchdog or DWT CYCCNT (reads 0,
 * writes ignored), so: no clock set-up (the machine runs at its fixed clock), the PWM
 * compare values are kept in memory, sensors come as SENSOR_FRAMEs over USART1 (frames
 * mode: each frame runs one step), the watchdog is a no-op. USART1 receives into a ring
 * by interrupt (QEMU's RX holds one byte and back-pressures the host, so nothing is
 * lost) and transmits immediately.
 * Time and step costs come from TIM2 (32-bit, prescaler 0), which QEMU clocks at 48 MHz
 * of virtual time; with -icount shift=0 one instruction is 1 ns of virtual time, so one
 * TIM2 count is 1000/48 = 20.83 instructions. */
#include "board.h"

#include "stm32f407_regs.h"

#define TIM2_HZ 48000000u
#define TICK_COUNTS (TIM2_HZ / 100u)        /* 10 ms */

#define RING 1024u

static uint32_t last_tick, pwm_L, pwm_R;
static volatile uint8_t rx[RING];
static volatile uint32_t rx_head, rx_tail;
static int dir_L, dir_R;
__attribute__((section(".noinit"))) static board_fault_record_t fault_record;

void usart1_irq_handler(void);
void systick_handler(void);

void usart1_irq_handler(void)
{
    while (USART_SR(USART1_BASE) & USART_SR_RXNE) {
        uint8_t b = (uint8_t)USART_DR(USART1_BASE);
        uint32_t next = (rx_head + 1u) % RING;
        if (next != rx_tail) {
            rx[rx_head] = b;
            rx_head = next;
        }
    }
}

void systick_handler(void)
{
}

void board_init(void)
{
    USART_CR1(USART1_BASE) = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
    NVIC_ISER(IRQ_USART1 / 32u) = 1u << (IRQ_USART1 % 32u);
    SYST_RVR = 168000000u / 100u - 1u;
    SYST_CVR = 0u;
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
    TIM_PSC(TIM2_BASE) = 0u;
    TIM_ARR(TIM2_BASE) = 0xFFFFFFFFu;
    TIM_EGR(TIM2_BASE) = TIM_EGR_UG;
    TIM_CR1(TIM2_BASE) = TIM_CR1_CEN;
    last_tick = TIM_CNT(TIM2_BASE);
    pwm_L = pwm_R = 0u;
    dir_L = dir_R = 0;
}

uint32_t board_micros(void)
{
    return TIM_CNT(TIM2_BASE) / (TIM2_HZ / 1000000u);
}

int board_tick_pending(void)
{
    uint32_t now = TIM_CNT(TIM2_BASE);
    if (now - last_tick >= TICK_COUNTS) {
        last_tick += TICK_COUNTS;
        return 1;
    }
    return 0;
}

uint32_t board_cycles(void)
{
    /* instructions: 1 ns each at -icount shift=0, TIM2 counts 48 per microsecond */
    return (uint32_t)(((uint64_t)TIM_CNT(TIM2_BASE) * 125u) / 6u);
}

void board_pwm_set(uint32_t compare_L, int dl, uint32_t compare_R, int dr)
{
    pwm_L = compare_L;
    pwm_R = compare_R;
    dir_L = dl;
    dir_R = dr;
}

void board_encoders_read(uint16_t *left, uint16_t *right)
{
    *left = 0u;
    *right = 0u;
}

int board_imu_read(uint8_t *gyro_zout_h, uint8_t *gyro_zout_l)
{
    (void)gyro_zout_h;
    (void)gyro_zout_l;
    return 0;
}

size_t board_uwb_read(uint8_t *buf, size_t cap)
{
    (void)buf;
    (void)cap;
    return 0u;
}

size_t board_link_read(uint8_t *buf, size_t cap)
{
    size_t n = 0u;
    while (n < cap && rx_tail != rx_head) {
        buf[n++] = rx[rx_tail];
        rx_tail = (rx_tail + 1u) % RING;
    }
    return n;
}

/* No WFI here: with -icount an idle guest makes QEMU jump virtual time to the next
 * timer, so emulated time would race ahead of a host that is merely slow and trip the
 * link-loss failsafe; polling keeps emulated time at the pace of executed instructions
 * (0.5 s of emulated time is 5e8 instructions, seconds of real time). */
void board_idle(void)
{
}

size_t board_link_write(const uint8_t *buf, size_t n)
{
    size_t i;
    for (i = 0; i < n; ++i) {
        uint32_t wait;
        for (wait = 0u; wait < 100000u && (USART_SR(USART1_BASE) & USART_SR_TXE) == 0u; ++wait) {
        }
        USART_DR(USART1_BASE) = buf[i];
    }
    return n;
}

void board_watchdog_kick(void)
{
}

uint8_t board_reset_cause(void)
{
    return 0u;
}

int board_fault_record_take(board_fault_record_t *rec)
{
    if (fault_record.magic != BOARD_FAULT_MAGIC) {
        return 0;
    }
    *rec = fault_record;
    fault_record.magic = 0u;
    return 1;
}
