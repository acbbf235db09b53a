"""The reference generator (design §4) against hand-derived trajectories."""

import numpy as np
import pytest

from wmrtrack.config import ConfigError, ReferenceConfig
from wmrtrack.numerics import F32_MODE, F64_MODE
from wmrtrack.golden.reference import Reference

J0_FIRST_ZERO = 2.404825557695773  # first zero of the Bessel function J0


def trace(cfg, num, steps, Ts=0.01):
    ref = Reference(cfg, Ts, num, 1)
    xs, ys, ths = [], [], []
    on = np.array([True])
    for k in range(steps):
        xs.append(float(ref.xr[0]))
        ys.append(float(ref.yr[0]))
        ths.append(float(ref.thetar[0]))
        vr, wr = ref.velocities(np.array([k], np.int64))
        ref.advance(vr, wr, on)
    return np.array(xs), np.array(ys), np.array(ths)


# float32 drift bounds: each step rounds xr, yr (|.| < 8 m) by at most one ulp, 2^-21 m,
# and thetar (|.| <= pi) by at most one ulp, 2^-22 rad; float64 is exact to 1e-12.
@pytest.mark.parametrize("num, pos_ulp, ang_ulp", [(F64_MODE, 1e-15, 1e-15), (F32_MODE, 2.0**-21, 2.0**-22)],
                         ids=["f64", "f32"])
def test_circle_is_exact_arc(num, pos_ulp, ang_ulp):
    n = 4000
    cfg = ReferenceConfig("circle", 3.6, 2.0, 0.0, v=0.4, omega=0.2)
    x, y, th = trace(cfg, num, n)
    # centre on the left of the initial heading at radius v/omega = 2 m
    assert np.max(np.abs(np.hypot(x - 3.6, y - 4.0) - 2.0)) < n * pos_ulp + 1e-12
    # heading after k steps is omega k Ts, wrapped
    k = np.arange(n)
    dth = np.angle(np.exp(1j * (th - 0.2 * 0.01 * k)))
    assert np.max(np.abs(dth)) < n * ang_ulp + 1e-12
    assert th.min() > -np.pi - 1e-6 and th.max() <= np.pi + 1e-6
    # each step is the chord of an arc of length v Ts: 2 R sin(omega Ts / 2)
    chord = np.hypot(np.diff(x), np.diff(y))
    assert np.max(np.abs(chord - 2 * 2.0 * np.sin(0.2 * 0.01 / 2))) < 4 * pos_ulp + 1e-12


def test_line_is_straight_at_constant_speed():
    cfg = ReferenceConfig("line", 1.0, -2.0, np.pi / 6, v=0.5)
    x, y, th = trace(cfg, F64_MODE, 1000)
    d = 0.5 * 0.01 * np.arange(1000)
    assert np.allclose(x, 1.0 + d * np.cos(np.pi / 6), atol=1e-12)
    assert np.allclose(y, -2.0 + d * np.sin(np.pi / 6), atol=1e-12)
    assert np.all(th == th[0])


@pytest.mark.parametrize("amplitude, closes", [(J0_FIRST_ZERO, True), (1.5, False)])
def test_figure8_closes_when_its_heading_amplitude_is_a_zero_of_j0(amplitude, closes):
    """theta(t) = (omega0 T / 2 pi)(1 - cos(2 pi t / T)) =: A (1 - cos phi); the
    displacement over a period is v T J0(A) (cos A, sin A), so the path closes exactly
    when A is a zero of J0 (hand derivation: integral of cos(A cos phi) is 2 pi J0(A))."""
    T = 20.0
    cfg = ReferenceConfig("figure8", 0.0, 0.0, 0.0, v=0.3, omega0=2 * np.pi * amplitude / T, period=T)
    n = int(round(T / 0.01))
    x, y, th = trace(cfg, F64_MODE, n + 1)
    gap = np.hypot(x[n] - x[0], y[n] - y[0])
    predicted = 0.3 * T * abs(np.interp(amplitude, [1.5], [0.5118276717359181]))  # J0(1.5)
    if closes:
        assert gap < 2e-3          # discretisation of omega over 10 ms steps only
    else:
        assert gap == pytest.approx(predicted, rel=2e-2)
    assert abs(np.angle(np.exp(1j * (th[n] - th[0])))) < 1e-9


def test_square_returns_to_its_corner():
    # a side takes 2 s, a turn 1 s: one lap is 12 s = 1200 steps
    cfg = ReferenceConfig("square", 0.0, 0.0, 0.0, v=0.5, side=1.0, turn_rate=np.pi / 2)
    x, y, th = trace(cfg, F64_MODE, 1201)
    corners = [(0, 0), (1, 0), (1, 1), (0, 1), (0, 0)]
    for i, (cx, cy) in enumerate(corners):
        k = 300 * i
        assert (x[k], y[k]) == pytest.approx((cx, cy), abs=1e-9)
    # turning in place: the position holds while the heading turns by pi/2
    assert np.allclose(x[200:300], 1.0) and np.allclose(y[200:300], 0.0, atol=1e-12)
    assert th[300] == pytest.approx(np.pi / 2, abs=1e-9)


def test_square_durations_round_to_whole_steps():
    """side / (v Ts) = 1 / (0.3 * 0.01) = 333.3 steps -> 333, with v adjusted to
    1/3.33 m/s; turn (pi/2) / (1.0 * 0.01) = 157.08 -> 157 steps: the corners still close."""
    cfg = ReferenceConfig("square", 0.0, 0.0, 0.0, v=0.3, side=1.0, turn_rate=1.0)
    lap = 4 * (333 + 157)
    x, y, th = trace(cfg, F64_MODE, lap + 1)
    assert (x[333], y[333]) == pytest.approx((1.0, 0.0), abs=1e-12)
    assert th[490] == pytest.approx(np.pi / 2, abs=1e-12)
    assert (x[lap], y[lap], th[lap]) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_square_in_float32_stays_on_its_square():
    cfg = ReferenceConfig("square", 0.0, 0.0, 0.0, v=0.5, side=1.0, turn_rate=np.pi / 2)
    n = 12_001   # ten laps
    x, y, _ = trace(cfg, F32_MODE, n)
    on_edge = np.minimum.reduce([np.abs(x), np.abs(x - 1), np.abs(y), np.abs(y - 1)])
    # float32 drift: at most one ulp per step (2^-21 m bounds it for |x| < 8 m)
    assert np.max(on_edge) < n * 2.0**-21
    assert (x[-1], y[-1]) == pytest.approx((0, 0), abs=n * 2.0**-21)


def test_invalid_reference_is_refused(paper):
    from wmrtrack.golden.controller import Controller
    with pytest.raises(ConfigError, match=r"reference.period = 0.0 violates 1 <= reference.period"):
        Controller(paper.controller, ReferenceConfig("figure8", v=0.3, omega0=1.0, period=0.0), "f32")
    # what the application fuzzer found accepted (tests/fuzz-regressions): t / period past 2^31
    with pytest.raises(ConfigError, match=r"reference.period = 1e-30 violates 1 <= reference.period"):
        Controller(paper.controller, ReferenceConfig("figure8", v=0.3, omega0=1.0, period=1e-30), "f32")
