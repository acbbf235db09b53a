/* wmr_plant: see wmr_plant.h. Every expression follows sim/plant.py, sim/actuators.py
 * and sim/disturbances.py in the order numpy evaluates it; its sin, cos, hypot and the
 * bumps' exp are its own (each within an ulp of libm's, below), and its robots are
 * integrated four side by side (LANES). */
#include "wmr_plant.h"

#include <math.h>
#include <string.h>

#define ROWS 8

typedef struct {
    double m, d, r, b, J, caster_offset;
    double inertia_c;               /* J - m d^2, the inertia about the mass centre */
    double gain_v, gain_omega;
} robot_t;

static double clip1(double x)
{
    return x < -1.0 ? -1.0 : (x > 1.0 ? 1.0 : x);
}

static void actuator(const wmr_sim_actuator_t *a, const double *s, const double *cmd, const robot_t *p,
                     double *tauL, double *tauR)
{
    double speed[2], duty[2], tau[2];
    double traction = 1.0;
    int w;
    if (a->kind == WMR_SIM_ACT_IDEAL) {
        *tauL = cmd[0];
        *tauR = cmd[1];
        return;
    }
    speed[0] = (s[3] - p->b * s[4]) / p->r;
    speed[1] = (s[3] + p->b * s[4]) / p->r;
    if (a->slip_max != 0.0) {
        traction = 1.0 - a->slip_max * fabs(s[3]) / (fabs(s[3]) + a->slip_speed);
    }
    for (w = 0; w < 2; ++w) {
        duty[w] = clip1(cmd[2 + w]);
        if (fabs(duty[w]) < a->deadband) {
            duty[w] = 0.0;
        }
        tau[w] = a->kt / a->Ra * (a->V_batt * duty[w] - a->ke * a->N * speed[w]) * a->N;
        tau[w] = tau[w] * traction;
    }
    *tauL = tau[0];
    *tauR = tau[1];
}

/* The first of n ascending values at or above x (n if none is). */
static size_t first_at_or_above(const double *sorted, size_t n, double x)
{
    size_t lo = 0u, hi = n;
    while (lo < hi) {
        size_t mid = lo + (hi - lo) / 2u;
        if (sorted[mid] < x) {
            lo = mid + 1u;
        } else {
            hi = mid;
        }
    }
    return lo;
}

/* exp(x) of the ground's Gaussians (x <= 0), two at a time: GNU C's vectors of two
 * doubles (GCC's and Clang's; SSE2 on x86-64, lowered to what another target has), each
 * lane IEEE double on its own, so a lane's result does not depend on the other's (a
 * `field` chunk 6 % faster than one bump at a time: docs/measurements.md).
 *
 * Table-driven (Tang's method): x = (32 m + j) ln2/32 + r with |r| <= ln2/64, so exp(x)
 * = 2^m 2^(j/32) exp(r), exp(r) by its Taylor polynomial of degree 6 (the next term is
 * below 2^-57 of it), times 2^m (exact: the result is a normal double). Within an ulp
 * of libm's exp (test_plant_c.py); one at a time it took three quarters of libm's time,
 * where libm's exp was a quarter of a `field` sweep's (docs/measurements.md). The
 * ground's sum is not numpy's to the bit anyway (its order, its cutoff). Below -708 it
 * is 0, against libm's at most 3.3e-308: nothing a bump adds (and 2^m stays a normal
 * double above it: m >= -1022 there with j >= 18). */
static const double two_to_j32[32] = {      /* 2^(j/32), correctly rounded (the test recomputes them) */
    0x1.0000000000000p+0, 0x1.059b0d3158574p+0, 0x1.0b5586cf9890fp+0, 0x1.11301d0125b51p+0,
    0x1.172b83c7d517bp+0, 0x1.1d4873168b9aap+0, 0x1.2387a6e756238p+0, 0x1.29e9df51fdee1p+0,
    0x1.306fe0a31b715p+0, 0x1.371a7373aa9cbp+0, 0x1.3dea64c123422p+0, 0x1.44e086061892dp+0,
    0x1.4bfdad5362a27p+0, 0x1.5342b569d4f82p+0, 0x1.5ab07dd485429p+0, 0x1.6247eb03a5585p+0,
    0x1.6a09e667f3bcdp+0, 0x1.71f75e8ec5f74p+0, 0x1.7a11473eb0187p+0, 0x1.82589994cce13p+0,
    0x1.8ace5422aa0dbp+0, 0x1.93737b0cdc5e5p+0, 0x1.9c49182a3f090p+0, 0x1.a5503b23e255dp+0,
    0x1.ae89f995ad3adp+0, 0x1.b7f76f2fb5e47p+0, 0x1.c199bdd85529cp+0, 0x1.cb720dcef9069p+0,
    0x1.d5818dcfba487p+0, 0x1.dfc97337b9b5fp+0, 0x1.ea4afa2a490dap+0, 0x1.f50765b6e4540p+0
};

typedef double v2d __attribute__((vector_size(16)));
typedef int64_t v2i __attribute__((vector_size(16)));      /* a lane's comparison: all ones or 0 */
typedef uint64_t v2u __attribute__((vector_size(16)));

static inline v2d ground_exp2(v2d x)
{
    const double inv_step = 0x1.71547652b82fep+5;       /* 32 / ln 2 */
    const double step_hi = 0x1.62e42ff000000p-6;        /* ln 2 / 32 to 32 bits: kd step_hi is exact */
    const double step_lo = -0x1.718432a1b0e26p-40;      /* ln 2 / 32 - step_hi */
    const double shift = 0x1.8p52;                      /* adding it rounds to an integer, k */
    v2d shifted = x * inv_step + shift;
    v2d kd = shifted - shift;
    v2d r = (x - kd * step_hi) - kd * step_lo;
    v2d r2 = r * r;                                     /* exp(r) - 1 in Estrin's order: a shorter chain */
    v2d q = (r + r2 * (1.0 / 2.0 + r * (1.0 / 6.0))) + (r2 * r2) * ((1.0 / 24.0 + r * (1.0 / 120.0)) + r2 * (1.0 / 720.0));
    v2u k, j, scale_bits;
    v2d t, y;
    memcpy(&k, &shifted, sizeof k);
    k = k - 0x4338000000000000u;                        /* shifted's bits are shift's plus k: k, two's complement */
    j = k & 31u;
    t = (v2d){two_to_j32[j[0]], two_to_j32[j[1]]};
    scale_bits = ((k - j) << 47) + ((uint64_t)1023 << 52);     /* 2^m: (m + 1023) << 52, as k - j = 32 m */
    memcpy(&y, &scale_bits, sizeof y);
    y = (t + t * q) * y;                                /* 2^(j/32) exp(r) in [2^-1/64, 2^(63/64)], times 2^m: exact */
    return (v2d)((v2i)y & ~(x < -708.0));               /* 0 below -708 (a NaN stays NaN: its comparison is false) */
}

void wmr_sim_ground_exp(size_t n, const double *x, double *y)
{
    size_t i;
    for (i = 0u; i < n; i += 2u) {
        v2d pair = {x[i], x[i + 1u < n ? i + 1u : i]};
        pair = ground_exp2(pair);
        y[i] = pair[0];
        if (i + 1u < n) {
            y[i + 1u] = pair[1];
        }
    }
}

/* sin and cos of one angle, the plant's own (every sin and cos of the plant: the
 * heading's at each RK4 stage, the rollers', the ramp's, the stage times'), where
 * libm's sincos was a quarter of a `paper` sweep's time (docs/measurements.md).
 * Within an ulp of libm's (test_plant_c.py); the plant is then numpy's to rounding, not
 * to the bit (test_plant_c.py holds it to 1e-12 a period).
 *
 * x = k pi/2 + r, |r| <= pi/4, k the nearest integer to x 2/pi (|x| <= 8e5: |k| < 2^19).
 * pi/2 is split into P1 and P2 of 33 bits each and P3 of 53, so k P1 and k P2 are
 * exact, x - k P1 is exact (Sterbenz), and r is carried as rh + rl (a two-sum), its
 * error about k 2^-121 (P3's rounding and k P3's). sin r and cos r by their Taylor
 * polynomials (through r^17 and r^16: the next terms are below 2^-62 and 2^-58 of the
 * result), the tail rl by the first-order terms, the 1 - r^2/2 of cos with its rounding
 * error added back. Beyond 8e5, infinities and NaN: libm's; below 2^-27, sin x = x
 * and cos x = 1 (libm's, as rounded). */
static void plant_sincos(double x, double *sin_x, double *cos_x)
{
    const double two_over_pi = 0x1.45f306dc9c883p-1;
    const double P1 = 0x1.921fb544p+0, P2 = 0x1.0b4611a6p-34, P3 = 0x1.3198a2e037073p-69;
    const double shift = 0x1.8p52;                      /* adding it rounds to an integer */
    const double S1 = -1.0 / 6.0, S2 = 1.0 / 120.0, S3 = -1.0 / 5040.0, S4 = 1.0 / 362880.0;
    const double S5 = -1.0 / 39916800.0, S6 = 1.0 / 6227020800.0, S7 = -1.0 / 1307674368000.0;
    const double S8 = 1.0 / 355687428096000.0;
    const double C2 = 1.0 / 24.0, C3 = -1.0 / 720.0, C4 = 1.0 / 40320.0, C5 = -1.0 / 3628800.0;
    const double C6 = 1.0 / 479001600.0, C7 = -1.0 / 87178291200.0, C8 = 1.0 / 20922789888000.0;
    double shifted, kd, a, b, hi, a1, b1, lo, rh, rl, z, z2, z4, ps, pc, hz, w, s, c;
    uint64_t bits;
    double ax = fabs(x);
    if (!(ax <= 8.0e5)) {
        *sin_x = sin(x);
        *cos_x = cos(x);
        return;
    }
    if (ax < 0x1p-27) {
        *sin_x = x;
        *cos_x = 1.0;
        return;
    }
    shifted = x * two_over_pi + shift;
    memcpy(&bits, &shifted, sizeof bits);
    kd = shifted - shift;
    a = x - kd * P1;                                    /* exact */
    b = -(kd * P2);                                     /* exact */
    hi = a + b;                                         /* two-sum: hi + lo = a + b exactly */
    a1 = hi - b;
    b1 = hi - a1;
    lo = ((a - a1) + (b - b1)) - kd * P3;
    rh = hi + lo;
    rl = (hi - rh) + lo;
    z = rh * rh;
    z2 = z * z;
    z4 = z2 * z2;                                       /* the polynomials in Estrin's order */
    ps = ((S1 + z * S2) + z2 * (S3 + z * S4)) + z4 * ((S5 + z * S6) + z2 * (S7 + z * S8));
    pc = ((C2 + z * C3) + z2 * (C4 + z * C5)) + z4 * ((C6 + z * C7) + z2 * C8);
    hz = 0.5 * z;
    s = rh + ((rh * z) * ps + (rl - hz * rl));
    w = 1.0 - hz;
    c = w + (((1.0 - w) - hz) + (z2 * pc - rh * rl));
    switch ((unsigned)(bits & 3u)) {                    /* the quadrant: k mod 4 */
    case 0u: *sin_x = s; *cos_x = c; break;
    case 1u: *sin_x = c; *cos_x = -s; break;
    case 2u: *sin_x = -s; *cos_x = -c; break;
    default: *sin_x = -c; *cos_x = s; break;
    }
}

void wmr_sim_sincos(double x, double *sin_x, double *cos_x)
{
    plant_sincos(x, sin_x, cos_x);
}

/* hypot(a, b) as sqrt(a^2 + b^2) where neither square can overflow or lose bits
 * (2^-480 <= |a|, |b| <= 2^480), the other where one of them is 0: within an ulp of
 * libm's (test_plant_c.py), where libm's was 4 % of a `paper` sweep. libm's elsewhere. */
static double plant_hypot(double a, double b)
{
    double fa = fabs(a), fb = fabs(b), big = fa > fb ? fa : fb, small = fa > fb ? fb : fa;
    if (big <= 0x1p480 && small >= 0x1p-480) {
        return sqrt(a * a + b * b);
    }
    if (small == 0.0) {
        return big;                                     /* |a| or |b|, as hypot's (NaN, infinity included) */
    }
    return hypot(a, b);
}

double wmr_sim_hypot(double a, double b)
{
    return plant_hypot(a, b);
}

/* The bumps near one wheel: those of the field within cutoff + near_margin of a centre
 * (x0, y0), by index, in the field's order; state NEAR_SCAN where more than NEAR_MAX are
 * (a dense field: the wheel scans the strip instead). */
#define NEAR_MAX 64
enum { NEAR_EMPTY = 0, NEAR_LIST = 1, NEAR_SCAN = 2 };
typedef struct {
    int state;
    double x0, y0;
    size_t count;
    uint32_t idx[NEAR_MAX];
} near_t;

/* List the bumps near (px, py) into nb. The radius is widened by a millionth, so that
 * rounding cannot leave out a bump a wheel within the margin must sum. */
static void list_near(const wmr_sim_disturbance_t *g, const double *cx, const double *cy, double px, double py,
                      near_t *nb)
{
    double reach = (g->cutoff + g->near_margin) * (1.0 + 1e-6);
    size_t i;
    nb->x0 = px;
    nb->y0 = py;
    nb->count = 0u;
    nb->state = NEAR_LIST;
    for (i = first_at_or_above(cx, g->bumps, px - reach); i < g->bumps && cx[i] <= px + reach; ++i) {
        double dx = px - cx[i], dy = py - cy[i];
        if (dx * dx + dy * dy > reach * reach) {
            continue;
        }
        if (nb->count == NEAR_MAX) {
            nb->state = NEAR_SCAN;
            return;
        }
        nb->idx[nb->count++] = (uint32_t)i;
    }
}

/* A wheel's sums over the bumps: where it is, what it sums over, and the two sums. */
typedef struct {
    const double *cx, *cy, *h;
    double px, py, cth, sth;
    double x_start, x_end, r2_max;          /* the strip |dx| <= cutoff and the disk r <= cutoff */
    double inv_w2, inv_two_w2;              /* multiplications in the sum: it is not numpy's to the bit anyway */
    double eu, cu;                          /* sums of e u and of e (u^2 / w^2 - 1) */
} wheel_sum_t;

/* Bumps a and b's terms (b's only where both) added to the sums where each is inside
 * the strip and the disk, a's then b's: the two bumps' terms side by side, each lane
 * the same operations, then added one bump at a time in the field's order, a bump
 * outside adding +0 (a sum that starts at +0 is never -0, so that changes no bit: the
 * same sums as one bump at a time). */
static inline void add_bumps(wheel_sum_t *w, size_t a, size_t b, int both)
{
    v2d cx = {w->cx[a], w->cx[b]}, cy = {w->cy[a], w->cy[b]}, h = {w->h[a], w->h[b]};
    v2d dx = w->px - cx, dy = w->py - cy;
    v2d r2 = dx * dx + dy * dy;
    v2i inside = ~((cx < w->x_start) | (cx > w->x_end) | (r2 > w->r2_max)) & (v2i){-1, both ? -1 : 0};
    v2d e = h * ground_exp2(-r2 * w->inv_two_w2);
    v2d u = dx * w->cth + dy * w->sth;
    v2d eu = (v2d)((v2i)(e * u) & inside);
    v2d cu = (v2d)((v2i)(e * (u * u * w->inv_w2 - 1.0)) & inside);
    w->eu += eu[0];
    w->cu += cu[0];
    w->eu += eu[1];
    w->cu += cu[1];
}

/* UnevenGround.slope_curvature for one wheel at (px, py), heading (cth, sth), over the
 * bumps within the cutoff radius only: a field's bumps come sorted by cx, so those of
 * the strip |dx| <= cutoff are found by bisection, and of them those with
 * dx^2 + dy^2 <= cutoff^2 are summed (cplant.ground_cutoff bounds what the others add).
 * With a near_margin, from the wheel's list of near bumps nb instead, made again where
 * the wheel has moved beyond the margin from where it was made: any bump within the
 * cutoff of the wheel is within cutoff + margin of the list's centre. */
static void slope_curvature(const wmr_sim_disturbance_t *g, size_t robot, double px, double py, double cth,
                            double sth, near_t *nb, double *slope, double *curv)
{
    size_t off = g->per_robot ? robot * g->bumps : 0u;
    wheel_sum_t w;
    size_t i;
    w.cx = g->cx + off;
    w.cy = g->cy + off;
    w.h = g->h + off;
    w.px = px;
    w.py = py;
    w.cth = cth;
    w.sth = sth;
    w.x_start = px - g->cutoff;
    w.x_end = px + g->cutoff;
    w.r2_max = g->cutoff * g->cutoff;
    w.inv_w2 = g->inv_w2;
    w.inv_two_w2 = g->inv_two_w2;
    w.eu = 0.0;
    w.cu = 0.0;
    if (g->near_margin > 0.0 && (nb->state == NEAR_EMPTY || (px - nb->x0) * (px - nb->x0) + (py - nb->y0) *
                                 (py - nb->y0) > g->near_margin * g->near_margin)) {
        list_near(g, w.cx, w.cy, px, py, nb);
    }
    if (g->near_margin > 0.0 && nb->state == NEAR_LIST) {
        for (i = 0u; i < nb->count; i += 2u) {
            int both = i + 1u < nb->count;
            add_bumps(&w, nb->idx[i], nb->idx[both ? i + 1u : i], both);
        }
    } else {
        for (i = first_at_or_above(w.cx, g->bumps, w.x_start); i < g->bumps && w.cx[i] <= w.x_end; i += 2u) {
            int both = i + 1u < g->bumps && w.cx[i + 1u] <= w.x_end;
            add_bumps(&w, i, both ? i + 1u : i, both);
        }
    }
    *slope = -w.eu * w.inv_w2;
    *curv = w.cu * w.inv_w2;
}

/* A stage's values shared by every term: cos and sin of the heading, sin t + cos t
 * (the same for every robot: computed once a period, see substep_times), and the time a
 * switching model (the caster's stick) is evaluated at: its piece's midpoint. */
typedef struct {
    double cth, sth, sin_cos_t, hold;
} stage_t;

static void disturbance(const wmr_sim_disturbance_t *dd, size_t robot, const stage_t *g, const double *s,
                        const robot_t *p, near_t *near, double *a, double *b)
{
    if (dd->kind == WMR_SIM_DIST_PAPER) {
        double w = dd->scale * g->sin_cos_t;
        *a = -(g->cth + g->sth) * w / p->m;
        *b = -w / p->inertia_c;
    } else if (dd->kind == WMR_SIM_DIST_OMNI) {
        /* sin(angle + phase) by the sum of angles: one sincos for numpy's two sins (the
         * same to rounding, not to the bit) */
        double angle = dd->rollers * s[7] / dd->r_caster;
        double sa, ca;
        plant_sincos(angle, &sa, &ca);
        *a = dd->amp_v * sa;
        *b = dd->amp_omega * (sa * dd->cos_phase + ca * dd->sin_phase);
    } else if (dd->kind == WMR_SIM_DIST_RAMP) {
        double rel = s[2] - dd->direction, sin_rel, cos_rel;
        plant_sincos(rel, &sin_rel, &cos_rel);
        *a = dd->g_sin * cos_rel;
        *b = -(p->m * dd->g_sin * p->d) * sin_rel / p->inertia_c;
    } else if (dd->kind == WMR_SIM_DIST_STICK) {
        int on = dd->t_on <= g->hold && g->hold < dd->t_on + dd->duration;
        *a = on ? dd->amp_v : 0.0;
        *b = on ? dd->amp_omega : 0.0;
    } else {
        double cth = g->cth, sth = g->sth;
        double sl, cl, sr, cr;
        slope_curvature(dd, robot, s[0] - p->b * sth, s[1] + p->b * cth, cth, sth, &near[0], &sl, &cl);
        slope_curvature(dd, robot, s[0] + p->b * sth, s[1] - p->b * cth, cth, sth, &near[1], &sr, &cr);
        *a = -9.81 * 0.5 * (sl + sr) - dd->impulse * s[3] * s[3] * 0.5 * (cl + cr);
        *b = -dd->k_omega * (sr - sl);
    }
}

/* Plant.derivative; cmd NULL holds v and omega. */
static void derivative(const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist, size_t ndist,
                       size_t robot, double sin_cos_t, double hold, const double *s, const double *cmd,
                       const robot_t *p, near_t *near, double *out)
{
    double dv = 0.0, dw = 0.0;
    stage_t g;
    size_t j;
    plant_sincos(s[2], &g.sth, &g.cth);
    g.sin_cos_t = sin_cos_t;
    g.hold = hold;
    if (cmd != NULL) {
        double tauL, tauR;
        actuator(act, s, cmd, p, &tauL, &tauR);
        dv = (tauL + tauR) * p->gain_v;
        dw = (tauR - tauL) * p->gain_omega;
        for (j = 0; j < ndist; ++j) {
            double a, b;
            disturbance(&dist[j], robot, &g, s, p, &near[2u * j], &a, &b);
            dv = dv + a;
            dw = dw + b;
        }
    }
    out[0] = s[3] * g.cth;
    out[1] = s[3] * g.sth;
    out[2] = s[4];
    out[3] = dv;
    out[4] = dw;
    out[5] = (s[3] - p->b * s[4]) / p->r;
    out[6] = (s[3] + p->b * s[4]) / p->r;
    out[7] = plant_hypot(s[3], s[4] * p->caster_offset);
}

/* Robot i's parameters from the parameter rows (m, d, r, b, J, caster offset) and the
 * gains derived from them. */
static robot_t robot_params(const double *params, size_t n, size_t i)
{
    robot_t p;
    p.m = params[0 * n + i];
    p.d = params[1 * n + i];
    p.r = params[2 * n + i];
    p.b = params[3 * n + i];
    p.J = params[4 * n + i];
    p.caster_offset = params[5 * n + i];
    p.gain_v = 1.0 / (p.m * p.r);
    p.inertia_c = p.J - p.m * (p.d * p.d);
    p.gain_omega = p.b / (p.inertia_c * p.r);
    return p;
}

/* sin t + cos t at a substep's stage times (its start, middle and end), and the time
 * its piece of the period holds a switching model at: the same for every robot
 * integrated with that many substeps in the period. */
typedef struct {
    double sin_cos[3], hold;
} substep_times_t;

/* Robots integrated side by side: their RK4 chains are independent, so the processor
 * overlaps one robot's derivative with the next's (each robot's operations are the same,
 * in the same order, as alone: the same bits). */
#define LANES 4

/* A lane's robot: its index, parameters, state, command and near-bump lists (each
 * ground model's two wheels). */
typedef struct {
    size_t i;
    robot_t p;
    double s[ROWS], cmd[4];
    near_t near[2 * WMR_SIM_MAX_DISTURBANCES];
} lane_t;

/* A lane's derivative at state x, stage time term sin_cos_t; held: the velocity is
 * held (no command). */
static void lane_derivative(const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist, size_t ndist,
                            lane_t *lane, double sin_cos_t, double hold, int held, const double *x, double *out)
{
    derivative(act, dist, ndist, lane->i, sin_cos_t, hold, x, held ? NULL : lane->cmd, &lane->p, lane->near, out);
}

/* One classical RK4 substep of length h at the times st on each lane's state (in
 * place); held: the velocity is held (no command). */
static void rk4_substep(const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist, size_t ndist,
                        const substep_times_t *st, double h, int held, lane_t *lane, int lanes)
{
    double k1[LANES][ROWS], k2[LANES][ROWS], k3[LANES][ROWS], k4[LANES][ROWS], tmp[LANES][ROWS];
    int q, l;
    for (l = 0; l < lanes; ++l) {
        lane_derivative(act, dist, ndist, &lane[l], st->sin_cos[0], st->hold, held, lane[l].s, k1[l]);
    }
    for (l = 0; l < lanes; ++l) {
        for (q = 0; q < ROWS; ++q) {
            tmp[l][q] = lane[l].s[q] + (h / 2.0) * k1[l][q];
        }
        lane_derivative(act, dist, ndist, &lane[l], st->sin_cos[1], st->hold, held, tmp[l], k2[l]);
    }
    for (l = 0; l < lanes; ++l) {
        for (q = 0; q < ROWS; ++q) {
            tmp[l][q] = lane[l].s[q] + (h / 2.0) * k2[l][q];
        }
        lane_derivative(act, dist, ndist, &lane[l], st->sin_cos[1], st->hold, held, tmp[l], k3[l]);
    }
    for (l = 0; l < lanes; ++l) {
        for (q = 0; q < ROWS; ++q) {
            tmp[l][q] = lane[l].s[q] + h * k3[l][q];
        }
        lane_derivative(act, dist, ndist, &lane[l], st->sin_cos[2], st->hold, held, tmp[l], k4[l]);
    }
    for (l = 0; l < lanes; ++l) {
        for (q = 0; q < ROWS; ++q) {
            lane[l].s[q] = lane[l].s[q] + (h / 6.0) * (k1[l][q] + 2.0 * k2[l][q] + 2.0 * k3[l][q] + k4[l][q]);
        }
    }
}

/* A piece of a period: the whole period k (whole 1: the times as numpy's plant makes
 * them, (k + j / substeps) Ts) or [a, b] between switch times (a + j h). */
typedef struct {
    int whole;
    long k;
    double Ts, a, b;
} piece_t;

/* The length of each of the piece's `substeps` substeps. */
static double substep_length(const piece_t *pc, int substeps)
{
    return pc->whole ? pc->Ts / (double)substeps : (pc->b - pc->a) / (double)substeps;
}

/* The times of substeps j0 .. j0 + count - 1 of the piece in `substeps`. */
static void substep_times(const piece_t *pc, int substeps, int j0, int count, substep_times_t *st)
{
    double h = substep_length(pc, substeps);
    double hold = pc->whole ? ((double)pc->k + 0.5) * pc->Ts : (pc->a + pc->b) / 2.0;
    int jj, q;
    for (jj = 0; jj < count; ++jj) {
        double t = pc->whole ? ((double)pc->k + (double)(j0 + jj) / (double)substeps) * pc->Ts
                             : pc->a + (double)(j0 + jj) * h;
        double stage[3];
        stage[0] = t;
        stage[1] = t + h / 2.0;
        stage[2] = t + h;
        st[jj].hold = hold;
        for (q = 0; q < 3; ++q) {
            double sin_t, cos_t;
            plant_sincos(stage[q], &sin_t, &cos_t);
            st[jj].sin_cos[q] = sin_t + cos_t;
        }
    }
}

/* The robots idx[0 .. lanes - 1] through `count` substeps of length h at the times st:
 * the period's first substeps when first (the velocity, if held, is set then). */
static void integrate_robots(size_t n, const size_t *idx, int lanes, double *state, const double *params,
                             const double *command, const double *velocity, int first, double h, int count,
                             const substep_times_t *st, const wmr_sim_actuator_t *act,
                             const wmr_sim_disturbance_t *dist, size_t ndist)
{
    lane_t lane[LANES];
    int j, q, l;
    for (l = 0; l < lanes; ++l) {
        size_t i = idx[l];
        lane[l].i = i;
        lane[l].p = robot_params(params, n, i);
        for (q = 0; q < ROWS; ++q) {
            lane[l].s[q] = state[(size_t)q * n + i];
        }
        if (velocity != NULL) {
            if (first) {
                lane[l].s[3] = velocity[i];
                lane[l].s[4] = velocity[n + i];
            }
        } else {
            for (q = 0; q < 4; ++q) {
                lane[l].cmd[q] = command[(size_t)q * n + i];
            }
        }
        for (q = 0; q < 2 * WMR_SIM_MAX_DISTURBANCES; ++q) {
            lane[l].near[q].state = NEAR_EMPTY;
        }
    }
    for (j = 0; j < count; ++j) {
        rk4_substep(act, dist, ndist, &st[j], h, velocity != NULL, lane, lanes);
    }
    for (l = 0; l < lanes; ++l) {
        for (q = 0; q < ROWS; ++q) {
            state[(size_t)q * n + idx[l]] = lane[l].s[q];
        }
    }
}

/* substep times are made for this many substeps at a time (the stack holds no more) */
#define TIMES_BLOCK 64
/* switch times of a period at most: the on and off of each caster stick */
#define MAX_SWITCHES (2 * WMR_SIM_MAX_DISTURBANCES)

/* The switch times strictly inside (start, end), ascending, each once, into t; their count. */
static size_t switches_inside(const wmr_sim_disturbance_t *dist, size_t ndist, double start, double end, double *t)
{
    size_t j, n = 0u, a, b;
    for (j = 0; j < ndist && j < WMR_SIM_MAX_DISTURBANCES; ++j) {
        double edge[2];
        int e;
        if (dist[j].kind != WMR_SIM_DIST_STICK) {
            continue;
        }
        edge[0] = dist[j].t_on;
        edge[1] = dist[j].t_on + dist[j].duration;
        for (e = 0; e < 2; ++e) {
            if (start < edge[e] && edge[e] < end) {
                t[n++] = edge[e];
            }
        }
    }
    for (a = 1u; a < n; ++a) {              /* insertion sort, then duplicates dropped */
        double x = t[a];
        for (b = a; b > 0u && t[b - 1u] > x; --b) {
            t[b] = t[b - 1u];
        }
        t[b] = x;
    }
    for (a = 0u, b = 0u; a < n; ++a) {
        if (b == 0u || t[a] != t[b - 1u]) {
            t[b++] = t[a];
        }
    }
    return b;
}

/* Every robot at its substeps through one piece of the period; first: the period's first. */
static void advance_piece(size_t n, double *state, const double *params, const double *command,
                          const double *velocity, int first, const piece_t *pc, const int *substeps,
                          const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist, size_t ndist)
{
    substep_times_t st[TIMES_BLOCK];
    int level = 0;                          /* the substeps of the robots done so far, ascending */
    size_t i;
    /* robots by their substeps, the fewest first: each count's substep times are made
     * once a piece, shared by its robots (a batch has a few counts: sim/plant.py) */
    for (;;) {
        int next = WMR_SIM_MAX_SUBSTEPS + 1, j0;
        double h;
        for (i = 0; i < n; ++i) {
            if (substeps[i] > level && substeps[i] < next) {
                next = substeps[i];
            }
        }
        if (next > WMR_SIM_MAX_SUBSTEPS) {
            return;
        }
        level = next;
        h = substep_length(pc, level);
        for (j0 = 0; j0 < level; j0 += TIMES_BLOCK) {
            int count = level - j0 < TIMES_BLOCK ? level - j0 : TIMES_BLOCK;
            size_t idx[LANES];              /* the next robots at this count, integrated together */
            int lanes = 0;
            substep_times(pc, level, j0, count, st);
            for (i = 0; i < n; ++i) {
                if (substeps[i] == level) {
                    idx[lanes++] = i;
                }
                if (lanes == LANES || (lanes > 0 && i + 1u == n)) {
                    integrate_robots(n, idx, lanes, state, params, command, velocity, first && j0 == 0, h, count,
                                     st, act, dist, ndist);
                    lanes = 0;
                }
            }
        }
    }
}

void wmr_sim_advance(size_t n, double *state, const double *params, const double *command,
                     const double *velocity, long k, double Ts, const int *substeps,
                     const wmr_sim_actuator_t *act, const wmr_sim_disturbance_t *dist, size_t ndist)
{
    double inside[MAX_SWITCHES];
    double start = (double)k * Ts, end = (double)(k + 1) * Ts;
    size_t i, m, count;
    piece_t pc;
    if (ndist > WMR_SIM_MAX_DISTURBANCES) {
        return;                             /* refused by the caller (cplant.py) */
    }
    for (i = 0; i < n; ++i) {
        if (substeps[i] < 1 || substeps[i] > WMR_SIM_MAX_SUBSTEPS) {
            return;                         /* refused by the caller (cplant.py) */
        }
    }
    pc.k = k;
    pc.Ts = Ts;
    count = switches_inside(dist, ndist, start, end, inside);
    if (count == 0u) {
        pc.whole = 1;
        pc.a = start;
        pc.b = end;
        advance_piece(n, state, params, command, velocity, 1, &pc, substeps, act, dist, ndist);
        return;
    }
    /* cut at the switches (sim/plant.py _pieces): each piece at each robot's substeps */
    pc.whole = 0;
    for (m = 0; m <= count; ++m) {
        pc.a = m == 0u ? start : inside[m - 1u];
        pc.b = m == count ? end : inside[m];
        advance_piece(n, state, params, command, velocity, m == 0u, &pc, substeps, act, dist, ndist);
    }
}
