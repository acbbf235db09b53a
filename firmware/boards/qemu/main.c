/* The processor-in-the-loop image: the application driven by SENSOR_FRAMEs over USART1,
 * a STEP_RESULT after each step, no telemetry (the host runs the plant), a HEARTBEAT
 * every 10 ticks (0.1 s of emulated time: the mode, the PWM applied, the link counters).
 * The link timeout is 2 s of emulated time: the guest sleeps in WFI between frames,
 * where emulated time follows real time, and the host's own pauses (its plant, its
 * models, a busy machine) must not pass for a lost link.
 *
 * At boot it calibrates its instrument: a loop of exactly CALIB_INSTRUCTIONS
 * instructions (subs + bne, CALIB_INSTRUCTIONS / 2 times) timed with board_cycles, sent
 * as a LOG frame "calibration: N instructions = M counts"; tests/test_pil.py holds M to N. */
#include "board.h"
#include "wmr_app.h"

#define CALIB_INSTRUCTIONS 200000u

static wmr_app_t app;

static uint32_t time_known_loop(void)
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
    acfg.frames_drive = 1u;
    acfg.step_results = 1u;
    acfg.telemetry_every = 0u;
    acfg.heartbeat_every = 10u;
    acfg.link_timeout = 2.0f;
    wmr_app_init(&app, &acfg);
    log_calibration(calibration);
    for (;;) {
        wmr_app_run_once(&app);
    }
}
