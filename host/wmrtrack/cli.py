"""The `wmrtrack` command."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from .config import ConfigError

CONTROLLERS = {
    "dcl": "time-varying",            # the paper: ESO gain g(t) = (2/pi) atan(eps t)
    "dcl-const-eso": "constant",      # Remark 3's comparison: g = 1
}


def _cmd_sim(args) -> int:
    from .analysis.metrics import format_table, run_metrics
    from .analysis.runio import with_mode_names, write_run
    from .scenario import load_scenario, with_duration
    from .sim.closed_loop import run

    sc = with_duration(load_scenario(args.scenario), args.duration)
    sc = replace(sc, controller=replace(sc.controller, eso_gain=CONTROLLERS[args.controller]))
    rec = run(sc, args.model)
    cols = with_mode_names(rec.robot(0))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        write_run(Path(args.out), cols, sc.name, args.model)
    m = run_metrics(cols)
    if args.json:
        print(json.dumps({"scenario": sc.name, "controller": args.controller, "model": args.model,
                          "out": args.out, "metrics": m}, indent=2))
    elif not args.quiet:
        print(f"scenario {sc.name} ({sc.source}), controller {args.controller}, model {args.model}")
        print(format_table({f"{sc.name}/{args.model}": m}))
    if args.out and not args.json:
        print(f"wrote {args.out}")
    return 0


def _cmd_lockstep(args) -> int:
    from .analysis.agreement import closed_loop_agreement
    from .lockstep import lockstep_scenario
    from .scenario import load_scenario, with_duration
    from .sim.closed_loop import run

    sc = with_duration(load_scenario(args.scenario), args.duration)
    result = lockstep_scenario(sc)
    print(f"MIL-f32 vs SIL, scenario {sc.name}: {result}")
    checks = closed_loop_agreement(run(sc, "f64").robot(0), run(sc, "c").robot(0))
    print("MIL-f64 vs SIL closed loop (max |difference| <= derived bound):")
    for c in checks:
        print("  " + str(c))
    failed = [c.quantity for c in checks if not c.ok]
    if failed:
        print(f"MIL-f64 vs SIL outside tolerance: {', '.join(failed)}")
    return 0 if result.ok and not failed else 1


def _cmd_scenarios(args) -> int:
    from .scenario import list_scenarios
    for sc in list_scenarios():
        print(f"{sc.name:16s} {sc.duration:6g} s  {sc.reference.kind:8s} {sc.description}")
    return 0


def _cmd_metrics(args) -> int:
    from .analysis.metrics import format_table, run_metrics
    from .analysis.runio import read_run
    named = {}
    for p in args.runs:
        key = Path(p).stem
        while key in named:
            key += "'"
        named[key] = run_metrics(read_run(Path(p)), transient=args.transient)
    if args.json:
        print(json.dumps(named, indent=2))
    else:
        print(format_table(named))
    return 0


def _cmd_plot(args) -> int:
    from .analysis.plots import plot_run
    from .analysis.runio import read_run
    cols = read_run(Path(args.run))
    for p in plot_run(cols, Path(args.out), title=Path(args.run).stem):
        print(f"wrote {p}")
    return 0


def _cmd_bench(args) -> int:
    from .bench import main as bench_main
    return bench_main(args.steps, args.batch)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="wmrtrack", description="Double closed-loop WMR tracker "
                                 "(Yang et al. 2020): golden model, simulator and tools.")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("sim", help="run a scenario in closed loop and print its metrics")
    p.add_argument("--scenario", required=True, help="scenario name (see `wmrtrack scenarios`) or TOML path")
    p.add_argument("--controller", default="dcl", choices=sorted(CONTROLLERS))
    p.add_argument("--model", default="f32", choices=("f64", "f32", "c"),
                   help="controller: golden model in f64 or f32 (MIL), or the C core (SIL); default f32")
    p.add_argument("--duration", type=float, help="override the scenario's duration, s")
    p.add_argument("--out", help="write the run to FILE.csv or FILE.npz")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--quiet", action="store_true", help="print no metrics table")
    p.set_defaults(fn=_cmd_sim)

    p = sub.add_parser("lockstep", help="MIL-f32 vs SIL bit for bit, MIL-f64 vs SIL within tolerances")
    p.add_argument("--scenario", required=True, help="scenario name or TOML path")
    p.add_argument("--duration", type=float, help="override the scenario's duration, s")
    p.set_defaults(fn=_cmd_lockstep)

    p = sub.add_parser("scenarios", help="list the scenarios, one line each")
    p.set_defaults(fn=_cmd_scenarios)

    p = sub.add_parser("metrics", help="metrics of run files, side by side")
    p.add_argument("runs", nargs="+", help="run files (.csv or .npz)")
    p.add_argument("--transient", type=float, default=20.0, help="late-window start, s (default 20)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(fn=_cmd_metrics)

    p = sub.add_parser("plot", help="PNG figures of a run file")
    p.add_argument("run", help="run file (.csv or .npz)")
    p.add_argument("--out", required=True, help="directory for the PNGs")
    p.set_defaults(fn=_cmd_plot)

    p = sub.add_parser("bench", help="golden-model throughput (a benchmark, not a test)")
    p.add_argument("--steps", type=int, default=2000, help="steps per scalar measurement")
    p.add_argument("--batch", type=int, default=1000, help="robots in the batch measurement")
    p.set_defaults(fn=_cmd_bench)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from .analysis.runio import RunFileError
    from .core import CoreBuildError
    try:
        return args.fn(args)
    except (ConfigError, RunFileError, FileNotFoundError, CoreBuildError) as exc:
        print(f"wmrtrack: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
