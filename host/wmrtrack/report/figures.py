"""The report's figures, one function each, drawn from the runs of calc.py (the paper's
Figs 6-14 as this implementation measures them, Fig. 15 the Monte Carlo, Fig. 16 the
robot-frame errors). ``write_figures`` draws them all into a folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..analysis.metrics import moving_mean, robot_frame_errors, true_errors
from ..presets import CONTROLLERS
from .calc import felt_disturbance



def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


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


def _fig06_td(plt, runs, save) -> None:
    """Fig. 6: the TD's estimates of the desired velocities' derivatives (paper, dcl)."""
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


def _fig07_eso(plt, runs, save) -> None:
    """Fig. 7: the ESO's disturbance estimates against the disturbance felt; Remark 3's peaking."""
    p = runs[("paper", "dcl")]
    t = p.cols["t"]
    Ts = p.scenario.controller.Ts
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


def _fig08_velocity(plt, runs, save) -> None:
    """Fig. 8: the ESO's velocity estimates (paper, dcl)."""
    p = runs[("paper", "dcl")]
    t = p.cols["t"]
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


def _fig09_torques(plt, runs, save) -> None:
    """Fig. 9: dcl's wheel torques, whole runs with moving means and one second zoomed."""
    Ts = runs[("paper", "dcl")].scenario.controller.Ts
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


def _fig10_trajectories(plt, runs, save) -> None:
    """Fig. 10: every controller's trajectory on field, an inset on the offsets."""
    ctrls = [c for c in CONTROLLERS if ("field", c) in runs]
    f0 = runs[("field", ctrls[0])]
    fig, ax = plt.subplots(figsize=(7, 6.5))
    run_mask = f0.cols["mode"] == "RUN"
    ax.plot(f0.cols["xr"][run_mask], f0.cols["yr"][run_mask], "k--", lw=1.2, label="reference")
    for c in ctrls:
        col, ls = CONTROLLERS[c].color, CONTROLLERS[c].linestyle
        ax.plot(runs[("field", c)].cols["x"], runs[("field", c)].cols["y"], color=col, ls=ls, lw=1.1, label=CONTROLLERS[c].label)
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
        col, ls = CONTROLLERS[c].color, CONTROLLERS[c].linestyle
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


def _fig11_13_errors(plt, runs, save) -> None:
    """Figs 11-13: the x, y, theta tracking errors on field."""
    ctrls = [c for c in CONTROLLERS if ("field", c) in runs]
    for key, err, label, unit in (("fig11", "xe", "x", "m"), ("fig12", "ye", "y", "m"),
                                  ("fig13", "thetae", "θ", "rad")):
        fig, ax = plt.subplots(figsize=(8, 3.4))
        for c in ctrls:
            r = runs[("field", c)]
            col, ls = CONTROLLERS[c].color, CONTROLLERS[c].linestyle
            ax.plot(r.cols["t"], true_errors(r.cols)[err], color=col, ls=ls, lw=0.9, label=CONTROLLERS[c].label)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{label} error [{unit}]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", ncol=2)
        ax.set_title(f"Fig. {key[3:]}: {label} tracking error on field (true pose)")
        save(fig, key, f"{key[:3]}{key[3:]}_{err}.png", f"{label} tracking error of each controller on field.")


def _fig16_robot_frame(plt, runs, save) -> None:
    """Fig. 16: along-track and lateral errors in the robot frame on field."""
    Ts = runs[("paper", "dcl")].scenario.controller.Ts
    ctrls = [c for c in CONTROLLERS if ("field", c) in runs]
    f0 = runs[("field", ctrls[0])]
    fig, axs = plt.subplots(2, 1, figsize=(9, 5.8), sharex=True)
    for c in ctrls:
        r = runs[("field", c)]
        col, ls = CONTROLLERS[c].color, CONTROLLERS[c].linestyle
        along, lateral = robot_frame_errors(r.cols)
        for ax, e in zip(axs, (along, lateral)):
            ax.plot(r.cols["t"], 1e3 * moving_mean(e, round(0.5 / Ts)), color=col, ls=ls, lw=1.1, label=CONTROLLERS[c].label)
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


def _fig14_trajectory(plt, runs, save) -> None:
    """Fig. 14: the simulated trajectory (paper, dcl)."""
    p = runs[("paper", "dcl")]
    fig, ax = plt.subplots(figsize=(6.5, 6))
    ax.plot(p.cols["xr"], p.cols["yr"], "k--", lw=1.2, label="reference")
    ax.plot(p.cols["x"], p.cols["y"], "C0", lw=1.3, label="robot (dcl)")
    ax.plot(p.cols["x"][:1], p.cols["y"][:1], "C0o")
    ax.plot(p.cols["xr"][:1], p.cols["yr"][:1], "ks")
    _plane(ax, "Fig. 14: simulated trajectory (paper, dcl)")
    save(fig, "fig14", "fig14_trajectory.png", "The paper's simulation: the robot joins the 2 m circle.")


FIGURES = (_fig06_td, _fig07_eso, _fig08_velocity, _fig09_torques, _fig10_trajectories, _fig11_13_errors,
           _fig16_robot_frame, _fig14_trajectory)


def write_figures(runs, out: Path) -> dict[str, tuple[str, str]]:
    """Every figure of FIGURES as a PNG in ``out``: key -> (file name, caption)."""
    plt = _pyplot()
    files = {}

    def save(fig, key, name, caption):
        fig.tight_layout()
        fig.savefig(out / name, dpi=100, bbox_inches="tight")      # legends outside the axes included
        plt.close(fig)
        files[key] = (name, caption)

    for draw in FIGURES:
        draw(plt, runs, save)
    return files


def monte_carlo_figure(results, out: Path) -> tuple[str, str]:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 4), sharey=True)
    for ax, (name, res) in zip(np.atleast_1d(axes), results.items()):
        ctrls = list(res.metrics)
        data = [[1e3 * r["true_pos_std_late"] for r in res.metrics[c] if r["true_pos_std_late"] is not None]
                for c in ctrls]
        box = ax.boxplot(data, patch_artist=True, showfliers=True)
        ax.set_xticks(range(1, len(ctrls) + 1), ctrls)
        for patch, c in zip(box["boxes"], ctrls):
            patch.set_facecolor(CONTROLLERS[c].color)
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
