"""Actuator models: what torque the wheels get from the controller's command.

An actuator is called inside every RK4 stage as ``actuator(t, state, command, plant)
-> (tauL, tauR)`` in N m, where ``command`` is the controller's output of the current
period (held constant over it: zero-order hold) with arrays ``tauL, tauR, dutyL,
dutyR``. Models that depend on wheel speed (a DC motor) therefore see the speed change
within the period. New models register in ``ACTUATORS``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import check_rules


@dataclass(frozen=True)
class IdealTorque:
    """The paper's simulation: the wheels get exactly the applied torque of the controller."""

    RULES = ()

    def __post_init__(self):
        check_rules(self, self.RULES)

    def __call__(self, t: float, state, command, plant) -> tuple[np.ndarray, np.ndarray]:
        return command["tauL"], command["tauR"]


@dataclass(frozen=True)
class DcMotor:
    """A DC motor per wheel through a gearbox of ratio N, driven by PWM duty (design §3)::

        duty' = 0 if |duty| < deadband else clip(duty, -1, 1)
        tau   = kt / Ra (V_batt duty' - ke N phi_dot) N,   phi_dot = wheel speed

    and, with ``slip_max`` > 0, a speed-dependent loss of traction: the ground gets
    tau (1 - slip_max |v| / (|v| + slip_speed)). The controller's duty is its torque
    command over its tau_max, so tau_max should be the motor's stall torque
    kt V_batt N / Ra for the two to agree at standstill."""

    kt: float = 0.0186          # N m / A (a 12 V, 30:1 gear motor)
    ke: float = 0.0186          # V s / rad
    Ra: float = 2.0             # ohm
    V_batt: float = 12.0        # V
    N: float = 30.0             # gear ratio
    deadband: float = 0.05      # |duty| below which the motor does not move
    slip_max: float = 0.0       # largest fraction of torque lost to slip
    slip_speed: float = 0.5     # m/s at which half of slip_max is lost

    RULES = (("kt", ">", 0, "the torque constant"), ("ke", ">=", 0, "the back-EMF constant"),
             ("Ra", ">", 0, "the current divides by the armature resistance"),
             ("V_batt", ">", 0, "the supply"), ("N", ">", 0, "the gear ratio"),
             ("deadband", ">=", 0, "a fraction of full duty"), ("deadband", "<", 1, "a fraction of full duty"),
             ("slip_max", ">=", 0, "a fraction of torque"), ("slip_max", "<", 1, "a fraction of torque"),
             ("slip_speed", ">", 0, "the slip law divides by it"))

    def __post_init__(self):
        check_rules(self, self.RULES)

    @property
    def stall_torque(self) -> float:
        return self.kt * self.V_batt * self.N / self.Ra

    def __call__(self, t: float, state, command, plant) -> tuple[np.ndarray, np.ndarray]:
        v, omega = state[3], state[4]
        speeds = {"L": (v - plant.b * omega) / plant.r, "R": (v + plant.b * omega) / plant.r}
        traction = 1.0 - self.slip_max * np.abs(v) / (np.abs(v) + self.slip_speed) if self.slip_max else 1.0
        out = []
        for w in ("L", "R"):
            duty = np.clip(command["duty" + w], -1.0, 1.0)
            duty = np.where(np.abs(duty) < self.deadband, 0.0, duty)
            tau = self.kt / self.Ra * (self.V_batt * duty - self.ke * self.N * speeds[w]) * self.N
            out.append(tau * traction)
        return out[0], out[1]


ACTUATORS = {"ideal": IdealTorque, "dc-motor": DcMotor}
