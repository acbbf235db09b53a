"""The raw sensor path: simulated sensors, the front-end's behaviour, staleness faults,
and MIL-f32 == SIL bit for bit over raw frames."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import event, given, note
from hypothesis import strategies as st

from wmrtrack.analysis.metrics import run_metrics
from wmrtrack.analysis.runio import with_mode_names
from wmrtrack.config import FrontEnd
from wmrtrack.sil import CoreController
from wmrtrack.golden.controller import Controller, Fault, Mode
from wmrtrack.golden.frontend import (RAW_FIELDS, SF_GYRO_CALIBRATING, SF_GYRO_SATURATED, SF_UWB_BAD_RANGE,
                                      SF_UWB_TOO_OLD, SF_UWB_USED)
from wmrtrack.harness.lockstep import lockstep_frames, lockstep_scenario
from wmrtrack.scenario import ScenarioError, load_scenario
from wmrtrack.harness.closed_loop import calibration_steps, run
from wmrtrack.sim.sensors import RawSensors, SensorSim


@pytest.fixture(scope="module")
def sensors_sc():
    return load_scenario("paper-sensors")


@pytest.fixture(scope="module")
def sensor_runs(sensors_sc):
    # on the C core (the float32 golden model bit for bit): these runs are about the sensors
    return {name: run(load_scenario(name), "c").robot(0) for name in ("paper-sensors", "paper-sensors-fused")}


@pytest.mark.slow
def test_paper_sensors_is_bit_exact_including_calibration(sensors_sc):
    r = lockstep_scenario(sensors_sc)
    assert r.ok, str(r)
    assert r.steps == sensors_sc.steps + calibration_steps(sensors_sc) == 4100


@pytest.mark.slow
def test_fused_estimator_is_bit_exact():
    r = lockstep_scenario(load_scenario("paper-sensors-fused"), steps=1500)
    assert r.ok, str(r)


@pytest.mark.slow
def test_what_sensors_cost_and_what_fusion_buys(sensor_runs, paper_runs):
    """Pinned measurements (README, closing note): after the transient the true position
    error std is 4 mm with exact state, about 5 cm through raw 10 Hz UWB held between
    fixes (the paper's reading), about 2 cm with odometry fused at gain 0.2."""
    m = {"paper": run_metrics(with_mode_names(paper_runs["f32"].robot(0)))}
    m.update({k: run_metrics(with_mode_names(v)) for k, v in sensor_runs.items()})
    for name in m:
        assert m[name]["final_mode"] == "RUN", name
    late = {k: np.hypot(v["true_xe_std_late"], v["true_ye_std_late"]) for k, v in m.items()}
    assert late["paper"] < 0.01
    assert 0.03 < late["paper-sensors"] < 0.09
    assert late["paper-sensors-fused"] < 0.6 * late["paper-sensors"]


def test_raw_uwb_is_used_as_is_and_held_between_fixes(sensor_runs):
    r = sensor_runs["paper-sensors"]
    used = (r["sensor_flags"] & SF_UWB_USED) != 0
    assert used.sum() == pytest.approx(400, abs=2)          # 10 Hz over 40 s
    after = np.flatnonzero(used)[0]
    assert np.array_equal(r["meas_x"][after:], r["uwb_x"][after:])   # gain 1, no odometry
    # between fixes the measured position does not move
    moves = np.flatnonzero(np.diff(r["meas_x"][after:]) != 0) + after + 1
    assert np.all(used[moves])


def test_gyro_bias_is_calibrated_away(sensors_sc, sensor_runs):
    r = sensor_runs["paper-sensors"]
    assert not np.any(r["sensor_flags"] & SF_GYRO_CALIBRATING)   # calibrated before RUN
    # the gyro (true bias 0.8 deg/s) tracks the true rate within noise and quantisation
    err = r["gyro_rate"].astype(float) - r["omega"]
    assert abs(np.mean(err)) < np.radians(0.02)
    # the heading the loops see drifts only slowly from the truth
    dth = np.angle(np.exp(1j * (r["meas_theta"].astype(float) - r["theta"])))
    assert np.max(np.abs(dth)) < 0.02


def test_start_is_refused_until_the_gyro_is_calibrated(sensors_sc):
    cfg = replace(sensors_sc.controller, frontend=replace(sensors_sc.controller.frontend, gyro_calib_samples=5))
    raw = RawSensors(sensors_sc.sensors, cfg, [0], cfg.Ts)
    state = np.array([[2.41], [1.76], [0.0], [0.0], [0.0], [0.0], [0.0]])
    for ctrl in (Controller(cfg, sensors_sc.reference, "f32"), CoreController(cfg, sensors_sc.reference)):
        for k in range(5):
            ctrl.step(k, raw.frame(k, state), "raw")
            if k < 4:
                assert not ctrl.start()[0], type(ctrl).__name__
        assert ctrl.start()[0], type(ctrl).__name__
        raw = RawSensors(sensors_sc.sensors, cfg, [0], cfg.Ts)


def test_measured_state_use_needs_no_calibration(paper):
    assert Controller(paper.controller, paper.reference, "f32").start()[0]
    assert CoreController(paper.controller, paper.reference).start()[0]


def quiet_frame(k, enc=True, imu=True, uwb=False, mag=True, gyro=0, ranges=(3606, 5385, 6708)):   # at (3, 2)
    return {"enc_L": np.array([k % 65536], np.uint16), "enc_R": np.array([k % 65536], np.uint16),
            "enc_fresh": np.array([int(enc)], np.uint8),
            "gyro_zout_h": np.array([(gyro >> 8) & 0xFF], np.uint8), "gyro_zout_l": np.array([gyro & 0xFF], np.uint8),
            "imu_fresh": np.array([int(imu)], np.uint8),
            "mag_xl": np.array([100], np.uint8), "mag_xh": np.array([0], np.uint8),
            "mag_yl": np.array([0], np.uint8), "mag_yh": np.array([0], np.uint8), "mag_fresh": np.array([int(mag)], np.uint8),
            "uwb_range_mm0": np.array([ranges[0]], np.int32), "uwb_range_mm1": np.array([ranges[1]], np.int32),
            "uwb_range_mm2": np.array([ranges[2]], np.int32), "uwb_age_ms": np.array([0], np.uint16),
            "uwb_fresh": np.array([int(uwb)], np.uint8)}


@pytest.mark.parametrize("model", ["f32", "c"])
@pytest.mark.parametrize("sensor, timeout, fault", [
    ("enc", 0.05, Fault.STALE_ENCODER), ("imu", 0.05, Fault.STALE_IMU), ("uwb", 0.5, Fault.STALE_UWB),
    ("mag", 0.5, Fault.STALE_MAG)])
def test_a_stale_sensor_faults_after_its_timeout_with_outputs_zero(paper, model, sensor, timeout, fault):
    """Timeouts round to whole periods (0.05 s = 5 periods, 0.5 s = 50): the fault comes in
    the period whose age first exceeds them, and its outputs are zero. (The magnetometer
    with its heading in use: mag_gain 0.02.)"""
    f = replace(FrontEnd(), gyro_calib_samples=1, x0=3.0, y0=2.0, mag_gain=0.02 if sensor == "mag" else 0.0)
    cfg = replace(paper.controller, frontend=f, tau_max=5.0)
    ctrl = Controller(cfg, paper.reference, "f32") if model == "f32" else CoreController(cfg, paper.reference)
    ctrl.step(0, quiet_frame(0, uwb=True), "raw")
    assert ctrl.start()[0]
    periods = int(round(timeout / cfg.Ts))
    last = 0
    for k in range(1, 200):
        kw = {"enc": True, "imu": True, "uwb": k % 10 == 0, "mag": True}
        if k >= 20:
            kw[sensor] = False
        out = ctrl.step(k, quiet_frame(k, **kw), "raw")
        if out["mode"][0] == Mode.FAULT:
            break
        last = k
        assert out["tauL"][0] != 0.0 or out["tauR"][0] != 0.0
    fresh_until = 19 if sensor != "uwb" else 10 * (19 // 10)
    assert k == fresh_until + periods + 1, (k, fresh_until, periods)
    assert out["fault"][0] == fault
    assert out["tauL"][0] == 0.0 and out["dutyR"][0] == 0.0 and out["pwmL"][0] == 0
    assert last == k - 1


@pytest.mark.parametrize("model", ["f32", "c"])
def test_a_dead_magnetometer_is_no_fault_while_its_heading_is_unused(paper, model):
    f = replace(FrontEnd(), gyro_calib_samples=1, x0=3.0, y0=2.0, mag_gain=0.0)
    cfg = replace(paper.controller, frontend=f, tau_max=5.0)
    ctrl = Controller(cfg, paper.reference, "f32") if model == "f32" else CoreController(cfg, paper.reference)
    ctrl.step(0, quiet_frame(0, uwb=True), "raw")
    assert ctrl.start()[0]
    for k in range(1, 200):
        out = ctrl.step(k, quiet_frame(k, uwb=k % 10 == 0, mag=False), "raw")
        assert out["mode"][0] == Mode.RUN, (k, out["fault"][0])


def test_gyro_saturation_and_bad_ranges_are_flagged(paper):
    f = replace(FrontEnd(), gyro_calib_samples=1)
    cfg = replace(paper.controller, frontend=f)
    ctrl = Controller(cfg, paper.reference, "f32")
    out = ctrl.step(0, quiet_frame(0, gyro=0x8000), "raw")         # -32768
    assert out["sensor_flags"][0] & SF_GYRO_SATURATED
    out = ctrl.step(1, quiet_frame(1, uwb=True, ranges=(-5, 6000, 6000)), "raw")
    assert out["sensor_flags"][0] & SF_UWB_BAD_RANGE and not out["sensor_flags"][0] & SF_UWB_USED
    old = quiet_frame(2, uwb=True)
    old["uwb_age_ms"][:] = 500
    out = ctrl.step(2, old, "raw")
    assert out["sensor_flags"][0] & SF_UWB_TOO_OLD and not out["sensor_flags"][0] & SF_UWB_USED


def test_simulated_sensor_signatures(sensors_sc):
    cfg = sensors_sc.controller
    sim = replace(sensors_sc.sensors, uwb_noise_mm=0.0, gyro_noise_dps=0.0, gyro_bias_dps=0.0)
    raw = RawSensors(sim, cfg, [1], cfg.Ts)
    f = cfg.frontend
    # wheels turned so that the left counter passes 65535: it wraps
    phi = (65535 + 10) * 2 * np.pi / f.cpr
    state = np.array([[3.0], [4.0], [0.3], [0.0], [np.radians(600.0)], [phi], [-phi]])
    frames = [raw.frame(k, state) for k in range(30)]
    assert int(frames[0]["enc_L"][0]) == 9 and int(frames[0]["enc_R"][0]) == (-65545) % 65536
    # 600 deg/s is beyond the +-500 deg/s full scale: clipped at 32767
    assert (int(frames[0]["gyro_zout_h"][0]) << 8 | int(frames[0]["gyro_zout_l"][0])) == 32767
    # UWB: sampled every 10 periods, delivered 2 periods later with age 20 ms, exact here
    fresh = [k for k, fr in enumerate(frames) if fr["uwb_fresh"][0]]
    assert fresh == [2, 12, 22]
    assert int(frames[2]["uwb_age_ms"][0]) == 20
    want = [round(np.hypot(3.0 - ax, 4.0 - ay) * 1000) for ax, ay in f.anchors]
    assert [int(frames[2][f"uwb_range_mm{i}"][0]) for i in range(3)] == want


def test_sensor_noise_is_seeded(sensors_sc):
    a = run(sensors_sc, "f32", steps=200, seeds=[7]).robot(0)
    b = run(sensors_sc, "f32", steps=200, seeds=[7]).robot(0)
    c = run(sensors_sc, "f32", steps=200, seeds=[8]).robot(0)
    assert np.array_equal(a["meas_x"], b["meas_x"]) and not np.array_equal(a["meas_x"], c["meas_x"])


def test_each_sensor_draws_from_its_own_stream(sensors_sc):
    """Common random numbers: with the same seed, a UWB at 100 Hz instead of 10 Hz (more
    range draws) and with dropouts leaves every gyro, magnetometer and encoder sample as
    it was; another seed changes them. The plant state is replayed, not simulated, so
    only the sensors differ."""
    cfg = sensors_sc.controller
    base = replace(sensors_sc.sensors, mag_noise_lsb=2.0, enc_dropout=0.05, imu_dropout=0.05)
    rng = np.random.default_rng(5)
    states = [np.array([[2.0 + 0.01 * k], [1.0], [0.2], [0.3], [rng.normal()], [0.1 * k], [0.1 * k]])
              for k in range(300)]

    def frames(sim, seed):
        raw = RawSensors(sim, cfg, [seed], cfg.Ts)
        return [raw.frame(k, st) for k, st in enumerate(states)]
    a = frames(base, 7)
    b = frames(replace(base, uwb_rate=100.0, uwb_dropout=0.3), 7)
    c = frames(base, 8)
    kept = ("gyro_zout_h", "gyro_zout_l", "imu_fresh", "mag_xl", "mag_xh", "mag_yl", "mag_yh", "enc_fresh")
    for f in kept:
        assert all(np.array_equal(x[f], y[f]) for x, y in zip(a, b)), f
    assert sum(int(fr["uwb_fresh"][0]) for fr in b) > 2 * sum(int(fr["uwb_fresh"][0]) for fr in a)
    for f in ("gyro_zout_l", "mag_xl", "enc_fresh"):
        assert not all(np.array_equal(x[f], y[f]) for x, y in zip(a, c)), f


def test_batch_raw_runs_equal_scalar_runs(sensors_sc):
    plants = [sensors_sc.plant, replace(sensors_sc.plant, m=5.0)]
    batch = run(sensors_sc, "f32", plants=plants, steps=300, seeds=[3, 4])
    for i, p in enumerate(plants):
        one = run(sensors_sc, "f32", plants=[p], steps=300, seeds=[3 + i]).robot(0)
        for f in ("meas_x", "meas_theta", "tauL", "sensor_flags", "pwmR"):
            assert np.array_equal(batch.robot(i)[f], one[f]), (i, f)


def test_sensor_table_errors(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('[scenario]\nextends = "paper-sensors"\n[sensors]\nuwb_noise = 3\n')
    with pytest.raises(ScenarioError, match=r"\[sensors\] key 'uwb_noise' is unknown"):
        load_scenario(p)
    p.write_text('[scenario]\nextends = "paper-sensors"\n[sensors]\nkind = "lidar"\n')
    with pytest.raises(ScenarioError, match="sensors.kind = 'lidar'"):
        load_scenario(p)
    p.write_text('[scenario]\nextends = "paper-sensors"\n[controller.frontend]\nanchors = [[0, 0], [1, 0]]\n')
    with pytest.raises(ScenarioError, match="anchors' must be three"):
        load_scenario(p)
    p.write_text('[scenario]\nextends = "paper-sensors"\n[controller.frontend]\nanchors = [[0, 0], [1, 0], [2, 0]]\n')
    with pytest.raises(ScenarioError, match="not collinear"):
        load_scenario(p)
    p.write_text('[scenario]\nextends = "paper-sensors"\n[controller.frontend]\nodometry = 1\n')
    with pytest.raises(ScenarioError, match="odometry' must be true or false"):
        load_scenario(p)


# ---- raw frames, property-based --------------------------------------------------------

U16 = st.one_of(st.integers(0, 65535), st.sampled_from([0, 1, 32767, 32768, 65534, 65535]))
GYRO = st.one_of(st.integers(-32768, 32767), st.sampled_from([-32768, -32767, 32767, 32766, 0, -1]))
RANGE = st.one_of(st.integers(0, 12_000), st.sampled_from([-1, 0, 11_813, 11_814, 20_000, -2**31, 2**31 - 1]))


@st.composite
def raw_sequences(draw):
    n = draw(st.integers(3, 40))
    calib = draw(st.integers(1, 4))
    estimator = draw(st.sampled_from(["complementary", "ekf"]))
    f = replace(FrontEnd(), gyro_calib_samples=calib, estimator=estimator,
                odometry=True if estimator == "ekf" else draw(st.booleans()),
                uwb_gain=draw(st.sampled_from([1.0, 0.3])), mag_gain=draw(st.sampled_from([0.0, 0.1])),
                enc_sign_L=draw(st.sampled_from([1, -1])), gyro_full_scale=draw(st.sampled_from([250, 500, 2000])),
                x0=3.0, y0=2.0)
    frames = {k: [] for k in RAW_FIELDS}
    enc = [draw(U16), draw(U16)]
    small = st.integers(-40, 40)
    anchors = np.array(f.anchors)
    for _ in range(n):
        # counters mostly advance a little (crossing the wrap when they start near it), or jump
        for side in (0, 1):
            jump = draw(st.integers(0, 19)) == 0
            enc[side] = (enc[side] + draw(st.integers(-32767, 32767) if jump else small)) % 65536
        g = draw(st.one_of(st.integers(-300, 300), st.integers(-300, 300), GYRO)) & 0xFFFF
        # ranges mostly of a real position near the reference, sometimes anything
        px, py = 3.6 + draw(st.floats(-0.3, 0.3)), 2.0 + draw(st.floats(-0.3, 0.3))
        real = [int(round(np.hypot(px - ax, py - ay) * 1000)) for ax, ay in anchors]
        rng = draw(st.one_of(st.just(real), st.just(real), st.lists(RANGE, min_size=3, max_size=3)))
        values = {"enc_L": enc[0], "enc_R": enc[1], "enc_fresh": draw(st.sampled_from([1, 1, 1, 0])),
                  "gyro_zout_h": g >> 8, "gyro_zout_l": g & 0xFF, "imu_fresh": draw(st.sampled_from([1, 1, 0])),
                  "mag_xl": draw(st.integers(0, 255)), "mag_xh": draw(st.integers(0, 255)),
                  "mag_yl": draw(st.integers(0, 255)), "mag_yh": draw(st.integers(0, 255)),
                  "mag_fresh": draw(st.integers(0, 1)),
                  "uwb_range_mm0": rng[0], "uwb_range_mm1": rng[1], "uwb_range_mm2": rng[2],
                  "uwb_age_ms": draw(st.sampled_from([0, 20, 199, 200, 201, 65535])),
                  "uwb_fresh": draw(st.integers(0, 1))}
        for k, v in values.items():
            frames[k].append(v)
    types = {"enc_L": np.uint16, "enc_R": np.uint16, "uwb_age_ms": np.uint16,
             "uwb_range_mm0": np.int32, "uwb_range_mm1": np.int32, "uwb_range_mm2": np.int32}
    frames = {k: np.array(v, types.get(k, np.uint8)) for k, v in frames.items()}
    events = {draw(st.integers(1, n - 1)): "start" for _ in range(draw(st.integers(0, 3)))}
    return f, frames, events


@pytest.mark.slow
@given(data=st.data())
def test_random_raw_frames_are_bit_exact(data, paper):
    f, frames, events = data.draw(raw_sequences())
    cfg = replace(paper.controller, frontend=f, tau_max=data.draw(st.sampled_from([float("inf"), 4.0])),
                  pwm=replace(paper.controller.pwm, deadband=data.draw(st.sampled_from([0.0, 0.1]))),
                  safety=replace(paper.controller.safety, max_v_error=20.0, max_omega_error=50.0))   # the largest allowed
    note(f"frontend={f}\nevents={events}")
    n = len(frames["enc_L"])
    r = lockstep_frames(cfg, paper.reference, np.arange(n), frames, events=events, kind="raw")
    assert r.ok, str(r)
    event(f"ended: {'RUN' if r.run_steps and not r.last_fault else r.last_fault or 'IDLE'}")
    event(f"steps in RUN: {'none' if r.run_steps == 0 else 'under half' if 2 * r.run_steps < r.steps else 'half or more'}")


def test_raw_sensors_refuse_a_bad_sensor_model():
    from wmrtrack.sim.sensors import validate_sensor_sim
    assert validate_sensor_sim(SensorSim(kind="raw", uwb_dropout=1.0))
    assert validate_sensor_sim(SensorSim(kind="raw", uwb_rate=0.0))
    assert not validate_sensor_sim(SensorSim(kind="raw"))


@pytest.mark.parametrize("model", ["f32", "c"])
def test_magnetometer_corrects_a_wrong_initial_heading(sensors_sc, model):
    """Placed with a heading estimate 0.5 rad off, the complementary filter (gain 0.05 per
    sample) pulls the estimate to the magnetometer heading: 0.5 * 0.95^n."""
    f = replace(sensors_sc.controller.frontend, mag_gain=0.05, theta0=0.5, gyro_calib_samples=10)
    cfg = replace(sensors_sc.controller, frontend=f)
    sim = replace(sensors_sc.sensors, mag_noise_lsb=0.0, gyro_noise_dps=0.0)
    sc = replace(sensors_sc, controller=cfg, sensors=sim)
    r = run(sc, model, steps=150).robot(0)
    err = np.abs(np.angle(np.exp(1j * (r["meas_theta"].astype(float) - r["theta"]))))
    assert err[0] < 0.5 * 0.95 ** 10 + 0.01          # the calibration frames already corrected it
    assert err[100] < 0.01
    assert np.all(r["sensor_flags"] & 0x200)
