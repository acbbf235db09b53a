"""The inner-loop blocks against values derived by hand (design §6, §7)."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from wmrtrack.config import ChannelGains
from wmrtrack.golden.inner import ChannelLaw, ChannelState, Ismc, LawTime, eso_gain
from wmrtrack.numerics import F32_MODE, F64_MODE

MODES = [F64_MODE, F32_MODE]
GAINS = ChannelGains(R=10, alpha1=12, alpha2=150, eps=0.1, b0=3.5, k1=4, k2=50, k3=12, rho=0.5, sigma=0.01)


def td_run(num, R, Ts, yK, steps):
    """Drive only the TD part of the ISMC's update with a constant or ramp desired value."""
    ismc = Ismc(num, ChannelGains(**{**GAINS.__dict__, "R": R}))
    zero = num.arr([0.0])
    st_ = ChannelState(zero, zero, zero, zero, zero)
    law = ChannelLaw(zero, zero, zero, zero, zero)
    time = LawTime(num.c(Ts), zero, False)
    z1, z2 = [], []
    for i in range(steps):
        st_ = ismc.update(time, st_, law, num.arr([yK(i)]), zero, np.array([True]))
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
    k = Ismc(num, ChannelGains(**{**GAINS.__dict__, "rho": rho}))
    sigma = k.sigma
    inside = num.arr([sigma, -sigma])
    outside = np.nextafter(inside, np.sign(inside) * np.inf).astype(num.dtype)
    f_in, f_out = k.fal(inside), k.fal(outside)
    # both sides give sigma^rho; the jump is at most the approximation error of pow
    # plus one step of the argument (relative 1e-5 covers float32's pow, 1.6e-6)
    assert np.allclose(f_in, f_out, rtol=1e-5, atol=0)
    assert np.allclose(np.abs(f_in.astype(float)), float(sigma) ** rho, rtol=2e-6)


@pytest.mark.parametrize("num", MODES, ids=lambda m: m.name)
@given(kappa=st.floats(-1e6, 1e6, allow_subnormal=False))
def test_fal_is_odd_and_bounded_by_its_branches(num, kappa):
    k = Ismc(num, GAINS)
    x = num.arr([kappa, -kappa])
    f = k.fal(x)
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


# ---- one step of the law and the updates from a chosen state, by hand (design §6, §7) ----
#
# Channel v of Table 1 (R 10, alpha1 12, alpha2 150, eps 0.1, b0 3.5, k1 4, k2 50, k3 12,
# rho 0.5, sigma 0.01), Ts = 0.01, t = 2 s, the state z1 0.3, z2 0.1, yhat 0.25, dhat -0.4,
# I 0.02, desired yK 0.35, measured y 0.2. By hand:
#   e  = yK - y = 0.15          s = e + k1 I = 0.15 + 0.08 = 0.23          e1 = yhat - y = 0.05
#   fal(e) = |e|^rho sign(e) = sqrt(0.15)                    (|e| = 0.15 > sigma)
#   u  = (z2 - dhat + k1 fal(e) + k2 s + k3 sign(s)) / b0
#      = (0.1 + 0.4 + 4 sqrt(0.15) + 11.5 + 12) / 3.5
#   z1'   = z1 + Ts z2 = 0.301
#   z2'   = z2 + Ts (-2 R^2 (z1 - yK) - 2 R z2) = 0.1 + 0.01 (10 - 2) = 0.18
#   yhat' = yhat + Ts (dhat - alpha1 e1 + b0 u) = 0.25 + 0.01 (-0.4 - 0.6 + 3.5 u)
#   dhat' = dhat - Ts alpha2 g(t) sqrt|e1| sign(e1),  g(2) = (2/pi) atan(0.2)
#   I'    = I + Ts fal(e)
HAND_STATE = dict(z1=0.3, z2=0.1, yhat=0.25, dhat=-0.4, I=0.02)
HAND_U = (0.1 + 0.4 + 4 * math.sqrt(0.15) + 50 * 0.23 + 12) / 3.5


def hand_step(num, y=0.2, yK=0.35, t=2.0, hold=False):
    ismc = Ismc(num, GAINS)
    st_ = ChannelState(*(num.arr([HAND_STATE[f]]) for f in ("z1", "z2", "yhat", "dhat", "I")))
    law = ismc.law(st_, num.arr([yK]), num.arr([y]))
    new = ismc.update(LawTime(num.c(0.01), num.arr([t]), False), st_, law, num.arr([yK]), law.u_cmd,
                      np.array([hold]))
    return law, new


def test_the_ismc_law_from_a_chosen_state_is_the_hand_value():
    law, _ = hand_step(F64_MODE)
    assert law.e[0] == pytest.approx(0.15, rel=1e-14)
    assert law.s[0] == pytest.approx(0.23, rel=1e-14)
    assert law.e1[0] == pytest.approx(0.05, rel=1e-14)
    assert law.fal_e[0] == pytest.approx(math.sqrt(0.15), rel=1e-14)
    assert law.u_cmd[0] == pytest.approx(HAND_U, rel=1e-14)
    # inside the linear zone fal(e) = e / sigma^(1 - rho): e = 0.004 gives 0.004 / 0.1 = 0.04
    law, _ = hand_step(F64_MODE, y=0.346)
    assert law.fal_e[0] == pytest.approx(0.04, rel=1e-12)
    assert law.u_cmd[0] == pytest.approx((0.1 + 0.4 + 4 * 0.04 + 50 * (0.004 + 0.08) + 12) / 3.5, rel=1e-12)


def test_the_td_and_eso_updates_from_a_chosen_state_are_the_hand_values():
    _, new = hand_step(F64_MODE)
    g = 2 / math.pi * math.atan(0.1 * 2.0)
    assert new.z1[0] == pytest.approx(0.301, rel=1e-14)
    assert new.z2[0] == pytest.approx(0.18, rel=1e-13)
    assert new.yhat[0] == pytest.approx(0.25 + 0.01 * (-0.4 - 12 * 0.05 + 3.5 * HAND_U), rel=1e-14)
    assert new.dhat[0] == pytest.approx(-0.4 - 0.01 * 150 * g * math.sqrt(0.05), rel=1e-14)
    # e1 < 0 moves dhat the other way, by sqrt|e1|
    _, other = hand_step(F64_MODE, y=0.3)
    assert other.dhat[0] == pytest.approx(-0.4 + 0.01 * 150 * g * math.sqrt(0.05), rel=1e-14)


def test_the_integral_moves_by_ts_fal_e_and_is_held_when_told():
    _, new = hand_step(F64_MODE)
    assert new.I[0] == pytest.approx(0.02 + 0.01 * math.sqrt(0.15), rel=1e-14)
    _, held = hand_step(F64_MODE, hold=True)
    assert held.I[0] == 0.02


@pytest.mark.parametrize("num", MODES, ids=lambda m: m.name)
def test_float32_one_step_agrees_with_the_hand_values(num):
    law, new = hand_step(num)
    tol = 1e-6 if num is F32_MODE else 1e-14
    assert float(law.u_cmd[0]) == pytest.approx(HAND_U, rel=tol)
    assert float(new.dhat[0]) == pytest.approx(-0.4 - 1.5 * (2 / math.pi * math.atan(0.2)) * math.sqrt(0.05), rel=tol)
