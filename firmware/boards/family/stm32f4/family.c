/* family: board.h for an STM32F4 board, from the family's drivers and the board's pin
 * table (board_pins.h).
 *
 * What every board of the family shares: the motors on TIM1 CH1/CH2 (PWM) and two GPIO
 * direction pins; the encoders on TIM3 (left) and TIM4 (right); the MPU-9150 on I2C1;
 * the host link on USART1 and the UWB module on USART2, 8N1; 168 MHz from the board's
 * crystal (the 16 MHz HSI when it does not start: reset cause bit 7); the control tick
 * from SysTick at 100 Hz; the independent watchdog at 100 ms. Every wait on the
 * hardware is bounded.
 *
 * The same image runs on QEMU's netduinoplus2 (an STM32F405: the same core, SRAM,
 * USARTs and TIM2-5), which models no RCC, GPIO, I2C, TIM1, DWT, RNG or watchdog: their
 * registers read 0 and ignore writes. The board tests at boot what it relies on and
 * reports what does not answer (board_missing, HELLO): RCC (HSIRDY, set on any real
 * chip out of reset, reads 0: the nominal 168 MHz is assumed, which is QEMU's clock),
 * the DWT cycle counter (not counting: TIM2 free-running counts instead, one count per
 * instruction on QEMU with -icount shift=0), TIM1 (its auto-reload does not read back),
 * the encoder timers (they count with no input: QEMU's TIM3/TIM4 count the clock), the
 * MPU-9150 (no WHO_AM_I), the RNG (no word). A start with the board's sensors is refused
 * while the IMU, encoders or PWM are missing; frames mode (PIL) needs none of them. */
#include "board.h"
#include "board_pins.h"

#include "clock.h"
#include "fault.h"
#include "gpio.h"
#include "i2c.h"
#include "mpu9150.h"
#include "reset_cause.h"
#include "stm32f4_regs.h"
#include "timers.h"
#include "uart.h"
#include "wmr_msgs.h"

STATIC_ASSERT(BOARD_HSE_HZ % 1000000u == 0u && BOARD_HSE_HZ >= 4000000u && BOARD_HSE_HZ <= 26000000u,
              "board_pins.h: BOARD_HSE_HZ is a whole number of MHz, 4 to 26 (RM0090 6.2.1)");

#define TICK_HZ 100u
#define PWM_ARR (CLOCK_NOMINAL_HZ / BOARD_PWM_HZ - 1u)   /* TIM1 on APB2 x 2 = SYSCLK: 8399 at 20 kHz */
#define IMU_RETRY_PERIODS 10u       /* a missing MPU-9150 is looked for again every 0.1 s */
#define RNG_TIMEOUT 100000u         /* polls for the RNG's first word */
#define BOARD_GPIO_CLOCKS                                                                          \
    (PIN_CLOCK(BOARD_PWM_L) | PIN_CLOCK(BOARD_DIR_L) | PIN_CLOCK(BOARD_PWM_R) | PIN_CLOCK(BOARD_DIR_R)    \
     | PIN_CLOCK(BOARD_ENC_L_A) | PIN_CLOCK(BOARD_ENC_L_B) | PIN_CLOCK(BOARD_ENC_R_A)                \
     | PIN_CLOCK(BOARD_ENC_R_B) | PIN_CLOCK(BOARD_I2C_SCL) | PIN_CLOCK(BOARD_I2C_SDA)                \
     | PIN_CLOCK(BOARD_LINK_TX) | PIN_CLOCK(BOARD_LINK_RX) | PIN_CLOCK(BOARD_UWB_TX)                 \
     | PIN_CLOCK(BOARD_UWB_RX))

static uart_t link, uwb;
static uart_ring_t link_tx;
static volatile uint32_t ticks_pending, micros_base;
static clock_state_t clock;
static uint32_t missing;                    /* WMR_PERIPHERAL_* found not answering */
static uint8_t reset_cause, imu_ok, mag_ok;
static uint32_t imu_retry_in;               /* periods until a missing IMU is looked for again */
static int cycles_from_tim2;                /* no DWT cycle counter (QEMU): TIM2 counts */

/* ---- interrupts ---------------------------------------------------------------------------- */

void systick_handler(void);
void usart1_irq_handler(void);
void usart2_irq_handler(void);
void dma2_stream7_irq_handler(void);

void systick_handler(void)
{
    ticks_pending += 1u;
    micros_base += 1000000u / TICK_HZ;
}

void usart1_irq_handler(void)
{
    uart_irq(&link);
}

void usart2_irq_handler(void)
{
    uart_irq(&uwb);
}

void dma2_stream7_irq_handler(void)
{
    uart_dma_irq(&link);
}

/* ---- board.h ------------------------------------------------------------------------------- */

/* Reset flags: RCC_CSR always holds one after a reset of a real chip. None at all means
 * no RCC answers (QEMU): then the fault record tells the handler's own reset apart
 * from a start. */
static uint8_t read_reset_cause(void)
{
    uint32_t csr = RCC_CSR;
    RCC_CSR |= RCC_CSR_RMVF;
    if ((csr & RCC_CSR_FLAGS) == 0u) {
        return (uint8_t)(fault_record_present() ? WMR_RESET_CAUSE_SOFTWARE : WMR_RESET_CAUSE_POWER_ON);
    }
    return reset_cause_from_csr(csr);
}

static void imu_init(void)
{
    imu_ok = (uint8_t)mpu9150_init();
    mag_ok = (uint8_t)(imu_ok && ak8975_init());
}

void board_init(void)
{
    reset_cause = read_reset_cause();
    clock = clock_init(BOARD_HSE_HZ);
    if (clock.rcc_missing) {
        missing |= WMR_PERIPHERAL_CLOCK;
    }
    RCC_AHB1ENR |= BOARD_GPIO_CLOCKS;
    RCC_APB1ENR |= RCC_APB1ENR_TIM3EN | RCC_APB1ENR_TIM4EN | RCC_APB1ENR_USART2EN | RCC_APB1ENR_I2C1EN;
    RCC_APB2ENR |= RCC_APB2ENR_TIM1EN | RCC_APB2ENR_USART1EN;
    /* outputs at 0 before anything else */
    gpio_mode(BOARD_DIR_L, GPIO_MODE_OUTPUT, 0u);
    gpio_mode(BOARD_DIR_R, GPIO_MODE_OUTPUT, 0u);
    if (!pwm_init(BOARD_PWM_L, BOARD_PWM_R, PWM_ARR)) {
        missing |= WMR_PERIPHERAL_PWM;
    }
    if (!encoder_init(TIM3_BASE, BOARD_ENC_L_A, BOARD_ENC_L_B) || !encoder_init(TIM4_BASE, BOARD_ENC_R_A, BOARD_ENC_R_B)) {
        missing |= WMR_PERIPHERAL_ENCODERS;
    }
    gpio_mode(BOARD_LINK_TX, GPIO_MODE_AF, GPIO_AF_USART1_USART2);
    gpio_mode(BOARD_LINK_RX, GPIO_MODE_AF, GPIO_AF_USART1_USART2);
    gpio_mode(BOARD_UWB_TX, GPIO_MODE_AF, GPIO_AF_USART1_USART2);
    gpio_mode(BOARD_UWB_RX, GPIO_MODE_AF, GPIO_AF_USART1_USART2);
    uart_init(&link, USART1_BASE, IRQ_USART1, &link_tx, clock.core_hz / 2u, BOARD_LINK_BAUD);    /* APB2 */
    /* the link's transmitter by DMA: USART1_TX is DMA2 stream 7, channel 4 (RM0090
     * table 43); where DMA2 does not answer (QEMU) by the TXE interrupt */
    RCC_AHB1ENR |= RCC_AHB1ENR_DMA2EN;
    (void)uart_dma_tx(&link, DMA2_BASE, 7u, 4u, IRQ_DMA2_STREAM7);
    uart_init(&uwb, USART2_BASE, IRQ_USART2, (uart_ring_t *)0, clock.core_hz / 4u, BOARD_UWB_BAUD); /* APB1 */
    i2c_recover_and_init(BOARD_I2C_SCL, BOARD_I2C_SDA, clock.core_hz / 4u);
    imu_init();
    if (!cycle_counter_init()) {
        missing |= WMR_PERIPHERAL_CYCLE_COUNTER;
        cycles_from_tim2 = 1;
    }
    SYST_RVR = clock.core_hz / TICK_HZ - 1u;
    SYST_CVR = 0u;
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
    IWDG_KR = IWDG_KEY_ACCESS;
    IWDG_PR = 4u;                                 /* 32 kHz / 64 = 500 Hz */
    IWDG_RLR = 50u;                               /* 100 ms */
    IWDG_KR = IWDG_KEY_RELOAD;
    IWDG_KR = IWDG_KEY_START;
    if (clock.hse_failed) {
        reset_cause |= 0x80u;
    }
}

const char *board_name(void)
{
    return BOARD_NAME;
}

uint32_t board_link_baud(void)
{
    return BOARD_LINK_BAUD;
}

uint32_t board_missing(void)
{
    return missing | (imu_ok ? 0u : (uint32_t)WMR_PERIPHERAL_IMU);
}

/* TIM1's main output off (immediate, whatever the preloaded compares: the pins go to
 * their idle level), compares 0, direction pins low; board_pwm_set turns it back on. */
void board_outputs_off(void)
{
    pwm_off();
    gpio_clear_pair(BOARD_DIR_L, BOARD_DIR_R);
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
    return micros_base + (SYST_RVR - SYST_CVR) / (clock.core_hz / 1000000u);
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
    return cycles_from_tim2 ? TIM_CNT(TIM2_BASE) : DWT_CYCCNT;
}

void board_pwm_set(uint32_t compare_L, int dir_L, uint32_t compare_R, int dir_R)
{
    gpio_write(BOARD_DIR_L, dir_L);
    gpio_write(BOARD_DIR_R, dir_R);
    pwm_set(compare_L, compare_R);
}

void board_encoders_read(uint16_t *left, uint16_t *right)
{
    *left = encoder_count(TIM3_BASE);
    *right = encoder_count(TIM4_BASE);
}

int board_imu_read(uint8_t *gyro_zout_h, uint8_t *gyro_zout_l)
{
    uint8_t b[14];
    if (!imu_ok) {
        /* try again now and then: a transient failure heals (a stale_imu fault, latched,
         * has stopped the robot meanwhile) */
        if (imu_retry_in > 0u) {
            imu_retry_in -= 1u;
            return 0;
        }
        imu_retry_in = IMU_RETRY_PERIODS;
        imu_init();
        return 0;
    }
    if (!mpu9150_read_burst(b)) {
        imu_ok = 0u;
        i2c_recover_and_init(BOARD_I2C_SCL, BOARD_I2C_SDA, clock.core_hz / 4u);
        return 0;
    }
    *gyro_zout_h = b[MPU9150_BURST_GYRO_ZOUT_H];
    *gyro_zout_l = b[MPU9150_BURST_GYRO_ZOUT_H + 1u];
    return 1;
}

/* The measurement started last period, if ready and valid, then the next one started.
 * A magnetometer that stops answering is left alone until the IMU's own retry finds it
 * again. */
int board_mag_read(uint8_t *xl, uint8_t *xh, uint8_t *yl, uint8_t *yh)
{
    uint8_t d[7];
    if (!mag_ok || !imu_ok || !ak8975_ready()) {
        return 0;
    }
    if (!ak8975_take(d)) {
        mag_ok = 0u;
        return 0;
    }
    if (d[6] & AK8975_ST2_INVALID) {
        return 0;
    }
    *xl = d[0];
    *xh = d[1];
    *yl = d[2];
    *yh = d[3];
    return 1;
}

size_t board_uwb_read(uint8_t *buf, size_t cap)
{
    return uart_read(&uwb, buf, cap);
}

size_t board_link_read(uint8_t *buf, size_t cap)
{
    return uart_read(&link, buf, cap);
}

size_t board_link_write(const uint8_t *buf, size_t n)
{
    return uart_write(&link, buf, n);
}

uint32_t board_link_rx_dropped(void)
{
    return link.overruns;
}

/* Asleep until a byte from the host or the tick. With interrupts masked, one that came
 * since the caller looked is seen here, or still wakes WFI as it is pending, and is
 * handled once they are unmasked: no sleep with work waiting. Any interrupt wakes the
 * core, most often the link's transmitter asking for its next byte: that one is handled
 * (unmasked for it, the ISB making the unmasking visible, B5.2.1) and the core sleeps
 * again here, without a pass of the main loop that would find nothing to do. */
void board_idle(void)
{
    __asm__ volatile("cpsid i" ::: "memory");
    while (uart_rx_empty(&link) && ticks_pending == 0u) {  /* (UWB bytes wait for the tick) */
        __asm__ volatile("wfi" ::: "memory");
        __asm__ volatile("cpsie i\n\tisb\n\tcpsid i" ::: "memory");
    }
    __asm__ volatile("cpsie i" ::: "memory");
}

/* The RNG (RM0090 24): one 32-bit word, after its first conversion. A seed or clock
 * error, or no word within the bound (no 48 MHz clock; QEMU), falls back to the cycle
 * counter and a count of boots, which a fresh emulator repeats exactly (issue 30 found
 * three boots of QEMU with one session): fresh only with the nonce a launcher writes
 * into no-init RAM before the core starts (`board --qemu` and `pil` do, on every start
 * and system reset), mixed with the boot count, which differs after each reset. */
extern uint32_t boot_count;
extern struct {
    uint32_t magic;                         /* LAUNCH_NONCE_MAGIC when a launcher wrote one */
    uint32_t value;
} launch_nonce;
#define LAUNCH_NONCE_MAGIC 0x45434E4Eu      /* "NNCE" */

int board_random32(uint32_t *value)
{
    uint32_t n;
    RCC_AHB2ENR |= RCC_AHB2ENR_RNGEN;
    RNG_CR = RNG_CR_RNGEN;
    for (n = 0; n < RNG_TIMEOUT; ++n) {
        uint32_t sr = RNG_SR;
        if ((sr & (RNG_SR_CECS | RNG_SR_SECS)) != 0u) {
            break;
        }
        if (sr & RNG_SR_DRDY) {
            *value = RNG_DR;
            return 1;
        }
    }
    missing |= WMR_PERIPHERAL_RNG;
    boot_count += 1u;                       /* no-init RAM (linker script): differs per reset */
    *value = (board_cycles() ^ (SYST_CVR << 8)) + boot_count * 2654435761u;   /* Knuth's spread */
    if (launch_nonce.magic == LAUNCH_NONCE_MAGIC) {
        *value ^= launch_nonce.value;
        return 1;
    }
    return 0;
}

void board_watchdog_kick(void)
{
    IWDG_KR = IWDG_KEY_RELOAD;
}

uint8_t board_reset_cause(void)
{
    return reset_cause;
}
