/* wmr_plant: the simulator's float64 robot (host/wmrtrack/sim/plant.py) in C, for a
 * batch of N robots: the same equations, the same RK4 with substeps and zero-order
 * hold, the same actuator and disturbance models, operation for operation, so that
 * one period agrees with the numpy plant to rounding (tests/test_plant_c.py pins it at
 * 1e-12 relative). Host only: double and libm are allowed here, never in the core.
 *
 * Arrays are numpy's row-major layout: state (8, n) = x, y, theta, v, omega, phiL,
 * phiR, s_caster; params (6, n) = m, d, r, b, J, caster_offset; command (4, n) = tauL,
 * tauR, dutyL, dutyR; velocity (2, n) = v, omega set and held (the kin-only baseline:
 * no dynamics, no actuator, no disturbance). */
#ifndef WMR_PLANT_H
#define WMR_PLANT_H

#include <stddef.h>
#include <stdint.h>

/* RK4 steps per period at most, a robot's (sim/plant.py's robot_substeps stays within it) */
#define WMR_SIM_MAX_SUBSTEPS 100000
/* disturbance models of a plant at most (cplant.py refuses more) */
#define WMR_SIM_MAX_DISTURBANCES 16

enum { WMR_SIM_ACT_IDEAL = 0, WMR_SIM_ACT_DC_MOTOR = 1 };
enum { WMR_SIM_DIST_PAPER = 0, WMR_SIM_DIST_OMNI = 1, WMR_SIM_DIST_GROUND = 2, WMR_SIM_DIST_RAMP = 3,
       WMR_SIM_DIST_STICK = 4 };

typedef struct {
    int kind;                   /* WMR_SIM_ACT_* */
    double kt, ke, Ra, V_batt, N, deadband, slip_max, slip_speed;     /* DcMotor */
} wmr_sim_actuator_t;

typedef struct {
    int kind;                   /* WMR_SIM_DIST_* */
    double scale;               /* PaperTauD */
    double rollers, r_caster, amp_v, amp_omega, phase;                 /* OmniRollers */
    double cos_phase, sin_phase;    /* cos and sin of phase: sin(angle + phase) from sin and cos of angle */
    /* UnevenGround: bump centres cx, cy and signed heights h, `bumps` per field, each
     * field's sorted by cx; one field for all robots (per_robot 0) or robot i's at
     * offset i * bumps */
    size_t bumps;
    int per_robot;
    const double *cx, *cy, *h;
    double width, impulse, k_omega;
    double cutoff;              /* bumps farther than this from the wheel are skipped, m */
    /* the bumps near a wheel are listed once for the wheel's moves within this radius (a
     * robot's substeps in a period): those within cutoff + near_margin; each evaluation
     * then sums the list's bumps within the cutoff, the same bumps in the same order as a
     * scan of the field gives, so the same bits. 0: the field scanned at every evaluation. m */
    double near_margin;
    /* 1 / width^2 and 0.5 / width^2, derived from width once (cplant.c_models), not at
     * every evaluation */
    double inv_w2, inv_two_w2;
    double g_sin, direction;    /* Ramp: 9.81 sin(grade), derived once as the model does (cplant.c_models) */
    double t_on, duration;      /* CasterStick (with amp_v, amp_omega) */
} wmr_sim_disturbance_t;

/* Integrate every robot from t_k = k Ts to t_(k+1), robot i in substeps[i] RK4 steps
 * (each 1 .. WMR_SIM_MAX_SUBSTEPS; otherwise nothing is done), the command (or the
 * velocity, when not NULL) held; a period with a caster stick's switch inside it in
 * pieces cut there, each piece in substeps[i] steps, the stick held at its midpoint's
 * value (sim/plant.py, Plant._pieces). */
void wmr_sim_advance(size_t n, double *state, const double *params, const double *command,
                     const double *velocity, long k, double Ts, const int *substeps,
                     const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist, size_t ndist);

/* y[i] = the exp the uneven ground's bumps use of x[i] (x <= 0; within an ulp of libm's,
 * 0 below -708), computed two at a time as the plant does: exposed for its test. */
void wmr_sim_ground_exp(size_t n, const double *x, double *y);

/* The sin and cos of every angle of the plant (within an ulp of libm's) and the hypot of
 * the caster's speed (within an ulp of libm's): exposed for their tests. */
void wmr_sim_sincos(double x, double *sin_x, double *cos_x);
double wmr_sim_hypot(double a, double b);

/* How the loops below move the plant after each step: by the applied torques and
 * duties; by vK and omegaK where the robot is in RUN and 0 elsewhere (the kin-only
 * baseline); or not at all (held: the standstill of a raw-sensor run's gyro calibration,
 * harness/closed_loop.py). */
enum { WMR_SIM_DRIVE_TORQUE = 0, WMR_SIM_DRIVE_VELOCITY = 1, WMR_SIM_DRIVE_HELD = 2 };

/* The closed loop with exact measurements, `steps` periods in one call (wmr_loop.c):
 * harness/closed_loop.py's loop for the C core on this plant, period by period the same
 * work. Per period k: the plant's x, y, theta, v, omega at t_k into record (5, steps, n);
 * each robot's measured-state frame (sim/sensors.py's measure_exact: float32, theta
 * wrapped in float64 first) with step index k_ctrl + k through the core's wmr_step
 * (step_fn, its address in the core's extension; ctx n contiguous wmr_ctx_t, out
 * (steps, n) wmr_output_t); then the plant advanced as wmr_sim_advance with period index
 * k_plant + k as `drive` (WMR_SIM_DRIVE_*) says; scratch holds 6 n doubles (a period's
 * command and velocity rows). The struct sizes the caller passes must be this
 * build's: -1 (nothing done) otherwise, 0 when done. */
int wmr_sim_run_exact(size_t n, size_t steps, long k_plant, uint32_t k_ctrl, double *state, const double *params,
                      double Ts, const int *substeps, const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist,
                      size_t ndist, int drive, uintptr_t step_fn, void *ctx, size_t ctx_size, void *out,
                      size_t out_size, size_t in_size, double *record, double *scratch);

/* The raw sensors of sim/sensors.py for the loop below: what RawSensors.frame computes
 * from the plant's state, operation for operation, with the chunk's random draws made
 * beforehand by RawSensors.predraw (the same streams, consumed in the same order).
 * Per-period arrays are (steps, n), (steps, 2, n) for the magnetometer's noise; NULL
 * where the stream is off (a noise of 0: the value plus 0.0; a dropout of 0: fresh).
 * The UWB samples of the chunk are (samples, 3, n) and (samples, n), in time order.
 * The queue of ranges on their way (sampled, not yet due) is carried across calls in
 * queue_* (capacity queue_max entries; RawSensors.pending at either end). */
typedef struct {
    double enc_sign_L, enc_sign_R, counts_per_rad;
    double gyro_bias_dps, gyro_lsb;
    double mag_north, mag_field_lsb;
    double anchor_x[3], anchor_y[3];
    long uwb_period, uwb_delay;
    uint16_t uwb_age_ms;
    int uwb_on;                     /* 0 after an uwb-off event: nothing more is sampled */
    const double *gyro_noise, *mag_noise, *uwb_noise;
    const uint8_t *enc_drop, *imu_drop, *uwb_drop;
    size_t queue_max, queue_len;    /* the queue: entries [0, queue_len), oldest first */
    int64_t *queue_due;             /* (queue_max,) the period each entry is delivered at */
    int64_t *queue_mm;              /* (queue_max, 3, n) */
    uint8_t *queue_ok;              /* (queue_max, n): 1 where the report was not lost */
} wmr_sim_sensors_t;

/* wmr_sim_run_exact's loop with raw sensor frames: period k's frame is the sensors'
 * at sensor period k_ctrl + k (RawSensors.frame(k_ctrl + k, state)); after each step
 * the estimator's P (10 floats a robot) into cov (steps, n, 10); scratch holds 9 n
 * doubles. -1 when a struct size differs (nothing done) or the UWB queue is full (the
 * periods before it done), 0 when done. */
int wmr_sim_run_raw(size_t n, size_t steps, long k_plant, uint32_t k_ctrl, double *state, const double *params,
                    double Ts, const int *substeps, const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist,
                    size_t ndist, int drive, wmr_sim_sensors_t *sensors, uintptr_t step_fn, void *ctx,
                    size_t ctx_size, void *out, size_t out_size, size_t in_size, double *record, float *cov,
                    double *scratch);

#endif
