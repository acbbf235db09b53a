/* wmr_loop: the closed loop in C (wmr_plant.h), with exact measurements or with the raw
 * sensors of sim/sensors.py. Host only. Each operation is the Python loop's
 * (harness/closed_loop.py, sim/sensors.py), so a run is the same to the bit:
 * tests/test_plant_c.py holds every column of it against that loop on the same plant. */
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

/* numpy's float64 -> int64 cast on x86 (cvttsd2si): truncation, and INT64_MIN for a
 * NaN or a value out of range */
static int64_t int64_np(double v)
{
    if (v >= -9223372036854775808.0 && v < 9223372036854775808.0) {
        return (int64_t)v;
    }
    return INT64_MIN;
}

/* sensors.py _round_i16: rint, within the int16 range, a NaN kept */
static double round_i16(double v)
{
    double r = rint(v);
    if (r < -32768.0) {
        r = -32768.0;
    }
    if (r > 32767.0) {
        r = 32767.0;
    }
    return r;
}

/* sensors.py _i16_bytes_be: the high and low byte of the int16 */
static void i16_bytes(double v, uint8_t *high, uint8_t *low)
{
    uint64_t u = (uint64_t)int64_np(v) & 0xFFFFu;
    *high = (uint8_t)(u >> 8);
    *low = (uint8_t)(u & 0xFFu);
}

/* RawSensors.measure and .frame for robot i at sensor period k of the chunk's period
 * kc (its draws' row): the UWB sample (when one is taken) was queued by the caller. */
static void raw_frame(const wmr_sim_sensors_t *se, size_t n, size_t i, size_t kc, const double *rows,
                      const int32_t ranges[3], uint8_t uwb_fresh, wmr_raw_t *raw)
{
    double theta = rows[2 * n + i], omega = rows[4 * n + i];
    double gyro_noise = se->gyro_noise != NULL ? se->gyro_noise[kc * n + i] : 0.0;
    double mag_n0 = se->mag_noise != NULL ? se->mag_noise[(kc * 2u + 0u) * n + i] : 0.0;
    double mag_n1 = se->mag_noise != NULL ? se->mag_noise[(kc * 2u + 1u) * n + i] : 0.0;
    double dps = omega * (180.0 / 3.14159265358979311600) + se->gyro_bias_dps + gyro_noise;   /* np.degrees */
    double field_angle = se->mag_north - theta;
    double mx = round_i16(se->mag_field_lsb * cos(field_angle) + mag_n0);
    double my = round_i16(se->mag_field_lsb * sin(field_angle) + mag_n1);
    raw->enc_L = (uint16_t)((uint64_t)int64_np(floor(se->enc_sign_L * rows[5 * n + i] * se->counts_per_rad)) & 0xFFFFu);
    raw->enc_R = (uint16_t)((uint64_t)int64_np(floor(se->enc_sign_R * rows[6 * n + i] * se->counts_per_rad)) & 0xFFFFu);
    raw->enc_fresh = (uint8_t)(se->enc_drop != NULL ? !se->enc_drop[kc * n + i] : 1);
    i16_bytes(round_i16(dps * se->gyro_lsb), &raw->gyro_zout_h, &raw->gyro_zout_l);
    raw->imu_fresh = (uint8_t)(se->imu_drop != NULL ? !se->imu_drop[kc * n + i] : 1);
    i16_bytes(mx, &raw->mag_xh, &raw->mag_xl);
    i16_bytes(my, &raw->mag_yh, &raw->mag_yl);
    raw->mag_fresh = 1u;
    raw->uwb_fresh = uwb_fresh;
    raw->uwb_range_mm0 = ranges[0];
    raw->uwb_range_mm1 = ranges[1];
    raw->uwb_range_mm2 = ranges[2];
    raw->uwb_age_ms = se->uwb_age_ms;
}

/* The UWB of sensor period k: a sample queued when one is due (sample index *taken of
 * the chunk's draws), then the entries due by k delivered into ranges (n x 3) and
 * fresh (n), the later overwriting the earlier where not lost. -1 on a full queue. */
static int uwb_period(wmr_sim_sensors_t *se, size_t n, long k, const double *rows, size_t *taken, int32_t *ranges,
                      uint8_t *fresh)
{
    size_t i, a, q, done = 0u;
    if (se->uwb_on && k % se->uwb_period == 0) {
        size_t e = se->queue_len;
        if (e >= se->queue_max) {
            return -1;
        }
        se->queue_due[e] = (int64_t)(k + se->uwb_delay);
        for (i = 0; i < n; ++i) {
            for (a = 0; a < 3u; ++a) {
                double d = hypot(rows[0 * n + i] - se->anchor_x[a], rows[1 * n + i] - se->anchor_y[a]);
                double noise = se->uwb_noise != NULL ? se->uwb_noise[(*taken * 3u + a) * n + i] : 0.0;
                se->queue_mm[(e * 3u + a) * n + i] = int64_np(rint(d * 1000.0 + noise));
            }
            se->queue_ok[e * n + i] = (uint8_t)(se->uwb_drop != NULL ? !se->uwb_drop[*taken * n + i] : 1);
        }
        se->queue_len = e + 1u;
        *taken += 1u;
    }
    memset(ranges, 0, 3u * n * sizeof *ranges);
    memset(fresh, 0, n);
    while (done < se->queue_len && se->queue_due[done] <= (int64_t)k) {
        for (i = 0; i < n; ++i) {
            if (se->queue_ok[done * n + i]) {
                for (a = 0; a < 3u; ++a) {
                    ranges[i * 3u + a] = (int32_t)(uint32_t)(uint64_t)se->queue_mm[(done * 3u + a) * n + i];
                }
                fresh[i] = 1u;
            }
        }
        ++done;
    }
    if (done > 0u) {    /* the rest moves to the front */
        for (q = done; q < se->queue_len; ++q) {
            se->queue_due[q - done] = se->queue_due[q];
            memmove(se->queue_mm + (q - done) * 3u * n, se->queue_mm + q * 3u * n, 3u * n * sizeof *se->queue_mm);
            memmove(se->queue_ok + (q - done) * n, se->queue_ok + q * n, n);
        }
        se->queue_len -= done;
    }
    return 0;
}

/* The loop of both entries: exact measurements (se NULL) or raw sensor frames. */
static int run_loop(size_t n, size_t steps, long k_plant, uint32_t k_ctrl, double *state, const double *params,
                    double Ts, const int *substeps, const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist,
                    size_t ndist, int drive, wmr_sim_sensors_t *se, uintptr_t step_fn, void *ctx, size_t ctx_size,
                    void *out, size_t out_size, size_t in_size, double *record, float *cov, double *scratch)
{
    step_fn_t step = (step_fn_t)step_fn;
    wmr_ctx_t *robots = (wmr_ctx_t *)ctx;
    wmr_output_t *outputs = (wmr_output_t *)out;
    double *rows = state;                      /* (8, n): the first five are what is measured */
    double *command = scratch;                 /* (4, n): tauL, tauR, dutyL, dutyR */
    double *velocity = scratch + 4 * n;        /* (2, n): v, omega (WMR_SIM_DRIVE_VELOCITY) */
    /* raw frames: a period's delivered ranges (n x 3 int32) and their freshness (n
     * bytes), in the rest of the scratch (9 n doubles in all for a raw run) */
    int32_t *ranges = (int32_t *)(void *)(scratch + 6 * n);
    uint8_t *fresh = (uint8_t *)(void *)(scratch + 8 * n);
    size_t k, i, f, taken = 0u;
    if (ctx_size != sizeof(wmr_ctx_t) || out_size != sizeof(wmr_output_t) || in_size != sizeof(wmr_input_t)) {
        return -1;
    }
    for (k = 0; k < steps; ++k) {
        wmr_output_t *o = outputs + k * n;
        long ks = (long)k_ctrl + (long)k;     /* the sensors' period */
        for (f = 0; f < 5; ++f) {
            for (i = 0; i < n; ++i) {
                record[(f * steps + k) * n + i] = rows[f * n + i];
            }
        }
        if (se != NULL && uwb_period(se, n, ks, rows, &taken, ranges, fresh) != 0) {
            return -1;
        }
        for (i = 0; i < n; ++i) {
            wmr_input_t in;
            memset(&in, 0, sizeof in);
            in.k = k_ctrl + (uint32_t)k;
            if (se != NULL) {
                in.kind = (uint32_t)WMR_FRAME_RAW;
                raw_frame(se, n, i, k, rows, ranges + i * 3u, fresh[i], &in.raw);
            } else {
                in.kind = (uint32_t)WMR_FRAME_MEASURED;
                in.measured.x = (float)rows[0 * n + i];
                in.measured.y = (float)rows[1 * n + i];
                in.measured.theta = (float)wrap_f64(rows[2 * n + i]);
                in.measured.v = (float)rows[3 * n + i];
                in.measured.omega = (float)rows[4 * n + i];
            }
            (void)step(robots + i, &in, o + i);
            if (cov != NULL) {
                memcpy(cov + (k * n + i) * 10u, robots[i].fe.P, sizeof robots[i].fe.P);
            }
            command[0 * n + i] = (double)o[i].tauL;
            command[1 * n + i] = (double)o[i].tauR;
            command[2 * n + i] = (double)o[i].dutyL;
            command[3 * n + i] = (double)o[i].dutyR;
            velocity[0 * n + i] = (o[i].mode == WMR_MODE_RUN) ? (double)o[i].vK : 0.0;
            velocity[1 * n + i] = (o[i].mode == WMR_MODE_RUN) ? (double)o[i].omegaK : 0.0;
        }
        if (drive != WMR_SIM_DRIVE_HELD) {
            int by_velocity = drive == WMR_SIM_DRIVE_VELOCITY;
            wmr_sim_advance(n, state, params, by_velocity ? NULL : command, by_velocity ? velocity : NULL,
                            k_plant + (long)k, Ts, substeps, act, dist, ndist);
        }
    }
    return 0;
}

int wmr_sim_run_exact(size_t n, size_t steps, long k_plant, uint32_t k_ctrl, double *state, const double *params,
                      double Ts, const int *substeps, const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist,
                      size_t ndist, int drive, uintptr_t step_fn, void *ctx, size_t ctx_size, void *out,
                      size_t out_size, size_t in_size, double *record, double *scratch)
{
    return run_loop(n, steps, k_plant, k_ctrl, state, params, Ts, substeps, act, dist, ndist, drive, NULL, step_fn,
                    ctx, ctx_size, out, out_size, in_size, record, NULL, scratch);
}

int wmr_sim_run_raw(size_t n, size_t steps, long k_plant, uint32_t k_ctrl, double *state, const double *params,
                    double Ts, const int *substeps, const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist,
                    size_t ndist, int drive, wmr_sim_sensors_t *sensors, uintptr_t step_fn, void *ctx,
                    size_t ctx_size, void *out, size_t out_size, size_t in_size, double *record, float *cov,
                    double *scratch)
{
    if (sizeof(((wmr_ctx_t *)0)->fe.P) != 10u * sizeof(float)) {
        return -1;
    }
    return run_loop(n, steps, k_plant, k_ctrl, state, params, Ts, substeps, act, dist, ndist, drive, sensors, step_fn,
                    ctx, ctx_size, out, out_size, in_size, record, cov, scratch);
}
