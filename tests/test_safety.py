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

from hypothesis import event, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from accepted import accepted_configs, within  # noqa: E402
from wmrtrack.config import Safety, broken_rules  # noqa: E402
from wmrtrack.params import RANGES  # noqa: E402
from wmrtrack.sil import CoreController  # noqa: E402
from wmrtrack.golden.frontend import RAW_FIELDS  # noqa: E402
from wmrtrack.numerics import numerics, whole_steps  # noqa: E402

#: the robot standing at (3, 2) with the default anchors (0,0), (8,0), (0,8): ranges, mm
STANDING_RANGES = (3606, 5385, 6708)


def raw_values(dead=""):
    """One period of raw sensors of a robot standing still at (3, 2), with one sensor dead."""
    v = {f: 0 for f in RAW_FIELDS}
    v["enc_fresh"] = 0 if dead == "encoder" else 1
    v["imu_fresh"] = 0 if dead == "imu" else 1
    v["uwb_fresh"] = 0 if dead == "uwb" else 1
    v["mag_fresh"] = 0 if dead == "magnetometer" else 1
    for i, mm in enumerate(STANDING_RANGES):
        v[f"uwb_range_mm{i}"] = mm
    return v


def raw_frames(c, k, dead=""):
    """raw_values as the wmr_input_t frames of periods k (CoreController.run_frames: the
    periods in one C call)."""
    frames = np.zeros(len(k), c.in_dtype)
    frames["k"] = k
    frames["kind"] = c.core.lib.WMR_FRAME_RAW
    for f, x in raw_values(dead).items():
        frames["raw"][f] = x
    return frames


@settings(max_examples=60)
@given(data=st.data(), dead=st.sampled_from(["imu", "uwb", "encoder", "magnetometer"]))
def test_a_dead_sensor_zeroes_the_outputs_within_its_timeout_for_every_accepted_config(paper, data, dead):
    """Whatever configuration the rules accept (every ranged parameter drawn across its
    whole range, tests/accepted.py), a sensor that dies while RUN zeroes the outputs no
    later than its timeout in whole periods plus the detecting period: with its stale_*
    code, or earlier with another failsafe's (a drawn gain can ask more of a standing
    robot than the divergence bounds allow, a drawn timeout or fix age can be shorter
    than a period); `--hypothesis-show-statistics` counts which. C core, what the
    firmware runs."""
    cfg, ref = data.draw(accepted_configs(paper.controller, paper.reference, keep_pose=True))
    # the divergence bounds at their largest, so that the standing robot's growing
    # tracking error trips them as late as it can (they have their own test below)
    cfg = replace(cfg, safety=Safety(*(RANGES[f"safety.{n}"].hi for n in
                                       ("max_position_error", "max_v_error", "max_omega_error"))))
    if dead == "magnetometer":         # its failsafe exists only when its heading is used
        cfg = replace(cfg, frontend=replace(cfg.frontend, mag_gain=data.draw(within("frontend.mag_gain", lo=1e-6))))
    assert not broken_rules(cfg, ref, np.float32)
    c = CoreController(cfg, ref)
    k0 = cfg.frontend.gyro_calib_samples
    c.run_frames(raw_frames(c, np.arange(k0)))
    assert c.start()[0]
    name = {"imu": "imu_timeout", "uwb": "uwb_timeout", "encoder": "enc_timeout", "magnetometer": "mag_timeout"}[dead]
    limit = whole_steps(numerics("f32"), np.float32(getattr(cfg.frontend, name)) / np.float32(cfg.Ts)) + 1
    code = {"imu": Fault.STALE_IMU, "uwb": Fault.STALE_UWB, "encoder": Fault.STALE_ENCODER,
            "magnetometer": Fault.STALE_MAG}[dead]
    # one period with every sensor, then `limit` with the dead one, in one C call each
    out = np.concatenate([c.run_frames(raw_frames(c, np.array([k0]))),
                          c.run_frames(raw_frames(c, k0 + np.arange(1, limit + 1), dead))])
    faulted = np.flatnonzero(out["mode"] == Mode.FAULT)
    assert len(faulted), limit
    out = out[faulted[0]]
    event("its own stale code" if out["fault"] == code else f"earlier: {Fault(out['fault']).name}")
    assert out["dutyL"] == 0 and out["dutyR"] == 0 and out["pwmL"] == 0 and out["pwmR"] == 0


@settings(max_examples=60)
@given(data=st.data())
def test_a_diverging_robot_zeroes_the_outputs_in_the_step_that_sees_it_for_every_accepted_config(paper, data):
    """A position beyond the divergence bound faults in the step that sees it, with zero
    outputs, for a configuration drawn from the whole accepted space (a step that had
    already faulted on another failsafe has its outputs at zero too)."""
    cfg, ref = data.draw(accepted_configs(paper.controller, paper.reference, keep_pose=True))
    assert not broken_rules(cfg, ref, np.float32)
    c = CoreController(cfg, ref)
    assert c.start()[0]
    # the robot on the reference's start, at its speeds: no tracking error to trip a bound
    on_path = dict(x=ref.x0, y=ref.y0, theta=ref.theta0, v=ref.v, omega=ref.omega if ref.kind == "circle" else 0.0)
    first = c.step(0, frame(**on_path))
    far = cfg.safety.max_position_error * 1.01 + 4.0
    out = c.step(1, frame(**{**on_path, "x": ref.x0 - far}))
    assert out["mode"][0] == Mode.FAULT
    assert out["fault"][0] == (Fault.DIVERGENCE if first["mode"][0] == Mode.RUN else first["fault"][0])
    event("ran, then diverged" if first["mode"][0] == Mode.RUN else "faulted before")
    assert out["dutyL"][0] == 0 and out["pwmL"][0] == 0 and out["pwmR"][0] == 0
