"""MIL-f32 (golden model) and SIL (C core) agree bit for bit: on whole scenarios, on
random valid parameter sets with adversarial measurement sequences, and in how they
refuse parameters and fault."""

import json
import subprocess
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, event, given, note
from hypothesis import strategies as st

from conftest import WMRTRACK
from wmrtrack.analysis.agreement import StepAgreement, closed_loop_agreement
from wmrtrack.analysis.compare import first_mismatch
from wmrtrack.analysis.runio import read_run
from wmrtrack.config import (EKF_LIMITS, SATURATIONS, VELOCITY_LOOPS, ChannelGains, ConfigError, ControllerConfig,
                             ReferenceConfig, Safety, broken_rules)
from wmrtrack.presets import CONTROLLERS, with_controller
from wmrtrack.sil import CoreController, first_broken, load, outputs_as_columns
from wmrtrack.golden.controller import MEASURED_FIELDS, OUTPUT_FIELDS, Controller, Fault, Mode
from wmrtrack.harness.lockstep import check_scenario, lockstep_frames, lockstep_scenario
from wmrtrack.scenario import load_scenario, scenario_dir, with_duration
from wmrtrack.harness.closed_loop import measure_exact, run

F = np.float32


@pytest.mark.slow
def test_paper_scenario_is_bit_exact(paper):
    r = lockstep_scenario(paper)
    assert r.ok, str(r)
    assert str(r) == f"bit-exact: {paper.steps} steps x 89 fields"   # 47 outputs + 42 states


@pytest.mark.slow
@pytest.mark.parametrize("name", [c for c in CONTROLLERS if c != "dcl"])
@pytest.mark.parametrize("scenario", ["paper", "field", "field-raw", "square"])
def test_every_controller_is_bit_exact(name, scenario):
    """The baselines run in the C core too (kin-pi is the robot's classic fallback);
    field and square drive them through saturation, raw sensors and corners."""
    sc = load_scenario(scenario)
    sc = replace(sc, controller=with_controller(sc.controller, name))
    r = lockstep_scenario(sc, steps=1500)
    assert r.ok, str(r)
    assert r.run_steps > 0 and not r.last_fault, str(r)


def test_paper_table1_faults_identically():
    """Table 1's b0_omega = 1.0 diverges (design §6): both models must trip the divergence
    bound at the same step, and the run must really end there."""
    sc = load_scenario("paper-table1")
    r = lockstep_scenario(sc, steps=400)
    assert r.ok, str(r)
    assert r.last_fault == "divergence", r.last_fault
    assert 0 < r.run_steps < 400


SHIPPED = sorted(p.stem for p in scenario_dir().glob("*.toml"))


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_lockstep_passes_on_every_shipped_scenario(name):
    """The whole verdict of `wmrtrack lockstep` (bit-exact, per-step float64, closed loop
    where it applies) on every scenario that ships, 5 s each."""
    v = check_scenario(with_duration(load_scenario(name), 5.0))
    assert v.ok, "\n".join(v.lines())
    assert v.lockstep.per_step.steps == v.lockstep.steps
    exact_state = load_scenario(name).sensors.kind == "exact"
    if name in ("paper", "figure8", "line-bumps", "paper-table1"):
        assert v.closed_loop is not None, v.closed_loop_reason
    if not exact_state:
        assert v.closed_loop is None and "raw sensors" in v.closed_loop_reason


USER_SCENARIO = """
[scenario]
extends = "paper-sensors"
description = "a user's robot: raw sensors, DC motors with a dead band, a figure eight"
seed = 3

[actuator]
kind = "dc-motor"
deadband = 0.08

[reference]
kind = "figure8"
x0 = 3.0
y0 = 2.0
v = 0.3
omega0 = 0.6
period = 12.0

[controller]
tau_max = 2.5
"""


@pytest.mark.slow
def test_lockstep_passes_on_a_user_scenario_with_raw_sensors_and_a_dc_motor(tmp_path):
    path = tmp_path / "user.toml"
    path.write_text(USER_SCENARIO)
    v = check_scenario(with_duration(load_scenario(path), 8.0))
    assert v.ok, "\n".join(v.lines())
    assert v.lockstep.run_steps > 0 and v.closed_loop is None


@pytest.mark.parametrize("ref", [
    ReferenceConfig("line", 0.0, 0.5, 0.3, v=0.5),
    ReferenceConfig("figure8", 1.0, 1.0, 0.0, v=0.3, omega0=2 * np.pi * 2.404825557695773 / 20, period=20.0),
    ReferenceConfig("square", 0.0, 0.0, 0.0, v=0.5, side=1.0, turn_rate=1.0),
], ids=lambda r: r.kind)
@pytest.mark.slow
def test_other_references_with_saturation_are_bit_exact(paper, ref):
    sc = replace(paper, reference=ref, controller=replace(paper.controller, tau_max=3.0))
    r = lockstep_scenario(sc, steps=1500)
    assert r.ok, str(r)


def test_agreement_of_float64_and_the_c_core(paper_runs, paper):
    """MIL-f64 vs SIL within the derived bounds of analysis/agreement.py; SIL's closed
    loop is the float32 golden model's bit for bit, so this is also f64 vs f32."""
    sil = run(paper, "c").robot(0)
    assert first_mismatch(paper_runs["f32"].robot(0), sil, [c for c in sil if c not in ("k", "t")]) is None
    checks = closed_loop_agreement(paper_runs["f64"].robot(0), sil)
    assert all(c.ok for c in checks), "\n".join(map(str, checks))


def test_c_default_config_is_the_paper_preset(paper):
    core = load()
    c = core.ffi.new("wmr_config_t *")
    core.lib.wmr_config_default(c)
    cfg, ref = paper.controller, paper.reference
    assert c.Ts == F(cfg.Ts) and c.kx == F(cfg.kx) and c.ky == F(cfg.ky) and c.ktheta == F(cfg.ktheta)
    assert np.isinf(c.tau_max) and c.eso_gain_constant == 0
    for ch in ("v", "omega"):
        for f in ("R", "alpha1", "alpha2", "eps", "b0", "k1", "k2", "k3", "rho", "sigma"):
            assert getattr(getattr(c, ch), f) == F(getattr(getattr(cfg, ch), f)), (ch, f)
    assert (c.ref.x0, c.ref.y0, c.ref.v, c.ref.omega) == (F(ref.x0), F(ref.y0), F(ref.v), F(ref.omega))
    assert (c.max_position_error, c.max_v_error, c.max_omega_error) == (5.0, 10.0, 20.0)
    # every member, bit for bit, against the typed configuration (a member the C default
    # forgets is stack garbage on the board: the fuzzer found emf_duty and saturation so)
    from wmrtrack.sil import _np_dtype, make_config
    dt = _np_dtype(core.ffi, "wmr_config_t")
    ours = np.frombuffer(core.ffi.buffer(c), dt)
    typed = np.frombuffer(core.ffi.buffer(make_config(core, cfg, ref)), dt)

    def differing(x, y, path=""):
        if x.dtype.names:
            return [d for n in x.dtype.names for d in differing(x[n], y[n], f"{path}.{n}")]
        same = np.array_equal(np.ascontiguousarray(x).view(np.uint8), np.ascontiguousarray(y).view(np.uint8))
        return [] if same else [path]
    assert differing(ours, typed) == []


def test_the_records_as_columns_are_numpys_own_field_reads():
    """outputs_as_columns reads wmr_output_t as words transposed a block at a time: on
    records of random bytes (more than one block, and none), every column has the bits
    numpy's own structured access gives the field (the nested channels' too)."""
    from wmrtrack.golden.controller import CHANNEL_FIELDS, FLOAT_FIELDS, INT_FIELDS
    sc = load_scenario("paper")
    dtype = CoreController(sc.controller, sc.reference, 1).out_dtype
    for n in (0, 1, 9000):
        raw = np.random.default_rng(n).integers(0, 256, dtype.itemsize * n, dtype=np.uint8)
        out = np.frombuffer(raw.tobytes(), dtype).copy()
        cols = outputs_as_columns(out)
        for f in FLOAT_FIELDS:
            ref = out[f[0]][f[2:]] if f[:2] in ("v_", "w_") and f[2:] in CHANNEL_FIELDS else out[f]
            assert cols[f].dtype == ref.dtype and cols[f].tobytes() == ref.tobytes(), (n, f)
        for f, t in INT_FIELDS.items():
            assert cols[f].dtype == t and np.array_equal(cols[f], out[f].astype(t)), (n, f)


def test_c_enums_are_the_golden_models():
    lib = load().lib
    assert [lib.WMR_MODE_IDLE, lib.WMR_MODE_RUN, lib.WMR_MODE_FAULT] == [Mode.IDLE, Mode.RUN, Mode.FAULT]
    assert [lib.WMR_FAULT_NONE, lib.WMR_FAULT_BAD_INPUT, lib.WMR_FAULT_NONFINITE, lib.WMR_FAULT_DIVERGENCE] == \
        [Fault.NONE, Fault.BAD_INPUT, Fault.NONFINITE, Fault.DIVERGENCE]


@pytest.mark.parametrize("plant", ["numpy", "c"])
def test_sim_model_c_writes_the_same_csv_as_f32(tmp_path, plant):
    """On the same plant (the two plants agree to rounding, not to the bit: the C
    plant's sin and cos are its own)."""
    a, b = tmp_path / "f32.csv", tmp_path / "c.csv"
    for model, path in (("f32", a), ("c", b)):
        p = subprocess.run([str(WMRTRACK), "sim", "--scenario", "paper", "--duration", "3", "--model", model,
                            "--plant", plant, "--out", str(path), "--json"], capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
        assert json.loads(p.stdout)["model"] == model and json.loads(p.stdout)["plant"] == plant
    assert a.read_text() == b.read_text()
    assert len(read_run(b)["k"]) == 300


def test_lockstep_command(tmp_path):
    p = subprocess.run([str(WMRTRACK), "lockstep", "--scenario", "paper", "--duration", "5"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "bit-exact: 500 steps x 89 fields" in p.stdout.splitlines()[0]
    assert "MIL-f64 vs SIL per step" in p.stdout and "closed loop: applied" in p.stdout
    assert "FAIL" not in p.stdout and p.stdout.splitlines()[-1] == "lockstep: ok"


@pytest.mark.slow
def test_lockstep_command_says_why_the_closed_loop_bound_is_not_applied():
    p = subprocess.run([str(WMRTRACK), "lockstep", "--scenario", "field", "--duration", "3"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "closed loop: not applied: raw sensors" in p.stdout and "duty saturation" in p.stdout


def test_run_frames_is_one_call_for_many_steps(paper, paper_runs):
    """wmr_run over recorded frames gives the closed loop's outputs again."""
    rec = paper_runs["f32"].columns
    c = CoreController(paper.controller, paper.reference)
    c.start()
    meas = measure_exact(np.stack([rec[f][:, 0] for f in ("x", "y", "theta", "v", "omega")]))
    out = outputs_as_columns(c.run_frames(c.frame_array(rec["k"], meas)))
    assert first_mismatch({f: rec[f][:, 0] for f in OUTPUT_FIELDS}, out, OUTPUT_FIELDS) is None


# ---- property tests -----------------------------------------------------------------

TS = st.sampled_from([0.002, 0.005, 0.01, 0.02])


@st.composite
def channel_gains(draw, Ts):
    a1 = draw(st.floats(0.1, 1.9 / Ts))
    return ChannelGains(
        R=draw(st.floats(0.5, 0.95 / Ts)), alpha1=a1, alpha2=0.75 * a1 * a1 * draw(st.floats(1.01, 4.0)),
        eps=draw(st.floats(0.01, 3.0)), b0=draw(st.floats(0.2, 80.0)), k1=draw(st.floats(0.1, 20.0)),
        k2=draw(st.floats(0.1, 100.0)), k3=draw(st.floats(0.01, 20.0)),
        rho=draw(st.one_of(st.just(0.5), st.floats(0.05, 0.95))), sigma=draw(st.floats(1e-4, 0.5)),
        kp=draw(st.floats(0.1, 1.9 / Ts)), ki=draw(st.one_of(st.just(0.0), st.floats(0.0, 2000.0))))


@st.composite
def references(draw):
    kind = draw(st.sampled_from(["circle", "line", "figure8", "square"]))
    pose = dict(x0=draw(st.floats(-5, 5)), y0=draw(st.floats(-5, 5)),
                theta0=draw(st.one_of(st.floats(-4, 4), st.sampled_from([np.pi, -np.pi, float(F(np.pi))]))))
    v = draw(st.floats(0.05, 1.5))
    if kind == "circle":
        return ReferenceConfig(kind, **pose, v=v, omega=draw(st.floats(-2, 2)))
    if kind == "line":
        return ReferenceConfig(kind, **pose, v=draw(st.floats(-1.5, 1.5)))
    if kind == "figure8":
        return ReferenceConfig(kind, **pose, v=v, omega0=draw(st.floats(-2, 2)), period=draw(st.floats(0.5, 30)))
    return ReferenceConfig(kind, **pose, v=v, side=draw(st.floats(0.05, 3)), turn_rate=draw(st.floats(0.2, 5)))


@st.composite
def configs(draw):
    Ts = draw(TS)
    cfg = ControllerConfig(
        Ts=Ts, kx=draw(st.floats(0.1, 10)), ky=draw(st.floats(0.1, 10)), ktheta=draw(st.floats(0.1, 10)),
        v=draw(channel_gains(Ts)), omega=draw(channel_gains(Ts)),
        tau_max=draw(st.one_of(st.just(float("inf")), st.floats(0.2, 50))),
        safety=Safety(draw(st.floats(0.5, 100)), draw(st.floats(0.5, 20)), draw(st.floats(0.5, 50))),
        eso_gain=draw(st.sampled_from(["time-varying", "constant"])),
        velocity_loop=draw(st.sampled_from(VELOCITY_LOOPS)), saturation=draw(st.sampled_from(SATURATIONS)),
        emf_duty=draw(st.sampled_from([0.0, 0.0, 0.0465, 1.0])))
    return cfg, draw(references())


def error_values(sigma):
    """Tracking errors that probe the branches: fal's |e| = sigma boundary (and one ulp
    either side), sign(0), tiny, moderate and saturating values."""
    s = float(F(sigma))
    edge = [s, -s, float(np.nextafter(F(s), F(1))), float(np.nextafter(F(s), F(0))), -float(np.nextafter(F(s), F(1)))]
    return st.one_of(st.sampled_from(edge + [0.0, -0.0, 1e-30, -1e-30]), st.floats(-0.5, 0.5),
                     st.floats(-0.05, 0.05), st.floats(-5, 5), st.floats(-60, 60))


SPECIAL = st.sampled_from([float("nan"), float("inf"), float("-inf"), 3e38, -3e38, 1e6])


def relaxed_probe(cfg, ref) -> Controller:
    """A started MIL-f32 controller that never trips its divergence bounds (set on the
    instance: no accepted configuration switches them off), for computing references."""
    probe = Controller(cfg, ref, "f32")
    probe.max_pos_sq = F(np.inf)
    probe.max_e = {"v": F(np.inf), "omega": F(np.inf)}
    probe.start()
    return probe


@st.composite
def frame_sequences(draw, cfg, ref):
    n = draw(st.integers(5, 40))
    k0 = draw(st.integers(0, 2**31))
    ks = np.arange(k0, k0 + n, dtype=np.int64)
    # pass 1: the reference trajectory, which no measurement changes
    probe = relaxed_probe(cfg, ref)
    refs = []
    for k in ks:
        out = probe.step(int(k), {f: np.zeros(1, F) for f in MEASURED_FIELDS})
        refs.append((float(out["xr"][0]), float(out["yr"][0]), float(out["thetar"][0])))
    # poses around the reference: small and large offsets, headings near +-pi
    offset = st.one_of(st.floats(-0.05, 0.05), st.floats(-1, 1), st.floats(-0.01, 0.01), st.floats(-8, 8))
    dx = draw(st.lists(offset, min_size=n, max_size=n))
    dy = draw(st.lists(offset, min_size=n, max_size=n))
    th = draw(st.lists(st.one_of(st.floats(-0.2, 0.2).map(lambda d: d),
                                 st.sampled_from([np.pi, -np.pi, float(F(np.pi)), -float(F(np.pi)), 3 * np.pi]),
                                 st.floats(-100, 100)), min_size=n, max_size=n))
    use_ref_heading = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    meas = {f: np.zeros(n, F) for f in MEASURED_FIELDS}
    for i, (xr, yr, thr) in enumerate(refs):
        meas["x"][i] = xr + dx[i]
        meas["y"][i] = yr + dy[i]
        meas["theta"][i] = thr + th[i] if use_ref_heading[i] else th[i]
    # pass 2: the desired velocities for those poses (they do not depend on v, omega)
    probe = relaxed_probe(cfg, ref)
    vK, wK = [], []
    for i, k in enumerate(ks):
        out = probe.step(int(k), {f: meas[f][i:i + 1] if f in ("x", "y", "theta") else np.zeros(1, F)
                                  for f in MEASURED_FIELDS})
        vK.append(out["vK"][0])
        wK.append(out["omegaK"][0])
    ev = draw(st.lists(error_values(cfg.v.sigma), min_size=n, max_size=n))
    ew = draw(st.lists(error_values(cfg.omega.sigma), min_size=n, max_size=n))
    meas["v"] = (np.array(vK, F) - np.array(ev, F)).astype(F)
    meas["omega"] = (np.array(wK, F) - np.array(ew, F)).astype(F)
    # occasional bad values and mode changes
    for i in draw(st.lists(st.integers(0, n - 1), max_size=2)):
        meas[draw(st.sampled_from(MEASURED_FIELDS))][i] = draw(SPECIAL)
    events = {draw(st.integers(1, n - 1)): draw(st.sampled_from(["reset", "start", "stop"]))
              for _ in range(draw(st.integers(0, 3)))}
    return ks, meas, events


@pytest.mark.slow
@given(data=st.data())
def test_random_parameters_and_measurements_are_bit_exact(data):
    cfg, ref = data.draw(configs())
    assume(not broken_rules(cfg, ref, np.float32))   # refusals are compared in their own test
    ks, meas, events = data.draw(frame_sequences(cfg, ref))
    note(f"cfg={cfg}\nref={ref}\nevents={events}")
    r = lockstep_frames(cfg, ref, ks, meas, events=events)
    assert r.ok, str(r)
    event(f"steps that ended in RUN: {'none' if r.run_steps == 0 else 'all' if r.run_steps == r.steps else 'some'}")
    event(f"last fault: {r.last_fault or 'none'}")
    event(f"velocity loop: {cfg.velocity_loop}")


EKF_PARAMS = ["estimator", "odometry", "uwb_max_age", *EKF_LIMITS]
PARAM_VALUE = st.one_of(st.floats(-2, 200), st.sampled_from([0.0, -0.0, float("nan"), float("inf"), 1e-45, 1.0]))


@given(data=st.data())
def test_parameter_refusals_name_the_same_parameter(data):
    """Any parameter set, valid or not: the C core names the first broken rule's
    parameter exactly as the golden model's float32 validation lists it first."""
    cfg, ref = data.draw(configs())
    mutations = data.draw(st.lists(st.tuples(
        st.sampled_from(["Ts", "kx", "ky", "ktheta", "tau_max", "v", "omega", "safety", "ref", "velocity_loop",
                         "frontend", "saturation", "emf_duty"]),
        st.sampled_from(["R", "alpha1", "alpha2", "eps", "b0", "k1", "k2", "k3", "rho", "sigma", "kp", "ki", "phi"]),
        PARAM_VALUE), max_size=3))
    for top, sub, value in mutations:
        if top in ("v", "omega"):
            cfg = replace(cfg, **{top: replace(getattr(cfg, top), **{sub: value})})
        elif top == "safety":
            cfg = replace(cfg, safety=replace(cfg.safety, max_v_error=value))
        elif top == "ref":
            ref = replace(ref, **{data.draw(st.sampled_from(["x0", "theta0", "v", "period", "side", "turn_rate"])): value})
        elif top == "velocity_loop":
            cfg = replace(cfg, velocity_loop=data.draw(st.sampled_from(["fuzzy", "PI", ""])))
        elif top == "saturation":
            cfg = replace(cfg, saturation=data.draw(st.sampled_from(["both", "Direction", ""])))
        elif top == "frontend":
            # the estimator's choice and its rules (which apply with the EKF only)
            name = data.draw(st.sampled_from(EKF_PARAMS))
            new = {"estimator": st.sampled_from(["ekf", "ekf", "complementary", "kalman"]),
                   "odometry": st.booleans(),
                   "uwb_max_age": st.sampled_from([0.2, 0.31, 0.32, 0.305, 5.0])}.get(name, st.just(value))
            f = cfg.frontend
            if name != "estimator" and data.draw(st.booleans()):
                f = replace(f, estimator="ekf", odometry=True)
            cfg = replace(cfg, frontend=replace(f, **{name: data.draw(new)}))
        else:
            cfg = replace(cfg, **{top: value})
    broken = broken_rules(cfg, ref, np.float32)
    expected = broken[0][0] if broken else ""
    assert first_broken(load(), cfg, ref) == expected
    if broken:
        with pytest.raises(ConfigError):
            Controller(cfg, ref, "f32")
        with pytest.raises(ConfigError, match=expected.replace(".", r"\.")):
            CoreController(cfg, ref)


# ---- the per-step float64 check ----------------------------------------------------------

class _Cloning:
    """A MIL-f32 controller for closed_loop.run that, from step ``at`` on, also steps a
    fresh controller which took its state (copy_state_from) and compares the two."""

    def __init__(self, sc, at):
        self.a = Controller(sc.controller, sc.reference, "f32")
        self.b = None
        self.at, self.compared = at, 0

    def start(self, mask=None):
        return self.a.start(mask)

    def step(self, k, frame, kind="measured"):
        if k == self.at:
            self.b = Controller(self.a.cfg, self.a.ref.cfg, "f32")
            self.b.copy_state_from(self.a)
        out = self.a.step(k, frame, kind)
        if self.b is not None:
            other = self.b.step(k, frame, kind)
            assert first_mismatch(out, other, list(out)) is None, f"step {k}"
            self.compared += 1
        return out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-sensors-fused", "field"])
def test_copy_state_from_continues_bit_for_bit(name):
    """The state the per-step check transfers is the whole state: a controller that took
    another's state mid-run (raw sensors, estimator, calibration done) continues
    identically to it."""
    sc = load_scenario(name)
    c = _Cloning(sc, at=sc.controller.frontend.gyro_calib_samples + 150)
    run(sc, "f32", steps=400, controller=c)
    assert c.compared == 250


_UNPATCHED_ADD = StepAgreement.add


def _perturbed_agreement(monkeypatch, field, factor):
    """check_scenario on `paper` 2 s with MIL-f64's ``field`` moved by ``factor`` times its
    own per-step bound at every step."""
    from wmrtrack.analysis import agreement

    original = _UNPATCHED_ADD

    def add(self, k, raw, out64, after64, out32, after32, fresh=False):
        bounds, _ = agreement.step_bounds(self.ctrl64, raw, out64, after64, fresh)
        target = out64 if field in out64 else after64
        target = dict(target)
        target[field] = np.asarray(target[field], float) + factor * bounds[field]
        if field in out64:
            out64 = target
        else:
            after64 = target
        return original(self, k, raw, out64, after64, out32, after32, fresh)

    monkeypatch.setattr(agreement.StepAgreement, "add", add)
    return check_scenario(with_duration(load_scenario("paper"), 2.0))


@pytest.mark.slow
@pytest.mark.parametrize("field", ["ex", "omegaK", "w_u", "v_yhat_after", "w_dhat_after", "tauR"])
def test_per_step_check_fails_at_one_and_a_half_bounds_and_passes_at_half(monkeypatch, field):
    bad = _perturbed_agreement(monkeypatch, field, 1.5)
    assert bad.failed_check == "MIL-f64 vs SIL per step"
    assert f"field {field}:" in bad.lockstep.per_step.failure
    good = _perturbed_agreement(monkeypatch, field, 0.5)
    assert good.lockstep.per_step.ok, good.lockstep.per_step.failure


def test_per_step_check_catches_an_inaccurate_float32_function(monkeypatch):
    """A float32 atan with a relative error of 1e-4 (in g(t) of the ESO): were the C
    core to share it, bit-exact lockstep could not see it; the float64 per-step check,
    which compares against MIL-f32, does (measured: ratio 1.56 on w_dhat_after; an error
    of 1e-5 stays at 0.18 of the bound, hidden by one rounding of dhat itself)."""
    from dataclasses import replace as dc_replace

    from wmrtrack import numerics as nm
    f32 = nm.MODES["f32"]
    monkeypatch.setitem(nm.MODES, "f32", dc_replace(f32, atan=lambda x: (f32.atan(x) * F(1 + 1e-4)).astype(F)))
    r = lockstep_scenario(with_duration(load_scenario("paper"), 2.0), per_step=True)
    assert not r.per_step.ok
    assert "dhat_after" in r.per_step.failure, r.per_step.failure

