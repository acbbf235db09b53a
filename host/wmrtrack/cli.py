"""The `wmrtrack` command."""

from __future__ import annotations

import argparse
import difflib
import json
import logging
import math
import os
import re
import sys
from time import time_ns
from dataclasses import replace
from pathlib import Path

from .config import CONTROLLERS, ConfigError, with_controller
from .proto.messages import MESSAGES, PROTO_VERSION, SCHEMA_HASH
from .version import __version__

START_TIME_HELP = ("with --out FILE.mcap: the UTC time of the run's t = 0 (ISO 8601 with its zone, "
                   "2026-12-23T10:00:00Z, or now); default the run's own clock, from 1970-01-01T00:00:00Z")

#: what the commands do (files written, ports opened, retries), shown with -v / --verbose
_log = logging.getLogger("wmrtrack")

EXIT_CODES = """exit status:
  0    done, every check passed
  1    a check failed (lockstep, replay or pil found a mismatch), or the board
       faulted, refused a command or did not answer
  2    bad input or usage: an option, a scenario or run file, a capture, a key,
       a parameter out of range, a port that cannot be opened
  130  interrupted (Ctrl-C; `run` stops the board first)
  141  the reader of the output went away (a closed pipe)"""


def _cmd_sim(args) -> int:
    from .analysis.metrics import format_table, run_metrics
    from .sim.events import disturbed_at
    from .progress import Progress
    from .analysis.runio import check_output_path, with_mode_names, write_run
    from .scenario import load_scenario, with_duration
    from .harness.closed_loop import run

    controllers = _controllers(args, "out", "live", "foxglove", "ros2")
    start_ns = _start_time(args)
    if args.out:
        check_output_path(Path(args.out))
    base = with_duration(load_scenario(args.scenario), args.duration)
    live = _streams(args, pace=True, wait_for_client=True)
    metrics = {}
    for name in controllers:
        sc = replace(base, controller=with_controller(base.controller, name))
        with Progress(args.quiet or args.json).stage(f"sim {sc.name} {name}", sc.steps, "step") as bar:
            rec = run(sc, args.model, progress=bar.update, on_step=_live_step(live) if live else None)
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
            print(json.dumps({"scenario": base.name, "controller": controllers[0], "model": args.model,
                              "out": args.out, "metrics": metrics[controllers[0]]}, indent=2))
        else:
            print(json.dumps({"scenario": base.name, "controllers": controllers, "model": args.model,
                              "metrics": metrics}, indent=2))
    elif not args.quiet:
        print(f"scenario {base.name} ({base.source}), controller {', '.join(controllers)}, model {args.model}")
        if len(controllers) == 1:
            print(format_table({f"{base.name}/{args.model}": metrics[controllers[0]]}))
        else:
            print(format_table({f"{name}/{args.model}": m for name, m in metrics.items()}))
    if args.out and not args.json:
        print(f"wrote {args.out}")
    return 0


def _start_time(args) -> int:
    """``--start-time``: when t = 0 of an MCAP run file is, in ns since the Unix epoch (ISO
    8601 with a zone, or ``now``); without it 0, the run's own clock from 1970."""
    from datetime import datetime, timezone
    text = getattr(args, "start_time", None)
    if text is None:
        return 0
    if not (args.out and Path(args.out).suffix == ".mcap"):
        raise ConfigError("--start-time stamps an MCAP file's messages: give --out FILE.mcap")
    if text == "now":
        return time_ns()
    try:
        when = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise ConfigError(f"--start-time {text!r}: expected ISO 8601 (2026-12-23T10:00:00Z) or now") from None
    if when.tzinfo is None:
        raise ConfigError(f"--start-time {text!r}: give the zone (Z for UTC, or +01:00): a time without one is "
                          f"ambiguous")
    return int(round((when - datetime(1970, 1, 1, tzinfo=timezone.utc)).total_seconds() * 1e9))


def _controllers(args, *single: str) -> list[str]:
    """``--controller``: one name or a comma-separated list (every command spells it so);
    the options in ``single`` write one run's output and take one controller."""
    from .harness.sweep import parse_controllers
    names = parse_controllers(args.controller, option="--controller")
    given = [f"--{o}" for o in single if getattr(args, o, None)]
    if len(names) > 1 and given:
        raise ConfigError(f"{' and '.join(given)} write one run: give one --controller, not {args.controller}")
    return names


def _streams(args, pace: bool = False, wait_for_client: bool = False):
    """The live outputs asked for (``--live udp://``, ``--foxglove [HOST:]PORT``,
    ``--ros2``) as one live.Streams, or None. ``wait_for_client``: a run waits for each
    view (Foxglove, ROS 2) to have a subscriber before it starts (a view that starts late
    would miss the start); ``pace``: then at the pace of real time."""
    from .live import LiveStream, Streams
    streams = []
    if getattr(args, "live", None):
        streams.append(LiveStream(args.live))
    if getattr(args, "foxglove", None):
        from .live_foxglove import FoxgloveStream
        streams.append(FoxgloveStream(args.foxglove))
    if getattr(args, "ros2", False):
        from .live_ros2 import Ros2Stream
        streams.append(Ros2Stream())
    if not streams:
        return None
    out = Streams(streams, pace=pace)
    for view in out.views:
        if wait_for_client:
            view.announce_run()
            print(f"{view.announcement}; the run starts when it has a subscriber", file=sys.stderr, flush=True)
            view.wait_for_subscriber()
        else:
            print(view.announcement, file=sys.stderr, flush=True)
    out.start_run()
    return out


def _live_step(live):
    """``on_step`` of closed_loop.run: robot 0's row k to the live view."""
    from .analysis.runio import FAULT_NAMES, MODE_NAMES

    def send(k: int, cols) -> None:
        row = {c: (a[k] if a.ndim == 1 else a[k, 0]) for c, a in cols.items()}
        row["mode"], row["fault"] = MODE_NAMES[int(row["mode"])], FAULT_NAMES[int(row["fault"])]
        live.step(float(row["t"]), row)
    return send


def _cmd_view(args) -> int:
    from .live_view import serve

    return serve(args.url, snapshot=args.snapshot, count=args.count, timeout=args.timeout, window=args.window)


def _cmd_lockstep(args) -> int:
    from .harness.lockstep import check_scenario
    from .progress import Progress
    from .scenario import load_scenario, with_duration

    verdict = check_scenario(with_duration(load_scenario(args.scenario), args.duration),
                             progress=Progress(args.quiet))
    for line in verdict.lines():
        print(line)
    return 0 if verdict.ok else 1


def _cmd_capture(args) -> int:
    from .boards.operate import open_link
    from .boards.capture import capture

    def progress(st):
        rate = st.frames / st.seconds if st.seconds else 0.0
        print(f"\r{st.seconds:7.1f} s  {st.frames} frames ({rate:.0f}/s)  {st.bytes} bytes  "
              f"{st.errors} undecodable", end="", file=sys.stderr, flush=True)

    with open_link(args.port, args.baud, _key(args), Path(args.out), link_id=args.link_id) as link:
        st = capture(link, args.duration, progress)
    print(file=sys.stderr)
    print(f"wrote {args.out}: {st.frames} frames, {st.bytes} bytes in {st.seconds:.1f} s, {st.errors} undecodable")
    return 0


def _board_errors():
    from .boards.operate import BoardError
    from .proto.link import LinkError
    return (BoardError, LinkError)


def _cmd_hello(args) -> int:
    from .boards.describe import hello_lines, state_line
    from .boards.operate import hello, open_link
    with open_link(args.port, args.baud, _key(args), link_id=args.link_id) as link:
        h = hello(link)
        beat = link.recv(1.0, match=lambda m: m.name == "HEARTBEAT")     # the state now
        if link.board_signs is False:
            print("warning: the board has no signing key (signing is off): --key protects nothing here, and "
                  "every command with --key is refused; provision its key (`make provision`)", file=sys.stderr)
    if args.json:
        doc = {k: (v if not hasattr(v, "item") else v.item()) for k, v in h.values.items()}
        if beat is not None:
            doc["heartbeat"] = {k: (v if not hasattr(v, "item") else v.item()) for k, v in beat.values.items()}
        print(json.dumps(doc, indent=2))
        return 0
    print("\n".join(hello_lines(h)))
    print(state_line(beat))
    return 0


def _cmd_params(args) -> int:
    from .boards.operate import check_protocol, hello, open_link, params_toml, read_params
    with open_link(args.port, args.baud, _key(args), link_id=args.link_id) as link:
        h = hello(link)
        check_protocol(h)
        text = params_toml(read_params(link).values, h, args.port)
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    else:
        print(text, end="")
    return 0


def _cmd_configure(args) -> int:
    from .boards.operate import check_protocol, configure, hello, open_link
    from .scenario import load_scenario
    sc = load_scenario(args.scenario)
    with open_link(args.port, args.baud, _key(args), link_id=args.link_id) as link:
        check_protocol(hello(link))
        configure(link, sc)
    print(f"configured: SET_PARAMS and SET_TRAJECTORY of {sc.name} acknowledged")
    return 0


def _cmd_mode(args) -> int:
    from .boards.operate import MODE_RESET, MODE_START, check_protocol, hello, open_link, outputs_at_zero, stop
    with open_link(args.port, args.baud, _key(args), link_id=args.link_id) as link:
        check_protocol(hello(link))
        if args.command == "stop":
            beat = stop(link)
            print(f"stopped: ACK, and HEARTBEAT reports PWM {beat.values['pwm_L']} / {beat.values['pwm_R']}")
        elif args.command == "reset":
            link.command("SET_MODE", mode=MODE_RESET)
            outputs_at_zero(link)
            print("reset: ACK, fault cleared, IDLE, outputs at zero (HEARTBEAT)")
        else:
            link.command("SET_MODE", mode=MODE_START)
            print("started: ACK (the board now needs the host: HEARTBEATs or SENSOR_FRAMEs within its link "
                  "timeout, or it faults link_lost; `wmrtrack run` keeps it alive)")
    return 0


def _cmd_run(args) -> int:
    from .boards.operate import BoardFaulted, open_link, run
    from .scenario import load_scenario, with_duration
    sc = with_duration(load_scenario(args.scenario), args.duration)

    def show(st):
        print("\r" + st.line(link), end="", file=sys.stderr, flush=True)

    live = _streams(args)
    with open_link(args.port, args.baud, _key(args), Path(args.capture) if args.capture else None,
                   live.message if live else None, link_id=args.link_id) as link:
        try:
            st = run(link, sc, sc.duration, args.input, show, args.link_timeout)
        except BoardFaulted as exc:
            print(file=sys.stderr)
            print(f"wmrtrack: {exc}; stopped, outputs at zero (HEARTBEAT)", file=sys.stderr)
            if args.capture:
                print(f"wrote {args.capture}")
            return 1
    print(file=sys.stderr)
    print(f"ran {sc.name} for {st.k + 1} steps; stopped, outputs at zero (HEARTBEAT)")
    if args.capture:
        print(f"wrote {args.capture}")
    return 0


def _cmd_export(args) -> int:
    from .analysis.runio import atomic_write, check_output_path, write_run
    from .boards.capture import export_columns, export_mcap, message_columns, read_capture, write_columns
    target = args.out
    # the old spellings (this release only): --csv F and --npz F, --format X adding its suffix
    for old, suffix in (("csv", ".csv"), ("npz", ".npz")):
        if getattr(args, old):
            print(f"note: export --{old} FILE is now --out FILE{suffix} (--{old} goes in the next release)",
                  file=sys.stderr)
            target = getattr(args, old)
            if not Path(target).suffix:
                target += suffix
    if target is None:
        raise ConfigError("export: give --out FILE.csv|FILE.npz|FILE.mcap")
    target = Path(target)
    if args.format is not None:
        print(f"note: export --format is now the suffix of --out (--format goes in the next release)",
              file=sys.stderr)
        if target.suffix and target.suffix != f".{args.format}":
            raise ConfigError(f"export: --format {args.format} but --out {target} ends in {target.suffix}")
        target = target.with_suffix(f".{args.format}")
    out = check_output_path(target)
    cap = read_capture(Path(args.capture))
    if cap.truncated:
        print(f"note: {args.capture}: the last record is truncated (the capture was cut mid-write); "
              "the records before it are exported", file=sys.stderr)
    if out.suffix == ".mcap":
        counts = {}
        atomic_write(out, lambda tmp: counts.update(export_mcap(cap, tmp)))
        print(f"wrote {out}: {sum(counts.values())} frames on {len(counts)} topics "
              f"({', '.join(f'{t} {n}' for t, n in counts.items())})")
        return 0
    if args.type == "STEP_RESULT" and not args.frames:
        # as a run file: the columns `metrics`, `plot` and the simulator's runs share
        cols = export_columns(cap)
        write_run(out, cols, str(cap.meta.get("port", "")), "capture")
        print(f"wrote {out}: {len(cols['k'])} steps")
        return 0
    cols = message_columns(cap, args.type)
    write_columns(out, cols)
    print(f"wrote {out}: {len(cols['t'])} {args.type} frames, {len(cols) - 3} fields")
    return 0


def _cmd_info(args) -> int:
    from .boards.capture import info_lines, read_capture
    print("\n".join(info_lines(read_capture(Path(args.capture)), args.capture)))
    return 0


def _cmd_replay(args) -> int:
    from .boards.capture import read_capture
    from .boards.replay import replay
    cap = read_capture(Path(args.capture))
    if cap.truncated:
        print("note: the capture's last record is truncated; the records before it are replayed")
    result = replay(cap)
    print(str(result))
    if result.unmatched_results:
        print(f"note: {result.unmatched_results} STEP_RESULTs or STEP_DIGESTs had no SENSOR_FRAME to replay")
    return 0 if result.ok else 1


def _key(args) -> bytes | None:
    from .proto.keys import load_key
    return load_key(args.key) if getattr(args, "key", None) else None


def _cmd_keygen(args) -> int:
    from .proto.keys import generate, write_key
    write_key(Path(args.out), generate(), Path(args.image) if args.image else None)
    print(f"wrote {args.out} (mode 0600): a 32-byte signing key; give it to `--key` of every command "
          "that talks to the board")
    if args.image:
        print(f"wrote {args.image} (mode 0600: it holds the key): the board's key sector; flash it with "
              f"`make provision KEY_IMAGE={args.image}`")
    return 0


def _cmd_pil(args) -> int:
    from .boards.pil import pil
    from .scenario import load_scenario, with_duration
    sc = with_duration(load_scenario(args.scenario), args.duration)
    if args.profile and args.port:
        print("error: --profile needs QEMU's execution trace: leave out --port", file=sys.stderr)
        return 2
    result = pil(sc, url=args.port, elf=Path(args.image) if args.image else None, key=_key(args), capture=Path(args.capture) if args.capture else None,
                 profile=Path(args.profile) if args.profile else None,
                 results="full" if args.full_results else "digest")
    for line in result.lines():
        print(line)
    return 0 if result.ok else 1


def _cmd_hil(args) -> int:
    from .analysis.metrics import format_table, run_metrics
    from .sim.events import disturbed_at
    from .analysis.runio import check_output_path, with_mode_names, write_run
    from .boards.pil import build_image
    from .hil.session import run_hil
    from .progress import Progress
    from .scenario import load_scenario, with_duration

    controllers = _controllers(args, "out", "capture", "live", "foxglove", "ros2")
    start_ns = _start_time(args)
    if args.out:
        check_output_path(Path(args.out))
    base = with_duration(load_scenario(args.scenario), args.duration)
    image = build_image(Path(args.image) if args.image else None)
    _log.info("image %s", image)
    live = _streams(args, wait_for_client=True)
    # Foxglove and ROS 2 get the run's own channels (the true pose, the step table): each
    # step's STEP_RESULT, so the image sends them whole; UDP gets the image's frames
    views = live.views if live else []
    for v in views:
        v.board_poses = False                   # (the steps carry the pose: the true one)
    full = args.full_results or bool(views)
    ok, reports = True, {}
    for name in controllers:
        sc = replace(base, controller=with_controller(base.controller, name))
        with Progress(args.quiet or args.json).stage(f"hil {sc.name} {name}", sc.steps, "step") as bar:
            result = run_hil(sc, image, capture=Path(args.capture) if args.capture else None, key=_key(args),
                             progress=bar.update, results="full" if full else "digest", live=live,
                             on_step=(lambda t, row: [v.step(t, row) for v in views]) if views else None)
        cols = with_mode_names(result.columns)
        if args.out and result.steps:
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            write_run(Path(args.out), cols, sc.name, "hil", start_ns)
        m = run_metrics(cols, disturbed_at=disturbed_at(sc)) if result.steps else {}
        reports[name] = (result, m)
        ok = ok and result.ok
    if live:
        live.close()
        print(live.report("frames"), file=sys.stderr)
    if args.json:
        runs = {name: {"ok": r.ok, "lines": r.lines(), "metrics": m} for name, (r, m) in reports.items()}
        if len(controllers) == 1:
            print(json.dumps({"scenario": base.name, "controller": controllers[0], "model": "hil", "out": args.out,
                              **runs[controllers[0]]}, indent=2))
        else:
            print(json.dumps({"scenario": base.name, "controllers": controllers, "model": "hil", "ok": ok,
                              "runs": runs}, indent=2))
    else:
        for name, (result, _) in reports.items():
            for line in result.lines():
                print(line if len(controllers) == 1 else f"{name}: {line}")
        shown = {(f"{base.name}/hil" if len(controllers) == 1 else f"{name}/hil"): m
                 for name, (_, m) in reports.items() if m}
        if not args.quiet and shown:
            print(f"scenario {base.name} ({base.source}), controller {', '.join(controllers)}, the image on the HIL")
            print(format_table(shown))
    if args.capture and not args.json:
        print(f"wrote {args.capture}")
    if args.out and not args.json and any(r.steps for r, _ in reports.values()):
        print(f"wrote {args.out}")
    return 0 if ok else 1


def _cmd_board(args) -> int:
    from .boards.virtual_board import serve, serve_pty
    if (args.hil or args.qemu) and (args.live or args.foxglove or args.ros2):
        given = "live" if args.live else "foxglove" if args.foxglove else "ros2"
        raise ConfigError(f"board --{'hil' if args.hil else 'qemu'} --{given}: the board's UART goes to the client "
                          "alone; stream from the client (`wmrtrack run --live`, `--foxglove` or `--ros2`)")
    live = _streams(args)
    if args.hil:
        from .boards.pil import build_image
        from .hil.serve import serve_pty as serve_hil
        from .scenario import load_scenario
        return serve_hil(load_scenario(args.scenario), build_image(Path(args.image) if args.image else None),
                         key=_key(args))
    if args.qemu:
        return _serve_qemu(_key(args), Path(args.image) if args.image else None)
    if args.pty:
        return serve_pty(key=_key(args), live=live)
    return serve(args.listen, once=args.once, key=_key(args), live=live)


def _serve_qemu(key: bytes | None, image: Path | None) -> int:
    """The STM32F407 image on QEMU until interrupted, its USART1 at the URL printed alone
    on the first line (QEMU starts the guest when the first client connects, and takes
    the next client when one leaves: the board keeps its state between commands)."""
    import time

    from .boards.pil import Qemu, build_image
    q = Qemu(build_image(image), key=key)
    try:
        q.wait_listening()
        print(q.url, flush=True)
        while q.proc.poll() is None:
            time.sleep(0.2)
        print(f"QEMU exited: {q.proc.stderr.read().decode(errors='replace')}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    finally:
        q.stop()


def _cmd_scenarios(args) -> int:
    from .scenario import list_scenarios
    scenarios = list_scenarios()
    width = max(len(sc.name) for sc in scenarios)
    for sc in scenarios:
        print(f"{sc.name:{width}s} {sc.duration:6g} s  {sc.reference.kind:8s} {sc.description}")
    return 0


def _cmd_metrics(args) -> int:
    from .analysis.metrics import format_table, run_metrics
    from .analysis.runio import read_run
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
    from .analysis.plots import plot_run
    from .analysis.runio import read_run
    cols = read_run(Path(args.run))
    for p in plot_run(cols, Path(args.out), title=Path(args.run).stem):
        print(f"wrote {p}")
    return 0


def _cmd_sweep(args) -> int:
    from .progress import Progress
    from .scenario import load_scenario, with_duration
    from .harness.sweep import (check_batch, check_sweep_output, make_executor, parse_controllers, parse_vary,
                        rejected_fraction, sweep)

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
    if args.out:
        res.write(Path(args.out), args.baseline)
        print(f"wrote {args.out}")
    return 0


def _cmd_report(args) -> int:
    from .progress import Progress
    from .report import write_report

    path = write_report(Path(args.out), args.duration, args.model, Progress(args.quiet))
    print(f"wrote {path}")
    return 0


def _cmd_completion(args) -> int:
    import shtab
    print(shtab.complete(build_parser(), shell=args.shell), end="")
    return 0


def _cmd_bench(args) -> int:
    from .bench import main as bench_main
    return bench_main(args.steps, args.batch)


class _Parser(argparse.ArgumentParser):
    """argparse, with a mistake told where it was made: an unknown option of a subcommand
    is refused by that subcommand (its usage, not the top level's) with the closest of its
    options, and an unknown subcommand or choice with the closest one."""

    _given: list[str] = []

    def parse_known_args(self, args=None, namespace=None):
        self._given = list(sys.argv[1:] if args is None else args)
        namespace, extras = super().parse_known_args(args, namespace)
        options = [a for a in extras if a.startswith("-") and a != "-"]
        if options and self._subparsers is None:          # a subcommand's own parser (or one without any)
            self._unknown(options[0])
        return namespace, extras

    def _unknown(self, option: str) -> None:
        word = option.split("=", 1)[0]
        close = difflib.get_close_matches(word, [o for o in self._option_string_actions if o.startswith("--")],
                                          n=1, cutoff=0.6)
        self.error(f"unrecognized option {word}" + (f" (did you mean {close[0]}?)" if close else ""))

    def error(self, message):
        if message.startswith("the following arguments are required") and self._subparsers is None:
            # a misspelt option is the likelier mistake (`sim --scenarios paper`): say that first
            known = list(self._option_string_actions)
            for a in self._given:
                word = a.split("=", 1)[0]
                if word.startswith("--") and not any(k.startswith(word) for k in known):
                    self._unknown(word)
        m = re.match(r"argument (\S+): invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if m:
            choices = [c.strip().strip("'") for c in m.group(3).split(",")]
            close = difflib.get_close_matches(m.group(2), choices, n=1, cutoff=0.6)
            if close:
                message += f"; did you mean {close[0]}?"
        super().error(message)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="wmrtrack", description="Double closed-loop WMR tracker "
                 "(Yang et al. 2020): golden model, simulator and tools.",
                 epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-v", "--verbose", action="count", default=0, help="say what the command does: files "
                    "written, ports opened, retries, children started (-vv: more)")
    ap.add_argument("--version", action="version", help="print the version (the firmware built from this tree "
                    "reports the same in HELLO) and the protocol, then exit",
                    version=f"wmrtrack {__version__} (firmware {__version__}, protocol {PROTO_VERSION}, "
                    f"schema {SCHEMA_HASH:08x})")
    sub = ap.add_subparsers(dest="command", required=True)
    add_parser = sub.add_parser

    def with_verbose(*a, **k):
        """Every subcommand takes -v too, beside its --quiet (`wmrtrack sim -v ...`)."""
        p = add_parser(*a, **k)
        p.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                       help="say what the command does (files, ports, retries); -vv: more")
        return p
    sub.add_parser = with_verbose

    p = sub.add_parser("sim", help="run a scenario in closed loop and print its metrics")
    p.add_argument("--scenario", required=True, help="scenario name (see `wmrtrack scenarios`) or TOML path")
    p.add_argument("--controller", default="dcl", metavar="C[,C...]",
                   help="one, or a comma-separated list whose metrics are printed side by side: dcl: the paper's "
                   "double loop (default); dcl-bl: with a boundary layer; dcl-const-eso: g = 1; kin-pi: PI "
                   "velocity loops; kin-only: ideal velocity tracking")
    p.add_argument("--model", default="f32", choices=("f64", "f32", "c"),
                   help="controller: golden model in f64 or f32 (MIL), or the C core (SIL); default f32")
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

    p = sub.add_parser("view", help="draw a live stream (`--live` of sim, run or board): the path, errors, duties "
                       "and estimates, in a window or into a PNG")
    p.add_argument("url", metavar="udp://HOST:PORT", help="the address to listen on, as given to --live")
    p.add_argument("--snapshot", metavar="FILE.png", help="no window: draw --count samples into this PNG and exit")
    p.add_argument("--count", type=int, default=1000, help="samples before the snapshot (default 1000)")
    p.add_argument("--timeout", type=float, default=60.0, help="the snapshot waits at most this long, s "
                   "(default 60; exit 1 if nothing came)")
    p.add_argument("--window", type=float, default=10.0, help="seconds of the time series shown (default 10)")
    p.set_defaults(fn=_cmd_view)

    p = sub.add_parser("lockstep", help="MIL-f32 vs SIL bit for bit; MIL-f64 vs SIL per step, and in closed loop where it contracts")
    p.add_argument("--scenario", required=True, help="scenario name or TOML path")
    p.add_argument("--duration", type=float, help="override the scenario's duration, s")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(fn=_cmd_lockstep)

    def board_args(p):
        p.add_argument("--port", required=True, help="pyserial URL of the board: /dev/ttyUSB0, COM3, "
                       "socket://host:port (QEMU, `board --listen`; tcp://host:port is the same), "
                       "rfc2217://host:port, the path `board --pty` printed")
        p.add_argument("--baud", type=int, default=460800, help="baud rate of a serial port (default 460800, "
                       "the STM32F407's; a 115200-baud radio: 115200)")
        p.add_argument("--key", help="signing key file (wmrtrack keygen), when the board has one provisioned")
        p.add_argument("--link-id", type=int, default=0, choices=range(256), metavar="0..255",
                       help="with --key: the link id to sign as (the board keeps a counter per link id; "
                       "another one recovers from a counter that went ahead); default 0")

    p = sub.add_parser("hello", help="the board's HELLO: firmware, protocol, timing, link, streams, missing "
                       "peripherals, last fault")
    board_args(p)
    p.add_argument("--json", action="store_true", help="print the fields as JSON")
    p.set_defaults(fn=_cmd_hello)

    p = sub.add_parser("params", help="the board's configuration (GET_PARAMS) as a scenario file")
    board_args(p)
    p.add_argument("--out", help="scenario file to write (default: print it)")
    p.set_defaults(fn=_cmd_params)

    p = sub.add_parser("configure", help="send a scenario's configuration and reference (SET_PARAMS, SET_TRAJECTORY)")
    board_args(p)
    p.add_argument("--scenario", required=True, help="scenario name or TOML path")
    p.set_defaults(fn=_cmd_configure)

    for name, text in (("start", "start the controller (IDLE -> RUN)"),
                       ("stop", "stop (RUN -> IDLE), the outputs confirmed at zero"),
                       ("reset", "clear a latched fault (back to IDLE), the outputs confirmed at zero")):
        p = sub.add_parser(name, help=text)
        board_args(p)
        p.set_defaults(fn=_cmd_mode)

    p = sub.add_parser("run", help="configure, start, keep the link alive with a live status line, stop "
                       "(at the end, on Ctrl-C or at a fault) with the outputs confirmed at zero")
    board_args(p)
    p.add_argument("--scenario", required=True, help="scenario name or TOML path: configuration and reference, "
                   "and the simulated plant with --input frames")
    p.add_argument("--duration", type=float, help="seconds to run (default: the scenario's duration)")
    p.add_argument("--input", choices=("sensors", "frames"), default="sensors",
                   help="sensors: the board's own (a robot; default); frames: the host simulates the scenario's "
                   "plant and sends each SENSOR_FRAME (hardware- or processor-in-the-loop)")
    p.add_argument("--link-timeout", type=int, default=500, metavar="MS",
                   help="the board faults link_lost after this much silence (one period .. 2000 ms; default 500)")
    p.add_argument("--capture", help="record both directions to this capture file (kept on a fault or Ctrl-C)")
    p.add_argument("--ros2", action="store_true", help="publish the board's STEP_RESULTs on DDS under ROS 2's "
                   "names (rt/odom: the estimate, rt/tf, rt/cmd_vel; domain ROS_DOMAIN_ID)")
    p.add_argument("--foxglove", metavar="[HOST:]PORT", help="serve every frame from the board live to Foxglove "
                   "(WebSocket: /board/<type>, and /estimate, /reference, /cmd_vel, /tf from its STEP_RESULTs)")
    p.add_argument("--live", metavar="udp://HOST:PORT", help="stream every frame from the board as JSON over UDP "
                   "(PlotJuggler's UDP server, or any listener)")
    p.set_defaults(fn=_cmd_run)

    p = sub.add_parser("capture", help="record every frame both ways, after asking for HELLO and PARAMS, losslessly")
    board_args(p)
    p.add_argument("--out", required=True, help="capture file to write")
    p.add_argument("--duration", type=float, help="seconds to record (default: until Ctrl-C)")
    p.set_defaults(fn=_cmd_capture)

    p = sub.add_parser("export", help="a capture's frames of one type as CSV or NPZ, or all of them as MCAP "
                       "(Foxglove, ros2 bag), in physical units")
    p.add_argument("capture", help="capture file (`capture`, `run --capture`, `pil --capture`)")
    p.add_argument("--type", default="STEP_RESULT", type=str.upper, metavar="NAME",
                   help="message type: " + ", ".join(sorted(MESSAGES)) + " (default STEP_RESULT, written as a run "
                   "file that `metrics` and `plot` read)")
    p.add_argument("--frames", action="store_true", help="STEP_RESULT as its frames (t, origin, frame_seq, fields) "
                   "instead of a run file")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--out", help="FILE.csv (PlotJuggler reads it), FILE.npz or FILE.mcap (every type, a topic per "
                   "type and side): the suffix decides")
    # the spellings before --out decided alone, kept for this release (docs/protocol.md says so)
    g.add_argument("--csv", help=argparse.SUPPRESS)
    g.add_argument("--npz", help=argparse.SUPPRESS)
    p.add_argument("--format", choices=("csv", "npz", "mcap"), help=argparse.SUPPRESS)
    p.set_defaults(fn=_cmd_export)

    p = sub.add_parser("info", help="what a capture holds: span, frames per type and side, errors and losses, "
                       "the board's HELLO and PARAMS")
    p.add_argument("capture", help="capture file")
    p.set_defaults(fn=_cmd_info)

    p = sub.add_parser("replay", help="captured SENSOR_FRAMEs through the C core, bit for bit against STEP_RESULTs")
    p.add_argument("capture", help="capture file holding the board's PARAMS, SENSOR_FRAMEs and STEP_RESULTs "
                   "or STEP_DIGESTs")
    p.set_defaults(fn=_cmd_replay)

    p = sub.add_parser("pil", help="the firmware image on QEMU (or a board) in the loop, bit for bit vs SIL and MIL")
    p.add_argument("--scenario", required=True, help="scenario name or TOML path")
    p.add_argument("--duration", type=float, help="override the scenario's duration, s")
    p.add_argument("--port", help="a board's pyserial URL instead of QEMU (socket://127.0.0.1:PORT, /dev/ttyUSB0)")
    p.add_argument("--image", help="the firmware ELF QEMU runs (default: `make firmware` in the source tree, "
                   "or $WMRTRACK_FIRMWARE)")
    p.add_argument("--key", help="signing key file (wmrtrack keygen): sign every frame; QEMU gets it as provisioned")
    p.add_argument("--capture", help="record both directions to this capture file (`wmrtrack replay` re-runs it)")
    p.add_argument("--profile", metavar="CSV", help="instructions per function of the step and the period from "
                   "QEMU's execution trace, printed and written to CSV (QEMU only; a trace costs about 10x the time: "
                   "keep --duration short)")
    p.add_argument("--full-results", action="store_true", help="the board sends every step's whole STEP_RESULT "
                   "(198 B) instead of a STEP_DIGEST (34 B) of it; either way a mismatch is reported by step and field")
    p.set_defaults(fn=_cmd_pil)

    p = sub.add_parser("hil", help="the flashed image in sensors mode on the virtual HIL (an emulated STM32F407, "
                       "every peripheral at register level) in closed loop with the simulator, bit for bit vs SIL")
    p.add_argument("--scenario", required=True, help="scenario name or TOML path, with raw sensors "
                   "(paper-sensors-pwm, field-raw, field)")
    p.add_argument("--controller", default="dcl", metavar="C[,C...]", help="one or a comma-separated list, "
                   "as for `sim` (default dcl)")
    p.add_argument("--duration", type=float, help="override the scenario's duration, s")
    p.add_argument("--image", help="the firmware ELF (default: `make firmware` in the source tree, or "
                   "$WMRTRACK_FIRMWARE)")
    p.add_argument("--capture", help="record both directions and each period's SENSOR_FRAME of what the models gave "
                   "the image (`wmrtrack replay` re-runs it)")
    p.add_argument("--key", help="signing key file: the machine has it provisioned, and every frame is signed")
    p.add_argument("--out", help="write the run to FILE.csv, FILE.npz or FILE.mcap (as `sim --out`)")
    p.add_argument("--start-time", metavar="WHEN", help=START_TIME_HELP)
    p.add_argument("--full-results", action="store_true", help="the image sends every step's whole STEP_RESULT "
                   "instead of a STEP_DIGEST: a mismatch then names its field (slower)")
    p.add_argument("--ros2", action="store_true", help="publish the run on DDS under ROS 2's names, as `sim "
                   "--ros2` (the true pose, the image's outputs; the image then sends each STEP_RESULT whole); it "
                   "starts when a subscriber matches")
    p.add_argument("--foxglove", metavar="[HOST:]PORT", help="serve the run live to Foxglove on the MCAP file's "
                   "channels (the true pose beside the image's STEP_RESULTs) and the image's frames by type, as "
                   "fast as the machine runs; it starts when Foxglove subscribes")
    p.add_argument("--live", metavar="udp://HOST:PORT", help="stream every frame the image sends (its TELEMETRY "
                   "every other period) as JSON over UDP, as fast as the machine runs (`wmrtrack view`, PlotJuggler)")
    p.add_argument("--json", action="store_true", help="print the verdict and metrics as JSON")
    p.add_argument("--quiet", action="store_true", help="no metrics table and no progress bar")
    p.set_defaults(fn=_cmd_hil)

    p = sub.add_parser("board", help="a board to talk to without hardware: the firmware application on the host "
                       "board (virtual), the firmware image on QEMU, or on the virtual HIL")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--listen", metavar="socket://HOST:PORT", help="serve clients one at a time, each a fresh "
                   "boot, at the URL `--port` then reaches (tcp://HOST:PORT is the same)")
    g.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal, a serial line for every "
                   "command (its path is printed alone on the first line)")
    g.add_argument("--qemu", action="store_true", help="not the host board: the STM32F407 image on QEMU, its "
                   "USART1 at the socket:// URL printed alone on the first line")
    g.add_argument("--hil", action="store_true", help="the STM32F407 image on the virtual HIL (every peripheral "
                   "modelled, --scenario's robot behind its pins), paced to real time, on a new pseudo-terminal "
                   "whose path is printed alone on the first line: `run --input sensors` rehearses the robot")
    p.add_argument("--scenario", default="field", help="with --hil: the robot behind the pins (plant, sensors; "
                   "default field)")
    p.add_argument("--image", help="with --qemu or --hil: the firmware ELF to run (default: `make firmware` in "
                   "the source tree, or $WMRTRACK_FIRMWARE)")
    p.add_argument("--once", action="store_true", help="serve one connection, then exit")
    p.add_argument("--ros2", action="store_true", help="publish the board's STEP_RESULTs on DDS under ROS 2's "
                   "names (rt/odom: the estimate, rt/tf, rt/cmd_vel; domain ROS_DOMAIN_ID)")
    p.add_argument("--foxglove", metavar="[HOST:]PORT", help="(host board) also serve every frame it sends live "
                   "to Foxglove (WebSocket, as `run --foxglove`)")
    p.add_argument("--live", metavar="udp://HOST:PORT", help="(host board) also stream every frame it sends as "
                   "JSON over UDP, for PlotJuggler's UDP server or any listener")
    p.add_argument("--key", help="signing key file (wmrtrack keygen): the board has it provisioned, and "
                   "commands need a valid tag")
    p.set_defaults(fn=_cmd_board)

    p = sub.add_parser("keygen", help="a new signing key for a board (file mode 0600), and its key-sector image")
    p.add_argument("--out", required=True, help="key file to write (never overwritten)")
    p.add_argument("--image", help="also write the board's key sector image (make provision KEY_IMAGE=...)")
    p.set_defaults(fn=_cmd_keygen)

    p = sub.add_parser("scenarios", help="list the scenarios, one line each")
    p.set_defaults(fn=_cmd_scenarios)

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
    p.add_argument("--model", default="f32", choices=("f64", "f32", "c"), help="controller model; default f32")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(fn=_cmd_report)

    p = sub.add_parser("completion", help="the shell completion script for bash or zsh, printed (install: "
                       "wmrtrack completion bash > ~/.local/share/bash-completion/completions/wmrtrack; zsh: "
                       "wmrtrack completion zsh > ~/.zfunc/_wmrtrack with ~/.zfunc on fpath)")
    p.add_argument("shell", choices=("bash", "zsh"), help="the shell the script is for")
    p.set_defaults(fn=_cmd_completion)

    p = sub.add_parser("bench", help="golden-model throughput (a benchmark, not a test)")
    p.add_argument("--steps", type=int, default=2000, help="steps per scalar measurement")
    p.add_argument("--batch", type=int, default=1000, help="robots in the batch measurement")
    p.set_defaults(fn=_cmd_bench)
    return ap


def main(argv: list[str] | None = None) -> int:
    from .children import stop_on_termination
    args = build_parser().parse_args(argv)
    logging.basicConfig(format="wmrtrack: %(message)s", stream=sys.stderr,
                        level=logging.WARNING - 10 * min(args.verbose, 2))
    stop_on_termination()
    from .analysis.runio import RunFileError
    from .core import CoreBuildError
    from .boards.capture import CaptureError
    from .proto.keys import KeyError_
    from .hil.bus import HilBuildError, MachineStop
    from .hil.image import ImageError
    from .hil.machine import BoardPinsError
    from .hil.session import HilError
    try:
        return args.fn(args)
    except MachineStop as exc:
        print(f"wmrtrack: the HIL machine stopped: {exc}", file=sys.stderr)
        return 1
    except (HilError, HilBuildError, ImageError, BoardPinsError) as exc:
        print(f"wmrtrack: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # the reader went away (`wmrtrack sim --json | head`): nothing more to say, and
        # Python's own flush at exit must not complain either
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except _board_errors() as exc:
        print(f"wmrtrack: error: {exc}", file=sys.stderr)
        return 1
    except (ConfigError, RunFileError, FileNotFoundError, CoreBuildError, CaptureError, KeyError_, OSError,
            RuntimeError) as exc:
        print(f"wmrtrack: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:            # Ctrl-C, or SIGTERM / SIGHUP (children.Terminated)
        return 128 + getattr(exc, "signum", 2)


if __name__ == "__main__":
    sys.exit(main())
