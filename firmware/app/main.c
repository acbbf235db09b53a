/* The firmware's entry on a board with a main (not the host board, whose caller drives
 * the application): bring up the board, boot the application, run its loop. Above the
 * application and the board both, as TinyUSB's examples sit above its bsp.
 *
 * At boot it calibrates its instrument: a loop of exactly CALIB_INSTRUCTIONS
 * instructions (subs + bne, CALIB_INSTRUCTIONS / 2 times) timed with board_cycles, sent
 * as a LOG frame "calibration: N instructions = M counts". On QEMU (-icount shift=0,
 * TIM2 counting) M is N plus the reads themselves, which tests/test_pil.py holds it to;
 * on the STM32F407 M is cycles (DWT CYCCNT at 168 MHz: a taken branch costs more than
 * one cycle, and flash wait states show). */
#include "board.h"
#include "wmr_app.h"

#define CALIB_INSTRUCTIONS 200000u

static wmr_app_t app;

/* Not inlined: `wmrtrack pil --profile` checks its trace against this function's count.
 * Thumb-2 (every Cortex-M target): the loop's two instructions, exactly. */
__attribute__((noinline)) static uint32_t time_known_loop(void)
{
    uint32_t n = CALIB_INSTRUCTIONS / 2u;
    uint32_t t0 = board_cycles();
    __asm__ volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(n) : : "cc");
    return board_cycles() - t0;
}

/* "calibration: <n> instructions = <m> counts" */
static void log_calibration(uint32_t counts)
{
    char text[64];
    size_t len = wmr_text_append(text, 0u, sizeof text, "calibration: ");
    len = wmr_text_append_u32(text, len, sizeof text, CALIB_INSTRUCTIONS);
    len = wmr_text_append(text, len, sizeof text, " instructions = ");
    len = wmr_text_append_u32(text, len, sizeof text, counts);
    (void)wmr_text_append(text, len, sizeof text, " counts");
    wmr_app_log(&app, 1u, text);
}

int main(void)
{
    wmr_app_config_t acfg;
    uint32_t calibration;
    board_init();
    calibration = time_known_loop();
    wmr_app_config_default(&acfg);
    wmr_app_init(&app, &acfg);
    log_calibration(calibration);
    for (;;) {
        wmr_app_run_once(&app);
    }
}
