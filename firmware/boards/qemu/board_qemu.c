/* The QEMU board: board.h for the emulated STM32F405 of QEMU's netduinoplus2 machine
 * (same Cortex-M4F core and USART/TIM2-5 map as the F407), for processor-in-the-loop.
 *
 * QEMU does not model RCC, GPIO, I2C, TIM1, the watchdog or DWT CYCCNT (reads 0,
 * writes ignored), so: no clock set-up (the machine runs at its fixed clock), the PWM
 * compare values are kept in memory, sensors come as SENSOR_FRAMEs over USART1 (frames
 * mode: each frame runs one step), the watchdog is a no-op. USART1 receives into a ring
 * by interrupt and transmits immediately. QEMU's USART holds a received byte in DR until
 * it is read and takes no more from the host meanwhile, so with a full ring the
 * interrupt is masked in the NVIC until the ring has room and the host is
 * back-pressured: nothing is lost (a real UART cannot wait, and the STM32F407 board
 * counts what it loses). (Not by clearing RXNEIE: QEMU 7.2's USART keeps its interrupt
 * line raised until DR is read, so the handler would be re-entered forever.)
 * Time is kept as on the STM32F407 board: SysTick at the 168 MHz core clock, one
 * interrupt per 10 ms period, micros from the tick count and SysTick's current value.
 * Without RCC there is no reset flag to read: the reset cause is "software" after the
 * fault handler's own reset (its record is present), else "power-on" (QEMU's only other
 * start; a monitor `system_reset` reads as power-on too).
 * Step costs come from TIM2 (32-bit, prescaler 0), which QEMU 7.2 clocks at 1 GHz of
 * virtual time; with -icount shift=0 one instruction is 1 ns of virtual time, so one
 * TIM2 count is one instruction (main.c measures a loop of known length at boot and
 * logs it: a 200,000-instruction loop reads 200,000 counts plus the reads themselves). */
#include "board.h"

#include "fault.h"
#include "stm32f407_regs.h"
#include "wmr_msgs.h"

#define CORE_HZ 168000000u                  /* QEMU's stm32f405-soc SYSCLK, SysTick's clock */
#define TICK_HZ 100u                        /* the control period, 10 ms */
#define PWM_ARR 8399u                       /* as the STM32F407 board (compare values kept in memory) */

#define RING 1024u

static volatile uint32_t ticks_pending, micros_base;
static volatile uint32_t pwm_L, pwm_R;     /* volatile: the fault handler writes them */
static volatile uint8_t rx[RING];
static volatile uint32_t rx_head, rx_tail;
static volatile int rx_masked;              /* the ring was full: USART1's interrupt is off */
static volatile int dir_L, dir_R;
static uint8_t reset_cause;

void usart1_irq_handler(void);
void systick_handler(void);

void usart1_irq_handler(void)
{
    while (USART_SR(USART1_BASE) & USART_SR_RXNE) {
        uint32_t next = (rx_head + 1u) % RING;
        if (next == rx_tail) {
            NVIC_ICER(IRQ_USART1 / 32u) = 1u << (IRQ_USART1 % 32u);   /* full: leave the byte in DR */
            rx_masked = 1;
            return;
        }
        rx[rx_head] = (uint8_t)USART_DR(USART1_BASE);
        rx_head = next;
    }
}

void systick_handler(void)
{
    ticks_pending += 1u;
    micros_base += 1000000u / TICK_HZ;
}

void board_init(void)
{
    reset_cause = (uint8_t)(fault_record_present() ? WMR_RESET_CAUSE_SOFTWARE : WMR_RESET_CAUSE_POWER_ON);
    USART_CR1(USART1_BASE) = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
    NVIC_ISER(IRQ_USART1 / 32u) = 1u << (IRQ_USART1 % 32u);
    SYST_RVR = CORE_HZ / TICK_HZ - 1u;
    SYST_CVR = 0u;
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
    TIM_PSC(TIM2_BASE) = 0u;
    TIM_ARR(TIM2_BASE) = 0xFFFFFFFFu;
    TIM_EGR(TIM2_BASE) = TIM_EGR_UG;
    TIM_CR1(TIM2_BASE) = TIM_CR1_CEN;
    ticks_pending = 0u;
    micros_base = 0u;
    pwm_L = pwm_R = 0u;
    dir_L = dir_R = 0;
}

void board_outputs_off(void)
{
    pwm_L = pwm_R = 0u;
    dir_L = dir_R = 0;
}

uint32_t board_period_us(void)
{
    return 1000000u / TICK_HZ;
}

uint32_t board_pwm_arr(void)
{
    return PWM_ARR;
}

uint32_t board_micros(void)
{
    return micros_base + (SYST_RVR - SYST_CVR) / (CORE_HZ / 1000000u);
}

int board_tick_pending(void)
{
    int pending;
    __asm__ volatile("cpsid i" ::: "memory");
    pending = ticks_pending != 0u;
    if (pending) {
        ticks_pending -= 1u;
    }
    __asm__ volatile("cpsie i" ::: "memory");
    return pending;
}

uint32_t board_cycles(void)
{
    /* instructions: TIM2 at 1 GHz of virtual time, 1 ns per instruction at -icount shift=0 */
    return TIM_CNT(TIM2_BASE);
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
    if (rx_masked && n > 0u) {
        rx_masked = 0;
        NVIC_ISER(IRQ_USART1 / 32u) = 1u << (IRQ_USART1 % 32u);    /* room again */
    }
    return n;
}

uint32_t board_link_rx_dropped(void)
{
    return 0u;                  /* back-pressure: the receiver never loses a byte */
}

/* SysTick or a USART1 interrupt wakes the core. With -icount's default sleep=on, QEMU
 * advances virtual time at real-time speed while the guest sleeps (sleep=off would jump
 * it to the next timer), so the link timeout measures the host's real silence; while it
 * runs, virtual time is 1 ns per instruction, slower than real time. */
void board_idle(void)
{
    /* with interrupts masked, a byte or tick that arrived since the caller looked still
     * wakes WFI (it is pending), and is handled once they are unmasked */
    __asm__ volatile("cpsid i" ::: "memory");
    if (rx_head == rx_tail && ticks_pending == 0u) {
        __asm__ volatile("wfi" ::: "memory");
    }
    __asm__ volatile("cpsie i" ::: "memory");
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

/* QEMU 7.2 models no RNG for this SoC: the session is the count of boots kept in no-init
 * RAM (the linker script's boot_count, next to the fault record), different after every
 * reset of one emulator run, and predictable: an emulator is not a robot. */
extern uint32_t boot_count;

uint32_t board_random32(void)
{
    boot_count += 1u;
    return boot_count * 2654435761u;        /* Knuth's multiplicative spread */
}

void board_watchdog_kick(void)
{
}

uint8_t board_reset_cause(void)
{
    return reset_cause;
}
