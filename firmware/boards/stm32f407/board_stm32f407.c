/* The STM32F407 board: board.h at register level (stm32f4_regs.h).
 *
 * Pins: TIM1_CH1 PE9 (left PWM), TIM1_CH2 PE11 (right PWM), PE10 / PE12 direction;
 * TIM3 PA6/PA7 left encoder, TIM4 PB6/PB7 right encoder; I2C1 PB8 (SCL) / PB9 (SDA)
 * to the MPU-9150; USART1 PA9 (TX) / PA10 (RX) to the host (a USB-UART adapter or a
 * radio), 460800 8N1; USART2 PA2 / PA3 to the UWB module, 115200 8N1. Clock 168 MHz
 * from an 8 MHz HSE (HSI 16 MHz when the crystal does not start: reported as reset
 * cause bit 7). Every wait on the hardware is bounded.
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

#include "reset_cause.h"
#include "stm32f4_regs.h"

#include "fault.h"
#include "wmr_msgs.h"

#define TIMEOUT 100000u             /* polling iterations before a clock or RNG wait gives up */
/* An I2C wait: a byte takes 22.5 us at 400 kHz; 4000 polls (about 200 us at 168 MHz)
 * cover a few, so a dead bus costs a fiftieth of a period, not most of it. */
#define I2C_TIMEOUT 4000u
#define IMU_RETRY_PERIODS 10u       /* a missing MPU-9150 is looked for again every 0.1 s */
#define LINK_BAUD 460800u           /* a STEP_RESULT every 10 ms takes 43 % of it (README: link budget) */
#define UWB_BAUD 115200u
#define NOMINAL_HZ 168000000u
#define RING 1024u                  /* bytes per UART ring */
#define MPU_ADDR 0x68u
#define AK8975_ADDR 0x0Cu           /* behind the MPU-9150's bypass (INT_PIN_CFG I2C_BYPASS_EN) */
#define PWM_ARR 8399u               /* 168 MHz / 8400 = 20 kHz */
#define TICK_HZ 100u

typedef struct {
    volatile uint8_t data[RING];
    volatile uint32_t head, tail;   /* head: next write, tail: next read */
} ring_t;

static ring_t link_rx, link_tx, uwb_rx;
static volatile uint32_t link_rx_dropped;   /* overruns (ORE) while the ring was full: one or more bytes each */
static volatile int link_rx_masked;         /* the ring was full: USART1's interrupt is off */
static volatile uint32_t ticks_pending, micros_base;
static uint32_t core_hz = NOMINAL_HZ;
static uint32_t missing;                    /* WMR_PERIPHERAL_* found not answering */
static uint8_t reset_cause, hse_failed, imu_ok, mag_ok;
static uint32_t imu_retry_in;               /* periods until a missing IMU is looked for again */

/* ---- helpers --------------------------------------------------------------------------- */

static int wait_bounded(volatile uint32_t *reg, uint32_t mask, uint32_t bound)
{
    uint32_t n;
    for (n = 0; n < bound; ++n) {
        if ((*reg & mask) != 0u) {
            return 1;
        }
    }
    return 0;
}

static int wait_set(volatile uint32_t *reg, uint32_t mask)
{
    return wait_bounded(reg, mask, TIMEOUT);
}

static int i2c_wait(uint32_t mask)
{
    return wait_bounded(&I2C_SR1(I2C1_BASE), mask, I2C_TIMEOUT);
}

static void gpio_mode(uint32_t port, uint32_t pin, uint32_t mode, uint32_t af)
{
    GPIO_MODER(port) = (GPIO_MODER(port) & ~(0x3u << (2u * pin))) | (mode << (2u * pin));
    GPIO_OSPEEDR(port) |= 0x2u << (2u * pin);
    if (mode == GPIO_MODE_AF) {
        if (pin < 8u) {
            GPIO_AFRL(port) = (GPIO_AFRL(port) & ~(0xFu << (4u * pin))) | (af << (4u * pin));
        } else {
            GPIO_AFRH(port) = (GPIO_AFRH(port) & ~(0xFu << (4u * (pin - 8u)))) | (af << (4u * (pin - 8u)));
        }
    }
}

static void gpio_write(uint32_t port, uint32_t pin, int high)
{
    GPIO_BSRR(port) = high ? (1u << pin) : (1u << (pin + 16u));
}

static int ring_put(ring_t *r, uint8_t b)
{
    uint32_t next = (r->head + 1u) % RING;
    if (next == r->tail) {
        return 0;
    }
    r->data[r->head] = b;
    r->head = next;
    return 1;
}

static uint32_t ring_free(const ring_t *r)
{
    return (r->tail + RING - r->head - 1u) % RING;
}

static size_t ring_take(ring_t *r, uint8_t *out, size_t cap)
{
    size_t n = 0;
    while (n < cap && r->tail != r->head) {
        out[n++] = r->data[r->tail];
        r->tail = (r->tail + 1u) % RING;
    }
    return n;
}

/* ---- clock ----------------------------------------------------------------------------- */

static void clock_init(void)
{
    uint32_t m = 8u;
    if ((RCC_CR & RCC_CR_HSIRDY) == 0u) {
        /* the HSI runs out of every reset: an RCC that does not say so is not there */
        missing |= WMR_PERIPHERAL_CLOCK;
        return;
    }
    RCC_CR |= RCC_CR_HSEON;
    if (!wait_set(&RCC_CR, RCC_CR_HSERDY)) {
        hse_failed = 1u;             /* no crystal: run from the 16 MHz HSI */
        RCC_CR &= ~RCC_CR_HSEON;
        RCC_CR |= RCC_CR_HSION;
        (void)wait_set(&RCC_CR, RCC_CR_HSIRDY);
        m = 16u;
    }
    FLASH_ACR = FLASH_ACR_LATENCY_5WS | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    RCC_CFGR |= RCC_CFGR_PPRE1_DIV4 | RCC_CFGR_PPRE2_DIV2;       /* APB1 42 MHz, APB2 84 MHz */
    /* VCO = 1 MHz x 336, SYSCLK = VCO / 2 = 168 MHz, USB = VCO / 7 = 48 MHz */
    RCC_PLLCFGR = m | (336u << 6) | (0u << 16) | (7u << 24) | (hse_failed ? 0u : RCC_PLLCFGR_PLLSRC_HSE);
    RCC_CR |= RCC_CR_PLLON;
    if (!wait_set(&RCC_CR, RCC_CR_PLLRDY)) {
        /* PLL dead: the system clock was never switched, it is still the 16 MHz HSI
         * (it was 8 MHz here, the crystal's: every baud rate and the tick off by two,
         * found on the virtual HIL) */
        core_hz = 16000000u;
        return;
    }
    RCC_CFGR = (RCC_CFGR & ~0x3u) | RCC_CFGR_SW_PLL;
    {
        uint32_t n;
        for (n = 0; n < TIMEOUT && (RCC_CFGR & RCC_CFGR_SWS_MASK) != RCC_CFGR_SWS_PLL; ++n) {
        }
    }
}

/* ---- peripherals ------------------------------------------------------------------------- */

static void pwm_init(void)
{
    gpio_mode(GPIOE_BASE, 9u, GPIO_MODE_AF, 1u);
    gpio_mode(GPIOE_BASE, 11u, GPIO_MODE_AF, 1u);
    gpio_mode(GPIOE_BASE, 10u, GPIO_MODE_OUTPUT, 0u);
    gpio_mode(GPIOE_BASE, 12u, GPIO_MODE_OUTPUT, 0u);
    TIM_PSC(TIM1_BASE) = 0u;
    TIM_ARR(TIM1_BASE) = PWM_ARR;
    TIM_CCR1(TIM1_BASE) = 0u;
    TIM_CCR2(TIM1_BASE) = 0u;
    TIM_CCMR1(TIM1_BASE) = TIM_CCMR1_OC1M_PWM1 | TIM_CCMR1_OC1PE | TIM_CCMR1_OC2M_PWM1 | TIM_CCMR1_OC2PE;
    TIM_CCER(TIM1_BASE) = TIM_CCER_CC1E | TIM_CCER_CC2E;
    TIM_BDTR(TIM1_BASE) = TIM_BDTR_MOE;
    TIM_CR1(TIM1_BASE) = TIM_CR1_ARPE;
    TIM_EGR(TIM1_BASE) = TIM_EGR_UG;
    TIM_CR1(TIM1_BASE) |= TIM_CR1_CEN;
}

static void encoder_init(uint32_t tim)
{
    TIM_ARR(tim) = 0xFFFFu;
    TIM_CCMR1(tim) = TIM_CCMR1_CC1S_TI1 | TIM_CCMR1_CC2S_TI2 | TIM_CCMR1_IC1F_N8 | TIM_CCMR1_IC2F_N8;
    TIM_SMCR(tim) = TIM_SMCR_SMS_ENCODER3;
    TIM_CR1(tim) = TIM_CR1_CEN;
}

/* 8N1 at baud from the bus clock pclk: BRR = pclk / baud rounded (oversampling by 16,
 * mantissa and 4-bit fraction together); 84 MHz / 460800 -> 182 (461538 baud, +0.16 %). */
static void usart_init(uint32_t usart, uint32_t pclk, uint32_t baud)
{
    USART_BRR(usart) = (pclk + baud / 2u) / baud;
    USART_CR1(usart) = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
}

/* I2C1 at 400 kHz from the 42 MHz APB1 clock; a stuck bus (SDA held low) is released by
 * clocking SCL nine times as GPIO before the peripheral takes the pins. */
static void i2c_recover_and_init(void)
{
    int i;
    gpio_mode(GPIOB_BASE, 8u, GPIO_MODE_OUTPUT, 0u);
    GPIO_OTYPER(GPIOB_BASE) |= (1u << 8) | (1u << 9);
    for (i = 0; i < 9 && (GPIO_IDR(GPIOB_BASE) & (1u << 9)) == 0u; ++i) {
        uint32_t n;
        gpio_write(GPIOB_BASE, 8u, 0);
        for (n = 0; n < 200u; ++n) {
            __asm__ volatile("nop");
        }
        gpio_write(GPIOB_BASE, 8u, 1);
        for (n = 0; n < 200u; ++n) {
            __asm__ volatile("nop");
        }
    }
    gpio_mode(GPIOB_BASE, 8u, GPIO_MODE_AF, 4u);
    gpio_mode(GPIOB_BASE, 9u, GPIO_MODE_AF, 4u);
    I2C_CR1(I2C1_BASE) = I2C_CR1_SWRST;
    I2C_CR1(I2C1_BASE) = 0u;
    I2C_CR2(I2C1_BASE) = 42u;
    I2C_CCR(I2C1_BASE) = I2C_CCR_FS | 35u;     /* 42 MHz / (3 x 35) = 400 kHz */
    I2C_TRISE(I2C1_BASE) = 13u;                /* 300 ns x 42 MHz + 1 */
    I2C_CR1(I2C1_BASE) = I2C_CR1_PE;
}

static int i2c_start(uint8_t addr_rw)
{
    (void)I2C_SR1(I2C1_BASE);
    I2C_CR1(I2C1_BASE) |= I2C_CR1_START;
    if (!i2c_wait(I2C_SR1_SB)) {
        return 0;
    }
    I2C_DR(I2C1_BASE) = addr_rw;
    if (!i2c_wait(I2C_SR1_ADDR | I2C_SR1_AF) || (I2C_SR1(I2C1_BASE) & I2C_SR1_AF)) {
        I2C_CR1(I2C1_BASE) |= I2C_CR1_STOP;
        return 0;
    }
    (void)I2C_SR2(I2C1_BASE);
    return 1;
}

static int i2c_write_reg(uint8_t dev, uint8_t reg, uint8_t value)
{
    if (!i2c_start((uint8_t)(dev << 1))) {
        return 0;
    }
    I2C_DR(I2C1_BASE) = reg;
    if (!i2c_wait(I2C_SR1_TXE)) {
        return 0;
    }
    I2C_DR(I2C1_BASE) = value;
    if (!i2c_wait(I2C_SR1_BTF)) {
        return 0;
    }
    I2C_CR1(I2C1_BASE) |= I2C_CR1_STOP;
    return 1;
}

static int i2c_read_regs(uint8_t dev, uint8_t reg, uint8_t *out, uint32_t n)
{
    uint32_t i;
    if (!i2c_start((uint8_t)(dev << 1))) {
        return 0;
    }
    I2C_DR(I2C1_BASE) = reg;
    if (!i2c_wait(I2C_SR1_BTF)) {
        return 0;
    }
    I2C_CR1(I2C1_BASE) |= I2C_CR1_ACK;
    if (!i2c_start((uint8_t)((dev << 1) | 1u))) {
        return 0;
    }
    for (i = 0; i < n; ++i) {
        if (i + 1u == n) {
            I2C_CR1(I2C1_BASE) = (I2C_CR1(I2C1_BASE) & ~I2C_CR1_ACK) | I2C_CR1_STOP;
        }
        if (!i2c_wait(I2C_SR1_RXNE)) {
            return 0;
        }
        out[i] = (uint8_t)I2C_DR(I2C1_BASE);
    }
    return 1;
}

/* MPU-9150: WHO_AM_I (0x75) must read 0x68; wake on the X gyro PLL (PWR_MGMT_1 0x6B =
 * 0x01), 100 Hz (SMPLRT_DIV 0x19 = 9 at 1 kHz), 42 Hz DLPF (CONFIG 0x1A = 3), +-500 deg/s
 * (GYRO_CONFIG 0x1B = FS_SEL 1), the auxiliary bus bypassed onto ours (INT_PIN_CFG 0x37 =
 * I2C_BYPASS_EN) so that the AK8975 answers at 0x0C. */
static int mpu9150_init(void)
{
    uint8_t who = 0u;
    return i2c_read_regs(MPU_ADDR, 0x75u, &who, 1u) && who == 0x68u && i2c_write_reg(MPU_ADDR, 0x6Bu, 0x01u)
           && i2c_write_reg(MPU_ADDR, 0x19u, 9u) && i2c_write_reg(MPU_ADDR, 0x1Au, 3u)
           && i2c_write_reg(MPU_ADDR, 0x1Bu, 0x08u) && i2c_write_reg(MPU_ADDR, 0x37u, 0x02u);
}

/* AK8975 (its datasheet): WIA (0x00) must read 0x48; a single measurement is started by
 * CNTL (0x0A) = 1 and takes 7.3 ms at most, so one started each period is ready the next
 * (ST1 DRDY); reading its data through ST2 (0x03 .. 0x09) ends it (DRDY cleared). */
static int ak8975_init(void)
{
    uint8_t wia = 0u;
    return i2c_read_regs(AK8975_ADDR, 0x00u, &wia, 1u) && wia == 0x48u && i2c_write_reg(AK8975_ADDR, 0x0Au, 0x01u);
}

/* ---- interrupts ---------------------------------------------------------------------------- */

void systick_handler(void);
void usart1_irq_handler(void);
void usart2_irq_handler(void);

void systick_handler(void)
{
    ticks_pending += 1u;
    micros_base += 1000000u / TICK_HZ;
}

/* Receive: into link_rx. With the ring full the byte stays in DR and the interrupt is
 * masked in the NVIC until board_link_read makes room: a real UART then overruns on the
 * next byte (ORE, counted when the handler runs again: one or more bytes lost), QEMU's
 * waits (it takes no byte while DR holds one), so the emulator loses nothing. Not by
 * clearing RXNEIE: QEMU 7.2 keeps the line raised until DR is read. */
static void link_rx_take(void)
{
    for (;;) {
        uint32_t sr = USART_SR(USART1_BASE);
        if ((sr & (USART_SR_RXNE | USART_SR_ORE)) == 0u) {
            return;
        }
        if (ring_free(&link_rx) == 0u) {
            NVIC_ICER(IRQ_USART1 / 32u) = 1u << (IRQ_USART1 % 32u);
            link_rx_masked = 1;
            return;
        }
        if (sr & USART_SR_ORE) {
            link_rx_dropped += 1u;         /* reading SR then DR clears it */
        }
        (void)ring_put(&link_rx, (uint8_t)USART_DR(USART1_BASE));
    }
}

/* Transmit: one byte from link_tx if the data register takes it now (TXE); 0 when it
 * does not or nothing waits. On a real UART TXE clears after a byte or two and the TXE
 * interrupt sends the rest; on QEMU, whose DR write sends at once and keeps TXE set,
 * the caller's loop sends all of it (QEMU 7.2 raises no TXE interrupt). Called from
 * the handler, or with interrupts masked. */
static int link_tx_one(void)
{
    if (link_tx.tail == link_tx.head || (USART_SR(USART1_BASE) & USART_SR_TXE) == 0u) {
        return 0;
    }
    USART_DR(USART1_BASE) = link_tx.data[link_tx.tail];
    link_tx.tail = (link_tx.tail + 1u) % RING;
    return 1;
}

/* The TXE interrupt on exactly while bytes wait (same calling rule). */
static void link_tx_arm(void)
{
    if (link_tx.tail != link_tx.head) {
        USART_CR1(USART1_BASE) |= USART_CR1_TXEIE;
    } else {
        USART_CR1(USART1_BASE) &= ~USART_CR1_TXEIE;
    }
}

void usart1_irq_handler(void)
{
    link_rx_take();
    if (USART_CR1(USART1_BASE) & USART_CR1_TXEIE) {
        while (link_tx_one()) {
        }
        link_tx_arm();
    }
}

void usart2_irq_handler(void)
{
    if (USART_SR(USART2_BASE) & (USART_SR_RXNE | USART_SR_ORE)) {
        (void)ring_put(&uwb_rx, (uint8_t)USART_DR(USART2_BASE));
    }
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

/* The cycle counter: DWT CYCCNT, checked to count across a short loop; where it does
 * not (no DWT: QEMU), TIM2 free-running at prescaler 0 instead. */
static int cycles_from_tim2;

static void cycle_counter_init(void)
{
    uint32_t t0, n;
    DEMCR |= DEMCR_TRCENA;
    DWT_CYCCNT = 0u;
    DWT_CTRL |= DWT_CTRL_CYCCNTENA;
    t0 = DWT_CYCCNT;
    for (n = 0; n < 64u; ++n) {
        __asm__ volatile("nop");
    }
    if (DWT_CYCCNT == t0) {
        missing |= WMR_PERIPHERAL_CYCLE_COUNTER;
        cycles_from_tim2 = 1;
        RCC_APB1ENR |= RCC_APB1ENR_TIM2EN;
        TIM_PSC(TIM2_BASE) = 0u;
        TIM_ARR(TIM2_BASE) = 0xFFFFFFFFu;
        TIM_EGR(TIM2_BASE) = TIM_EGR_UG;
        TIM_CR1(TIM2_BASE) = TIM_CR1_CEN;
    }
}

/* Encoder timers count edges only: at rest (PWM 0 since pwm_init) a count that moves by
 * more than a wheel could turn by hand in a few microseconds is a timer counting its
 * clock, not in encoder mode. */
#define ENCODER_REST_COUNTS 8u

static int encoder_counts_at_rest(uint32_t tim)
{
    uint16_t a = (uint16_t)TIM_CNT(tim), b;
    uint32_t n;
    for (n = 0; n < 256u; ++n) {
        __asm__ volatile("nop");
    }
    b = (uint16_t)TIM_CNT(tim);
    return (uint16_t)(b - a) <= ENCODER_REST_COUNTS || (uint16_t)(a - b) <= ENCODER_REST_COUNTS;
}

void board_init(void)
{
    reset_cause = read_reset_cause();
    clock_init();
    RCC_AHB1ENR |= RCC_AHB1ENR_GPIOAEN | RCC_AHB1ENR_GPIOBEN | RCC_AHB1ENR_GPIOEEN;
    RCC_APB1ENR |= RCC_APB1ENR_TIM3EN | RCC_APB1ENR_TIM4EN | RCC_APB1ENR_USART2EN | RCC_APB1ENR_I2C1EN;
    RCC_APB2ENR |= RCC_APB2ENR_TIM1EN | RCC_APB2ENR_USART1EN;
    pwm_init();                                   /* outputs at 0 before anything else */
    if (TIM_ARR(TIM1_BASE) != PWM_ARR) {
        missing |= WMR_PERIPHERAL_PWM;
    }
    gpio_mode(GPIOA_BASE, 6u, GPIO_MODE_AF, 2u);
    gpio_mode(GPIOA_BASE, 7u, GPIO_MODE_AF, 2u);
    gpio_mode(GPIOB_BASE, 6u, GPIO_MODE_AF, 2u);
    gpio_mode(GPIOB_BASE, 7u, GPIO_MODE_AF, 2u);
    encoder_init(TIM3_BASE);
    encoder_init(TIM4_BASE);
    if (!encoder_counts_at_rest(TIM3_BASE) || !encoder_counts_at_rest(TIM4_BASE)) {
        missing |= WMR_PERIPHERAL_ENCODERS;
    }
    gpio_mode(GPIOA_BASE, 9u, GPIO_MODE_AF, 7u);
    gpio_mode(GPIOA_BASE, 10u, GPIO_MODE_AF, 7u);
    gpio_mode(GPIOA_BASE, 2u, GPIO_MODE_AF, 7u);
    gpio_mode(GPIOA_BASE, 3u, GPIO_MODE_AF, 7u);
    usart_init(USART1_BASE, core_hz / 2u, LINK_BAUD);    /* APB2 = SYSCLK / 2 */
    usart_init(USART2_BASE, core_hz / 4u, UWB_BAUD);     /* APB1 = SYSCLK / 4 */
    NVIC_ISER(IRQ_USART1 / 32u) = 1u << (IRQ_USART1 % 32u);
    NVIC_ISER(IRQ_USART2 / 32u) = 1u << (IRQ_USART2 % 32u);
    i2c_recover_and_init();
    imu_ok = (uint8_t)mpu9150_init();
    mag_ok = (uint8_t)(imu_ok && ak8975_init());
    cycle_counter_init();
    SYST_RVR = core_hz / TICK_HZ - 1u;
    SYST_CVR = 0u;
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
    IWDG_KR = IWDG_KEY_ACCESS;
    IWDG_PR = 4u;                                 /* 32 kHz / 64 = 500 Hz */
    IWDG_RLR = 50u;                               /* 100 ms */
    IWDG_KR = IWDG_KEY_RELOAD;
    IWDG_KR = IWDG_KEY_START;
    if (hse_failed) {
        reset_cause |= 0x80u;
    }
}

const char *board_name(void)
{
    return "stm32f407";
}

uint32_t board_link_baud(void)
{
    return LINK_BAUD;
}

uint32_t board_missing(void)
{
    return missing | (imu_ok ? 0u : (uint32_t)WMR_PERIPHERAL_IMU);
}

/* TIM1's main output off (immediate, whatever the preloaded compares: the pins go to
 * their idle level), compares 0, direction pins low; board_pwm_set turns it back on. */
void board_outputs_off(void)
{
    TIM_CCR1(TIM1_BASE) = 0u;
    TIM_CCR2(TIM1_BASE) = 0u;
    TIM_BDTR(TIM1_BASE) &= ~TIM_BDTR_MOE;
    GPIO_BSRR(GPIOE_BASE) = (1u << (10u + 16u)) | (1u << (12u + 16u));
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
    return micros_base + (SYST_RVR - SYST_CVR) / (core_hz / 1000000u);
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
    TIM_CCR1(TIM1_BASE) = compare_L;
    TIM_CCR2(TIM1_BASE) = compare_R;
    gpio_write(GPIOE_BASE, 10u, dir_L);
    gpio_write(GPIOE_BASE, 12u, dir_R);
    TIM_BDTR(TIM1_BASE) |= TIM_BDTR_MOE;
}

void board_encoders_read(uint16_t *left, uint16_t *right)
{
    *left = (uint16_t)TIM_CNT(TIM3_BASE);
    *right = (uint16_t)TIM_CNT(TIM4_BASE);
}

/* One burst read of ACCEL_XOUT_H (0x3B) .. GYRO_ZOUT_L (0x48): accelerometer,
 * temperature and gyro sampled together; gyro z is bytes 12, 13 (registers 0x47, 0x48). */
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
        imu_ok = (uint8_t)mpu9150_init();
        mag_ok = (uint8_t)(imu_ok && ak8975_init());
        return 0;
    }
    if (!i2c_read_regs(MPU_ADDR, 0x3Bu, b, 14u)) {
        imu_ok = 0u;
        i2c_recover_and_init();
        return 0;
    }
    *gyro_zout_h = b[12];
    *gyro_zout_l = b[13];
    return 1;
}

/* The measurement started last period, if ready (ST1 DRDY) and valid (ST2: no data
 * error, no overflow), then the next one started. A magnetometer that stops answering
 * is left alone until the IMU's own retry finds it again. */
int board_mag_read(uint8_t *xl, uint8_t *xh, uint8_t *yl, uint8_t *yh)
{
    uint8_t st1 = 0u, d[7];
    if (!mag_ok || !imu_ok) {
        return 0;
    }
    if (!i2c_read_regs(AK8975_ADDR, 0x02u, &st1, 1u) || !(st1 & 0x01u)) {
        return 0;
    }
    if (!i2c_read_regs(AK8975_ADDR, 0x03u, d, 7u) || !i2c_write_reg(AK8975_ADDR, 0x0Au, 0x01u)) {
        mag_ok = 0u;
        return 0;
    }
    if (d[6] & 0x0Cu) {                          /* ST2: DERR or HOFL */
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
    return ring_take(&uwb_rx, buf, cap);
}

size_t board_link_read(uint8_t *buf, size_t cap)
{
    size_t n = ring_take(&link_rx, buf, cap);
    if (link_rx_masked && n > 0u) {
        link_rx_masked = 0;
        NVIC_ISER(IRQ_USART1 / 32u) = 1u << (IRQ_USART1 % 32u);    /* room again */
    }
    return n;
}

size_t board_link_write(const uint8_t *buf, size_t n)
{
    size_t i = 0u;
    if (n > ring_free(&link_tx)) {
        return 0u;
    }
    /* Nothing queued and the TXE interrupt off: the handler sends nothing, the data
     * register is this loop's alone and takes the frame directly while TXE is set, with
     * no interrupt masked (on QEMU all of it; on the robot the first byte or two, the
     * TXE interrupt sends the rest from the queue). */
    if (link_tx.tail == link_tx.head && (USART_CR1(USART1_BASE) & USART_CR1_TXEIE) == 0u) {
        while (i < n && (USART_SR(USART1_BASE) & USART_SR_TXE) != 0u) {
            USART_DR(USART1_BASE) = buf[i++];
        }
        if (i == n) {
            return n;
        }
    }
    for (; i < n; ++i) {
        (void)ring_put(&link_tx, buf[i]);
    }
    /* a byte at a time with interrupts masked, so that receiving goes on between bytes
     * (QEMU delivers the next received byte only once DR was read) */
    for (;;) {
        int sent;
        __asm__ volatile("cpsid i" ::: "memory");
        sent = link_tx_one();
        if (!sent) {
            link_tx_arm();
        }
        __asm__ volatile("cpsie i" ::: "memory");
        if (!sent) {
            break;
        }
    }
    return n;
}

uint32_t board_link_rx_dropped(void)
{
    return link_rx_dropped;
}

/* SysTick or a USART interrupt wakes the core. With interrupts masked, one that came
 * since the caller looked (a byte, the tick) is seen here, or still wakes WFI as it is
 * pending, and is handled once they are unmasked: no sleep with work waiting. */
void board_idle(void)
{
    __asm__ volatile("cpsid i" ::: "memory");
    if (link_rx.head == link_rx.tail && ticks_pending == 0u) {    /* (UWB bytes wait for the tick) */
        __asm__ volatile("wfi" ::: "memory");
    }
    __asm__ volatile("cpsie i" ::: "memory");
}

/* The RNG (RM0090 24): one 32-bit word, after its first conversion; a seed or clock
 * error, or no word within the bound (no 48 MHz clock; QEMU), falls back to the cycle
 * counter and a count of boots: not secret, but a new value per boot. */
extern uint32_t boot_count;

uint32_t board_random32(void)
{
    uint32_t n;
    RCC_AHB2ENR |= RCC_AHB2ENR_RNGEN;
    RNG_CR = RNG_CR_RNGEN;
    for (n = 0; n < TIMEOUT; ++n) {
        uint32_t sr = RNG_SR;
        if ((sr & (RNG_SR_CECS | RNG_SR_SECS)) != 0u) {
            break;
        }
        if (sr & RNG_SR_DRDY) {
            return RNG_DR;
        }
    }
    missing |= WMR_PERIPHERAL_RNG;
    boot_count += 1u;                       /* no-init RAM (linker script): differs per reset */
    return (board_cycles() ^ (SYST_CVR << 8)) + boot_count * 2654435761u;   /* Knuth's spread */
}

void board_watchdog_kick(void)
{
    IWDG_KR = IWDG_KEY_RELOAD;
}

uint8_t board_reset_cause(void)
{
    return reset_cause;
}
