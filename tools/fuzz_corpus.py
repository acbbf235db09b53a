#!/usr/bin/env python3
"""Seed corpora of the fuzz targets (`tools/fuzz_corpus.py DIR [app]`).

decoder: real frames of the C encoder (one per file, and a few streams of many), from
the board stream of a short `paper-sensors` run.
app: programs for firmware/app/fuzz/fuzz_app.c (its header documents the encoding):
configure a finite torque, start, drive with SENSOR_FRAMEs and MEASURED_FRAMEs or the
board's own sensors and ticks, stop, reset; so that the fuzzer starts from a robot with
its motors on. And
one such run per end of every float parameter's range (params.RANGES): the fuzzer's
mutations of a float's bytes almost never land inside a range, so it starts from the
edges of the accepted space rather than hoping to reach them."""

import struct
import sys
from pathlib import Path

import numpy as np

from wmrtrack.proto import codec
from wmrtrack.boards.cframes import board_stream
from wmrtrack.params import PARAMS, RANGES
from wmrtrack.proto.messages import MESSAGES
from wmrtrack.scenario import load_scenario

IDS = sorted(m.id for m in MESSAGES.values())
TICK, POLL = bytes([4]), bytes([5])


def frame_op(name: str, edits=(), mode=None, signed=0) -> bytes:
    """A frame operation: the message's template with (offset, byte) edits; signed 0 no,
    1 with the board's key, 2 with a stranger's (counter one up, link 0)."""
    op = bytes([(IDS.index(MESSAGES[name].id) << 3) & 0xFF])
    if name == "SET_MODE":
        op += bytes([mode])
    op += bytes([len(edits)]) + b"".join(bytes([o, b]) for o, b in edits)
    op += b"\x01\x00" + bytes([signed])          # seq, how
    return op + (b"\x01\x00" if signed else b"")  # counter step, link id


def field_edits(name: str, field: str, value: float) -> list[tuple[int, int]]:
    """Edits that set one f32 field of the message's payload."""
    m = MESSAGES[name]
    names = [f.name for f in m.fields]
    at = struct.calcsize("<" + m.fixed_format.lstrip("<")[:names.index(field)])
    return [(at + i, b) for i, b in enumerate(struct.pack("<f", np.float32(value)))]


def app_programs() -> dict[str, bytes]:
    finite = frame_op("SET_PARAMS", field_edits("SET_PARAMS", "tau_max", 5.0))
    frames_run = bytes([0x01 | 0x02 | 0x10]) + finite + POLL + frame_op("SET_MODE", mode=1) + POLL
    frames_run += (frame_op("SENSOR_FRAME") + POLL + TICK) * 10 + (frame_op("MEASURED_FRAME") + POLL + TICK) * 10
    frames_run += frame_op("SET_MODE", mode=0) + POLL
    frames_run += frame_op("SET_MODE", mode=2) + TICK * 60
    sensors = bytes([0x04 | 0x20]) + finite + POLL + TICK * 10 + frame_op("SET_MODE", mode=1) + POLL
    sensors += (bytes([7, 1, 0, 1, 0, 0, 0, 1, 0]) + TICK) * 30 + frame_op("GET_PARAMS") + frame_op("HELLO") + TICK
    signed = bytes([0x01 | 0x02 | 0x08 | 0x10]) + frame_op("SET_PARAMS", field_edits("SET_PARAMS", "tau_max", 5.0), signed=1)
    signed += POLL + frame_op("SET_MODE", mode=1, signed=1) + POLL
    signed += (frame_op("SENSOR_FRAME", signed=1) + POLL + TICK) * 10 + frame_op("SET_MODE", mode=1) + POLL
    signed += frame_op("SET_MODE", mode=0, signed=2) + POLL + TICK * 60
    stranger = bytes([0x01 | 0x08 | 0x10]) + frame_op("SET_MODE", mode=1) + frame_op("SET_MODE", mode=1, signed=2)
    stranger += POLL + (frame_op("HEARTBEAT") + TICK) * 10
    programs = {"frames-run": frames_run, "sensors-run": sensors, "signed-run": signed, "stranger": stranger}
    for field, value, end in range_ends():
        edge = bytes([0x01 | 0x02 | 0x10]) + finite + POLL + frame_op("SET_PARAMS", field_edits("SET_PARAMS", field, value))
        edge += POLL + frame_op("SET_MODE", mode=1) + POLL + (frame_op("SENSOR_FRAME") + POLL + TICK) * 10
        programs[f"edge-{field}-{end}"] = edge + frame_op("SET_MODE", mode=0) + POLL + TICK * 5
    return programs


def range_ends() -> list[tuple[str, float, str]]:
    """(SET_PARAMS field, value, "lo" or "hi"): each float parameter's range's ends as
    float32, the next float inside where an end is open. Only the fields a program can
    edit: an edit's offset is one byte (fuzz_app.c takes it modulo the payload's
    length), so the last bytes of SET_PARAMS are beyond it."""
    f32 = np.float32
    out = []
    for f in MESSAGES["SET_PARAMS"].fields:
        p = next((p for p in PARAMS.values() if p.c == f.map), None)
        if f.type != "f32" or p is None or p.name not in RANGES or max(o for o, _ in field_edits(
                "SET_PARAMS", f.name, 0.0)) > 255:
            continue
        r = RANGES[p.name]
        lo = np.nextafter(f32(r.lo), f32(np.inf)) if r.lo_open else f32(r.lo)
        hi = np.nextafter(f32(r.hi), f32(-np.inf)) if r.hi_open else f32(r.hi)
        out += [(f.name, float(lo), "lo"), (f.name, float(hi), "hi")]
    return out


def main(out: str, target: str = "decoder") -> int:
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    if target == "app":
        programs = app_programs()
        for name, data in programs.items():
            (d / name).write_bytes(data)
        print(f"corpus: {len(programs)} programs in {d}")
        return 0
    data = board_stream(load_scenario("paper-sensors"), steps=20)
    frames, _ = codec.Splitter().feed(data)
    seen = set()
    for f in frames:
        key = f[:4]
        if key in seen:
            continue
        seen.add(key)
        (d / f"frame-{len(seen):03d}").write_bytes(f + b"\x00")
    (d / "stream-all").write_bytes(data[:4000])
    print(f"corpus: {len(seen) + 1} files in {d}")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
