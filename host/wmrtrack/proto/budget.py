"""The link budget: bytes per frame (from the schema, as the codec writes them: COBS,
CRC and delimiter included) times the rate each use of the link sends them, against
each baud rate's capacity (8N1: 10 bits a byte). README.md holds the table this writes;
tests/test_proto.py checks it is current and that hardware-in-the-loop at 100 Hz fits
the STM32F407's link."""

from __future__ import annotations

from . import codec
from .messages import MESSAGES

BAUDS = (115200, 230400, 460800, 921600)

#: what each use of the link sends, per direction: (message, frames per second, signed).
#: A robot in use has a key: every frame is signed both ways (a keyed board signs its own)
USES = {
    "radio telemetry (board sensors, 100 Hz)": {
        "board to host": [("TELEMETRY", 50, True), ("HEARTBEAT", 5, True)],
        "host to board": [("HEARTBEAT", 5, True)],
    },
    "HIL / PIL at 100 Hz (SENSOR_FRAME in, STEP_RESULT out)": {
        "board to host": [("STEP_RESULT", 100, True), ("HEARTBEAT", 10, True)],
        "host to board": [("SENSOR_FRAME", 100, True), ("HEARTBEAT", 5, True)],
    },
    "HIL / PIL at 100 Hz with step digests (STEP_DIGEST out)": {
        "board to host": [("STEP_DIGEST", 100, True), ("HEARTBEAT", 10, True)],
        "host to board": [("SENSOR_FRAME", 100, True), ("HEARTBEAT", 5, True)],
    },
    "PIL of a measured state at 100 Hz (MEASURED_FRAME in, STEP_DIGEST out)": {
        "board to host": [("STEP_DIGEST", 100, True), ("HEARTBEAT", 10, True)],
        "host to board": [("MEASURED_FRAME", 100, True), ("HEARTBEAT", 5, True)],
    },
}


def frame_bytes(name: str, signed: bool = False) -> int:
    """Bytes on the wire of one frame, text fields half full."""
    m = MESSAGES[name]
    values = {f.name: ("x" * (f.text_max // 2) if f.text_max else 0) for f in m.fields}
    n = len(codec.encode(name, values, 1))
    return n + (codec.SIGNATURE if signed else 0)


def bytes_per_second(use: str, direction: str) -> int:
    return sum(frame_bytes(name, signed) * hz for name, hz, signed in USES[use][direction])


def load(use: str, baud: int) -> float:
    """The busier direction's share of the link's capacity (UARTs are full duplex)."""
    return max(bytes_per_second(use, d) for d in USES[use]) * 10 / baud


def table() -> str:
    """The budget as a Markdown table: load of the busier direction per baud rate."""
    head = "| use | board to host (signed) | host to board (signed) | " + " | ".join(f"{b} baud" for b in BAUDS) + " |"
    rule = "|---|---|---|" + "---|" * len(BAUDS)
    rows = []
    for use in USES:
        cells = [f"{100 * load(use, b):.0f} %" for b in BAUDS]
        rows.append(f"| {use} | {bytes_per_second(use, 'board to host')} B/s | "
                    f"{bytes_per_second(use, 'host to board')} B/s | " + " | ".join(cells) + " |")
    return "\n".join([head, rule, *rows])
