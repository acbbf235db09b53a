"""The inner-loop blocks against values derived by hand (SPEC §6, §7)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from wmrtrack.config import ChannelGains
from wmrtrack.golden.inner import (ChannelLaw, ChannelState, channel_consts, channel_update, eso_gain, fal)
from wmrtrack.golden.numerics import F32_MODE, F64_MODE

MODES = [F64_MODE, F32_MODE]
GAINS = ChannelGains(R=10, alpha1=12, alpha2=150, eps=0.1, b0=3.5, k1=4, k2=50, k3=12, rho=0.5, sigma=0.01)


def td_run(num, R, Ts, yK, steps):
    """Drive only the TD part of channel_update with a constant or ramp desired value."""
    k = channel_consts(num, ChannelGains(**{**GAINS.__dict__, "R": R}))
    zero = num.arr([0.0])
    st_ = ChannelState(zero, zero, zero, zero, zero)
    law = ChannelLaw(zero, zero, zero, zero, zero)
    z1, z2 = [], []
    for i in range(steps):
        st_ = channel_update(num, k, num.c(Ts), st_, law, num.arr([yK(i)]), zero, zero, np.array([True]))
        z1.append(float(st_.z1[0]))
        z2.append(float(st_.z2[0]))
    return np.array(z1), np.array(z2)


@pytest.mark.parametrize("R, Ts", [(10.0, 0.01), (30.0, 0.01), (10.0, 0.002)])
def test_td_discrete_poles_are_one_plus_ts_times_minus_r_plus_minus_ir(R, Ts):
    """Forward Euler maps the poles -R +- iR to lambda = 1 - R Ts +- i R Ts, so the step
    error obeys e[k+2] = 2(1 - R Ts) e[k+1] - |lambda|^2 e[k] with
    |lambda|^2 = (1 - R Ts)^2 + (R Ts)^2 (hand-derived characteristic polynomial)."""
    z1, _ = td_run(F64_MODE, R, Ts, lambda i: 1.0, 200)
    e = z1 - 1.0
    rt = R * Ts
    predicted = 2 * (1 - rt) * e[1:-1] - ((1 - rt) ** 2 + rt ** 2) * e[:-2]
    assert np.max(np.abs(e[2:] - predicted)) < 1e-14
    # the first steps by hand from z1 = z2 = 0, yK = 1
    assert z1[0] == 0.0
    assert z1[1] == pytest.approx(Ts * 2 * R * R * Ts, rel=1e-12)
    # the recurrence is checked while the error is still large, not only near zero
    assert abs(e[1]) > 0.5


def test_td_tracks_a_ramp_with_the_hand_derived_lag():
    """For yK = a t the fixed point is z2 = a and z1 = yK - a/R (from the update equations)."""
    a, R, Ts = 0.7, 10.0, 0.01
    z1, z2 = td_run(F64_MODE, R, Ts, lambda i: a * i * Ts, 400)
    assert z2[-1] == pytest.approx(a, abs=1e-9)
    # z1 after step i is compared with yK of step i: lag a/R plus the half-step of the update
    assert (a * 399 * Ts - z1[-1]) == pytest.approx(a / R - a * Ts, abs=1e-9)


@pytest.mark.parametrize("num", MODES, ids=lambda m: m.name)
@pytest.mark.parametrize("rho", [0.5, 0.25, 0.8])
def test_fal_is_continuous_at_plus_minus_sigma(num, rho):
    k = channel_consts(num, ChannelGains(**{**GAINS.__dict__, "rho": rho}))
    sigma = k.sigma
    inside = num.arr([sigma, -sigma])
    outside = np.nextafter(inside, np.sign(inside) * np.inf).astype(num.dtype)
    f_in, f_out = fal(num, inside, k), fal(num, outside, k)
    # both sides give sigma^rho; the jump is at most the approximation error of pow
    # plus one step of the argument (relative 1e-5 covers float32's pow, 1.6e-6)
    assert np.allclose(f_in, f_out, rtol=1e-5, atol=0)
    assert np.allclose(np.abs(f_in.astype(float)), float(sigma) ** rho, rtol=2e-6)


@pytest.mark.parametrize("num", MODES, ids=lambda m: m.name)
@given(kappa=st.floats(-1e6, 1e6, allow_subnormal=False))
def test_fal_is_odd_and_bounded_by_its_branches(num, kappa):
    k = channel_consts(num, GAINS)
    x = num.arr([kappa, -kappa])
    f = fal(num, x, k)
    assert f[0] == -f[1]
    assert np.sign(f[0]) == np.sign(x[0])
    a = abs(float(x[0]))
    if a > float(k.sigma):
        assert float(abs(f[0])) == pytest.approx(a ** float(k.rho), rel=2e-6)
    else:
        assert float(abs(f[0])) == pytest.approx(a / float(k.sigma) ** (1 - float(k.rho)), rel=2e-7)


@pytest.mark.parametrize("num", MODES, ids=lambda m: m.name)
def test_eso_gain_rises_from_zero_monotonically(num):
    eps = num.c(0.1)
    t = num.arr(np.arange(0, 2_000_000) * 0.01)   # 20 000 s of 10 ms steps
    g = eso_gain(num, t, eps)
    assert g[0] == 0.0
    assert np.all(np.diff(g.astype(float)) >= 0)
    assert float(g[np.searchsorted(t, 10.0)]) == pytest.approx(2 / np.pi * np.arctan(1.0), abs=3e-7)
    assert np.all(g >= 0)
    # below 1 in float64; in float32 (2/pi)_f * atan -> (2/pi)_f * (pi/2)_f rounds to 1.0
    # once atan(eps t) is within half an ulp of pi/2 (eps t > ~1.7e7): g stays <= 1
    if num is F64_MODE:
        assert np.all(g < 1.0)
    else:
        assert np.all(g <= 1.0)
        assert eso_gain(num, num.arr([1e9]), eps)[0] == 1.0
