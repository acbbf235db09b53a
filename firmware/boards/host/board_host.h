/* The host board: board.h implemented in memory, for the tests and the virtual board.
 * The host_* functions are the test bench's side of it: what the sensors read, what
 * arrives on and leaves the link, the tick, the PWM outputs, the watchdog. */
#ifndef BOARD_HOST_H
#define BOARD_HOST_H

#include <stddef.h>
#include <stdint.h>

void host_reset(void);                      /* every input and output back to rest */
void host_tick(uint32_t micros);            /* a period passed: tick pending, time advanced */
void host_set_encoders(uint16_t left, uint16_t right);
void host_set_gyro(uint8_t zout_h, uint8_t zout_l, int ok);
void host_set_mag(uint8_t xl, uint8_t xh, uint8_t yl, uint8_t yh);   /* a measurement, read once */
size_t host_uwb_push(const uint8_t *data, size_t n);
size_t host_link_push(const uint8_t *data, size_t n);   /* bytes the host sends to the board */
size_t host_link_pop(uint8_t *out, size_t cap);         /* bytes the board sent */
size_t host_link_rx_pending(void);                      /* bytes sent to the board it has not read */
void host_pwm_get(uint32_t *compare_L, int *dir_L, uint32_t *compare_R, int *dir_R);
uint32_t host_watchdog_kicks(void);
void host_set_reset_cause(uint8_t cause);
void host_set_fault_record(uint32_t exception, uint32_t pc, uint32_t lr);   /* as a handler leaves it */
void host_set_cycles(uint32_t cycles_per_step);   /* board_cycles() advances this much per call */
void host_set_slow_step(int slow);          /* 1: every step overruns its period */
void host_set_key(const uint8_t *key);      /* 32 bytes provisioned (NULL: none), read at the next boot */
void host_set_random(uint32_t value);       /* what board_random32 returns (the session at boot), fresh */
void host_set_random_stale(uint32_t value); /* the same, as a board without an RNG has it: may repeat */
void host_set_missing(uint32_t peripherals);  /* WMR_PERIPHERAL_* bits board_missing reports */

#endif /* BOARD_HOST_H */
