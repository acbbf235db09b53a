"""Capture files: every frame received and sent, as it was on the wire, with its host
timestamp.

Layout (little-endian)::

    b"WMRCAP01", u32 n, n bytes of JSON metadata (port, baud, start time, protocol)
    records: u64 host time (ns since the epoch), u32 length, u8 kind, length bytes

``kind`` 0 is a frame received from the board (the bytes between two 0x00 delimiters,
undecoded), 1 the bytes left without a delimiter when the capture ended, 2 a later
piece of a span longer than any frame (its first piece is a kind-0 record that decodes
as ``overflow``; the splitter holds no more than one frame, so the pieces are written
as they come), 3 a frame this host sent (its commands, requests, SENSOR_FRAMEs and
HEARTBEATs), 4 (the virtual HIL's captures) a SENSOR_FRAME of what its models gave the
image's peripherals in one period, which `replay` steps the C core with. Nothing is decoded on the way to the disk, so nothing is lost when
decoding fails; a truncated last record (the process killed mid-write) is reported and
the records before it are kept. A Link given a CaptureWriter records both directions
(``wmrtrack capture``, ``run --capture``, ``pil --capture``), and asks the board for its
HELLO and PARAMS first, so that a capture describes the board and configuration that
made it (``wmrtrack info``) and replays.
"""

from __future__ import annotations

import json
import logging
import struct
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..analysis.runio import COLUMNS, FAULT_NAMES, MODE_NAMES
from ..proto import codec
from ..proto.link import FRAME, MODELS, OVERRUN, SENT, TAIL
from ..proto.messages import ENUMS, MESSAGES, PROTO_VERSION
from .describe import hello_lines

MAGIC = b"WMRCAP01"
RECORD = struct.Struct("<QIB")
#: who sent the frames of a record kind
ORIGIN = {FRAME: "board", OVERRUN: "board", TAIL: "board", SENT: "host", MODELS: "models"}


class CaptureError(ValueError):
    """A capture file that cannot be read; names the file and the record."""


class CaptureWriter:
    @classmethod
    def for_link(cls, path: Path, port: str, **meta) -> "CaptureWriter":
        """A writer for a Link's two directions, its metadata saying where and when."""
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        return cls(Path(path), {"port": port, **meta, "protocol": PROTO_VERSION, "start_ns": time.time_ns(),
                                "records": "kind 0 from the board, 3 sent by this host"})

    def __init__(self, path: Path, meta: dict):
        self.path = Path(path)
        self.fh = open(self.path, "wb")
        logging.getLogger("wmrtrack.files").info("recording to %s", self.path)
        text = json.dumps(meta).encode()
        self.fh.write(MAGIC + struct.pack("<I", len(text)) + text)
        self.records = 0

    def write(self, t_ns: int, data: bytes, kind: int = FRAME) -> None:
        self.fh.write(RECORD.pack(t_ns, len(data), kind) + data)
        self.records += 1

    def flush(self) -> None:
        self.fh.flush()

    def close(self) -> None:
        if not self.fh.closed:
            self.fh.flush()
            self.fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass
class Capture:
    meta: dict
    records: list[tuple[int, int, bytes]]   # (t_ns, kind, bytes)
    truncated: bool = False


def read_capture(path: Path) -> Capture:
    path = Path(path)
    data = path.read_bytes()
    if not data.startswith(MAGIC):
        raise CaptureError(f"{path}: not a wmrtrack capture (magic {data[:8]!r})")
    if len(data) < 12:
        raise CaptureError(f"{path}: truncated header")
    n = struct.unpack_from("<I", data, 8)[0]
    if 12 + n > len(data):
        raise CaptureError(f"{path}: truncated header: {n} bytes of metadata announced, {len(data) - 12} present")
    try:
        meta = json.loads(data[12:12 + n])
    except ValueError as exc:
        raise CaptureError(f"{path}: metadata is not JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise CaptureError(f"{path}: metadata is a JSON {type(meta).__name__}, not an object")
    pos, records, truncated = 12 + n, [], False
    while pos < len(data):
        if pos + RECORD.size > len(data):
            truncated = True
            break
        t_ns, length, kind = RECORD.unpack_from(data, pos)
        pos += RECORD.size
        if pos + length > len(data):
            truncated = True
            break
        records.append((t_ns, kind, data[pos:pos + length]))
        pos += length
    return Capture(meta, records, truncated)


@dataclass
class CaptureStats:
    frames: int = 0
    bytes: int = 0
    errors: int = 0
    seconds: float = 0.0


def capture(link, duration: float | None, progress=None) -> CaptureStats:
    """Record what a Link (made with a CaptureWriter) carries until ``duration`` s have
    passed (or Ctrl-C): first it asks for the board's HELLO and PARAMS (as requests, not
    waited for: a board that does not answer is still recorded). ``progress(stats)`` is
    called about twice a second."""
    start = time.monotonic()
    last_report = start
    stats = CaptureStats()
    link.send("HELLO", **codec.values("HELLO"))
    link.send("GET_PARAMS")
    try:
        while duration is None or time.monotonic() - start < duration:
            link.recv(0.05)             # each message is on the disk before it is decoded
            t = time.monotonic()
            if t - last_report >= 0.5:
                _fill(stats, link, t - start)
                if progress is not None:
                    progress(stats)
                link.recorder.flush()
                last_report = t
    except KeyboardInterrupt:
        pass
    _fill(stats, link, time.monotonic() - start)
    return stats


def _fill(stats: CaptureStats, link, seconds: float) -> None:
    errors = sum(link.stats.errors.values())
    stats.frames, stats.errors = link.stats.frames_ok + errors, errors
    stats.bytes, stats.seconds = link.stats.bytes_in, seconds


def decoded(cap: Capture) -> list[tuple[int, str, codec.Message | codec.FrameError]]:
    """(t_ns, origin "board", "host" or "models", Message or the FrameError) of every frame record."""
    out = []
    for t, kind, data in cap.records:
        if kind not in (FRAME, SENT, MODELS):
            continue
        try:
            out.append((t, ORIGIN[kind], codec.decode(data)))
        except codec.FrameError as exc:
            out.append((t, ORIGIN[kind], exc))
    return out


def messages(cap: Capture, name: str | None = None, origin: str | None = None) -> list[tuple[int, codec.Message]]:
    """(t_ns, Message) of the frames that decode, of one type and origin if given."""
    return [(t, m) for t, o, m in decoded(cap) if isinstance(m, codec.Message)
            and (name is None or m.name == name) and (origin is None or o == origin)]


def export_columns(cap: Capture) -> dict[str, np.ndarray]:
    """STEP_RESULT frames as run-file columns. The plant's true state is not on the link:
    x, y, theta, v, omega hold the measured state the firmware used (meas_*); t is k Ts
    when a PARAMS frame gave Ts, else host time since the first result."""
    params = [m for _, m in messages(cap, "PARAMS", "board")]
    results = messages(cap, "STEP_RESULT", "board")
    if not results:
        raise CaptureError("the capture holds no STEP_RESULT frames")
    cols: dict[str, list] = {c: [] for c in COLUMNS}
    t0 = results[0][0]
    Ts = float(params[-1].values["Ts"]) if params else None
    for t, m in results:
        v = m.values
        cols["k"].append(v["k"])
        cols["t"].append(v["k"] * Ts if Ts else (t - t0) * 1e-9)
        for plant, meas in zip(("x", "y", "theta", "v", "omega"),
                               ("meas_x", "meas_y", "meas_theta", "meas_v", "meas_omega")):
            cols[plant].append(float(v[meas]))
        for c in COLUMNS[7:]:
            if c == "mode":
                cols[c].append(MODE_NAMES.get(v[c], str(v[c])))
            elif c == "fault":
                cols[c].append(FAULT_NAMES.get(v[c], str(v[c])))
            else:
                cols[c].append(v[c])
    return {c: (np.array(a, dtype=str) if c in ("mode", "fault") else np.array(a)) for c, a in cols.items()}


# ---- what a capture holds ---------------------------------------------------------------

#: the fields whose value names an enumeration member (exported as its label)
ENUM_FIELDS = {"mode": "mode", "fault": "fault", "code": "fault", "reason": "nack_reason", "input": "input"}


def info_lines(cap: Capture, path: str = "") -> list[str]:
    """A capture's summary, as mavlogdump and ulog_info give one: its span, the frames
    of each type from each side, what failed to decode and what the sequence numbers
    say was lost, and the board's HELLO and PARAMS."""

    items = decoded(cap)
    counts: dict[str, Counter] = {"board": Counter(), "host": Counter()}
    errors: Counter = Counter()
    lost = {"board": 0, "host": 0}
    last_seq: dict[str, int | None] = {"board": None, "host": None}
    for _, origin, m in items:
        if isinstance(m, codec.FrameError):
            errors[(origin, m.kind)] += 1
            continue
        counts[origin][m.name] += 1
        if last_seq[origin] is not None:
            lost[origin] += (m.seq - last_seq[origin] - 1) & 0xFFFF
        last_seq[origin] = m.seq
    times = [t for t, _, _ in cap.records]
    span = (max(times) - min(times)) * 1e-9 if times else 0.0
    meta = ", ".join(f"{k} {v}" for k, v in cap.meta.items() if k != "records")
    L = [f"capture {path}: {len(cap.records)} records over {span:.2f} s" + (" (last record truncated)"
                                                                            if cap.truncated else ""),
         f"  recorded with: {meta or 'no metadata'}"]
    for origin, title in (("board", "from the board"), ("host", "sent by the host")):
        if counts[origin]:
            L.append(f"  {title}: " + ", ".join(f"{name} {n}" for name, n in sorted(counts[origin].items()))
                     + f"; lost by sequence numbers {lost[origin]}")
    tails = sum(1 for _, kind, _ in cap.records if kind == TAIL)
    overruns = sum(1 for _, kind, _ in cap.records if kind == OVERRUN)
    bad = ", ".join(f"{kind} {n} ({origin})" for (origin, kind), n in sorted(errors.items())) or "none"
    L.append(f"  undecodable frames: {bad}; over-long pieces {overruns}; unterminated tail {tails}")
    hellos = messages(cap, "HELLO", "board")
    if hellos:
        L.append("  HELLO (the board's last):")
        L += ["    " + line for line in hello_lines(hellos[-1][1])]
    else:
        L.append("  HELLO: none (the board did not answer, or the capture began later)")
    params = messages(cap, "PARAMS", "board")
    if params:
        p = params[-1][1].values
        L.append(f"  PARAMS (the last of {len(params)}):")
        names = list(p)
        for i in range(0, len(names), 4):
            L.append("    " + "  ".join(f"{n} {_show(p[n])}" for n in names[i:i + 4]))
    else:
        L.append("  PARAMS: none (replay needs one)")
    faults = messages(cap, "FAULT", "board")
    for _, m in faults:
        L.append(f"  FAULT at step {m.values['step']}: {ENUMS['fault'].get(m.values['code'], m.values['code'])} "
                 f"({m.values['reason']})")
    return L


def _show(v) -> str:
    if isinstance(v, (np.floating, float)):
        return f"{float(v):.7g}"
    return str(v)


def message_columns(cap: Capture, name: str) -> dict[str, np.ndarray]:
    """Every ``name`` frame of the capture as columns, in physical units (fixed-point
    fields scaled by the schema, floats as their float32 values, enumerations by label):
    t (s since the capture's first record), origin (board or host), frame_seq (the frame's
    sequence number), then the fields."""
    if name not in MESSAGES:
        raise CaptureError(f"no message type {name!r}; the types are {', '.join(sorted(MESSAGES))}")
    found = [(t, o, m) for t, o, m in decoded(cap) if isinstance(m, codec.Message) and m.name == name]
    if not found:
        raise CaptureError(f"the capture holds no {name} frames")
    t0 = min(t for t, _, _ in cap.records)
    return frame_columns([(t - t0) * 1e-9 for t, _, _ in found], [o for _, o, _ in found], [m for _, _, m in found])


def frame_columns(times: list[float], origins: list[str], frames: list) -> dict[str, np.ndarray]:
    """Frames of one type (codec.Message) as columns in physical units: t, origin,
    frame_seq, then the fields (enumerations by label; floats as float32, integers as
    int64). A capture's export and the live Foxglove channels share it."""
    name = frames[0].name
    cols: dict[str, list] = {"t": list(times), "origin": list(origins), "frame_seq": [m.seq for m in frames]}
    for f in MESSAGES[name].fields:
        cols[f.name] = []
        for m in frames:
            v = m.values[f.name]
            if f.name in ENUM_FIELDS and name not in ("ACK",):
                v = ENUMS[ENUM_FIELDS[f.name]].get(int(v), str(int(v)))
            cols[f.name].append(v)
    out = {}
    for k, a in cols.items():
        if a and isinstance(a[0], str):
            out[k] = np.array(a, dtype=str)
        elif a and isinstance(a[0], (np.floating, float)):
            out[k] = np.array(a, dtype=np.float64 if k == "t" else np.float32)
        else:
            out[k] = np.array(a, dtype=np.int64)
    return out


def export_mcap(cap: Capture, path: Path) -> dict[str, int]:
    """Every frame that decodes, by type and side, as an MCAP file (analysis/mcap_log.py):
    topics /board/<type> and /host/<type> of messages wmrtrack_msgs/msg/<Type>, the fields
    in physical units as ``message_columns`` gives them, each stamped with the time it was
    recorded; the board's STEP_RESULTs also as /estimate (nav_msgs/Odometry: the pose the
    firmware used), /reference, /cmd_vel, /tf, and as the run file's /wmrtrack/step
    (``export_columns``: what `metrics`, `plot` and `compare` read), stamped as recorded.
    Returns the frames per topic."""
    from ..analysis.mcap_log import McapLog, pose_topics, type_name   # (the MCAP writer only for an export)
    if not cap.records:
        raise CaptureError("the capture holds no records")
    t0 = min(t for t, _, _ in cap.records)
    present = sorted({m.name for _, _, m in decoded(cap) if isinstance(m, codec.Message)})
    if not present:
        raise CaptureError("the capture holds no frames that decode")
    counts = {}
    with McapLog(path, {"kind": "capture", **{k: str(v) for k, v in cap.meta.items()}}) as log:
        for name in present:
            cols = message_columns(cap, name)
            ns = t0 + np.round(cols["t"] * 1e9).astype(np.int64)
            for origin in ("board", "host"):
                sel = cols["origin"] == origin
                if sel.any():
                    topic = f"/{origin}/{name.lower()}"
                    log.table(topic, type_name(name), {k: a[sel] for k, a in cols.items() if k not in ("t", "origin")},
                              ns[sel])
                    counts[topic] = int(sel.sum())
            sel = cols["origin"] == "board"
            if name == "STEP_RESULT" and sel.any():
                pose_topics(log, {k: a[sel] for k, a in cols.items()}, ns[sel], truth=False)
                run = export_columns(cap)
                from ..analysis.runio import COLUMNS
                assert len(run["k"]) == int(sel.sum())            # the same frames, in the same order
                log.table("/wmrtrack/step", "wmrtrack_msgs/msg/Step", {c: np.asarray(run[c]) for c in COLUMNS},
                          ns[sel])
                counts["/wmrtrack/step"] = len(run["k"])
    return counts


def write_columns(path: Path, cols: dict[str, np.ndarray]) -> None:
    """CSV (a header, then one row per frame; floats as the shortest decimal that reads
    back to the same float32) or NPZ (one array per column), by the suffix."""
    import csv
    path = Path(path)
    if path.suffix == ".npz":
        np.savez(path, **cols)
        return
    if path.suffix != ".csv":
        raise CaptureError(f"{path}: write .csv or .npz")
    names = list(cols)

    def cell(a, i):
        v = a[i]
        if a.dtype == np.float32:
            return np.format_float_positional(v, unique=True, trim="-")
        if a.dtype == np.float64:
            return repr(float(v))
        return str(v)

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for i in range(len(cols["t"])):
            w.writerow([cell(cols[n], i) for n in names])
