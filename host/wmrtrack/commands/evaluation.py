"""Evaluation: the verification ladder's lockstep (`lockstep`), metrics and plots of run
files (`metrics`, `plot`), Monte Carlo (`sweep`), the report (`report`), the
benchmarks (`bench`)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from ..analysis.metrics import format_table, run_metrics
from ..analysis.plots import plot_run
from ..analysis.runio import read_run
from ..bench import main as bench_main
from ..config import ConfigError
from ..presets import CONTROLLERS
from ..harness.lockstep import check_scenario
from ..harness.sweep import (check_batch, check_sweep_output, make_executor, parse_controllers, parse_vary,
                             rejected_fraction, sweep)
from ..progress import Progress
from ..report import write_report
from ..scenario import load_scenario, with_duration


def register(sub) -> None:
    """The group's subcommands, in the order `wmrtrack --help` lists them."""
    p = sub.add_parser("lockstep", help="MIL-f32 vs SIL bit for bit; MIL-f64 vs SIL per step, and in closed loop "
                       "where it contracts")
    p.add_argument("--scenario", required=True, help="scenario name or TOML path")
    p.add_argument("--duration", type=float, help="override the scenario's duration, s")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(fn=_cmd_lockstep)

    p = sub.add_parser("metrics", help="metrics of run files, side by side")
    p.add_argument("runs", nargs="+", help="run files (.csv or .npz)")
    p.add_argument("--transient", type=float, default=20.0, help="late-window start, s (default 20)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON, run name -> metric -> value")
    p.set_defaults(fn=_cmd_metrics)

    p = sub.add_parser("plot", help="PNG figures of a run file")
    p.add_argument("run", help="run file (.csv or .npz)")
    p.add_argument("--out", required=True, help="directory for the PNGs")
    p.set_defaults(fn=_cmd_plot)

    p = sub.add_parser("sweep", help="Monte Carlo: randomised runs of a scenario with every controller")
    p.add_argument("--scenario", required=True, help="scenario name or TOML path")
    p.add_argument("--runs", type=int, required=True, help="randomised runs per controller")
    p.add_argument("--vary", default="seed", help="what each run draws, e.g. 'm=±20%%,J=±20%%,seed' "
                   "(plant m d r b J caster_offset; seed: disturbance field and sensor noise); default seed")
    p.add_argument("--controller", "--controllers", dest="controller", default=",".join(CONTROLLERS),
                   metavar="C[,C...]", help="one or a comma-separated list, as everywhere; default all "
                   "(--controllers: the old spelling, kept for this release)")
    p.add_argument("--baseline", default="kin-pi", help="the controller the others are compared with run by run "
                   "(paired differences with bootstrap 95 %% intervals); default kin-pi")
    p.add_argument("--model", default="f32", choices=("f64", "f32", "c"),
                   help="batch golden model (f64, f32) or the C core's batch call (c); default f32")
    p.add_argument("--plant", default="c", choices=("c", "numpy"),
                   help="the float64 plant in C (default; one period agrees with numpy's to 1e-12) or the numpy "
                   "reference")
    p.add_argument("--duration", type=float, help="override the scenario's duration, s")
    p.add_argument("--seed", type=int, default=0, help="the sweep's seed: same seed, same numbers")
    p.add_argument("--chunk", type=int, default=50, help="robots per batch call (default 50)")
    p.add_argument("--executor", default="processes", choices=("processes", "serial"),
                   help="processes: one worker per core (default); serial: this process")
    p.add_argument("--workers", type=int, help="worker processes (default: the machine's cores)")
    p.add_argument("--dask", metavar="tcp://HOST:8786", help="hand the chunks to this Dask scheduler instead")
    p.add_argument("--out", help="write every run to FILE.csv or FILE.mcap (a topic per controller), or runs "
                   "and summary to FILE.json")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(fn=_cmd_sweep)

    p = sub.add_parser("report", help="Markdown report with the paper's figures and Table 2, every controller")
    p.add_argument("--out", default="out/report", help="directory to write (default out/report)")
    p.add_argument("--duration", type=float, help="shorten every run to this many seconds")
    p.add_argument("--model", default="c", choices=("f64", "f32", "c"), help="controller model of the runs: "
                   "default c, the C core on the C plant (the float32 golden model bit for bit, tested by lockstep); "
                   "f32 or f64 the golden model on the numpy plant")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(fn=_cmd_report)

    p = sub.add_parser("bench", help="golden-model throughput (a benchmark, not a test)")
    p.add_argument("--steps", type=int, default=2000, help="steps per scalar measurement")
    p.add_argument("--batch", type=int, default=1000, help="robots in the batch measurement")
    p.set_defaults(fn=_cmd_bench)


def _cmd_lockstep(args) -> int:
    verdict = check_scenario(with_duration(load_scenario(args.scenario), args.duration),
                             progress=Progress(args.quiet))
    for line in verdict.lines():
        print(line)
    return 0 if verdict.ok else 1


def _cmd_metrics(args) -> int:
    if not (math.isfinite(args.transient) and args.transient >= 0):
        raise ConfigError(f"--transient {args.transient!r} violates transient >= 0 and finite")
    named = {}
    for p in args.runs:
        key = Path(p).stem
        while key in named:
            key += "'"
        named[key] = run_metrics(read_run(Path(p)), transient=args.transient)
    if args.json:
        print(json.dumps(named, indent=2))
    else:
        print(format_table(named, args.transient))
    return 0


def _cmd_plot(args) -> int:
    cols = read_run(Path(args.run))
    for p in plot_run(cols, Path(args.out), title=Path(args.run).stem):
        print(f"wrote {p}")
    return 0


def _cmd_sweep(args) -> int:
    if args.out:
        check_sweep_output(Path(args.out))
    sc = with_duration(load_scenario(args.scenario), args.duration)
    vary = parse_vary(args.vary)
    controllers = parse_controllers(args.controller, option="--controller")
    if args.baseline not in controllers:
        print(f"error: --baseline {args.baseline} is not among the controllers run ({', '.join(controllers)})",
              file=sys.stderr)
        return 2
    check_batch(sc, args.runs, args.chunk)
    executor = make_executor(args.executor, args.workers, args.dask)
    where = f"Dask at {args.dask}" if args.dask else args.executor
    print(f"sweep {sc.name}: {args.runs} runs x {len(controllers)} controllers, vary {', '.join(map(str, vary))}, "
          f"model {args.model}, plant {args.plant}, seed {args.seed}, chunks of {args.chunk}, on {where}",
          file=sys.stderr)
    try:
        res = sweep(sc, args.runs, vary, controllers, args.model, args.seed, args.chunk, executor,
                    Progress(args.quiet), plant=args.plant)
    except BaseException:
        getattr(executor, "terminate", lambda: None)()      # a process pool's workers end now
        raise
    finally:
        close = getattr(executor, "close", None) or getattr(executor, "shutdown", None)
        close()
    share = rejected_fraction(sc, vary)
    if share > 0:
        print(f"note: {100 * share:.1f} % of independent draws are impossible robots (J - m d^2 <= 0); "
              "they are redrawn", file=sys.stderr)
    print(res.table())
    print(res.statistics_table(args.baseline))
    print(f"{res.robot_steps} robot-steps in {res.seconds:.1f} s ({res.robot_steps / res.seconds:.0f} robot-steps/s)")
    counts = [d.substeps for d in res.draws]
    spread = ("every run's the same" if min(counts) == max(counts) else
              f"the runs' {min(counts)} to {max(counts)}, {sum(counts) / len(counts):.1f} on average (a robot "
              "answering torque faster takes more: docs/measurements.md, \"The plant's integrator\")")
    print(f"RK4 substeps a period: {sc.substeps} for the scenario's robot, {spread}")
    if args.out:
        res.write(Path(args.out), args.baseline)
        print(f"wrote {args.out}")
    return 0


def _cmd_report(args) -> int:
    path = write_report(Path(args.out), args.duration, args.model, Progress(args.quiet))
    print(f"wrote {path}")
    return 0


def _cmd_bench(args) -> int:
    return bench_main(args.steps, args.batch)
