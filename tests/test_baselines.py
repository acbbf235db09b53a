"""The baseline controllers of design §10 (kin-pi, kin-only, dcl-const-eso) and the
comparisons the evaluation reports: dcl against kin-pi on field-raw and field, Remark 3's ESO
peaking, and how the ranking depends on the UWB rate. The C core's agreement with
these baselines is in test_lockstep.py."""

from dataclasses import replace
import math

import numpy as np
import pytest

from wmrtrack.analysis.agreement import closed_loop_agreement
from wmrtrack.config import ConfigError
from wmrtrack.presets import CONTROLLERS, with_controller
from wmrtrack.golden.controller import Controller, Fault, Mode
from wmrtrack.report.calc import actuator_variants, peaking_ratios, robot_frame_offsets, run_all
from wmrtrack.scenario import load_scenario, with_duration
from wmrtrack.harness.closed_loop import run


def controller_scenario(name, controller, duration=None):
    sc = with_duration(load_scenario(name), duration)
    return replace(sc, controller=with_controller(sc.controller, controller))


def test_controller_names_and_an_unknown_one():
    assert list(CONTROLLERS) == ["dcl", "dcl-const-eso", "dcl-bl", "kin-pi", "kin-only"]
    with pytest.raises(ConfigError, match="unknown controller 'pid'"):
        with_controller(load_scenario("paper").controller, "pid")


def test_boundary_layer_law_is_k3_sat_s_over_phi():
    """dcl-bl's switching term, one step from a known state against the law by hand:
    k3 s / phi inside the layer (the first step, s = e small), and dcl's k3 sign(s) with
    the same state; every other term equal."""
    outs = {}
    meas = {"x": np.array([3.598]), "y": np.array([2.001]), "theta": np.array([0.001]),
            "v": np.array([0.35]), "omega": np.array([0.15])}           # near the circle's start
    for name in ("dcl", "dcl-bl"):
        sc = controller_scenario("paper", name)
        ctrl = Controller(sc.controller, sc.reference, "f64")
        ctrl.start()
        outs[name] = ctrl.step(0, meas)
    cfg = controller_scenario("paper", "dcl-bl").controller
    for ch, p in (("v", "v_"), ("omega", "w_")):
        g = getattr(cfg, ch)
        s = outs["dcl-bl"][p + "s"][0]
        assert 0 < abs(s) < g.phi
        assert outs["dcl-bl"][p + "s"][0] == outs["dcl"][p + "s"][0]
        # u b0 differs by exactly k3 (s / phi - sign(s)); u is the applied input (no saturation here)
        du = (outs["dcl-bl"][p + "u"][0] - outs["dcl"][p + "u"][0])
        assert du == pytest.approx(g.k3 * (s / g.phi - np.sign(s)) / g.b0, rel=1e-9)


@pytest.mark.parametrize("ch, phi, ok", [("omega", 0.2, False), ("omega", 0.21, True), ("v", 0.109, False),
                                         ("v", 0.11, True), ("v", -0.1, False), ("omega", float("nan"), False)])
def test_a_boundary_layer_that_must_chatter_is_refused_by_name(ch, phi, ok):
    """(k2 + k1/sigma^(1-rho) + k3/phi) Ts < 2: with the paper's gains and Ts = 10 ms,
    phi_omega = 0.2 is exactly 2 (refused), phi_v must exceed 12/110 = 0.109; in float32
    and float64, the C core naming the same parameter."""
    from wmrtrack.config import broken_rules
    from wmrtrack.sil import load, make_config
    sc = load_scenario("paper")
    cfg = replace(sc.controller, **{ch: replace(getattr(sc.controller, ch), phi=phi)})
    for dt in (np.float32, np.float64):
        broken = [name for name, _ in broken_rules(cfg, None, dt)]
        assert broken == ([] if ok else [f"{ch}.phi"]), (dt, broken)
    core = load()
    c = make_config(core, cfg, sc.reference)
    bad = core.ffi.new("wmr_param_t *")
    status = core.lib.wmr_validate(c, bad)
    assert (status == core.lib.WMR_OK) == ok
    assert core.ffi.string(core.lib.wmr_param_name(bad[0])).decode() == ("" if ok else f"{ch}.phi")


def test_the_boundary_layer_cuts_the_duty_chattering():
    """Measured on field-uwb100 (20 s, C core): dcl-bl's duty total variation is well
    under dcl's (k3 sign(s) switching every period), its late true position error under
    dcl's, and it never faults."""
    from wmrtrack.analysis.metrics import run_metrics
    from wmrtrack.analysis.runio import with_mode_names
    m = {}
    for name in ("dcl", "dcl-bl"):
        sc = controller_scenario("field-uwb100", name, duration=20.0)
        m[name] = run_metrics(with_mode_names(run(sc, "c", plant_backend="c").robot(0)), transient=10.0)
        assert m[name]["final_mode"] == "RUN"
    late = {k: math.hypot(v["true_xe_std_late"], v["true_ye_std_late"]) for k, v in m.items()}
    assert m["dcl-bl"]["duty_tv"] < 0.7 * m["dcl"]["duty_tv"], (m["dcl-bl"]["duty_tv"], m["dcl"]["duty_tv"])
    assert late["dcl-bl"] < late["dcl"], late


def test_pi_law_is_kp_e_plus_ki_integral_over_b0():
    """Two steps of kin-pi from a known state, against the law computed by hand."""
    sc = controller_scenario("paper", "kin-pi")
    cfg = sc.controller
    ctrl = Controller(cfg, sc.reference, "f64")
    ctrl.start()
    meas = {"x": np.array([3.5]), "y": np.array([2.1]), "theta": np.array([0.1]),
            "v": np.array([0.05]), "omega": np.array([-0.02])}
    o0 = ctrl.step(0, meas)
    e0 = {"v": o0["vK"][0] - 0.05, "omega": o0["omegaK"][0] + 0.02}
    # step 0: the integral starts at 0
    assert o0["v_u"][0] == pytest.approx(cfg.v.kp * e0["v"] / cfg.v.b0, rel=1e-12)
    assert o0["w_u"][0] == pytest.approx(cfg.omega.kp * e0["omega"] / cfg.omega.b0, rel=1e-12)
    o1 = ctrl.step(1, meas)
    e1 = o1["vK"][0] - 0.05
    assert o1["v_I"][0] == pytest.approx(cfg.Ts * e0["v"], rel=1e-12)
    assert o1["v_u"][0] == pytest.approx((cfg.v.kp * e1 + cfg.v.ki * cfg.Ts * e0["v"]) / cfg.v.b0, rel=1e-12)
    # no TD or ESO: their states stay 0, s reports e
    for f in ("v_z1", "v_z2", "v_yhat", "v_dhat", "v_e1", "w_z1", "w_yhat", "w_dhat"):
        assert o1[f][0] == 0.0, f
    assert o1["v_s"][0] == o1["v_e"][0]


def test_pi_integral_is_held_while_a_wheel_saturates():
    """Conditional integration: with a tiny tau_max the wheels saturate and I stops."""
    sc = controller_scenario("paper", "kin-pi")
    sc = replace(sc, controller=replace(sc.controller, tau_max=0.01))
    ctrl = Controller(sc.controller, sc.reference, "f64")
    ctrl.start()
    meas = {"x": np.array([2.0]), "y": np.array([1.0]), "theta": np.array([0.0]),
            "v": np.array([0.0]), "omega": np.array([0.0])}
    outs = [ctrl.step(k, meas) for k in range(5)]
    assert all(abs(o["dutyL"][0]) == 1.0 or abs(o["dutyR"][0]) == 1.0 for o in outs)
    assert [o["v_I"][0] for o in outs] == [0.0] * 5
    # the same errors without saturation integrate
    free = Controller(replace(sc.controller, tau_max=math.inf), sc.reference, "f64")
    free.start()
    assert [free.step(k, meas)["v_I"][0] for k in range(3)][-1] != 0.0


def test_kin_only_commands_no_torque_and_the_plant_follows_the_command():
    rec = run(controller_scenario("paper", "kin-only", 3.0), "f64").robot(0)
    assert np.all(rec["tauL"] == 0) and np.all(rec["tauR"] == 0)
    assert np.array_equal(rec["v"][1:], rec["vK"][:-1].astype(float))
    assert np.array_equal(rec["omega"][1:], rec["omegaK"][:-1].astype(float))
    assert np.all(rec["mode"] == Mode.RUN)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["kin-pi", "kin-only"])
def test_baselines_in_float64_and_float32_agree(name):
    """The baselines live in both numeric modes of the golden model, within the bounds
    derived for the paper's law (analysis/agreement.py)."""
    sc = controller_scenario("paper", name)
    checks = closed_loop_agreement(run(sc, "f64").robot(0), run(sc, "f32").robot(0))
    assert all(c.ok for c in checks), "\n".join(map(str, checks))


# ---- the comparisons of the report ------------------------------------------------------

@pytest.fixture(scope="module")
def comparison():
    """field-raw and field-uwb100 (full length) with dcl, kin-pi, kin-only, field (the
    EKF) with dcl, dcl-bl, kin-pi, and the report's motor variants of field-uwb100 with
    dcl and kin-pi, over the cores. As the report runs them, on the C core and the C plant:
    these tests are about the controllers, not the golden model; the C core is the float32
    golden model bit for bit (test_lockstep; tools/fingerprint.py on every shipped scenario
    and controller) and the C plant the numpy plant's to 1e-9 m over a run (test_plant_c)."""
    variants = actuator_variants()
    jobs = [(s, c) for s in ("field-raw", "field-uwb100") for c in ("dcl", "kin-pi", "kin-only")]
    jobs += [("field", c) for c in ("dcl", "dcl-bl", "kin-pi")]
    jobs += [(v, c) for v in variants for c in ("dcl", "kin-pi")]
    return run_all(None, "c", jobs, variants=variants)


def late_position(r):
    return math.hypot(r.metrics["true_xe_std_late"], r.metrics["true_ye_std_late"])


@pytest.mark.slow
def test_dcl_beats_kin_pi_on_field_raw(comparison):
    """Late true position error on seed 1: measured dcl 0.0179 m, kin-pi 0.0502 m (ratio
    2.8), x 3.5 and y 1.9 separately; heading is the other way (kin-pi 0.70 x dcl's).
    (Re-measured when each sensor got its own random stream: 4.4, 5.4 and 3.0 on the
    draws before. Over 50 seeds the median ratio is 4.1: the report's Monte Carlo.)"""
    dcl, pi = comparison[("field-raw", "dcl")], comparison[("field-raw", "kin-pi")]
    ratio = late_position(pi) / late_position(dcl)
    assert 2.0 < ratio < 4.5, ratio
    assert pi.metrics["true_xe_std_late"] / dcl.metrics["true_xe_std_late"] > 2.5
    assert pi.metrics["true_ye_std_late"] / dcl.metrics["true_ye_std_late"] > 1.4
    assert pi.metrics["true_thetae_std_late"] < dcl.metrics["true_thetae_std_late"]
    assert dcl.metrics["final_mode"] == pi.metrics["final_mode"] == "RUN"


def test_the_ranking_reverses_with_a_100_hz_uwb(comparison):
    """A finding the paper does not discuss: with UWB fixes every period the double
    loop tracks worse than the PI loops (measured 0.072 m against 0.0063 m), and kin-pi is
    close to ideal velocity tracking with either sensor."""
    f = {c: late_position(comparison[("field-raw", c)]) for c in ("dcl", "kin-pi", "kin-only")}
    u = {c: late_position(comparison[("field-uwb100", c)]) for c in ("dcl", "kin-pi", "kin-only")}
    assert u["dcl"] / u["kin-pi"] > 2.5, u
    assert abs(f["kin-pi"] / f["kin-only"] - 1) < 0.3 and abs(u["kin-pi"] / u["kin-only"] - 1) < 0.4


def test_dcl_lead_on_field_raw_is_two_offsets_cancelling(comparison):
    """In the robot frame (true pose, t > 20 s) the errors are mostly constant offsets.
    Measured on seed 1, lateral: the held 10 Hz position puts kin-only +0.054 m off
    (field minus field-uwb100); dcl's own offset with the good sensor is -0.075 m; dcl
    on field-raw -0.017 m, and the sum of the first two predicts -0.021 m (along the track:
    +0.0058 against +0.0086). kin-only's lateral offset on field-raw is +0.047 m, its std
    0.0053 m (0.11 of it; 0.1 or less on the draws before each sensor had its own stream)."""
    off = {k: robot_frame_offsets(r.cols, 20.0) for k, r in comparison.items()}
    hold = off[("field-raw", "kin-only")]["lateral"] - off[("field-uwb100", "kin-only")]["lateral"]
    own = off[("field-uwb100", "dcl")]
    assert hold > 0.05 and own["lateral"] < -0.04 and own["along"] > 0.02, (hold, own)
    for q in ("along", "lateral"):
        predicted = own[q] + off[("field-raw", "kin-only")][q] - off[("field-uwb100", "kin-only")][q]
        assert abs(predicted - off[("field-raw", "dcl")][q]) < 0.01, q
    # constant offsets: kin-only's lateral std is a fraction of its mean
    assert off[("field-raw", "kin-only")]["lateral_std"] < 0.2 * off[("field-raw", "kin-only")]["lateral"]


def test_dcl_own_offset_needs_the_duty_limit_and_back_emf(comparison):
    """dcl's own lateral offset on field-uwb100 (-0.075 m) is gone with a 48 V supply
    (-0.0034 m) or without back-EMF (-0.0042 m), where kin-pi is at -0.0030 / -0.0037 m."""
    off = {k: robot_frame_offsets(r.cols, 20.0)["lateral"] for k, r in comparison.items()}
    assert off[("field-uwb100", "dcl")] - off[("field-uwb100", "kin-pi")] < -0.05
    for v in ("uwb100-48V", "uwb100-no-emf"):
        assert abs(off[(v, "dcl")] - off[(v, "kin-pi")]) < 0.01, v


def test_the_ekf_takes_field_from_centimetres_to_millimetres(comparison):
    """field is field-raw with the EKF: on seed 7 the estimate's late RMS position error
    is 3.4-3.5 mm (field-raw's held fixes: 50.7-51.5 mm) and its heading error 1.65-1.76
    mrad (4.0 mrad; issue 16 asked for <= 1 mrad: not met, the floor is the UWB's noise,
    docs/sensors.md). Seed 7's heading error was 1.2-1.3 mrad before the EKF predicted
    along the period's mean heading; over seeds 0-19 that change moved the heading by
    -0.10 mrad [-0.72, +0.29] (not distinguishable) and the late true position error of
    kin-pi by -2.9 mm: this seed's heading is one draw. The true late position error:
    kin-pi 3.1 mm, dcl-bl 3.2 mm (field-raw: 50.3 and 59.4 mm); the paper's dcl keeps its
    motor-limited offset, no longer cancelled by the held position's: 71.7 mm (17.9).
    dcl-bl's duty varies 0.13 x as much as dcl's (18.7 against 141 /s)."""
    for c in ("dcl", "dcl-bl", "kin-pi"):
        m = comparison[("field", c)].metrics
        raw = comparison[("field-raw", c)].metrics if ("field-raw", c) in comparison else None
        assert m["est_pos_rms_late"] < 0.006 and m["est_theta_rms_late"] < 0.002, (c, m["est_theta_rms_late"])
        assert m["fault"] == "" and m["final_mode"] == "RUN", c
        if raw is not None:
            assert raw["est_pos_rms_late"] > 8 * m["est_pos_rms_late"], c
    assert comparison[("field", "kin-pi")].metrics["true_pos_std_late"] < 0.006
    assert comparison[("field", "dcl-bl")].metrics["true_pos_std_late"] < 0.007
    assert comparison[("field", "dcl")].metrics["true_pos_std_late"] > 0.04
    tv = {c: comparison[("field", c)].metrics["duty_tv"] for c in ("dcl", "dcl-bl")}
    assert tv["dcl-bl"] < tv["dcl"] / 3, tv


def test_time_varying_gain_lowers_eso_peaking():
    """Remark 3 holds here: max |dhat| in the first second with g = 1 over that with
    g(t). Measured: paper v 2.75, omega 3.36; field-raw v 4.78, omega 1.84."""
    jobs = [(s, c) for s in ("paper", "field-raw") for c in ("dcl", "dcl-const-eso")]
    ratios = peaking_ratios(run_all(1.5, "c", jobs))
    assert ratios[("paper", "v")] > 2.0 and ratios[("paper", "w")] > 2.5, ratios
    assert ratios[("field-raw", "v")] > 3.0 and ratios[("field-raw", "w")] > 1.4, ratios


@pytest.mark.slow
@pytest.mark.parametrize("name", ["field", "field-raw", "figure8", "square", "line-bumps", "field-uwb100"])
def test_every_evaluation_scenario_runs_with_every_controller(name):
    """A short run of each controller stays in RUN with finite outputs (on the C core, the
    float32 golden model bit for bit, and the C plant: the test is about the scenarios)."""
    for c in CONTROLLERS:
        rec = run(controller_scenario(name, c, 1.5), "c", plant_backend="c").robot(0)
        assert np.all(rec["mode"][-100:] == Mode.RUN), (name, c, rec["fault"][-1])
        assert np.all(np.isfinite(rec["x"])) and np.all(np.isfinite(rec["tauL"])), (name, c)


@pytest.mark.parametrize("controller, runs_at, faults_at", [("dcl", 0.027, 0.0265), ("dcl-bl", 0.027, 0.0265),
                                                            ("kin-pi", 0.007, 0.0068)])
def test_how_small_a_j_minus_m_d2_each_controller_runs_through(controller, runs_at, faults_at):
    """Measured 2026-12-24 (issue 34's sweeps: of 1 000 robots drawn at m, J +-20 %, dcl
    faulted on every one with J - m d^2 below 0.0265 and none at 0.0268 or above, kin-pi
    below 0.00645 and not at 0.00671). The controllers are tuned for the nominal plant
    (J - m d^2 = 0.07; dcl's b0_omega computed from it), so a robot with less has a larger
    angular input gain than they assume. On the nominal robot with only J changed, the
    paper's 40 s: dcl and dcl-bl run through 0.027 (2.59 times the gain) and fault by
    divergence at 0.0265 (2.64 times), the outputs zeroed; kin-pi runs through 0.007 (10.0
    times) and faults at 0.0068 (10.3). Per-robot thresholds of this code, deterministic,
    pinned so that a change of them is seen; not statistics."""
    sc = load_scenario("paper")
    sc = replace(sc, controller=with_controller(sc.controller, controller))
    for jc, faults in ((runs_at, False), (faults_at, True)):
        plant = replace(sc.plant, J=sc.plant.m * sc.plant.d ** 2 + jc)
        rec = run(sc, "c", plants=[plant], plant_backend="c").robot(0)
        assert (rec["mode"][-1] == Mode.FAULT) == faults, (jc, rec["fault"][-1])
        if faults:
            assert rec["fault"][-1] == Fault.DIVERGENCE and rec["tauL"][-1] == 0 and rec["dutyL"][-1] == 0, jc
