/* The host board: see board_host.h. Buffers are bounded; a full buffer refuses bytes. */
#include "board.h"
#include "board_host.h"

#define LINK_BUF 65536u
#define UWB_BUF 4096u

typedef struct {
    uint8_t data[LINK_BUF];
    size_t head, n;
} ring_t;

static struct {
    uint16_t enc_L, enc_R;
    uint8_t gyro_h, gyro_l;
    int imu_ok;
    uint8_t mag[4];             /* HXL, HXH, HYL, HYH */
    int mag_fresh;
    uint8_t uwb[UWB_BUF];
    size_t uwb_n;
    ring_t rx, tx;
    uint32_t pwm_L, pwm_R;
    int dir_L, dir_R;
    int tick;
    uint32_t micros, kicks, cycles, cycle_count;
    int slow;
    uint8_t reset_cause;
    board_fault_record_t rec;
    int has_key;
    uint8_t key[32];
    uint32_t random;
    int random_fresh;           /* board_random32's answer: 1 unless host_set_random_stale */
    uint32_t missing;
} host;

static size_t ring_put(ring_t *r, const uint8_t *d, size_t n, int whole)
{
    size_t i;
    if (whole && n > LINK_BUF - r->n) {
        return 0u;
    }
    for (i = 0; i < n && r->n < LINK_BUF; ++i) {
        r->data[(r->head + r->n) % LINK_BUF] = d[i];
        r->n += 1u;
    }
    return i;
}

static size_t ring_get(ring_t *r, uint8_t *out, size_t cap)
{
    size_t i;
    for (i = 0; i < cap && r->n > 0u; ++i) {
        out[i] = r->data[r->head];
        r->head = (r->head + 1u) % LINK_BUF;
        r->n -= 1u;
    }
    return i;
}

void host_reset(void)
{
    host.enc_L = host.enc_R = 0u;
    host.gyro_h = host.gyro_l = 0u;
    host.imu_ok = 1;
    host.mag[0] = host.mag[1] = host.mag[2] = host.mag[3] = 0u;
    host.mag_fresh = 0;
    host.uwb_n = 0u;
    host.rx.head = host.rx.n = 0u;
    host.tx.head = host.tx.n = 0u;
    host.pwm_L = host.pwm_R = 0u;
    host.dir_L = host.dir_R = 0;
    host.tick = 0;
    host.micros = 0u;
    host.kicks = 0u;
    host.cycles = 0u;
    host.cycle_count = 0u;
    host.slow = 0;
    host.reset_cause = 0u;
    host.rec.magic = 0u;
    host.has_key = 0;
    host.random = 0x5EED0001u;
    host.random_fresh = 1;
    host.missing = 0u;
}

void host_set_missing(uint32_t peripherals)
{
    host.missing = peripherals;
}

const char *board_name(void)
{
    return "host";
}

uint32_t board_link_baud(void)
{
    return 0u;              /* a socket or memory, no UART */
}

uint32_t board_missing(void)
{
    return host.missing;
}

void host_tick(uint32_t micros)
{
    host.tick = 1;
    host.micros += micros;
}

void host_set_encoders(uint16_t left, uint16_t right)
{
    host.enc_L = left;
    host.enc_R = right;
}

void host_set_gyro(uint8_t zout_h, uint8_t zout_l, int ok)
{
    host.gyro_h = zout_h;
    host.gyro_l = zout_l;
    host.imu_ok = ok;
}

void host_set_mag(uint8_t xl, uint8_t xh, uint8_t yl, uint8_t yh)
{
    host.mag[0] = xl;
    host.mag[1] = xh;
    host.mag[2] = yl;
    host.mag[3] = yh;
    host.mag_fresh = 1;
}

size_t host_uwb_push(const uint8_t *data, size_t n)
{
    size_t i;
    for (i = 0; i < n && host.uwb_n < UWB_BUF; ++i) {
        host.uwb[host.uwb_n++] = data[i];
    }
    return i;
}

size_t host_link_push(const uint8_t *data, size_t n)
{
    return ring_put(&host.rx, data, n, 0);
}

size_t host_link_rx_pending(void)
{
    return host.rx.n;
}

size_t host_link_pop(uint8_t *out, size_t cap)
{
    return ring_get(&host.tx, out, cap);
}

void host_pwm_get(uint32_t *compare_L, int *dir_L, uint32_t *compare_R, int *dir_R)
{
    *compare_L = host.pwm_L;
    *dir_L = host.dir_L;
    *compare_R = host.pwm_R;
    *dir_R = host.dir_R;
}

uint32_t host_watchdog_kicks(void)
{
    return host.kicks;
}

void host_set_reset_cause(uint8_t cause)
{
    host.reset_cause = cause;
}

void host_set_fault_record(uint32_t exception, uint32_t pc, uint32_t lr)
{
    host.rec.magic = BOARD_FAULT_MAGIC;
    host.rec.exception = exception;
    host.rec.exc_return = 0xFFFFFFF9u;
    host.rec.pc = pc;
    host.rec.lr = lr;
    host.rec.xpsr = 0x01000000u;
    host.rec.cfsr = 0x00000400u;
    host.rec.hfsr = 0x40000000u;
    host.rec.bfar = 0u;
}

void host_set_cycles(uint32_t cycles_per_step)
{
    host.cycles = cycles_per_step;
}

void host_set_slow_step(int slow)
{
    host.slow = slow;
}

/* ---- board.h -------------------------------------------------------------------------- */

void board_init(void)
{
    host.pwm_L = host.pwm_R = 0u;
    host.dir_L = host.dir_R = 0;
}

/* the host board stands for the STM32F407 one: the same period and PWM scale */
uint32_t board_period_us(void)
{
    return 10000u;
}

uint32_t board_pwm_arr(void)
{
    return 8399u;
}

uint32_t board_micros(void)
{
    return host.micros;
}

int board_tick_pending(void)
{
    int t = host.tick;
    host.tick = 0;
    return t;
}

uint32_t board_cycles(void)
{
    if (host.slow) {
        host.tick = 1;      /* the next period began before this step ended */
    }
    host.cycle_count += host.cycles;   /* every reading a step's worth later */
    return host.cycle_count;
}

void board_pwm_set(uint32_t compare_L, int dir_L, uint32_t compare_R, int dir_R)
{
    host.pwm_L = compare_L;
    host.dir_L = dir_L;
    host.pwm_R = compare_R;
    host.dir_R = dir_R;
}

void board_encoders_read(uint16_t *left, uint16_t *right)
{
    *left = host.enc_L;
    *right = host.enc_R;
}

int board_imu_read(uint8_t *gyro_zout_h, uint8_t *gyro_zout_l)
{
    if (!host.imu_ok) {
        return 0;
    }
    *gyro_zout_h = host.gyro_h;
    *gyro_zout_l = host.gyro_l;
    return 1;
}

int board_mag_read(uint8_t *xl, uint8_t *xh, uint8_t *yl, uint8_t *yh)
{
    if (!host.mag_fresh) {
        return 0;
    }
    *xl = host.mag[0];
    *xh = host.mag[1];
    *yl = host.mag[2];
    *yh = host.mag[3];
    host.mag_fresh = 0;          /* one measurement, read once */
    return 1;
}

size_t board_uwb_read(uint8_t *buf, size_t cap)
{
    size_t n = (host.uwb_n < cap) ? host.uwb_n : cap;
    size_t i;
    for (i = 0; i < n; ++i) {
        buf[i] = host.uwb[i];
    }
    for (i = n; i < host.uwb_n; ++i) {
        host.uwb[i - n] = host.uwb[i];
    }
    host.uwb_n -= n;
    return n;
}

size_t board_link_read(uint8_t *buf, size_t cap)
{
    return ring_get(&host.rx, buf, cap);
}

size_t board_link_write(const uint8_t *buf, size_t n)
{
    return ring_put(&host.tx, buf, n, 1);
}

uint32_t board_link_rx_dropped(void)
{
    return 0u;                  /* host_link_push takes what fits and says how much */
}

void board_idle(void)
{
}

void board_watchdog_kick(void)
{
    host.kicks += 1u;
}

void host_set_key(const uint8_t *key)
{
    size_t i;
    host.has_key = key != (const uint8_t *)0;
    for (i = 0; i < sizeof host.key; ++i) {
        host.key[i] = host.has_key ? key[i] : 0u;
    }
}

void host_set_random(uint32_t value)
{
    host.random = value;
    host.random_fresh = 1;
}

void host_set_random_stale(uint32_t value)
{
    host.random = value;
    host.random_fresh = 0;
}

int board_key_read(uint8_t *key)
{
    size_t i;
    for (i = 0; host.has_key && i < sizeof host.key; ++i) {
        key[i] = host.key[i];
    }
    return host.has_key;
}

int board_random32(uint32_t *value)
{
    *value = host.random;
    return host.random_fresh;
}

void board_outputs_off(void)
{
    host.pwm_L = host.pwm_R = 0u;
    host.dir_L = host.dir_R = 0;
}

uint8_t board_reset_cause(void)
{
    return host.reset_cause;
}

int board_fault_record_take(board_fault_record_t *rec)
{
    if (host.rec.magic != BOARD_FAULT_MAGIC) {
        return 0;
    }
    *rec = host.rec;
    host.rec.magic = 0u;
    return 1;
}
