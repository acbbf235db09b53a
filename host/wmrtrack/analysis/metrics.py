"""Run metrics (design §10), from one robot's columns.

Tracking statistics use the rows in RUN. ``*_rms`` is the root mean square and
``*_std`` the standard deviation (Table 2 of the paper reports standard deviations),
over the whole run and after the transient (t > ``transient``, 20 s by default) of the
global errors xe, ye and the wrapped heading error thetae, as the controller saw them
(against its measurements), and the same standard deviations against the true plant
state (``true_*``: they differ when the state comes through sensors). Effort is
sum(tauL^2 + tauR^2) Ts; total variation sums |delta| of both wheels over consecutive
steps (chattering); ESO peaking is max |dhat| of each channel in the first second.
"""

from __future__ import annotations

import math

import numpy as np

from ..golden.controller import Mode
from ..golden.frontend import SF_EST_RESTART, SF_EST_STARTING
from ..numerics import wrap_f64
from .runio import FAULT_NAMES, MODE_NAMES

ERRORS = ("xe", "ye", "thetae")


def _stats(a: np.ndarray, windows: tuple[np.ndarray, ...]) -> list[tuple[list, list]]:
    """Per robot (columns of a, shape (steps, N)): the RMS and the standard deviation over
    the rows of each window (a mask as ``_windows`` gives it), None for an empty window.
    Reduced along each robot's own contiguous row (after a transpose), so a robot's
    figures do not depend on the batch it is in."""
    a = np.ascontiguousarray(a.T)
    out = []
    for w in windows:
        count = w.sum(axis=1)
        safe = np.maximum(count, 1)
        kept = np.where(w, a, 0.0)
        rms = np.sqrt(np.sum(kept * kept, axis=1) / safe)
        mean = np.sum(kept, axis=1) / safe
        dev = np.where(w, a - mean[:, None], 0.0)
        std = np.sqrt(np.sum(dev * dev, axis=1) / safe)
        out.append((_none_where(rms.tolist(), count == 0), _none_where(std.tolist(), count == 0)))
    return out


def _none_where(values: list, empty: np.ndarray) -> list:
    """values with None where ``empty`` (robots whose window holds no row)."""
    for j in np.flatnonzero(empty).tolist():
        values[j] = None
    return values


def _windows(*masks: np.ndarray) -> tuple[np.ndarray, ...]:
    """Masks of shape (steps, N) as _stats takes them: transposed, contiguous (once for
    every array reduced over them)."""
    return tuple(np.ascontiguousarray(m.T) for m in masks)


def true_errors(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """xe, ye and the wrapped thetae against the true plant state, in float64."""
    return {"xe": np.asarray(cols["xr"], float) - np.asarray(cols["x"], float),
            "ye": np.asarray(cols["yr"], float) - np.asarray(cols["y"], float),
            "thetae": wrap_f64(np.asarray(cols["thetar"], float) - np.asarray(cols["theta"], float))}


def robot_frame_errors(cols: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The true position error in the robot's frame, float64: along the track (ex > 0:
    the robot is behind its reference) and lateral (ey > 0: the reference is to its left)."""
    err = true_errors(cols)
    th = np.asarray(cols["theta"], float)
    return (np.cos(th) * err["xe"] + np.sin(th) * err["ye"], -np.sin(th) * err["xe"] + np.cos(th) * err["ye"])


def moving_mean(a: np.ndarray, n: int) -> np.ndarray:
    """The centred mean over ``n`` samples (fewer at the ends), NaN-free input or not:
    a NaN sample is left out of every window it falls in."""
    a = np.asarray(a, float)
    n = max(1, int(n))
    ok = np.isfinite(a)
    csum = np.concatenate([[0.0], np.cumsum(np.where(ok, a, 0.0))])
    ccount = np.concatenate([[0], np.cumsum(ok)])
    start = np.arange(len(a)) - n // 2
    lo, hi = np.clip(start, 0, len(a)), np.clip(start + n, 0, len(a))
    count = ccount[hi] - ccount[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (csum[hi] - csum[lo]) / count, np.nan)


#: the recovery after a disturbance: the error smoothed over this long, the steady error
#: measured over this long before it, and "recovered" within this many times that
RECOVERY_SMOOTHING_S, RECOVERY_BEFORE_S, RECOVERY_FACTOR = 1.0, 5.0, 2.0


def recovery_times(err: np.ndarray, running: np.ndarray, t: np.ndarray, at: float) -> list:
    """Per robot (columns of ``err``, the true position error's magnitude): seconds from
    ``at`` until the error, smoothed over RECOVERY_SMOOTHING_S, is back within
    RECOVERY_FACTOR times its mean over the RECOVERY_BEFORE_S before ``at`` for good (0:
    it never left; the time to the run's end: it never came back). None without a
    steady window or without steps after ``at``."""
    Ts = float(t[1] - t[0]) if len(t) > 1 else 1.0
    n_smooth = max(1, int(round(RECOVERY_SMOOTHING_S / Ts)))
    out = []
    for j in range(err.shape[1]):
        e = np.where(running[:, j], err[:, j], np.nan)
        before = running[:, j] & (t >= at - RECOVERY_BEFORE_S) & (t < at)
        after = running[:, j] & (t >= at)
        if not before.any() or not after.any():
            out.append(None)
            continue
        steady = float(np.mean(e[before]))
        smooth = moving_mean(e, n_smooth)
        over = np.flatnonzero(after & (smooth > RECOVERY_FACTOR * steady))
        out.append(0.0 if not len(over) else float(t[over[-1]] + Ts - at))
    return out


def batch_metrics(cols: dict[str, np.ndarray], transient: float = 20.0,
                  disturbed_at: float | None = None) -> list[dict[str, object]]:
    """Metrics of every robot of a batch, vectorised over (steps, robots): ``cols`` as
    a closed-loop Record holds them (arrays (steps, N), ``t`` (steps,), mode and fault
    as their integer codes). ``disturbed_at`` (s, the scenario's first disturbance in
    time: sim/events.py disturbed_at) adds the recovery after it."""
    mode = np.asarray(cols["mode"])
    n = mode.shape[1]
    running = mode == int(Mode.RUN)
    t = np.asarray(cols["t"], float)
    Ts = float(t[1] - t[0]) if len(t) > 1 else float("nan")
    columns: dict[str, list] = {}             # metric -> one value per robot, made into a dict per robot last

    def put(key, values):
        columns[key] = list(values)

    late = running & (t > transient)[:, None]
    windows = _windows(running, late)
    for e in ERRORS:
        (rms, std), (rms_late, std_late) = _stats(np.asarray(cols[e], float), windows)
        put(f"{e}_rms", rms)
        put(f"{e}_std", std)
        put(f"{e}_rms_late", rms_late)
        put(f"{e}_std_late", std_late)
    # against the true plant state (the controller's errors use its measurements)
    true = true_errors(cols)
    for e in ERRORS:
        (_, std), (_, std_late) = _stats(true[e], windows)
        put(f"true_{e}_std", std)
        put(f"true_{e}_std_late", std_late)
    # the late position error as one number, sqrt(sx^2 + sy^2) of the true errors
    put("true_pos_std_late", [None if sx is None else math.hypot(sx, sy)
                              for sx, sy in zip(columns["true_xe_std_late"], columns["true_ye_std_late"])])
    # the late true error in the robot's frame, mean: along the track (> 0 behind the
    # reference) and lateral (> 0 the reference to the left): the offsets the report reads
    th = np.asarray(cols["theta"], float)
    cth, sth = np.cos(th), np.sin(th)
    along = cth * true["xe"] + sth * true["ye"]
    lateral = -sth * true["xe"] + cth * true["ye"]
    for name, a in (("along_late_mean", along), ("lateral_late_mean", lateral)):
        count = late.sum(axis=0)
        put(name, [None if c == 0 else float(v) for c, v in zip(count, np.where(late, a, 0.0).sum(axis=0)
                                                               / np.maximum(count, 1))])
    put("recovery_s", recovery_times(np.hypot(true["xe"], true["ye"]), running, t, disturbed_at)
        if disturbed_at is not None else [None] * n)
    # the pose estimate's own error (what the controller believes against the truth);
    # None where the columns hold no measured pose
    if all(k in cols for k in ("meas_x", "meas_y", "meas_theta")):
        est_pos = np.hypot(np.asarray(cols["meas_x"], float) - np.asarray(cols["x"], float),
                           np.asarray(cols["meas_y"], float) - np.asarray(cols["y"], float))
        est_theta = wrap_f64(np.asarray(cols["meas_theta"], float) - np.asarray(cols["theta"], float))
        put("est_pos_rms_late", _stats(est_pos, windows[1:])[0][0])
        put("est_theta_rms_late", _stats(est_theta, windows[1:])[0][0])
    else:
        put("est_pos_rms_late", [None] * n)
        put("est_theta_rms_late", [None] * n)
    # the EKF's start (golden/frontend.py): how long in RUN the outer loop held the
    # reference while the estimate was starting, and how often the filter started again
    flags = np.asarray(cols["sensor_flags"]).astype(np.int64) if "sensor_flags" in cols else np.zeros_like(mode, np.int64)
    held = np.count_nonzero(running & ((flags & SF_EST_STARTING) != 0), axis=0)
    put("est_starting_s", [float(v) * Ts if v else 0.0 for v in held])
    put("est_restarts", [int(v) for v in np.count_nonzero(running & ((flags & SF_EST_RESTART) != 0), axis=0)])
    tau = np.stack([np.asarray(cols["tauL"], float).T, np.asarray(cols["tauR"], float).T], axis=1)  # (N, 2, steps)
    duty = np.stack([np.asarray(cols["dutyL"], float).T, np.asarray(cols["dutyR"], float).T], axis=1)
    steps = tau.shape[2]
    put("peak_tau", np.max(np.abs(tau).reshape(n, -1), axis=1).tolist() if steps else [0.0] * n)
    put("effort", [float(v) * Ts for v in np.sum((tau * tau).reshape(n, -1), axis=1)])
    put("tau_tv", np.sum(np.abs(np.diff(tau, axis=2)).reshape(n, -1), axis=1).tolist())
    # per second of the run (steps x Ts), so runs of any length compare: one unit, 1/s, everywhere
    put("duty_tv", [float(v) / (steps * Ts) if steps else 0.0
                    for v in np.sum(np.abs(np.diff(duty, axis=2)).reshape(n, -1), axis=1)])
    first = running & (t <= 1.0)[:, None]
    seen = first.any(axis=0)
    for ch in ("v", "w"):
        d = np.abs(np.asarray(cols[f"{ch}_dhat"], float))
        peak = np.max(np.where(first, d, -1.0), axis=0) if steps else np.full(n, -1.0)
        put(f"eso_peak_{ch}", [float(v) if f else None for v, f in zip(peak, seen)])
    faulted = mode == int(Mode.FAULT)
    put("final_mode", [MODE_NAMES[v] for v in mode[-1].tolist()])
    put("fault", [FAULT_NAMES[v] for v in np.asarray(cols["fault"])[-1].tolist()])
    put("fault_time", [float(t[i]) if f else None
                       for f, i in zip(faulted.any(axis=0).tolist(), np.argmax(faulted, axis=0).tolist())])
    put("steps", [int(len(t))] * n)
    keys = list(columns)
    return [dict(zip(keys, row)) for row in zip(*columns.values())] if n else []


def run_metrics(cols: dict[str, np.ndarray], transient: float = 20.0,
                disturbed_at: float | None = None) -> dict[str, object]:
    """Metrics of one robot's columns, with mode and fault as names (``with_mode_names``):
    batch_metrics of a batch of one."""
    codes = {name: code for code, name in MODE_NAMES.items()}
    faults = {name: code for code, name in FAULT_NAMES.items()}
    batch = {k: (np.asarray(v)[:, None] if k != "t" else np.asarray(v)) for k, v in cols.items()
             if k not in ("mode", "fault")}
    batch["mode"] = np.array([codes[str(x)] for x in cols["mode"]])[:, None]
    batch["fault"] = np.array([faults[str(x)] for x in cols["fault"]])[:, None]
    return batch_metrics(batch, transient, disturbed_at)[0]


#: (key, label, unit) in the order tables print them
TABLE = (
    ("xe_rms", "xe RMS", "m"), ("xe_std", "xe std", "m"),
    ("ye_rms", "ye RMS", "m"), ("ye_std", "ye std", "m"),
    ("thetae_rms", "thetae RMS", "rad"), ("thetae_std", "thetae std", "rad"),
    ("xe_rms_late", "xe RMS t>20s", "m"), ("xe_std_late", "xe std t>20s", "m"),
    ("ye_rms_late", "ye RMS t>20s", "m"), ("ye_std_late", "ye std t>20s", "m"),
    ("thetae_rms_late", "thetae RMS t>20s", "rad"), ("thetae_std_late", "thetae std t>20s", "rad"),
    ("true_xe_std", "true xe std", "m"), ("true_ye_std", "true ye std", "m"),
    ("true_thetae_std", "true thetae std", "rad"), ("true_xe_std_late", "true xe std t>20s", "m"),
    ("true_ye_std_late", "true ye std t>20s", "m"), ("true_thetae_std_late", "true thetae std t>20s", "rad"),
    ("true_pos_std_late", "true position error t>20s", "m"),
    ("along_late_mean", "true along-track offset t>20s (mean)", "m"),
    ("lateral_late_mean", "true lateral offset t>20s (mean)", "m"),
    ("recovery_s", "recovery after the disturbance (2x steady error)", "s"),
    ("est_pos_rms_late", "estimate position error RMS t>20s", "m"),
    ("est_theta_rms_late", "estimate heading error RMS t>20s", "rad"),
    ("est_starting_s", "estimate starting (reference held)", "s"), ("est_restarts", "estimate restarts", ""),
    ("peak_tau", "peak |tau|", "N m"), ("effort", "effort sum tau^2 Ts", "N^2 m^2 s"),
    ("tau_tv", "torque total variation", "N m"), ("duty_tv", "duty total variation per s", "1/s"),
    ("eso_peak_v", "ESO peak |dhat_v| t<=1s", "m/s^2"), ("eso_peak_w", "ESO peak |dhat_w| t<=1s", "rad/s^2"),
    ("steps", "steps", ""), ("final_mode", "final mode", ""), ("fault", "fault", ""),
    ("fault_time", "fault at", "s"),
)


def format_table(named: dict[str, dict[str, object]], transient: float = 20.0) -> str:
    """A text table, one column per run; ``transient`` is the late window's start the
    metrics were computed with (it labels the late rows)."""
    def cell(v) -> str:
        if v is None or v == "":
            return "-"
        if isinstance(v, float):
            return f"{v:.6g}"
        return str(v)
    names = list(named)
    label_w = max(len(f"{lab} [{u}]" if u else lab) for _, lab, u in TABLE)
    col_w = max([12] + [len(n) for n in names])
    lines = [" " * label_w + "  " + "  ".join(n.rjust(col_w) for n in names)]
    for key, lab, unit in TABLE:
        lab = lab.replace("t>20s", f"t>{transient:g}s")
        label = f"{lab} [{unit}]" if unit else lab
        lines.append(label.ljust(label_w) + "  " + "  ".join(cell(named[n][key]).rjust(col_w) for n in names))
    return "\n".join(lines)
