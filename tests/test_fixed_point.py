"""Integer and fixed-point conversions of the sensor front-end and the PWM stage against
exact references (integers and fractions). The C core computes the same bits (the raw
lockstep tests), so these properties hold for the firmware too."""

from dataclasses import replace
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wmrtrack import numerics as nm
from wmrtrack.config import GYRO_LSB_PER_DPS, FrontEnd
from wmrtrack.golden import frontend as fe_mod
from wmrtrack.golden.frontend import FrontEnd as FrontEndModel
from wmrtrack.golden.frontend import be16, gyro_rate, pwm_compare, pwm_outputs, wheel_speed, wrap16
from wmrtrack.numerics import F32_MODE

F = np.float32
NUM = F32_MODE
MANY = settings(max_examples=600)
# pi to 40 digits, for exact references
PI = Fraction("3.141592653589793238462643383279502884197")


@MANY
@given(prev=st.integers(0, 65535), delta=st.integers(-32768, 32767))
def test_encoder_delta_is_exact_across_wrap(prev, delta):
    now = (prev + delta) % 65536
    assert int(wrap16(np.array([now - prev]))[0]) == delta


@MANY
@given(delta=st.integers(-32768, 32767), periods=st.integers(1, 50), cpr=st.integers(1, 65535),
       Ts=st.sampled_from([0.001, 0.002, 0.005, 0.01, 0.02]))
def test_wheel_speed_error_within_float32_bound(delta, periods, cpr, Ts):
    """delta * (2 pi / CPR) / (periods * Ts) in float32: five roundings (2 pi, the
    division by CPR, the product, periods * Ts, the division) and Ts itself rounded to
    float32, each within half an ulp, so the relative error is below 6 * 2^-24."""
    scale = NUM.c(2 * np.pi) / NUM.c(cpr)
    got = wheel_speed(NUM, np.array([delta]), np.array([periods]), scale, NUM.c(Ts))[0]
    exact = Fraction(delta) * 2 * PI / (cpr * periods * Fraction(str(Ts)))
    assert abs(Fraction(float(got)) - exact) <= abs(exact) * Fraction(6, 2**24)


@pytest.mark.parametrize("fs", sorted(GYRO_LSB_PER_DPS))
def test_gyro_raw_to_rad_s_within_half_lsb_for_every_int16(fs):
    """Every raw value of every full-scale setting: within 1/2 LSB of the exact value
    (in fact within a few float32 ulps: the bound the firmware needs is the LSB's)."""
    raw = np.arange(-32768, 32768, dtype=np.int64)
    lsb = {250: nm.GYRO_LSB_250_F, 500: nm.GYRO_LSB_500_F, 1000: nm.GYRO_LSB_1000_F, 2000: nm.GYRO_LSB_2000_F}[fs]
    scale = NUM.c(nm.DEG_TO_RAD_F) / lsb
    got = gyro_rate(NUM, raw, NUM.c(0.0), scale).astype(float)
    exact = raw * (np.pi / 180.0) / GYRO_LSB_PER_DPS[fs]        # float64: 1e-16 relative, far below
    half_lsb = 0.5 * (np.pi / 180.0) / GYRO_LSB_PER_DPS[fs]
    assert np.max(np.abs(got - exact)) <= half_lsb
    # and much better than that: a few float32 ulps of the largest rate
    assert np.max(np.abs(got - exact)) <= 4 * float(np.spacing(F(np.max(np.abs(exact)))))


@MANY
@given(hi=st.integers(0, 255), lo=st.integers(0, 255))
def test_big_endian_register_pair(hi, lo):
    assert int(be16(np.array([hi]), np.array([lo]))[0]) == int.from_bytes(bytes([hi, lo]), "big", signed=True)


@MANY
@given(duty=st.floats(-2.0, 2.0, width=32), arr=st.integers(1, 65535))
def test_duty_to_compare_within_half_count_and_saturating(duty, arr):
    n = arr + 1
    compare, direction = pwm_outputs(np.array([duty], F), arr, NUM.c(0.0), NUM)
    c = int(compare[0])
    assert int(direction[0]) == (duty < 0)
    a = min(abs(Fraction(float(F(duty)))), Fraction(1))
    if abs(duty) >= 1:
        assert c == n
    else:
        assert abs(Fraction(c) - a * n) <= Fraction(1, 2)
    assert 0 <= c <= n


@MANY
@given(d1=st.floats(0.0, 1.5, width=32), d2=st.floats(0.0, 1.5, width=32), arr=st.integers(1, 65535),
       deadband=st.sampled_from([0.0, 0.05, 0.3]), sign=st.sampled_from([1, -1]))
def test_pwm_is_monotone_with_and_without_dead_band(d1, d2, arr, deadband, sign):
    lo, hi = sorted((d1, d2))
    c, direction = pwm_outputs(np.array([sign * lo, sign * hi], F), arr, NUM.c(deadband), NUM)
    assert c[0] <= c[1] <= arr + 1
    if lo > 0:
        assert direction.tolist() == ([1, 1] if sign < 0 else [0, 0])
        # the dead band lifts any non-zero duty to at least deadband of full scale
        assert c[0] >= int(np.floor(deadband * (arr + 1)))
    if lo == 0:
        assert c[0] == 0


@pytest.mark.parametrize("arr", [1, 99, 8399, 65535])
def test_compare_to_duty_to_compare_round_trips(arr):
    n = arr + 1
    counts = np.arange(0, n + 1)
    duty = counts.astype(F) / F(n)                 # float32 division: correctly rounded
    assert np.array_equal(pwm_compare(duty, n), counts)


@pytest.fixture(scope="module")
def frontend():
    return FrontEndModel(replace(_cfg(), frontend=FrontEnd()), NUM, 1)


def _cfg():
    from wmrtrack.scenario import load_scenario
    return load_scenario("paper-sensors").controller


ANCHORS = np.array(FrontEnd().anchors, float)
DIAG = float(np.max([np.hypot(*(ANCHORS[i] - ANCHORS[j])) for i, j in ((0, 1), (0, 2), (1, 2))]))


def ranges_mm(x, y):
    return [int(round(float(np.hypot(x - ax, y - ay)) * 1000)) for ax, ay in ANCHORS]


@MANY
@given(x=st.floats(0.0, 8.0), y=st.floats(0.0, 8.0))
def test_trilateration_recovers_the_position_from_exact_ranges(frontend, x, y):
    """Ranges rounded to whole mm (+-0.5 mm each) move the fix by at most
    |dp/dr| * 0.5 mm, with |dp/dr| <= r_i / L <= sqrt(2) for this 8 m x 8 m layout, and
    float32 adds ~1e-5 m: bound 2 mm (measured 1.5 mm over 200 000 points)."""
    ux, uy, ok, consistent = frontend.uwb_fix([np.array([r]) for r in ranges_mm(x, y)])
    assert ok[0] and consistent[0]
    assert np.hypot(float(ux[0]) - x, float(uy[0]) - y) < 2e-3


@MANY
@given(x=st.floats(0.0, 8.0), y=st.floats(0.0, 8.0), j=st.integers(0, 2),
       bad=st.sampled_from(["negative", "too_long", "pairwise"]))
def test_a_non_physical_range_is_flagged_and_never_used(frontend, x, y, j, bad):
    r = ranges_mm(x, y)
    margin_mm = int(FrontEnd().uwb_margin * 1000)
    if bad == "negative":
        r[j] = -1 - r[j]
    elif bad == "too_long":
        r[j] = int(DIAG * 1000) + margin_mm + 1 + r[j]
    else:
        # farther from anchor j than the other anchors allow: |r_j - r_i| > |a_j - a_i| + margin
        i = (j + 1) % 3
        r[j] = r[i] + int(np.hypot(*(ANCHORS[j] - ANCHORS[i])) * 1000) + margin_mm + 10
    _, _, ok, _ = frontend.uwb_fix([np.array([v]) for v in r])
    assert not ok[0]


@MANY
@given(x=st.floats(0.0, 8.0), y=st.floats(0.0, 8.0), j=st.integers(0, 2), delta=st.floats(-3.0, 3.0))
def test_a_corrupted_range_is_judged_as_exact_arithmetic_judges_it(frontend, x, y, j, delta):
    """With three anchors, one corrupted range shows only through the residual
    |(|p - a0|) - r0| of the fix (the one redundant equation); its size depends on the
    geometry, so a corruption is caught when it moves that residual past the tolerance.
    The float32 decision must be exact arithmetic's whenever the exact residual is more
    than 1 cm from the tolerance: an accepted fix is never one that exact arithmetic
    finds inconsistent."""
    r = ranges_mm(x, y)
    r[j] += int(round(delta * 1000))
    ux, uy, ok, consistent = frontend.uwb_fix([np.array([v]) for v in r])
    # exact reference in float64
    rr = np.array(r, float) / 1000
    a = ANCHORS
    A = 2 * np.array([a[1] - a[0], a[2] - a[0]])
    b = np.array([a[1] @ a[1] - a[0] @ a[0] - rr[1] ** 2 + rr[0] ** 2, a[2] @ a[2] - a[0] @ a[0] - rr[2] ** 2 + rr[0] ** 2])
    p = np.linalg.solve(A, b)
    residual = abs(np.hypot(*(p - a[0])) - rr[0])
    tol = FrontEnd().uwb_consistency
    if ok[0] and abs(residual - tol) > 0.01:
        assert bool(consistent[0]) == (residual <= tol)


def test_flag_bits_are_the_c_cores():
    from wmrtrack.sil import load
    lib = load().lib
    for name, value in fe_mod.SENSOR_FLAGS.items():
        assert getattr(lib, "WMR_SF_" + name.upper()) == value, name
