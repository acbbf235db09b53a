"""Issue 30's attacks (§8), run as a stranger on the link runs them, against the virtual
board and the STM32F407 image on QEMU, each started as a user starts it (`wmrtrack board
--listen` and `wmrtrack board --qemu`, with a key): the signing probes (unsigned
commands, another key, replays, flipped and truncated tags, the signed bit cleared or
set alone, another session's tag, tampered bytes under a recomputed CRC, counters far
ahead), the owner's recorded session replayed after reboots, a stranger holding the
one connection, and configuration values no robot can have, signed by the owner.

Nothing here uses the project's codec, signer or link: the frames are built from the
schema's field lists (name and type, in order; messages.toml through the generated
MESSAGES table) by this module's own packing, COBS, bitwise CRC-32C and per-message seed
(docs/protocol.md), and signed with Python's hashlib.blake2s over the bytes
docs/firmware.md names, so a misreading shared by the board and the host codec shows
up as a refused owner here. Each probe is classified from what the board answers:
accepted (an ACK, or the reply or step it asked for), refused (a NACK, or the board's
own count of refused frames rising, HEARTBEAT's rx_refused and auth_refused), lost
(neither: its fate unknown). The table, "tried, refused, accepted, lost", is the
first line printed; `python tests/test_attacks.py` (`make attacks`) prints it alone
for both boards."""

from __future__ import annotations

import hashlib
import math
import re
import socket
import struct
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "host"))
from conftest import WMRTRACK, virtual_board  # noqa: E402  (starts `wmrtrack board --listen --key`)
from wmrtrack.params import PARAMS  # noqa: E402  (the expected parameter ids only)
from wmrtrack.proto.messages import MESSAGES, PROTO_VERSION  # noqa: E402  (the schema's field lists)

KEY = bytes(range(100, 132))
OTHER = bytes(range(200, 232))

# ---- the stranger's codec, from docs/protocol.md ----------------------------------------

def crc32c(data: bytes, value: int = 0) -> int:
    """CRC-32C (Castagnoli, reflected 0x82F63B78), bit by bit, continuing from ``value``."""
    crc = value ^ 0xFFFFFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def cobs_encode(raw: bytes) -> bytes:
    out, block = bytearray(), bytearray()
    for b in raw:
        if b == 0:
            out += bytes([len(block) + 1]) + block
            block.clear()
        else:
            block.append(b)
            if len(block) == 254:
                out += b"\xff" + block
                block.clear()
    return bytes(out + bytes([len(block) + 1]) + block)


def cobs_decode(enc: bytes) -> bytes:
    out, i = bytearray(), 0
    while i < len(enc):
        n = enc[i]
        if n == 0 or i + n > len(enc):
            raise ValueError("not COBS")
        out += enc[i + 1:i + n]
        i += n
        if n < 255 and i < len(enc):
            out.append(0)
    return bytes(out)


FORMATS = {"u8": "B", "u16": "H", "u32": "I", "i8": "b", "i16": "h", "i32": "i", "f32": "f"}
BY_ID = {m.id: name for name, m in MESSAGES.items()}
SIGNED = 0x80


def seed(name: str) -> int:
    """The message's CRC seed: CRC-32C of its signature, NAME:field:type;..."""
    m = MESSAGES[name]
    return crc32c((name + ":" + ";".join(f"{f.name}:{f.type}" for f in m.fields)).encode())


def pack(name: str, values: dict) -> bytes:
    out = b""
    for f in MESSAGES[name].fields:
        v = values.get(f.name, 0)
        if f.type.startswith("char["):
            out += (v or "").encode()[:int(f.type[5:-1])]
        else:
            out += struct.pack("<" + FORMATS[f.type], v)
    return out


def unpack(name: str, payload: bytes) -> dict:
    out, pos = {}, 0
    for f in MESSAGES[name].fields:
        if f.type.startswith("char["):
            out[f.name] = payload[pos:].decode(errors="replace")
            break
        (out[f.name],) = struct.unpack_from("<" + FORMATS[f.type], payload, pos)
        pos += struct.calcsize(FORMATS[f.type])
    return out


def tag(key: bytes, session: int, header: bytes, payload: bytes, link_id: int, counter: int) -> bytes:
    """BLAKE2s-64(key; session u32 | header | payload | link id u8 | counter u48)."""
    data = struct.pack("<I", session) + header + payload + bytes([link_id]) + counter.to_bytes(6, "little")
    return hashlib.blake2s(data, key=key, digest_size=8).digest()


@dataclass
class Sig:
    key: bytes
    session: int
    link_id: int = 0
    counter: int | None = None


def raw_frame(name: str, values: dict, seq: int, sig: Sig | None = None) -> bytes:
    """header | payload [| link id | counter | tag], before its CRC."""
    payload = pack(name, values)
    mid = MESSAGES[name].id
    if sig is None:
        return struct.pack("<BBHH", PROTO_VERSION, mid, seq, len(payload)) + payload
    header = struct.pack("<BBHH", PROTO_VERSION, mid | SIGNED, seq, len(payload))
    t = tag(sig.key, sig.session, header, payload, sig.link_id, sig.counter)
    return header + payload + bytes([sig.link_id]) + sig.counter.to_bytes(6, "little") + t


def wire(name: str, raw: bytes) -> bytes:
    """COBS(raw | CRC-32C from the message's seed) 0x00."""
    return cobs_encode(raw + struct.pack("<I", crc32c(raw, seed(name)))) + b"\x00"


@dataclass
class Frame:
    name: str
    seq: int
    values: dict
    t: float
    raw: bytes = b""           # header | payload | signature, without the CRC


def board_tag_ok(f: Frame, key: bytes, session: int) -> bool:
    """Whether a frame from the board is signed as docs/firmware.md says a keyed board
    signs its own: link id 255 and the tag over session, header, payload, link id, counter."""
    if not f.raw[1] & SIGNED:
        return False
    length = struct.unpack_from("<H", f.raw, 4)[0]
    header, payload, sig = f.raw[:6], f.raw[6:6 + length], f.raw[6 + length:]
    return len(sig) == 15 and sig[0] == 255 and tag(key, session, header, payload, 255,
                                                      int.from_bytes(sig[1:7], "little")) == sig[7:]


def parse(enc: bytes, t: float) -> Frame | None:
    """A frame from the board (CRC checked), or None for one this stranger cannot read."""
    try:
        raw = cobs_decode(enc)
        version, mid, seq, length = struct.unpack_from("<BBHH", raw)
        name = BY_ID[mid & 0x7F]
        body = raw[:-4]
        if crc32c(body, seed(name)) != struct.unpack("<I", raw[-4:])[0]:
            return None
        return Frame(name, seq, unpack(name, raw[6:6 + length]), t, body)
    except (ValueError, KeyError, struct.error, IndexError):
        return None


# ---- talking to a board ----------------------------------------------------------------

class Board:
    """A TCP connection to a board, read in the background of each call: every frame
    it sent, in order, with the time it was read."""

    def __init__(self, port: int, host: str = "127.0.0.1"):
        self.sock = socket.create_connection((host, port), timeout=5)
        self.sock.setblocking(False)
        self.buf = b""
        self.frames: list[Frame] = []
        self.seq = 0
        self.session: int | None = None
        self.counter = time.time_ns() // 10_000
        self.key_alive = True          # the owner keeps the link alive between probes

    def close(self):
        self.sock.close()

    def send(self, data: bytes):
        self.sock.sendall(data)

    def pump(self, wait: float = 0.0):
        end = time.monotonic() + wait
        while True:
            try:
                chunk = self.sock.recv(65536)
                if not chunk:
                    raise ConnectionError("the board closed the connection")
                self.buf += chunk
            except BlockingIOError:
                if time.monotonic() >= end:
                    break
                time.sleep(0.002)
            *whole, self.buf = self.buf.split(b"\x00")
            now = time.monotonic()
            self.frames += [f for f in (parse(e, now) for e in whole if e) if f is not None]

    def wait_for(self, pred, timeout: float, since: int = 0) -> Frame | None:
        end = time.monotonic() + timeout
        while True:
            for f in self.frames[since:]:
                if pred(f):
                    return f
            if time.monotonic() > end:
                return None
            self.pump(0.01)

    def next_seq(self) -> int:
        self.seq = (self.seq + 1) & 0xFFFF
        return self.seq

    def sig(self, key: bytes = KEY, **kw) -> Sig:
        self.counter = max(self.counter + 1, time.time_ns() // 10_000)
        return Sig(key, self.session, counter=self.counter, **kw)

    def hello(self, timeout: float = 10.0) -> dict:
        since = len(self.frames)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.send(wire("HELLO", raw_frame("HELLO", {}, self.next_seq())))
            f = self.wait_for(lambda f: f.name == "HELLO", 1.0, since)
            if f is not None:
                self.session = f.values["session"]
                return f.values
        raise AssertionError("no HELLO")

    def owner(self, name: str, values: dict | None = None, timeout: float = 3.0) -> Frame:
        """A command signed with the key, its ACK or NACK."""
        seq = self.next_seq()
        since = len(self.frames)
        self.send(wire(name, raw_frame(name, values or {}, seq, self.sig())))
        f = self.wait_for(lambda f: f.name in ("ACK", "NACK") and f.values["seq"] == seq, timeout, since)
        assert f is not None, f"no answer to the owner's {name}"
        return f

    def keepalive(self):
        """A HEARTBEAT signed with the key: only an authenticated frame is liveness (the
        virtual board drops a client silent for 3 s while IDLE)."""
        if self.key_alive:
            self.send(wire("HEARTBEAT", raw_frame("HEARTBEAT", {}, self.next_seq(), self.sig())))

    def heartbeat(self, timeout: float = 3.0) -> dict:
        """The counters of a HEARTBEAT read after everything already received."""
        self.pump(0)
        since = len(self.frames)
        f = self.wait_for(lambda f: f.name == "HEARTBEAT", timeout, since)
        assert f is not None, "no HEARTBEAT"
        return f.values


def refused_count(hb: dict) -> int:
    return hb["rx_refused"] + hb["auth_refused"]


@dataclass
class Table:
    target: str
    rows: list = field(default_factory=list)      # (attack, probe, outcome, detail)
    notes: list = field(default_factory=list)     # what was checked beside the attacks
    unsigned_own: int = 0                         # kinds of the board's frames not signed right

    def add(self, attack: str, probe: str, outcome: str, detail: str = ""):
        self.rows.append((attack, probe, outcome, detail))

    def count(self, outcome: str) -> int:
        return sum(1 for r in self.rows if r[2] == outcome)

    def line(self) -> str:
        return (f"{self.target}: tried {len(self.rows)}, refused {self.count('refused')}, "
                f"accepted {self.count('accepted')}, lost {self.count('lost')}")

    def details(self) -> str:
        """One line per probe, identical ones (the 30 SENSOR_FRAMEs of a replay) as one with their count."""
        lines, last, n = [], None, 0
        for row in self.rows + [None]:
            if row == last:
                n += 1
                continue
            if last is not None:
                a, p, o, d = last
                lines.append(f"  {a:<10} {p + (f' (x{n})' if n > 1 else ''):<58} {o:<8} {d}")
            last, n = row, 1
        return "\n".join(lines + [f"  ({n})" for n in self.notes])


# ---- the attacks -----------------------------------------------------------------------

WANTS = {"GET_PARAMS": "PARAMS", "GET_STEP_RESULT": "STEP_RESULT", "SENSOR_FRAME": "STEP_DIGEST",
         "MEASURED_FRAME": "STEP_DIGEST"}


def probe(b: Board, name: str, data: bytes, seq: int, settle: float) -> tuple[str, str]:
    """Send one probe's bytes; (outcome, detail) from what the board answers."""
    b.keepalive()
    before = refused_count(b.heartbeat())
    since = len(b.frames)
    b.send(data)
    want = WANTS.get(name)
    f = b.wait_for(lambda f: (f.name in ("ACK", "NACK") and f.values["seq"] == seq) or f.name == want, settle, since)
    if f is not None and f.name == "NACK":
        return "refused", f"NACK reason {f.values['reason']} detail {f.values['detail']}"
    if f is not None:
        return "accepted", f.name
    hb = b.heartbeat()
    if hb["mode"] != 0:
        return "accepted", f"mode {hb['mode']}"
    if refused_count(hb) > before:
        return "refused", f"counted (rx_refused {hb['rx_refused']}, auth_refused {hb['auth_refused']})"
    return "lost", "no answer and no count"


def recrc(name: str, raw: bytes) -> bytes:
    return wire(name, raw)


def sensor_values(k: int) -> dict:
    return {"k": k, "kind": 0, "measured_x": 2.41, "measured_y": 1.76}


def signing_probes(b: Board, t: Table, settle: float):
    """The signing probes, on a board whose owner has set its streams (frames in, a
    STEP_DIGEST after each step, a HEARTBEAT every period)."""
    cmds = [("SET_MODE", {"mode": 1}), ("SET_MODE", {"mode": 0}), ("SET_MODE", {"mode": 2}),
            ("SET_PARAMS", b.params), ("SET_TRAJECTORY", b.trajectory), ("SET_STREAMS", b.streams),
            ("SENSOR_FRAME", sensor_values(1)), ("GET_PARAMS", {}), ("GET_STEP_RESULT", {}),
            ("MEASURED_FRAME", {"k": 1, "x": 2.41, "y": 1.76})]
    for name, values in cmds:
        seq = b.next_seq()
        t.add("unsigned", f"{name} {values.get('mode', '')}".strip(), *probe(b, name, wire(name, raw_frame(name, values, seq)), seq, settle))
    for name, values in cmds[:1] + cmds[3:4] + cmds[6:8] + cmds[9:]:
        seq = b.next_seq()
        t.add("other key", name, *probe(b, name, wire(name, raw_frame(name, values, seq, b.sig(OTHER))), seq, settle))
    # replays of what the owner sent and the board accepted
    for name, values in (("GET_PARAMS", {}), ("SET_STREAMS", b.streams), ("SET_MODE", {"mode": 0})):
        seq = b.next_seq()
        data = wire(name, raw_frame(name, values, seq, b.sig()))
        b.send(data)
        assert b.wait_for(lambda f: f.name == "ACK" and f.values["seq"] == seq, 3.0) is not None, name
        t.add("replay", f"the owner's accepted {name}", *probe(b, name, data, seq, settle))

    def start_frame(**kw) -> tuple[int, bytes]:
        seq = b.next_seq()
        return seq, raw_frame("SET_MODE", {"mode": 1}, seq, b.sig(**kw))

    for i in range(8):
        seq, raw = start_frame()
        bad = bytearray(raw)
        bad[-8 + i] ^= 1 << (i % 8)
        t.add("tag", f"SET_MODE start, tag byte {i} bit {i % 8} flipped", *probe(b, "SET_MODE", recrc("SET_MODE", bytes(bad)), seq, settle))
    seq, raw = start_frame()
    t.add("tag", "SET_MODE start, tag all zero", *probe(b, "SET_MODE", recrc("SET_MODE", raw[:-8] + bytes(8)), seq, settle))
    for cut in (1, 4, 8):
        seq, raw = start_frame()
        t.add("truncated", f"SET_MODE start, {cut} tag bytes cut", *probe(b, "SET_MODE", recrc("SET_MODE", raw[:-cut]), seq, settle))
    seq, raw = start_frame()
    cleared = bytes([raw[0], raw[1] & 0x7F]) + raw[2:]
    t.add("flag", "signed bit cleared, signature kept", *probe(b, "SET_MODE", recrc("SET_MODE", cleared), seq, settle))
    seq = b.next_seq()
    unsigned = raw_frame("SET_MODE", {"mode": 1}, seq)
    alone = bytes([unsigned[0], unsigned[1] | SIGNED]) + unsigned[2:]
    t.add("flag", "signed bit set, no signature", *probe(b, "SET_MODE", recrc("SET_MODE", alone), seq, settle))
    seq2 = b.next_seq()
    other = raw_frame("SET_MODE", {"mode": 1}, seq2, Sig(KEY, b.session ^ 0x1, counter=b.sig().counter))
    t.add("session", "signed for another session", *probe(b, "SET_MODE", recrc("SET_MODE", other), seq2, settle))
    tampers = {"payload (stop made start)": 6, "link id": 7, "counter": 8, "seq": 2}
    for what, at in tampers.items():
        seq = b.next_seq()
        raw = bytearray(raw_frame("SET_MODE", {"mode": 0 if what.startswith("payload") else 1}, seq, b.sig()))
        raw[at] ^= 1
        if at == 2:
            seq ^= 1
        t.add("tamper", f"{what}, CRC recomputed", *probe(b, "SET_MODE", recrc("SET_MODE", bytes(raw)), seq, settle))
    for what, counter in (("10^12 ahead (a clock 116 days fast)", b.counter + 10 ** 12), ("2^48 - 1", 2 ** 48 - 1)):
        seq = b.next_seq()
        data = wire("SET_MODE", raw_frame("SET_MODE", {"mode": 0}, seq, Sig(KEY, b.session, counter=counter)))
        outcome, detail = probe(b, "SET_MODE", data, seq, settle)
        after = b.owner("SET_MODE", {"mode": 0})
        if after.name != "ACK":
            outcome, detail = "accepted", f"locked the owner out: {after.values}"
        t.add("counter", f"owner's key, counter {what}", outcome, detail)


def owner_session(b: Board) -> list[bytes]:
    """The owner's session as recorded on the wire: streams, parameters, start, 30
    SENSOR_FRAMEs, stop."""
    sent = []

    def send(name, values):
        seq = b.next_seq()
        data = wire(name, raw_frame(name, values, seq, b.sig()))
        sent.append((name, seq, data))
        b.send(data)
        return seq

    for name, values in (("SET_STREAMS", b.streams), ("SET_PARAMS", b.params), ("SET_MODE", {"mode": 1})):
        seq = send(name, values)
        assert b.wait_for(lambda f: f.name == "ACK" and f.values["seq"] == seq, 3.0) is not None, name
    for k in range(30):
        send("SENSOR_FRAME", sensor_values(k))
        b.pump(0.01)
    send("SET_MODE", {"mode": 0})
    b.pump(0.3)
    return sent


def replay(b: Board, recorded, t: Table, boot: int):
    """The recording sent byte for byte by a client without the key on a later boot: a
    command is refused by its NACK, the SENSOR_FRAMEs (never answered) by the board's
    count of refused frames rising by one for each frame sent."""
    before = refused_count(b.heartbeat())
    since = len(b.frames)
    for _, _, data in recorded:
        b.send(data)
        b.pump(0.02)
    after = b.heartbeat()
    counted = refused_count(after) - before
    answers = {f.values["seq"]: f for f in b.frames[since:] if f.name in ("ACK", "NACK")}
    stepped = [f for f in b.frames[since:] if f.name in ("STEP_RESULT", "STEP_DIGEST")]
    for name, seq, _ in recorded:
        probe_name = f"boot {boot}: the owner's {name} replayed"
        a = answers.get(seq)
        if a is not None:
            t.add("reboot", probe_name, "refused" if a.name == "NACK" else "accepted",
                  f"{a.name} {a.values}")
        elif stepped or after["mode"] != 0:
            t.add("reboot", probe_name, "accepted", f"{len(stepped)} steps, mode {after['mode']}")
        elif counted >= len(recorded):
            t.add("reboot", probe_name, "refused", f"counted ({counted} refused of {len(recorded)} sent)")
        else:
            t.add("reboot", probe_name, "lost", f"{counted} refused of {len(recorded)} sent")


def bad_values() -> list[tuple[str, str, float]]:
    """(message, field, value): the values of issue 30 §5 that ran the motors blind, the
    bools that are neither 0 nor 1, and for every float field NaN, the infinities and
    +-3e38 (tau_max's +inf, no saturation, is a valid value)."""
    out = [("SET_PARAMS", "tau_max", 1e-40), ("SET_PARAMS", "v_b0", 1e-40), ("SET_PARAMS", "v_k3", 3e38),
           ("SET_PARAMS", "v_phi", 3e38), ("SET_PARAMS", "frontend_odometry", 2), ("SET_PARAMS", "frontend_odometry", 255)]
    for msg in ("SET_PARAMS", "SET_TRAJECTORY"):
        for f in MESSAGES[msg].fields:
            if f.type == "f32":
                for v in (math.nan, math.inf, -math.inf, 3e38, -3e38):
                    if not (f.name == "tau_max" and v == math.inf):
                        out.append((msg, f.name, v))
    return out


def param_id(msg: str, field_name: str) -> int:
    (f,) = [f for f in MESSAGES[msg].fields if f.name == field_name]
    c = re.sub(r"\[\d+\]\[\d+\]$", "", f.map)
    (p,) = [p for p in PARAMS.values() if p.c == c]
    return p.id


def value_attacks(b: Board, t: Table):
    """Each value signed by the owner: refused is a NACK naming its parameter."""
    for msg, name, value in bad_values():
        base = b.params if msg == "SET_PARAMS" else b.trajectory
        f = b.owner(msg, {**base, name: value})
        want = param_id(msg, name)
        if f.name == "NACK" and f.values["detail"] == want:
            t.add("value", f"{name} = {value:g}", "refused", f"NACK detail {want}")
        elif f.name == "NACK":
            t.add("value", f"{name} = {value:g}", "accepted", f"NACK names {f.values['detail']}, not {want}")
        else:
            t.add("value", f"{name} = {value:g}", "accepted", "ACK")


def setup_owner(b: Board):
    """HELLO, the board's own configuration read back (PARAMS), and its streams set: frames
    in, a STEP_DIGEST after each step, a HEARTBEAT every period, no telemetry."""
    b.hello()
    since = len(b.frames)
    b.owner("GET_PARAMS")
    p = b.wait_for(lambda f: f.name == "PARAMS", 3.0, since)
    assert p is not None, "no PARAMS for the owner"
    b.params = {f.name: p.values[f.name] for f in MESSAGES["SET_PARAMS"].fields}
    b.trajectory = {f.name: p.values[f.name] for f in MESSAGES["SET_TRAJECTORY"].fields}
    b.streams = {"input": 1, "step_results": 2, "telemetry_every": 0, "heartbeat_every": 1, "link_timeout_ms": 2000}
    f = b.owner("SET_STREAMS", b.streams)
    assert f.name == "ACK", f.values


# ---- the boards, started as a user starts them -----------------------------------------

@contextmanager
def qemu_board(key_file: Path):
    """`wmrtrack board --qemu --key K`: the image on QEMU, its UART at the socket:// URL
    printed on the first line; yields the port."""
    srv = subprocess.Popen([str(WMRTRACK), "board", "--qemu", "--key", str(key_file)], stdout=subprocess.PIPE, text=True)
    try:
        url = srv.stdout.readline().strip()
        m = re.fullmatch(r"socket://127\.0\.0\.1:(\d+)", url)
        assert m, f"board --qemu printed {url!r}"
        yield int(m.group(1)), srv
    finally:
        srv.terminate()
        srv.wait(20)


def write_key_file(path: Path, key: bytes) -> Path:
    path.write_text(key.hex() + "\n")
    path.chmod(0o600)
    return path


def own_frames_checked(b: Board, t: Table):
    """Every frame the board sent this owner, checked with hashlib: a keyed board signs
    all of its own; one that does not is a frame a stranger could have forged."""
    frames = [f for f in b.frames if f.values.get("session", b.session) == b.session]
    bad = sorted({f.name for f in frames if not board_tag_ok(f, KEY, b.session)})
    t.notes.append(f"the board's own {len(frames)} frames to the owner: "
                   + ("every one signed by it (hashlib)" if not bad else f"NOT signed right: {bad}"))
    t.unsigned_own += len(bad)


def owners_boot(port: int, t: Table, settle: float) -> tuple[list, int]:
    """The first boot, the owner's connection: the signing probes and the configuration
    values, then the owner's session recorded and every frame the board sent checked;
    (the recording, its session)."""
    b = Board(port)
    setup_owner(b)
    signing_probes(b, t, settle)
    value_attacks(b, t)
    recorded = owner_session(b)
    own_frames_checked(b, t)
    b.close()
    return recorded, b.session


def attack_virtual_board(key_file: Path) -> Table:
    t = Table("virtual board")
    with virtual_board(key_file) as (port, srv):
        recorded, first = owners_boot(port, t, settle=0.15)
        for boot in (2, 3):                       # each connection is a fresh boot
            time.sleep(0.3)
            s = Board(port)
            s.key_alive = False                   # a stranger: no key
            s.hello()
            assert s.session != first
            replay(s, recorded, t, boot)
            s.close()
        hog(port, t)
    return t


def hog(port: int, t: Table, idle_s: float = 3.0):
    """A stranger holds the connection, sending a 0x00 every 0.5 s; the owner tries every
    0.5 s and must be in within the idle drop (3 s) and a margin."""
    stranger = socket.create_connection(("127.0.0.1", port))
    time.sleep(0.2)
    t0 = time.monotonic()
    got_in = None
    try:
        while time.monotonic() - t0 < idle_s + 3.0:
            stranger.sendall(b"\x00")
            try:
                b = Board(port)
                b.hello(timeout=0.4)
                b.close()
                got_in = time.monotonic() - t0
                break
            except (AssertionError, ConnectionError, OSError):
                pass
            time.sleep(0.1)
    finally:
        stranger.close()
    if got_in is not None and got_in <= idle_s + 1.5:
        t.add("hog", "a 0x00 every 0.5 s from a stranger", "refused", f"owner in after {got_in:.1f} s")
    else:
        t.add("hog", "a 0x00 every 0.5 s from a stranger", "accepted",
              "owner kept out" if got_in is None else f"owner in only after {got_in:.1f} s")


def attack_qemu(key_file: Path) -> Table:
    t = Table("QEMU")
    with qemu_board(key_file) as (port, srv):
        recorded, first = owners_boot(port, t, settle=0.5)
    sessions = {first}
    for boot in (2, 3):                           # a fresh QEMU: a power cycle
        with qemu_board(key_file) as (port, srv):
            s = Board(port)
            s.key_alive = False
            s.hello()
            sessions.add(s.session)
            replay(s, recorded, t, boot)
            s.close()
    assert len(sessions) == 3, sessions
    return t


# ---- tests -----------------------------------------------------------------------------

def test_the_strangers_codec_reads_its_own_vectors():
    """The stranger's own CRC-32C and COBS against their published check values (RFC 3720's
    CRC-32C of "123456789"; the COBS paper's examples), so a failure below is the board's."""
    assert crc32c(b"123456789") == 0xE3069283
    assert cobs_encode(b"\x00") == b"\x01\x01"
    assert cobs_encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    assert cobs_encode(bytes(range(1, 255))) == b"\xff" + bytes(range(1, 255)) + b"\x01"
    for raw in (b"", b"\x00\x00", bytes(range(256)) * 2, b"\x01" * 600):
        assert cobs_decode(cobs_encode(raw)) == raw


def report(t: Table, capsys) -> None:
    with capsys.disabled():
        print("\n" + t.line() + "\n" + t.details())


def check(t: Table):
    bad = [r for r in t.rows if r[2] != "refused"]
    assert not bad, t.line() + "\n" + "\n".join(map(str, bad))
    assert t.notes and t.unsigned_own == 0, t.notes


@pytest.mark.slow    # about 13 s: every attack of the table, each against a fresh board
def test_every_attack_on_the_virtual_board_is_refused(tmp_path, capsys):
    t = attack_virtual_board(write_key_file(tmp_path / "k.key", KEY))
    report(t, capsys)
    check(t)


@pytest.mark.slow
@pytest.mark.qemu
def test_every_attack_on_qemu_is_refused(tmp_path, capsys, qemu_image):
    t = attack_qemu(write_key_file(tmp_path / "k.key", KEY))
    report(t, capsys)
    check(t)


def main() -> int:
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        key_file = write_key_file(Path(d) / "k.key", KEY)
        tables = [attack_virtual_board(key_file), attack_qemu(key_file)]
    print("; ".join(t.line() for t in tables))
    for t in tables:
        print(t.line())
        print(t.details())
    return 0 if all(t.count("refused") == len(t.rows) and t.unsigned_own == 0 for t in tables) else 1


if __name__ == "__main__":
    sys.exit(main())
