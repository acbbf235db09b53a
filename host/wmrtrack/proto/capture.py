"""Capture files: every frame received, as received, with its host timestamp.

Layout (little-endian)::

    b"WMRCAP01", u32 n, n bytes of JSON metadata (port, baud, start time, protocol)
    records: u64 host time (ns since the epoch), u32 length, u8 kind, length bytes

``kind`` 0 is a frame (the bytes between two 0x00 delimiters, undecoded), 1 the bytes
left without a delimiter when the capture ended, 2 a later piece of a span longer than
any frame (its first piece is a kind-0 record that decodes as ``overflow``; the
splitter holds no more than one frame, so the pieces are written as they come). Nothing is decoded on the way to the
disk, so nothing is lost when decoding fails; a truncated last record (the process
killed mid-write) is reported and the records before it are kept.
"""

from __future__ import annotations

import json
import struct
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import codec

MAGIC = b"WMRCAP01"
RECORD = struct.Struct("<QIB")
FRAME, TAIL, OVERRUN = 0, 1, 2


class CaptureError(ValueError):
    """A capture file that cannot be read; names the file and the record."""


class CaptureWriter:
    def __init__(self, path: Path, meta: dict):
        self.path = Path(path)
        self.fh = open(self.path, "wb")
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


def capture(port, out: Path, duration: float | None, meta: dict, progress=None,
            clock=time.time_ns) -> CaptureStats:
    """Record from an open pyserial port until ``duration`` s have passed (or Ctrl-C).
    ``progress(stats)`` is called about twice a second."""
    stats = CaptureStats()
    splitter = codec.Splitter()
    start = time.monotonic()
    last_report = start
    with CaptureWriter(out, meta) as w:
        try:
            while duration is None or time.monotonic() - start < duration:
                data = port.read(4096)
                now = clock()
                if data:
                    stats.bytes += len(data)
                    frames, _ = splitter.feed(data)
                    for f in frames:
                        if codec.is_continuation(f):
                            w.write(now, f, OVERRUN)
                            continue
                        w.write(now, f)
                        stats.frames += 1
                        try:
                            codec.decode(f)
                        except codec.FrameError:
                            stats.errors += 1
                t = time.monotonic()
                if progress is not None and t - last_report >= 0.5:
                    stats.seconds = t - start
                    progress(stats)
                    w.flush()
                    last_report = t
        except KeyboardInterrupt:
            pass
        finally:
            if splitter.pending:
                w.write(clock(), bytes(splitter.pending), TAIL)
            stats.seconds = time.monotonic() - start
    return stats


def decoded(cap: Capture) -> list[tuple[int, codec.Message | codec.FrameError]]:
    """(t_ns, Message or the FrameError) of every frame record."""
    out = []
    for t, kind, data in cap.records:
        if kind != FRAME:
            continue
        try:
            out.append((t, codec.decode(data)))
        except codec.FrameError as exc:
            out.append((t, exc))
    return out


def export_columns(cap: Capture) -> dict[str, np.ndarray]:
    """STEP_RESULT frames as run-file columns. The plant's true state is not on the link:
    x, y, theta, v, omega hold the measured state the firmware used (meas_*); t is k Ts
    when a PARAMS frame gave Ts, else host time since the first result."""
    from ..analysis.runio import COLUMNS, FAULT_NAMES, MODE_NAMES
    msgs = [m for _, m in decoded(cap) if isinstance(m, codec.Message)]
    params = [m for m in msgs if m.name == "PARAMS"]
    results = [(t, m) for t, m in decoded(cap) if isinstance(m, codec.Message) and m.name == "STEP_RESULT"]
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
