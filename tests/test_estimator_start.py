"""The EKF's start and restart (golden/frontend.py, "The EKF's start"): a robot put down
anywhere with no prior, or with a wrong one, a robot lifted and put down elsewhere, and a
UWB that is really gone.

Closed-loop runs are `field` (the paper's circle, raw sensors, the bump field, DC motors)
on the C core and the C plant (bit-exact with the float32 golden model: the lockstep
test below, and test_plant_c); the bounds are the measured times with margin, and each
docstring gives the measured figure (one seed, the scenario's)."""

from dataclasses import replace

import numpy as np
import pytest

from wmrtrack.golden.controller import Controller, Fault
from wmrtrack.golden.frontend import (CONVERGING, HEADING, LOCATE, SF_EST_RESTART, SF_EST_STARTING, SF_UWB_OUTLIER,
                                      SF_UWB_USED, TRACKING)
from wmrtrack.golden.frontend import FrontEnd as GoldenFrontEnd
from wmrtrack.numerics import numerics
from wmrtrack.harness.closed_loop import calibration_steps, run
from wmrtrack.scenario import load_scenario, with_duration
from wmrtrack.sim.events import Lift, UwbOff

from test_estimator import START, drive, ekf, frame, true_x


def _field(duration: float, events=(), **frontend):
    sc = with_duration(load_scenario("field"), duration)
    f = replace(sc.controller.frontend, **frontend)
    return replace(sc, controller=replace(sc.controller, frontend=f), events=tuple(events))


def _run(sc):
    return run(sc, "c", plant_backend="c").robot(0)


def _starting_until(r) -> float | None:
    st = (r["sensor_flags"] & SF_EST_STARTING) != 0
    return float(r["t"][st].max()) if st.any() else None


def _estimate_error(r) -> np.ndarray:
    return np.hypot(r["x"] - r["meas_x"], r["y"] - r["meas_y"])


def _heading_error(r) -> np.ndarray:
    return np.abs((r["theta"] - r["meas_theta"] + np.pi) % (2 * np.pi) - np.pi)


# ---- closed loop -------------------------------------------------------------------------------------

WRONG_PRIORS = [
    ({"x0": 0.0, "y0": 0.0, "theta0": 0.0}, "the issue's start: 3 m off"),
    ({"x0": 2.41 + 3.0, "y0": 1.76 - 3.0}, "3 m off the other way"),
    ({"theta0": 1.0}, "1 rad off"),
    ({"theta0": np.pi}, "pi off"),
    ({"theta0": -np.pi + 0.01}, "-pi off"),
]


@pytest.mark.parametrize("start", ["uwb", "prior"])
@pytest.mark.parametrize("prior, why", WRONG_PRIORS, ids=[w for _, w in WRONG_PRIORS])
def test_a_start_3_m_or_pi_off_converges_within_2_5_s_with_no_fault(start, prior, why):
    """With ekf_start = "uwb" the prior is not used at all: the estimate starts from the
    first fix and the heading from the first 0.3 m of motion (measured: starting until
    0.81 s in every case). With "prior" a wrong prior is refused by the gate and the
    filter restarts (3 m off: during the standstill, until 0.81 s; 1 rad and pi off: in
    RUN, until 1.21 and 1.41 s). Either way no fault, and at 8 s the estimate is within
    2 cm and 20 mrad (measured at most 2.2 mm and 3.1 mrad)."""
    r = _run(_field(8.0, ekf_start=start, **prior))
    assert r["fault"].max() == Fault.NONE, Fault(int(r["fault"].max())).label
    until = _starting_until(r)
    assert until is not None and until < 2.5, until
    assert _estimate_error(r)[-1] < 0.02 and _heading_error(r)[-1] < 0.02, (_estimate_error(r)[-1],
                                                                           _heading_error(r)[-1])


def test_a_robot_lifted_1_m_is_found_again_and_the_loop_closes_on_it():
    """At 6 s the plant's pose jumps 1 m (encoders and gyro see nothing): the third fix
    refused in a row restarts the filter (measured at 6.22 s), the estimate is within
    5 cm at once and converged again (starting ends) within 2 s of the restart
    (measured 0.99 s); no fault, and at 14 s the estimate is within 2 cm (5.3 mm)."""
    r = _run(_field(14.0, events=(Lift(t=6.0, dx=1.0),), ekf_start="uwb"))
    t, flags = r["t"], r["sensor_flags"]
    assert r["fault"].max() == Fault.NONE, Fault(int(r["fault"].max())).label
    restarts = t[(flags & SF_EST_RESTART) != 0]
    assert len(restarts) == 1 and 6.0 < restarts[0] < 6.5, restarts
    assert flags[t == restarts[0]][0] & SF_UWB_OUTLIER          # the restarting fix was refused by the gate
    err = _estimate_error(r)
    assert err[t == 5.99][0] < 0.02 and err[t == 6.0][0] > 0.9  # the jump, seen by nothing but UWB
    assert err[np.searchsorted(t, restarts[0])] < 0.05
    again = t[((flags & SF_EST_STARTING) != 0) & (t > 6.0)]
    assert again.max() - restarts[0] < 2.0, again.max()
    assert err[-1] < 0.02, err[-1]
    # and `sim` says so: the seconds the reference was held (the start and the restart),
    # the restarts
    from wmrtrack.analysis.metrics import run_metrics
    from wmrtrack.analysis.runio import with_mode_names
    m = run_metrics(with_mode_names(r))
    held = np.count_nonzero((flags & SF_EST_STARTING) != 0)
    assert m["est_restarts"] == 1 and m["est_starting_s"] == pytest.approx(held * 0.01) and 1.5 < m["est_starting_s"] < 2.5


def test_a_uwb_switched_off_still_faults_stale_uwb_within_its_timeout():
    """Restarts are no excuse for a UWB that is gone: switched off at 3 s, the last fix
    is the one measured before it (2.9 s, delivered 20 ms later), and stale_uwb faults
    the controller uwb_timeout (0.5 s) after it, with its outputs zero."""
    sc = _field(5.0, events=(UwbOff(t=3.0),))
    r = _run(sc)
    faulted = np.flatnonzero(r["fault"] != Fault.NONE)
    assert len(faulted) and Fault(int(r["fault"][faulted[0]])) == Fault.STALE_UWB
    t_fault = r["t"][faulted[0]]
    last_used = r["t"][(r["sensor_flags"] & SF_UWB_USED) != 0].max()
    timeout = sc.controller.frontend.uwb_timeout
    assert last_used < 3.0 and abs(t_fault - (last_used + timeout)) <= 0.011, (last_used, t_fault)
    assert np.all(r["dutyL"][faulted] == 0) and np.all(r["dutyR"][faulted] == 0)


def test_the_start_and_a_restart_are_bit_exact_between_float32_and_the_c_core():
    """MIL-f32 against SIL through the start from UWB, a lift at 5 s and its restart:
    every output and every state (the start's phase, its refusals and its first fix
    included) bit for bit, 9 s of field-unplaced."""
    from wmrtrack.harness.lockstep import lockstep_scenario
    sc = with_duration(load_scenario("field-unplaced"), 9.0)
    sc = replace(sc, events=(Lift(t=5.0, dx=1.0),))
    result = lockstep_scenario(sc)
    assert result.ok, str(result)


# ---- the phases, on the synthetic straight drive (test_estimator) -------------------------------------

def test_the_first_fix_gives_the_position_and_run_waits_for_it(paper):
    """LOCATE: no prior is used; RUN is refused (golden and C alike) until the first fix
    that passes the checks, which places the estimate exactly (the fix plus the
    displacement since it was measured, along the heading it has: right here); then
    HEADING."""
    from wmrtrack.sil import CoreController
    f = ekf(ekf_start="uwb", x0=-50.0, y0=40.0, theta0=0.0)
    cfg = replace(paper.controller, frontend=f)
    golden, core = Controller(cfg, paper.reference, "f32"), CoreController(cfg, paper.reference, 1)
    for c in (golden, core):
        c.step(0, frame(0, f), "raw")                          # calibrates the gyro (1 sample), no fix
        assert not c.start()[0]
    fe = GoldenFrontEnd(cfg, numerics("f64"), 1)
    fe.process(frame(0, f))
    fe.process(frame(1, f))
    assert fe.phase[0] == LOCATE
    fe.process(frame(2, f, fix=(true_x(0), START[1]), age_ms=20))   # measured 2 periods ago
    assert fe.phase[0] == HEADING
    moved = true_x(2) - true_x(0)
    # the estimate placed now: the fix (rounded to mm) plus what odometry drove since
    assert abs(fe.x[0] - (true_x(0) + moved)) < 1.5e-3 and abs(fe.y[0] - START[1]) < 1.5e-3
    for c in (golden, core):
        for k in (1, 2):
            c.step(k, frame(k, f, fix=(true_x(0), START[1]) if k == 2 else None, age_ms=20), "raw")
        assert c.start()[0]


def test_the_heading_comes_from_the_first_half_metre_of_motion_and_converges(paper):
    """Driving straight along +x with the estimate's heading 2 rad wrong (no prior), a
    0.5 m baseline: the heading is measured once odometry has run it (3.3 s at 0.151
    m/s; the fix at period 340), within 50 mrad of the truth (measured 0.53 mrad: the
    fixes are exact to a mm here), the position within 1 cm (0.2 mm); the gate opens and
    starting ends once P22 is below 0.05^2 (period 689), the heading then within 10 mrad
    (0.21 mrad at 8 s)."""
    _, rows = drive(ekf(ekf_start="uwb", theta0=2.0, ekf_heading_baseline=0.5, ekf_ready_theta_sd=0.05), 800, paper)
    fe_phase = [r["flags"] & SF_EST_STARTING for r in rows]
    turned = next(k for k, r in enumerate(rows) if abs(r["theta"]) < 0.5)
    assert 0.5 / (true_x(1) - true_x(0)) <= turned <= 0.5 / (true_x(1) - true_x(0)) + 12, turned
    assert abs(rows[turned]["theta"]) < 0.05, rows[turned]["theta"]
    assert abs(rows[turned]["x"] - true_x(turned)) < 0.01
    assert all(fe_phase[:turned]) and not fe_phase[-1]
    assert abs(rows[-1]["theta"]) < 0.01 and abs(rows[-1]["x"] - true_x(799)) < 0.005


def test_three_gated_fixes_in_a_row_restart_the_filter_from_the_third(paper):
    """From period 200 every fix is 1 m off (a robot carried off): the fixes at 200 and
    210 are refused (outliers, the estimate untouched), the one at 220 restarts the
    filter (outlier, restart, used): the estimate is then that fix's position, and
    starting is flagged until the heading is measured again. A single outlier between
    good fixes never restarts it (the count is of fixes in a row)."""
    fe, rows = drive(ekf(), 600, paper, bad_fix_at=tuple(range(200, 600)))
    for k in (200, 210):
        assert rows[k]["flags"] & SF_UWB_OUTLIER and not rows[k]["flags"] & (SF_UWB_USED | SF_EST_RESTART)
    assert rows[220]["flags"] & SF_EST_RESTART and rows[220]["flags"] & SF_UWB_USED
    assert abs(rows[220]["x"] - (true_x(220) + 1.0)) < 1e-3
    assert all(r["flags"] & SF_EST_STARTING for r in rows[220:260])
    assert not any(r["stale_uwb"] for r in rows)
    _, alternate = drive(ekf(), 600, paper, bad_fix_at=tuple(range(200, 600, 20)))
    assert not any(r["flags"] & SF_EST_RESTART for r in alternate)


def test_the_phases_run_in_order_and_prior_starts_tracking(paper):
    """prior: TRACKING from the first frame, as before the start existed. uwb with a
    ready std below the one the baseline gives (0.05 rad against 0.17): LOCATE, HEADING,
    CONVERGING, TRACKING, each entered once, in that order. (With the defaults the
    heading's std after 0.3 m, 0.24 rad, is within ekf_ready_theta_sd already: CONVERGING
    ends in the period it begins.)"""
    fe_p, _ = drive(ekf(ekf_start="prior"), 1, paper)
    assert fe_p.phase[0] == TRACKING
    cfg = replace(paper.controller, frontend=ekf(ekf_start="uwb", ekf_heading_baseline=0.4, ekf_ready_theta_sd=0.05))
    fe = GoldenFrontEnd(cfg, numerics("f32"), 1)
    seen = [int(fe.phase[0])]
    for k in range(900):
        fix = (true_x(k), START[1]) if k % 10 == 0 else None
        fe.process(frame(k, cfg.frontend, fix=fix))
        if seen[-1] != fe.phase[0]:
            seen.append(int(fe.phase[0]))
    assert seen == [LOCATE, HEADING, CONVERGING, TRACKING], seen


def test_the_divergence_bound_still_applies_while_the_outer_loop_holds_the_reference():
    """The hold replaces the commands, never the errors: `field` starts 1.2 m from its
    reference, so with max_position_error 0.5 m the first step in RUN faults divergence,
    the estimate still starting, its outputs zero."""
    sc = _field(3.0, ekf_start="uwb")
    sc = replace(sc, controller=replace(sc.controller, safety=replace(sc.controller.safety, max_position_error=0.5)))
    r = _run(sc)
    assert r["sensor_flags"][0] & SF_EST_STARTING
    assert Fault(int(r["fault"][0])) == Fault.DIVERGENCE, Fault(int(r["fault"][0])).label
    assert np.hypot(r["xe"][0], r["ye"][0]) > 0.5
    assert np.all(r["dutyL"] == 0) and np.all(r["dutyR"] == 0)


def test_with_the_compass_on_the_start_takes_its_heading_and_holds_nothing():
    """mag_gain > 0: the compass's first sample after the first fix gives the heading
    (during the standstill, before RUN), so the loop closes from the first step: no
    period of RUN is held, the heading is right at once whatever the prior said, and
    MIL-f32 and the C core agree bit for bit through it and a restart."""
    from wmrtrack.harness.lockstep import lockstep_scenario
    sc = _field(6.0, events=(Lift(t=3.0, dx=1.0),), ekf_start="uwb", theta0=2.5, mag_gain=0.02)
    r = _run(sc)
    assert r["fault"].max() == Fault.NONE, Fault(int(r["fault"].max())).label
    held = r["t"][(r["sensor_flags"] & SF_EST_STARTING) != 0]
    restart = r["t"][(r["sensor_flags"] & SF_EST_RESTART) != 0]
    # held only in the restart's period and the next (the fix, then the compass's sample)
    assert len(restart) == 1 and len(held) <= 2 and np.all((held >= restart[0]) & (held <= restart[0] + 0.011)), held
    assert _heading_error(r)[0] < 0.05, _heading_error(r)[0]
    assert lockstep_scenario(sc).ok
