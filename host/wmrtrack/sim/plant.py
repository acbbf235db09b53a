"""The robot on the ground (design §3), always in float64.

State rows ``(x, y, theta, v, omega, phiL, phiR, s_caster)`` for N robots, shape (8, N)::

    x' = v cos(theta)    y' = v sin(theta)    theta' = omega
    v'     = (tauL + tauR) / (m r)             + d_v(t, q)
    omega' = b (tauR - tauL) / ((J - m d^2) r) + d_omega(t, q)
    phiL'  = (v - b omega) / r                 phiR' = (v + b omega) / r
    s_caster' = |(v, omega caster_offset)|     (the caster's rolling distance)

(the wheel angles, rad, are what the simulated encoders count; the caster's distance
drives the omni-wheel roller disturbance)

integrated by classical RK4 with ``substeps`` steps per control period; the
controller's command is held over the period (zero-order hold) and the actuator and
disturbance models are evaluated at every stage. ``theta`` is continuous (not
wrapped). Physical parameters may differ per robot (arrays of shape (N,)). With ideal
velocity tracking (the kin-only baseline) the commanded v, omega replace the plant's
at t_k and are held: the dynamics, actuator and disturbances drop out and only the
kinematics remain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np

from ..config import ConfigError


@dataclass(frozen=True)
class PlantParams:
    """Physical parameters of the robot (design §3)."""

    m: float = 4.5       # kg
    d: float = 0.2       # m, mass centre ahead of the wheel axle
    r: float = 0.0635    # m, wheel radius
    b: float = 0.166     # m, half the wheel track
    J: float = 0.25      # kg m^2
    caster_offset: float = 0.25  # m, the omni caster ahead of the axle (its rolling distance drives the rollers)

    @property
    def b0_v(self) -> float:
        """Plant input gain of the v channel: 1/(m r)."""
        return 1.0 / (self.m * self.r)

    @property
    def b0_omega(self) -> float:
        """Plant input gain of the omega channel: b/((J - m d^2) r)."""
        return self.b / ((self.J - self.m * self.d ** 2) * self.r)


def validate_plant(p: PlantParams) -> None:
    """Raise ConfigError listing every physically impossible plant parameter."""
    broken = []
    for f in fields(p):
        val = getattr(p, f.name)
        least, rule = (0.0, ">= 0") if f.name in ("d", "caster_offset") else (None, "> 0")
        ok = math.isfinite(val) and (val >= 0.0 if least is not None else val > 0.0)
        if not ok:
            broken.append(f"plant.{f.name} = {val!r} violates {f.name} {rule} and finite")
    if not broken and p.J - p.m * p.d ** 2 <= 0:
        broken.append(f"plant.J = {p.J!r} violates J - m d^2 > 0 (= {p.J - p.m * p.d ** 2:g})")
    if broken:
        raise ConfigError("invalid plant parameters:\n  " + "\n  ".join(broken))


STATE_FIELDS = ("x", "y", "theta", "v", "omega")
WHEEL_ROWS = 3   # phiL, phiR, s_caster after the STATE_FIELDS


@dataclass(frozen=True)
class PlantArrays:
    """Physical parameters as float64 arrays of shape (N,)."""

    m: np.ndarray
    d: np.ndarray
    r: np.ndarray
    b: np.ndarray
    J: np.ndarray
    caster_offset: np.ndarray

    @classmethod
    def of(cls, params: Sequence[PlantParams]) -> "PlantArrays":
        for p in params:
            validate_plant(p)
        return cls(*(np.array([getattr(p, f) for p in params], float)
                     for f in ("m", "d", "r", "b", "J", "caster_offset")))


class Plant:
    def __init__(self, params: Sequence[PlantParams], initial: np.ndarray, actuator, disturbances,
                 substeps: int = 10):
        if substeps < 1:
            raise ValueError(f"substeps = {substeps} violates substeps >= 1")
        self.p = PlantArrays.of(params)
        init = np.array(initial, float).reshape(5, len(params))
        self.state = np.vstack([init, np.zeros((WHEEL_ROWS, len(params)))])
        self.actuator = actuator
        self.disturbances = tuple(disturbances)
        self.substeps = substeps
        p = self.p
        self.gain_v = 1.0 / (p.m * p.r)
        self.gain_omega = p.b / ((p.J - p.m * p.d ** 2) * p.r)

    def scale_mass(self, factor: float) -> None:
        """A payload: m and J times ``factor`` from now on (a load spread as the body is)."""
        p = self.p
        self.p = PlantArrays(p.m * factor, p.d, p.r, p.b, p.J * factor, p.caster_offset)
        self.gain_v = 1.0 / (self.p.m * self.p.r)
        self.gain_omega = self.p.b / ((self.p.J - self.p.m * self.p.d ** 2) * self.p.r)

    def derivative(self, t: float, s: np.ndarray, command) -> np.ndarray:
        """State derivative; ``command`` None holds v and omega (ideal velocity tracking)."""
        if command is None:
            dv = dw = np.zeros_like(s[3])
        else:
            tauL, tauR = self.actuator(t, s, command, self.p)
            dv = (tauL + tauR) * self.gain_v
            dw = (tauR - tauL) * self.gain_omega
            for dist in self.disturbances:
                a, b = dist(t, s, self.p)
                dv = dv + a
                dw = dw + b
        theta, v, omega = s[2], s[3], s[4]
        out = np.empty_like(s)
        out[0] = v * np.cos(theta)
        out[1] = v * np.sin(theta)
        out[2] = omega
        out[3] = dv
        out[4] = dw
        out[5] = (v - self.p.b * omega) / self.p.r
        out[6] = (v + self.p.b * omega) / self.p.r
        out[7] = np.hypot(v, omega * self.p.caster_offset)
        return out

    def advance(self, k: int, Ts: float, command, velocity=None) -> None:
        """Integrate from t_k = k Ts to t_{k+1} with the command held. ``velocity``
        (v, omega arrays) instead sets the plant's velocities and holds them."""
        h = Ts / self.substeps
        s = self.state
        if velocity is not None:
            s = s.copy()
            s[3], s[4] = velocity
            command = None
        for j in range(self.substeps):
            t = (k + j / self.substeps) * Ts
            k1 = self.derivative(t, s, command)
            k2 = self.derivative(t + h / 2, s + (h / 2) * k1, command)
            k3 = self.derivative(t + h / 2, s + (h / 2) * k2, command)
            k4 = self.derivative(t + h, s + h * k3, command)
            s = s + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
        self.state = s
