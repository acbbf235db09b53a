/* wmr_math: the project's own float32 math, bit-identical to the float32 golden model
 * (host/wmrtrack/numerics.py, which documents the methods and their measured
 * maximum errors). Made only of + - * /, sqrt (one correctly rounded instruction on
 * Cortex-M4F and x86-64, with -fno-math-errno) and exact integer/bit operations:
 * no libm, no double. Every expression is written in the golden model's order.
 *
 * Domains: wmr_sincosf exact reduction for |x| < 2^16 * pi/2; wmr_wrapf for
 * |a| < 2^16 * 2 pi. Outside them the results are finite but inaccurate, and no
 * undefined float->int conversion is ever made. */
#ifndef WMR_MATH_H
#define WMR_MATH_H

#include <stdint.h>

typedef union {
    float f;
    uint32_t u;
} wmr_bits_t;

static inline float wmr_from_bits(uint32_t u)
{
    wmr_bits_t b;
    b.u = u;
    return b.f;
}

static inline uint32_t wmr_to_bits(float f)
{
    wmr_bits_t b;
    b.f = f;
    return b.u;
}

/* |x| with the sign bit cleared (so |-0| = +0, as numpy's abs): one instruction
 * (vabs.f32, which clears the sign bit whatever x holds, NaN included; andps on
 * x86-64), where the integer mask took three (the value moved to a core register and
 * back); __builtin_ so that -ffreestanding keeps it a builtin. */
static inline float wmr_absf(float x)
{
    return __builtin_fabsf(x);
}

/* sign(x): 1, -1, or 0 for 0 and NaN (as (x > 0) - (x < 0)). */
static inline float wmr_signf(float x)
{
    return (x > 0.0f) ? 1.0f : ((x < 0.0f) ? -1.0f : 0.0f);
}

/* Correctly rounded square root: one instruction (vsqrt.f32, sqrtss) with
 * -fno-math-errno; __builtin_ so that -ffreestanding keeps it a builtin. */
static inline float wmr_sqrtf(float x)
{
    return __builtin_sqrtf(x);
}

/* 1 when x is neither infinite nor NaN (exponent bits not all ones). */
static inline int wmr_isfinitef(float x)
{
    return (wmr_to_bits(x) & 0x7F800000u) != 0x7F800000u;
}

/* Nearest integer, ties away from zero: (int32_t)(y + copysign(0.5, y)); 0 when
 * |y| >= 2^23 or y is NaN. */
int32_t wmr_round_half_away(float y);

/* sin x and cos x from one Cody-Waite reduction by pi/2 and degree 9/10 Taylor
 * polynomials on |r| <= pi/4. Max error 8.4e-8 on [-pi, pi]. */
void wmr_sincosf(float x, float *s, float *c);

/* atan x, any float32: max error 2.5e-7. */
float wmr_atanf(float x);

/* atan2(y, x) in (-pi_f, pi_f]; atan2(+-0, x < 0) = +pi_f, atan2(0, 0) = 0. */
float wmr_atan2f(float y, float x);

/* x^p for x >= 0, 0 < p <= 1: sqrt when p == 0.5 (exact), else exp2(p log2 x),
 * relative error <= 1.6e-6 for x in [1e-6, 1e6]. */
float wmr_powf(float x, float p);

/* Angle to (-pi_f, pi_f], pi_f = float32(pi). */
float wmr_wrapf(float a);

/* wmr_wrapf for |a| <= 2 pi_f (a difference of wrapped angles, a wrapped angle plus a
 * step's turn): the turn chosen by comparison; beyond, wmr_wrapf. In (-pi_f, pi_f]. */
float wmr_wrap_nearf(float a);

/* Integer part of x >= 0 (x < 2^31): (float)(int32_t)x. */
float wmr_trunc_nonnegf(float x);

#endif /* WMR_MATH_H */
