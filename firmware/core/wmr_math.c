/* wmr_math: see wmr_math.h. Each function mirrors its namesake in
 * host/wmrtrack/numerics.py operation for operation. */
#include "wmr_math.h"

#include "wmr.h"    /* wmr_whole_steps is public: the application counts its periods with it */
#include "wmr_constants.h"

int32_t wmr_round_half_away(float y)
{
    float t;
    if (!(wmr_absf(y) < WMR_ROUND_LIMIT)) {
        return 0;
    }
    t = y + ((y >= 0.0f) ? WMR_HALF : -WMR_HALF);
    return (int32_t)t;
}

static float sin_poly(float r)
{
    float r2 = r * r;
    return r + r * r2 * (WMR_S3 + r2 * (WMR_S5 + r2 * (WMR_S7 + r2 * WMR_S9)));
}

static float cos_poly(float r)
{
    float r2 = r * r;
    return WMR_ONE + r2 * (WMR_C2 + r2 * (WMR_C4 + r2 * (WMR_C6 + r2 * (WMR_C8 + r2 * WMR_C10))));
}

void wmr_sincosf(float x, float *s, float *c)
{
    int32_t n = wmr_round_half_away(x * WMR_TWO_OVER_PI_F);
    float nf = (float)n;
    float r = x - nf * WMR_HP1_F - nf * WMR_HP2_F - nf * WMR_HP3_F;
    uint32_t q = (uint32_t)n & 3u;
    float sp = sin_poly(r);
    float cp = cos_poly(r);
    switch (q) {
    case 0u: *s = sp; *c = cp; break;
    case 1u: *s = cp; *c = -sp; break;
    case 2u: *s = -sp; *c = -cp; break;
    default: *s = -cp; *c = sp; break;
    }
}

static float atan_unit(float t)
{
    float t2;
    float p;
    t = t / (WMR_ONE + wmr_sqrtf(WMR_ONE + t * t));
    t = t / (WMR_ONE + wmr_sqrtf(WMR_ONE + t * t));
    t2 = t * t;
    p = t + t * t2 * (WMR_A3 + t2 * (WMR_A5 + t2 * (WMR_A7 + t2 * WMR_A9)));
    return WMR_FOUR * p;
}

float wmr_atanf(float x)
{
    float a = wmr_absf(x);
    int inv = a > WMR_ONE;
    float r = atan_unit(inv ? WMR_ONE / a : a);
    r = inv ? WMR_HALF_PI_F - r : r;
    return (x < WMR_ZERO) ? -r : r;
}

float wmr_atan2f(float y, float x)
{
    float ax = wmr_absf(x);
    float ay = wmr_absf(y);
    int swap = ay > ax;
    float num = swap ? ax : ay;
    float den = swap ? ay : ax;
    float q = (den > WMR_ZERO) ? num / den : WMR_ZERO;
    float a = atan_unit(q);
    a = swap ? WMR_HALF_PI_F - a : a;
    a = (x < WMR_ZERO) ? WMR_PI_F - a : a;
    return (y < WMR_ZERO) ? -a : a;
}

static float log2_pos(float x)
{
    int sub = x < WMR_FLT_MIN;
    uint32_t bits;
    int32_t e;
    float m;
    float s;
    float s2;
    float ln_m;
    x = sub ? x * WMR_TWO_POW_24 : x;
    bits = wmr_to_bits(x);
    e = (int32_t)((bits >> 23) & 0xFFu) - 127 - (sub ? 24 : 0);
    m = wmr_from_bits((bits & 0x7FFFFFu) | 0x3F800000u);
    if (m > WMR_SQRT2_F) {
        m = m * WMR_HALF;
        e = e + 1;
    }
    s = (m - WMR_ONE) / (m + WMR_ONE);
    s2 = s * s;
    ln_m = WMR_TWO * s * (WMR_ONE + s2 * (WMR_L3 + s2 * (WMR_L5 + s2 * (WMR_L7 + s2 * WMR_L9))));
    return (float)e + ln_m * WMR_LOG2E_F;
}

static float two_pow_int(int32_t n)
{
    return wmr_from_bits((uint32_t)(n + 127) << 23);
}

static float exp2_range(float y)
{
    int32_t n = wmr_round_half_away(y);
    float g = (y - (float)n) * WMR_LN2_F;
    float p = WMR_ONE + g * (WMR_ONE + g * (WMR_E2 + g * (WMR_E3 + g * (WMR_E4 + g * (WMR_E5
              + g * (WMR_E6 + g * (WMR_E7 + g * WMR_E8)))))));
    /* arithmetic shift of a negative value is implementation-defined in C99; floor(n/2)
     * written portably */
    int32_t n1 = (n >= 0) ? n / 2 : -((1 - n) / 2);
    return p * two_pow_int(n1) * two_pow_int(n - n1);
}

float wmr_powf(float x, float p)
{
    if (p == WMR_HALF) {
        return wmr_sqrtf(x);
    }
    if (!(x > WMR_ZERO)) {
        return WMR_ZERO;
    }
    return exp2_range(p * log2_pos(x));
}

static float reduce_two_pi(float a, int32_t n)
{
    float nf = (float)n;
    return a - nf * WMR_TP1_F - nf * WMR_TP2_F - nf * WMR_TP3_F;
}

float wmr_wrapf(float a)
{
    int32_t n = wmr_round_half_away(a * WMR_INV_TWO_PI_F);
    float r = reduce_two_pi(a, n);
    n = n + ((r > WMR_PI_F) ? 1 : 0) - ((r <= -WMR_PI_F) ? 1 : 0);
    return reduce_two_pi(a, n);
}

float wmr_wrap_nearf(float a)
{
    int32_t n;
    if (!(wmr_absf(a) <= WMR_TWO_PI_F)) {
        return wmr_wrapf(a);
    }
    n = ((a > WMR_PI_F) ? 1 : 0) - ((a <= -WMR_PI_F) ? 1 : 0);
    /* no turn: a itself, the bits reduce_two_pi(a, 0) gives (a - 0 - 0 - 0) */
    return (n == 0) ? a : reduce_two_pi(a, n);
}

float wmr_trunc_nonnegf(float x)
{
    return (float)(int32_t)x;
}

uint32_t wmr_whole_steps(float x)
{
    float y = x + 0.5f;
    int32_t n;
    if (!(y < 1073741824.0f)) {
        return 1073741824u;
    }
    n = (int32_t)wmr_trunc_nonnegf(y);
    return (n < 1) ? 1u : (uint32_t)n;
}
