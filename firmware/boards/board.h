/* board.h: the contract between the portable application (firmware/app) and one board.
 *
 * A board is a folder firmware/boards/<name>/: its board.mk and its pins and clock
 * choices, on the drivers of its family (firmware/boards/family/<family>/), which
 * together implement every function below; the application calls nothing else of the
 * hardware. Implementations: stm32f407 on the stm32f4 family (the paper's robot,
 * register level), host (in memory: tests, the fuzzer, the virtual board). Every call
 * returns promptly: no function waits on hardware without a bound.
 */
#ifndef BOARD_H
#define BOARD_H

#include <stddef.h>
#include <stdint.h>

/* Bring up clocks, pins and peripherals. Outputs are at rest (PWM 0) when it returns. */
void board_init(void);

/* Both wheels to zero drive at once, from any context (a fault handler included): plain
 * register writes, no state in RAM trusted, no wait. */
void board_outputs_off(void);

/* The board's name (HELLO), NUL-terminated, at most 24 characters. */
const char *board_name(void);

/* The host link's baud rate (0 where it is no UART). */
uint32_t board_link_baud(void);

/* The peripherals found missing or not answering at boot: WMR_PERIPHERAL_* bits of
 * messages.toml (on an emulator, what it does not model). */
uint32_t board_missing(void);

/* Monotonic time in microseconds since boot (wraps after 71 minutes). */
uint32_t board_micros(void);

/* The board's own timing and PWM scale, fixed when it was built: the control period its
 * tick runs at, in microseconds, and the PWM timer's auto-reload value (compare values
 * 0..arr+1). The application refuses a configuration that disagrees with them. */
uint32_t board_period_us(void);
uint32_t board_pwm_arr(void);

/* 1 once per control period (the tick interrupt set it since the last call), else 0. */
int board_tick_pending(void);

/* A free-running count of CPU cycles (instructions, on an emulator), wrapping at 2^32:
 * differences measure what a step costs. */
uint32_t board_cycles(void);

/* Wheel outputs: timer compare value 0..arr+1 and direction (1 = reverse) per wheel. */
void board_pwm_set(uint32_t compare_L, int dir_L, uint32_t compare_R, int dir_R);

/* Encoder counters (16-bit timers in encoder mode). */
void board_encoders_read(uint16_t *left, uint16_t *right);

/* Gyro z registers 0x47, 0x48 of the MPU-9150; 0 when the read failed (stale sample). */
int board_imu_read(uint8_t *gyro_zout_h, uint8_t *gyro_zout_l);

/* Magnetometer x and y of a measurement completed since the last call (the AK8975's
 * HXL, HXH, HYL, HYH: little-endian int16, 0.3 uT per LSB): 1 and the bytes, else 0
 * (none new, or no magnetometer: with mag_gain > 0 the front-end's mag_timeout applies).
 * Called once a period, after board_imu_read. */
int board_mag_read(uint8_t *xl, uint8_t *xh, uint8_t *yl, uint8_t *yh);

/* Bytes received from the UWB module, at most cap; returns the count (never blocks). */
size_t board_uwb_read(uint8_t *buf, size_t cap);

/* Host link: bytes received (at most cap); and a frame queued for sending, whole or not
 * at all (returns n, or 0 when the transmit buffer has no room: the frame is dropped,
 * never cut). Neither blocks. */
size_t board_link_read(uint8_t *buf, size_t cap);
size_t board_link_write(const uint8_t *buf, size_t n);

/* Overruns of the link's receiver since boot (its buffer full behind a flood), each one
 * or more bytes lost: a UART sets ORE once however many bytes it loses while DR is
 * unread, so bytes cannot be counted (the virtual HIL showed 1 overrun for 823 bytes),
 * reported in HEARTBEAT. */
uint32_t board_link_rx_dropped(void);

/* Nothing to do until a byte comes from the host or the tick: sleep until then (WFI,
 * through the interrupts that bring neither, a byte sent) or return at once. */
void board_idle(void);

/* The link's signing key (32 bytes) as provisioned at flash time, outside the image
 * (stm32f407: its own flash sector; wmr_auth.h): 1 and the key, or 0 when none is. The
 * firmware never writes it: no message can set, change or clear a key. */
int board_key_read(uint8_t *key);

/* This boot's session nonce in *value: 1 when it is unpredictable and never repeats
 * across boots (the STM32F407's RNG; on an emulator without one, a nonce its launcher
 * wrote into the machine), 0 when only a fallback was there (the cycle counter and a
 * boot count: a fresh QEMU repeats it). With 0 and a key the application refuses signed
 * mode (wmr_auth_refuse): a session that repeats after a reboot lets a recorded one
 * replay. */
int board_random32(uint32_t *value);

/* Independent watchdog: feed it (only a healthy loop does). */
void board_watchdog_kick(void);

/* Why the last reset happened: a WMR_RESET_CAUSE_* of messages.toml (HELLO carries it),
 * with bit 7 set when the board runs on a fallback clock. */
uint8_t board_reset_cause(void);

/* The record an unhandled exception (HardFault, or an interrupt without a handler) left
 * in no-init RAM before the reset it requested (0 when none), cleared once read. */
typedef struct {
    uint32_t magic;            /* BOARD_FAULT_MAGIC when valid */
    uint32_t exception;        /* IPSR: 2 NMI, 3 HardFault, 16 + n interrupt n */
    uint32_t exc_return;       /* LR on entry: which stack held the frame */
    uint32_t pc, lr, xpsr, cfsr, hfsr, bfar;
} board_fault_record_t;
#define BOARD_FAULT_MAGIC 0x57A7FA17u
int board_fault_record_take(board_fault_record_t *rec);

#endif /* BOARD_H */
