"""The float64 plant in C (host/csrc/wmr_plant.c) behind the interface of
:class:`~wmrtrack.sim.plant.Plant`: the same equations, RK4, substeps and models for a
batch of robots in one call per period, for Monte Carlo sweeps (``--plant c``).

Each actuator and disturbance model of the scenario is described to C by
:func:`c_models`; a model without a C implementation is refused by name (run it with
the numpy plant). One period agrees with the numpy plant to rounding: the C plant's
sin, cos, hypot and the bumps' exp are its own, each within an ulp of libm's (libm's
sincos was a quarter of a `paper` sweep's time), and numpy sums every bump of the
uneven ground pairwise where C sums in order of x only the bumps within
:func:`ground_cutoff` of the wheel (what the others add together is below
GROUND_OMITTED). tests/test_plant_c.py pins one period at 1e-12 relative.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..native import load_extension
from .actuators import DcMotor, IdealTorque
from .disturbances import CasterStick, OmniRollers, PaperTauD, Ramp, UnevenGround
from .plant import MAX_SUBSTEPS, WHEEL_ROWS, Plant, PlantArrays, PlantParams, robot_substeps

PLANT_BACKENDS = ("numpy", "c")
#: the most all the bumps the C plant skips may add to a wheel's slope (1) or curvature (1/m)
GROUND_OMITTED = 1e-13
#: the radius, in cutoffs, a wheel moves within on its list of near bumps (wmr_plant.h,
#: near_margin): a wheel moves 4 mm a period at 0.4 m/s, so a `field` wheel (cutoff 1.35
#: m, margin 2.1 cm) lists its bumps again about every 5 periods (some 350 evaluations),
#: and its list holds 4.9 bumps on average over a run against the disk's 4.7 (6.3 at an
#: eighth of the cutoff, 6 % slower sweeps); the sums are the same bits as a scan's
NEAR_MARGIN = 1.0 / 64.0


def ground_cutoff(model: UnevenGround) -> float:
    """The radius (m) beyond which the C plant skips a bump: the smallest k widths
    (in quarter widths) at which ``bumps`` of the tallest bumps, all k widths away, add
    at most GROUND_OMITTED. At a distance r = k w a bump adds at most h_max k e^(-k^2/2)
    / w to the slope (|u| <= r) and h_max (k^2 + 1) e^(-k^2/2) / w^2 to the curvature,
    and both fall with r beyond k = 1, so no bump farther away adds more."""
    w, h = float(model.width), float(model.h_max)
    k = 1.0
    while model.bumps * h * max(k / w, (k * k + 1.0) / (w * w)) * math.exp(-k * k / 2.0) > GROUND_OMITTED:
        k += 0.25
    return k * w


class PlantBackendError(ValueError):
    """The C plant cannot run this scenario (a model it does not implement), or is not built."""


_lib = None


def load():
    """The C plant extension, checked against its sources in the repository."""
    global _lib
    if _lib is None:
        _lib = load_extension("plant", "the C plant extension", PlantBackendError)
    return _lib


def c_models(ffi, lib, actuator, disturbances, n: int):
    """(actuator struct, disturbance array, keep-alive list) for the scenario's models."""
    act = ffi.new("wmr_sim_actuator_t *")
    if isinstance(actuator, IdealTorque):
        act.kind = lib.WMR_SIM_ACT_IDEAL
    elif isinstance(actuator, DcMotor):
        act.kind = lib.WMR_SIM_ACT_DC_MOTOR
        for f in ("kt", "ke", "Ra", "V_batt", "N", "deadband", "slip_max", "slip_speed"):
            setattr(act, f, float(getattr(actuator, f)))
    else:
        raise PlantBackendError(f"the C plant has no actuator model {type(actuator).__name__}: use --plant numpy")
    dist = ffi.new("wmr_sim_disturbance_t[]", max(1, len(disturbances)))
    keep = []
    for d, model in zip(dist, disturbances):
        if isinstance(model, PaperTauD):
            d.kind, d.scale = lib.WMR_SIM_DIST_PAPER, float(model.scale)
        elif isinstance(model, OmniRollers):
            d.kind = lib.WMR_SIM_DIST_OMNI
            for f in ("rollers", "r_caster", "amp_v", "amp_omega", "phase"):
                setattr(d, f, float(getattr(model, f)))
            d.cos_phase, d.sin_phase = math.cos(model.phase), math.sin(model.phase)
        elif isinstance(model, Ramp):
            d.kind, d.direction = lib.WMR_SIM_DIST_RAMP, float(model.direction)
            d.g_sin = 9.81 * math.sin(math.radians(model.grade_deg))         # Ramp.__call__'s, once
        elif isinstance(model, CasterStick):
            d.kind = lib.WMR_SIM_DIST_STICK
            d.t_on, d.duration, d.amp_v, d.amp_omega = (float(model.t), float(model.duration), float(model.amp_v),
                                                        float(model.amp_omega))
        elif isinstance(model, UnevenGround):
            d.kind = lib.WMR_SIM_DIST_GROUND
            c, h = model._c, model._h
            per_robot = h.ndim == 2
            if per_robot and h.shape[0] != n:
                raise PlantBackendError(f"an uneven ground of {h.shape[0]} fields for {n} robots")
            order = np.argsort(c[..., 0], axis=-1, kind="stable")     # each field by x, for the C plant's bisection
            cx, cy, hh = (np.ascontiguousarray(np.take_along_axis(a, order, axis=-1), float).reshape(-1)
                          for a in (c[..., 0], c[..., 1], h))
            keep += [cx, cy, hh]
            d.cx, d.cy, d.h = (ffi.from_buffer("double[]", a) for a in (cx, cy, hh))
            d.bumps, d.per_robot = h.shape[-1], int(per_robot)
            d.width, d.impulse, d.k_omega = float(model.width), float(model.impulse), float(model.k_omega)
            d.inv_w2, d.inv_two_w2 = 1.0 / (d.width * d.width), 0.5 / (d.width * d.width)
            d.cutoff = ground_cutoff(model)
            d.near_margin = NEAR_MARGIN * d.cutoff
        else:
            raise PlantBackendError(f"the C plant has no disturbance model {type(model).__name__}: "
                                    f"use --plant numpy")
    return act, dist, keep


class CPlant:
    """:class:`~wmrtrack.sim.plant.Plant`'s interface (``state`` (8, N), ``advance``) on
    the C plant."""

    def __init__(self, params: Sequence[PlantParams], initial: np.ndarray, actuator, disturbances,
                 substeps: int = 10, reference: PlantParams | None = None):
        if not 1 <= substeps <= MAX_SUBSTEPS:
            raise ValueError(f"substeps = {substeps} violates 1 <= substeps <= {MAX_SUBSTEPS}")
        mod = load()
        self._ffi, self._lib = mod.ffi, mod.lib
        if self._lib.WMR_SIM_MAX_SUBSTEPS != MAX_SUBSTEPS:
            raise PlantBackendError(f"the C plant integrates at most {self._lib.WMR_SIM_MAX_SUBSTEPS} substeps, "
                                    f"sim/plant.py {MAX_SUBSTEPS}: run `make setup`")
        self.p = PlantArrays.of(params)
        n = len(params)
        init = np.array(initial, float).reshape(5, n)
        self.state = np.ascontiguousarray(np.vstack([init, np.zeros((WHEEL_ROWS, n))]))
        self._params = np.ascontiguousarray(np.stack([self.p.m, self.p.d, self.p.r, self.p.b, self.p.J,
                                                      self.p.caster_offset]))
        if len(tuple(disturbances)) > self._lib.WMR_SIM_MAX_DISTURBANCES:
            raise PlantBackendError(f"{len(tuple(disturbances))} disturbance models: the C plant takes at most "
                                    f"{self._lib.WMR_SIM_MAX_DISTURBANCES}; use --plant numpy")
        self._act, self._dist, self._keep = c_models(self._ffi, self._lib, actuator, tuple(disturbances), n)
        self._ndist = len(tuple(disturbances))
        self.substeps = substeps
        self.reference = reference
        self._set_substeps()
        self._rows = np.zeros((4, n))         # a period's command (tauL, tauR, dutyL, dutyR) or velocity

    def _set_substeps(self) -> None:
        """Each robot's substeps from its parameters, as Plant's (sim/plant.py)."""
        self.robot_substeps = np.ascontiguousarray(robot_substeps(self.substeps, self.p, self.reference), np.intc)

    def scale_mass(self, factor: float) -> None:
        """As Plant.scale_mass: the m and J rows of the parameters."""
        self.p = PlantArrays(self.p.m * factor, self.p.d, self.p.r, self.p.b, self.p.J * factor, self.p.caster_offset)
        self._params[0] = self.p.m
        self._params[4] = self.p.J
        self._set_substeps()

    def advance(self, k: int, Ts: float, command, velocity=None) -> None:
        """As Plant.advance: from t_k to t_(k+1), the command (or the velocity) held."""
        ffi = self._ffi
        s = np.ascontiguousarray(self.state, float).copy()
        n = s.shape[1]
        if self._rows.shape[1] != n:
            self._rows = np.zeros((4, n))
        rows = self._rows                     # (filled row by row: a value broadcast to the N robots)
        if velocity is not None:
            rows[0], rows[1] = velocity
            cmd_ptr, vel_ptr = ffi.NULL, ffi.from_buffer("double[]", rows[:2])
        else:
            rows[0], rows[1], rows[2], rows[3] = command["tauL"], command["tauR"], command["dutyL"], command["dutyR"]
            cmd_ptr, vel_ptr = ffi.from_buffer("double[]", rows), ffi.NULL
        self._lib.wmr_sim_advance(n, ffi.from_buffer("double[]", s), ffi.from_buffer("double[]", self._params),
                                  cmd_ptr, vel_ptr, int(k), float(Ts), self._counts(), self._act, self._dist,
                                  self._ndist)
        self.state = s

    def _counts(self):
        """The robots' substeps as the C functions take them (int *)."""
        return self._ffi.from_buffer("int[]", self.robot_substeps)

    def run_exact(self, ctrl, k: int, steps: int, k_ctrl: int, Ts: float, ideal: bool) -> tuple[np.ndarray, np.ndarray]:
        """Periods k .. k + steps - 1 of the closed loop with exact measurements and the C
        core's controllers ``ctrl`` (a sil.CoreController of this plant's robots) in one C
        call, each period what harness/closed_loop.py's loop does: returns the plant's x, y,
        theta, v, omega at each t_k, (5, steps, n), and the core's wmr_output_t records,
        (steps, n); the state and the controllers are left at the end."""
        record, out, _ = self._run_loop(ctrl, k, steps, k_ctrl, Ts, self._drive(ideal), None)
        return record, out

    def run_raw(self, ctrl, sensors, k: int, steps: int, k_ctrl: int, Ts: float,
                ideal: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As run_exact with raw sensor frames from ``sensors`` (a sim.sensors.RawSensors
        of these robots, at sensor period k_ctrl): its random draws for the periods are
        taken first (RawSensors.predraw) and its queue of UWB ranges on their way goes in
        and comes back. Also returns the estimator's P after each step, (steps, n, 10)."""
        return self._run_loop(ctrl, k, steps, k_ctrl, Ts, self._drive(ideal), sensors)

    def stand_raw(self, ctrl, sensors, steps: int, Ts: float) -> np.ndarray:
        """The standstill of a raw-sensor run (harness/closed_loop.py): sensor periods 0 ..
        steps - 1 through the C core's controllers with the plant held where it is, in one
        C call, as run_raw takes its frames; returns the core's wmr_output_t records."""
        return self._run_loop(ctrl, 0, steps, 0, Ts, self._lib.WMR_SIM_DRIVE_HELD, sensors)[1]

    def _drive(self, ideal: bool) -> int:
        return self._lib.WMR_SIM_DRIVE_VELOCITY if ideal else self._lib.WMR_SIM_DRIVE_TORQUE

    def _run_loop(self, ctrl, k: int, steps: int, k_ctrl: int, Ts: float, drive: int, sensors):
        """The one C loop of all three (host/csrc/wmr_loop.c): exact frames when ``sensors``
        is None (the covariance then None too), raw ones from it otherwise; the plant moved
        as ``drive`` (WMR_SIM_DRIVE_*) says."""
        ffi, core = self._ffi, ctrl.core
        n = self.state.shape[1]
        self.state = np.ascontiguousarray(self.state, float)
        record = np.empty((5, steps, n))
        out = np.zeros((steps, n), ctrl.out_dtype)
        step_fn = int(core.ffi.cast("uintptr_t", core.ffi.addressof(core.lib, "wmr_step")))
        ctx = ffi.cast("void *", int(core.ffi.cast("uintptr_t", ctrl.ctx)))
        common = (n, steps, int(k), int(k_ctrl), ffi.from_buffer("double[]", self.state),
                  ffi.from_buffer("double[]", self._params), float(Ts), self._counts(), self._act, self._dist,
                  self._ndist, int(drive))
        sizes = (step_fn, ctx, ctrl.ctx_dtype.itemsize, ffi.from_buffer(out, require_writable=True),
                 out.dtype.itemsize, ctrl.in_dtype.itemsize, ffi.from_buffer("double[]", record))
        if sensors is None:
            cov = None
            status = self._lib.wmr_sim_run_exact(*common, *sizes, ffi.from_buffer("double[]", np.zeros(6 * n)))
        else:
            cov = np.zeros((steps, n, 10), np.float32)
            se, queue, draws = self._sensors(sensors, k_ctrl, steps, n)   # the arrays se points into
            status = self._lib.wmr_sim_run_raw(*common, se, *sizes, ffi.from_buffer("float[]", cov),
                                               ffi.from_buffer("double[]", np.zeros(9 * n)))
        if status != 0:
            raise PlantBackendError("the C plant's loop was built against other C core structs (wmr_ctx_t, "
                                    "wmr_input_t, wmr_output_t sizes differ) or its UWB queue overflowed; "
                                    "run `make setup`")
        if sensors is not None:
            due, mm, ok = queue
            sensors.pending = [(int(due[e]), mm[e].copy(), ok[e].astype(bool)) for e in range(se.queue_len)]
        return record, out, cov

    def _sensors(self, sensors, k_ctrl: int, steps: int, n: int):
        """The wmr_sim_sensors_t of ``sensors`` for periods k_ctrl .. k_ctrl + steps - 1,
        the queue's arrays (due, mm, ok: what is on its way already in them, and room for
        every sample of the chunk) and the chunk's draws. The struct only points into the
        arrays: the caller keeps them until the C call is done."""
        ffi = self._ffi
        draws = sensors.predraw(k_ctrl, steps)
        se = ffi.new("wmr_sim_sensors_t *")
        f = sensors.f
        se.enc_sign_L, se.enc_sign_R = float(f.enc_sign_L), float(f.enc_sign_R)
        se.counts_per_rad = f.cpr / (2.0 * np.pi)               # as RawSensors.frame computes it
        se.gyro_bias_dps, se.gyro_lsb = float(sensors.sim.gyro_bias_dps), float(sensors.lsb)
        se.mag_north, se.mag_field_lsb = float(f.mag_north), float(sensors.sim.mag_field_lsb)
        for a in range(3):
            se.anchor_x[a], se.anchor_y[a] = float(sensors.anchors[a, 0]), float(sensors.anchors[a, 1])
        se.uwb_period, se.uwb_delay, se.uwb_age_ms = sensors.uwb_period, sensors.uwb_delay, sensors.uwb_age_ms
        se.uwb_on = int(not sensors.uwb_off)
        for name, ctype in (("gyro_noise", "double[]"), ("mag_noise", "double[]"), ("uwb_noise", "double[]"),
                            ("enc_drop", "uint8_t[]"), ("imu_drop", "uint8_t[]"), ("uwb_drop", "uint8_t[]")):
            setattr(se, name, ffi.NULL if draws[name] is None else ffi.from_buffer(ctype, draws[name]))
        pending = sensors.pending
        qmax = len(pending) + sensors.uwb_samples(k_ctrl, steps)
        due = np.zeros(max(qmax, 1), np.int64)
        mm = np.zeros((max(qmax, 1), 3, n), np.int64)
        ok = np.zeros((max(qmax, 1), n), np.uint8)
        for e, (d, m, o) in enumerate(pending):
            due[e], mm[e], ok[e] = d, m, o
        se.queue_max, se.queue_len = qmax, len(pending)
        se.queue_due = ffi.cast("int64_t *", ffi.from_buffer(due))
        se.queue_mm = ffi.cast("int64_t *", ffi.from_buffer(mm))
        se.queue_ok = ffi.from_buffer("uint8_t[]", ok)
        return se, (due, mm, ok), draws


def make_plant(backend: str, params, initial, actuator, disturbances, substeps: int = 10,
               reference: PlantParams | None = None):
    """The plant of ``backend`` (numpy: the reference; c: the same in C), ``substeps``
    the reference robot's (sim/plant.py's robot_substeps)."""
    if backend == "numpy":
        return Plant(params, initial, actuator, disturbances, substeps, reference)
    if backend == "c":
        return CPlant(params, initial, actuator, disturbances, substeps, reference)
    raise PlantBackendError(f"unknown plant {backend!r}; expected one of {', '.join(PLANT_BACKENDS)}")
