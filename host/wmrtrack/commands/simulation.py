"""Simulation: a scenario in closed loop (`sim`), its live view (`view`), the scenarios
(`scenarios`)."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

from .common import START_TIME_HELP, live_step, live_streams, selected_controllers, start_time
from ..analysis.metrics import format_table, run_metrics
from ..analysis.runio import check_output_path, with_mode_names, write_run
from ..presets import controllers_help, with_controller
from ..harness.closed_loop import run
from ..live.view import serve
from ..progress import Progress
from ..scenario import list_scenarios, load_scenario, with_duration
from ..sim.events import disturbed_at


def register(sub) -> None:
    """The group's subcommands, in the order `wmrtrack --help` lists them."""
    p = sub.add_parser("sim", help="run a scenario in closed loop and print its metrics")
    p.add_argument("--scenario", required=True, help="scenario name (see `wmrtrack scenarios`) or TOML path")
    p.add_argument("--controller", default="dcl", metavar="C[,C...]",
                   help="one, or a comma-separated list whose metrics are printed side by side (default dcl). "
                   + controllers_help().replace("%", "%%"))
    p.add_argument("--model", default="f32", choices=("f64", "f32", "c"),
                   help="controller: golden model in f64 or f32 (MIL), or the C core (SIL); default f32")
    p.add_argument("--plant", choices=("c", "numpy"), help="the float64 plant: in C (default with --model c, "
                   "whose runs then go in C whole) or numpy, the reference (default with the golden "
                   "model); one period of the two agrees to rounding, a whole run within 1e-9 m")
    p.add_argument("--duration", type=float, help="override the scenario's duration, s")
    p.add_argument("--out", help="write the run to FILE.csv, FILE.npz or FILE.mcap (Foxglove, ros2 bag: the pose "
                   "as nav_msgs/Odometry, the command as geometry_msgs/Twist, every column on /wmrtrack/step)")
    p.add_argument("--start-time", metavar="WHEN", help=START_TIME_HELP)
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--quiet", action="store_true", help="print no metrics table and no progress bar")
    p.add_argument("--ros2", action="store_true", help="publish the run on DDS under ROS 2's names (rt/odom, "
                   "rt/tf, rt/cmd_vel, rt/wmrtrack/step; domain ROS_DOMAIN_ID): `ros2 topic echo /odom` sees it; "
                   "the run starts when a subscriber matches")
    p.add_argument("--foxglove", metavar="[HOST:]PORT", help="serve the run live to Foxglove (WebSocket, the MCAP "
                   "file's channels and schemas: /odom, /estimate, /reference, /cmd_vel, /tf, /wmrtrack/step); it "
                   "starts when Foxglove subscribes and keeps the pace of real time; HOST defaults to 127.0.0.1")
    p.add_argument("--live", metavar="udp://HOST:PORT", help="stream each step as JSON over UDP at the pace of "
                   "real time, for PlotJuggler's UDP server (JSON, timestamp field t) or any listener")
    p.set_defaults(fn=_cmd_sim)

    p = sub.add_parser("scenarios", help="list the scenarios, one line each")
    p.set_defaults(fn=_cmd_scenarios)

    p = sub.add_parser("view", help="draw a live stream (`--live` of sim, run or board): the path, errors, duties "
                       "and estimates, in a window or into a PNG")
    p.add_argument("url", metavar="udp://HOST:PORT", help="the address to listen on, as given to --live")
    p.add_argument("--snapshot", metavar="FILE.png", help="no window: draw --count samples into this PNG and exit")
    p.add_argument("--count", type=int, default=1000, help="samples before the snapshot (default 1000)")
    p.add_argument("--timeout", type=float, default=60.0, help="the snapshot waits at most this long, s "
                   "(default 60; exit 1 if nothing came)")
    p.add_argument("--window", type=float, default=10.0, help="seconds of the time series shown (default 10)")
    p.set_defaults(fn=_cmd_view)


def _cmd_sim(args) -> int:
    controllers = selected_controllers(args, "out", "live", "foxglove", "ros2")
    start_ns = start_time(args)
    if args.out:
        check_output_path(Path(args.out))
    base = with_duration(load_scenario(args.scenario), args.duration)
    plant = args.plant or ("c" if args.model == "c" else "numpy")
    live = live_streams(args, pace=True, wait_for_client=True)
    metrics = {}
    for name in controllers:
        sc = replace(base, controller=with_controller(base.controller, name))
        with Progress(args.quiet or args.json).stage(f"sim {sc.name} {name}", sc.steps, "step") as bar:
            rec = run(sc, args.model, plant_backend=plant, progress=bar.update,
                      on_step=live_step(live) if live else None)
        cols = with_mode_names(rec.robot(0))
        if args.out:
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            write_run(Path(args.out), cols, sc.name, args.model, start_ns)
        metrics[name] = run_metrics(cols, disturbed_at=disturbed_at(sc))
    if live:
        live.close()
        print(live.report("steps"), file=sys.stderr)
    if args.json:
        if len(controllers) == 1:
            print(json.dumps({"scenario": base.name, "controller": controllers[0], "model": args.model, "plant": plant,
                              "out": args.out, "metrics": metrics[controllers[0]]}, indent=2))
        else:
            print(json.dumps({"scenario": base.name, "controllers": controllers, "model": args.model, "plant": plant,
                              "metrics": metrics}, indent=2))
    elif not args.quiet:
        print(f"scenario {base.name} ({base.source}), controller {', '.join(controllers)}, model {args.model}, "
              f"plant {plant}")
        if len(controllers) == 1:
            print(format_table({f"{base.name}/{args.model}": metrics[controllers[0]]}))
        else:
            print(format_table({f"{name}/{args.model}": m for name, m in metrics.items()}))
    if args.out and not args.json:
        print(f"wrote {args.out}")
    return 0


def _cmd_scenarios(args) -> int:
    scenarios = list_scenarios()
    width = max(len(sc.name) for sc in scenarios)
    for sc in scenarios:
        print(f"{sc.name:{width}s} {sc.duration:6g} s  {sc.reference.kind:8s} {sc.description}")
    return 0


def _cmd_view(args) -> int:
    return serve(args.url, snapshot=args.snapshot, count=args.count, timeout=args.timeout, window=args.window)
