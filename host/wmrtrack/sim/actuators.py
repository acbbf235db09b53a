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


@dataclass(frozen=True)
class IdealTorque:
    """The paper's simulation: the wheels get exactly the applied torque of the controller."""

    def __call__(self, t: float, state, command, plant) -> tuple[np.ndarray, np.ndarray]:
        return command["tauL"], command["tauR"]


ACTUATORS = {"ideal": IdealTorque}
