#!/usr/bin/env python3
"""Seed corpus for the decoder fuzzer: real frames of the C encoder (one per file, and
a few streams of many), from the board stream of a short `paper-sensors` run."""

import sys
from pathlib import Path

from wmrtrack.proto import codec
from wmrtrack.proto.cframes import board_stream
from wmrtrack.scenario import load_scenario


def main(out: str) -> int:
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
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
    sys.exit(main(sys.argv[1]))
