"""Run metrics (design §10) on arrays whose answers are known by hand."""

import math

import numpy as np
import pytest

from wmrtrack.analysis.metrics import run_metrics


def columns(xe, ye=None, thetae=None, mode=None, Ts=0.01, tau=None, duty=None, dhat=None):
    n = len(xe)
    z = np.zeros(n)
    cols = {"t": np.arange(n) * Ts, "xe": np.asarray(xe, float),
            "ye": np.asarray(ye if ye is not None else z, float),
            "thetae": np.asarray(thetae if thetae is not None else z, float),
            "mode": np.array(mode if mode is not None else ["RUN"] * n), "fault": np.array([""] * n),
            "x": z, "y": z, "theta": z, "xr": np.asarray(xe, float), "yr": z, "thetar": z,
            "tauL": np.asarray(tau if tau is not None else z, float), "tauR": z,
            "dutyL": np.asarray(duty if duty is not None else z, float), "dutyR": z,
            "v_dhat": np.asarray(dhat if dhat is not None else z, float), "w_dhat": z}
    return cols


def test_rms_and_std_of_known_arrays():
    """xe = 1, -1, 3, -3: RMS sqrt(5) (the mean of |e| would be 2), std sqrt(5) (mean 0);
    ye = 2, 2, 2, 2: RMS 2, std 0; thetae = 0, 1, 2, 3: RMS sqrt(3.5), std sqrt(1.25)."""
    m = run_metrics(columns([1, -1, 3, -3], ye=[2, 2, 2, 2], thetae=[0, 1, 2, 3]))
    assert m["xe_rms"] == pytest.approx(math.sqrt(5), rel=1e-15)
    assert m["xe_std"] == pytest.approx(math.sqrt(5), rel=1e-15)
    assert m["ye_rms"] == pytest.approx(2.0, rel=1e-15)
    assert m["ye_std"] == 0.0
    assert m["thetae_rms"] == pytest.approx(math.sqrt(3.5), rel=1e-15)
    assert m["thetae_std"] == pytest.approx(math.sqrt(1.25), rel=1e-15)
    assert m["true_xe_std"] == pytest.approx(math.sqrt(5), rel=1e-15)   # xr - x = xe here


def test_the_estimate_error_is_the_measured_pose_against_the_true_one():
    """meas - true: (3, 4) m off in position is 5 m, a heading of pi - 0.1 against
    -pi + 0.1 is 0.2 rad off (wrapped), RMS over the late rows; no measured pose: None."""
    cols = columns([0.0, 0.0, 0.0, 0.0], Ts=1.0)
    assert run_metrics(cols, transient=1.5)["est_pos_rms_late"] is None
    cols.update(meas_x=np.array([9.0, 9.0, 3.0, 3.0]), meas_y=np.array([9.0, 9.0, 4.0, -4.0]),
                meas_theta=np.array([0.0, 0.0, math.pi - 0.1, math.pi - 0.1]))
    cols["theta"] = np.array([0.0, 0.0, -math.pi + 0.1, -math.pi + 0.1])
    m = run_metrics(cols, transient=1.5)                                # t = 2, 3 only
    assert m["est_pos_rms_late"] == pytest.approx(5.0, rel=1e-15)
    assert m["est_theta_rms_late"] == pytest.approx(0.2, rel=1e-12)


def test_only_rows_in_run_count_and_the_late_window_starts_after_the_transient():
    xe = [100.0, 1.0, -1.0, 5.0, -5.0]
    m = run_metrics(columns(xe, mode=["IDLE", "RUN", "RUN", "RUN", "RUN"], Ts=1.0), transient=2.5)
    assert m["xe_rms"] == pytest.approx(math.sqrt((1 + 1 + 25 + 25) / 4), rel=1e-15)
    assert m["xe_rms_late"] == pytest.approx(5.0, rel=1e-15)            # t = 3, 4 only
    assert m["xe_std_late"] == pytest.approx(5.0, rel=1e-15)


def test_effort_total_variation_and_eso_peak_of_known_arrays():
    tau = [1.0, -2.0, 2.0, 0.0]
    m = run_metrics(columns([0, 0, 0, 0], tau=tau, duty=[0.1, 0.3, -0.1, -0.1], dhat=[0.5, -3.0, 9.0, 11.0], Ts=0.5))
    assert m["peak_tau"] == 2.0
    assert m["effort"] == pytest.approx((1 + 4 + 4 + 0) * 0.5, rel=1e-15)
    assert m["tau_tv"] == pytest.approx(3 + 4 + 2, rel=1e-15)
    assert m["duty_tv"] == pytest.approx((0.2 + 0.4 + 0.0) / (4 * 0.5), rel=1e-12)     # per second of run
    assert m["eso_peak_v"] == 9.0               # t = 0, 0.5, 1.0 are the first second; 1.5 is not


def test_robot_frame_errors_of_known_poses():
    """A robot at the origin facing +y (theta = pi/2), its reference 3 m ahead and 4 m to
    its right: along-track +3 (behind), lateral -4 (the reference is to the right)."""
    from wmrtrack.analysis.metrics import robot_frame_errors
    cols = {"x": np.array([0.0]), "y": np.array([0.0]), "theta": np.array([math.pi / 2]),
            "xr": np.array([4.0]), "yr": np.array([3.0]), "thetar": np.array([math.pi / 2])}
    along, lateral = robot_frame_errors(cols)
    assert along[0] == pytest.approx(3.0, abs=1e-15) and lateral[0] == pytest.approx(-4.0, abs=1e-15)


def test_moving_mean_of_a_known_array():
    from wmrtrack.analysis.metrics import moving_mean
    a = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    # centred windows of 3, two samples at either end
    assert moving_mean(a, 3).tolist() == [1.5, 2.0, 3.0, 4.0, 5.0, 5.5]
    assert moving_mean(a, 1).tolist() == a.tolist()
    with_nan = np.array([1.0, np.nan, 3.0])
    assert moving_mean(with_nan, 3).tolist() == [1.0, 2.0, 3.0]


def test_the_recovery_is_the_time_the_smoothed_error_takes_to_come_back_within_twice_its_steady_value():
    """A synthetic error: 2 mm steady, a disturbance at 10 s that lifts it to 30 mm and lets
    it fall linearly to 2 mm by 13 s. The 1 s moving mean stays above 4 mm (twice the
    steady 2 mm) until 0.5 s after the error itself passes 4 mm on the way down, counted
    here directly from the definition; a robot that never leaves gets 0, one that never
    comes back the time to the end."""
    from wmrtrack.analysis.metrics import moving_mean, recovery_times
    Ts = 0.01
    t = np.arange(2000) * Ts
    e = np.full(len(t), 0.002)
    hit = (t >= 10.0) & (t < 13.0)
    e[hit] = 0.030 - (0.028 / 3.0) * (t[hit] - 10.0)
    never = np.full(len(t), 0.002)
    stays = np.where(t >= 10.0, 0.05, 0.002)
    err = np.stack([e, never, stays], axis=1)
    running = np.ones_like(err, bool)
    got = recovery_times(err, running, t, 10.0)
    smooth = moving_mean(e, 100)
    last_over = t[np.flatnonzero((t >= 10.0) & (smooth > 2 * 0.002))[-1]]
    assert got[0] == pytest.approx(last_over + Ts - 10.0)
    assert 2.5 < got[0] < 3.5
    assert got[1] == 0.0
    assert got[2] == pytest.approx(t[-1] + Ts - 10.0)
    assert recovery_times(err, running, t, 0.0) == [None, None, None]      # nothing before it
