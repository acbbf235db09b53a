"""Parameter rules and scenario files: every bad value is refused with a message that
names the parameter (or file and key), its value and the rule."""

from dataclasses import replace

import numpy as np
import pytest

from wmrtrack.config import SAFETY_LIMITS, TIMEOUT_LIMITS, ConfigError, validate_controller
from wmrtrack.sim.plant import PlantParams, validate_plant
from wmrtrack.golden.controller import Controller
from wmrtrack.scenario import ScenarioError, list_scenarios, load_scenario


def ch(cfg, channel, **kw):
    return replace(cfg, **{channel: replace(getattr(cfg, channel), **kw)})


@pytest.mark.parametrize("channel, change, expect", [
    ("v", {"alpha2": 100.0}, "v.alpha2 = 100.0 violates v.alpha2 > 0.75 * v.alpha1 * v.alpha1 (0.75 * v.alpha1 * v.alpha1 = 108; Theorem 3)"),
    ("omega", {"alpha2": 48.0}, "omega.alpha2 = 48.0 violates omega.alpha2 > 0.75 * omega.alpha1 * omega.alpha1 (0.75 * omega.alpha1 * omega.alpha1 = 48; Theorem 3)"),
    ("v", {"R": 100.0}, "v.R = 100.0 violates v.R * Ts < 1 (v.R * Ts = 1; forward-Euler stability of the TD)"),
    ("omega", {"alpha1": 200.0, "alpha2": 1e6}, "omega.alpha1 = 200.0 violates omega.alpha1 * Ts < 2 (omega.alpha1 * Ts = 2; forward-Euler stability of the ESO"),
    ("v", {"sigma": 0.0}, "v.sigma = 0.0 violates 1e-6 <= v.sigma <= 10 (fal's linear zone"),
    ("v", {"rho": 1.0}, "v.rho = 1.0 violates 0.01 <= v.rho <= 0.99 (fal's exponent"),
    ("omega", {"rho": 0.0}, "omega.rho = 0.0 violates 0.01 <= omega.rho <= 0.99"),
    ("omega", {"b0": -1.0}, "omega.b0 = -1.0 violates 0.001 <= omega.b0 <= 1e5"),
    # issue 30: accepted before the ranges, and the board ran at full duty with no fault
    ("v", {"b0": 1e-40}, "v.b0 = 1e-40 violates 0.001 <= v.b0 <= 1e5 (the plant's input gain"),
    ("v", {"k3": 3e38}, "v.k3 = 3e+38 violates 0.001 <= v.k3 <= 1e4 (the switching gain"),
    ("v", {"phi": 3e38}, "v.phi = 3e+38 violates 0 <= v.phi <= 100 (the ISMC's boundary layer"),
    ("v", {"k3": float("nan")}, "v.k3 = nan violates 0.001 <= v.k3 <= 1e4"),
])
def test_channel_rules_name_parameter_value_and_rule(paper, channel, change, expect):
    bad = ch(paper.controller, channel, **change)
    for dtype in (np.float64, np.float32):
        with pytest.raises(ConfigError) as exc:
            validate_controller(bad, dtype)
        assert expect in str(exc.value)


def test_paper_gains_satisfy_every_rule_in_both_precisions(paper):
    validate_controller(paper.controller, np.float64)
    validate_controller(paper.controller, np.float32)


@pytest.mark.parametrize("change, expect", [
    ({"Ts": 0.0}, "Ts = 0.0 violates 1e-4 <= Ts <= 0.1 (s: "),
    ({"Ts": 1e-38}, "Ts = 1e-38 violates 1e-4 <= Ts <= 0.1 (s: "),
    ({"Ts": 0.5}, "Ts = 0.5 violates 1e-4 <= Ts <= 0.1 (s: "),
    ({"kx": -2.0}, "kx = -2.0 violates 0.001 <= kx <= 100 (1/s: "),
    ({"tau_max": 0.0}, "tau_max = 0.0 violates 0.001 <= tau_max <= 1000 or (tau_max > 1000 and not finite(tau_max)) (N m "),
    ({"tau_max": 1e-40}, "tau_max = 1e-40 violates 0.001 <= tau_max"),
    ({"tau_max": float("-inf")}, "tau_max = -inf violates 0.001 <= tau_max"),
    ({"eso_gain": "adaptive"}, "eso_gain = 'adaptive' violates eso_gain is one of time-varying, constant"),
])
def test_controller_rules(paper, change, expect):
    with pytest.raises(ConfigError, match=expect.replace("(", r"\(").replace(")", r"\)")):
        validate_controller(replace(paper.controller, **change))


def test_all_broken_rules_are_listed_at_once(paper):
    bad = ch(ch(paper.controller, "v", alpha2=1.0), "omega", sigma=-1.0)
    with pytest.raises(ConfigError) as exc:
        validate_controller(bad)
    assert "v.alpha2" in str(exc.value) and "omega.sigma" in str(exc.value)


def test_controller_refuses_bad_parameters_on_construction(paper):
    with pytest.raises(ConfigError, match="v.rho"):
        Controller(ch(paper.controller, "v", rho=1.5), paper.reference, "f32")


def test_float32_rules_are_evaluated_in_float32(paper):
    # alpha2 just above (3/4) alpha1^2 in float64 but equal to it once rounded to float32
    a2 = 108.0 + 1e-6
    cfg = ch(paper.controller, "v", alpha2=a2)
    validate_controller(cfg, np.float64)
    with pytest.raises(ConfigError, match="Theorem 3"):
        validate_controller(cfg, np.float32)


@pytest.mark.parametrize("change, expect", [
    ({"m": 0.0}, "plant.m = 0.0 violates m > 0"),
    ({"d": -0.1}, "plant.d = -0.1 violates d >= 0"),
    ({"J": 0.1}, "plant.J = 0.1 violates J - m d^2 > 0"),
])
def test_plant_rules(change, expect):
    with pytest.raises(ConfigError, match=expect.replace("^", r"\^")):
        validate_plant(replace(PlantParams(), **change))


def test_paper_b0_omega_is_computed_from_the_plant(paper):
    p = paper.plant
    assert paper.controller.omega.b0 == p.b / ((p.J - p.m * p.d ** 2) * p.r)
    assert paper.controller.omega.b0 == pytest.approx(37.345, abs=1e-3)
    assert paper.controller.v.b0 == 3.5
    assert load_scenario("paper-table1").controller.omega.b0 == 1.0


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, expect", [
    ('[scenario]\nextends = "paper"\n[controller.v]\nRR = 1.0\n', "[controller.v] key 'RR' is unknown"),
    ('[scenario]\nextends = "paper"\n[controller]\nTs = "fast"\n', "[controller] key 'Ts' must be a number, got str 'fast'"),
    ('[scenario]\nextends = "paper"\n[plant]\nsubsteps = 2.5\n', "[plant] key 'substeps' must be an integer"),
    ('[scenario]\nextends = "paper"\n[plant]\nsubsteps = 0\n', "[plant] key 'substeps' = 0 violates 1 <= substeps <= 100000"),
    ('[scenario]\nextends = "paper"\n[plant]\nsubsteps = 100001\n', "[plant] key 'substeps' = 100001 violates 1 <= substeps <= 100000"),
    ('[scenario]\nextends = "paper"\n[reference]\nkind = "spiral"\n', "[reference] key 'kind' = 'spiral' is not one of"),
    ('[scenario]\nextends = "paper"\n[reference]\nkind = "line"\nv = 0.5\nomega = 0.2\n',
     "[reference] key 'omega' is unknown for kind 'line'"),
    ('[scenario]\nextends = "paper"\n[reference]\nkind = "line"\n', "[reference] key 'v' is required for kind 'line'"),
    ('[scenario]\nextends = "paper"\n[[disturbance]]\nkind = "wind"\n', "[disturbance #1] key 'kind' = 'wind' is not one of"),
    ('[scenario]\nextends = "paper"\n[[disturbance]]\nkind = "paper"\ngain = 2\n', "[disturbance #1] key 'gain' is unknown"),
    ('[scenario]\nextends = "paper"\n[[event]]\nkind = "teleport"\nt = 1\n', "[event #1] key 'kind' = 'teleport' is not one of"),
    ('[scenario]\nextends = "paper"\n[[event]]\nkind = "lift"\n', "[event #1] key 't' is required"),
    ('[scenario]\nextends = "paper"\n[[event]]\nkind = "lift"\nt = -1\n', "[event #1] key t = -1.0 violates t >= 0"),
    ('[scenario]\nextends = "paper"\n[[event]]\nkind = "lift"\nt = 1\ndz = 1\n', "[event #1] key 'dz' is unknown"),
    ('[scenario]\nextends = "paper"\n[[event]]\nkind = "lift"\nt = 1\ndx = nan\n', "[event #1] key dx = nan violates dx finite"),
    ('[scenario]\nextends = "paper"\n[[event]]\nkind = "uwb-off"\nt = 1\ndx = 1\n', "[event #1] key 'dx' is unknown"),
    ('[scenario]\nextends = "paper"\n[controller.omega]\nb0 = "table"\n', "[controller.omega] key 'b0' must be a number or \"plant\""),
    ('speed = 3\n[scenario]\nextends = "paper"\n', "top level key 'speed' is unknown"),
    ('[scenario]\nextends = "paper"\nduration = -3\n', "[scenario] key 'duration' = -3.0 violates duration > 0"),
    ('[scenario]\nextends = "paper"\n[controller.v]\nalpha2 = 10\n', "v.alpha2 = 10.0 violates v.alpha2 > 0.75 * v.alpha1 * v.alpha1"),
    ('[scenario]\nextends = "paper"\n[plant]\nm = -1\n', "plant.m = -1.0 violates m > 0"),
    ('[scenario]\nextends = "nowhere"\n', "unknown scenario 'nowhere'"),
    ('[scenario\n', "not valid TOML"),
])
def test_scenario_file_errors_name_the_file_and_key(tmp_path, text, expect):
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    msg = str(exc.value)
    assert expect in msg
    if "unknown scenario" not in expect:
        assert str(p) in msg


def test_extends_cycle_is_refused(tmp_path):
    write(tmp_path, '[scenario]\nextends = "%s"\n' % (tmp_path / "b.toml"), "a.toml")
    write(tmp_path, '[scenario]\nextends = "%s"\n' % (tmp_path / "a.toml"), "b.toml")
    with pytest.raises(ScenarioError, match="cycle"):
        load_scenario(tmp_path / "a.toml")


def test_extends_overrides_only_what_it_sets(tmp_path, paper):
    p = write(tmp_path, '[scenario]\nextends = "paper"\nduration = 5\n[controller.v]\nk3 = 6.0\n')
    sc = load_scenario(p)
    assert sc.duration == 5 and sc.steps == 500
    assert sc.controller.v.k3 == 6.0
    assert replace(sc.controller, v=paper.controller.v) == paper.controller
    assert sc.name == "s"


def test_unknown_scenario_lists_the_known_ones():
    with pytest.raises(ScenarioError, match="known: .*paper"):
        load_scenario("no-such-scenario")


def test_every_shipped_scenario_loads():
    names = {sc.name for sc in list_scenarios()}
    assert {"paper", "paper-table1"} <= names



@pytest.mark.parametrize("where, name, value", [
    ("frontend", "imu_timeout", 1e30), ("frontend", "enc_timeout", 1.5), ("frontend", "uwb_timeout", 6.0),
    ("frontend", "mag_timeout", 3e38), ("frontend", "uwb_max_age", 5.5),
    ("safety", "max_position_error", 3e38), ("safety", "max_v_error", 21.0), ("safety", "max_omega_error", 1e6),
])
def test_no_failsafe_can_be_switched_off_by_a_huge_bound(paper, where, name, value):
    """Every timeout and divergence bound has an upper bound with its reason (design §9);
    the C core refuses the same value naming the same parameter."""
    from wmrtrack.sil import first_broken, load
    cfg = paper.controller
    cfg = replace(cfg, **{where: replace(getattr(cfg, where), **{name: value})})
    with pytest.raises(ConfigError, match=rf"{where}\.{name} = .* violates 0 < {where}\.{name} <= "):
        validate_controller(cfg)
    assert first_broken(load(), cfg, paper.reference) == f"{where}.{name}"
    # and the largest value allowed is accepted
    limits = {**TIMEOUT_LIMITS, **SAFETY_LIMITS}
    ok = replace(paper.controller, **{where: replace(getattr(paper.controller, where), **{name: limits[name][0]})})
    validate_controller(ok, np.float32)
    assert first_broken(load(), ok, paper.reference) == ""
