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

/* RK4 steps per period at most (a scenario's substeps rule says the same) */
#define WMR_SIM_MAX_SUBSTEPS 1000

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
    /* UnevenGround: bump centres cx, cy and signed heights h, `bumps` per field, each
     * field's sorted by cx; one field for all robots (per_robot 0) or robot i's at
     * offset i * bumps */
    size_t bumps;
    int per_robot;
    const double *cx, *cy, *h;
    double width, impulse, k_omega;
    double cutoff;              /* bumps farther than this from the wheel are skipped, m */
    double grade_deg, direction;                                       /* Ramp */
    double t_on, duration;      /* CasterStick (with amp_v, amp_omega) */
} wmr_sim_disturbance_t;

/* Integrate every robot from t_k = k Ts to t_(k+1) in `substeps` RK4 steps (1 ..
 * WMR_SIM_MAX_SUBSTEPS; otherwise nothing is done), the command (or the velocity,
 * when not NULL) held. */
void wmr_sim_advance(size_t n, double *state, const double *params, const double *command,
                     const double *velocity, long k, double Ts, int substeps,
                     const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist, size_t ndist);

/* The closed loop of exact-state robots, `steps` periods in one call (wmr_loop.c):
 * harness/closed_loop.py's loop for the C core on this plant, period by period the same
 * work. Per period k: the plant's x, y, theta, v, omega at t_k into record (steps, 5, n);
 * each robot's measured-state frame (sim/sensors.py's measure_exact: float32, theta
 * wrapped in float64 first) with step index k_ctrl + k through the core's wmr_step
 * (step_fn, its address in the core's extension; ctx n contiguous wmr_ctx_t, out
 * (steps, n) wmr_output_t); then the plant advanced as wmr_sim_advance with period index
 * k_plant + k, holding the applied torques and duties, or (ideal, the kin-only baseline)
 * vK and omegaK where the robot is in RUN and 0 elsewhere; scratch holds 6 n doubles (a
 * period's command and velocity rows). The struct sizes the caller passes must be this
 * build's: -1 (nothing done) otherwise, 0 when done. */
int wmr_sim_run_exact(size_t n, size_t steps, long k_plant, uint32_t k_ctrl, double *state, const double *params,
                      double Ts, int substeps, const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist,
                      size_t ndist, int ideal, uintptr_t step_fn, void *ctx, size_t ctx_size, void *out,
                      size_t out_size, size_t in_size, double *record, double *scratch);

#endif
