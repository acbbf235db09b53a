"""Captures: a board's frames recorded both ways (`capture`), what a capture holds
(`info`), its frames exported (`export`) and replayed through the C core (`replay`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import board_args, signing_key
from ..analysis.runio import atomic_write, check_output_path, write_run
from ..boards.capture import (capture, export_columns, export_mcap, info_lines, message_columns, read_capture,
                              write_columns)
from ..boards.operate import open_link
from ..boards.replay import replay
from ..config import ConfigError
from ..proto.messages import MESSAGES


def register(sub) -> None:
    """The group's subcommands, in the order `wmrtrack --help` lists them."""
    p = sub.add_parser("capture", help="record every frame both ways, after asking for HELLO and PARAMS, losslessly")
    board_args(p)
    p.add_argument("--out", required=True, help="capture file to write")
    p.add_argument("--duration", type=float, help="seconds to record (default: until Ctrl-C)")
    p.set_defaults(fn=_cmd_capture)

    p = sub.add_parser("info", help="what a capture holds: span, frames per type and side, errors and losses, "
                       "the board's HELLO and PARAMS")
    p.add_argument("capture", help="capture file")
    p.set_defaults(fn=_cmd_info)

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

    p = sub.add_parser("replay", help="captured SENSOR_FRAMEs and MEASURED_FRAMEs through the C core, bit for bit "
                                      "against STEP_RESULTs")
    p.add_argument("capture", help="capture file holding the board's PARAMS, the frames sent (SENSOR_FRAMEs or "
                   "MEASURED_FRAMEs) and STEP_RESULTs or STEP_DIGESTs")
    p.set_defaults(fn=_cmd_replay)


def _cmd_capture(args) -> int:
    def progress(st):
        rate = st.frames / st.seconds if st.seconds else 0.0
        print(f"\r{st.seconds:7.1f} s  {st.frames} frames ({rate:.0f}/s)  {st.bytes} bytes  "
              f"{st.errors} undecodable", end="", file=sys.stderr, flush=True)

    with open_link(args.port, args.baud, signing_key(args), Path(args.out), link_id=args.link_id) as link:
        st = capture(link, args.duration, progress)
    print(file=sys.stderr)
    print(f"wrote {args.out}: {st.frames} frames, {st.bytes} bytes in {st.seconds:.1f} s, {st.errors} undecodable")
    return 0


def _cmd_info(args) -> int:
    print("\n".join(info_lines(read_capture(Path(args.capture)), args.capture)))
    return 0


def _cmd_export(args) -> int:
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
        print("note: export --format is now the suffix of --out (--format goes in the next release)",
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


def _cmd_replay(args) -> int:
    cap = read_capture(Path(args.capture))
    if cap.truncated:
        print("note: the capture's last record is truncated; the records before it are replayed")
    result = replay(cap)
    print(str(result))
    if result.unmatched_results:
        print(f"note: {result.unmatched_results} STEP_RESULTs or STEP_DIGESTs had no SENSOR_FRAME or MEASURED_FRAME to replay")
    return 0 if result.ok else 1
