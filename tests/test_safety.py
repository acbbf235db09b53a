"""Modes and faults of design §9, and duty saturation with conditional integration."""

from dataclasses import replace

import numpy as np
import pytest

from wmrtrack.golden.controller import MEASURED_FIELDS, OUTPUT_FIELDS, Controller, Fault, Mode
from wmrtrack.harness.closed_loop import measure_exact, run

MODELS = ["f64", "f32"]
GOOD = {"x": 2.41, "y": 1.76, "theta": 0.0, "v": 0.0, "omega": 0.0}


def frame(**kw):
    return {f: np.array([kw.get(f, GOOD[f])], np.float32) for f in MEASURED_FIELDS}


def running(paper, model, steps=5):
    c = Controller(paper.controller, paper.reference, model)
    c.start()
    for k in range(steps):
        out = c.step(k, frame())
        assert out["mode"][0] == Mode.RUN
    return c


@pytest.mark.parametrize("model", MODELS)
def test_idle_outputs_zero_and_holds(paper, model):
    c = Controller(paper.controller, paper.reference, model)
    out = c.step(0, frame())
    assert out["mode"][0] == Mode.IDLE and out["fault"][0] == Fault.NONE
    for f in OUTPUT_FIELDS:
        if f not in ("mode", "fault"):
            assert out[f][0] == 0.0, f
    # the measured state is recorded as seen, the PWM stage is at rest
    assert out["meas_x"][0] == np.float32(GOOD["x"]) and out["pwmL"][0] == 0 and out["dirR"][0] == 0


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("field, value", [("x", np.nan), ("theta", np.inf), ("v", -np.inf), ("omega", np.nan),
                                          ("theta", 1e6)])
def test_bad_input_faults_in_the_same_step_and_latches(paper, model, field, value):
    c = running(paper, model)
    held = {ch: tuple(a.copy() for a in c.state[ch]) for ch in c.state}
    out = c.step(5, frame(**{field: value}))
    assert out["mode"][0] == Mode.FAULT and out["fault"][0] == Fault.BAD_INPUT
    for f in OUTPUT_FIELDS:
        if f not in ("mode", "fault"):
            assert np.isfinite(out[f][0]), f
    # the bad value itself is recorded, as it came (nothing recorded is lost)
    got = out["meas_" + field][0]
    assert (np.isnan(got) and np.isnan(value)) or got == np.float32(value)
    for f in ("tauL", "tauR", "dutyL", "dutyR", "vK", "omegaK"):
        assert out[f][0] == 0.0, f
    # states held, not overwritten with garbage
    for ch in c.state:
        assert all(np.array_equal(a, b) for a, b in zip(c.state[ch], held[ch]))
    # latched: good input does not leave FAULT, start() does not either
    c.start()
    out = c.step(6, frame())
    assert out["mode"][0] == Mode.FAULT and out["fault"][0] == Fault.BAD_INPUT and out["tauL"][0] == 0.0
    # an explicit reset returns to IDLE; RUN again re-initialises
    c.reset()
    assert c.step(7, frame())["mode"][0] == Mode.IDLE
    c.start()
    out = c.step(8, frame())
    assert out["mode"][0] == Mode.RUN and out["v_z1"][0] == out["vK"][0] and out["v_I"][0] == 0.0


@pytest.mark.parametrize("model, fault", [("f32", Fault.NONFINITE), ("f64", Fault.DIVERGENCE)])
def test_nonfinite_computed_value_faults(paper, model, fault):
    """v = 3e38 is a finite float32, but k2 * s overflows float32: NONFINITE, which
    takes precedence over the divergence it also is. Float64 does not overflow from
    float32 inputs, so there it is the divergence of |e_v| > 10 m/s."""
    c = running(paper, model)
    out = c.step(5, frame(v=3e38))
    assert out["mode"][0] == Mode.FAULT and out["fault"][0] == fault
    assert out["tauL"][0] == 0.0
    if fault is Fault.NONFINITE:
        assert out["v_s"][0] == 0.0


@pytest.mark.parametrize("model", MODELS)
def test_position_divergence_faults_in_the_detecting_step(paper, model):
    c = running(paper, model)
    out = c.step(5, frame(x=2.41 - 6.0))   # 6 m from the reference, bound 5 m
    assert out["mode"][0] == Mode.FAULT and out["fault"][0] == Fault.DIVERGENCE
    assert out["tauL"][0] == 0.0 and out["dutyR"][0] == 0.0
    assert out["xe"][0] > 5.0   # the tripping value is recorded


def test_fault_in_one_robot_leaves_the_others_running(paper):
    c = Controller(paper.controller, paper.reference, "f32", n=3)
    c.start()
    good = {f: np.full(3, GOOD[f], np.float32) for f in MEASURED_FIELDS}
    c.step(0, good)
    bad = {f: a.copy() for f, a in good.items()}
    bad["v"][1] = np.nan
    out = c.step(1, bad)
    assert out["mode"].tolist() == [Mode.RUN, Mode.FAULT, Mode.RUN]
    assert out["tauL"][1] == 0.0 and out["tauL"][0] != 0.0


@pytest.mark.parametrize("model", MODELS)
def test_saturation_and_conditional_integration(paper, model):
    tau_max = 2.0
    sc = replace(paper, controller=replace(paper.controller, tau_max=tau_max))
    rec = run(sc, model, steps=800).robot(0)
    dL, dR = rec["dutyL"].astype(float), rec["dutyR"].astype(float)
    assert np.all(np.abs(dL) <= 1) and np.all(np.abs(dR) <= 1)
    assert np.all(rec["mode"] == Mode.RUN)
    # applied torque = duty * tau_max, applied channel inputs from the applied torques
    assert np.array_equal(rec["tauL"], (rec["dutyL"] * rec["dutyL"].dtype.type(tau_max)))
    assert np.array_equal(rec["v_u"], rec["tauL"] + rec["tauR"])
    assert np.array_equal(rec["w_u"], rec["tauR"] - rec["tauL"])
    satL, satR = np.where(np.abs(dL) == 1, np.sign(dL), 0), np.where(np.abs(dR) == 1, np.sign(dR), 0)
    assert np.count_nonzero(satL) > 50, "the scenario must actually saturate"
    # fal(e) has the sign of e. v pushes both wheels the same way, omega pushes R up, L down.
    pv, pw = np.sign(rec["v_e"].astype(float)), np.sign(rec["w_e"].astype(float))
    hold_v = (pv * satL > 0) | (pv * satR > 0)
    hold_w = (-pw * satL > 0) | (pw * satR > 0)
    dIv, dIw = np.diff(rec["v_I"]), np.diff(rec["w_I"])
    assert np.all(dIv[hold_v[:-1]] == 0) and np.count_nonzero(hold_v) > 20
    assert np.all(dIw[hold_w[:-1]] == 0)
    # and it integrates where nothing holds it
    free = ~hold_v[:-1] & (pv[:-1] != 0)
    assert np.all(dIv[free] != 0)


def test_measurement_rounds_once_to_float32_and_wraps_theta():
    state = np.array([[1.1], [2.2], [3 * np.pi + 0.1], [0.3], [0.4]])
    m = measure_exact(state)
    assert all(a.dtype == np.float32 for a in m.values())
    assert m["x"][0] == np.float32(1.1)
    assert m["theta"][0] == np.float32(-np.pi + 0.1)


# ---- every accepted configuration keeps every failsafe (design §9) ----------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from wmrtrack.config import SAFETY_LIMITS, TIMEOUT_LIMITS, Safety, broken_rules  # noqa: E402
from wmrtrack.core import CoreController  # noqa: E402
from wmrtrack.golden.frontend import RAW_FIELDS  # noqa: E402
from wmrtrack.golden.numerics import numerics, whole_steps  # noqa: E402

#: the robot standing at (3, 2) with the default anchors (0,0), (8,0), (0,8): ranges, mm
STANDING_RANGES = (3606, 5385, 6708)


def raw_frame(dead=""):
    """One period of raw sensors of a robot standing still at (3, 2), with one sensor dead."""
    v = {f: 0 for f in RAW_FIELDS}
    v["enc_fresh"] = 0 if dead == "encoder" else 1
    v["imu_fresh"] = 0 if dead == "imu" else 1
    v["uwb_fresh"] = 0 if dead == "uwb" else 1
    v["mag_fresh"] = 0 if dead == "magnetometer" else 1
    for i, mm in enumerate(STANDING_RANGES):
        v[f"uwb_range_mm{i}"] = mm
    return {f: np.array([x]) for f, x in v.items()}


@st.composite
def accepted_failsafes(draw, paper_cfg):
    """A configuration the rules accept, its timeouts and bounds drawn up to their limits."""
    Ts = draw(st.sampled_from([0.002, 0.005, 0.01, 0.02]))
    fe = replace(paper_cfg.frontend, gyro_calib_samples=draw(st.integers(1, 20)),
                 **{n: draw(st.floats(Ts, TIMEOUT_LIMITS[n][0])) for n in TIMEOUT_LIMITS})
    safety = Safety(draw(st.floats(1.0, SAFETY_LIMITS["max_position_error"][0])),
                    draw(st.floats(5.0, SAFETY_LIMITS["max_v_error"][0])),
                    draw(st.floats(10.0, SAFETY_LIMITS["max_omega_error"][0])))
    g = {ch: replace(getattr(paper_cfg, ch), R=min(getattr(paper_cfg, ch).R, 0.9 / Ts),
                     alpha1=min(getattr(paper_cfg, ch).alpha1, 1.9 / Ts)) for ch in ("v", "omega")}
    g = {ch: replace(x, alpha2=max(x.alpha2, 0.8 * x.alpha1 ** 2)) for ch, x in g.items()}
    return replace(paper_cfg, Ts=Ts, frontend=fe, safety=safety, tau_max=5.0, **g)


@settings(max_examples=60)
@given(data=st.data(), dead=st.sampled_from(["imu", "uwb", "encoder", "magnetometer"]))
def test_a_dead_sensor_zeroes_the_outputs_within_its_timeout_for_every_accepted_config(paper, data, dead):
    """Whatever timeouts the rules accept, a sensor that dies while RUN faults with its
    stale_* code, and the outputs are zero, no later than its timeout in whole periods
    plus the detecting period (C core: what the firmware runs)."""
    cfg = data.draw(accepted_failsafes(paper.controller))
    # the divergence bounds at their largest, so that the standing robot's growing
    # tracking error cannot trip them first (they have their own test below)
    cfg = replace(cfg, safety=Safety(*(SAFETY_LIMITS[n][0] for n in
                                       ("max_position_error", "max_v_error", "max_omega_error"))))
    if dead == "magnetometer":         # its failsafe exists only when its heading is used
        cfg = replace(cfg, frontend=replace(cfg.frontend, mag_gain=data.draw(st.floats(0.01, 1.0))))
    assert not broken_rules(cfg, paper.reference, np.float32)
    c = CoreController(cfg, paper.reference)
    for k in range(cfg.frontend.gyro_calib_samples):
        c.step(k, raw_frame(), "raw")
    assert c.start()[0]
    k0 = cfg.frontend.gyro_calib_samples
    for k in range(k0, k0 + 3):
        assert c.step(k, raw_frame(), "raw")["mode"][0] == Mode.RUN
    name = {"imu": "imu_timeout", "uwb": "uwb_timeout", "encoder": "enc_timeout", "magnetometer": "mag_timeout"}[dead]
    limit = whole_steps(numerics("f32"), np.float32(getattr(cfg.frontend, name)) / np.float32(cfg.Ts)) + 1
    code = {"imu": Fault.STALE_IMU, "uwb": Fault.STALE_UWB, "encoder": Fault.STALE_ENCODER,
            "magnetometer": Fault.STALE_MAG}[dead]
    for i in range(1, limit + 1):
        out = c.step(k0 + 2 + i, raw_frame(dead), "raw")
        if out["mode"][0] == Mode.FAULT:
            break
    assert out["mode"][0] == Mode.FAULT and out["fault"][0] == code, (i, limit, out["fault"][0])
    assert out["dutyL"][0] == 0 and out["dutyR"][0] == 0 and out["pwmL"][0] == 0 and out["pwmR"][0] == 0


@settings(max_examples=60)
@given(data=st.data())
def test_a_diverging_robot_zeroes_the_outputs_in_the_step_that_sees_it_for_every_accepted_config(paper, data):
    cfg = data.draw(accepted_failsafes(paper.controller))
    c = CoreController(cfg, paper.reference)
    assert c.start()[0]
    c.step(0, frame())
    far = cfg.safety.max_position_error * 1.01 + 4.0
    out = c.step(1, frame(x=2.41 - far))
    assert out["mode"][0] == Mode.FAULT and out["fault"][0] == Fault.DIVERGENCE
    assert out["dutyL"][0] == 0 and out["pwmL"][0] == 0 and out["pwmR"][0] == 0
