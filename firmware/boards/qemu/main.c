/* The processor-in-the-loop image: the application driven by SENSOR_FRAMEs over USART1,
 * a STEP_RESULT after each step, no telemetry or heartbeat (the host runs the plant). */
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
    wmr_app_init(&app, &acfg);
    for (;;) {
        wmr_app_run_once(&app);
    }
}
