"""Board operation: a board over its link (`hello`, `params`, `configure`, `start`, `stop`,
`reset`, `run`), a board without hardware (`board`: the host board, QEMU, the virtual
HIL), its key (`keygen`), and the image in the loop (`pil` on QEMU, `hil` on the virtual
HIL)."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from .common import START_TIME_HELP, board_args, live_streams, log, selected_controllers, signing_key, start_time
from ..analysis.metrics import format_table, run_metrics
from ..analysis.runio import check_output_path, with_mode_names, write_run
from ..boards.describe import hello_lines, state_line
from ..boards.operate import (MODE_RESET, MODE_START, BoardFaulted, check_protocol, configure, hello, open_link,
                              outputs_at_zero, params_toml, read_params, run, stop)
from ..boards.pil import Qemu, build_image, pil
from ..boards.virtual_board import serve, serve_pty
from ..config import ConfigError
from ..presets import with_controller
from ..hil.serve import serve_pty as serve_hil
from ..hil.session import run_hil
from ..progress import Progress
from ..proto.keys import generate, write_key
from ..scenario import load_scenario, with_duration
from ..sim.events import disturbed_at


def register(sub) -> None:
    """The group's subcommands, in the order `wmrtrack --help` lists them."""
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

    p = sub.add_parser("pil", help="the firmware image on QEMU (or a board) in the loop, bit for bit vs SIL and MIL")
    p.add_argument("--scenario", required=True, help="scenario name or TOML path")
    p.add_argument("--duration", type=float, help="override the scenario's duration, s")
    p.add_argument("--port", help="a board's pyserial URL instead of QEMU (socket://127.0.0.1:PORT, /dev/ttyUSB0)")
    p.add_argument("--image", help="the firmware ELF QEMU runs (default: `make firmware` in the source tree, "
                   "or $WMRTRACK_FIRMWARE)")
    p.add_argument("--key", help="signing key file (wmrtrack keygen): sign every frame; QEMU gets it as provisioned")
    p.add_argument("--capture", help="record both directions to this capture file (`wmrtrack replay` re-runs it)")
    p.add_argument("--profile", metavar="CSV", help="instructions per function of the step and the period from "
                   "QEMU's execution trace, printed and written to CSV, and per source line (the step's own by the "
                   "function inlined there) to CSV's .lines.csv beside it (QEMU only; a trace costs about 10x the "
                   "time: keep --duration short)")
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


def _cmd_hello(args) -> int:
    with open_link(args.port, args.baud, signing_key(args), link_id=args.link_id) as link:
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
    with open_link(args.port, args.baud, signing_key(args), link_id=args.link_id) as link:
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
    sc = load_scenario(args.scenario)
    with open_link(args.port, args.baud, signing_key(args), link_id=args.link_id) as link:
        check_protocol(hello(link))
        configure(link, sc)
    print(f"configured: SET_PARAMS and SET_TRAJECTORY of {sc.name} acknowledged")
    return 0


def _cmd_mode(args) -> int:
    with open_link(args.port, args.baud, signing_key(args), link_id=args.link_id) as link:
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
    sc = with_duration(load_scenario(args.scenario), args.duration)

    def show(st):
        print("\r" + st.line(link), end="", file=sys.stderr, flush=True)

    live = live_streams(args)
    with open_link(args.port, args.baud, signing_key(args), Path(args.capture) if args.capture else None,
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


def _cmd_board(args) -> int:
    if (args.hil or args.qemu) and (args.live or args.foxglove or args.ros2):
        given = "live" if args.live else "foxglove" if args.foxglove else "ros2"
        raise ConfigError(f"board --{'hil' if args.hil else 'qemu'} --{given}: the board's UART goes to the client "
                          "alone; stream from the client (`wmrtrack run --live`, `--foxglove` or `--ros2`)")
    live = live_streams(args)
    if args.hil:
        return serve_hil(load_scenario(args.scenario), build_image(Path(args.image) if args.image else None),
                         key=signing_key(args))
    if args.qemu:
        return _serve_qemu(signing_key(args), Path(args.image) if args.image else None)
    if args.pty:
        return serve_pty(key=signing_key(args), live=live)
    return serve(args.listen, once=args.once, key=signing_key(args), live=live)


def _serve_qemu(key: bytes | None, image: Path | None) -> int:
    """The STM32F407 image on QEMU until interrupted, its USART1 at the URL printed alone
    on the first line (QEMU starts the guest when the first client connects, and takes
    the next client when one leaves: the board keeps its state between commands)."""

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


def _cmd_keygen(args) -> int:
    write_key(Path(args.out), generate(), Path(args.image) if args.image else None)
    print(f"wrote {args.out} (mode 0600): a 32-byte signing key; give it to `--key` of every command "
          "that talks to the board")
    if args.image:
        print(f"wrote {args.image} (mode 0600: it holds the key): the board's key sector; flash it with "
              f"`make provision KEY_IMAGE={args.image}`")
    return 0


def _cmd_pil(args) -> int:
    sc = with_duration(load_scenario(args.scenario), args.duration)
    if args.profile and args.port:
        print("error: --profile needs QEMU's execution trace: leave out --port", file=sys.stderr)
        return 2
    result = pil(sc, url=args.port, elf=Path(args.image) if args.image else None, key=signing_key(args),
                 capture=Path(args.capture) if args.capture else None,
                 profile=Path(args.profile) if args.profile else None,
                 results="full" if args.full_results else "digest")
    for line in result.lines():
        print(line)
    return 0 if result.ok else 1


def _cmd_hil(args) -> int:
    controllers = selected_controllers(args, "out", "capture", "live", "foxglove", "ros2")
    start_ns = start_time(args)
    if args.out:
        check_output_path(Path(args.out))
    base = with_duration(load_scenario(args.scenario), args.duration)
    image = build_image(Path(args.image) if args.image else None)
    log.info("image %s", image)
    live = live_streams(args, wait_for_client=True)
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
            result = run_hil(sc, image, capture=Path(args.capture) if args.capture else None, key=signing_key(args),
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
