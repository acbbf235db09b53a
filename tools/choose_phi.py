"""Choose dcl-bl's boundary layers (presets.DCL_BL_PHI) from a sweep: `make choose-phi`.

For each (phi_v, phi_omega) of a grid that the discrete rule admits
((k2 + k1/sigma^(1-rho) + k3/phi) Ts < 2, config.py), RUNS seeded runs of `field` and
`field-uwb100` (m and J +-10 %, each run's own ground and sensor noise; the same draws
for every grid point and for dcl, so the points are compared on common random
numbers), C core and C plant. Per point: the late (t > 20 s) true position error
sqrt(sx^2 + sy^2) and the duty total variation per second, each the mean over the two
scenarios of its median over the runs (the scenarios' errors lie far apart, so a
median over both would fall between them), and that variation against dcl's (phi = 0).

The choice: of the points whose duty variation is at most a third of dcl's (where the
switching no longer chatters: the bound of issue 16), those whose median error is
within 5 % of the least among them (differences a sweep of this size cannot tell
apart), and of those the thinnest layer, phi_v first (the nearest to the paper's
sliding mode). It prints the table, the choice and whether config.py holds it.

    .venv/bin/python tools/choose_phi.py [--runs N] [--duration S]
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from dataclasses import replace

import numpy as np

from wmrtrack.config import ConfigError, validate_controller
from wmrtrack.presets import DCL_BL_PHI, with_controller
from wmrtrack.scenario import load_scenario, with_duration
from wmrtrack.harness.sweep import draw_runs, parse_vary, run_chunk

SCENARIOS = ("field", "field-uwb100")
GRID_V = (0.15, 0.2, 0.3, 0.5, 1.0, 2.0)
GRID_OMEGA = (0.25, 0.3, 0.5, 1.0, 2.0)
VARY = "m=±10%,J=±10%,seed"
TV_SHARE = 1.0 / 3.0   # "does not chatter": duty variation at most this share of dcl's
WITHIN = 1.05          # "as good as the best": a median error within 5 % of it


def late_error_and_tv(sc, cfg, draws) -> tuple[np.ndarray, np.ndarray]:
    """Per run: late true position error [m] and duty total variation per second."""
    metrics = run_chunk(sc, cfg, "c", draws, plant="c")
    for m in metrics:
        if m["final_mode"] != "RUN":
            raise RuntimeError(f"{sc.name}: a run ended in {m['final_mode']}")
    err = np.array([math.hypot(m["true_xe_std_late"], m["true_ye_std_late"]) for m in metrics])
    tv = np.array([m["duty_tv"] for m in metrics])          # per second already
    return err, tv


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10, help="seeded runs per scenario (default 10)")
    ap.add_argument("--duration", type=float, default=40.0, help="seconds per run (default 40: late is t > 20 s)")
    args = ap.parse_args(argv)
    scenarios = [with_duration(load_scenario(n), args.duration) for n in SCENARIOS]
    draws = {sc.name: draw_runs(sc, parse_vary(VARY), args.runs, seed=0) for sc in scenarios}

    def evaluate(phi):
        errs, tvs = [], []
        for sc in scenarios:
            cfg = with_controller(sc.controller, "dcl")
            cfg = replace(cfg, v=replace(cfg.v, phi=phi[0]), omega=replace(cfg.omega, phi=phi[1]))
            validate_controller(cfg, np.float32)
            e, t = late_error_and_tv(sc, cfg, draws[sc.name])
            errs.append(np.median(e))
            tvs.append(np.median(t))
        return float(np.mean(errs)), float(np.mean(tvs))

    dcl_err, dcl_tv = evaluate((0.0, 0.0))
    rows = []
    for phi in itertools.product(GRID_V, GRID_OMEGA):
        try:
            err, tv = evaluate(phi)
        except ConfigError:
            continue                                   # a layer the rule refuses: it must chatter
        rows.append((phi, err, tv))
        print(f"phi_v {phi[0]:4.2f} phi_omega {phi[1]:4.2f}: late error {1e3 * err:6.1f} mm, "
              f"duty TV {tv:6.2f} /s ({tv / dcl_tv:.2f} x dcl's)", flush=True)
    print(f"dcl (phi = 0): late error {1e3 * dcl_err:6.1f} mm, duty TV {dcl_tv:6.2f} /s")
    calm = [r for r in rows if r[2] <= TV_SHARE * dcl_tv]
    if not calm:
        print(f"no point of the grid keeps the duty variation within {TV_SHARE:.2f} of dcl's")
        return 1
    best = min(err for _, err, _ in calm)
    chosen, err, tv = min((r for r in calm if r[1] <= WITHIN * best), key=lambda r: r[0])
    print(f"chosen: phi = {chosen}, late error {1e3 * err:.1f} mm, duty TV {tv / dcl_tv:.2f} x dcl's (the thinnest "
          f"layer within {100 * (WITHIN - 1):.0f} % of the least error, {1e3 * best:.1f} mm, of the {len(calm)} points "
          f"within {TV_SHARE:.2f} of dcl's duty variation); presets.DCL_BL_PHI = {DCL_BL_PHI}"
          + ("" if tuple(chosen) == tuple(DCL_BL_PHI) else ": differs"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
