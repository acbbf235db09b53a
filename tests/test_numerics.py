"""The float32 math of the golden model against float64 on dense grids.

The bounds asserted here are the documented maximum errors (README, numerics.py); the
values measured when they were set are in the comments. A change of the
approximations that worsens them fails here.
"""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from wmrtrack import numerics as nm

F = np.float32


def grid(lo, hi, n):
    return np.linspace(lo, hi, n).astype(F)


def err(approx, exact):
    return float(np.max(np.abs(approx.astype(float) - exact)))


def test_sin_cos_max_error():
    x = grid(-np.pi, np.pi, 2_000_001)
    s, c = nm.sincos_f32(x)
    # measured 7.8e-8 and 8.4e-8: under one float32 ulp of 1 (1.19e-7)
    assert err(s, np.sin(x.astype(float))) < 1.0e-7
    assert err(c, np.cos(x.astype(float))) < 1.0e-7
    x = grid(-1000.0, 1000.0, 2_000_001)
    s, c = nm.sincos_f32(x)
    # beyond +-pi the reduction error grows with |x|; measured 8.3e-8 on +-100
    assert err(s, np.sin(x.astype(float))) < 2.0e-7
    assert err(c, np.cos(x.astype(float))) < 2.0e-7


def test_atan_max_error():
    x = grid(-30.0, 30.0, 2_000_001)
    assert err(nm.atan_f32(x), np.arctan(x.astype(float))) < 3.0e-7   # measured 2.5e-7
    x = (F(10.0) ** grid(-30, 30, 200_001)).astype(F)
    assert err(nm.atan_f32(x), np.arctan(x.astype(float))) < 3.0e-7   # measured 2.0e-7
    assert nm.atan_f32(np.array([np.inf, -np.inf], F)).tolist() == [nm.HALF_PI_F, -nm.HALF_PI_F]


@pytest.mark.parametrize("radius", [1e-3, 1.0, 1e3])
def test_atan2_max_error(radius):
    th = np.linspace(-np.pi, np.pi, 1_000_001)
    y, x = (radius * np.sin(th)).astype(F), (radius * np.cos(th)).astype(F)
    exact = np.arctan2(y.astype(float), x.astype(float))
    assert err(nm.atan2_f32(y, x), exact) < 4.5e-7   # measured 3.9e-7


def test_atan2_conventions():
    z, one = F(0.0), F(1.0)
    a = nm.atan2_f32(np.array([z, -z, z, one, -one], F), np.array([z, -one, -one, z, z], F))
    # atan2(0, 0) = 0; both signed zeros on the negative x axis give +pi_f: range (-pi, pi]
    assert a.tolist() == [0.0, nm.PI_F, nm.PI_F, nm.HALF_PI_F, -nm.HALF_PI_F]


@pytest.mark.parametrize("p, bound", [(0.5, 0.0), (0.3, 6e-7), (0.7, 1.2e-6), (0.9, 1.6e-6)])
def test_pow_max_relative_error(p, bound):
    x = (F(10.0) ** grid(-6, 6, 200_001)).astype(F)
    got = nm.pow_f32(x, F(p)).astype(float)
    exact = np.power(x.astype(float), float(F(p)))
    rel = np.abs(got - exact) / exact
    if p == 0.5:
        # sqrt: correctly rounded, so within half an ulp
        assert np.array_equal(got, np.sqrt(x).astype(float))
    else:
        # exp2(p log2 x): the error of p log2 x (|.| <= 18 here) is amplified by ln 2;
        # measured 4.2e-7, 8.0e-7, 1.25e-6
        assert rel.max() < bound
    assert nm.pow_f32(np.array([0.0], F), F(p))[0] == 0.0


def test_wrap_range_and_error():
    a = grid(-1000.0, 1000.0, 2_000_001)
    w = nm.wrap_f32(a)
    assert w.min() > -nm.PI_F and w.max() <= nm.PI_F
    # same angle: sin and cos agree within the reduction error (measured 1.3e-7)
    assert err(np.sin(w.astype(float)), np.sin(a.astype(float))) < 2.5e-7
    # the interval ends: pi_f = float32(pi) is 8.7e-8 above pi, so it wraps to just
    # above -pi; every result stays in (-pi_f, pi_f] and congruent to its input
    edge = np.array([nm.PI_F, -nm.PI_F, np.nextafter(nm.PI_F, F(4)), F(3.1415925), F(0.0), F(-0.0)], F)
    got = nm.wrap_f32(edge)
    assert np.all(got > -nm.PI_F) and np.all(got <= nm.PI_F)
    turns = (edge.astype(float) - got.astype(float)) / (2 * np.pi)
    assert np.max(np.abs(turns - np.round(turns))) < 1e-7
    assert got[3] == F(3.1415925) and got[4] == 0.0


def test_wrap_f64_range():
    a = np.linspace(-1000, 1000, 100_001)
    w = nm.wrap_f64(a)
    assert w.min() > -np.pi and w.max() <= np.pi
    assert np.max(np.abs(np.sin(w) - np.sin(a))) < 1e-12
    assert nm.wrap_f64(np.array([np.pi, -np.pi]))[1] == np.pi


#: the one float32 where y + 0.5 rounds up across an integer: 0.5 - 2^-25 + 0.5 is a tie
#: between 1 - 2^-24 and 1, and ties go to even (1.0); every other |y| < 2^23 rounds exactly
ROUNDING_EXCEPTION = float(np.nextafter(F(0.5), F(0)))


def exact_round_half_away(y: float) -> int:
    return int(np.sign(y) * np.floor(abs(y) + 0.5))


@given(st.one_of(st.floats(-(2.0**23), 2.0**23, width=32, exclude_min=True, exclude_max=True),
                 st.sampled_from([8388607.5, -8388607.5, 8388607.0, 4194303.5, 0.5, -0.5, 1.5, 2.5,
                                  ROUNDING_EXCEPTION, -ROUNDING_EXCEPTION])))
def test_round_half_away_matches_exact_rounding(y):
    got = int(nm.round_half_away_f32(np.array([y], F))[0])
    if abs(y) == ROUNDING_EXCEPTION:
        assert got == int(np.sign(y))          # exact rounding would give 0
    else:
        assert got == exact_round_half_away(y), y


def test_round_half_away_stops_exactly_at_its_documented_limit():
    """Below 2^23 float32 has halves and the sum y + 0.5 is exact; from 2^23 on the
    spacing is 1 and y + 0.5 rounds to even, so 8388609 would come out 8388610: the limit
    is where the function gives 0 instead (ROUND_LIMIT = 2^23, not 2^24)."""
    assert nm.ROUND_LIMIT == F(2.0**23)
    below = np.array([8388607.5, -8388607.5, 8388607.0], F)
    assert nm.round_half_away_f32(below).tolist() == [8388608, -8388608, 8388607]
    at_and_above = np.array([2.0**23, 8388609.0, -8388609.0, 2.0**24 - 1], F)
    assert nm.round_half_away_f32(at_and_above).tolist() == [0, 0, 0, 0]
    # and the reason: one of those, rounded the same way, would be off by one
    assert int((F(8388609.0) + F(0.5)).astype(np.int64)) == 8388610


def test_round_half_away_out_of_range_is_zero():
    y = np.array([np.nan, np.inf, -np.inf, 2.0**24, -(2.0**30)], F)
    assert nm.round_half_away_f32(y).tolist() == [0, 0, 0, 0, 0]


def test_constants_are_float32_of_their_double():
    assert nm.PI_F == F(np.pi) and nm.PI_F.dtype == np.float32
    # the Cody-Waite parts add up to pi/2 and 2 pi far beyond float32 precision
    assert abs(float(nm.HP1_F) + float(nm.HP2_F) + float(nm.HP3_F) - np.pi / 2) < 1e-14
    assert abs(float(nm.TP1_F) + float(nm.TP2_F) + float(nm.TP3_F) - 2 * np.pi) < 1e-13
    # HP1 and TP1 have 8 significant bits, so n * HP1 is exact for |n| < 2**16
    for c in (nm.HP1_F, nm.TP1_F):
        m, _ = np.frexp(float(c))
        assert (m * 2**8) == int(m * 2**8)


def test_float32_mode_keeps_float32():
    f32 = nm.F32_MODE
    x = f32.arr([0.1, 2.0])
    for y in (x * 0.5, x + 1, f32.sin(x), f32.atan(x), f32.pow(x, f32.c(0.3)), f32.wrap(x), f32.sign(x)):
        assert y.dtype == np.float32


@given(st.floats(-nm.THETA_DOMAIN, nm.THETA_DOMAIN, width=32))
def test_wrap_any_angle_in_domain_lands_in_range(a):
    w = nm.wrap_f32(np.array([a], F))[0]
    assert -nm.PI_F < w <= nm.PI_F
    turns = (a - float(w)) / (2 * np.pi)
    # congruent to the input: the reduction is exact to a few float32 ulps of |a|
    assert abs(turns - round(turns)) * 2 * np.pi <= 4 * float(np.spacing(F(max(abs(a), 4.0))))


def test_wrap_near_gives_wraps_bits_but_at_the_ends_of_the_range():
    """wrap_near (the turn picked by comparison, for |a| <= 2 pi_f) returns wrap_f32's
    bits on a dense grid, and beyond 2 pi_f it is wrap_f32. They differ at the ends of
    (-pi_f, pi_f] only, where wrap_f32's rounded division takes an angle already in
    range a turn away (pi_f to -pi_f + 2.4e-7, -3.1415925 to pi_f: congruent, a turn
    apart): wrap_near leaves every angle in range as it is."""
    two = float(nm.TWO_PI_F)
    a = np.concatenate([grid(-two, two, 4_000_001),
                        np.array([nm.PI_F, -nm.PI_F, nm.TWO_PI_F, -nm.TWO_PI_F, F(0.0), F(-0.0),
                                  np.nextafter(nm.PI_F, F(0)), np.nextafter(-nm.PI_F, F(0)),
                                  np.nextafter(nm.PI_F, F(4)), np.nextafter(-nm.PI_F, F(-4))], F),
                        grid(-1000.0, 1000.0, 100_001)])
    near, full = nm.wrap_near_f32(a), nm.wrap_f32(a)
    differ = near.view(np.uint32) != full.view(np.uint32)
    assert set(a[differ].tolist()) == {float(nm.PI_F), float(np.nextafter(-nm.PI_F, F(0)))}
    assert np.all(near > -nm.PI_F) and np.all(near <= nm.PI_F)
    inside = (a > -nm.PI_F) & (a <= nm.PI_F)
    assert np.array_equal(near[inside].view(np.uint32), a[inside].view(np.uint32))


# The maximum errors in ulps (analysis/accuracy.py, printed by `make bench`) as measured
# when the table was made, rounded up: a worse approximation fails here.
ULP_BOUNDS = {"sin": 1.5, "cos": 1.5, "atan": 4.0, "atan2": 4.5, "pow(x, 0.3)": 6.5, "pow(x, 0.7)": 13.0,
              "pow(x, 0.9)": 20.0, "pow(x, 0.5)": 0.5, "wrap": 17.0, "wrap_near": 0.5}


def test_the_ulp_table_of_the_float32_functions(capsys):
    from wmrtrack.analysis.accuracy import format_ulp_table, ulp_table
    rows = ulp_table()
    with capsys.disabled():
        print("\n" + format_ulp_table(rows))
    assert {name for name, _, _ in rows} == set(ULP_BOUNDS)
    for name, _, e in rows:
        assert e <= ULP_BOUNDS[name], f"{name}: {e:.2f} ulp"
