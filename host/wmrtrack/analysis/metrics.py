"""Run metrics (SPEC §10), from one robot's columns.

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

import numpy as np

from ..golden.numerics import wrap_f64

ERRORS = ("xe", "ye", "thetae")


def _stats(a: np.ndarray) -> tuple[float | None, float | None]:
    """(RMS, standard deviation), or (None, None) for an empty window."""
    if a.size == 0:
        return None, None
    return float(np.sqrt(np.mean(a * a))), float(np.std(a))


def true_errors(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """xe, ye and the wrapped thetae against the true plant state, in float64."""
    return {"xe": np.asarray(cols["xr"], float) - np.asarray(cols["x"], float),
            "ye": np.asarray(cols["yr"], float) - np.asarray(cols["y"], float),
            "thetae": wrap_f64(np.asarray(cols["thetar"], float) - np.asarray(cols["theta"], float))}


def run_metrics(cols: dict[str, np.ndarray], transient: float = 20.0) -> dict[str, object]:
    """Metrics of one robot's columns, with mode and fault as names (``with_mode_names``)."""
    mode = np.asarray(cols["mode"])
    running = mode == "RUN"
    t = np.asarray(cols["t"], float)
    Ts = float(t[1] - t[0]) if len(t) > 1 else float("nan")
    m: dict[str, object] = {}
    late = running & (t > transient)
    for e in ERRORS:
        a = np.asarray(cols[e], float)
        m[f"{e}_rms"], m[f"{e}_std"] = _stats(a[running])
        m[f"{e}_rms_late"], m[f"{e}_std_late"] = _stats(a[late])
    # against the true plant state (the controller's errors use its measurements)
    true = true_errors(cols)
    for e in ERRORS:
        m[f"true_{e}_std"] = _stats(true[e][running])[1]
        m[f"true_{e}_std_late"] = _stats(true[e][late])[1]
    tau = np.stack([np.asarray(cols["tauL"], float), np.asarray(cols["tauR"], float)])
    duty = np.stack([np.asarray(cols["dutyL"], float), np.asarray(cols["dutyR"], float)])
    m["peak_tau"] = float(np.max(np.abs(tau))) if tau.size else 0.0
    m["effort"] = float(np.sum(tau * tau) * Ts)
    m["tau_tv"] = float(np.sum(np.abs(np.diff(tau, axis=1))))
    m["duty_tv"] = float(np.sum(np.abs(np.diff(duty, axis=1))))
    first = running & (t <= 1.0)
    for ch in ("v", "w"):
        d = np.asarray(cols[f"{ch}_dhat"], float)[first]
        m[f"eso_peak_{ch}"] = float(np.max(np.abs(d))) if d.size else None
    last_mode, last_fault = cols["mode"][-1], cols["fault"][-1]
    m["final_mode"] = str(last_mode)
    m["fault"] = str(last_fault)
    faulted = np.flatnonzero(mode == "FAULT")
    m["fault_time"] = float(t[faulted[0]]) if faulted.size else None
    m["steps"] = int(len(t))
    return m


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
    ("peak_tau", "peak |tau|", "N m"), ("effort", "effort sum tau^2 Ts", "N^2 m^2 s"),
    ("tau_tv", "torque total variation", "N m"), ("duty_tv", "duty total variation", "1"),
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
