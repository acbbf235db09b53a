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

Every single run is an example (the scenario's own seed, the nominal plant); the Monte
Carlo gives the medians with their intervals, and the report says per scenario and
controller where each example run sits among the Monte Carlo's runs (its percentile).

plus the Remark 3 check (ESO peaking with the time-varying gain against g = 1) and a
Monte Carlo comparison over seeds (harness/sweep.py, analysis/statistics.py: medians with
bootstrap intervals and paired differences against kin-pi). Every single-run number
in the report is computed from the runs it writes (``runs/*.npz``), so ``wmrtrack
metrics`` and ``wmrtrack plot`` can look at them again; the Monte Carlo runs are in
``monte_carlo/*.json``.

calc.py runs and calculates, figures.py draws, render.py writes the Markdown;
``write_report`` here does the three in order.
"""

from __future__ import annotations

import time
from pathlib import Path

from ..analysis.runio import atomic_write, write_run
from ..presets import CONTROLLERS
from ..progress import QUIET, Progress
from ..scenario import MAX_STEPS, ScenarioError, load_scenario, with_duration
from . import render
from .calc import (DISTURBANCE_FAMILY, SCENARIOS, SENSITIVITY, actuator_variants, disturbance_family, monte_carlo,
                   offset_analysis, run_all, typical_runs)
from .figures import monte_carlo_figure, write_figures


def write_report(out: Path, duration: float | None = None, model: str = "c", progress: Progress = QUIET) -> Path:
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
    files = write_figures(runs, out)
    mc = monte_carlo(duration, progress)
    (out / "monte_carlo").mkdir(exist_ok=True)
    for name, res in mc.items():
        res.write(out / "monte_carlo" / f"{name}.json")
    family = disturbance_family(duration, progress)
    (out / "disturbances").mkdir(exist_ok=True)
    for name, res in family.items():
        res.write(out / "disturbances" / f"{name}.json")
    descriptions = {n: load_scenario(n).description for n in DISTURBANCE_FAMILY[0]}
    late = min(20.0, runs[("paper", "dcl")].scenario.duration / 2)

    lines = (render.header_lines(runs, model, duration) + render.table2_lines(runs, late) + render.field_lines(runs)
             + render.offset_lines(offset_analysis(runs, late, variants)) + render.offset_median_lines(mc)
             + render.estimator_lines(runs, late)
             + render.remark3_lines(runs, mc) + render.monte_carlo_lines(mc, monte_carlo_figure(mc, out))
             + render.typical_lines(typical_runs(runs, mc)) + render.disturbance_lines(family, descriptions)
             + render.figure_lines(files, time.perf_counter() - t0))
    path = out / "report.md"
    atomic_write(path, lambda tmp: tmp.write_text("\n".join(lines)))
    return path
