"""The velocity laws of the inner loop, one class per law (design §6, §7, §10): the
paper's TD + ESO + ISMC (:class:`Ismc`, with its boundary-layer variant), the PI
baseline (:class:`Pi`) and none (:class:`Ideal`). Each is the twin of one file of
firmware/core (wmr_law_ismc.c, wmr_law_pi.c, wmr_law_ideal.c), expression for
expression, and carries beside its arithmetic its own per-step float32 rounding bound
(analysis/agreement.py asks the law). :data:`VELOCITY_LAWS` maps params.toml's
``velocity_loop`` choices to them; docs/design.md, "adding a velocity law", has the recipe.

Units: channel v in m/s and N m (u = tauL + tauR), channel omega in rad/s and N m
(u = tauR - tauL).
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple, Protocol

import numpy as np

from ..config import ChannelGains
from ..numerics import Numerics

#: float32 unit roundoff, and the roundings allowed per magnitude term of one step's
#: computation (analysis/agreement.py explains both; the laws' bounds use them)
U = 2.0 ** -24
N_ROUND = 16


class ChannelState(NamedTuple):
    z1: np.ndarray    # TD tracking signal of yK
    z2: np.ndarray    # TD estimate of d(yK)/dt
    yhat: np.ndarray  # ESO estimate of y
    dhat: np.ndarray  # ESO estimate of the lumped disturbance
    I: np.ndarray     # integral of what the law integrates (fal(e), e)


class ChannelLaw(NamedTuple):
    """What a law computes in a step from the states of step k."""
    e: np.ndarray      # yK - y
    s: np.ndarray      # the sliding variable (0 where the law has none)
    e1: np.ndarray     # yhat - y (0 where the law has no observer)
    fal_e: np.ndarray  # what I integrates (held while it pushes a saturated wheel further)
    u_cmd: np.ndarray  # the commanded channel input, N m


class LawTime(NamedTuple):
    """The step's time for the laws that need it (C: wmr_law_time_t)."""
    Ts: np.floating
    t: np.ndarray             # s since RUN
    constant_eso_gain: bool   # eso_gain "constant": g = 1 (Remark 3)


class VelocityLaw(Protocol):
    """A velocity law of one channel, in one numeric mode. The first four methods are the
    step (C: the four functions of a wmr_velocity_law_t); the last three its float32
    rounding in float64 magnitudes, for analysis/agreement.py's per-step check."""

    name: ClassVar[str]        # params.toml's velocity_loop choice

    def __init__(self, num: Numerics, gains: ChannelGains) -> None: ...

    def start(self, yK: np.ndarray, y: np.ndarray) -> ChannelState:
        """The states of the first step in RUN."""

    def law(self, st: ChannelState, yK: np.ndarray, y: np.ndarray) -> ChannelLaw:
        """The law with the states of step k."""

    def update(self, time: LawTime, st: ChannelState, law: ChannelLaw, yK, u_applied, hold) -> ChannelState:
        """The states after the step, every right-hand side with step-k values."""

    def command_rounding(self, a: dict, scale: dict, p: str, ch: str) -> tuple[np.ndarray, np.ndarray, dict]:
        """(scale of u_cmd, its jump where a discontinuity lies within rounding, those
        thresholds by name) of channel ``ch`` (columns prefixed ``p``) from the step's
        magnitudes ``a`` and the scales of its e and s."""

    def integrand(self, e: np.ndarray) -> tuple[np.ndarray, float]:
        """(|what I integrates|, its steepest slope) at |e|."""

    def command64(self, val: dict) -> np.ndarray:
        """u_cmd in float64 from the step's recorded z2, dhat, I, e, s."""


def eso_gain(num: Numerics, t: np.ndarray, eps) -> np.ndarray:
    """g(t) = (2/pi) atan(eps t), t in s since RUN: 0 at t = 0, rising towards 1."""
    return num.c(2.0 / np.pi) * num.atan(eps * t)


def integrate(Ts, st: ChannelState, law: ChannelLaw, hold) -> np.ndarray:
    """I += Ts fal_e, held where it would deepen a wheel's saturation (every law)."""
    return np.where(hold, st.I, st.I + Ts * law.fal_e)


def zero_state(y: np.ndarray) -> ChannelState:
    zero = np.zeros_like(y)
    return ChannelState(zero, zero, zero, zero, zero)


class Ismc:
    """The paper's law (eq. 26) with the states of step k::

        e = yK - y        s = e + k1 I        e1 = yhat - y
        u = (z2 - dhat + k1 fal(e) + k2 s + k3 sign(s)) / b0

    sign(s) replaced by sat(s / phi) = clip(s / phi, -1, 1) where the channel's boundary
    layer phi > 0 (dcl-bl; phi = 0 is the paper's law), and forward-Euler updates::

        z1   += Ts z2
        z2   += Ts (-2R^2 (z1 - yK) - 2R z2)              TD, poles -R +- iR
        yhat += Ts (dhat - alpha1 e1 + b0 u_applied)      ESO
        dhat += Ts (-alpha2 g(t) sqrt|e1| sign(e1))       ESO, g(t) = (2/pi) atan(eps t)
        I    += Ts fal(e)                                 (held while it deepens a saturation)

        fal(k) = k / sigma^(1-rho) if |k| <= sigma, |k|^rho sign(k) otherwise

    On the first step in RUN the TD starts at the command, the ESO at the measurement."""

    name = "dcl"

    def __init__(self, num: Numerics, gains: ChannelGains):
        self.num, self.gains = num, gains
        c = num.c
        two_R = c(2.0) * c(gains.R)
        self.td_a, self.td_b = two_R * c(gains.R), two_R       # 2 R^2 as (2 R) R, and 2 R
        self.alpha1, self.alpha2, self.eps, self.b0 = c(gains.alpha1), c(gains.alpha2), c(gains.eps), c(gains.b0)
        self.k1, self.k2, self.k3 = c(gains.k1), c(gains.k2), c(gains.k3)
        self.rho, self.sigma, self.phi = c(gains.rho), c(gains.sigma), c(gains.phi)
        self.fal_den = num.pow(num.arr(self.sigma), c(1.0) - self.rho)[0]   # sigma^(1 - rho)

    def start(self, yK, y) -> ChannelState:
        zero = np.zeros_like(y)
        return ChannelState(yK, zero, y, zero, zero)

    def fal(self, kappa: np.ndarray) -> np.ndarray:
        """fal(kappa, rho, sigma): linear inside |kappa| <= sigma, |kappa|^rho sign(kappa) outside."""
        a = np.abs(kappa)
        linear = kappa / self.fal_den
        power = self.num.pow(a, self.rho) * self.num.sign(kappa)
        return np.where(a <= self.sigma, linear, power)

    def switching(self, s: np.ndarray) -> np.ndarray:
        """sign(s), or sat(s / phi) inside a boundary layer phi > 0 (NaN stays NaN)."""
        if self.phi == 0:
            return self.num.sign(s)
        q = s / self.phi
        one = self.num.c(1.0)
        return np.where(q > one, one, np.where(q < -one, -one, q))

    def law(self, st: ChannelState, yK, y) -> ChannelLaw:
        e = yK - y
        s = e + self.k1 * st.I
        e1 = st.yhat - y
        fe = self.fal(e)
        u = (st.z2 - st.dhat + self.k1 * fe + self.k2 * s + self.k3 * self.switching(s)) / self.b0
        return ChannelLaw(e, s, e1, fe, u)

    def update(self, time: LawTime, st: ChannelState, law: ChannelLaw, yK, u_applied, hold) -> ChannelState:
        num, Ts = self.num, time.Ts
        g = np.ones_like(time.t) if time.constant_eso_gain else eso_gain(num, time.t, self.eps)
        z1 = st.z1 + Ts * st.z2
        z2 = st.z2 + Ts * (-self.td_a * (st.z1 - yK) - self.td_b * st.z2)
        yhat = st.yhat + Ts * (st.dhat - self.alpha1 * law.e1 + self.b0 * u_applied)
        dhat = st.dhat + Ts * (-self.alpha2 * g * num.sqrt(np.abs(law.e1)) * num.sign(law.e1))
        return ChannelState(z1, z2, yhat, dhat, integrate(Ts, st, law, hold))

    # --- float32 rounding of one step (float64 magnitudes) ---------------------------
    @property
    def fal_slope(self) -> float:
        """fal's steepest slope, 1 / sigma^(1 - rho) (inside |e| <= sigma)."""
        return 1.0 / self.gains.sigma ** (1.0 - self.gains.rho)

    def integrand(self, e):
        """|fal(e)| = min(|e| / sigma^(1-rho), |e|^rho) covers both of fal's zones."""
        return np.minimum(e * self.fal_slope, e ** self.gains.rho), self.fal_slope

    def command_rounding(self, a, scale, p, ch):
        g = self.gains
        fal_e, _ = self.integrand(a[p + "e"])
        fal_err = self.fal_slope * scale[p + "e"] + 4.0 * fal_e
        terms = a[p + "z2"] + a[p + "dhat"] + g.k1 * fal_err + g.k2 * scale[p + "s"] + g.k3
        if g.phi > 0:
            # sat(s / phi) is continuous, k3 / phi its steepest slope: no jump
            u = (terms + g.k3 / g.phi * scale[p + "s"]) / g.b0
            return u, np.zeros_like(u), {}
        # sign(s) jumps by 2 k3 / b0 where s is within its rounding of 0
        near = a[p + "s"] <= N_ROUND * U * scale[p + "s"]
        return terms / g.b0, np.where(near, 2.0 * g.k3 / g.b0, 0.0), {f"sign(s_{ch})": near}

    def command64(self, val):
        g = self.gains
        fal = np.where(np.abs(val["e"]) <= g.sigma, val["e"] / g.sigma ** (1.0 - g.rho),
                       np.abs(val["e"]) ** g.rho * np.sign(val["e"]))
        switch = np.clip(val["s"] / g.phi, -1.0, 1.0) if g.phi > 0 else np.sign(val["s"])
        return (val["z2"] - val["dhat"] + g.k1 * fal + g.k2 * val["s"] + g.k3 * switch) / g.b0


class Pi:
    """The PI baseline (kin-pi)::

        e = yK - y      u = (kp e + ki I) / b0      I += Ts e   (held as the ISMC's)

    z1, z2, yhat, dhat unused and 0; it reports s = e and e1 = 0."""

    name = "pi"

    def __init__(self, num: Numerics, gains: ChannelGains):
        self.num, self.gains = num, gains
        self.kp, self.ki, self.b0 = num.c(gains.kp), num.c(gains.ki), num.c(gains.b0)

    def start(self, yK, y) -> ChannelState:
        return zero_state(y)

    def law(self, st: ChannelState, yK, y) -> ChannelLaw:
        e = yK - y
        u = (self.kp * e + self.ki * st.I) / self.b0
        return ChannelLaw(e, e, np.zeros_like(e), e, u)

    def update(self, time: LawTime, st: ChannelState, law: ChannelLaw, yK, u_applied, hold) -> ChannelState:
        return ChannelState(st.z1, st.z2, st.yhat, st.dhat, integrate(time.Ts, st, law, hold))

    def integrand(self, e):
        return e, 1.0

    def command_rounding(self, a, scale, p, ch):
        g = self.gains
        u = (g.kp * scale[p + "e"] + g.ki * a[p + "I"]) / g.b0
        return u, np.zeros_like(u), {}

    def command64(self, val):
        g = self.gains
        return (g.kp * val["e"] + g.ki * val["I"]) / g.b0


class Ideal:
    """No velocity law (kin-only): the error is reported, nothing is commanded, no state
    moves; the simulator makes the plant's velocities follow vK, omegaK."""

    name = "ideal"

    def __init__(self, num: Numerics, gains: ChannelGains):
        self.num, self.gains = num, gains

    def start(self, yK, y) -> ChannelState:
        return zero_state(y)

    def law(self, st: ChannelState, yK, y) -> ChannelLaw:
        zero = np.zeros_like(y)
        return ChannelLaw(yK - y, zero, zero, zero, zero)

    def update(self, time: LawTime, st: ChannelState, law: ChannelLaw, yK, u_applied, hold) -> ChannelState:
        return st

    def integrand(self, e):
        return np.zeros_like(e), 0.0

    def command_rounding(self, a, scale, p, ch):
        zero = np.zeros_like(a[p + "e"])
        return zero, zero, {}

    def command64(self, val):
        return np.zeros_like(val["e"])


#: params.toml's velocity_loop choices -> their laws (C: wmr_laws.c's table, in this order)
VELOCITY_LAWS: dict[str, type[VelocityLaw]] = {law.name: law for law in (Ismc, Pi, Ideal)}
