/* The firmware's entry: bring up the board, boot the application, run its loop. */
#include "board.h"
#include "wmr_app.h"

static wmr_app_t app;

int main(void)
{
    wmr_app_config_t acfg;
    board_init();
    wmr_app_config_default(&acfg);
    wmr_app_init(&app, &acfg);
    for (;;) {
        wmr_app_run_once(&app);
    }
}
