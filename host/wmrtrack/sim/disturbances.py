"""Disturbance models of the simulator: accelerations added to v-dot and omega-dot.

A model is built from its scenario table (``[[disturbance]]`` with ``kind = ...``) and
called inside every RK4 stage as ``model(t, state, plant) -> (d_v, d_omega)``: arrays
of shape (N,) or values that broadcast to it, in m/s^2 and rad/s^2; ``t`` is a float. Models sum. New models register in
``DISTURBANCES`` with the parameters they accept; the scenario loader refuses any other
key, naming it.
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np

from ..config import check_rules


@dataclass(frozen=True)
class PaperTauD:
    """The paper's simulation disturbance (design §3): tau_d = (sin t + cos t)(1, 1, 1)^T,
    D = -S^T tau_d divided by diag(m, J - m d^2)::

        d_v     = -scale (cos theta + sin theta)(sin t + cos t) / m
        d_omega = -scale (sin t + cos t) / (J - m d^2)
    """

    scale: float = 1.0

    RULES = ()      # any finite scale (0 switches it off, negative reverses it)

    def __post_init__(self):
        check_rules(self, self.RULES)

    def __call__(self, t: float, state, plant) -> tuple[np.ndarray, np.ndarray]:
        w = self.scale * (math.sin(t) + math.cos(t))
        theta = state[2]
        d_v = -(np.cos(theta) + np.sin(theta)) * w / plant.m
        d_omega = -w / (plant.J - plant.m * plant.d ** 2)
        return d_v, d_omega


@dataclass(frozen=True)
class OmniRollers:
    """The caster's rollers (design §3): its effective radius varies with the roller angle,
    felt as a periodic disturbance whose phase is the caster's rolling distance s times
    ``rollers`` / r_caster (one period per roller)::

        d_v     = amp_v     sin(rollers s / r_caster)
        d_omega = amp_omega sin(rollers s / r_caster + phase)

    The frequency is rollers x caster revolutions per second. The caster sits at
    ``plant.caster_offset`` along X; s integrates its ground speed (a plant state)."""

    rollers: int = 20
    r_caster: float = 0.025     # m
    amp_v: float = 0.2          # m/s^2
    amp_omega: float = 0.5      # rad/s^2
    phase: float = 1.0          # rad

    RULES = (("rollers", ">", 0, "a caster has rollers"),
             ("r_caster", ">", 0, "the roller phase divides by the caster's radius"))

    def __post_init__(self):
        check_rules(self, self.RULES)

    def __call__(self, t: float, state, plant) -> tuple[np.ndarray, np.ndarray]:
        angle = self.rollers * state[7] / self.r_caster
        return self.amp_v * np.sin(angle), self.amp_omega * np.sin(angle + self.phase)


@dataclass(frozen=True)
class UnevenGround:
    """A seeded field of Gaussian bumps and dips over the area, crossed by both wheels:
    height z(p) = sum h_i exp(-|p - c_i|^2 / (2 w_i^2)), heights uniform in +-[h_min, h_max].
    The wheels feel gravity along the local slope and, when crossing, the vertical
    acceleration of the curvature (the impulse of a bump)::

        slope_w = dz/ds at wheel w along the heading,  curv_w = d2z/ds2 there
        d_v     = -g (slope_L + slope_R) / 2 - impulse v^2 (curv_L + curv_R) / 2
        d_omega = -k_omega (slope_R - slope_L)        (the yaw couple of a tilted axle)

    ``per_robot(seeds)`` gives each robot of a batch its own field (Monte Carlo).
    """

    seed: int = 1
    bumps: int = 60
    area: float = 8.0           # m, square side
    h_min: float = 0.01         # m
    h_max: float = 0.03         # m
    width: float = 0.15         # m, Gaussian sigma
    impulse: float = 1.0        # weight of the crossing term
    k_omega: float = 2.0        # rad/s^2 per unit slope difference, the yaw couple

    RULES = (("bumps", ">=", 0, "a count of bumps"), ("area", ">", 0, "the field's side"),
             ("h_min", ">=", 0, "heights are magnitudes; the sign is drawn"),
             ("h_max", ">=", "h_min", "the height range"),
             ("width", ">", 0, "each bump's Gaussian divides by its width"),
             ("impulse", ">=", 0, "a weight"))

    def __post_init__(self):
        check_rules(self, self.RULES)
        c, h = self._field(self.seed)
        object.__setattr__(self, "_c", c)     # bump centres (bumps, 2), or (N, bumps, 2) per robot
        object.__setattr__(self, "_h", h)     # signed heights (bumps,), or (N, bumps)

    def _field(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng(seed)
        c = rng.uniform(0.0, self.area, (self.bumps, 2))
        h = rng.uniform(self.h_min, self.h_max, self.bumps) * rng.choice([-1.0, 1.0], self.bumps)
        return c, h

    def per_robot(self, seeds) -> "UnevenGround":
        """The same model with robot i on the field of ``seeds[i]`` (each robot's field
        is the one a single-robot run with that seed sees)."""
        fields = [self._field(int(s)) for s in seeds]
        return self._on(np.stack([c for c, _ in fields]), np.stack([h for _, h in fields]))

    def robots(self, idx) -> "UnevenGround":
        """The model for the robots ``idx`` of a batch (sim/plant.py, robots grouped by
        substeps): their own fields when each robot has one, else this one."""
        return self if self._c.ndim == 2 else self._on(self._c[idx], self._h[idx])

    def _on(self, c: np.ndarray, h: np.ndarray) -> "UnevenGround":
        """This model's parameters with the bumps c (centres) and h (heights)."""
        out = UnevenGround(**{f: getattr(self, f) for f in self.__dataclass_fields__})
        object.__setattr__(out, "_c", c)
        object.__setattr__(out, "_h", h)
        return out

    def height(self, px, py):
        dx = np.asarray(px)[..., None] - self._c[..., 0]
        dy = np.asarray(py)[..., None] - self._c[..., 1]
        return np.sum(self._h * np.exp(-(dx * dx + dy * dy) / (2 * self.width ** 2)), axis=-1)

    def slope_curvature(self, px, py, cth, sth):
        c, h = self._c, self._h
        w2 = self.width ** 2
        dx = px[..., None] - c[..., 0]
        dy = py[..., None] - c[..., 1]
        g = h * np.exp(-(dx * dx + dy * dy) / (2 * w2))
        u = dx * cth[..., None] + dy * sth[..., None]          # distance along the heading
        slope = np.sum(-g * u / w2, axis=-1)
        curv = np.sum(g * (u * u / w2 - 1.0) / w2, axis=-1)
        return slope, curv

    def __call__(self, t: float, state, plant) -> tuple[np.ndarray, np.ndarray]:
        x, y, theta, v = state[0], state[1], state[2], state[3]
        cth, sth = np.cos(theta), np.sin(theta)
        b = plant.b
        sl, cl = self.slope_curvature(x - b * sth, y + b * cth, cth, sth)    # left wheel
        sr, cr = self.slope_curvature(x + b * sth, y - b * cth, cth, sth)    # right wheel
        d_v = -9.81 * 0.5 * (sl + sr) - self.impulse * v * v * 0.5 * (cl + cr)
        d_omega = -self.k_omega * (sr - sl)
        return d_v, d_omega


@dataclass(frozen=True)
class Ramp:
    """A field tilted by ``grade_deg`` whose fall line points along ``direction`` (rad, in
    the world frame): a robot on the paper's circle drives up it and down it every lap.
    Gravity on the centre of mass, which sits ``plant.d`` ahead of the axle, as the
    paper's disturbance enters the model (S^T of the force, divided as it divides)::

        d_v     =  g sin(grade) cos(theta - direction)
        d_omega = -m g d sin(grade) sin(theta - direction) / (J - m d^2)

    (the along-track share accelerates the robot downhill; the lateral share, held by
    the wheels at the axle, turns the offset centre of mass downhill)."""

    grade_deg: float = 3.0
    direction: float = 0.0      # rad

    RULES = (("grade_deg", ">=", -30.0, "a drivable grade"), ("grade_deg", "<=", 30.0, "a drivable grade"))

    def __post_init__(self):
        check_rules(self, self.RULES)

    def __call__(self, t: float, state, plant) -> tuple[np.ndarray, np.ndarray]:
        g_sin = 9.81 * math.sin(math.radians(self.grade_deg))
        rel = state[2] - self.direction
        d_v = g_sin * np.cos(rel)
        d_omega = -(plant.m * g_sin * plant.d) * np.sin(rel) / (plant.J - plant.m * plant.d ** 2)
        return d_v, d_omega


@dataclass(frozen=True)
class CasterStick:
    """The caster's roller sticks for ``duration`` s from ``t`` (a pebble, a hair round
    its axle): a constant pulse of drag and turn while it does::

        d_v = amp_v,  d_omega = amp_omega   for t <= time < t + duration, else 0."""

    t: float = 15.0             # s of the run's clock (the plant's: RUN starts at 0)
    duration: float = 0.5       # s
    amp_v: float = -1.0         # m/s^2
    amp_omega: float = 3.0      # rad/s^2

    RULES = (("t", ">=", 0, "s from the start of RUN"), ("duration", ">", 0, "a pulse lasts"))

    def __post_init__(self):
        check_rules(self, self.RULES)

    def switch_times(self) -> tuple[float, float]:
        """When the pulse switches on and off. The plant splits a period at a switch inside
        it and calls the model at each piece's midpoint for all the piece's stages, so RK4
        integrates a constant on each piece, exactly (an edge between two stages of one
        substep made its error first order: docs/measurements.md)."""
        return self.t, self.t + self.duration

    def __call__(self, t: float, state, plant) -> tuple[np.ndarray, np.ndarray]:
        on = self.t <= t < self.t + self.duration
        return (self.amp_v if on else 0.0), (self.amp_omega if on else 0.0)


DISTURBANCES = {"paper": PaperTauD, "omni-rollers": OmniRollers, "uneven-ground": UnevenGround, "ramp": Ramp,
                "caster-stick": CasterStick}
