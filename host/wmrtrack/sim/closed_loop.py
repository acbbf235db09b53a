"""Closed-loop runs: the float64 plant, the measurement boundary, and a controller.

Per control period k (SPEC §7, §11)::

    plant state at t_k --(measurement: rounded to float32 once)--> controller.step(k)
        --(applied torques, held over the period)--> plant.advance(k)

The measured-state frame carries theta wrapped to (-pi, pi] in float64 before the
rounding, as a heading sensor would report it. The rounding is the same for every
controller model, so float64 and float32 controllers see identical inputs.

``run`` returns a :class:`Record`: one row per step, the plant state at t_k (what step
k measured) and everything step k computed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..config import PlantParams
from ..golden.controller import FLOAT_FIELDS, INT_FIELDS, MEASURED_FIELDS, Controller
from ..golden.numerics import wrap_f64
from ..scenario import InitialState, Scenario
from .plant import STATE_FIELDS, Plant

#: controller models: the golden model in float64 or float32 (MIL), the C core (SIL)
MODELS = ("f64", "f32", "c")


@dataclass
class Record:
    """Columns of a run: name -> array of shape (steps, N) (``k`` and ``t``: (steps,))."""

    columns: dict[str, np.ndarray]
    scenario: str
    model: str

    @property
    def steps(self) -> int:
        return len(self.columns["k"])

    @property
    def n(self) -> int:
        return self.columns["x"].shape[1]

    def robot(self, i: int) -> dict[str, np.ndarray]:
        """The columns of robot i as 1-d arrays."""
        return {name: (a if a.ndim == 1 else a[:, i]) for name, a in self.columns.items()}


def measure_exact(state: np.ndarray) -> dict[str, np.ndarray]:
    """The measured-state frame of the exact-state sensor: float32 values."""
    x, y, theta, v, omega = state
    values = (x, y, wrap_f64(theta), v, omega)
    return {f: np.asarray(a, np.float32) for f, a in zip(MEASURED_FIELDS, values)}


def make_controller(sc: Scenario, model: str, n: int):
    """A controller for n robots: golden model (f64, f32) or C core (c)."""
    if model not in MODELS:
        raise ValueError(f"unknown controller model {model!r}; expected one of {', '.join(MODELS)}")
    if model == "c":
        from ..core import CoreController
        return CoreController(sc.controller, sc.reference, n)
    return Controller(sc.controller, sc.reference, model, n)


def run(sc: Scenario, model: str = "f32", plants: Sequence[PlantParams] | None = None,
        initials: Sequence[InitialState] | None = None, steps: int | None = None) -> Record:
    """Run scenario ``sc`` for N robots (N = len(plants), default 1 robot of the scenario)."""
    plants = list(plants) if plants is not None else [sc.plant]
    initials = list(initials) if initials is not None else [sc.initial] * len(plants)
    if len(initials) != len(plants):
        raise ValueError(f"{len(initials)} initial states for {len(plants)} plants")
    n = len(plants)
    steps = sc.steps if steps is None else steps
    Ts = sc.controller.Ts
    init = np.array([[getattr(s, f) for s in initials] for f in STATE_FIELDS], float)
    plant = Plant(plants, init, sc.actuator, sc.disturbances, sc.substeps)
    ctrl = make_controller(sc, model, n)
    dtype = np.float64 if model == "f64" else np.float32

    cols: dict[str, np.ndarray] = {"k": np.arange(steps, dtype=np.int64),
                                   "t": np.arange(steps, dtype=np.int64) * Ts}
    for f in STATE_FIELDS:
        cols[f] = np.empty((steps, n), float)
    for f in FLOAT_FIELDS:
        cols[f] = np.empty((steps, n), dtype)
    for f, t in INT_FIELDS.items():
        cols[f] = np.empty((steps, n), t)

    ctrl.start()
    for k in range(steps):
        for i, f in enumerate(STATE_FIELDS):
            cols[f][k] = plant.state[i]
        out = ctrl.step(k, measure_exact(plant.state))
        for f, a in out.items():
            cols[f][k] = a
        plant.advance(k, Ts, {f: out[f].astype(float) for f in ("tauL", "tauR", "dutyL", "dutyR")})
    return Record(cols, sc.name, model)

