"""Lockstep: the float32 golden model (MIL) and the C core (SIL) side by side.

Both controllers receive identical inputs at every step (measured-state or raw sensor
frames); every output and every state after the step is compared as a bit pattern. ``lockstep_scenario`` closes the loop
through one float64 plant driven by the C core's outputs; ``lockstep_frames`` replays
a given sequence of measured-state frames (property tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .analysis.compare import Mismatch, first_mismatch
from .core import STATE_FIELDS, CoreController, CoreLib
from .golden.controller import ALL_FIELDS, Controller, Fault, Mode
from .scenario import Scenario
from .sim.closed_loop import run

#: every compared field: the step's outputs, then the state it leaves
COMPARED = ALL_FIELDS + tuple(f"{f}_after" for f in STATE_FIELDS + ("mode", "fault"))


@dataclass(frozen=True)
class LockstepResult:
    steps: int
    fields: int
    mismatch: Mismatch | None
    run_steps: int = 0      # steps that ended in RUN (MIL)
    last_fault: str = ""    # the fault latched at the end (MIL), "" when none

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
    return out


class ControllerPair:
    """MIL-f32 and SIL for one robot, stepping on the same inputs and recording both."""

    def __init__(self, cfg, ref, core: CoreLib | None):
        self.mil = Controller(cfg, ref, "f32", 1)
        self.sil = CoreController(cfg, ref, 1, core)
        self.rows = {"mil": [], "sil": []}

    def start(self):
        a = self.mil.start()
        b = self.sil.start()
        assert np.array_equal(a, b), f"MIL started {a}, SIL started {b}"
        return a

    def reset(self):
        self.mil.reset()
        self.sil.reset()

    def step(self, k, frame, kind="measured"):
        a = self.mil.step(k, frame, kind)
        b = self.sil.step(k, frame, kind)
        for name, out, st in (("mil", a, golden_state(self.mil)), ("sil", b, self.sil.state())):
            row = {f: np.array(out[f], copy=True) for f in ALL_FIELDS}
            row.update({f"{f}_after": np.array(v, copy=True) for f, v in st.items()})
            self.rows[name].append(row)
        return b

    def result(self) -> LockstepResult:
        n = len(self.rows["mil"])
        cols = {name: {f: np.stack([r[f] for r in rows]) for f in COMPARED} for name, rows in self.rows.items()}
        mil = cols["mil"]
        return LockstepResult(n, len(COMPARED), first_mismatch(mil, cols["sil"], COMPARED),
                              run_steps=int(np.count_nonzero(mil["mode"] == Mode.RUN)),
                              last_fault=Fault(int(mil["fault"][-1, 0])).label if n else "")


def lockstep_scenario(sc: Scenario, steps: int | None = None, core: CoreLib | None = None) -> LockstepResult:
    """Closed loop through one plant (sim.closed_loop.run, raw sensor frames included),
    driven by the C core's outputs. The standstill calibration phase of a raw-sensor
    scenario is compared too."""
    pair = ControllerPair(sc.controller, sc.reference, core)
    run(sc, "c", steps=steps, controller=pair)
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
