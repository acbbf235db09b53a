/* wmr: the double closed-loop trajectory tracker of Yang et al. (2020) as a fixed-step
 * C99 library (SPEC §5-§7, §9). Freestanding: no malloc, no stdio, no libm, no double.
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

/* ---- status, modes, faults ------------------------------------------------------ */

typedef enum {
    WMR_OK = 0,
    WMR_E_NULL = 1,          /* a required pointer is NULL */
    WMR_E_PARAM = 2,         /* a parameter breaks its rule; see wmr_param_t */
    WMR_E_FRAME = 3          /* an input frame of an unknown kind */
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
    WMR_FAULT_DIVERGENCE = 3   /* |(xe, ye)|, |vK - v| or |omegaK - omega| beyond its bound */
} wmr_fault_t;

/* The parameter a refused configuration names (first broken rule, in the order of
 * host/wmrtrack/config.py's rules). */
typedef enum {
    WMR_P_NONE = 0,
    WMR_P_TS, WMR_P_KX, WMR_P_KY, WMR_P_KTHETA, WMR_P_TAU_MAX,
    WMR_P_MAX_POSITION_ERROR, WMR_P_MAX_V_ERROR, WMR_P_MAX_OMEGA_ERROR, WMR_P_ESO_GAIN,
    WMR_P_V_R, WMR_P_V_ALPHA1, WMR_P_V_ALPHA2, WMR_P_V_EPS, WMR_P_V_B0, WMR_P_V_K1,
    WMR_P_V_K2, WMR_P_V_K3, WMR_P_V_SIGMA, WMR_P_V_RHO,
    WMR_P_OMEGA_R, WMR_P_OMEGA_ALPHA1, WMR_P_OMEGA_ALPHA2, WMR_P_OMEGA_EPS, WMR_P_OMEGA_B0,
    WMR_P_OMEGA_K1, WMR_P_OMEGA_K2, WMR_P_OMEGA_K3, WMR_P_OMEGA_SIGMA, WMR_P_OMEGA_RHO,
    WMR_P_REF_KIND, WMR_P_REF_X0, WMR_P_REF_Y0, WMR_P_REF_THETA0, WMR_P_REF_V,
    WMR_P_REF_OMEGA, WMR_P_REF_OMEGA0, WMR_P_REF_PERIOD, WMR_P_REF_SIDE, WMR_P_REF_TURN_RATE,
    WMR_P_COUNT
} wmr_param_t;

/* ---- configuration ---------------------------------------------------------------- */

/* Inner-loop gains of one channel (Table 1 of the paper). Rules: every value > 0 and
 * finite, 0 < rho < 1, alpha2 > (3/4) alpha1^2 (Theorem 3), R Ts < 1 (forward-Euler
 * stability of the TD), alpha1 Ts < 2 (of the ESO's linear term). */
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
} wmr_gains_t;

typedef enum {
    WMR_REF_CIRCLE = 0,    /* v, omega constant */
    WMR_REF_LINE = 1,      /* v */
    WMR_REF_FIGURE8 = 2,   /* v, omegar = omega0 sin(2 pi t / period) */
    WMR_REF_SQUARE = 3     /* v, side, turn_rate: durations rounded to whole steps */
} wmr_ref_kind_t;

/* The reference unicycle of SPEC §4; which speeds apply depends on kind. */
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

typedef struct {
    float Ts;                   /* control period, s */
    float kx, ky, ktheta;       /* outer-loop gains (paper eq. 13) */
    float tau_max;              /* wheel torque at |duty| = 1, N m; +inf: no saturation */
    uint32_t eso_gain_constant; /* 0: g(t) of eq. 20; 1: g = 1 (Remark 3's comparison) */
    float max_position_error;   /* m */
    float max_v_error;          /* m/s */
    float max_omega_error;      /* rad/s */
    wmr_gains_t v;              /* linear velocity channel */
    wmr_gains_t omega;          /* angular velocity channel */
    wmr_reference_t ref;
} wmr_config_t;

/* ---- inputs and outputs ------------------------------------------------------------ */

/* Frame kinds. The raw sensor frame (encoders, IMU, UWB) is a later kind and member. */
typedef enum {
    WMR_FRAME_MEASURED = 0
} wmr_frame_kind_t;

/* An already-measured state (bypasses the sensor front-end): m, m, rad, m/s, rad/s. */
typedef struct {
    float x, y, theta, v, omega;
} wmr_measured_t;

typedef struct {
    uint32_t k;              /* step index; t_k = k Ts */
    uint32_t kind;           /* wmr_frame_kind_t: which member below is valid */
    wmr_measured_t measured;
} wmr_input_t;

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

/* Everything a step computes (SPEC §7 step 8). In IDLE and FAULT every field is 0 and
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
} wmr_output_t;

/* ---- state -------------------------------------------------------------------------- */

typedef struct {
    float z1, z2, yhat, dhat, I;
} wmr_channel_state_t;

/* Constants derived once from the configuration, in float32. */
typedef struct {
    float td_a;      /* 2 R^2, as (2 R) R */
    float td_b;      /* 2 R */
    float fal_den;   /* sigma^(1 - rho) */
} wmr_channel_derived_t;

/* All state of one robot's controller; owned by the caller, filled by wmr_init. */
typedef struct {
    wmr_config_t cfg;
    wmr_channel_derived_t dv, dw;
    float ky_ktheta;           /* ky * ktheta */
    float max_pos_sq;          /* max_position_error^2 */
    int unlimited;             /* tau_max is +inf */
    float ref_v, ref_turn_rate;   /* square: adjusted speeds */
    uint32_t side_steps, turn_steps;
    int32_t mode, fault;
    int fresh;                 /* the next step is the first in RUN */
    uint32_t k_run;            /* the step that entered RUN */
    float xr, yr, thetar;      /* reference generator state */
    wmr_channel_state_t sv, sw;
} wmr_ctx_t;

/* ---- functions ---------------------------------------------------------------------- */

/* The `paper` preset: Table 1 with b0_omega = b/((J - m d^2) r) of the paper's plant,
 * tau_max = +inf, the paper's circle. */
void wmr_config_default(wmr_config_t *cfg);

/* Check cfg against every rule; WMR_OK or WMR_E_PARAM with *bad (may be NULL) naming
 * the first broken one. */
wmr_status_t wmr_validate(const wmr_config_t *cfg, wmr_param_t *bad);

/* Validate and take cfg; the controller starts in IDLE with zero states. */
wmr_status_t wmr_init(wmr_ctx_t *ctx, const wmr_config_t *cfg, wmr_param_t *bad);

/* Back to IDLE: fault cleared, states zeroed, reference at its start. */
void wmr_reset(wmr_ctx_t *ctx);

/* IDLE -> RUN (a FAULT stays latched until wmr_reset); the next step initialises
 * z1 = yK, z2 = 0, yhat = y, dhat = 0, I = 0 and starts the controller's clock. */
void wmr_start(wmr_ctx_t *ctx);

/* RUN -> IDLE. */
void wmr_stop(wmr_ctx_t *ctx);

/* One control period (SPEC §7), in this order, every state update using step-k values:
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
 *  6. tauL = (u_v - u_omega)/2, tauR = (u_v + u_omega)/2; duty = tau / tau_max clipped
 *     to [-1, 1]; applied tau = duty tau_max (the command when tau_max = +inf, duty
 *     then 0); u_v = tauL + tauR, u_omega = tauR - tauL recomputed from the applied;
 *  7. z1 += Ts z2; z2 += Ts(-2R^2 (z1 - yK) - 2R z2);
 *     yhat += Ts(dhat - alpha1 e1 + b0 u); dhat += Ts(-alpha2 g(t) sqrt|e1| sign(e1)),
 *     g(t) = (2/pi) atan(eps t); I += Ts fal(e) unless a wheel is saturated and fal(e)
 *     pushes it further (conditional integration);
 *  8. faults (bad_input > nonfinite > divergence): FAULT latched, duty and torque 0 in
 *     this step, states not updated.
 * Returns WMR_E_FRAME for an unknown frame kind (the controller faults with bad_input). */
wmr_status_t wmr_step(wmr_ctx_t *ctx, const wmr_input_t *in, wmr_output_t *out);

/* n robots one step each: wmr_step(&ctx[i], &in[i], &out[i]). */
wmr_status_t wmr_step_many(wmr_ctx_t *ctx, size_t n, const wmr_input_t *in, wmr_output_t *out);

/* One robot over n steps: wmr_step(ctx, &in[i], &out[i]) for i = 0..n-1. */
wmr_status_t wmr_run(wmr_ctx_t *ctx, size_t n, const wmr_input_t *in, wmr_output_t *out);

/* "v.alpha2" ... (the golden model's names), "" for WMR_P_NONE, "?" when unknown. */
const char *wmr_param_name(wmr_param_t p);

#ifdef __cplusplus
}
#endif

#endif /* WMR_H */
