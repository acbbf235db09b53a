"""`wmrtrack bench`: golden-model throughput, a benchmark (never a timed test).

Closed-loop steps per second (controller + float64 RK4 plant, 10 substeps) on the
paper scenario, and controller-only steps per second with the plant's recorded
measurements replayed, for scalar runs (N = 1) and a batch of N robots.
"""

from __future__ import annotations

import time

import numpy as np

from .golden.controller import Controller
from .scenario import load_scenario
from .sim.closed_loop import measure_exact, run


def _closed_loop(sc, model: str, n: int, steps: int) -> float:
    plants = [sc.plant] * n
    t0 = time.perf_counter()
    run(sc, model, plants=plants, steps=steps)
    return steps * n / (time.perf_counter() - t0)


def _controller_only(sc, model: str, n: int, steps: int) -> float:
    rec = run(sc, "f64", steps=steps)
    frames = [measure_exact(np.stack([np.repeat(rec.columns[f][k], n) for f in ("x", "y", "theta", "v", "omega")]))
              for k in range(steps)]
    ctrl = Controller(sc.controller, sc.reference, model, n)
    ctrl.start()
    t0 = time.perf_counter()
    for k, frame in enumerate(frames):
        ctrl.step(k, frame)
    return steps * n / (time.perf_counter() - t0)


def main(steps: int = 2000, batch: int = 1000) -> int:
    sc = load_scenario("paper")
    batch_steps = max(50, steps // 10)
    rows = []
    for model in ("f64", "f32"):
        rows.append((f"closed loop, scalar, {model}", 1, _closed_loop(sc, model, 1, steps)))
        rows.append((f"controller only, scalar, {model}", 1, _controller_only(sc, model, 1, steps)))
    for model in ("f64", "f32"):
        rows.append((f"closed loop, batch, {model}", batch, _closed_loop(sc, model, batch, batch_steps)))
        rows.append((f"controller only, batch, {model}", batch, _controller_only(sc, model, batch, batch_steps)))
    print(f"MIL golden model on `paper` ({steps} scalar steps, {batch_steps} batch steps)")
    print(f"{'measurement':36s} {'N':>6s} {'robot-steps/s':>14s} {'us/robot-step':>14s}")
    for name, n, rate in rows:
        print(f"{name:36s} {n:6d} {rate:14.0f} {1e6 / rate:14.2f}")
    return 0
