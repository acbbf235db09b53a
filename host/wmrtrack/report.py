"""`wmrtrack report`: the paper's figures and Table 2, measured on this implementation.

Runs the ``paper`` scenario (the paper's simulation), the ``field-raw`` scenario (its
experiment as far as it is described, with its raw sensor path) and ``field`` (the same
with the EKF pose estimate) with every controller of design §10, and writes
``report.md`` with PNG figures that mirror the paper's:

=========  =====================================================================
Fig. 6     TD estimates z2 of the desired velocities' derivatives (paper, dcl)
Fig. 7     ESO disturbance estimates against the disturbance the plant felt
Fig. 8     ESO velocity estimates against the measured and desired velocities
Fig. 9     wheel torques
Fig. 10    trajectories of every controller on ``field``
Figs 11-13 x, y, theta tracking errors, dcl against the baselines, on ``field``
Fig. 14    the simulated trajectory (paper, dcl)
Table 2    standard deviations of the x, y, theta errors per controller, next to
           the paper's published values
Fig. 15    Monte Carlo: the late position error over 50 seeds per controller
=========  =====================================================================

plus the Remark 3 check (ESO peaking with the time-varying gain against g = 1) and a
Monte Carlo comparison over seeds (sweep.py, analysis/statistics.py: medians with
bootstrap intervals and paired differences against kin-pi). Every single-run number
in the report is computed from the runs it writes (``runs/*.npz``), so ``wmrtrack
metrics`` and ``wmrtrack plot`` can look at them again; the Monte Carlo runs are in
``monte_carlo/*.json``.
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .analysis.metrics import moving_mean, robot_frame_errors, run_metrics, true_errors
from .analysis.runio import atomic_write, with_mode_names, write_run
from .config import CONTROLLERS, with_controller
from .progress import QUIET, Progress
from .scenario import MAX_STEPS, Scenario, ScenarioError, load_scenario, with_duration

SCENARIOS = ("paper", "field-raw", "field")
#: the paper's own pose path on the field (held raw UWB), where the sensitivity analysis looks
RAW = "field-raw"
#: the Monte Carlo comparison: scenarios, controllers, runs each, what each run draws
MONTE_CARLO = (("field", "field-uwb100"), ("dcl", "dcl-bl", "kin-pi"), 50, "m=±10%,J=±10%,seed")
#: the sensitivity check: field with a 100 Hz UWB, for these controllers
SENSITIVITY = ("field-uwb100", ("dcl", "dcl-bl", "kin-pi", "kin-only"))


def actuator_variants() -> dict[str, Scenario]:
    """field-uwb100 with the motor changed, to find where dcl's own offset comes from:
    a 48 V supply (4 x the torque range, tau_max to match) and a motor without back-EMF."""
    base = load_scenario(SENSITIVITY[0])
    a = base.actuator
    v48 = replace(a, V_batt=4 * a.V_batt)
    return {"uwb100-48V": replace(base, actuator=v48, controller=replace(base.controller, tau_max=v48.stall_torque),
                                  description="field-uwb100, 48 V supply"),
            "uwb100-no-emf": replace(base, actuator=replace(a, ke=0.0), description="field-uwb100, no back-EMF")}
#: Table 2 of the paper: standard deviations of the x, y, theta errors on the real robot
PAPER_TABLE2 = {"this paper (dcl)": (0.25, 0.06, 0.35), "compared method": (0.37, 0.07, 1.14)}
STYLE = {"dcl": ("C0", "-"), "dcl-const-eso": ("C2", "--"), "dcl-bl": ("C1", "-."), "kin-pi": ("C3", "-"),
         "kin-only": ("C7", ":")}


@dataclass
class ReportRun:
    scenario: Scenario
    controller: str
    cols: dict[str, np.ndarray]      # one robot's columns, mode and fault as names
    metrics: dict[str, object]


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _one_run(sc: Scenario, controller: str, model: str) -> ReportRun:
    from .harness.closed_loop import run

    sc = replace(sc, controller=with_controller(sc.controller, controller))
    cols = with_mode_names(run(sc, model).robot(0))
    return ReportRun(sc, controller, cols, run_metrics(cols, transient=min(20.0, sc.duration / 2)))


def run_all(duration: float | None = None, model: str = "f32", jobs: tuple = (),
            workers: int | None = None, variants: dict | None = None,
            progress: Progress = QUIET) -> dict[tuple[str, str], ReportRun]:
    """Every (scenario, controller) of ``jobs``, in parallel over the machine's cores. A
    scenario is a name, or a label of ``variants`` (label -> Scenario)."""
    variants = variants or {}
    scs = {name: with_duration(variants[name] if name in variants else load_scenario(name), duration)
           for name, _ in jobs}
    with ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1) as ex, \
            progress.stage("report: runs", len(jobs), "run") as bar:
        futures = {(name, c): ex.submit(_one_run, scs[name], c, model) for name, c in jobs}
        for f in as_completed(futures.values()):
            bar.update(1)
        return {key: f.result() for key, f in futures.items()}


def felt_disturbance(cols: dict[str, np.ndarray], sc: Scenario) -> dict[str, np.ndarray]:
    """The lumped disturbance each channel felt over period k, as the ESO defines it:
    (y_{k+1} - y_k)/Ts - b0 u_k, from the true plant velocities (NaN on the last row)."""
    Ts = sc.controller.Ts
    out = {}
    for ch, y, b0 in (("v", "v", sc.controller.v.b0), ("w", "omega", sc.controller.omega.b0)):
        yy = np.asarray(cols[y], float)
        d = np.full(len(yy), np.nan)
        d[:-1] = np.diff(yy) / Ts - b0 * np.asarray(cols[f"{ch}_u"], float)[:-1]
        out[ch] = d
    return out


def _plane(ax, title: str) -> None:
    """Axes of a trajectory in the plane: equal scales, labels, grid, legend."""
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    ax.set_title(title)


def _symmetric_limits(values: np.ndarray, margin: float, floor: float = 1e-3) -> tuple[float, float]:
    """(-lim, lim) around the 99th percentile of |values| times ``margin``: the outliers
    of a noisy trace do not squash the rest; at least ``floor`` (and that, with no data)."""
    finite = np.abs(values[np.isfinite(values)])
    lim = max(float(np.percentile(finite, 99)) * margin if finite.size else 0.0, floor)
    return -lim, lim


def _figures(runs, out: Path) -> dict[str, tuple[str, str]]:
    plt = _pyplot()
    files = {}

    def save(fig, key, name, caption):
        fig.tight_layout()
        fig.savefig(out / name, dpi=100, bbox_inches="tight")      # legends outside the axes included
        plt.close(fig)
        files[key] = (name, caption)

    p = runs[("paper", "dcl")]
    t = p.cols["t"]
    Ts = p.scenario.controller.Ts

    fig, axs = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for ax, ch, yK, unit in ((axs[0], "v", "vK", "m/s²"), (axs[1], "w", "omegaK", "rad/s²")):
        ax.plot(t[1:], np.diff(np.asarray(p.cols[yK], float)) / Ts, "C7", lw=0.5, label=f"Δ{yK}/Ts (raw)")
        ax.plot(t, p.cols[f"{ch}_z2"], "C0", lw=1.2, label="TD estimate z2")
        ax.set_ylabel(f"d{yK}/dt [{unit}]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
        lim = np.nanpercentile(np.abs(np.asarray(p.cols[f"{ch}_z2"], float)), 99.5) * 3 + 1e-3
        ax.set_ylim(-lim, lim)
        ax.set_xlim(0, min(10.0, float(t[-1])))
    axs[0].set_title("Fig. 6: TD estimates of the desired velocities' derivatives (paper, dcl, first 10 s)")
    axs[-1].set_xlabel("t [s]")
    save(fig, "fig6", "fig06_td.png", "TD estimates z2 against the raw difference quotient of vK and omegaK.")

    fig, axs = plt.subplots(2, 2, figsize=(11, 6))
    felt = felt_disturbance(p.cols, p.scenario)
    pc = runs.get(("paper", "dcl-const-eso"))
    for row, (ch, unit) in enumerate((("v", "m/s²"), ("w", "rad/s²"))):
        ax = axs[row, 0]
        # both traces chatter period to period (the felt one is a difference quotient, d̂
        # follows the switching term): faint every period, bold their 0.2 s moving means
        ax.plot(t, felt[ch], "C7", lw=0.5, alpha=0.5, label="felt: Δy/Ts - b0 u")
        ax.plot(t, p.cols[f"{ch}_dhat"], "C0", lw=0.5, alpha=0.3, label="ESO estimate d̂")
        ax.plot(t, moving_mean(np.asarray(p.cols[f"{ch}_dhat"], float), round(0.2 / Ts)), "C0", lw=1.4,
                label="d̂, 0.2 s moving mean")
        ax.plot(t, moving_mean(felt[ch], round(0.2 / Ts)), "C3--", lw=1.2, label="felt, 0.2 s moving mean")
        ax.set_ylim(*_symmetric_limits(felt[ch][t > min(2.0, float(t[-1]) / 2)], 1.3))
        ax.set_ylabel(f"d_{ch} [{unit}]")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(True, alpha=0.3)
        ax = axs[row, 1]
        first = t <= 2.0
        ax.plot(t[first], p.cols[f"{ch}_dhat"][first], "C0", lw=1.2, label="dcl: g(t) = (2/π) atan(εt)")
        if pc is not None:
            ax.plot(t[first], pc.cols[f"{ch}_dhat"][first], "C2--", lw=1.2, label="dcl-const-eso: g = 1")
        ax.set_ylabel(f"d̂_{ch} [{unit}]")
        ax.legend(loc="upper right")
        ax.grid(True, alpha=0.3)
    axs[0, 0].set_title("Fig. 7: ESO disturbance estimates (paper)")
    axs[0, 1].set_title("first 2 s: peaking (Remark 3)")
    axs[1, 0].set_xlabel("t [s]")
    axs[1, 1].set_xlabel("t [s]")
    save(fig, "fig7", "fig07_eso.png", "ESO estimates d̂ against the disturbance the plant felt; right: "
         "the first 2 s with the time-varying gain and with g = 1.")

    fig, axs = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for ax, ch, y, yK, unit in ((axs[0], "v", "v", "vK", "m/s"), (axs[1], "w", "omega", "omegaK", "rad/s")):
        ax.plot(t, p.cols[yK], "k--", lw=1, label=f"desired {yK}")
        ax.plot(t, p.cols[y], "C7", lw=0.6, label=f"plant {y}")
        ax.plot(t, p.cols[f"{ch}_yhat"], "C0", lw=1, label="ESO estimate ŷ")
        ax.set_ylabel(f"{y} [{unit}]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
    axs[0].set_title("Fig. 8: velocity estimates (paper, dcl)")
    axs[-1].set_xlabel("t [s]")
    save(fig, "fig8", "fig08_velocity.png", "ESO velocity estimates against the plant's and the desired velocities.")

    # the switching term chatters at the control rate: over a whole run the raw torque is a
    # solid band, so the left column draws its 0.5 s moving mean over it and the right
    # column one second of it sample by sample
    fig, axs = plt.subplots(2, 2, figsize=(12, 5.8), gridspec_kw={"width_ratios": [2.2, 1]})
    for row, scn in enumerate(("paper", "field")):
        r = runs.get((scn, "dcl"))
        if r is None:
            continue
        tt = r.cols["t"]
        w0 = min(30.0, float(tt[-1]) - 1.0)
        zoom = (tt >= w0) & (tt <= w0 + 1.0)
        ax = axs[row, 0]
        for side, col in (("tauL", "C0"), ("tauR", "C1")):
            tau = np.asarray(r.cols[side], float)
            ax.plot(tt, tau, col, lw=0.4, alpha=0.25)
            ax.plot(tt, moving_mean(tau, round(0.5 / Ts)), col, lw=1.4, label=f"{side[:3]}{side[3:]} (0.5 s mean)")
        ax.axvspan(w0, w0 + 1.0, color="k", alpha=0.08, lw=0)
        ax.set_ylabel(f"{scn}: torque [N m]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
        ax = axs[row, 1]
        for side, col in (("tauL", "C0"), ("tauR", "C1")):
            ax.plot(tt[zoom], np.asarray(r.cols[side], float)[zoom], col, lw=0.8, marker=".", ms=3, label=side)
        ax.set_title(f"{scn}: {w0:g}–{w0 + 1:g} s, every period", fontsize=9)
        ax.grid(True, alpha=0.3)
    axs[0, 0].set_title("Fig. 9: wheel torques of dcl (faint: every period; bold: 0.5 s moving mean)")
    axs[-1, 0].set_xlabel("t [s]")
    axs[-1, 1].set_xlabel("t [s]")
    save(fig, "fig9", "fig09_torques.png", "Wheel torques of dcl: paper (ideal torque) and field "
         "(duty-saturated DC motors); left the whole run with its moving mean, right one second (the shaded "
         "window) period by period, where the switching term's chattering is visible.")

    ctrls = [c for c in CONTROLLERS if ("field", c) in runs]
    f0 = runs[("field", ctrls[0])]
    fig, ax = plt.subplots(figsize=(7, 6.5))
    run_mask = f0.cols["mode"] == "RUN"
    ax.plot(f0.cols["xr"][run_mask], f0.cols["yr"][run_mask], "k--", lw=1.2, label="reference")
    for c in ctrls:
        col, ls = STYLE[c]
        ax.plot(runs[("field", c)].cols["x"], runs[("field", c)].cols["y"], color=col, ls=ls, lw=1.1, label=c)
    _plane(ax, "Fig. 10: trajectories on field (true pose)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    # the offsets are millimetres on a 2 m circle: an inset 10 x zoomed on the late lap
    # at the reference's last point shows them
    late = run_mask & (f0.cols["t"] > float(f0.cols["t"][-1]) - 4.0)
    cx, cy = float(f0.cols["xr"][-1]), float(f0.cols["yr"][-1])
    half = 0.12                  # dcl's lateral offset is about 75 mm
    ins = ax.inset_axes([0.3, 0.3, 0.4, 0.4])
    ins.plot(f0.cols["xr"][late], f0.cols["yr"][late], "k--", lw=1.2)
    for c in ctrls:
        col, ls = STYLE[c]
        rr = runs[("field", c)].cols
        sel = (rr["mode"] == "RUN") & (rr["t"] > float(rr["t"][-1]) - 4.0)
        ins.plot(rr["x"][sel], rr["y"][sel], color=col, ls=ls, lw=1.1)
    ins.set_xlim(cx - half, cx + half)
    ins.set_ylim(cy - half, cy + half)
    ins.set_aspect("equal")
    ins.tick_params(labelsize=7)
    ins.set_title(f"last 4 s, ±{1e3 * half:.0f} mm", fontsize=8)
    ax.indicate_inset_zoom(ins, edgecolor="0.4")
    fig.set_size_inches(9.5, 6.5)
    save(fig, "fig10", "fig10_trajectories.png", "Every controller's true trajectory on field against the reference; "
         "the inset zooms on the last 4 s around the reference's final point.")

    for key, err, label, unit in (("fig11", "xe", "x", "m"), ("fig12", "ye", "y", "m"),
                                  ("fig13", "thetae", "θ", "rad")):
        fig, ax = plt.subplots(figsize=(8, 3.4))
        for c in ctrls:
            r = runs[("field", c)]
            col, ls = STYLE[c]
            ax.plot(r.cols["t"], true_errors(r.cols)[err], color=col, ls=ls, lw=0.9, label=c)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{label} error [{unit}]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", ncol=2)
        ax.set_title(f"Fig. {key[3:]}: {label} tracking error on field (true pose)")
        save(fig, key, f"{key[:3]}{key[3:]}_{err}.png", f"{label} tracking error of each controller on field.")

    fig, axs = plt.subplots(2, 1, figsize=(9, 5.8), sharex=True)
    for c in ctrls:
        r = runs[("field", c)]
        col, ls = STYLE[c]
        along, lateral = robot_frame_errors(r.cols)
        for ax, e in zip(axs, (along, lateral)):
            ax.plot(r.cols["t"], 1e3 * moving_mean(e, round(0.5 / Ts)), color=col, ls=ls, lw=1.1, label=c)
    for ax, what in zip(axs, ("along-track error ex [mm]\n(> 0: behind)", "lateral error ey [mm]\n(> 0: to the left)")):
        ax.set_ylabel(what)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.grid(True, alpha=0.3)
        after = min(5.0, float(f0.cols["t"][-1]) / 4)
        ax.set_ylim(*_symmetric_limits(1e3 * np.concatenate([robot_frame_errors(runs[("field", c)].cols)[i][
            runs[("field", c)].cols["t"] > after] for c in ctrls for i in (0, 1)]), 1.2, floor=1.0))
    axs[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0, fontsize=8)
    axs[0].set_title("Fig. 16: the true pose error in the robot frame on field (0.5 s moving mean)")
    axs[-1].set_xlabel("t [s]")
    save(fig, "fig16", "fig16_robot_frame.png", "Along-track and lateral errors of every controller on field, "
         "in the robot's own frame, where the offsets the analysis discusses are constant rather than rotating "
         "with the circle (0.5 s moving mean; the y range leaves out the first 5 s).")

    fig, ax = plt.subplots(figsize=(6.5, 6))
    ax.plot(p.cols["xr"], p.cols["yr"], "k--", lw=1.2, label="reference")
    ax.plot(p.cols["x"], p.cols["y"], "C0", lw=1.3, label="robot (dcl)")
    ax.plot(p.cols["x"][:1], p.cols["y"][:1], "C0o")
    ax.plot(p.cols["xr"][:1], p.cols["yr"][:1], "ks")
    _plane(ax, "Fig. 14: simulated trajectory (paper, dcl)")
    save(fig, "fig14", "fig14_trajectory.png", "The paper's simulation: the robot joins the 2 m circle.")
    return files


def monte_carlo(duration: float | None, progress: Progress = QUIET) -> dict:
    """MONTE_CARLO's sweeps, scenario -> SweepResult (C core and C plant: the C core is
    bit-exact with MIL-f32, test_lockstep.py), every controller on the same draws; late
    is t > 20 s, or the second half of a shortened run."""
    from .harness.sweep import make_executor, parse_vary, sweep
    scenarios, controllers, runs, vary = MONTE_CARLO
    ex = make_executor("processes")
    try:
        out = {}
        for name in scenarios:
            sc = with_duration(load_scenario(name), duration)
            out[name] = sweep(sc, runs, parse_vary(vary), controllers, model="c", seed=0, chunk=runs, executor=ex,
                              plant="c", transient=min(20.0, sc.duration / 2), progress=progress)
        return out
    finally:
        ex.shutdown()


def _monte_carlo_figure(results, out: Path) -> tuple[str, str]:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 4), sharey=True)
    for ax, (name, res) in zip(np.atleast_1d(axes), results.items()):
        ctrls = list(res.metrics)
        data = [[1e3 * r["true_pos_std_late"] for r in res.metrics[c] if r["true_pos_std_late"] is not None]
                for c in ctrls]
        box = ax.boxplot(data, patch_artist=True, showfliers=True)
        ax.set_xticks(range(1, len(ctrls) + 1), ctrls)
        for patch, c in zip(box["boxes"], ctrls):
            patch.set_facecolor(STYLE[c][0])
            patch.set_alpha(0.5)
        ax.set_title(f"{name}: {len(res.draws)} seeds")
        if ax is np.atleast_1d(axes)[0]:
            ax.set_ylabel("late position error √(σx² + σy²) [mm]")
        ax.grid(True, axis="y", alpha=0.3)
    fig.suptitle("Fig. 15: Monte Carlo, late true position error per run")
    fig.tight_layout()
    name = "fig15_monte_carlo.png"
    fig.savefig(out / name, dpi=100)
    plt.close(fig)
    return name, "The late true position error of every run, per controller and scenario (box: quartiles)."


def _monte_carlo_lines(results, figure) -> list[str]:
    _, controllers, runs, vary = MONTE_CARLO
    lines = ["## Monte Carlo: every controller on the same 50 seeds", "",
             f"{runs} runs per scenario, each drawing {vary.replace('seed', 'its own ground, roller phase and sensor noise')}"
             " (`wmrtrack sweep`, C core, C plant); every controller meets the same draws, so each is compared "
             "with kin-pi run by run. Medians with bootstrap 95 % intervals; the paired column is the median of "
             "the per-run differences against kin-pi (negative: better than kin-pi), * where its interval "
             "excludes zero. Late: the second half of the run, at most the last 20 s.", "",
             "| scenario | controller | late position error [mm] | p95 [mm] | paired vs kin-pi [mm] "
             "| late heading error [mrad] | duty TV [1/s] | faults |", "|---|---|---|---|---|---|---|---|"]
    verdict = {}
    for name, res in results.items():
        st, summ = res.statistics("kin-pi"), res.summary()
        for c in res.metrics:
            pos, th, tv = st[c]["true_pos_std_late"], st[c]["true_thetae_std_late"], st[c]["duty_tv"]
            if pos is None:
                lines.append(f"| {name} × {runs} | {c} | - | - | - | - | - | {summ[c]['faults']['count']} |")
                continue
            p = pos.get("paired")
            pair = "" if p is None else (f"{1e3 * p['median']:+.1f} [{1e3 * p['ci_low']:+.1f}, {1e3 * p['ci_high']:+.1f}]"
                                         + ("*" if p["ci_low"] > 0 or p["ci_high"] < 0 else ""))
            lines.append(f"| {name} × {runs} | {c} | {1e3 * pos['median']:.1f} [{1e3 * pos['ci_low']:.1f}, "
                         f"{1e3 * pos['ci_high']:.1f}] | {1e3 * pos['p95']:.1f} | {pair} | {1e3 * th['median']:.2f} | "
                         f"{tv['median']:.1f} | {summ[c]['faults']['count']} |")
        bl = st["dcl-bl"]["true_pos_std_late"]
        if bl is not None:
            verdict[name] = (bl["paired"], st["dcl-bl"]["duty_tv"]["median"] / st["dcl"]["duty_tv"]["median"])
    lines.append("")
    for name, (p, tv_ratio) in verdict.items():
        if p["ci_high"] < 0:
            word = f"better than kin-pi by {-1e3 * p['median']:.1f} mm (median paired difference, interval excludes 0)"
        elif p["ci_low"] > 0:
            word = (f"**worse** than kin-pi by {1e3 * p['median']:.1f} mm (median paired difference, interval "
                    "excludes 0)")
        else:
            word = (f"not distinguishable from kin-pi (median paired difference {1e3 * p['median']:+.1f} mm, "
                    "interval includes 0)")
        lines.append(f"- `{name}`: dcl-bl is {word}; its duty varies {tv_ratio:.2f} × as much as dcl's.")
    lines += ["", "A velocity loop cannot remove an error in what it is told the pose is: where the pose "
              "estimate is the raw held UWB (`field-uwb100` is raw too, at 100 Hz), the controllers' ranking is "
              "as much the sensor path's as theirs (the estimator section above).", "",
              f"![{figure[1]}]({figure[0]})", "", f"*{figure[1]}*", ""]
    return lines


def _estimator_lines(runs, late: float) -> list[str]:
    """The pose estimate's section: field-raw (held raw UWB) against field (the EKF)."""
    lines = [f"## The pose estimate: `{RAW}` against `field`", "",
             f"`{RAW}` is the paper's pose path (raw UWB fixes held between them, the integrated gyro); "
             "`field` is the same robot, ground and sensors with the front-end's EKF (odometry and the "
             "bias-corrected gyro predict, each UWB fix corrects at the time it was measured, the gyro's "
             f"bias estimated). Late (t > {late:g} s) RMS error of the estimate against the true pose, and the "
             "late true position error √(σx² + σy²) it leaves each controller:", "",
             "| controller | estimate position [mm] | estimate heading [mrad] | true position [mm] |",
             "|---|---|---|---|"]
    for c in CONTROLLERS:
        cells = []
        for what, scale in (("est_pos_rms_late", 1e3), ("est_theta_rms_late", 1e3), ("true_pos_std_late", 1e3)):
            v = [runs[(scn, c)].metrics.get(what) if (scn, c) in runs else None for scn in (RAW, "field")]
            cells.append(" → ".join("–" if x is None else f"{scale * x:.1f}" for x in v))
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    best = min((c for c in CONTROLLERS if ("field", c) in runs and c != "kin-only"),
               key=lambda c: runs[("field", c)].metrics["true_pos_std_late"] or math.inf)
    lines += ["", f"Each cell is `{RAW}` → `field`. With the EKF the best controller with a velocity loop "
              f"on `field` is {best} ({1e3 * runs[('field', best)].metrics['true_pos_std_late']:.1f} mm).", ""]
    return lines


def robot_frame_offsets(cols, after: float) -> dict[str, float]:
    """Mean and std of the true pose error in the robot frame after ``after`` s in RUN:
    along the track (ex, > 0: behind the reference) and lateral (ey, > 0: to the left)."""
    t = np.asarray(cols["t"], float)
    late = (cols["mode"] == "RUN") & (t > after)
    ex, ey = (e[late] for e in robot_frame_errors(cols))
    return {"along": float(ex.mean()), "along_std": float(ex.std()),
            "lateral": float(ey.mean()), "lateral_std": float(ey.std())}


def _fmt(v, digits=4) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}g}"


def peaking_ratios(runs) -> dict[tuple[str, str], float]:
    """(scenario, channel) -> ESO peaking of dcl-const-eso / dcl (> 1: Remark 3 holds)."""
    out = {}
    for scn in SCENARIOS:
        a, b = runs.get((scn, "dcl")), runs.get((scn, "dcl-const-eso"))
        if a is None or b is None:
            continue
        for ch in ("v", "w"):
            pa, pb = a.metrics[f"eso_peak_{ch}"], b.metrics[f"eso_peak_{ch}"]
            out[(scn, ch)] = float(pb / pa) if pa else float("inf")
    return out


def write_report(out: Path, duration: float | None = None, model: str = "f32", progress: Progress = QUIET) -> Path:
    """Run everything and write ``out/report.md`` with its figures and runs."""
    t0 = time.perf_counter()
    out = Path(out)
    jobs = [(s, c) for s in SCENARIOS for c in CONTROLLERS] + [(SENSITIVITY[0], c) for c in SENSITIVITY[1]]
    if duration is not None:     # refused before anything is written
        for name in SCENARIOS:
            sc = with_duration(load_scenario(name), duration)
            if sc.steps * (len(jobs) + 4) > MAX_STEPS:
                raise ScenarioError(f"--duration {duration:g} s: the report holds {len(jobs) + 4} runs of {sc.steps} "
                                    f"steps in memory, more than {MAX_STEPS} robot-steps (2 GiB)")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    variants = actuator_variants()
    jobs += [(v, c) for v in variants for c in ("dcl", "kin-pi")]
    runs = run_all(duration, model, jobs, variants=variants, progress=progress)
    for (scn, c), r in runs.items():
        write_run(out / "runs" / f"{scn}-{c}.npz", r.cols, r.scenario.name, model)
    files = _figures(runs, out)
    mc = monte_carlo(duration, progress)
    (out / "monte_carlo").mkdir(exist_ok=True)
    for name, res in mc.items():
        res.write(out / "monte_carlo" / f"{name}.json")
    late = min(20.0, runs[("paper", "dcl")].scenario.duration / 2)

    pi = runs[("paper", "kin-pi")].scenario.controller
    scenarios_run = {s: r.scenario for (s, _), r in runs.items()}       # in the order they were run
    lines = ["# wmrtrack report: the double closed-loop tracker against its baselines", "",
             f"Generated by `wmrtrack report` with the {model} model"
             + (f", runs shortened to {duration:g} s" if duration else "") + ". Scenarios (every one in the "
             "tables below): " + "; ".join(f"`{s}` ({sc.description})" for s, sc in scenarios_run.items())
             + f"; and the Monte Carlo's {', '.join(f'`{s}`' for s in MONTE_CARLO[0])}.",
             "", "Controllers (design §10): `dcl` the paper's double loop; `dcl-const-eso` the same with "
             "g ≡ 1 (Remark 3); `kin-pi` the same outer loop with PI velocity loops "
             f"(kp = {pi.v.kp:g} /s, ki = {pi.v.ki:g} /s² for v, {pi.omega.kp:g} and {pi.omega.ki:g} for ω; "
             "conditional integration); `dcl-bl` the paper's with k3·sat(s/φ) for k3·sign(s) "
             f"(φ = {CONTROLLERS['dcl-bl'][2][0]:g} m/s, {CONTROLLERS['dcl-bl'][2][1]:g} rad/s); `kin-only` "
             "the outer loop alone with ideal velocity tracking (the plant's v, ω are set to vK, ωK).", ""]

    lines += ["## Table 2 analogue: standard deviations of the tracking errors", "",
              "Against the true pose, over the whole run in RUN, and after the transient "
              f"(t > {late:g} s). The paper's Table 2 is from its real robot, so `field` is the "
              "scenario to hold next to it.", "",
              "| scenario | controller | σx [m] | σy [m] | σθ [rad] | σx late | σy late | σθ late | peak τ [N m] "
              "| duty TV [1/s] | faults |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for (scn, c), r in runs.items():
        m = r.metrics
        lines.append(f"| {scn} | {c} | {_fmt(m['true_xe_std'])} | {_fmt(m['true_ye_std'])} | "
                     f"{_fmt(m['true_thetae_std'])} | {_fmt(m['true_xe_std_late'])} | {_fmt(m['true_ye_std_late'])} | "
                     f"{_fmt(m['true_thetae_std_late'])} | {_fmt(m['peak_tau'])} | "
                     f"{_fmt(m['duty_tv'], 3)} | {m['fault'] or '–'} |")
    for name, (sx, sy, st) in PAPER_TABLE2.items():
        lines.append(f"| paper's Table 2 | {name} | {sx} | {sy} | {st} | | | | | | |")
    lines += ["", "Duty TV is the total variation of both wheels' duty per second of run, a measure of "
              "chattering (0 where the duty is not used: `paper` has no saturation limit, kin-only "
              "commands no torque)."]
    lines.append("")

    f_dcl, f_pi = runs[("field", "dcl")].metrics, runs[("field", "kin-pi")].metrics
    ratios = {e: (f_pi[f"true_{e}_std_late"] / f_dcl[f"true_{e}_std_late"])
              if f_dcl[f"true_{e}_std_late"] else float("nan") for e in ("xe", "ye", "thetae")}
    tv = (f_dcl["duty_tv"] / f_pi["duty_tv"]) if f_pi["duty_tv"] else float("nan")
    lines += ["## dcl against kin-pi on field", "",
              "Late standard deviation of kin-pi divided by that of dcl (> 1: dcl tracks better): "
              + ", ".join(f"{e} {_fmt(v, 3)}" for e, v in ratios.items()) + f". The price: dcl's duty "
              f"varies {_fmt(tv, 3)} × as much as kin-pi's (its switching term k3 sign(s) against the "
              "duty limit, Fig. 9), which a real motor and driver feel as heat and noise.", ""]
    sens = SENSITIVITY[0]
    late_pos = {k: math.hypot(r.metrics["true_xe_std_late"] or 0.0, r.metrics["true_ye_std_late"] or 0.0)
                for k, r in runs.items()}
    off = {k: robot_frame_offsets(r.cols, late) for k, r in runs.items() if k[0] in (RAW, sens)}
    lines += [f"### Where the difference comes from on `{RAW}`", "",
              f"The paper's sensors (`{RAW}`: UWB at 10 Hz, held between fixes) against `{sens}` (UWB at "
              "100 Hz, no latency). Late position error √(σx² + σy²) in the global frame, and the "
              "true error in the robot frame, along the track and lateral (mean ± std) [m]:", "",
              "| scenario | controller | √(σx² + σy²) | along-track | lateral |", "|---|---|---|---|---|"]
    for scn in (RAW, sens):
        for c in SENSITIVITY[1]:
            o = off[(scn, c)]
            lines.append(f"| {scn} | {c} | {_fmt(late_pos[(scn, c)], 3)} | {o['along']:+.4f} ± {o['along_std']:.4f} "
                         f"| {o['lateral']:+.4f} ± {o['lateral_std']:.4f} |")
    # superposition: dcl's own offset (good sensors) + what the held 10 Hz position costs
    # the ideal velocity loop (kin-only, field-raw minus field-uwb100)
    pred = {q: off[(sens, "dcl")][q] + off[(RAW, "kin-only")][q] - off[(sens, "kin-only")][q]
            for q in ("along", "lateral")}
    lines += ["", "The late errors are mostly constant offsets in the robot frame, which the global σ shows as "
              "a rotation around the circle. kin-pi stays within "
              f"{_fmt(100 * abs(late_pos[(RAW, 'kin-pi')] / late_pos[(RAW, 'kin-only')] - 1), 2)} % of "
              "kin-only (ideal velocity tracking), so its PI loops are not what limits it. The held 10 Hz "
              "position costs the kinematic loop a lateral offset of "
              f"{off[(RAW, 'kin-only')]['lateral'] - off[(sens, 'kin-only')]['lateral']:+.4f} m (kin-only, "
              f"{RAW} minus {sens}); dcl on the field plant has its own offset even with the good sensor "
              f"({off[(sens, 'dcl')]['along']:+.4f} m along, {off[(sens, 'dcl')]['lateral']:+.4f} m lateral). "
              f"Added, they predict dcl's offset on `{RAW}` as {pred['along']:+.4f} m along and "
              f"{pred['lateral']:+.4f} m lateral; measured {off[(RAW, 'dcl')]['along']:+.4f} and "
              f"{off[(RAW, 'dcl')]['lateral']:+.4f}.", ""]
    adds_up = all(abs(pred[q] - off[(RAW, "dcl")][q]) < 0.01 for q in pred)
    hold = off[(RAW, "kin-only")]["lateral"] - off[(sens, "kin-only")]["lateral"]
    opposite = hold * off[(sens, "dcl")]["lateral"] < 0
    if adds_up and opposite:
        lines += ["Measured: the offsets add up to within 1 cm, and dcl's own lateral offset has the "
                  f"opposite sign of the one the held position causes. dcl's lead over kin-pi on `{RAW}` is "
                  "therefore largely two offsets cancelling, not better rejection of the rollers and bumps; "
                  f"with the better sensor kin-pi is ahead ({_fmt(late_pos[(sens, 'kin-pi')], 3)} m against "
                  f"{_fmt(late_pos[(sens, 'dcl')], 3)} m).", ""]
    else:
        lines += [f"Measured: the offsets add up to within 1 cm: {adds_up}; dcl's own lateral offset opposes "
                  f"the held position's: {opposite}. No conclusion is drawn from this run.", ""]
    var = {k: robot_frame_offsets(r.cols, late) for k, r in runs.items() if k[0] in variants}
    lines += ["Where dcl's own offset comes from: the same good sensor with the motor changed (the "
              "rollers and bumps left as they are), lateral offset [m]:", "",
              "| motor | dcl | kin-pi |", "|---|---|---|",
              f"| 12 V with back-EMF (`{sens}`) | {off[(sens, 'dcl')]['lateral']:+.4f} | "
              f"{off[(sens, 'kin-pi')]['lateral']:+.4f} |"]
    for v, label in (("uwb100-48V", "48 V, τ_max × 4"), ("uwb100-no-emf", "12 V, no back-EMF")):
        lines.append(f"| {label} | {var[(v, 'dcl')]['lateral']:+.4f} | {var[(v, 'kin-pi')]['lateral']:+.4f} |")
    gone = all(abs(var[(v, "dcl")]["lateral"] - var[(v, "kin-pi")]["lateral"]) < 0.01 for v in variants)
    motor, sc_s = runs[(sens, "dcl")].scenario.actuator, runs[(sens, "dcl")].scenario
    emf = motor.ke * motor.N * sc_s.reference.v / sc_s.plant.r / motor.V_batt
    lines += ["", (f"Measured: with either change dcl's offset is gone (within 1 cm of kin-pi's). That is "
                   f"consistent with the duty limit: at the reference speed the back-EMF takes {100 * emf:.0f} % "
                   "of the supply, and the ISMC's switching term k3 sign(s) drives the duty into its ±1 "
                   "bounds (Fig. 9), where the clipped, chattering torque no longer averages to what the law "
                   "asked for. dcl needs torque headroom that the PI loops do not." if gone else
                   "Measured: changing the motor does not remove dcl's offset here; no conclusion is drawn."), ""]

    lines += _estimator_lines(runs, late)

    pr = peaking_ratios(runs)
    holds = all(v > 1.0 for v in pr.values())
    lines += ["## Remark 3: does the time-varying gain lower ESO peaking?", "",
              "ESO peaking is max |d̂| in the first second. Ratio g = 1 over g(t):", "",
              "| scenario | channel | dcl | dcl-const-eso | ratio |", "|---|---|---|---|---|"]
    for (scn, ch), v in pr.items():
        lines.append(f"| {scn} | {ch} | {_fmt(runs[(scn, 'dcl')].metrics[f'eso_peak_{ch}'])} | "
                     f"{_fmt(runs[(scn, 'dcl-const-eso')].metrics[f'eso_peak_{ch}'])} | {_fmt(v, 3)} |")
    lines += ["", ("Measured: the time-varying gain lowers the peaking in every case, as Remark 3 says."
                   if holds else "Measured: in at least one case the time-varying gain does **not** lower the "
                   "peaking, contrary to Remark 3 (ratios ≤ 1 above)."), ""]

    lines += _monte_carlo_lines(mc, _monte_carlo_figure(mc, out))

    lines += ["## Figures", ""]
    for key in ("fig6", "fig7", "fig8", "fig9", "fig10", "fig11", "fig12", "fig13", "fig16", "fig14"):
        name, caption = files[key]
        lines += [f"![{caption}]({name})", "", f"*{caption}*", ""]
    lines += ["## Runs", "", "Every run is in `runs/` (NPZ: `wmrtrack metrics runs/*.npz`, `wmrtrack plot`).",
              f"The report took {time.perf_counter() - t0:.0f} s.", ""]
    path = out / "report.md"
    atomic_write(path, lambda tmp: tmp.write_text("\n".join(lines)))
    return path
