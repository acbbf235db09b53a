/* wmr_loop: the closed loop of exact-state robots in C (wmr_plant.h). Host only. Each
 * operation is the Python loop's (harness/closed_loop.py), so a run is the same to the
 * bit: tests/test_plant_c.py holds every column of it against that loop on the same
 * plant. */
#include "wmr_plant.h"

#include <math.h>
#include <string.h>

#include "wmr.h"

typedef wmr_status_t (*step_fn_t)(wmr_ctx_t *ctx, const wmr_input_t *in, wmr_output_t *out);

/* numpy's remainder(a, b) for b > 0 (npy_divmod): fmod, moved into [0, b), +0 for 0 */
static double remainder_np(double a, double b)
{
    double mod = fmod(a, b);
    if (mod != 0.0) {
        if (mod < 0.0) {
            mod += b;
        }
    } else {
        mod = 0.0;
    }
    return mod;
}

/* numerics.wrap_f64: an angle to (-pi, pi] */
static double wrap_f64(double a)
{
    const double pi = 3.14159265358979311600;     /* np.pi */
    double r = remainder_np(a + pi, 2.0 * pi) - pi;
    return (r <= -pi) ? r + 2.0 * pi : r;
}

int wmr_sim_run_exact(size_t n, size_t steps, long k_plant, uint32_t k_ctrl, double *state, const double *params,
                      double Ts, int substeps, const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist,
                      size_t ndist, int ideal, uintptr_t step_fn, void *ctx, size_t ctx_size, void *out,
                      size_t out_size, size_t in_size, double *record, double *scratch)
{
    step_fn_t step = (step_fn_t)step_fn;
    wmr_ctx_t *robots = (wmr_ctx_t *)ctx;
    wmr_output_t *outputs = (wmr_output_t *)out;
    double *rows = state;                      /* (8, n): the first five are what is measured */
    double *command = scratch;                 /* (4, n): tauL, tauR, dutyL, dutyR */
    double *velocity = scratch + 4 * n;        /* (2, n): v, omega (ideal) */
    size_t k, i, f;
    if (ctx_size != sizeof(wmr_ctx_t) || out_size != sizeof(wmr_output_t) || in_size != sizeof(wmr_input_t)) {
        return -1;
    }
    for (k = 0; k < steps; ++k) {
        wmr_output_t *o = outputs + k * n;
        for (f = 0; f < 5; ++f) {
            for (i = 0; i < n; ++i) {
                record[(k * 5 + f) * n + i] = rows[f * n + i];
            }
        }
        for (i = 0; i < n; ++i) {
            wmr_input_t in;
            memset(&in, 0, sizeof in);
            in.k = k_ctrl + (uint32_t)k;
            in.kind = (uint32_t)WMR_FRAME_MEASURED;
            in.measured.x = (float)rows[0 * n + i];
            in.measured.y = (float)rows[1 * n + i];
            in.measured.theta = (float)wrap_f64(rows[2 * n + i]);
            in.measured.v = (float)rows[3 * n + i];
            in.measured.omega = (float)rows[4 * n + i];
            (void)step(robots + i, &in, o + i);
            command[0 * n + i] = (double)o[i].tauL;
            command[1 * n + i] = (double)o[i].tauR;
            command[2 * n + i] = (double)o[i].dutyL;
            command[3 * n + i] = (double)o[i].dutyR;
            velocity[0 * n + i] = (o[i].mode == WMR_MODE_RUN) ? (double)o[i].vK : 0.0;
            velocity[1 * n + i] = (o[i].mode == WMR_MODE_RUN) ? (double)o[i].omegaK : 0.0;
        }
        wmr_sim_advance(n, state, params, ideal ? NULL : command, ideal ? velocity : NULL, k_plant + (long)k, Ts,
                        substeps, act, dist, ndist);
    }
    return 0;
}
