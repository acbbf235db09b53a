"""PNG figures of one run (the columns of a run file), for a person to look at."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_run(cols: dict[str, np.ndarray], out_dir: Path, title: str = "") -> list[Path]:
    """Write trajectory, errors, velocities, eso and torques PNGs into ``out_dir``."""
    plt = _pyplot()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t = cols["t"]
    running = cols["mode"] == "RUN"
    written = []

    def save(fig, name):
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        path = out_dir / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    fig, ax = plt.subplots(figsize=(6.5, 6))
    ax.plot(cols["xr"][running], cols["yr"][running], "k--", lw=1.2, label="reference")
    ax.plot(cols["x"], cols["y"], "C0", lw=1.4, label="robot")
    ax.plot(cols["x"][:1], cols["y"][:1], "C0o", label="robot start")
    ax.plot(cols["xr"][:1], cols["yr"][:1], "ks", label="reference start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    ax.set_title("trajectory in the plane")
    save(fig, "trajectory.png")

    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for ax, key, label in zip(axs, ("xe", "ye", "thetae"), ("xe [m]", "ye [m]", "thetae [rad]")):
        ax.plot(t, cols[key], "C0", lw=1)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axs[0].set_title("tracking errors (global frame)")
    axs[-1].set_xlabel("t [s]")
    save(fig, "errors.png")

    fig, axs = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for col, (ch, y, yK, unit) in enumerate((("v", "v", "vK", "m/s"), ("w", "omega", "omegaK", "rad/s"))):
        ax = axs[0, col]
        ax.plot(t, cols[y], "C7", lw=0.6, label=f"measured {y}")
        ax.plot(t, cols[yK], "C0", lw=1.2, label=f"desired {yK}")
        ax.plot(t, cols[f"{ch}_z1"], "C1--", lw=1.2, label="TD z1")
        ax.set_ylabel(f"{y} [{unit}]")
        ax.legend(loc="best", fontsize=8)
        ax.grid(True, alpha=0.3)
        ax = axs[1, col]
        ax.plot(t, cols[f"{ch}_z2"], "C1", lw=1)
        ax.set_ylabel(f"TD z2, d{yK}/dt [{unit}/s]")
        ax.set_xlabel("t [s]")
        ax.grid(True, alpha=0.3)
    axs[0, 0].set_title("linear velocity channel")
    axs[0, 1].set_title("angular velocity channel")
    save(fig, "velocities.png")

    fig, axs = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for col, (ch, y, unit) in enumerate((("v", "v", "m/s"), ("w", "omega", "rad/s"))):
        ax = axs[0, col]
        ax.plot(t, cols[f"{ch}_dhat"], "C3", lw=1)
        ax.set_ylabel(f"ESO dhat [{unit}/s]")
        ax.grid(True, alpha=0.3)
        ax = axs[1, col]
        ax.plot(t, cols[y], "C7", lw=0.6, label=f"measured {y}")
        ax.plot(t, cols[f"{ch}_yhat"], "C2--", lw=1, label="ESO yhat")
        ax.set_ylabel(f"{y} [{unit}]")
        ax.set_xlabel("t [s]")
        ax.legend(loc="best", fontsize=8)
        ax.grid(True, alpha=0.3)
    axs[0, 0].set_title("ESO, linear velocity channel")
    axs[0, 1].set_title("ESO, angular velocity channel")
    save(fig, "eso.png")

    fig, axs = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    axs[0].plot(t, cols["tauL"], "C0", lw=0.8, label="left wheel tauL")
    axs[0].plot(t, cols["tauR"], "C1", lw=0.8, label="right wheel tauR")
    axs[0].set_ylabel("applied torque [N m]")
    axs[0].legend(loc="best", fontsize=8)
    axs[0].grid(True, alpha=0.3)
    axs[1].plot(t, cols["dutyL"], "C0", lw=0.8, label="dutyL")
    axs[1].plot(t, cols["dutyR"], "C1", lw=0.8, label="dutyR")
    axs[1].set_ylabel("PWM duty [-1, 1]")
    axs[1].set_xlabel("t [s]")
    axs[1].legend(loc="best", fontsize=8)
    axs[1].grid(True, alpha=0.3)
    axs[0].set_title("wheel torques and duty")
    save(fig, "torques.png")
    return written
