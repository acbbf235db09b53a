"""Events of the simulator: what happens to the robot once, at a given time of its run.

A scenario lists them as ``[[event]]`` tables with ``kind = ...`` and ``t`` (s from the
start of RUN; the standstill of the gyro calibration comes before it). An event takes
effect at the first period k of the run with k Ts >= t, before that period is measured:

- ``lift``: the robot is lifted and put down elsewhere (a kidnapped robot, a bump that
  throws it): its pose jumps by (dx, dy) m and dtheta rad, its velocities and wheel
  angles kept. The encoders see nothing of it; the gyro sees no rotation; only UWB does.
- ``uwb-off``: the UWB module stops reporting for good (its power, its antenna, the
  anchors' batteries); ranges already on their way still arrive.
- ``push``: an impulse on the body (a kick, a collision): v and omega jump by dv m/s and
  domega rad/s.
- ``payload``: a load put on the robot, the controller not told: m and J times
  mass_factor from then on (a load spread as the body is).

Both the numpy and the C plant take them (they only change the state between periods),
as do `sim`, the report's runs and the HIL (hil/session.py). New events register in
``EVENTS``; the scenario loader refuses any other kind or key, naming it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import check_rules

_T_RULES = (("t", ">=", 0, "s from the start of RUN"),)


@dataclass(frozen=True)
class Lift:
    """The pose jumps by (dx, dy, dtheta) at t."""

    t: float
    dx: float = 0.0          # m
    dy: float = 0.0          # m
    dtheta: float = 0.0      # rad

    RULES = _T_RULES + (("dtheta", ">=", -6.2832, "within a turn"), ("dtheta", "<=", 6.2832, "within a turn"))

    def __post_init__(self):
        check_rules(self, self.RULES)

    def apply(self, plant, sensors) -> None:
        plant.state[0] += self.dx
        plant.state[1] += self.dy
        plant.state[2] += self.dtheta


@dataclass(frozen=True)
class UwbOff:
    """The UWB module reports nothing more from t on."""

    t: float

    RULES = _T_RULES

    def __post_init__(self):
        check_rules(self, self.RULES)

    def apply(self, plant, sensors) -> None:
        if sensors is not None:
            sensors.uwb_off = True


@dataclass(frozen=True)
class Push:
    """v and omega jump by (dv, domega) at t."""

    t: float
    dv: float = 0.0          # m/s
    domega: float = 0.0      # rad/s

    RULES = _T_RULES

    def __post_init__(self):
        check_rules(self, self.RULES)

    def apply(self, plant, sensors) -> None:
        plant.state[3] += self.dv
        plant.state[4] += self.domega


@dataclass(frozen=True)
class Payload:
    """m and J times mass_factor from t on."""

    t: float
    mass_factor: float = 1.5

    RULES = _T_RULES + (("mass_factor", ">", 0, "a mass"), ("mass_factor", "<=", 10, "ten times the robot"))

    def __post_init__(self):
        check_rules(self, self.RULES)

    def apply(self, plant, sensors) -> None:
        plant.scale_mass(self.mass_factor)


EVENTS = {"lift": Lift, "uwb-off": UwbOff, "push": Push, "payload": Payload}


class EventClock:
    """Fires a scenario's events at their periods: ``due(k)`` applies those of run period k."""

    def __init__(self, events, Ts: float):
        self.at = sorted(((int(np.ceil(round(e.t / Ts, 9))), i, e) for i, e in enumerate(events)),
                         key=lambda a: a[:2])

    def due(self, k: int, plant, sensors) -> list:
        fired = []
        while self.at and self.at[0][0] <= k:
            _, _, event = self.at.pop(0)
            event.apply(plant, sensors)
            fired.append(event)
        return fired

    def next_due(self) -> int | None:
        """The run period of the next event not yet applied, or None."""
        return self.at[0][0] if self.at else None


def disturbed_at(sc) -> float | None:
    """The time (s of RUN) of the scenario's first disturbance that happens at a time:
    an event, or a caster that sticks; None for a scenario without one (a ramp is
    always there)."""
    from .disturbances import CasterStick
    times = [e.t for e in sc.events] + [d.t for d in sc.disturbances if isinstance(d, CasterStick)]
    return min(times) if times else None
