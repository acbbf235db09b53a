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
disturbance models are evaluated at every stage. A batch's robots may take different
substeps: ``robot_substeps`` gives a robot that responds faster than the scenario's
own proportionally more (docs/measurements.md, "The plant's integrator"). ``theta`` is
continuous (not wrapped). Physical parameters may differ per robot (arrays of shape (N,)). With ideal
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
        return input_gains(self)[0]

    @property
    def b0_omega(self) -> float:
        """Plant input gain of the omega channel: b/((J - m d^2) r)."""
        return input_gains(self)[1]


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


#: RK4 substeps per period at most, a robot's (the C plant's WMR_SIM_MAX_SUBSTEPS)
MAX_SUBSTEPS = 100_000


def input_gains(p):
    """The input gains of a robot's parameters (PlantParams: floats) or of a batch's
    (PlantArrays: arrays): 1/(m r) of the v channel, b/((J - m d^2) r) of omega."""
    return 1.0 / (p.m * p.r), p.b / ((p.J - p.m * p.d ** 2) * p.r)


def robot_substeps(substeps: int, p: "PlantArrays", reference: PlantParams | None) -> np.ndarray:
    """Each robot's RK4 substeps, (N,) int. ``substeps`` are the reference robot's (the
    scenario's own). A robot whose velocity channels answer the same torque q times as
    fast as the reference's (q the larger ratio of its input gains 1/(m r) and
    b/((J - m d^2) r) to the reference's b0_v and b0_omega) takes substeps * 2^j, the
    power of two nearest q (the least j >= 0 with 2^j sqrt 2 >= q), at most
    MAX_SUBSTEPS: its step times its rate stays within sqrt 2 of the reference's.

    Why: RK4's error grows with the step times the robot's rates, and the angular rate
    grows as J - m d^2 shrinks, which a Monte Carlo's draws of m and J do (to 1/25 of the
    nominal robot's at +-20 %, and further for a few). The step that keeps the nominal
    robot within 1e-6 m over a run leaves such a robot 1e-3 m out (docs/measurements.md,
    "The plant's integrator"). Powers of two keep a batch to a few counts, each count's
    substep times made once a period. ``reference`` None: every robot takes ``substeps``."""
    counts = np.full(len(p.m), substeps, dtype=np.int64)
    if reference is None:
        return counts
    (gain_v, gain_omega), (ref_v, ref_omega) = input_gains(p), input_gains(reference)
    q = np.maximum(gain_v / ref_v, gain_omega / ref_omega)
    factor = np.full(len(p.m), math.sqrt(2.0))      # 2^j sqrt 2
    while True:
        more = (factor < q) & (2 * counts <= MAX_SUBSTEPS)
        if not more.any():
            return counts
        counts[more] *= 2
        factor[more] *= 2.0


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
                 substeps: int = 10, reference: PlantParams | None = None):
        if not 1 <= substeps <= MAX_SUBSTEPS:
            raise ValueError(f"substeps = {substeps} violates 1 <= substeps <= {MAX_SUBSTEPS}")
        self.p = PlantArrays.of(params)
        init = np.array(initial, float).reshape(5, len(params))
        self.state = np.vstack([init, np.zeros((WHEEL_ROWS, len(params)))])
        self.actuator = actuator
        self.disturbances = tuple(disturbances)
        self.substeps = substeps
        self.reference = reference
        self._set_gains()

    def _set_gains(self) -> None:
        """The input gains of the parameters, each robot's substeps from them, and the
        robots grouped by substeps (None when all take the same)."""
        p = self.p
        self.gain_v, self.gain_omega = input_gains(p)
        self.robot_substeps = robot_substeps(self.substeps, p, self.reference)
        counts = np.unique(self.robot_substeps)
        self._count = int(counts[0]) if len(counts) == 1 else self.substeps     # when all take the same
        self._groups = None if len(counts) <= 1 else [
            (int(c), idx, PlantArrays(*(getattr(p, f.name)[idx] for f in fields(p))), self.gain_v[idx],
             self.gain_omega[idx], tuple(_robots(d, idx) for d in self.disturbances))
            for c in counts for idx in [np.flatnonzero(self.robot_substeps == c)]]

    def scale_mass(self, factor: float) -> None:
        """A payload: m and J times ``factor`` from now on (a load spread as the body is)."""
        p = self.p
        self.p = PlantArrays(p.m * factor, p.d, p.r, p.b, p.J * factor, p.caster_offset)
        self._set_gains()

    def derivative(self, t: float, s: np.ndarray, command) -> np.ndarray:
        """State derivative of every robot; ``command`` None holds v and omega (ideal
        velocity tracking)."""
        return self._derivative(t, s, command, self.p, self.gain_v, self.gain_omega, self.disturbances)

    def _derivative(self, t: float, s: np.ndarray, command, p: PlantArrays, gain_v, gain_omega,
                    disturbances, hold: float | None = None) -> np.ndarray:
        """The derivative of the robots whose parameters, gains and models these are; a
        model that switches in time (switch_times) is called at ``hold`` (its value held
        over the piece of the period: _pieces), every other at t."""
        if command is None:
            dv = dw = np.zeros_like(s[3])
        else:
            tauL, tauR = self.actuator(t, s, command, p)
            dv = (tauL + tauR) * gain_v
            dw = (tauR - tauL) * gain_omega
            for dist in disturbances:
                a, b = dist(hold if hold is not None and hasattr(dist, "switch_times") else t, s, p)
                dv = dv + a
                dw = dw + b
        theta, v, omega = s[2], s[3], s[4]
        out = np.empty_like(s)
        out[0] = v * np.cos(theta)
        out[1] = v * np.sin(theta)
        out[2] = omega
        out[3] = dv
        out[4] = dw
        out[5] = (v - p.b * omega) / p.r
        out[6] = (v + p.b * omega) / p.r
        out[7] = np.hypot(v, omega * p.caster_offset)
        return out

    def advance(self, k: int, Ts: float, command, velocity=None) -> None:
        """Integrate from t_k = k Ts to t_{k+1} with the command held. ``velocity``
        (v, omega arrays) instead sets the plant's velocities and holds them."""
        s = self.state
        if velocity is not None:
            s = s.copy()
            s[3], s[4] = velocity
            command = None
        pieces = self._pieces(k, Ts)
        if self._groups is None:
            self.state = self._rk4(k, Ts, pieces, self._count, s, command, self.p, self.gain_v, self.gain_omega,
                                   self.disturbances)
            return
        out = np.empty_like(s)
        for count, idx, p, gain_v, gain_omega, disturbances in self._groups:
            cmd = None if command is None else {f: a[idx] if np.ndim(a) else a for f, a in command.items()}
            out[:, idx] = self._rk4(k, Ts, pieces, count, s[:, idx], cmd, p, gain_v, gain_omega, disturbances)
        self.state = out

    def _pieces(self, k: int, Ts: float) -> list[tuple[float, float]] | None:
        """Period k cut at the switch times strictly inside it (a disturbance's
        switch_times), as (start, end) pieces; None when none is inside."""
        start, end = k * Ts, (k + 1) * Ts
        inside = sorted({t for d in self.disturbances if hasattr(d, "switch_times")
                         for t in d.switch_times() if start < t < end})
        if not inside:
            return None
        bounds = [start, *inside, end]
        return list(zip(bounds[:-1], bounds[1:]))

    def _rk4(self, k: int, Ts: float, pieces, substeps: int, s: np.ndarray, command, *robots) -> np.ndarray:
        """Period k of RK4 at ``substeps`` of the robots ``robots`` describes (their
        parameters, gains and models, as _derivative takes them) from state s; a period
        with a switch inside (``pieces``: _pieces), each of its pieces at ``substeps``."""
        if pieces is None:
            h, hold = Ts / substeps, (k + 0.5) * Ts
            times = [(k + j / substeps) * Ts for j in range(substeps)]
            return self._substeps(s, command, h, times, hold, robots)
        for a, b in pieces:
            h = (b - a) / substeps
            s = self._substeps(s, command, h, [a + j * h for j in range(substeps)], (a + b) / 2, robots)
        return s

    def _substeps(self, s: np.ndarray, command, h: float, times, hold: float, robots) -> np.ndarray:
        """RK4 substeps of length h from each of ``times``."""
        for t in times:
            k1 = self._derivative(t, s, command, *robots, hold)
            k2 = self._derivative(t + h / 2, s + (h / 2) * k1, command, *robots, hold)
            k3 = self._derivative(t + h / 2, s + (h / 2) * k2, command, *robots, hold)
            k4 = self._derivative(t + h, s + h * k3, command, *robots, hold)
            s = s + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
        return s


def _robots(model, idx: np.ndarray):
    """A disturbance model for the robots ``idx`` of its batch: a model with per-robot
    data (a Monte Carlo's own ground fields) restricts itself by ``robots(idx)``; any
    other is the same for every robot."""
    restrict = getattr(model, "robots", None)
    return restrict(idx) if restrict is not None else model
