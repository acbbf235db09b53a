"""Closed-loop behaviour of the golden model on the paper's scenarios."""

from dataclasses import replace

import numpy as np
import pytest

from wmrtrack.analysis.agreement import closed_loop_agreement
from wmrtrack.analysis.compare import first_mismatch
from wmrtrack.analysis.metrics import run_metrics
from wmrtrack.analysis.runio import COLUMNS, with_mode_names
from wmrtrack.golden.controller import FLOAT_FIELDS, Fault, Mode
from wmrtrack.scenario import InitialState, load_scenario, with_duration
from wmrtrack.harness.closed_loop import calibration_steps, run

RECORD_FIELDS = [c for c in COLUMNS if c not in ("k", "t")]


@pytest.mark.slow
def test_paper_scenario_converges(paper_runs):
    """The requirement: after the 20 s transient the robot stays within 2 cm of the
    reference and 0.01 rad of its heading, and within 5 mm over the last 5 s; the
    controller stays in RUN. (Measured, both modes: 1.22 cm max after 20 s, 1.5 mm at
    40 s, heading 2.5e-3 rad.)"""
    for model, rec in paper_runs.items():
        r = rec.robot(0)
        t = r["t"]
        pos = np.hypot(r["xe"].astype(float), r["ye"].astype(float))
        assert np.all(r["mode"] == Mode.RUN), model
        assert pos[0] == pytest.approx(np.hypot(3.60 - 2.41, 2.00 - 1.76), abs=1e-6)
        assert pos[t > 20].max() < 0.02, model
        assert pos[t > 35].max() < 0.005, model
        assert np.abs(r["thetae"][t > 20]).max() < 0.01, model
        # the velocities track the reference's on average
        assert r["v"][t > 20].mean() == pytest.approx(0.4, abs=0.005)
        assert r["omega"][t > 20].mean() == pytest.approx(0.2, abs=0.005)


def test_paper_law_chatters_with_period_two_steps(paper_runs):
    """What the paper's law does at Ts = 10 ms (a finding, pinned): the switching term
    k3 sign(s) changes v by about Ts k3 = 0.12 m/s per step, so s alternates sign every
    step and v, omega sit in a period-2 limit cycle (measured std after 20 s: v 0.086
    m/s, omega 0.114 rad/s) while the position error still converges."""
    r = paper_runs["f64"].robot(0)
    late = r["t"] > 20
    s = np.sign(r["v_s"][late])
    assert np.mean(s[1:] != s[:-1]) > 0.95
    assert 0.06 < r["v"][late].std() < 0.11
    assert 0.09 < r["omega"][late].std() < 0.14


def test_first_step_initialises_the_inner_states(paper_runs):
    r = paper_runs["f32"].robot(0)
    assert r["v_z1"][0] == r["vK"][0] and r["w_z1"][0] == r["omegaK"][0]
    assert r["v_yhat"][0] == np.float32(r["v"][0]) and r["w_yhat"][0] == np.float32(r["omega"][0])
    for f in ("v_z2", "v_dhat", "v_I", "w_z2", "w_dhat", "w_I"):
        assert r[f][0] == 0.0


def test_float32_agrees_with_float64_within_derived_tolerances(paper_runs):
    """The bounds are derived in wmrtrack/analysis/agreement.py (per-operation rounding
    2^-24, ~100 operations per step, ~10.5 steps of memory in the contracting loops;
    absolute positions one ulp of drift per step). Measured on `paper`: xe 4.4e-6 m,
    ye 7.7e-6 m, thetae 1.1e-6 rad (bound 7.5e-5), torque 4.9e-4 N m (bound 1.5e-3),
    x 3.2e-4 m after 4000 steps (bound 1.9e-3)."""
    checks = closed_loop_agreement(paper_runs["f64"].robot(0), paper_runs["f32"].robot(0))
    assert all(c.ok for c in checks), "\n".join(map(str, checks))
    # the comparison is not vacuous: the modes do differ, by more than one float32 rounding
    by_name = {c.quantity: c for c in checks}
    assert by_name["xe"].measured > 1e-7 and by_name["tauL"].measured > 1e-6


@pytest.mark.parametrize("field", ["xe", "ye", "thetae", "tauL", "x", "yr"])
def test_agreement_check_fails_at_one_and_a_half_bounds_and_passes_at_half(paper_runs, field):
    """A deviation of 1.5 times a quantity's bound (on top of f64 itself) fails exactly that
    check; 0.5 times passes all: the bound is what decides, not a slack far beyond it
    (K multiplied by 13 would let the 1.5x run pass)."""
    ref = paper_runs["f64"].robot(0)
    bound = {c.quantity: c.bound for c in closed_loop_agreement(ref, ref)}[field]
    for factor, should_fail in ((1.5, True), (0.5, False)):
        other = {k: np.array(v, copy=True) for k, v in ref.items()}
        other[field] = other[field].astype(float)
        other[field][1000] += factor * bound
        failed = [c.quantity for c in closed_loop_agreement(ref, other) if not c.ok]
        assert (field in failed) == should_fail, (factor, failed)
        assert set(failed) <= {field, f"{field}_rms", f"{field}_std", "peak_tau (rel)", "effort (rel)"}


@pytest.mark.slow
@pytest.mark.parametrize("model", ["f64", "f32"])
def test_batch_is_bit_identical_to_scalar_runs(paper, model):
    plants = [paper.plant, replace(paper.plant, m=5.2), replace(paper.plant, J=0.3, d=0.1),
              replace(paper.plant, r=0.07)]
    initials = [paper.initial, InitialState(3.0, 1.0, 0.5), InitialState(-1.0, 4.0, 3.0, 0.2, -0.1),
                InitialState(3.6, 2.0, 0.0)]
    steps = 400
    batch = run(paper, model, plants=plants, initials=initials, steps=steps)
    for i, (p, s0) in enumerate(zip(plants, initials)):
        scalar = run(paper, model, plants=[p], initials=[s0], steps=steps)
        mismatch = first_mismatch(batch.robot(i), scalar.robot(0), RECORD_FIELDS)
        assert mismatch is None, f"robot {i}: {mismatch}"
    # the robots really differ, so the comparison is not between copies
    assert len({float(batch.columns["tauL"][50, i]) for i in range(4)}) == 4


def test_first_mismatch_names_step_and_field(paper):
    a = run(paper, "f32", steps=20).robot(0)
    b = {k: v.copy() for k, v in a.items()}
    b["w_e1"][12] = np.nextafter(b["w_e1"][12], np.float32(np.inf))
    b["xe"][15] = -b["xe"][15]
    m = first_mismatch(a, b, RECORD_FIELDS)
    assert (m.step, m.field) == (12, "w_e1")
    assert "step 12, field w_e1" in str(m) and "0x" in str(m)
    c = {k: v.copy() for k, v in a.items()}
    c["v_z1"][0] = -c["v_z1"][0] if c["v_z1"][0] != 0 else np.float32(-0.0)
    assert first_mismatch(a, c, RECORD_FIELDS).field == "v_z1"


@pytest.mark.parametrize("model", ["f64", "f32"])
def test_paper_table1_ends_in_divergence_fault_never_nan(model):
    sc = load_scenario("paper-table1")
    r = run(sc, model, steps=500).robot(0)
    fault_rows = np.flatnonzero(r["mode"] == Mode.FAULT)
    assert fault_rows.size, "b0_omega = 1.0 must be detected"
    k = int(fault_rows[0])
    assert r["t"][k] < 1.0
    assert np.all(r["mode"][k:] == Mode.FAULT) and np.all(r["fault"][k:] == Fault.DIVERGENCE)
    assert np.all(r["mode"][:k] == Mode.RUN)
    # outputs zero from the detecting step on
    for f in ("tauL", "tauR", "dutyL", "dutyR"):
        assert np.all(r[f][k:] == 0.0), f
    # nothing non-finite anywhere, and far from any overflow
    for f in FLOAT_FIELDS:
        assert np.all(np.isfinite(r[f])), f
    assert np.max(np.abs(r["w_u"])) < 1e4
    # the detecting step records the omega error that tripped the bound
    assert abs(r["w_e"][k]) > sc.controller.safety.max_omega_error


def test_metrics_of_paper_run(paper_runs):
    m = run_metrics(with_mode_names(paper_runs["f32"].robot(0)))
    assert m["final_mode"] == "RUN" and m["fault"] == "" and m["fault_time"] is None
    assert m["steps"] == 4000
    assert 0 < m["xe_std_late"] < m["xe_std"]
    # ideal actuator, tau_max = inf: duty is identically 0, the torque carries the signal
    assert m["duty_tv"] == 0.0 and m["tau_tv"] > 0
    assert m["peak_tau"] == pytest.approx(float(np.max(np.abs(np.stack(
        [paper_runs["f32"].columns["tauL"], paper_runs["f32"].columns["tauR"]])))))


def test_every_controller_the_loop_drives_has_the_declared_interface():
    """harness.controllers.StepController: the golden model, the C core and its emitting
    variant, a board over its link, a live board, the lockstep pair and the PIL trio."""
    from wmrtrack.boards.cframes import EmittingController
    from wmrtrack.boards.operate import _LiveBoard
    from wmrtrack.boards.pil import BoardController, _Trio
    from wmrtrack.sil import CoreController
    from wmrtrack.golden.controller import Controller
    from wmrtrack.harness.controllers import StepController
    from wmrtrack.harness.lockstep import ControllerPair
    for cls in (Controller, CoreController, EmittingController, BoardController, _LiveBoard, ControllerPair, _Trio):
        assert issubclass(cls, StepController), cls.__name__
    assert not issubclass(object, StepController)        # the check can fail


def _imu_dropout(name: str, p: float, duration: float):
    sc = with_duration(load_scenario(name), duration)
    return replace(sc, sensors=replace(sc.sensors, imu_dropout=p))


def test_a_standstill_lasts_until_every_robot_is_calibrated():
    """IMU samples lost in the standstill (imu_dropout 5 %): the robots' gyro calibration
    needs more frames than gyro_calib_samples, and the run's standstill goes on until
    every robot is ready (it ended after exactly that many frames, and the run refused
    to start). MIL-f32 and SIL agree bit for bit through it, ready flags included; every
    robot of three enters RUN."""
    from wmrtrack.harness.lockstep import lockstep_scenario
    sc = _imu_dropout("field-raw", 0.05, 2.0)
    r = lockstep_scenario(sc)
    assert r.ok, str(r)
    assert r.steps > calibration_steps(sc) + sc.steps, r.steps       # the standstill was longer
    rec = run(sc, "c", plants=[sc.plant] * 3, seeds=[1, 2, 3], plant_backend="c")
    assert np.all(rec.columns["mode"][-1] == Mode.RUN)


def test_a_robot_never_ready_is_refused_by_name_after_the_longest_standstill():
    """An IMU that loses nearly every sample never calibrates: after STANDSTILL_LIMIT
    calibrations' worth of frames the run names the robots that did not start."""
    sc = _imu_dropout("field-raw", 0.995, 1.0)
    with pytest.raises(RuntimeError, match=r"robots \[0\] did not enter RUN"):
        run(sc, "c", plant_backend="c")
