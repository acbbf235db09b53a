"""Lockstep: the float32 golden model (MIL) and the C core (SIL) side by side.

Both controllers receive identical inputs at every step (measured-state or raw sensor
frames); every output and every state after the step is compared as a bit pattern.
``lockstep_scenario`` closes the loop through one float64 plant driven by the C core's
outputs; ``lockstep_frames`` replays a given sequence of frames (property tests).

With ``per_step=True`` a third controller, MIL-f64, is stepped each step from MIL-f32's
state (bit-identical to SIL's) and the same frame, and checked against float32
rounding bounds (analysis/agreement.py): the float64 reading of the paper, valid on
every scenario, whatever the closed loops do afterwards.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..analysis.agreement import Check, StepAgreement, closed_loop_agreement, closed_loop_applies
from ..analysis.compare import Mismatch, first_mismatch, rows_as_columns
from ..sil import STATE_FIELDS, CoreController, CoreLib
from ..golden.controller import ALL_FIELDS, Controller, Fault, Mode
from ..golden.frontend import P_ENTRIES
from ..progress import QUIET, Progress
from ..scenario import Scenario
from .closed_loop import run

#: every compared field: the step's outputs, then the state it leaves
COMPARED = ALL_FIELDS + tuple(f"{f}_after" for f in STATE_FIELDS + ("mode", "fault"))


@dataclass(frozen=True)
class LockstepResult:
    steps: int
    fields: int
    mismatch: Mismatch | None
    run_steps: int = 0      # steps that ended in RUN (MIL)
    last_fault: str = ""    # the fault latched at the end (MIL), "" when none
    per_step: StepAgreement | None = None   # MIL-f64 vs SIL per step, when asked for

    @property
    def ok(self) -> bool:
        return self.mismatch is None

    def __str__(self) -> str:
        if self.ok:
            return f"bit-exact: {self.steps} steps x {self.fields} fields"
        return str(self.mismatch).replace("robot 0: ", "") + " (MIL-f32 != SIL)"


def golden_state(ctrl: Controller) -> dict[str, np.ndarray]:
    """The golden controller's state, named as ``CoreController.state``."""
    out = {}
    for p, ch in (("v_", "v"), ("w_", "omega")):
        st = ctrl.state[ch]
        out.update({p + "z1": st.z1, p + "z2": st.z2, p + "yhat": st.yhat, p + "dhat": st.dhat, p + "I": st.I})
    out.update(xr_state=ctrl.ref.xr, yr_state=ctrl.ref.yr, thetar_state=ctrl.ref.thetar,
               mode=ctrl.mode, fault=ctrl.fault)
    fe = ctrl.frontend
    out.update(fe_bias=fe.bias, fe_calib_sum=fe.calib_sum, fe_calib_count=fe.calib_count,
               fe_calibrated=fe.calibrated, fe_enc_init=fe.enc_init, fe_prev_L=fe.prev["L"], fe_prev_R=fe.prev["R"])
    for a in ("enc", "imu", "mag", "uwb"):
        out[f"fe_age_{a}"] = fe.age[a]
    out["fe_gbias"] = fe.gbias
    out.update({f"fe_P{e}": fe.P[e] for e in P_ENTRIES})
    out["fe_head"] = fe.head
    out.update(fe_phase=fe.phase, fe_refused=fe.refused, fe_start_x=fe.start_x, fe_start_y=fe.start_y)
    return out


class ControllerPair:
    """MIL-f32 and SIL for one robot, stepping on the same inputs and recording both."""

    def __init__(self, cfg, ref, core: CoreLib | None, per_step: bool = False):
        self.mil = Controller(cfg, ref, "f32", 1)
        self.sil = CoreController(cfg, ref, 1, core)
        self.rows = {"mil": [], "sil": []}
        self.f64 = Controller(cfg, ref, "f64", 1) if per_step else None
        self.per_step = StepAgreement(self.f64) if per_step else None

    def start(self):
        a = self.mil.start()
        b = self.sil.start()
        assert np.array_equal(a, b), f"MIL started {a}, SIL started {b}"
        return a

    def ready(self):
        a, b = self.mil.ready(), self.sil.ready()
        assert np.array_equal(a, b), f"MIL ready {a}, SIL ready {b}"
        return a

    def reset(self):
        self.mil.reset()
        self.sil.reset()

    def step(self, k, frame, kind="measured"):
        if self.f64 is not None:
            self.f64.copy_state_from(self.mil)
            fresh = (self.f64.fresh & (self.f64.mode == Mode.RUN)).copy()
        a = self.mil.step(k, frame, kind)
        b = self.sil.step(k, frame, kind)
        for name, out, st in (("mil", a, golden_state(self.mil)), ("sil", b, self.sil.state())):
            self.rows[name].append(_row(out, st))
        if self.f64 is not None:
            row64 = _row(self.f64.step(k, frame, kind), golden_state(self.f64))
            out64 = {f: row64[f] for f in ALL_FIELDS}
            row32 = self.rows["mil"][-1]    # = SIL's bit for bit where the first check passes
            self.per_step.add(k, frame if kind == "raw" else None, out64,
                              {f: v for f, v in row64.items() if f.endswith("_after")},
                              {f: row32[f] for f in ALL_FIELDS},
                              {f: v for f, v in row32.items() if f.endswith("_after")}, fresh)
        return b

    def result(self) -> LockstepResult:
        n = len(self.rows["mil"])
        cols = {name: rows_as_columns(rows, COMPARED) for name, rows in self.rows.items()}
        mil = cols["mil"]
        return LockstepResult(n, len(COMPARED), first_mismatch(mil, cols["sil"], COMPARED),
                              run_steps=int(np.count_nonzero(mil["mode"] == Mode.RUN)),
                              last_fault=Fault(int(mil["fault"][-1, 0])).label if n else "",
                              per_step=self.per_step)


def _row(out: dict, state: dict) -> dict[str, np.ndarray]:
    row = {f: np.array(out[f], copy=True) for f in ALL_FIELDS}
    row.update({f"{f}_after": np.array(v, copy=True) for f, v in state.items()})
    return row


def lockstep_scenario(sc: Scenario, steps: int | None = None, core: CoreLib | None = None,
                      per_step: bool = False, progress: Callable[[int], None] | None = None) -> LockstepResult:
    """Closed loop through one plant (harness.closed_loop.run, raw sensor frames included;
    the C plant, which gives the frames only), driven by the C core's outputs. The
    standstill calibration phase of a raw-sensor scenario is compared too. ``per_step``:
    MIL-f64 checked each step as well."""
    pair = ControllerPair(sc.controller, sc.reference, core, per_step)
    run(sc, "c", steps=steps, controller=pair, progress=progress, plant_backend="c")
    return pair.result()


def lockstep_frames(cfg, ref, ks, meas: dict[str, np.ndarray], core: CoreLib | None = None,
                    events: dict[int, str] | None = None, kind: str = "measured") -> LockstepResult:
    """Replay frames (k[i], meas[f][i]) of ``kind`` through both; ``events`` maps a frame
    index to "start", "stop" or "reset", applied to both controllers before that frame."""
    pair = ControllerPair(cfg, ref, core)
    pair.start()
    events = events or {}
    for i, k in enumerate(ks):
        action = events.get(i)
        if action == "reset":
            pair.reset()
        elif action == "start":
            pair.start()
        elif action == "stop":
            pair.mil.stop()
            pair.sil.stop()
        pair.step(int(k), {f: np.asarray(meas[f][i:i + 1]) for f in meas}, kind)
    return pair.result()


@dataclass(frozen=True)
class ScenarioCheck:
    """The whole lockstep verdict on a scenario (``wmrtrack lockstep``): MIL-f32 vs SIL bit
    for bit, MIL-f64 vs SIL per step, and the closed-loop bounds where they apply."""

    scenario: str
    lockstep: LockstepResult
    closed_loop_reason: str
    closed_loop: tuple[Check, ...] | None    # None: not applied (the reason says why)

    @property
    def failed_check(self) -> str:
        """The name of the first check that failed, "" when all passed."""
        if not self.lockstep.ok:
            return "MIL-f32 vs SIL bit for bit"
        if not self.lockstep.per_step.ok:
            return "MIL-f64 vs SIL per step"
        if self.closed_loop is not None and not all(c.ok for c in self.closed_loop):
            return "MIL-f64 vs SIL closed loop"
        return ""

    @property
    def ok(self) -> bool:
        return not self.failed_check

    def lines(self) -> list[str]:
        out = [f"MIL-f32 vs SIL, scenario {self.scenario}: {self.lockstep}"]
        out += self.lockstep.per_step.lines()
        out.append(f"MIL-f64 vs SIL closed loop: {self.closed_loop_reason}")
        if self.closed_loop is not None:
            out.append("  (max |difference| <= derived bound)")
            out += ["    " + str(c) for c in self.closed_loop]
            failed = [c.quantity for c in self.closed_loop if not c.ok]
            if failed:
                out.append(f"MIL-f64 vs SIL closed loop outside tolerance: {', '.join(failed)}")
        out.append("lockstep: ok" if self.ok else f"lockstep: FAIL ({self.failed_check})")
        return out


def check_scenario(sc: Scenario, core: CoreLib | None = None, progress: Progress = QUIET) -> ScenarioCheck:
    """Every lockstep check of design §11 on scenario ``sc``: one bar of three runs' steps
    (the lockstep, then MIL-f64 and SIL alone, skipped where the bounds do not apply)."""
    with progress.stage(f"lockstep {sc.name}", 3 * sc.steps, "step") as bar:
        result = lockstep_scenario(sc, core=core, per_step=True, progress=bar.update)
        applies, why = closed_loop_applies(sc, result.per_step)
        checks = None
        if applies:
            f64 = run(sc, "f64", plant_backend="c", progress=bar.update).robot(0)
            sil = run(sc, "c", controller=CoreController(sc.controller, sc.reference, 1, core),
                      plant_backend="c", progress=bar.update).robot(0)
            checks = tuple(closed_loop_agreement(f64, sil))
        else:
            bar.update(2 * sc.steps)
    return ScenarioCheck(sc.name, result, why, checks)
