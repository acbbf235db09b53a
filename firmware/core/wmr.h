/* wmr: the double closed-loop trajectory tracker of Yang et al. (2020) as a fixed-step
 * C99 library (design §5-§7, §9). Freestanding: no malloc, no stdio, no libm, no double.
 * Bit-identical to the float32 golden model (host/wmrtrack/golden/), which is the
 * executable specification of every expression and its operation order.
 *
 * Use:
 *     wmr_config_t cfg;  wmr_ctx_t ctx;  wmr_param_t bad;
 *     wmr_config_default(&cfg);                 (the `paper` preset)
 *     if (wmr_init(&ctx, &cfg, &bad) != WMR_OK) { ... wmr_param_name(bad) ... }
 *     wmr_start(&ctx);                          (IDLE -> RUN)
 *     every Ts: wmr_step(&ctx, &input, &output);
 *
 * Units: SI throughout (m, s, rad, m/s, rad/s, N m). Wheels: L is the physical left
 * wheel, R the right; positive omega comes from tauR > tauL.
 *
 * Options (each may be overridden on the compiler command line):
 */
#ifndef WMR_H
#define WMR_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Version of the API and of the step's arithmetic: bump when any output can change. */
#ifndef WMR_VERSION
#define WMR_VERSION 1
#endif

/* WMR_EXTRA_LAW: the name of one more velocity law (a wmr_velocity_law_t, wmr_laws.h,
 * in a source compiled with the core), taken at velocity_loop = WMR_LOOP_SHIPPED: a law
 * tried before it joins the table (tests/test_velocity_laws.py). The firmware has none. */

/* ---- status, modes, faults ------------------------------------------------------ */

typedef enum {
    WMR_OK = 0,
    WMR_E_NULL = 1,          /* a required pointer is NULL */
    WMR_E_PARAM = 2,         /* a parameter breaks its rule; see wmr_param_t */
    WMR_E_FRAME = 3,         /* an input frame of an unknown kind */
    WMR_E_NOT_READY = 4      /* RUN refused: the gyro bias is not calibrated yet (or no position) */
} wmr_status_t;

typedef enum {
    WMR_MODE_IDLE = 0,       /* outputs 0, states held */
    WMR_MODE_RUN = 1,
    WMR_MODE_FAULT = 2       /* outputs 0, latched until wmr_reset */
} wmr_mode_t;

typedef enum {
    WMR_FAULT_NONE = 0,
    WMR_FAULT_BAD_INPUT = 1,   /* a measured value non-finite, or |theta| > 65536 rad */
    WMR_FAULT_NONFINITE = 2,   /* a computed value or new state non-finite */
    WMR_FAULT_DIVERGENCE = 3,  /* |(xe, ye)|, |vK - v| or |omegaK - omega| beyond its bound */
    WMR_FAULT_STALE_ENCODER = 4, /* no fresh encoder sample within enc_timeout */
    WMR_FAULT_STALE_IMU = 5,     /* no fresh gyro sample within imu_timeout */
    WMR_FAULT_STALE_UWB = 6,     /* no accepted UWB fix within uwb_timeout */
    WMR_FAULT_STALE_MAG = 7,     /* no fresh magnetometer sample within mag_timeout */
    WMR_FAULT_LINK_LOST = 8,     /* the host link was silent beyond its timeout while RUN (app) */
    WMR_FAULT_STALE_INPUT = 9    /* frames mode: no input frame within the link timeout while RUN (app) */
} wmr_fault_t;

/* wmr_param_t, the parameter a refused configuration names: generated from
 * firmware/core/params.toml, as are the names, defaults and rules (wmr_params.c). */
#include "wmr_params.h"

/* ---- configuration ---------------------------------------------------------------- */

/* Inner-loop gains of one channel (Table 1 of the paper, then the PI baseline's). Their
 * units, defaults and rules with the reasons (Theorem 3, the forward-Euler stability of
 * the TD and the ESO, a boundary layer that does not chatter) are params.toml's; all are
 * checked whichever loop runs. */
typedef struct {
    float R;        /* TD bandwidth, 1/s: poles -R +- iR */
    float alpha1;   /* ESO linear gain, 1/s */
    float alpha2;   /* ESO nonlinear gain */
    float eps;      /* g(t) = (2/pi) atan(eps t), 1/s */
    float b0;       /* nominal input gain: v 1/(kg m), omega 1/(kg m^2) */
    float k1;       /* ISMC integral gain, 1/s */
    float k2;       /* ISMC gain on s, 1/s */
    float k3;       /* ISMC switching gain */
    float rho;      /* fal exponent */
    float sigma;    /* fal linear-zone half width */
    float kp;       /* PI baseline: u = (kp e + ki integral(e)) / b0, 1/s */
    float ki;       /* 1/s^2 */
    float phi;      /* ISMC switching term: 0 k3 sign(s) (the paper), > 0 k3 sat(s / phi) */
} wmr_gains_t;

/* Which velocity law runs in each channel inside the outer loop (design §10's
 * controllers): the index of its entry in the table of laws (wmr_laws.c). */
typedef enum {
    WMR_LOOP_DCL = 0,      /* TD + ESO + ISMC per channel: the paper */
    WMR_LOOP_PI = 1,       /* PI per channel with conditional integration: the classic fallback */
    WMR_LOOP_IDEAL = 2,    /* none: torques 0, vK and omegaK are the output (velocity-driven drives) */
    WMR_LOOP_SHIPPED = 3   /* how many laws the table has (a new one goes before this); an
                            * extra law (WMR_EXTRA_LAW) takes this index */
} wmr_velocity_loop_t;

/* velocity_loop is below this (its rule, params.toml) */
#ifdef WMR_EXTRA_LAW
#define WMR_VELOCITY_LAW_COUNT ((uint32_t)WMR_LOOP_SHIPPED + 1u)
#else
#define WMR_VELOCITY_LAW_COUNT ((uint32_t)WMR_LOOP_SHIPPED)
#endif

/* How a torque command beyond tau_max is brought within it. */
typedef enum {
    WMR_SAT_WHEEL = 0,     /* each wheel's duty clipped to [-1, 1] on its own (the paper's reading) */
    WMR_SAT_DIRECTION = 1  /* both wheels' duties divided by the larger |duty| beyond 1: v : omega kept */
} wmr_saturation_t;

typedef enum {
    WMR_REF_CIRCLE = 0,    /* v, omega constant */
    WMR_REF_LINE = 1,      /* v */
    WMR_REF_FIGURE8 = 2,   /* v, omegar = omega0 sin(2 pi t / period) */
    WMR_REF_SQUARE = 3     /* v, side, turn_rate: durations rounded to whole steps */
} wmr_ref_kind_t;

/* The reference unicycle of design §4; which speeds apply depends on kind. */
typedef struct {
    uint32_t kind;         /* wmr_ref_kind_t */
    float x0, y0, theta0;  /* initial pose, m, m, rad */
    float v;               /* m/s */
    float omega;           /* rad/s (circle) */
    float omega0;          /* rad/s (figure8) */
    float period;          /* s (figure8), > 0 */
    float side;            /* m (square), > 0 */
    float turn_rate;       /* rad/s (square), > 0 */
} wmr_reference_t;

/* The sensor front-end and pose estimate (design §8), for raw frames. Units, defaults
 * and rules: params.toml. */
typedef enum {
    WMR_EST_COMPLEMENTARY = 0,  /* the gains above; uwb_gain 1 without odometry: the paper's raw UWB */
    WMR_EST_EKF = 1             /* EKF over (x, y, theta, gyro bias), delayed UWB fixes, outlier gate */
} wmr_estimator_t;

/* How the EKF starts (frontend.ekf_start). */
typedef enum {
    WMR_EKF_START_PRIOR = 0,    /* x0, y0, theta0 with the ekf_*0_sd, trusted from the first step */
    WMR_EKF_START_UWB = 1       /* position from the first fix, heading from the first metres of motion */
} wmr_ekf_start_t;

#define WMR_EKF_HISTORY 32      /* periods of odometry displacement kept to place a delayed fix */

typedef struct {
    float wheel_radius;        /* m */
    float half_track;          /* m, b */
    uint32_t cpr;              /* encoder counts per wheel revolution */
    int32_t enc_sign_L;        /* +1 or -1: counter direction for forward rotation */
    int32_t enc_sign_R;
    float enc_timeout;         /* s without a fresh encoder sample -> FAULT stale_encoder */
    uint32_t gyro_full_scale;  /* deg/s: 250 (131 LSB per deg/s), 500 (65.5), 1000 (32.8), 2000 (16.4) */
    uint32_t gyro_calib_samples; /* standstill samples averaged into the gyro bias */
    float imu_timeout;         /* s */
    float mag_gain;            /* complementary gain of the magnetometer heading, 0 = off */
    float mag_north;           /* rad, magnetic north in the global frame */
    float mag_timeout;         /* s (when mag_gain > 0) */
    float anchors[3][2];       /* m, UWB anchor positions */
    float uwb_margin;          /* m, slack of the physical range checks */
    float uwb_consistency;     /* m, largest residual of an accepted fix */
    float uwb_max_age;         /* s, oldest fix accepted */
    float uwb_timeout;         /* s without an accepted fix -> FAULT stale_uwb */
    float uwb_gain;            /* complementary gain of UWB fixes; 1 = raw UWB (the paper) */
    uint32_t odometry;         /* 1: dead-reckon x, y between fixes */
    float x0, y0, theta0;      /* initial pose estimate */
    uint32_t estimator;        /* wmr_estimator_t */
    float ekf_uwb_sd;          /* m, std of a UWB fix's x and y */
    float ekf_speed_sd;        /* m/s, std of the odometry speed per period */
    float ekf_gyro_sd;         /* rad/s, std of the gyro rate per period */
    float ekf_bias_walk;       /* rad/s per sqrt(s), random walk of the gyro bias */
    float ekf_gate;            /* largest squared Mahalanobis distance of an accepted fix */
    float ekf_pos0_sd;         /* m, std of x0 and y0 */
    float ekf_theta0_sd;       /* rad, std of theta0 */
    float ekf_bias0_sd;        /* rad/s, std of the bias the calibration leaves */
    uint32_t ekf_start;        /* wmr_ekf_start_t */
    float ekf_heading_baseline;  /* m, odometry displacement the start's heading is measured over */
    float ekf_ready_theta_sd;  /* rad, heading std at which the start has converged */
    uint32_t ekf_reinit_after; /* consecutive gated fixes before starting again from UWB; 0: never */
    float ekf_mag_sd;          /* rad, the compass heading's std (the start's heading with mag_gain > 0) */
} wmr_frontend_config_t;

/* Duty -> timer compare value and direction bit (rules: params.toml). */
typedef struct {
    uint32_t arr;              /* auto-reload: the period is arr + 1 timer counts */
    float deadband;            /* fraction of full scale the motor needs to move */
} wmr_pwm_config_t;

typedef struct {
    float Ts;                   /* control period, s */
    float kx, ky, ktheta;       /* outer-loop gains (paper eq. 13) */
    float tau_max;              /* wheel torque at |duty| = 1, N m; +inf: no saturation */
    uint32_t eso_gain_constant; /* 0: g(t) of eq. 20; 1: g = 1 (Remark 3's comparison) */
    uint32_t velocity_loop;     /* wmr_velocity_loop_t */
    uint32_t saturation;        /* wmr_saturation_t */
    float emf_duty;             /* duty per rad/s of wheel speed the motor's back-EMF takes
                                 * (ke N / V_batt), added to each wheel's duty; 0 = none */
    float max_position_error;   /* m */
    float max_v_error;          /* m/s */
    float max_omega_error;      /* rad/s */
    wmr_gains_t v;              /* linear velocity channel */
    wmr_gains_t omega;          /* angular velocity channel */
    wmr_reference_t ref;
    wmr_frontend_config_t frontend;
    wmr_pwm_config_t pwm;
} wmr_config_t;

/* ---- inputs and outputs ------------------------------------------------------------ */

/* Frame kinds: an already-measured state, or the raw sensor values of one period. */
typedef enum {
    WMR_FRAME_MEASURED = 0,
    WMR_FRAME_RAW = 1
} wmr_frame_kind_t;

/* An already-measured state (bypasses the sensor front-end): m, m, rad, m/s, rad/s. */
typedef struct {
    float x, y, theta, v, omega;
} wmr_measured_t;

/* What the firmware reads from its hardware in one period (design §8). */
typedef struct {
    uint16_t enc_L, enc_R;       /* encoder timer counters (16-bit, wrapping) */
    uint8_t enc_fresh;           /* 1: the counters were read this period */
    uint8_t imu_fresh;           /* 1: a new gyro sample */
    uint8_t mag_fresh;           /* 1: a new magnetometer sample */
    uint8_t uwb_fresh;           /* 1: new UWB ranges */
    uint8_t gyro_zout_h;         /* MPU-9150 register 0x47 (GYRO_ZOUT_H) */
    uint8_t gyro_zout_l;         /* register 0x48 (GYRO_ZOUT_L): big-endian int16 */
    uint8_t mag_xl, mag_xh;      /* magnetometer HXL, HXH: little-endian int16 */
    uint8_t mag_yl, mag_yh;      /* HYL, HYH */
    uint16_t uwb_age_ms;         /* age of the ranges when the frame was sent, ms */
    int32_t uwb_range_mm0;       /* ranges to anchors 0, 1, 2, mm (negative: module error) */
    int32_t uwb_range_mm1;
    int32_t uwb_range_mm2;
} wmr_raw_t;

typedef struct {
    uint32_t k;              /* step index; t_k = k Ts */
    uint32_t kind;           /* wmr_frame_kind_t: which member below is valid */
    wmr_measured_t measured;
    wmr_raw_t raw;
} wmr_input_t;

/* sensor_flags bits of wmr_output_t */
typedef enum {
    WMR_SF_ENC_FRESH = 0x001,
    WMR_SF_IMU_FRESH = 0x002,
    WMR_SF_GYRO_SATURATED = 0x004,   /* raw gyro at +32767 or -32768 */
    WMR_SF_GYRO_CALIBRATING = 0x008, /* bias not yet estimated */
    WMR_SF_UWB_FRESH = 0x010,
    WMR_SF_UWB_USED = 0x020,         /* the fix was accepted */
    WMR_SF_UWB_BAD_RANGE = 0x040,    /* a range negative, too long, or pairwise impossible */
    WMR_SF_UWB_INCONSISTENT = 0x080, /* the ranges do not meet at one point */
    WMR_SF_UWB_TOO_OLD = 0x100,      /* older than uwb_max_age */
    WMR_SF_MAG_USED = 0x200,
    WMR_SF_UWB_OUTLIER = 0x400,      /* estimator ekf: the fix failed the innovation gate */
    WMR_SF_EST_STARTING = 0x800,     /* estimator ekf: the estimate has not converged since its
                                        start; the outer loop holds the reference (vK, omegaK = vr, omegar) */
    WMR_SF_EST_RESTART = 0x1000      /* estimator ekf: ekf_reinit_after gated fixes in a row: the
                                        filter started again from this period's fix */
} wmr_sensor_flag_t;

/* One channel's internals, named as the run-file columns (v_*, w_*). */
typedef struct {
    float z1, z2;      /* TD: tracking signal of yK and its derivative (states step k used) */
    float yhat, dhat;  /* ESO: estimate of y and of the lumped disturbance */
    float I;           /* integral of fal(e) */
    float s;           /* sliding variable e + k1 I */
    float e;           /* yK - y */
    float e1;          /* yhat - y */
    float u;           /* applied channel input: v tauL + tauR, omega tauR - tauL (N m) */
} wmr_channel_out_t;

/* Everything a step computes (design §7 step 8). In IDLE and FAULT every field is 0 and
 * the channel states are the held ones; a step that detects bad_input or nonfinite
 * records 0 for its computed fields, a divergence step the values that tripped it. */
typedef struct {
    float xr, yr, thetar;      /* reference pose */
    float xe, ye, thetae;      /* global pose error, thetae wrapped */
    float ex, ey;              /* error in the robot frame */
    float vK, omegaK;          /* desired velocities */
    float tauL, tauR;          /* applied wheel torques, N m */
    float dutyL, dutyR;        /* PWM duty in [-1, 1] (0 when tau_max = inf) */
    int32_t mode;              /* wmr_mode_t after the step */
    int32_t fault;             /* wmr_fault_t, latched */
    wmr_channel_out_t v;       /* linear velocity channel */
    wmr_channel_out_t w;       /* angular velocity channel */
    /* always recorded: what the loops saw, the front-end's state, the PWM stage */
    float meas_x, meas_y, meas_theta, meas_v, meas_omega;
    float gyro_rate;           /* rad/s, bias removed */
    float uwb_x, uwb_y;        /* last accepted UWB fix, m */
    uint32_t sensor_flags;     /* WMR_SF_* of this period */
    uint32_t pwmL, pwmR;       /* timer compare values, 0..arr+1 */
    int32_t dirL, dirR;        /* 1: negative duty (reverse) */
} wmr_output_t;

/* ---- state -------------------------------------------------------------------------- */

/* The states of one channel's velocity law (each law uses those it needs, the others
 * stay 0): the TD's z1, z2, the ESO's yhat, dhat, the integral I. */
typedef struct {
    float z1, z2, yhat, dhat, I;
} wmr_channel_state_t;

/* Constants a law derives once from its gains, in float32. */
typedef struct {
    float td_a;      /* 2 R^2, as (2 R) R */
    float td_b;      /* 2 R */
    float fal_den;   /* sigma^(1 - rho) */
} wmr_channel_derived_t;

typedef struct wmr_velocity_law wmr_velocity_law_t;   /* wmr_laws.h */

/* One velocity channel, an instance as CMSIS-DSP keeps a filter's: its law, its gains
 * (cfg.v or cfg.omega), the constants derived from them, the states the next step uses. */
typedef struct {
    const wmr_velocity_law_t *law;
    wmr_gains_t g;
    wmr_channel_derived_t d;
    wmr_channel_state_t st;
} wmr_channel_t;

/* ch[] of wmr_ctx_t */
typedef enum {
    WMR_CH_V = 0,          /* linear velocity v: u = tauL + tauR */
    WMR_CH_OMEGA = 1       /* angular velocity omega: u = tauR - tauL */
} wmr_channel_index_t;

/* The EKF's phases from its start (estimator ekf; docs/sensors.md, "The front-end step by step", has the rules). */
typedef enum {
    WMR_EST_LOCATE = 0,         /* no position yet: the next fix that passes the checks gives it */
    WMR_EST_HEADING = 1,        /* position known, heading not: odometry against UWB displacement */
    WMR_EST_CONVERGING = 2,     /* heading measured: the filter corrects with every fix, no gate */
    WMR_EST_TRACKING = 3        /* converged: the gate refuses outliers (ekf_start prior starts here) */
} wmr_est_phase_t;

/* Sensor front-end state and its constants (wmr_frontend.c). */
typedef struct {
    float enc_scale, half_r, r_over_2b, gyro_scale;
    uint32_t timeout_enc, timeout_imu, timeout_mag, timeout_uwb;  /* periods */
    float a[3][2], pair_max[3], range_max, inv[4], kb[2];
    int used, enc_init, calibrated;
    uint32_t prev_L, prev_R;
    uint32_t age_enc, age_imu, age_mag, age_uwb;
    int32_t calib_sum;
    uint32_t calib_count;
    float v, omega, rate, bias, uwb_x, uwb_y, x, y, theta;
    /* the EKF (estimator ekf): its noise terms, the gyro bias estimate, the covariance's
     * upper triangle (P00 P01 P02 P03 P11 P12 P13 P22 P23 P33) and the ring of the last
     * periods' odometry displacements */
    float q_speed, q_gyro, q_bias, r_uwb;
    float gbias;
    float P[10];
    float hist_dx[WMR_EKF_HISTORY], hist_dy[WMR_EKF_HISTORY];
    uint32_t head;
    /* the start (wmr_frontend.c): its phase (WMR_EST_LOCATE .. WMR_EST_TRACKING), the fixes
     * refused in a row, and the first fix, from which the heading's displacement runs */
    uint32_t phase;
    uint32_t refused;
    float start_x, start_y;
} wmr_frontend_t;

/* All state of one robot's controller; owned by the caller, filled by wmr_init. */
typedef struct {
    wmr_config_t cfg;
    wmr_channel_t ch[2];       /* WMR_CH_V, WMR_CH_OMEGA */
    float ky_ktheta;           /* ky * ktheta */
    float max_pos_sq;          /* max_position_error^2 */
    int unlimited;             /* tau_max is +inf */
    float emf_v, emf_w;        /* emf_duty / r and that times b: feedforward per v and omega */
    float ref_v, ref_turn_rate;   /* square: adjusted speeds */
    uint32_t side_steps, turn_steps;
    int32_t mode, fault;
    int fresh;                 /* the next step is the first in RUN */
    uint32_t k_run;            /* the step that entered RUN */
    float xr, yr, thetar;      /* reference generator state */
    /* the last half turn of the reference's step and its sine and cosine: a circle's,
     * a line's and a square's repeat, so the sincos is computed once (a cache of a pure
     * function: the same bits either way) */
    uint32_t half_turn_bits;
    float half_turn_sin, half_turn_cos;
    int half_turn_known;
    wmr_frontend_t fe;
} wmr_ctx_t;

/* ---- functions ---------------------------------------------------------------------- */

/* The `paper` preset, params.toml's defaults (wmr_params.c): Table 1 with
 * b0_omega = b/((J - m d^2) r) of the paper's plant, tau_max = +inf, the paper's circle. */
void wmr_config_default(wmr_config_t *cfg);

/* Check cfg against every rule; WMR_OK or WMR_E_PARAM with *bad (may be NULL) naming
 * the first broken one. */
wmr_status_t wmr_validate(const wmr_config_t *cfg, wmr_param_t *bad);

/* Validate and take cfg; the controller starts in IDLE with zero states. */
wmr_status_t wmr_init(wmr_ctx_t *ctx, const wmr_config_t *cfg, wmr_param_t *bad);

/* Back to IDLE: fault cleared, states zeroed, reference at its start. */
void wmr_reset(wmr_ctx_t *ctx);

/* IDLE -> RUN (a FAULT stays latched until wmr_reset); the next step initialises
 * z1 = yK, z2 = 0, yhat = y, dhat = 0, I = 0 and starts the controller's clock.
 * WMR_E_NOT_READY (and still IDLE) once raw frames are in use and the gyro bias is
 * not yet calibrated, or the EKF starting from UWB has had no fix yet. */
wmr_status_t wmr_start(wmr_ctx_t *ctx);

/* 1 when wmr_start would not refuse with WMR_E_NOT_READY (the front-end has what a start
 * needs), else 0: the host's simulator keeps a standstill going until it is. */
int wmr_ready(const wmr_ctx_t *ctx);

/* RUN -> IDLE. */
void wmr_stop(wmr_ctx_t *ctx);

/* Latch FAULT with a code detected outside the step (the application's failsafes, e.g.
 * WMR_FAULT_LINK_LOST); the next wmr_step outputs 0. Ignored unless RUN. */
void wmr_force_fault(wmr_ctx_t *ctx, wmr_fault_t code);

/* One control period (design §7), in this order, every state update using step-k values:
 *  1. measured x, y, theta (wrapped to (-pi, pi]), v, omega;
 *  2. reference at t = (k - k_run) Ts: (vr, omegar), pose (xr, yr, thetar);
 *  3. outer loop: xe = xr - x, ye = yr - y, thetae = wrap(thetar - theta),
 *     ex = cos(theta) xe + sin(theta) ye, ey = -sin(theta) xe + cos(theta) ye,
 *     vK = vr cos(thetae) + kx ex,
 *     omegaK = omegar + ky vr ey / sqrt(1 + ex^2 + ey^2) + ky ktheta sin(thetae);
 *  4. first step in RUN: z1 = yK, z2 = 0, yhat = y, dhat = 0, I = 0;
 *  5. per channel: e = yK - y, s = e + k1 I, e1 = yhat - y,
 *     u = (z2 - dhat + k1 fal(e) + k2 s + k3 sign(s)) / b0, where
 *     fal(e) = e / sigma^(1-rho) for |e| <= sigma, |e|^rho sign(e) otherwise;
 *     (PI: u = (kp e + ki I) / b0, s = e, e1 = 0; ideal: u = 0, s = e1 = 0);
 *  6. tauL = (u_v - u_omega)/2, tauR = (u_v + u_omega)/2; duty = tau / tau_max clipped
 *     to [-1, 1]; applied tau = duty tau_max (the command when tau_max = +inf, duty
 *     then 0); u_v = tauL + tauR, u_omega = tauR - tauL recomputed from the applied;
 *  7. z1 += Ts z2; z2 += Ts(-2R^2 (z1 - yK) - 2R z2);
 *     yhat += Ts(dhat - alpha1 e1 + b0 u); dhat += Ts(-alpha2 g(t) sqrt|e1| sign(e1)),
 *     g(t) = (2/pi) atan(eps t); I += Ts fal(e) unless a wheel is saturated and fal(e)
 *     pushes it further (conditional integration); (PI: I += Ts e, held alike, and the
 *     TD and ESO states stay 0; ideal: every state stays 0);
 *  8. faults (bad_input > stale_encoder > stale_imu > stale_uwb > stale_mag > nonfinite
 *     > divergence): FAULT latched, duty and torque 0 in this step, states not updated.
 * A raw frame first goes through the sensor front-end (docs/sensors.md documents its
 * order: encoders, gyro, prediction, magnetometer, UWB fix, staleness) whose pose
 * estimate and encoder velocities are the measured state; the final duties map to
 * compare values round(|d'| (arr + 1)), d' = deadband + (1 - deadband)|d| for d != 0.
 * Returns WMR_E_FRAME for an unknown frame kind (the controller faults with bad_input). */
wmr_status_t wmr_step(wmr_ctx_t *ctx, const wmr_input_t *in, wmr_output_t *out);

/* n robots one step each: wmr_step(&ctx[i], &in[i], &out[i]). */
wmr_status_t wmr_step_many(wmr_ctx_t *ctx, size_t n, const wmr_input_t *in, wmr_output_t *out);

/* One robot over n steps: wmr_step(ctx, &in[i], &out[i]) for i = 0..n-1. */
wmr_status_t wmr_run(wmr_ctx_t *ctx, size_t n, const wmr_input_t *in, wmr_output_t *out);

/* Nearest whole number (>= 1) of periods to x > 0, ties up, capped at 2^30 (how every
 * duration of the configuration becomes a count of periods). */
uint32_t wmr_whole_steps(float x);

/* "v.alpha2" ... (the golden model's names), "" for WMR_P_NONE, "?" when unknown. */
const char *wmr_param_name(wmr_param_t p);

#ifdef __cplusplus
}
#endif

#endif /* WMR_H */
