"""The EKF pose estimate of the front-end (estimator = "ekf", golden/frontend.py): what it
is for, shown on synthetic frames whose truth is known exactly, and its refusals.

The robot drives straight along +x from (3, 2) at 5 encoder counts per wheel and period
(0.151 m/s; 40 s end at x = 9 m, inside the anchors' reach), so odometry is exact but for float rounding; UWB ranges are those of the
true position at the time they were measured, rounded to mm. Bit-exactness of golden
float32 against the C core is in test_lockstep (field) and test_sensors (random raw
frames with either estimator)."""

from dataclasses import replace

import numpy as np
import pytest

from wmrtrack.config import EKF_HISTORY, ConfigError, FrontEnd, validate_controller
from wmrtrack.sil import CoreController, first_broken, load
from wmrtrack.golden.frontend import RAW_FIELDS, SF_UWB_OUTLIER, SF_UWB_USED
from wmrtrack.golden.frontend import FrontEnd as GoldenFrontEnd
from wmrtrack.numerics import numerics

START = (3.0, 2.0)
COUNTS = 5                                    # per wheel and period (0.151 m/s)
METRES_PER_COUNT = 2.0 * np.pi * 0.0635 / 1320
LSB_RAD = np.pi / 180.0 / 65.5                # one gyro LSB at 500 deg/s full scale, rad/s


def ekf(**kw) -> FrontEnd:
    """The EKF started from the true pose (its start from UWB: test_estimator_start)."""
    kw = {"ekf_start": "prior", "x0": START[0], "y0": START[1], **kw}
    return replace(FrontEnd(), estimator="ekf", odometry=True, gyro_calib_samples=1, **kw)


def true_x(k: int) -> float:
    return START[0] + k * COUNTS * METRES_PER_COUNT


def ranges_mm(x: float, y: float, anchors) -> list[int]:
    return [int(round(np.hypot(x - ax, y - ay) * 1000.0)) for ax, ay in anchors]


def frame(k: int, f: FrontEnd, gyro: int = 0, fix=None, age_ms: int = 0) -> dict[str, np.ndarray]:
    """Frame k of the straight drive; ``fix`` the (x, y) the UWB ranges are of, or None."""
    g = gyro & 0xFFFF
    r = ranges_mm(*fix, f.anchors) if fix is not None else [0, 0, 0]
    values = {"enc_L": (k * COUNTS) % 65536, "enc_R": (k * COUNTS) % 65536, "enc_fresh": 1,
              "gyro_zout_h": g >> 8, "gyro_zout_l": g & 0xFF, "imu_fresh": 1,
              "mag_xl": 0, "mag_xh": 0, "mag_yl": 0, "mag_yh": 0, "mag_fresh": 0,
              "uwb_range_mm0": r[0], "uwb_range_mm1": r[1], "uwb_range_mm2": r[2],
              "uwb_age_ms": age_ms, "uwb_fresh": int(fix is not None)}
    types = {"enc_L": np.uint16, "enc_R": np.uint16, "uwb_age_ms": np.uint16,
             "uwb_range_mm0": np.int32, "uwb_range_mm1": np.int32, "uwb_range_mm2": np.int32}
    return {name: np.array([values[name]], types.get(name, np.uint8)) for name in RAW_FIELDS}


def drive(f: FrontEnd, steps: int, paper, mode: str = "f64", gyro: int = 0, delay: int = 0, age_ms=None,
          bad_fix_at=(), every: int = 10):
    """Run the front-end over the straight drive: fixes every ``every`` periods, measured
    ``delay`` periods before the frame that carries them and reported ``age_ms`` old (the
    truth, 10 ms a period, unless given); the first sample calibrates the gyro at 0 and
    ``gyro`` LSB is the bias after it. ``bad_fix_at``: periods whose fix is 1 m off."""
    cfg = replace(paper.controller, frontend=f)
    fe = GoldenFrontEnd(cfg, numerics(mode), 1)
    rows = []
    for k in range(steps):
        fix = None
        if k % every == 0 and k >= delay:
            fix = (true_x(k - delay) + (1.0 if k in bad_fix_at else 0.0), START[1])
        meas, sensors = fe.process(frame(k, f, gyro=0 if k == 0 else gyro, fix=fix,
                                         age_ms=10 * delay if age_ms is None else age_ms))
        rows.append({"k": k, "x": float(meas["x"][0]), "y": float(meas["y"][0]), "theta": float(meas["theta"][0]),
                     "flags": int(sensors["sensor_flags"][0]), "stale_uwb": bool(sensors["stale"]["uwb"][0]),
                     "gyro_rate": float(sensors["gyro_rate"][0])})
    return fe, rows


def position_error(rows, after: int = 0) -> float:
    """Largest |estimate - truth| of x and y after period ``after``, m."""
    return max(max(abs(r["x"] - true_x(r["k"])), abs(r["y"] - START[1])) for r in rows if r["k"] >= after)


def test_a_delayed_fix_is_placed_at_the_time_it_was_measured(paper):
    """Fixes 20 ms old: told their age, the estimate stays within 0.5 mm of the truth
    after 5 s (measured 0.17 mm, the ranges' mm rounding); told they are new, it lags by
    the distance driven in 20 ms, 3.0 mm (measured 3.04 mm)."""
    _, told = drive(ekf(), 1500, paper, delay=2)
    _, untold = drive(ekf(), 1500, paper, delay=2, age_ms=0)
    assert position_error(told, after=500) < 5e-4, position_error(told, after=500)
    assert position_error(untold, after=500) > 2e-3, position_error(untold, after=500)


@pytest.mark.slow
def test_the_gyro_bias_left_by_the_calibration_is_estimated(paper):
    """3 LSB of bias after the calibration (0.80 mrad/s): over 40 s of driving the plain
    integration of the complementary estimator drifts 32 mrad; the EKF's bias estimate
    converges to within 10 % (measured 1.9 %) and its heading error over the last 10 s
    stays under 1.5 mrad (measured 0.86 mrad at 30 s, falling; the fixes' 5 cm noise model
    makes the filter slow to trust them at 0.15 m/s)."""
    bias = 3 * LSB_RAD
    fe, rows = drive(ekf(), 4000, paper, gyro=3)
    assert abs(fe.gbias[0] - bias) < 0.1 * bias, (fe.gbias[0], bias)
    assert max(abs(r["theta"]) for r in rows if r["k"] >= 3000) < 1.5e-3
    assert abs(rows[-1]["gyro_rate"]) < 0.1 * bias               # the output is the bias-corrected rate
    _, plain = drive(replace(ekf(), estimator="complementary"), 4000, paper, gyro=3)
    assert abs(plain[-1]["theta"] - 4000 * 0.01 * bias) < 0.05 * 4000 * 0.01 * bias


def test_an_outlier_is_flagged_and_changes_nothing(paper):
    """A fix 1 m off (its ranges consistent: a multipath fix, not a broken one) fails
    the innovation gate: flagged uwb_outlier, not used, and the state after it is bit for
    bit the state of a run in which that fix never came; the next fixes are used."""
    fe_bad, rows = drive(ekf(), 201, paper, bad_fix_at=(200,))
    assert rows[200]["flags"] & SF_UWB_OUTLIER and not rows[200]["flags"] & SF_UWB_USED
    assert all(r["flags"] & SF_UWB_USED for r in rows[:200] if r["k"] % 10 == 0)
    gap = GoldenFrontEnd(replace(paper.controller, frontend=ekf()), numerics("f64"), 1)
    for k in range(201):
        gap.process(frame(k, ekf(), fix=(true_x(k), START[1]) if k % 10 == 0 and k != 200 else None))
    for name in ("x", "y", "theta", "gbias"):
        assert np.array_equal(getattr(fe_bad, name).view(np.uint64), getattr(gap, name).view(np.uint64)), name
    for e, v in fe_bad.P.items():
        assert np.array_equal(v.view(np.uint64), gap.P[e].view(np.uint64)), e
    _, later = drive(ekf(), 260, paper, bad_fix_at=(200,))
    assert all(r["flags"] & SF_UWB_USED for r in later[201:] if r["k"] % 10 == 0)


def test_without_restarts_a_position_that_jumps_is_refused_until_the_uwb_timeout(paper):
    """ekf_reinit_after = 0 (never restart): a robot carried 1 m (or anchors moved), every
    later fix fails the gate, none is used, and after uwb_timeout (0.5 s) the front-end
    reports UWB stale, which faults a running controller with its outputs zero
    (test_sensors). The estimate never jumps. (With restarts: test_estimator_start.)"""
    _, rows = drive(ekf(ekf_reinit_after=0), 400, paper, bad_fix_at=tuple(range(200, 400)))
    refused = [r for r in rows if r["k"] >= 200 and r["k"] % 10 == 0]
    assert all(r["flags"] & SF_UWB_OUTLIER for r in refused)
    stale = [r["k"] for r in rows if r["stale_uwb"]]
    assert stale and stale[0] == 190 + 50 + 1, stale[:3]    # last fix used at 190; 50 periods
    assert position_error(rows) < 1e-3


def test_ekf_in_float32_and_c_agree_bit_for_bit_on_the_drive(paper):
    """The synthetic drive with bias, delay and an outlier through MIL-f32 and the C core."""
    from wmrtrack.harness.lockstep import lockstep_frames
    f = ekf()
    frames = [frame(k, f, gyro=0 if k == 0 else 3,
                    fix=(true_x(k - 2) + (1.0 if k == 300 else 0.0), START[1]) if k % 10 == 0 and k >= 2 else None,
                    age_ms=20) for k in range(600)]
    stacked = {name: np.concatenate([fr[name] for fr in frames]) for name in RAW_FIELDS}
    cfg = replace(paper.controller, frontend=f)
    r = lockstep_frames(cfg, paper.reference, np.arange(600), stacked, kind="raw")
    assert r.ok, str(r)


@pytest.mark.parametrize("change, name", [
    ({"estimator": "kalman"}, "frontend.estimator"),
    ({"odometry": False}, "frontend.odometry"),
    ({"ekf_uwb_sd": 0.0}, "frontend.ekf_uwb_sd"),
    ({"ekf_speed_sd": float("nan")}, "frontend.ekf_speed_sd"),
    ({"ekf_gyro_sd": -1.0}, "frontend.ekf_gyro_sd"),
    ({"ekf_bias_walk": 101.0}, "frontend.ekf_bias_walk"),
    ({"ekf_gate": 2e6}, "frontend.ekf_gate"),
    ({"ekf_pos0_sd": float("inf")}, "frontend.ekf_pos0_sd"),
    ({"ekf_theta0_sd": 0.0}, "frontend.ekf_theta0_sd"),
    ({"ekf_bias0_sd": 0.0}, "frontend.ekf_bias0_sd"),
    ({"uwb_max_age": 0.32}, "frontend.uwb_max_age"),        # 32 periods: beyond the history
    ({"ekf_start": "magnetometer"}, "frontend.ekf_start"),
    ({"ekf_heading_baseline": 0.005}, "frontend.ekf_heading_baseline"),
    ({"ekf_heading_baseline": float("nan")}, "frontend.ekf_heading_baseline"),
    ({"ekf_ready_theta_sd": 0.0}, "frontend.ekf_ready_theta_sd"),
    ({"ekf_ready_theta_sd": 4.0}, "frontend.ekf_ready_theta_sd"),
    ({"ekf_reinit_after": 1001}, "frontend.ekf_reinit_after"),
    ({"ekf_mag_sd": 0.0}, "frontend.ekf_mag_sd"),
])
def test_ekf_parameters_are_refused_by_name_in_python_and_c(paper, change, name):
    f = replace(ekf(), **change)
    cfg = replace(paper.controller, frontend=f)
    with pytest.raises(ConfigError, match=name.replace(".", r"\.") + " = "):
        validate_controller(cfg)
    assert first_broken(load(), cfg, paper.reference) == name
    with pytest.raises(ConfigError, match=name):
        CoreController(cfg, paper.reference)


def test_the_history_bounds_the_age_a_fix_may_have(paper):
    """uwb_max_age up to 31 periods is accepted with the EKF (0.31 s at Ts = 0.01); the
    complementary estimator needs no history and takes the general bound (5 s)."""
    ffi = load().ffi
    ring = dict(ffi.typeof("wmr_frontend_t").fields)["hist_dx"].type
    assert EKF_HISTORY == ring.length == 32               # one history, the C ring its size
    validate_controller(replace(paper.controller, frontend=replace(ekf(), uwb_max_age=0.31)))
    validate_controller(replace(paper.controller, frontend=replace(ekf(), estimator="complementary",
                                                                    odometry=False, uwb_max_age=2.0)))
