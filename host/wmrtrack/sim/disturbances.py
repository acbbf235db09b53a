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


@dataclass(frozen=True)
class PaperTauD:
    """The paper's simulation disturbance (SPEC §3): tau_d = (sin t + cos t)(1, 1, 1)^T,
    D = -S^T tau_d divided by diag(m, J - m d^2)::

        d_v     = -scale (cos theta + sin theta)(sin t + cos t) / m
        d_omega = -scale (sin t + cos t) / (J - m d^2)
    """

    scale: float = 1.0

    def __call__(self, t: float, state, plant) -> tuple[np.ndarray, np.ndarray]:
        w = self.scale * (math.sin(t) + math.cos(t))
        theta = state[2]
        d_v = -(np.cos(theta) + np.sin(theta)) * w / plant.m
        d_omega = -w / (plant.J - plant.m * plant.d ** 2)
        return d_v, d_omega


DISTURBANCES = {"paper": PaperTauD}
