"""Closed-loop runs: the float64 plant, the measurement boundary, and a controller.

Per control period k (design §7, §11)::

    plant state at t_k --(measurement: rounded to float32 once)--> controller.step(k)
        --(applied torques, held over the period)--> plant.advance(k)

With the scenario's ``[sensors] kind = "exact"`` the frame is the measured state
(theta wrapped in float64, then rounded to float32); with ``"raw"`` it is the raw
sensor frame of design §8 (sim/sensors.py), preceded by a standstill phase in IDLE while
the firmware calibrates its gyro bias (the plant held still, frames k = 0 ... C - 1,
C = gyro_calib_samples, and on until every robot is ready to start, at most
STANDSTILL_LIMIT C frames in all; the run's steps are then controller frames C + k for
the standstill's length C). Either way
every controller model sees identical inputs. The scenario's events (sim/events.py) act
on the plant and the sensors before period k is measured. The kin-only baseline (``velocity_loop =
"ideal"``) commands no torque; the plant's velocities are set to vK, omegaK instead.

``run`` returns a :class:`Record`: one row per step, the plant state at t_k (what step
k measured) and everything step k computed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..golden.controller import FLOAT_FIELDS, INT_FIELDS, Controller, Mode
from ..scenario import InitialState, Scenario
from ..sil import CoreController, outputs_as_columns, pose_covariance_columns
from ..sim.cplant import CPlant, make_plant
from ..sim.events import EventClock
from ..sim.plant import STATE_FIELDS, PlantParams
from ..sim.sensors import RawSensors, measure_exact
from .controllers import StepController

#: controller models: the golden model in float64 or float32 (MIL), the C core (SIL)
MODELS = ("f64", "f32", "c")
#: the longest standstill, in calibration lengths, before a run gives up on a robot
#: that is not ready to start
STANDSTILL_LIMIT = 10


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


def make_controller(sc: Scenario, model: str, n: int) -> StepController:
    """A controller for n robots: golden model (f64, f32) or C core (c)."""
    if model not in MODELS:
        raise ValueError(f"unknown controller model {model!r}; expected one of {', '.join(MODELS)}")
    if model == "c":
        return CoreController(sc.controller, sc.reference, n)
    return Controller(sc.controller, sc.reference, model, n)


def calibration_steps(sc: Scenario) -> int:
    """Frames of the standstill phase before RUN (0 for measured-state scenarios), at
    least: ``run`` goes on while a robot is not ready to start."""
    return sc.controller.frontend.gyro_calib_samples if sc.sensors.kind == "raw" else 0


def run(sc: Scenario, model: str = "f32", plants: Sequence[PlantParams] | None = None,
        initials: Sequence[InitialState] | None = None, steps: int | None = None,
        seeds: Sequence[int] | None = None, controller: StepController | None = None,
        plant_backend: str = "numpy",
        progress: Callable[[int], None] | None = None,
        on_step: Callable[[int, dict[str, np.ndarray]], None] | None = None) -> Record:
    """Run scenario ``sc`` for N robots (N = len(plants), default 1 robot of the scenario).

    ``seeds`` seeds each robot's sensor noise (default: the scenario's seed + robot index).
    ``controller`` replaces the model's controller (a harness.controllers.StepController).
    ``plant_backend`` "c" runs the float64 plant in C (sim/cplant.py: the same to rounding,
    for sweeps); "numpy" is the reference. ``progress(1)`` is called after each period
    (a tqdm bar's ``update``), ``on_step(k, columns)`` once row k is filled (a live view)."""
    plants = list(plants) if plants is not None else [sc.plant]
    initials = list(initials) if initials is not None else [sc.initial] * len(plants)
    if len(initials) != len(plants):
        raise ValueError(f"{len(initials)} initial states for {len(plants)} plants")
    n = len(plants)
    seeds = list(seeds) if seeds is not None else [sc.seed + i for i in range(n)]
    steps = sc.steps if steps is None else steps
    Ts = sc.controller.Ts
    init = np.array([[getattr(s, f) for s in initials] for f in STATE_FIELDS], float)
    plant = make_plant(plant_backend, plants, init, sc.actuator, sc.disturbances, sc.substeps, sc.plant)
    ctrl = controller if controller is not None else make_controller(sc, model, n)
    dtype = np.float64 if model == "f64" and controller is None else np.float32
    raw = RawSensors(sc.sensors, sc.controller, seeds, Ts) if sc.sensors.kind == "raw" else None
    kind = "raw" if raw is not None else "measured"
    ideal = sc.controller.velocity_loop == "ideal"

    cols: dict[str, np.ndarray] = {"k": np.arange(steps, dtype=np.int64),
                                   "t": np.arange(steps, dtype=np.int64) * Ts}
    for f in STATE_FIELDS:
        cols[f] = np.empty((steps, n), float)
    for f in FLOAT_FIELDS:
        cols[f] = np.empty((steps, n), dtype)
    for f, t in INT_FIELDS.items():
        cols[f] = np.empty((steps, n), t)

    # the estimator's pose covariance, where the controller has one to give (not a run
    # file's column: the MCAP form's /estimate carries it)
    covariance = getattr(ctrl, "pose_covariance", None)
    if covariance is not None:
        for c in covariance():
            cols[c] = np.empty((steps, n), float)
    # standstill, the plant held and the robots IDLE: the calibration's frames, then, for
    # a controller that can say (not a board over its link), more until every robot is
    # ready to start (a gyro sample lost to imu_dropout, a UWB fix the EKF waits for)
    k0 = calibration_steps(sc)
    ready = getattr(ctrl, "ready", None)
    j = 0
    # the C core this run made itself (a controller passed in keeps its own step: a board's
    # frames are sent from it) runs without Python per step where it can
    own_core = controller is None and isinstance(ctrl, CoreController)
    in_c = own_core and isinstance(plant, CPlant) and on_step is None
    if in_c and raw is not None and k0 > 0:
        plant.stand_raw(ctrl, raw, k0, Ts)       # the calibration's frames, as the loop below takes them
        j = k0
    while j < k0 or (raw is not None and ready is not None and j < STANDSTILL_LIMIT * k0 and not np.all(ready())):
        ctrl.step(j, raw.frame(j, plant.state), kind)
        j += 1
    k0 = j
    started = ctrl.start()
    if not np.all(started):
        raise RuntimeError(f"robots {np.flatnonzero(~np.asarray(started)).tolist()} did not enter RUN")
    events = EventClock(sc.events, Ts)
    if in_c:
        _run_in_c(plant, ctrl, raw, events, cols, steps, k0, Ts, ideal, covariance, progress)
        return Record(cols, sc.name, model)
    # the C core's outputs kept as its records and named as columns once, at the end (a
    # live view reads the columns as they fill: it gets them step by step)
    records = np.empty((steps, n), ctrl.out_dtype) if own_core and on_step is None else None
    for k in range(steps):
        events.due(k, plant, raw)
        for i, f in enumerate(STATE_FIELDS):
            cols[f][k] = plant.state[i]
        frame = raw.frame(k0 + k, plant.state) if raw is not None else measure_exact(plant.state)
        if records is not None:
            records[k] = ctrl.step_records(k0 + k, frame, kind)
            out = records[k]
        else:
            out = ctrl.step(k0 + k, frame, kind)
            for f, a in out.items():
                cols[f][k] = a
        if covariance is not None:
            for c, a in covariance().items():
                cols[c][k] = a
        command = {f: out[f].astype(float) for f in ("tauL", "tauR", "dutyL", "dutyR")}
        velocity = None
        if ideal:   # kin-only: a robot in RUN moves at vK, omegaK; stopped otherwise
            running = out["mode"] == Mode.RUN
            velocity = (np.where(running, out["vK"].astype(float), 0.0),
                        np.where(running, out["omegaK"].astype(float), 0.0))
        plant.advance(k, Ts, command, velocity)
        if progress is not None:
            progress(1)
        if on_step is not None:
            on_step(k, cols)
    if records is not None:
        for f, a in outputs_as_columns(records.reshape(-1)).items():
            cols[f][:] = a.reshape(steps, n)
    return Record(cols, sc.name, model)


def _run_in_c(plant: CPlant, ctrl: CoreController, raw: RawSensors | None, events: EventClock, cols, steps: int,
              k0: int, Ts: float, ideal: bool, covariance, progress) -> None:
    """The loop above for the C core on the C plant, in C: one call from each event to
    the next (an event acts on the plant and the sensors between calls), the raw
    sensors' random draws of a call made before it. Every column is the Python loop's
    to the bit (tests/test_plant_c.py)."""
    k = 0
    while k < steps:
        events.due(k, plant, raw)           # every event of period k and before: the next is later
        upcoming = events.next_due()
        end = steps if upcoming is None else min(steps, upcoming)
        if raw is None:
            record, out = plant.run_exact(ctrl, k, end - k, k0 + k, Ts, ideal)
        else:
            record, out, P = plant.run_raw(ctrl, raw, k, end - k, k0 + k, Ts, ideal)
            if covariance is not None:
                for c, a in pose_covariance_columns(P).items():
                    cols[c][k:end] = a
        chunk = dict(zip(STATE_FIELDS, record))
        chunk.update((f, a.reshape(end - k, -1)) for f, a in outputs_as_columns(out.reshape(-1)).items())
        for f, a in chunk.items():
            if k == 0 and end == steps:
                cols[f] = a                  # one call made the whole run: its arrays are the columns
            else:
                cols[f][k:end] = a
        if progress is not None:
            progress(end - k)
        k = end
    if covariance is not None and raw is None:
        # measured frames never reach the estimator: its covariance stays as it started
        for c, a in covariance().items():
            cols[c][:] = a
