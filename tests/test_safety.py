"""Modes and faults of SPEC §9, and duty saturation with conditional integration."""

from dataclasses import replace

import numpy as np
import pytest

from wmrtrack.golden.controller import MEASURED_FIELDS, OUTPUT_FIELDS, Controller, Fault, Mode
from wmrtrack.sim.closed_loop import measure_exact, run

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
