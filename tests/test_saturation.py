"""Step 6's options against the duty limit. Direction-keeping saturation (saturation =
"direction"): where a wheel's duty would exceed 1, both wheels' duties are divided by
the larger, so the commanded v : omega survives the limit instead of the turn being cut
off one-sidedly; the default, "wheel", clips each wheel on its own (the paper's
reading). Back-EMF feedforward (emf_duty > 0): each wheel's duty gains emf_duty times
its measured speed, the duty the motor's back-EMF takes. Either way the ESO is fed the
torque applied."""

from dataclasses import replace

import numpy as np
import pytest

from wmrtrack.config import ConfigError, validate_controller
from wmrtrack.presets import with_controller
from wmrtrack.sil import CoreController, first_broken, load
from wmrtrack.golden.controller import Controller
from wmrtrack.harness.lockstep import lockstep_scenario
from wmrtrack.scenario import load_scenario, with_duration

MEAS = {"x": np.array([3.5]), "y": np.array([2.1]), "theta": np.array([0.3]),
        "v": np.array([0.05]), "omega": np.array([-0.4])}


def first_step(cfg, ref, mode="f64"):
    ctrl = Controller(cfg, ref, mode)
    ctrl.start()
    return ctrl.step(0, MEAS)


@pytest.mark.parametrize("mode", ["f64", "f32"])
def test_both_duties_are_divided_by_the_larger(paper, mode):
    """From one state and frame the laws are the same; only step 6 differs. With the
    commands of an unlimited run, tau_max 0.3 N m puts one wheel beyond 1: "direction"
    gives that wheel +-1 and the other its command over the same factor; "wheel" clips
    only the first. The applied torques are duty * tau_max either way."""
    free = first_step(replace(paper.controller, tau_max=float("inf")), paper.reference, mode)
    raw = {w: float(free["tau" + w][0]) / 0.3 for w in ("L", "R")}
    most = max(abs(raw["L"]), abs(raw["R"]))
    assert most > 1.0 and min(abs(raw["L"]), abs(raw["R"])) < most, raw
    tol = 1e-6 if mode == "f32" else 1e-12
    d = first_step(replace(paper.controller, tau_max=0.3, saturation="direction"), paper.reference, mode)
    w = first_step(replace(paper.controller, tau_max=0.3, saturation="wheel"), paper.reference, mode)
    for side in ("L", "R"):
        assert d["duty" + side][0] == pytest.approx(raw[side] / most, abs=tol)
        assert w["duty" + side][0] == pytest.approx(float(np.clip(raw[side], -1, 1)), abs=tol)
        for out in (d, w):
            assert out["tau" + side][0] == pytest.approx(out["duty" + side][0] * 0.3, rel=tol)
    assert d["dutyL"][0] / d["dutyR"][0] == pytest.approx(raw["L"] / raw["R"], rel=tol * 10)


def test_within_the_limit_nothing_changes(paper):
    """Where no wheel exceeds its limit the two modes are bit for bit the same step."""
    d = first_step(replace(paper.controller, tau_max=50.0, saturation="direction"), paper.reference, "f32")
    w = first_step(replace(paper.controller, tau_max=50.0, saturation="wheel"), paper.reference, "f32")
    for name in d:
        assert np.array_equal(np.asarray(d[name]), np.asarray(w[name])), name


def field_emf(sc) -> float:
    """The field motor's back-EMF duty per rad/s of wheel speed: ke N / V_batt."""
    a = sc.actuator
    return a.ke * a.N / a.V_batt


@pytest.mark.slow
@pytest.mark.parametrize("saturation, emf", [("direction", False), ("wheel", True), ("direction", True)])
def test_options_are_bit_exact_on_field_uwb100(saturation, emf):
    """dcl-bl on field-uwb100, whose duty saturates often, MIL-f32 against the C core."""
    sc = load_scenario("field-uwb100")
    cfg = replace(with_controller(sc.controller, "dcl-bl"), saturation=saturation,
                  emf_duty=field_emf(sc) if emf else 0.0)
    r = lockstep_scenario(with_duration(replace(sc, controller=cfg), 6.0))
    assert r.ok, str(r)
    assert r.steps >= 600


@pytest.mark.parametrize("mode", ["f64", "f32"])
def test_the_feedforward_adds_the_back_emf_duty_and_the_eso_sees_the_torque(paper, mode):
    """emf_duty 0.05 /(rad/s) at v 0.05 m/s, omega -0.4 rad/s: the wheels turn at
    (v -+ b omega) / r; each duty is its command over tau_max plus 0.05 times that, and
    the applied torque (duty - feedforward) tau_max is the command itself within the limit."""
    free = first_step(replace(paper.controller, tau_max=float("inf")), paper.reference, mode)
    cfg = replace(paper.controller, tau_max=50.0, emf_duty=0.05)
    out = first_step(cfg, paper.reference, mode)
    r, b = cfg.frontend.wheel_radius, cfg.frontend.half_track
    speed = {"L": (0.05 - b * -0.4) / r, "R": (0.05 + b * -0.4) / r}
    tol = 1e-6 if mode == "f32" else 1e-12
    for w in ("L", "R"):
        assert out["duty" + w][0] == pytest.approx(float(free["tau" + w][0]) / 50.0 + 0.05 * speed[w], abs=tol)
        assert out["tau" + w][0] == pytest.approx(float(free["tau" + w][0]), rel=tol * 10, abs=tol * 50)


@pytest.mark.parametrize("value", [-0.01, 1.5, float("nan"), float("inf")])
def test_a_feedforward_out_of_range_is_refused_by_name(paper, value):
    cfg = replace(paper.controller, emf_duty=value)
    with pytest.raises(ConfigError, match="emf_duty = "):
        validate_controller(cfg)
    assert first_broken(load(), cfg, paper.reference) == "emf_duty"


def test_an_unknown_saturation_is_refused_by_name(paper):
    cfg = replace(paper.controller, saturation="both")
    with pytest.raises(ConfigError, match="saturation = 'both' violates saturation is one of wheel, direction"):
        validate_controller(cfg)
    assert first_broken(load(), cfg, paper.reference) == "saturation"
    with pytest.raises(ConfigError, match="saturation"):
        CoreController(cfg, paper.reference)
