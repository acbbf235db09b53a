/* wmr_frontend: the sensor front-end, pose estimate and PWM mapping (design §8), private
 * to the core. Mirrors host/wmrtrack/golden/frontend.py operation for operation. */
#ifndef WMR_FRONTEND_H
#define WMR_FRONTEND_H

#include "wmr.h"

/* Constants from the configuration (called by wmr_init after validation). */
void wmr_frontend_init(wmr_frontend_t *fe, const wmr_config_t *cfg);

/* State back to the initial pose estimate, nothing calibrated. */
void wmr_frontend_reset(wmr_frontend_t *fe, const wmr_config_t *cfg);

/* Stale sensors after wmr_frontend_process. */
typedef struct {
    int enc, imu, uwb, mag;
} wmr_stale_t;

/* One raw frame -> measured state, sensor outputs (gyro_rate, uwb_x, uwb_y,
 * sensor_flags of out) and the stale sensors. */
void wmr_frontend_process(wmr_frontend_t *fe, const wmr_config_t *cfg, const wmr_raw_t *raw,
                          wmr_measured_t *meas, wmr_output_t *out, wmr_stale_t *stale);

/* Compare value round(|d'| (arr + 1)) and direction bit of a duty (dead band applied). */
void wmr_pwm_outputs(float duty, const wmr_pwm_config_t *pwm, uint32_t *compare, int32_t *dir);

#endif /* WMR_FRONTEND_H */
