"""Operating a board over its link: the commands `wmrtrack hello`, `params`, `configure`,
`start`, `stop`, `reset` and `run`, for a flashed STM32F407, the image on QEMU or the
virtual board, over any pyserial URL.

What the board is told is what it checks: a configuration goes as SET_PARAMS and
SET_TRAJECTORY and is refused by NACK naming the parameter; a start is refused while
the board misses what the chosen input needs. A stop is confirmed, not assumed: after
the ACK a HEARTBEAT must report the PWM at zero.
"""

from __future__ import annotations

import math
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import REFERENCE_KEYS
from ..sil import load, make_config
from ..harness.closed_loop import run as closed_loop
from ..params import CHOICES, PARAMS
from ..proto import codec
from ..proto.link import Link, LinkError
from ..proto.messages import ENUM_MEMBERS, ENUMS, PROTO_VERSION, SCHEMA_HASH
from ..scenario import with_duration
from ..version import firmware_text
from .capture import CaptureWriter
from .cframes import values_from_c
from .pil import BoardController

MODE_STOP, MODE_START, MODE_RESET = 0, 1, 2
INPUT = ENUM_MEMBERS["input"]


class BoardError(RuntimeError):
    """The board is not what the command needs (another protocol, faulted, outputs on)."""


@contextmanager
def open_link(url: str, baud: int = 460800, key: bytes | None = None, capture: Path | None = None, observer=None,
              link_id: int = 0):
    """A Link to the board at ``url``; with ``capture``, recording both directions; with
    ``observer``, each received message given to it (live.LiveStream.message); with
    ``key``, signing as ``link_id`` (the board keeps a counter per link id)."""
    recorder = CaptureWriter.for_link(capture, url, baud=baud) if capture is not None else None
    try:
        link = Link(url, baudrate=baud, timeout=0.02, ack_timeout=0.5, key=key, recorder=recorder, observer=observer,
                    link_id=link_id)
    except Exception:
        if recorder is not None:
            recorder.close()
        raise
    try:
        yield link
    finally:
        link.close()
        if recorder is not None:
            recorder.close()


def hello(link: Link, attempts: int = 3, wait: float = 1.0) -> codec.Message:
    """The board's HELLO, asked for until it answers."""
    m = link.hello(attempts, wait)
    if m is None:
        raise BoardError(f"no HELLO after {attempts} requests: is the board on this port, at this baud rate?")
    return m


def check_protocol(h: codec.Message) -> None:
    v = h.values
    if v["proto_version"] != PROTO_VERSION or v["schema_hash"] != SCHEMA_HASH:
        raise BoardError(f"the board speaks protocol {v['proto_version']} (schema {v['schema_hash']:08x}), this "
                         f"host {PROTO_VERSION} ({SCHEMA_HASH:08x}): flash the image built from this checkout")


def read_params(link: Link) -> codec.Message:
    """The configuration in use (GET_PARAMS; the PARAMS reply comes before the ACK)."""
    link.command("GET_PARAMS")
    m = link.recv(1.0, match=lambda m: m.name == "PARAMS")
    if m is None:
        raise BoardError("GET_PARAMS was acknowledged but no PARAMS came")
    return m


def _num(x) -> str:
    """A float32 as the shortest decimal that reads back to the same float32 bits."""
    x = np.float32(x)
    if np.isinf(x):
        return "inf" if x > 0 else "-inf"
    if np.isnan(x):
        return "nan"
    text = np.format_float_positional(x, unique=True, trim="0") if 1e-4 <= abs(x) < 1e7 or x == 0 else \
        np.format_float_scientific(x, unique=True, trim="0")
    return text if any(c in text for c in ".e") else text + ".0"


def _toml_value(param, p: dict) -> str:
    """A parameter's value in PARAMS (``p``, by field) as a scenario file writes it."""
    field = param.c.replace(".", "_")
    if param.type == "f32[3][2]":
        return "[" + ", ".join(f"[{_num(p[f'{field}{i}0'])}, {_num(p[f'{field}{i}1'])}]" for i in range(3)) + "]"
    value = p[field]
    if param.type == "enum":
        if not 0 <= int(value) < len(CHOICES[param.name]):
            raise BoardError(f"PARAMS {param.name} = {int(value)} is not one this host knows")
        return f'"{CHOICES[param.name][int(value)]}"'
    if param.type == "bool":
        return "true" if value else "false"
    return _num(value) if param.type == "f32" else str(int(value))


def params_toml(p: dict, h: codec.Message | None = None, source: str = "") -> str:
    """PARAMS as a scenario file: the board's controller and reference, with the paper
    scenario's plant, disturbances and sensors (``extends``) so that `wmrtrack sim`
    runs it; every float written so that it reads back to the board's float32 bits.
    The keys and their sections are the parameter table's names (params.toml): v.R is
    [controller.v] R, reference.x0 is [reference] x0."""
    who = f"board {h.values['board']} (firmware {firmware_text(h.values['fw_version'])}, protocol {h.values['proto_version']})" \
        if h else "a board"
    kind = _toml_value(PARAMS["reference.kind"], p).strip('"')
    sections: dict[str, list[str]] = {"reference": [f'kind = "{kind}"']}
    for param in PARAMS.values():
        head, _, key = param.name.rpartition(".")
        if head == "reference":
            if key in ("x0", "y0", "theta0", *REFERENCE_KEYS[kind]):
                sections["reference"].append(f"{key} = {_toml_value(param, p)}")
            continue
        sections.setdefault("controller" + (f".{head}" if head else ""), []).append(
            f"{key} = {_toml_value(param, p)}")
    L = [f"# The configuration of {who}, read with GET_PARAMS from {source} on "
         f"{time.strftime('%Y-%m-%d %H:%M:%S')}.",
         "# The plant, disturbances and sensors are the paper scenario's (extends): set them to",
         "# the robot's to simulate this configuration (`wmrtrack sim --scenario THIS_FILE`).",
         "", "[scenario]", 'extends = "paper"', f'description = "configuration read from {who}"']
    for name, lines in sections.items():
        L += ["", f"[{name}]", *lines]
    return "\n".join(L) + "\n"


def configure(link: Link, sc) -> None:
    """SET_PARAMS and SET_TRAJECTORY from the scenario; LinkError naming the parameter."""
    cfg = make_config(load(), sc.controller, sc.reference)
    link.command("SET_PARAMS", **values_from_c("SET_PARAMS", cfg))
    link.command("SET_TRAJECTORY", **values_from_c("SET_TRAJECTORY", cfg))


def set_streams(link: Link, input: str, step_results: str, telemetry_every: int, heartbeat_every: int,
                link_timeout_ms: int) -> None:
    """``step_results``: "off", "full" (a STEP_RESULT every step) or "digest" (a STEP_DIGEST)."""
    link.command("SET_STREAMS", input=INPUT[input], step_results=ENUM_MEMBERS["step_results"][step_results],
                 telemetry_every=telemetry_every,
                 heartbeat_every=heartbeat_every, link_timeout_ms=link_timeout_ms)


def outputs_at_zero(link: Link, wait: float = 1.5) -> codec.Message:
    """The first HEARTBEAT that reports both PWM compare values at zero, sent after now;
    BoardError if none comes within ``wait`` s (the board reports them every heartbeat)."""
    link.latest("HEARTBEAT")                         # older ones say nothing about now
    deadline = time.monotonic() + wait
    last = None
    while time.monotonic() < deadline:
        m = link.recv(deadline - time.monotonic(), match=lambda m: m.name == "HEARTBEAT")
        if m is None:
            break
        last = m
        if m.values["pwm_L"] == 0 and m.values["pwm_R"] == 0:
            return m
    if last is None:
        raise BoardError(f"no HEARTBEAT within {wait:g} s: the outputs are NOT confirmed at zero")
    raise BoardError(f"the board reports PWM {last.values['pwm_L']} / {last.values['pwm_R']}: the outputs are NOT at zero")


def stop(link: Link) -> codec.Message:
    """SET_MODE stop, then the outputs confirmed at zero by a HEARTBEAT."""
    link.command("SET_MODE", mode=MODE_STOP)
    return outputs_at_zero(link)


# ---- run ----------------------------------------------------------------------------------

@dataclass
class Status:
    """What the live status line shows, from the board's own reports."""
    started: float
    mode: int = 0
    fault: int = 0
    k: int = 0
    position_error: float = math.nan

    def line(self, link: Link) -> str:
        s = link.stats
        errors = sum(s.errors.values())
        return (f"{time.monotonic() - self.started:7.1f} s  k {self.k:7d}  {ENUMS['mode'].get(self.mode, self.mode):5s}"
                f"  position error {1000 * self.position_error:7.1f} mm  fault {ENUMS['fault'].get(self.fault, self.fault)}"
                f"  | link: frames {s.frames_ok}, lost {s.lost}, errors {errors}, retries {s.retries}")


class BoardFaulted(RuntimeError):
    def __init__(self, code: int, k: int):
        super().__init__(f"the board faulted at step {k}: {ENUMS['fault'].get(code, code)}")
        self.code, self.k = code, k


class _LiveBoard:
    """The BoardController of PIL in closed loop with the host's plant, reporting status
    and stopping the run at the board's fault."""

    def __init__(self, board, status: Status, show):
        self.board, self.status, self.show, self.last_show = board, status, show, 0.0

    def start(self, mask=None):
        self.board.link.command("SET_MODE", mode=MODE_START)     # a NACK names what is missing
        return np.array([True])

    def step(self, k, frame, kind="measured"):
        out = self.board.step(k, frame, kind)
        st = self.status
        st.k, st.mode, st.fault = k, int(out["mode"][0]), int(out["fault"][0])
        st.position_error = float(np.hypot(out["xe"][0], out["ye"][0]))
        if time.monotonic() - self.last_show >= 0.5:
            self.show(st)
            self.last_show = time.monotonic()
        if st.fault:
            raise BoardFaulted(st.fault, k)
        return out


def run(link: Link, sc, duration: float, input: str = "sensors", show=None, link_timeout_ms: int = 500) -> Status:
    """Configure, start, keep the link alive, stop at the end, on Ctrl-C or at a fault,
    with the outputs confirmed at zero. Input "sensors": the board's own sensors at its
    tick (a robot), TELEMETRY for the status and HEARTBEATs from here as liveness;
    "frames": the host's simulated plant sends each SENSOR_FRAME and the board answers
    with a STEP_RESULT (hardware- or processor-in-the-loop). Raises BoardFaulted after
    the stop when the board faulted."""
    show = show or (lambda st: None)
    status = Status(time.monotonic())
    h = hello(link)
    check_protocol(h)
    beat = link.recv(1.0, match=lambda m: m.name == "HEARTBEAT")
    if beat is not None and beat.values["mode"] != ENUM_MEMBERS["mode"]["idle"]:
        what = ENUMS["mode"][beat.values["mode"]]
        if beat.values["fault"]:
            what += f" ({ENUMS['fault'].get(beat.values['fault'], beat.values['fault'])})"
        raise BoardError(f"the board is in {what}: `wmrtrack stop` or `wmrtrack reset` it first")
    if input == "frames":
        set_streams(link, "frames", "full", 0, 10, link_timeout_ms)
    else:
        set_streams(link, "sensors", "off", 2, 20, link_timeout_ms)
    configure(link, sc)
    read_params(link)                            # the configuration in force, into the capture
    faulted = failed = None
    try:
        if input == "frames":
            board = BoardController(link, timeout=2.0)
            closed_loop(with_duration(sc, duration), "c", controller=_LiveBoard(board, status, show))
        else:
            fe = sc.controller.frontend
            _run_sensors(link, duration, status, show, fe.gyro_calib_samples * sc.controller.Ts)
    except BoardFaulted as exc:
        faulted = exc
    except KeyboardInterrupt:
        pass
    except Exception as exc:       # a refused start, a lost link: stopped all the same, then reported
        failed = exc
    try:
        stop(link)
    except (LinkError, BoardError) as exc:
        if failed is None:
            raise
        print(f"\nwmrtrack: error: stopping after the failure below: {exc}", file=sys.stderr)
    if failed is not None:
        raise failed
    show(status)
    if faulted is not None:
        raise faulted
    return status


def _start_when_calibrated(link: Link, calibration_s: float) -> None:
    """SET_MODE start, asked again while the board refuses it as not ready with no
    peripheral missing: its gyro is still calibrating (gyro_calib_samples periods at
    standstill after a configuration), for up to ``calibration_s`` and a second more. A
    missing peripheral, or a calibration that never ends, is the refusal raised."""
    deadline = time.monotonic() + calibration_s + 1.0
    while True:
        try:
            link.command("SET_MODE", mode=MODE_START)
            return
        except LinkError as exc:
            calibrating = exc.reason == ENUM_MEMBERS["nack_reason"]["not_ready"] and exc.detail == 0
            if not calibrating or time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def _run_sensors(link: Link, duration: float, status: Status, show, calibration_s: float = 0.0) -> None:
    # with the board's own sensors the gyro calibrates at standstill first (keep the robot still)
    _start_when_calibrated(link, calibration_s)
    end = time.monotonic() + duration
    next_beat = next_show = 0.0
    while time.monotonic() < end:
        now = time.monotonic()
        if now >= next_beat:
            link.send("HEARTBEAT", **codec.values("HEARTBEAT", uptime_ms=int(1000 * (now - status.started))))
            next_beat = now + 0.1
        m = link.recv(0.02, match=lambda m: m.name in ("TELEMETRY", "FAULT", "HEARTBEAT"))
        if m is not None and m.name == "TELEMETRY":
            v = m.values
            status.k, status.mode, status.fault = v["k"], v["mode"], v["fault"]
            status.position_error = float(np.hypot(v["x"] - v["xr"], v["y"] - v["yr"]))
        elif m is not None and m.name == "HEARTBEAT":
            status.mode, status.fault = m.values["mode"], m.values["fault"]
        elif m is not None and m.name == "FAULT":
            raise BoardFaulted(m.values["code"], m.values["step"])
        if status.fault:
            raise BoardFaulted(status.fault, status.k)
        if now >= next_show:
            show(status)
            next_show = now + 0.5
