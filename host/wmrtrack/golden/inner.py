"""Inner loop of one velocity channel: TD, ESO with time-varying gain, ISMC (design §6, §7).

For channel c in {v, omega}, desired ``yK``, measured ``y``, states of step k::

    e   = yK - y                 s  = e + k1 I               e1 = yhat - y
    u   = (z2 - dhat + k1 fal(e) + k2 s + k3 sign(s)) / b0                     (eq. 26)

with sign(s) replaced by sat(s / phi) = clip(s / phi, -1, 1) where the channel's
boundary layer phi > 0 (phi = 0, the default, is the paper's law);

and the forward-Euler updates, every right-hand side with the states of step k::

    z1   += Ts z2
    z2   += Ts (-2R^2 (z1 - yK) - 2R z2)                      TD, poles -R +- iR
    yhat += Ts (dhat - alpha1 e1 + b0 u_applied)              ESO
    dhat += Ts (-alpha2 g(t) sqrt|e1| sign(e1))               ESO, g(t) = (2/pi) atan(eps t)
    I    += Ts fal(e)       (held while it would deepen a wheel's saturation)

    fal(k) = k / sigma^(1-rho)    if |k| <= sigma
           = |k|^rho sign(k)      otherwise

The PI baseline (``velocity_loop = "pi"``, design §10's kin-pi) replaces all of that by::

    e = yK - y      u = (kp e + ki I) / b0      I += Ts e   (held as above)

with z1, z2, yhat, dhat unused and 0; it reports s = e and e1 = 0. The ideal loop
(``"ideal"``, kin-only) computes only e and commands nothing: the simulator makes the
plant's velocities follow vK, omegaK.

Units: channel v in m/s and N m (u = tauL + tauR), channel omega in rad/s and N m
(u = tauR - tauL).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..config import ChannelGains
from ..numerics import Numerics


class ChannelConsts(NamedTuple):
    """One channel's gains in the mode's arithmetic, with derived constants formed once."""

    td_a: np.floating    # 2 R^2, as (2 R) R
    td_b: np.floating    # 2 R
    alpha1: np.floating
    alpha2: np.floating
    eps: np.floating
    b0: np.floating
    k1: np.floating
    k2: np.floating
    k3: np.floating
    rho: np.floating
    sigma: np.floating
    fal_den: np.floating  # sigma^(1 - rho)
    kp: np.floating
    ki: np.floating
    phi: np.floating      # 0: k3 sign(s); > 0: k3 sat(s / phi)


class ChannelState(NamedTuple):
    z1: np.ndarray    # TD tracking signal of yK
    z2: np.ndarray    # TD estimate of d(yK)/dt
    yhat: np.ndarray  # ESO estimate of y
    dhat: np.ndarray  # ESO estimate of the lumped disturbance
    I: np.ndarray     # integral of fal(e)


class ChannelLaw(NamedTuple):
    e: np.ndarray
    s: np.ndarray
    e1: np.ndarray
    fal_e: np.ndarray
    u_cmd: np.ndarray


def channel_consts(num: Numerics, g: ChannelGains) -> ChannelConsts:
    c = num.c
    two_R = c(2.0) * c(g.R)
    rho, sigma = c(g.rho), c(g.sigma)
    fal_den = num.pow(num.arr(sigma), c(1.0) - rho)[0]
    return ChannelConsts(two_R * c(g.R), two_R, c(g.alpha1), c(g.alpha2), c(g.eps), c(g.b0),
                         c(g.k1), c(g.k2), c(g.k3), rho, sigma, fal_den, c(g.kp), c(g.ki), c(g.phi))


def fal(num: Numerics, kappa: np.ndarray, k: ChannelConsts) -> np.ndarray:
    """fal(kappa, rho, sigma): linear inside |kappa| <= sigma, |kappa|^rho sign(kappa) outside."""
    a = np.abs(kappa)
    linear = kappa / k.fal_den
    power = num.pow(a, k.rho) * num.sign(kappa)
    return np.where(a <= k.sigma, linear, power)


def eso_gain(num: Numerics, t: np.ndarray, eps) -> np.ndarray:
    """g(t) = (2/pi) atan(eps t), t in s since RUN: 0 at t = 0, rising towards 1."""
    return num.c(2.0 / np.pi) * num.atan(eps * t)


def initial_state(num: Numerics, yK: np.ndarray, y: np.ndarray) -> ChannelState:
    """State on the first step after entering RUN (design §7 step 4): no peaking from stale states."""
    zero = np.zeros_like(y)
    return ChannelState(yK, zero, y, zero, zero)


def channel_law(num: Numerics, k: ChannelConsts, st: ChannelState, yK, y) -> ChannelLaw:
    e = yK - y
    s = e + k.k1 * st.I
    e1 = st.yhat - y
    fe = fal(num, e, k)
    u = (st.z2 - st.dhat + k.k1 * fe + k.k2 * s + k.k3 * switching(num, k, s)) / k.b0
    return ChannelLaw(e, s, e1, fe, u)


def switching(num: Numerics, k: ChannelConsts, s: np.ndarray) -> np.ndarray:
    """sign(s), or sat(s / phi) inside a boundary layer phi > 0 (NaN stays NaN)."""
    if k.phi == 0:
        return num.sign(s)
    q = s / k.phi
    one = num.c(1.0)
    return np.where(q > one, one, np.where(q < -one, -one, q))


def channel_update(num: Numerics, k: ChannelConsts, Ts, st: ChannelState, law: ChannelLaw,
                   yK, g, u_applied, hold_integral) -> ChannelState:
    z1 = st.z1 + Ts * st.z2
    z2 = st.z2 + Ts * (-k.td_a * (st.z1 - yK) - k.td_b * st.z2)
    yhat = st.yhat + Ts * (st.dhat - k.alpha1 * law.e1 + k.b0 * u_applied)
    dhat = st.dhat + Ts * (-k.alpha2 * g * num.sqrt(np.abs(law.e1)) * num.sign(law.e1))
    return ChannelState(z1, z2, yhat, dhat, integrate(Ts, st, law, hold_integral))


def integrate(Ts, st: ChannelState, law: ChannelLaw, hold_integral) -> np.ndarray:
    """I += Ts fal_e, held where it would deepen a wheel's saturation (both laws)."""
    return np.where(hold_integral, st.I, st.I + Ts * law.fal_e)


def pi_law(num: Numerics, k: ChannelConsts, st: ChannelState, yK, y) -> ChannelLaw:
    """The PI baseline: u = (kp e + ki I) / b0; s reports e, e1 is 0, fal_e carries e."""
    e = yK - y
    u = (k.kp * e + k.ki * st.I) / k.b0
    return ChannelLaw(e, e, np.zeros_like(e), e, u)


def ideal_law(num: Numerics, st: ChannelState, yK, y) -> ChannelLaw:
    """No velocity loop: the error is reported, nothing is commanded."""
    zero = np.zeros_like(y)
    return ChannelLaw(yK - y, zero, zero, zero, zero)


def integral_update(k: ChannelConsts, Ts, st: ChannelState, law: ChannelLaw, hold_integral) -> ChannelState:
    """PI: only the integral of e moves (conditional integration as for the ISMC)."""
    return ChannelState(st.z1, st.z2, st.yhat, st.dhat, integrate(Ts, st, law, hold_integral))
