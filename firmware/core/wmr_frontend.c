/* wmr_frontend: see wmr_frontend.h; docs/sensors.md ("The front-end step by step") gives the order of work. */
#include "wmr_frontend.h"

#include "wmr_constants.h"
#include "wmr_math.h"

#define AGE_LIMIT 1073741824u

/* the covariance's upper triangle in wmr_frontend_t.P */
enum { P00, P01, P02, P03, P11, P12, P13, P22, P23, P33 };

/* A difference of 16-bit counters as the signed value in [-32768, 32767]. */
static int32_t wrap16(uint32_t d)
{
    int32_t v = (int32_t)(d & 0xFFFFu);
    return (v >= 32768) ? v - 65536 : v;
}

static uint32_t age_next(uint32_t age)
{
    return (age + 1u < AGE_LIMIT) ? age + 1u : AGE_LIMIT;
}

static float gyro_lsb(uint32_t full_scale)
{
    switch (full_scale) {
    case 250u: return WMR_GYRO_LSB_250_F;
    case 1000u: return WMR_GYRO_LSB_1000_F;
    case 2000u: return WMR_GYRO_LSB_2000_F;
    default: return WMR_GYRO_LSB_500_F;
    }
}

void wmr_frontend_init(wmr_frontend_t *fe, const wmr_config_t *cfg)
{
    const wmr_frontend_config_t *f = &cfg->frontend;
    static const int pair[3][2] = {{0, 1}, {0, 2}, {1, 2}};
    float dist_max = 0.0f;
    float a11, a12, a21, a22, det, n0;
    int i;
    fe->enc_scale = WMR_TWO_PI_F / (float)f->cpr;
    fe->half_r = 0.5f * f->wheel_radius;
    fe->r_over_2b = f->wheel_radius / (2.0f * f->half_track);
    fe->gyro_scale = WMR_DEG_TO_RAD_F / gyro_lsb(f->gyro_full_scale);
    fe->timeout_enc = wmr_whole_steps(f->enc_timeout / cfg->Ts);
    fe->timeout_imu = wmr_whole_steps(f->imu_timeout / cfg->Ts);
    fe->timeout_mag = wmr_whole_steps(f->mag_timeout / cfg->Ts);
    fe->timeout_uwb = wmr_whole_steps(f->uwb_timeout / cfg->Ts);
    for (i = 0; i < 3; ++i) {
        fe->a[i][0] = f->anchors[i][0];
        fe->a[i][1] = f->anchors[i][1];
    }
    for (i = 0; i < 3; ++i) {
        float dx = fe->a[pair[i][0]][0] - fe->a[pair[i][1]][0];
        float dy = fe->a[pair[i][0]][1] - fe->a[pair[i][1]][1];
        float d = wmr_sqrtf(dx * dx + dy * dy);
        fe->pair_max[i] = d + f->uwb_margin;
        dist_max = (d > dist_max) ? d : dist_max;
    }
    fe->range_max = dist_max + f->uwb_margin;
    a11 = 2.0f * (fe->a[1][0] - fe->a[0][0]);
    a12 = 2.0f * (fe->a[1][1] - fe->a[0][1]);
    a21 = 2.0f * (fe->a[2][0] - fe->a[0][0]);
    a22 = 2.0f * (fe->a[2][1] - fe->a[0][1]);
    det = a11 * a22 - a12 * a21;
    fe->inv[0] = a22 / det;
    fe->inv[1] = -a12 / det;
    fe->inv[2] = -a21 / det;
    fe->inv[3] = a11 / det;
    n0 = fe->a[0][0] * fe->a[0][0] + fe->a[0][1] * fe->a[0][1];
    fe->kb[0] = fe->a[1][0] * fe->a[1][0] + fe->a[1][1] * fe->a[1][1] - n0;
    fe->kb[1] = fe->a[2][0] * fe->a[2][0] + fe->a[2][1] * fe->a[2][1] - n0;
    fe->q_speed = (cfg->Ts * f->ekf_speed_sd) * (cfg->Ts * f->ekf_speed_sd);
    fe->q_gyro = (cfg->Ts * f->ekf_gyro_sd) * (cfg->Ts * f->ekf_gyro_sd);
    fe->q_bias = (f->ekf_bias_walk * f->ekf_bias_walk) * cfg->Ts;
    fe->r_uwb = f->ekf_uwb_sd * f->ekf_uwb_sd;
}

void wmr_frontend_reset(wmr_frontend_t *fe, const wmr_config_t *cfg)
{
    const wmr_frontend_config_t *f = &cfg->frontend;
    int i;
    fe->used = 0;
    fe->enc_init = 0;
    fe->calibrated = 0;
    fe->prev_L = 0u;
    fe->prev_R = 0u;
    fe->age_enc = 0u;
    fe->age_imu = 0u;
    fe->age_mag = 0u;
    fe->age_uwb = 0u;
    fe->calib_sum = 0;
    fe->calib_count = 0u;
    fe->v = 0.0f;
    fe->omega = 0.0f;
    fe->rate = 0.0f;
    fe->bias = 0.0f;
    fe->uwb_x = 0.0f;
    fe->uwb_y = 0.0f;
    fe->x = cfg->frontend.x0;
    fe->y = cfg->frontend.y0;
    fe->theta = wmr_wrapf(cfg->frontend.theta0);
    fe->gbias = 0.0f;
    for (i = 0; i < 10; ++i) {
        fe->P[i] = 0.0f;
    }
    fe->P[P00] = f->ekf_pos0_sd * f->ekf_pos0_sd;
    fe->P[P11] = fe->P[P00];
    fe->P[P22] = f->ekf_theta0_sd * f->ekf_theta0_sd;
    fe->P[P33] = f->ekf_bias0_sd * f->ekf_bias0_sd;
    for (i = 0; i < WMR_EKF_HISTORY; ++i) {
        fe->hist_dx[i] = 0.0f;
        fe->hist_dy[i] = 0.0f;
    }
    fe->head = 0u;
    fe->phase = (f->estimator == (uint32_t)WMR_EST_EKF && f->ekf_start == (uint32_t)WMR_EKF_START_UWB)
                    ? (uint32_t)WMR_EST_LOCATE : (uint32_t)WMR_EST_TRACKING;
    fe->refused = 0u;
    fe->start_x = 0.0f;
    fe->start_y = 0.0f;
}

/* The EKF's prediction (golden/frontend.py FrontEnd.ekf_predict, the same products in the
 * same order): pose by odometry along the period's mean heading and the bias-corrected
 * gyro, P = F P F^T + Q; the ring
 * of displacements advances every period (0 while calibrating). */
static void ekf_predict(wmr_frontend_t *fe, float Ts, int live)
{
    float dx = 0.0f, dy = 0.0f;
    if (live) {
        float *P = fe->P;
        float s, c, jx, jy;
        float a00, a01, a02, a03, a11, a12, a13, a22, a23, a33;
        float turn = Ts * (fe->rate - fe->gbias);
        wmr_sincosf(fe->theta + 0.5f * turn, &s, &c);        /* the period's mean heading */
        dx = Ts * (fe->v * c);
        dy = Ts * (fe->v * s);
        fe->x = fe->x + dx;
        fe->y = fe->y + dy;
        fe->theta = wmr_wrap_nearf(fe->theta + turn);
        jx = -(Ts * (fe->v * s));
        jy = Ts * (fe->v * c);
        a00 = P[P00] + jx * P[P02];
        a01 = P[P01] + jx * P[P12];
        a02 = P[P02] + jx * P[P22];
        a03 = P[P03] + jx * P[P23];
        a11 = P[P11] + jy * P[P12];
        a12 = P[P12] + jy * P[P22];
        a13 = P[P13] + jy * P[P23];
        a22 = P[P22] - Ts * P[P23];
        a23 = P[P23] - Ts * P[P33];
        a33 = P[P33];
        P[P00] = (a00 + jx * a02) + fe->q_speed * (c * c);
        P[P01] = (a01 + jy * a02) + fe->q_speed * (c * s);
        P[P02] = a02 - Ts * a03;
        P[P03] = a03;
        P[P11] = (a11 + jy * a12) + fe->q_speed * (s * s);
        P[P12] = a12 - Ts * a13;
        P[P13] = a13;
        P[P22] = (a22 - Ts * a23) + fe->q_gyro;
        P[P23] = a23;
        P[P33] = a33 + fe->q_bias;
    }
    fe->hist_dx[fe->head] = dx;
    fe->hist_dy[fe->head] = dy;
    fe->head = (fe->head + 1u) % (uint32_t)WMR_EKF_HISTORY;
}

/* The displacement since a fix measured age_ms ago (golden FrontEnd.ekf_back): the sum
 * of the newest round(age / Ts) periods' displacements. */
static void ekf_back(const wmr_frontend_t *fe, float Ts, uint16_t age_ms, float *sx, float *sy)
{
    uint32_t delay = (uint32_t)(int32_t)((float)age_ms * WMR_MILLI_F / Ts + 0.5f);
    uint32_t i;
    *sx = 0.0f;
    *sy = 0.0f;
    delay = (delay > WMR_EKF_HISTORY - 1u) ? WMR_EKF_HISTORY - 1u : delay;
    for (i = 1u; i <= delay; ++i) {
        uint32_t slot = (fe->head + (uint32_t)WMR_EKF_HISTORY - i) % (uint32_t)WMR_EKF_HISTORY;
        *sx = *sx + fe->hist_dx[slot];
        *sy = *sy + fe->hist_dy[slot];
    }
}

/* The EKF's correction with a fix (ux, uy) that passed the checks, (sx, sy) its ekf_back
 * (golden/frontend.py FrontEnd.ekf_correct); `gated`: the innovation gate applies, else
 * any finite distance is taken. Returns 1 when used, 0 for an outlier. */
static int ekf_correct(wmr_frontend_t *fe, const wmr_config_t *cfg, float ux, float uy, float sx, float sy,
                       int gated)
{
    float *P = fe->P;
    const float row0[4] = {P[P00], P[P01], P[P02], P[P03]};
    const float row1[4] = {P[P01], P[P11], P[P12], P[P13]};
    static const int upper[10][2] = {{0, 0}, {0, 1}, {0, 2}, {0, 3}, {1, 1}, {1, 2}, {1, 3}, {2, 2}, {2, 3}, {3, 3}};
    float k0[4], k1[4];
    float nu0, nu1, s00, s11, s01, inv_det, i00, i01, i11, d2;
    uint32_t i;
    nu0 = ux - (fe->x - sx);
    nu1 = uy - (fe->y - sy);
    s00 = P[P00] + fe->r_uwb;
    s11 = P[P11] + fe->r_uwb;
    s01 = P[P01];
    inv_det = 1.0f / (s00 * s11 - s01 * s01);
    i00 = s11 * inv_det;
    i01 = -(s01 * inv_det);
    i11 = s00 * inv_det;
    d2 = (nu0 * (i00 * nu0 + i01 * nu1)) + (nu1 * (i01 * nu0 + i11 * nu1));
    if (gated ? !(d2 <= cfg->frontend.ekf_gate) : !wmr_isfinitef(d2)) {
        return 0;   /* an outlier, or a distance that is not a number */
    }
    for (i = 0u; i < 4u; ++i) {
        k0[i] = row0[i] * i00 + row1[i] * i01;
        k1[i] = row0[i] * i01 + row1[i] * i11;
    }
    fe->x = fe->x + (k0[0] * nu0 + k1[0] * nu1);
    fe->y = fe->y + (k0[1] * nu0 + k1[1] * nu1);
    fe->theta = wmr_wrap_nearf(fe->theta + (k0[2] * nu0 + k1[2] * nu1));
    fe->gbias = fe->gbias + (k0[3] * nu0 + k1[3] * nu1);
    for (i = 0u; i < 10u; ++i) {
        int a = upper[i][0], b = upper[i][1];
        P[i] = P[i] - (k0[a] * row0[b] + k1[a] * row1[b]);
    }
    return 1;
}

/* The start's first step (golden FrontEnd.ekf_locate): the position from the fix placed
 * now, the covariance the fix's alone (the bias's variance kept), the fix kept as the
 * heading's starting point. */
static void ekf_locate(wmr_frontend_t *fe, float ux, float uy, float sx, float sy)
{
    int i;
    fe->x = ux + sx;
    fe->y = uy + sy;
    fe->start_x = ux;
    fe->start_y = uy;
    for (i = 0; i < P33; ++i) {
        fe->P[i] = 0.0f;
    }
    fe->P[P00] = fe->r_uwb;
    fe->P[P11] = fe->r_uwb;
    fe->phase = (uint32_t)WMR_EST_HEADING;
    fe->refused = 0u;
}

/* The heading turned by d, and the ring of displacements with it (golden
 * FrontEnd.ekf_turn); sin d and cos d out, for the caller's own turn of the position. */
static void ekf_turn(wmr_frontend_t *fe, float d, float *s, float *c)
{
    int i;
    wmr_sincosf(d, s, c);
    fe->theta = wmr_wrap_nearf(fe->theta + d);
    for (i = 0; i < WMR_EKF_HISTORY; ++i) {
        float hx = fe->hist_dx[i], hy = fe->hist_dy[i];
        fe->hist_dx[i] = *c * hx - *s * hy;
        fe->hist_dy[i] = *s * hx + *c * hy;
    }
}

/* The start's second step (golden FrontEnd.ekf_heading): once the estimate has moved
 * ekf_heading_baseline from the first fix, the heading's error from the odometry's
 * displacement against the UWB's; the estimate, its displacements and the ring turned
 * by it about the first fix. */
static void ekf_heading(wmr_frontend_t *fe, const wmr_frontend_config_t *f, float ux, float uy, float sx,
                        float sy)
{
    float ox = (fe->x - sx) - fe->start_x;
    float oy = (fe->y - sy) - fe->start_y;
    float wx = ux - fe->start_x;
    float wy = uy - fe->start_y;
    float o2 = ox * ox + oy * oy;
    float d, s, c;
    int i;
    if (!(o2 >= f->ekf_heading_baseline * f->ekf_heading_baseline)) {
        return;
    }
    d = wmr_atan2f(ox * wy - oy * wx, ox * wx + oy * wy);
    ekf_turn(fe, d, &s, &c);
    fe->x = ux + (c * sx - s * sy);
    fe->y = uy + (s * sx + c * sy);
    for (i = 0; i < P33; ++i) {
        fe->P[i] = 0.0f;
    }
    fe->P[P00] = fe->r_uwb;
    fe->P[P11] = fe->r_uwb;
    fe->P[P22] = (2.0f * fe->r_uwb) / o2;
    fe->phase = (uint32_t)WMR_EST_CONVERGING;
}

/* Step 5 of the EKF by its phase (golden FrontEnd.ekf_update) with a fix that passed the
 * checks: returns its sensor flags (uwb_used, uwb_outlier, est_restart). */
static uint32_t ekf_update(wmr_frontend_t *fe, const wmr_config_t *cfg, float ux, float uy, uint16_t age_ms)
{
    const wmr_frontend_config_t *f = &cfg->frontend;
    float sx, sy;
    ekf_back(fe, cfg->Ts, age_ms, &sx, &sy);
    switch (fe->phase) {
    case WMR_EST_LOCATE:
        ekf_locate(fe, ux, uy, sx, sy);
        return WMR_SF_UWB_USED;
    case WMR_EST_HEADING:
        ekf_heading(fe, f, ux, uy, sx, sy);
        return WMR_SF_UWB_USED;
    case WMR_EST_CONVERGING:
        return ekf_correct(fe, cfg, ux, uy, sx, sy, 0) ? WMR_SF_UWB_USED : WMR_SF_UWB_OUTLIER;
    default:
        if (ekf_correct(fe, cfg, ux, uy, sx, sy, 1)) {
            fe->refused = 0u;
            return WMR_SF_UWB_USED;
        }
        fe->refused = age_next(fe->refused);
        if (f->ekf_reinit_after > 0u && fe->refused >= f->ekf_reinit_after) {
            ekf_locate(fe, ux, uy, sx, sy);
            return WMR_SF_UWB_OUTLIER | WMR_SF_EST_RESTART | WMR_SF_UWB_USED;
        }
        return WMR_SF_UWB_OUTLIER;
    }
}

/* 1. Encoders: the wheel speeds from the counters' change over the periods since the
 * last fresh sample (0 on the first). Returns its sensor flags. */
static uint32_t encoders(wmr_frontend_t *fe, const wmr_frontend_config_t *f, float Ts, const wmr_raw_t *raw)
{
    if (!raw->enc_fresh) {
        fe->age_enc = age_next(fe->age_enc);
        return 0u;
    }
    if (!fe->enc_init) {
        fe->v = 0.0f;
        fe->omega = 0.0f;
    } else {
        float n_per = (float)(fe->age_enc + 1u);
        int32_t dL = wrap16((uint32_t)raw->enc_L - fe->prev_L) * f->enc_sign_L;
        int32_t dR = wrap16((uint32_t)raw->enc_R - fe->prev_R) * f->enc_sign_R;
        float wL = (float)dL * fe->enc_scale / (n_per * Ts);
        float wR = (float)dR * fe->enc_scale / (n_per * Ts);
        fe->v = (wR + wL) * fe->half_r;
        fe->omega = (wR - wL) * fe->r_over_2b;
    }
    fe->prev_L = raw->enc_L;
    fe->prev_R = raw->enc_R;
    fe->enc_init = 1;
    fe->age_enc = 0u;
    return WMR_SF_ENC_FRESH;
}

/* 2. Gyro: the bias calibration's sum until it has its samples, then the rate. */
static uint32_t gyro(wmr_frontend_t *fe, const wmr_frontend_config_t *f, const wmr_raw_t *raw)
{
    uint32_t flags = 0u;
    if (raw->imu_fresh) {
        int32_t raw_z = wrap16(((uint32_t)raw->gyro_zout_h << 8) | (uint32_t)raw->gyro_zout_l);
        flags |= WMR_SF_IMU_FRESH;
        if (raw_z == 32767 || raw_z == -32768) {
            flags |= WMR_SF_GYRO_SATURATED;
        }
        if (!fe->calibrated) {
            fe->calib_sum += raw_z;
            fe->calib_count += 1u;
            if (fe->calib_count >= f->gyro_calib_samples) {
                fe->bias = (float)fe->calib_sum / (float)fe->calib_count;
                fe->calibrated = 1;
            }
        } else {
            fe->rate = ((float)raw_z - fe->bias) * fe->gyro_scale;
        }
        fe->age_imu = 0u;
    } else {
        fe->age_imu = age_next(fe->age_imu);
    }
    return fe->calibrated ? flags : flags | WMR_SF_GYRO_CALIBRATING;
}

/* 3. Prediction: the EKF's, or odometry (if on) and the gyro's heading, once calibrated. */
static void predict(wmr_frontend_t *fe, const wmr_frontend_config_t *f, float Ts)
{
    if (f->estimator == (uint32_t)WMR_EST_EKF) {
        ekf_predict(fe, Ts, fe->calibrated);
    } else if (fe->calibrated) {
        if (f->odometry) {
            float s, c;
            wmr_sincosf(fe->theta, &s, &c);
            fe->x = fe->x + Ts * (fe->v * c);
            fe->y = fe->y + Ts * (fe->v * s);
        }
        fe->theta = wmr_wrap_nearf(fe->theta + Ts * fe->rate);
    }
}

/* The start's heading from the compass (golden FrontEnd.ekf_compass), in HEADING with
 * mag_gain > 0: the estimate, its ring and its displacement since the first fix turned
 * about that fix to the compass heading; P22 = ekf_mag_sd^2, the cross terms 0. */
static void ekf_compass(wmr_frontend_t *fe, const wmr_frontend_config_t *f, float heading)
{
    float d = wmr_wrap_nearf(heading - fe->theta);
    float s, c, rx, ry;
    ekf_turn(fe, d, &s, &c);
    rx = fe->x - fe->start_x;
    ry = fe->y - fe->start_y;
    fe->x = fe->start_x + (c * rx - s * ry);
    fe->y = fe->start_y + (s * rx + c * ry);
    fe->P[P01] = 0.0f;
    fe->P[P02] = 0.0f;
    fe->P[P03] = 0.0f;
    fe->P[P12] = 0.0f;
    fe->P[P13] = 0.0f;
    fe->P[P23] = 0.0f;
    fe->P[P22] = f->ekf_mag_sd * f->ekf_mag_sd;
    fe->phase = (uint32_t)WMR_EST_CONVERGING;
}

/* 4. Magnetometer: the heading pulled toward the compass's by mag_gain (0: unused). */
static uint32_t magnetometer(wmr_frontend_t *fe, const wmr_frontend_config_t *f, const wmr_raw_t *raw)
{
    uint32_t flags = 0u;
    if (!raw->mag_fresh) {
        fe->age_mag = age_next(fe->age_mag);
        return 0u;
    }
    if (f->mag_gain > 0.0f) {
        float mx = (float)wrap16(((uint32_t)raw->mag_xh << 8) | (uint32_t)raw->mag_xl);
        float my = (float)wrap16(((uint32_t)raw->mag_yh << 8) | (uint32_t)raw->mag_yl);
        if (mx != 0.0f || my != 0.0f) {
            float heading = wmr_wrapf(f->mag_north - wmr_atan2f(my, mx));
            if (f->estimator == (uint32_t)WMR_EST_EKF && fe->phase == (uint32_t)WMR_EST_HEADING) {
                ekf_compass(fe, f, heading);
            }
            fe->theta = wmr_wrap_nearf(fe->theta + f->mag_gain * wmr_wrap_nearf(heading - fe->theta));
            flags = WMR_SF_MAG_USED;
        }
    }
    fe->age_mag = 0u;
    return flags;
}

/* The fix from three ranges (golden FrontEnd.uwb_fix): the linearised trilateration,
 * and whether every range is plausible and the fix consistent with the first range. */
typedef struct {
    float x, y;
    int range_ok, consistent;
} uwb_fix_t;

static uwb_fix_t uwb_fix(const wmr_frontend_t *fe, const wmr_frontend_config_t *f, const wmr_raw_t *raw)
{
    uwb_fix_t u;
    float r[3], r0sq, b1, b2, dx, dy;
    r[0] = (float)raw->uwb_range_mm0 * WMR_MILLI_F;
    r[1] = (float)raw->uwb_range_mm1 * WMR_MILLI_F;
    r[2] = (float)raw->uwb_range_mm2 * WMR_MILLI_F;
    u.range_ok = r[0] >= 0.0f && r[0] <= fe->range_max && r[1] >= 0.0f && r[1] <= fe->range_max
                 && r[2] >= 0.0f && r[2] <= fe->range_max
                 && wmr_absf(r[0] - r[1]) <= fe->pair_max[0] && wmr_absf(r[0] - r[2]) <= fe->pair_max[1]
                 && wmr_absf(r[1] - r[2]) <= fe->pair_max[2];
    r0sq = r[0] * r[0];
    b1 = fe->kb[0] - r[1] * r[1] + r0sq;
    b2 = fe->kb[1] - r[2] * r[2] + r0sq;
    u.x = fe->inv[0] * b1 + fe->inv[1] * b2;
    u.y = fe->inv[2] * b1 + fe->inv[3] * b2;
    dx = u.x - fe->a[0][0];
    dy = u.y - fe->a[0][1];
    u.consistent = wmr_absf(wmr_sqrtf(dx * dx + dy * dy) - r[0]) <= f->uwb_consistency;
    return u;
}

/* 5. UWB: a fix that passes the checks corrects the EKF (its gate may still refuse it)
 * or is blended in with uwb_gain. Returns its sensor flags. */
static uint32_t uwb(wmr_frontend_t *fe, const wmr_config_t *cfg, const wmr_raw_t *raw)
{
    const wmr_frontend_config_t *f = &cfg->frontend;
    uint32_t flags = 0u;
    int accept = 0;
    if (raw->uwb_fresh) {
        uwb_fix_t u = uwb_fix(fe, f, raw);
        int age_ok = (float)raw->uwb_age_ms * WMR_MILLI_F <= f->uwb_max_age;
        flags = WMR_SF_UWB_FRESH;
        if (!u.range_ok) {
            flags |= WMR_SF_UWB_BAD_RANGE;
        } else if (!age_ok) {
            flags |= WMR_SF_UWB_TOO_OLD;
        } else if (!u.consistent) {
            flags |= WMR_SF_UWB_INCONSISTENT;
        } else if (f->estimator == (uint32_t)WMR_EST_EKF) {
            flags |= ekf_update(fe, cfg, u.x, u.y, raw->uwb_age_ms);
            accept = (flags & WMR_SF_UWB_USED) != 0u;
        } else {
            accept = 1;
            flags |= WMR_SF_UWB_USED;
            if (f->uwb_gain == 1.0f) {
                fe->x = u.x;
                fe->y = u.y;
            } else {
                fe->x = fe->x + f->uwb_gain * (u.x - fe->x);
                fe->y = fe->y + f->uwb_gain * (u.y - fe->y);
            }
        }
        if (accept) {
            fe->uwb_x = u.x;
            fe->uwb_y = u.y;
        }
    }
    fe->age_uwb = accept ? 0u : age_next(fe->age_uwb);
    if (f->estimator == (uint32_t)WMR_EST_EKF) {
        if (fe->phase == (uint32_t)WMR_EST_CONVERGING && fe->P[P22] <= f->ekf_ready_theta_sd * f->ekf_ready_theta_sd) {
            fe->phase = (uint32_t)WMR_EST_TRACKING;
        }
        if (fe->phase != (uint32_t)WMR_EST_TRACKING) {
            flags |= WMR_SF_EST_STARTING;
        }
    }
    return flags;
}

void wmr_frontend_process(wmr_frontend_t *fe, const wmr_config_t *cfg, const wmr_raw_t *raw,
                          wmr_measured_t *meas, wmr_output_t *out, wmr_stale_t *stale)
{
    const wmr_frontend_config_t *f = &cfg->frontend;
    uint32_t flags;
    fe->used = 1;
    flags = encoders(fe, f, cfg->Ts, raw);
    flags |= gyro(fe, f, raw);
    predict(fe, f, cfg->Ts);
    flags |= magnetometer(fe, f, raw);
    flags |= uwb(fe, cfg, raw);

    /* 6. staleness, and the estimate */
    stale->enc = fe->age_enc > fe->timeout_enc;
    stale->imu = fe->age_imu > fe->timeout_imu;
    stale->uwb = fe->age_uwb > fe->timeout_uwb;
    stale->mag = fe->age_mag > fe->timeout_mag && f->mag_gain > 0.0f;
    meas->x = fe->x;
    meas->y = fe->y;
    meas->theta = fe->theta;
    meas->v = fe->v;
    meas->omega = fe->omega;
    out->gyro_rate = (f->estimator == (uint32_t)WMR_EST_EKF) ? fe->rate - fe->gbias : fe->rate;
    out->uwb_x = fe->uwb_x;
    out->uwb_y = fe->uwb_y;
    out->sensor_flags = flags;
}

/* round(|d| n), ties up, exact from the float32 bits of 0 <= |d| <= 1. */
static uint32_t compare_exact(float a, uint32_t n)
{
    uint32_t bits = wmr_to_bits(a);
    uint32_t e = (bits >> 23) & 0xFFu;
    uint64_t man = (e == 0u) ? (uint64_t)(bits & 0x7FFFFFu) : (uint64_t)((bits & 0x7FFFFFu) | 0x800000u);
    uint32_t shift = 150u - ((e > 1u) ? e : 1u);
    uint64_t prod = man * (uint64_t)n;
    if (shift > 62u) {
        return 0u;
    }
    return (uint32_t)((prod + ((uint64_t)1 << (shift - 1u))) >> shift);
}

void wmr_pwm_outputs(float duty, const wmr_pwm_config_t *pwm, uint32_t *compare, int32_t *dir)
{
    float a = wmr_absf(duty);
    a = (a > 1.0f) ? 1.0f : a;
    a = (a > 0.0f) ? pwm->deadband + (1.0f - pwm->deadband) * a : 0.0f;
    *compare = compare_exact(a, pwm->arr + 1u);
    *dir = (duty < 0.0f) ? 1 : 0;
}
