/* The processor-in-the-loop image: the application driven by SENSOR_FRAMEs over USART1,
 * a STEP_RESULT after each step, no telemetry or heartbeat (the host runs the plant).
 * The link timeout is 2 s of emulated time: a polling guest runs emulated time about
 * twice as fast as real time, and the host's own pauses (its plant, its models, a busy
 * machine) must not pass for a lost link. */
#include "board.h"
#include "wmr_app.h"

static wmr_app_t app;

int main(void)
{
    wmr_app_config_t acfg;
    board_init();
    wmr_app_config_default(&acfg);
    acfg.frames_drive = 1u;
    acfg.step_results = 1u;
    acfg.telemetry_every = 0u;
    acfg.heartbeat_every = 0u;
    acfg.link_timeout = 2.0f;
    wmr_app_init(&app, &acfg);
    for (;;) {
        wmr_app_run_once(&app);
    }
}
