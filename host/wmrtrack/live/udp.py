"""A live view: every step, or every frame from a board, as one JSON object in a UDP
datagram, the protocol of PlotJuggler's "UDP Server" source (JSON message protocol) and
easy for any other listener.

    wmrtrack sim --scenario field --live udp://127.0.0.1:9870
    wmrtrack run --port /dev/ttyUSB0 --scenario field --live udp://127.0.0.1:9870
    wmrtrack board --pty --live udp://127.0.0.1:9870

A simulated step is ``{"t": t, "sim": {column: value, ...}}`` (the run file's columns,
mode and fault by name); a frame from a board is ``{"t": seconds since the stream
started, "<MESSAGE>": {field: value, ...}}`` in physical units (``TELEMETRY``,
``STEP_RESULT``, ``HEARTBEAT``, ...). In PlotJuggler: Streaming, "UDP Server", the port,
"JSON", and "use field as timestamp" = ``t``. A simulation streams at the pace of real
time (it is a view, not a file: ``--out`` writes the file); a board at its own.

UDP, because a view must never hold up a controller or a run: a datagram nobody reads
is dropped by the network stack, not queued here.
"""

from __future__ import annotations

import json
import math
import socket
import time
from urllib.parse import urlparse

import numpy as np

from ..config import ConfigError


def parse_udp(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` as (host, port), or a ConfigError naming what is wrong."""
    u = urlparse(url)
    try:
        port = u.port
    except ValueError:
        port = None
    if u.scheme != "udp" or not u.hostname or not port:
        raise ConfigError(f"--live {url}: expected udp://HOST:PORT with 1 <= PORT <= 65535")
    return u.hostname, port


def _plain(v):
    """A JSON value: numpy scalars as Python's, NaN and infinities as null (JSON has none)."""
    if isinstance(v, (np.generic,)):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, bytes):
        return v.hex()
    return v


class LiveStream:
    """Datagrams to ``udp://HOST:PORT``."""

    def __init__(self, url: str):
        self.where = url
        self.address = parse_udp(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.started = time.monotonic()
        self.sent = 0

    def start_run(self, started: float, epoch_ns: int) -> None:
        """The run's clock (``Streams.start_run``): a frame's t counts from it."""
        self.started = started

    def send(self, doc: dict) -> None:
        try:
            self.sock.sendto(json.dumps(doc, separators=(",", ":")).encode(), self.address)
            self.sent += 1
        except OSError:         # nobody listening (ICMP unreachable) or a full buffer: a view may drop
            pass

    def step(self, t: float, values: dict) -> None:
        """One simulated step at run time ``t``."""
        self.send({"t": float(t), "sim": {k: _plain(v) for k, v in values.items()}})

    def message(self, m) -> None:
        """One decoded frame (a codec.Message) from a board."""
        self.send({"t": time.monotonic() - self.started, m.name: {k: _plain(v) for k, v in m.values.items()}})

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> "LiveStream":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Streams:
    """The live outputs a command was given (``--live`` UDP, ``--foxglove``, ``--ros2``), as
    one: each step and frame to every one of them, on one clock; with ``pace`` a step
    waits for real time (a simulation's view, not its file) before any of them has it."""

    def __init__(self, streams: list, pace: bool = False):
        self.streams, self.pace = streams, pace
        self.start_run()

    @property
    def views(self) -> list:
        """The streams a subscriber attaches to (Foxglove, ROS 2), which a run can wait for."""
        return [s for s in self.streams if hasattr(s, "wait_for_subscriber")]

    def start_run(self) -> None:
        """The run starts now: its t = 0, the same instant for every stream."""
        self.started, epoch_ns = time.monotonic(), time.time_ns()
        for s in self.streams:
            s.start_run(self.started, epoch_ns)

    def step(self, t: float, values: dict) -> None:
        if self.pace:
            wait = self.started + t - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        for s in self.streams:
            s.step(t, values)

    def message(self, m) -> None:
        for s in self.streams:
            s.message(m)

    def close(self) -> None:
        for s in self.streams:
            s.close()

    def report(self, what: str) -> str:
        """"streamed N steps to udp://..., M messages to Foxglove at ws://..."."""
        parts = [f"{s.sent} {what} to {getattr(s, 'where', None) or s.url}" for s in self.streams]
        return "streamed " + ", ".join(parts)
