"""What several command groups share: the options a board command takes, the live
outputs, --controller, --start-time, --key."""

from __future__ import annotations

import logging
import sys
from datetime import datetime, timezone
from pathlib import Path
from time import time_ns

from ..analysis.runio import FAULT_NAMES, MODE_NAMES
from ..boards.operate import BoardError
from ..config import ConfigError
from ..harness.sweep import parse_controllers
from ..live.udp import LiveStream, Streams
from ..live.foxglove import FoxgloveStream
from ..live.ros2 import Ros2Stream
from ..proto.keys import load_key
from ..proto.link import LinkError


START_TIME_HELP = ("with --out FILE.mcap: the UTC time of the run's t = 0 (ISO 8601 with its zone, "
                   "2026-12-23T10:00:00Z, or now); default the run's own clock, from 1970-01-01T00:00:00Z")

#: what the commands do (files written, ports opened, retries), shown with -v / --verbose
log = logging.getLogger("wmrtrack")


def board_args(p) -> None:
    """The options of every command that talks to a board."""
    p.add_argument("--port", required=True, help="pyserial URL of the board: /dev/ttyUSB0, COM3, "
                   "socket://host:port (QEMU, `board --listen`; tcp://host:port is the same), "
                   "rfc2217://host:port, the path `board --pty` printed")
    p.add_argument("--baud", type=int, default=460800, help="baud rate of a serial port (default 460800, "
                   "the STM32F407's; a 115200-baud radio: 115200)")
    p.add_argument("--key", help="signing key file (wmrtrack keygen), when the board has one provisioned")
    p.add_argument("--link-id", type=int, default=0, choices=range(256), metavar="0..255",
                   help="with --key: the link id to sign as (the board keeps a counter per link id; "
                   "another one recovers from a counter that went ahead); default 0")


def start_time(args) -> int:
    """``--start-time``: when t = 0 of an MCAP run file is, in ns since the Unix epoch (ISO
    8601 with a zone, or ``now``); without it 0, the run's own clock from 1970."""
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


def selected_controllers(args, *single: str) -> list[str]:
    """``--controller``: one name or a comma-separated list (every command spells it so);
    the options in ``single`` write one run's output and take one controller."""
    names = parse_controllers(args.controller, option="--controller")
    given = [f"--{o}" for o in single if getattr(args, o, None)]
    if len(names) > 1 and given:
        raise ConfigError(f"{' and '.join(given)} write one run: give one --controller, not {args.controller}")
    return names


def live_streams(args, pace: bool = False, wait_for_client: bool = False):
    """The live outputs asked for (``--live udp://``, ``--foxglove [HOST:]PORT``,
    ``--ros2``) as one live.Streams, or None. ``wait_for_client``: a run waits for each
    view (Foxglove, ROS 2) to have a subscriber before it starts (a view that starts late
    would miss the start); ``pace``: then at the pace of real time."""
    streams = []
    if getattr(args, "live", None):
        streams.append(LiveStream(args.live))
    if getattr(args, "foxglove", None):
        streams.append(FoxgloveStream(args.foxglove))
    if getattr(args, "ros2", False):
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


def live_step(live):
    """``on_step`` of closed_loop.run: robot 0's row k to the live view."""

    def send(k: int, cols) -> None:
        row = {c: (a[k] if a.ndim == 1 else a[k, 0]) for c, a in cols.items()}
        row["mode"], row["fault"] = MODE_NAMES[int(row["mode"])], FAULT_NAMES[int(row["fault"])]
        live.step(float(row["t"]), row)
    return send


def signing_key(args) -> bytes | None:
    return load_key(args.key) if getattr(args, "key", None) else None


def board_errors():
    return (BoardError, LinkError)
