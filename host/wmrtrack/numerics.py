"""The two numeric modes of the golden model (F64, the paper's reading with numpy's libm;
F32, IEEE single precision in the C core's operation order), and the project's own
float32 sin, cos, atan, atan2, pow and wrap, made of + - * /, sqrt and exact integer
operations so that the Cortex-M4F reproduces them bit for bit. docs/numerics.md ("The
golden model's float32 functions") has their methods, domains and errors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

F32 = np.float32
I32 = np.int32
U32 = np.uint32

#: largest |measured theta| (rad) the controller accepts; keeps ``wrap`` exact.
THETA_DOMAIN = 65536.0


def _c(x: float) -> np.float32:
    """A float32 constant, rounded once from its float64 value (as a C `f` literal)."""
    return F32(x)


# --- float32 constants (each rounded once) ------------------------------------------
PI_F = _c(np.pi)
TWO_PI_F = _c(2.0 * np.pi)
HALF_PI_F = _c(np.pi / 2.0)
TWO_OVER_PI_F = _c(2.0 / np.pi)
INV_TWO_PI_F = _c(1.0 / (2.0 * np.pi))
# pi/2 = HP1 + HP2 + HP3; HP1 = 201/128 has 8 significant bits.
HP1_F = _c(1.5703125)
HP2_F = _c(np.pi / 2.0 - 1.5703125)
HP3_F = _c(np.pi / 2.0 - 1.5703125 - float(HP2_F))
# 2 pi = TP1 + TP2 + TP3; TP1 = 201/32 has 8 significant bits.
TP1_F = _c(6.28125)
TP2_F = _c(2.0 * np.pi - 6.28125)
TP3_F = _c(2.0 * np.pi - 6.28125 - float(TP2_F))
SQRT2_F = _c(np.sqrt(2.0))
LOG2E_F = _c(1.0 / np.log(2.0))
LN2_F = _c(np.log(2.0))
# Taylor coefficients.
S3, S5, S7, S9 = (_c(-1 / 6), _c(1 / 120), _c(-1 / 5040), _c(1 / 362880))
C2, C4, C6, C8, C10 = (_c(-0.5), _c(1 / 24), _c(-1 / 720), _c(1 / 40320), _c(-1 / 3628800))
A3, A5, A7, A9 = (_c(-1 / 3), _c(1 / 5), _c(-1 / 7), _c(1 / 9))
L3, L5, L7, L9 = (_c(1 / 3), _c(1 / 5), _c(1 / 7), _c(1 / 9))
E2, E3, E4, E5, E6, E7, E8 = (_c(1 / 2), _c(1 / 6), _c(1 / 24), _c(1 / 120),
                              _c(1 / 720), _c(1 / 5040), _c(1 / 40320))
ZERO, HALF, ONE, TWO, FOUR = _c(0.0), _c(0.5), _c(1.0), _c(2.0), _c(4.0)
DEG_TO_RAD_F = _c(np.pi / 180.0)
MILLI_F = _c(0.001)
# MPU-9150 gyro sensitivities, LSB per deg/s, by full-scale range
GYRO_LSB_250_F, GYRO_LSB_500_F, GYRO_LSB_1000_F, GYRO_LSB_2000_F = _c(131.0), _c(65.5), _c(32.8), _c(16.4)
#: |omegar Ts| below which the reference advances along a straight segment
STRAIGHT_LIMIT = 1e-6
STRAIGHT_LIMIT_F = _c(STRAIGHT_LIMIT)
THETA_DOMAIN_F = _c(THETA_DOMAIN)
TWO_POW_24 = _c(16777216.0)
FLT_MIN = _c(np.finfo(np.float32).tiny)
ROUND_LIMIT = _c(8388608.0)  # 2**23: beyond it a float32 is already an integer


def round_half_away_f32(y: np.ndarray) -> np.ndarray:
    """Nearest integer, ties away from zero, as int32: ``(int32_t)(y + copysignf(0.5f, y))``.

    Values with |y| >= 2**23 (and NaN) give 0 instead of an undefined C conversion.
    """
    ok = np.abs(y) < ROUND_LIMIT
    t = y + np.where(y >= ZERO, HALF, -HALF)
    return np.where(ok, np.where(ok, t, ZERO).astype(I32), I32(0))


def _sin_poly(r: np.ndarray) -> np.ndarray:
    r2 = r * r
    return r + r * r2 * (S3 + r2 * (S5 + r2 * (S7 + r2 * S9)))


def _cos_poly(r: np.ndarray) -> np.ndarray:
    r2 = r * r
    return ONE + r2 * (C2 + r2 * (C4 + r2 * (C6 + r2 * (C8 + r2 * C10))))


def _reduce_half_pi(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x = n*pi/2 + r, |r| <~ pi/4; returns (r, n mod 4)."""
    n = round_half_away_f32(x * TWO_OVER_PI_F)
    nf = n.astype(F32)
    r = x - nf * HP1_F - nf * HP2_F - nf * HP3_F
    return r, n.astype(U32) & U32(3)


def sincos_f32(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sin x, cos x) in float32, sharing one reduction."""
    r, q = _reduce_half_pi(x)
    s, c = _sin_poly(r), _cos_poly(r)
    sin = np.where(q == 0, s, np.where(q == 1, c, np.where(q == 2, -s, -c)))
    cos = np.where(q == 0, c, np.where(q == 1, -s, np.where(q == 2, -c, s)))
    return sin, cos


def sin_f32(x: np.ndarray) -> np.ndarray:
    return sincos_f32(x)[0]


def cos_f32(x: np.ndarray) -> np.ndarray:
    return sincos_f32(x)[1]


def _atan_unit(t: np.ndarray) -> np.ndarray:
    """atan(t) for 0 <= t <= 1."""
    t = t / (ONE + np.sqrt(ONE + t * t))
    t = t / (ONE + np.sqrt(ONE + t * t))
    t2 = t * t
    p = t + t * t2 * (A3 + t2 * (A5 + t2 * (A7 + t2 * A9)))
    return FOUR * p


def atan_f32(x: np.ndarray) -> np.ndarray:
    a = np.abs(x)
    inv = a > ONE
    with np.errstate(divide="ignore"):
        t = np.where(inv, ONE / np.where(inv, a, ONE), a)
    r = _atan_unit(t)
    r = np.where(inv, HALF_PI_F - r, r)
    return np.where(x < ZERO, -r, r)


def atan2_f32(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    ax, ay = np.abs(x), np.abs(y)
    swap = ay > ax
    num = np.where(swap, ax, ay)
    den = np.where(swap, ay, ax)
    q = np.where(den > ZERO, num / np.where(den > ZERO, den, ONE), ZERO)
    a = _atan_unit(q)
    a = np.where(swap, HALF_PI_F - a, a)
    a = np.where(x < ZERO, PI_F - a, a)
    return np.where(y < ZERO, -a, a)


def _log2_f32(x: np.ndarray) -> np.ndarray:
    """log2(x) for finite x > 0 (subnormals included)."""
    sub = x < FLT_MIN
    x = np.where(sub, x * TWO_POW_24, x)
    bits = x.view(U32)
    e = ((bits >> U32(23)) & U32(0xFF)).astype(I32) - I32(127) - np.where(sub, I32(24), I32(0))
    m = ((bits & U32(0x7FFFFF)) | U32(0x3F800000)).view(F32)
    big = m > SQRT2_F
    m = np.where(big, m * HALF, m)
    e = e + np.where(big, I32(1), I32(0))
    s = (m - ONE) / (m + ONE)
    s2 = s * s
    ln_m = TWO * s * (ONE + s2 * (L3 + s2 * (L5 + s2 * (L7 + s2 * L9))))
    return e.astype(F32) + ln_m * LOG2E_F


def _two_pow_int(n: np.ndarray) -> np.ndarray:
    """2**n as float32 for int32 n in [-126, 127], built from the exponent bits."""
    return ((n + I32(127)).astype(U32) << U32(23)).view(F32)


def _exp2_f32(y: np.ndarray) -> np.ndarray:
    """2**y for -150 < y < 128."""
    n = round_half_away_f32(y)
    g = (y - n.astype(F32)) * LN2_F
    p = ONE + g * (ONE + g * (E2 + g * (E3 + g * (E4 + g * (E5 + g * (E6 + g * (E7 + g * E8)))))))
    n1 = n >> I32(1)
    return p * _two_pow_int(n1) * _two_pow_int(n - n1)


def pow_f32(x: np.ndarray, p: np.float32) -> np.ndarray:
    """x**p for x >= 0 and 0 < p <= 1 (the fal exponent)."""
    if p == HALF:
        return np.sqrt(x)
    pos = x > ZERO
    safe = np.where(pos, x, ONE)
    return np.where(pos, _exp2_f32(p * _log2_f32(safe)), ZERO)


def _reduce_two_pi(a: np.ndarray, n: np.ndarray) -> np.ndarray:
    nf = n.astype(F32)
    return a - nf * TP1_F - nf * TP2_F - nf * TP3_F


def wrap_f32(a: np.ndarray) -> np.ndarray:
    """Angle to (-pi_f, pi_f]: a - n 2pi with the nearest n, corrected by one turn when
    rounding left the result just outside (the correction re-reduces with the
    three-part constant instead of adding float32(2 pi), which is 1.7e-7 off)."""
    n = round_half_away_f32(a * INV_TWO_PI_F)
    r = _reduce_two_pi(a, n)
    n = n + np.where(r > PI_F, I32(1), I32(0)) - np.where(r <= -PI_F, I32(1), I32(0))
    return _reduce_two_pi(a, n)


def wrap_near_f32(a: np.ndarray) -> np.ndarray:
    """wrap_f32 for an angle at most a turn outside the range (|a| <= 2 pi_f: the
    difference of two wrapped angles, a wrapped angle plus one step's turn), with the
    turn chosen by comparison instead of a rounded division; beyond that, wrap_f32.
    The result is in (-pi_f, pi_f] either way; it may differ from wrap_f32's at the
    ends of the range (wrap_f32 takes pi_f to -pi_f + 2.4e-7, this keeps pi_f)."""
    n = np.where(a > PI_F, I32(1), I32(0)) - np.where(a <= -PI_F, I32(1), I32(0))
    near = _reduce_two_pi(a, n)
    return np.where(np.abs(a) <= TWO_PI_F, near, wrap_f32(a))


def wrap_f64(a: np.ndarray) -> np.ndarray:
    """Angle to (-pi, pi] in float64."""
    r = np.remainder(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(r <= -np.pi, r + 2.0 * np.pi, r)


def whole_steps(num: "Numerics", x) -> int:
    """Nearest whole number (>= 1) of control periods to x > 0, ties up, in the mode's
    arithmetic: (int32_t)(x + 0.5), capped at 2^30 so that no conversion overflows."""
    y = num.arr(x) + num.c(0.5)
    if not bool(y[0] < num.c(1073741824.0)):
        return 1 << 30
    return max(1, int(num.trunc_nonneg(y)[0]))


def _sincos_f64(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.sin(x), np.cos(x)


def _pow_f64(x: np.ndarray, p: np.float64) -> np.ndarray:
    return np.power(x, p)


@dataclass(frozen=True)
class Numerics:
    """One numeric mode: dtype, constant rounding and the elementwise functions."""

    name: str
    dtype: type
    sincos: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    atan: Callable[[np.ndarray], np.ndarray]
    atan2: Callable[[np.ndarray, np.ndarray], np.ndarray]
    pow: Callable[[np.ndarray, object], np.ndarray]
    wrap: Callable[[np.ndarray], np.ndarray]
    wrap_near: Callable[[np.ndarray], np.ndarray]      # wrap for |a| <= 2 pi (faster in float32)

    def c(self, x: float):
        """A constant of this mode (float32: rounded once from float64)."""
        return self.dtype(x)

    def arr(self, x) -> np.ndarray:
        """Values as a 1-d array of this mode's dtype (rounded once)."""
        return np.atleast_1d(np.asarray(x, dtype=self.dtype))

    def sin(self, x: np.ndarray) -> np.ndarray:
        return self.sincos(x)[0]

    def cos(self, x: np.ndarray) -> np.ndarray:
        return self.sincos(x)[1]

    def sqrt(self, x: np.ndarray) -> np.ndarray:
        return np.sqrt(x)

    def sign(self, x: np.ndarray) -> np.ndarray:
        """sign with sign(0) = 0 (and sign(NaN) = 0, as (x > 0) - (x < 0) in C)."""
        one, zero = self.dtype(1.0), self.dtype(0.0)
        return np.where(x > zero, one, np.where(x < zero, -one, zero))

    def trunc_nonneg(self, x: np.ndarray) -> np.ndarray:
        """Integer part of x >= 0 (x < 2**31) as this dtype: ``(float)(int32_t)x``."""
        return x.astype(np.int64 if self.dtype is np.float64 else np.int32).astype(self.dtype)


F64_MODE = Numerics("f64", np.float64, _sincos_f64, np.arctan, np.arctan2, _pow_f64, wrap_f64, wrap_f64)
F32_MODE = Numerics("f32", np.float32, sincos_f32, atan_f32, atan2_f32, pow_f32, wrap_f32, wrap_near_f32)

MODES = {"f64": F64_MODE, "f32": F32_MODE}


def numerics(name: str) -> Numerics:
    try:
        return MODES[name]
    except KeyError:
        raise ValueError(f"unknown numeric mode {name!r}; expected one of {sorted(MODES)}") from None
