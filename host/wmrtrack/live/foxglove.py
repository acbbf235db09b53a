"""Live in Foxglove: `--foxglove [HOST:]PORT` on `sim`, `hil`, `run` and `board` serves a
Foxglove WebSocket server (PyPI's foxglove-sdk; subprotocol ``foxglove.sdk.v1``) with the
channels, schemas and encodings of the project's MCAP files (analysis/mcap_log.py, the
same encoders: ros2msg schemas, CDR messages), so a Foxglove layout made on a file works
live and the other way round:

- a simulated step (`sim`; `hil`: the true pose beside the image's STEP_RESULT): /odom
  (the true pose), /estimate, /reference, /cmd_vel, /tf and /wmrtrack/step (every column
  of the run file);
- a frame from a board (`run`, `board`): /board/<type> (its fields in physical units, as
  `export` writes them) and, from each STEP_RESULT, /estimate, /reference, /cmd_vel and
  /tf (the estimate: the true pose is not on the link).

Open it in Foxglove with "Open connection", Foxglove WebSocket, ``ws://HOST:PORT``
(docs/foxglove-layout.json: a layout of the path, the errors, the duties and the
estimates). `sim` and `hil` wait for a client to subscribe, and for its subscriptions
to settle, before they run; then `sim` keeps the pace of real time and `hil` runs as
fast as the machine does; a board at its own pace. Stamps are the host's clock: a
simulated step at the run's start plus its t.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from ..config import ConfigError


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` as (host, port); the host defaults to 127.0.0.1 (this machine only:
    give 0.0.0.0 to serve the network)."""
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = 0
    if not 1 <= number <= 65535:
        raise ConfigError(f"--foxglove {text}: expected [HOST:]PORT with 1 <= PORT <= 65535")
    return host or "127.0.0.1", number


class _Channels:
    """What mcap_log's topic writers call (``messages``, ``table``), logging each message
    to a Foxglove channel of the same topic, schema and encoding instead of a file."""

    def __init__(self, context):
        import foxglove
        self._foxglove = foxglove
        self._context = context
        self._channels: dict[str, object] = {}
        self.sent = 0

    def messages(self, topic: str, type_name: str, msgdef: str, encoded: list[bytes], ns) -> None:
        ch = self._channels.get(topic)
        if ch is None:
            schema = self._foxglove.Schema(name=type_name, encoding="ros2msg", data=msgdef.encode())
            ch = self._channels[topic] = self._foxglove.Channel(topic, schema=schema, message_encoding="cdr",
                                                                context=self._context)
        for data, t in zip(encoded, ns):
            ch.log(data, log_time=int(t))
            self.sent += 1

    def table(self, topic: str, type_name: str, cols: dict, ns) -> None:
        from ..analysis.mcap_log import Table
        t = Table(cols)
        self.messages(topic, type_name, t.msgdef, t.encode(cols, ns), ns)


class FoxgloveStream:
    """A Foxglove WebSocket server at ``address`` ([HOST:]PORT); ``step`` (a simulated
    step) and ``message`` (a board's frame) as `live.LiveStream` has them, so a command
    takes either (live.Streams paces them)."""

    def __init__(self, address: str):
        import foxglove
        host, port = parse_address(address)
        self.url = f"ws://{host}:{port}"
        self._subscribed = threading.Event()
        self._last_subscribe = 0.0           # time.monotonic() of the latest subscription
        stream = self

        class Listener:
            def on_subscribe(self, client, channel) -> None:
                stream._last_subscribe = time.monotonic()
                stream._subscribed.set()

        self._context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name="wmrtrack", host=host, port=port, context=self._context,
                                                server_listener=Listener())
        except Exception as exc:             # (the SDK's own error type: the address is taken, or refused)
            raise ConfigError(f"--foxglove {address}: cannot serve there ({exc})") from None
        self._out = _Channels(self._context)
        self.where = f"Foxglove at {self.url}"
        self.announcement = f"serving Foxglove at {self.url}: open it there (Foxglove WebSocket)"
        self.epoch_ns = time.time_ns()

    #: the steps or frames served (each one message on every channel it concerns)
    sent = 0
    #: a board's STEP_RESULTs also as the pose topics (off where the steps serve them: `hil`)
    board_poses = True

    #: after a client's first subscription, the run starts once no other has come for this
    #: long, s: a client subscribes to its panels' channels one by one (each a message the
    #: server handles in turn), and a channel subscribed after the first step misses it
    SETTLE_S = 0.25

    def wait_for_subscriber(self, timeout: float | None = None) -> bool:
        """Until a client has subscribed and its subscriptions have settled (SETTLE_S; the
        simulation then starts)."""
        if not self._subscribed.wait(timeout):
            return False
        while (quiet := time.monotonic() - self._last_subscribe) < self.SETTLE_S:
            time.sleep(self.SETTLE_S - quiet)
        return True

    def announce_run(self) -> None:
        """Advertise a run's channels before its first step (a client subscribes to what it
        sees advertised): the channels made from a row of the run file's types, nothing sent."""
        from ..analysis.runio import blank_row
        self._pose_channels(blank_row(), 0, announce=True)

    def _pose_channels(self, cols: dict, t_ns: int, truth: bool = True, announce: bool = False) -> None:
        from ..analysis.mcap_log import pose_topics
        from ..analysis.runio import COLUMNS
        ns = np.array([t_ns], np.int64)
        one = {c: np.asarray([cols[c]]) for c in cols}
        target = _Advertiser(self._out) if announce else self._out
        pose_topics(target, one, ns, truth=truth)
        if truth:
            target.table("/wmrtrack/step", "wmrtrack_msgs/msg/Step", {c: one[c] for c in COLUMNS}, ns)

    def start_run(self, started: float, epoch_ns: int) -> None:
        """The run's clock (``Streams.start_run``): a step is stamped epoch_ns + t."""
        self.epoch_ns = epoch_ns

    def step(self, t: float, values: dict) -> None:
        """One simulated step at run time ``t`` (the run file's columns, mode and fault by name)."""
        self._pose_channels(values, self.epoch_ns + int(round(t * 1e9)))
        self.sent += 1

    def message(self, m) -> None:
        """One decoded frame (a codec.Message) from a board."""
        from ..analysis.mcap_log import type_name
        from ..boards.capture import frame_columns
        now = time.time_ns()
        cols = frame_columns([0.0], ["board"], [m])
        ns = np.array([now], np.int64)
        self._out.table(f"/board/{m.name.lower()}", type_name(m.name),
                        {k: a for k, a in cols.items() if k not in ("t", "origin")}, ns)
        if m.name == "STEP_RESULT" and self.board_poses:
            from ..analysis.mcap_log import pose_topics
            pose_topics(self._out, cols, ns, truth=False)
        self.sent += 1

    #: before stopping, the server is left this long to send what its clients' queues still
    #: hold, s: the SDK sends from threads of its own, has no flush, and stop() drops the
    #: rest (the run's last step was lost in 4 of 12 runs on a loaded machine without it)
    DRAIN_S = 0.5

    def close(self) -> None:
        if self.sent and self._subscribed.is_set():
            time.sleep(self.DRAIN_S)
        self.server.stop()

    def __enter__(self) -> "FoxgloveStream":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Advertiser:
    """The channels made, nothing logged (a run's channels advertised before its first step)."""

    def __init__(self, out: _Channels):
        self._out = out

    def messages(self, topic, type_name, msgdef, encoded, ns) -> None:
        self._out.messages(topic, type_name, msgdef, [], [])

    def table(self, topic, type_name, cols, ns) -> None:
        from ..analysis.mcap_log import Table
        self._out.messages(topic, type_name, Table(cols).msgdef, [], [])
