/* timers: what the family's timers do for a robot (RM0090 12-14): TIM1 as a two-channel
 * PWM with its main output gate, TIM3 and TIM4 as quadrature encoder counters, and a
 * cycle counter (DWT CYCCNT, or TIM2 where no DWT counts). */
#ifndef TIMERS_H
#define TIMERS_H

#include <stdint.h>

/* TIM1 channels 1 and 2 in PWM mode 1 at the timer clock / (arr + 1), compares 0 and
 * preloaded, main output on; pin_1, pin_2: their PIN()s. 0 when the auto-reload does not
 * read back (no TIM1: QEMU). */
int pwm_init(uint32_t pin_1, uint32_t pin_2, uint32_t arr);
/* Compares (0..arr+1) for the next PWM cycle, and the main output on. */
void pwm_set(uint32_t compare_1, uint32_t compare_2);
/* Main output off at once (the pins go to their idle level), compares 0. */
void pwm_off(void);

/* TIM3 or TIM4 (tim: its base) counting both edges of both channels (encoder mode 3),
 * inputs filtered, 16-bit; pin_a, pin_b: its CH1 and CH2 PIN()s. 1 when the count stays
 * still across a short wait with the wheel at rest (0: it counts its clock, QEMU). */
int encoder_init(uint32_t tim, uint32_t pin_a, uint32_t pin_b);
uint16_t encoder_count(uint32_t tim);

/* The cycle counter: 1 when DWT CYCCNT counts, 0 when it does not and TIM2 runs free
 * at the core clock instead (the caller reads whichever: board_cycles, kept to two
 * loads so that the calibration's count stays the loop's plus its reads). */
int cycle_counter_init(void);

#endif /* TIMERS_H */
