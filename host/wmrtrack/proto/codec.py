"""The host side of the wire format (firmware/proto/messages.toml documents it).

Framing through the ``cobs`` and ``crc32c`` packages, message layouts from the tables
generated from the schema: an implementation independent of the firmware's C codec,
so that each checks the other. Floats decode to numpy float32 with their exact bits.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
from dataclasses import dataclass, field

import crc32c
import numpy as np
from cobs import cobs

from .messages import MAX_PAYLOAD, MESSAGES, PROTO_VERSION
from .schema import WIRE, MessageDef

HEADER = struct.Struct("<BBHH")       # version, msg_id, seq, payload length
BY_ID = {m.id: m for m in MESSAGES.values()}
SIGNED = 0x80                         # msg_id bit 7: a signature follows the payload
TAG = 8
SIGNATURE = 1 + 6 + TAG               # link id, counter u48, tag
KEY = 32
COUNTER_MAX = (1 << 48) - 1
#: the link id of the board's own frames (firmware/proto/wmr_auth.h WMR_AUTH_OWN_LINK_ID):
#: a board refuses it from a host, and a host takes only it from the board
OWN_LINK_ID = 255
MAX_RAW = HEADER.size + MAX_PAYLOAD + SIGNATURE + 4
MAX_ENCODED = MAX_RAW + MAX_RAW // 254 + 2

#: decode failures, named as the C decoder's statuses (wmr_link_status_t)
ERRORS = ("cobs", "short", "length", "unknown", "crc", "version", "overflow")


class FrameError(ValueError):
    """A frame that does not decode; ``kind`` is one of ERRORS."""

    def __init__(self, kind: str, msg: str):
        super().__init__(msg)
        self.kind = kind


@dataclass(frozen=True)
class Signature:
    link_id: int
    counter: int
    tag: bytes


def tag(key: bytes, session: int, header: bytes, payload: bytes, link_id: int, counter: int) -> bytes:
    """BLAKE2s-64(key; session u32 | header | payload | link id | counter u48), as
    firmware/proto/wmr_auth.h defines it (header with the signed flag set)."""
    data = struct.pack("<I", session) + header + payload + bytes([link_id]) + counter.to_bytes(6, "little")
    return hashlib.blake2s(data, key=key, digest_size=TAG).digest()


@dataclass
class Signer:
    """Signs what a host sends to a board with a provisioned key: the board's session
    (its HELLO's) and a counter that only increases, started from the clock in 10 us
    units (MAVLink's timestamp) so that a restarted host continues above itself."""
    key: bytes
    link_id: int = 0
    session: int | None = None
    counter: int = 0

    def __post_init__(self):
        if len(self.key) != KEY:
            raise ValueError(f"a signing key is {KEY} bytes, not {len(self.key)}")
        if not 0 <= self.link_id < OWN_LINK_ID:
            raise ValueError(f"link id {self.link_id} is not 0..254 ({OWN_LINK_ID} is the board's own)")

    def next_counter(self) -> int:
        self.counter = max(self.counter + 1, time.time_ns() // 10_000)
        if self.counter > COUNTER_MAX:
            raise ValueError("signing counter exhausted (2^48 - 1): the board's next session starts it again")
        return self.counter


@dataclass
class Message:
    name: str
    seq: int
    values: dict = field(default_factory=dict)
    signature: Signature | None = None
    payload: bytes = b""             # the payload as it was on the wire (decode), for a C decoder

    @property
    def id(self) -> int:
        return MESSAGES[self.name].id


def _f32_bits(v) -> int:
    return int(np.asarray(v, np.float32).view(np.uint32))


def _q16(v: float, scale: float) -> int:
    """As the firmware's wmr_q16: round(x / scale) half away from zero, saturated, in float32."""
    y = np.float32(v) * np.float32(1.0 / scale)
    if np.isnan(y):
        return 0
    if y >= 32767:
        return 32767
    if y <= -32768:
        return -32768
    return int(np.trunc(y + np.float32(0.5 if y >= 0 else -0.5)))


def values(name: str, **given) -> dict:
    """Every field of message ``name``: the given ones, the rest 0 (text empty)."""
    m = MESSAGES[name]
    unknown = set(given) - {f.name for f in m.fields}
    if unknown:
        raise KeyError(f"{name} has no field {', '.join(sorted(unknown))}")
    return {f.name: given.get(f.name, "" if f.text_max is not None else 0) for f in m.fields}


def pack(name: str, values: dict) -> bytes:
    """The payload of message ``name``; every field must be given (text fields as str/bytes)."""
    m = MESSAGES[name]
    missing = [f.name for f in m.fields if f.name not in values]
    if missing:
        raise KeyError(f"{name}: missing fields {', '.join(missing)}")
    fixed, text, floats, at = [], b"", [], []
    for f in m.fields:
        v = values[f.name]
        if f.text_max is not None:
            text = (v.encode() if isinstance(v, str) else bytes(v))[: f.text_max]
        elif f.type == "f32":
            at.append(len(fixed))
            floats.append(v)
            fixed.append(0)
        elif f.scale is not None:
            fixed.append(_q16(v, f.scale))
        else:
            fixed.append(int(v))
    if floats:                                # their bit patterns, all in one conversion
        for i, bits in zip(at, np.asarray(floats, np.float32).view(np.uint32).tolist()):
            fixed[i] = bits
    return struct.pack(m.fixed_format, *fixed) + text


def unpack(m: MessageDef, payload: bytes) -> dict:
    n = m.fixed_size
    if len(payload) < n or len(payload) > m.size or (len(payload) != n and m.size == n):
        raise FrameError("length", f"{m.name}: payload of {len(payload)} bytes, expected "
                         f"{n if m.size == n else f'{n}..{m.size}'}")
    raw = struct.unpack(m.fixed_format, payload[:n])
    out, i, floats = {}, 0, []
    for f in m.fields:
        if f.text_max is not None:
            out[f.name] = payload[n:].decode("utf-8", errors="replace")
            continue
        v = raw[i]
        i += 1
        if f.type == "f32":
            floats.append((f.name, v))
            out[f.name] = None                 # (keeps the fields' order)
        elif f.scale is not None:
            out[f.name] = v * f.scale
        else:
            out[f.name] = v
    if floats:                                # float32 scalars of the bit patterns, in one conversion
        values = np.array([v for _, v in floats], np.uint32).view(np.float32)
        for (name, _), value in zip(floats, values):
            out[name] = value
    return out


def unpack_columns(m: MessageDef, payloads) -> dict[str, np.ndarray]:
    """Many payloads of fixed-size message ``m`` at once, as a column per field, by
    :func:`unpack`'s rules: float32 fields their bit patterns as np.float32, fixed
    point raw * scale (float64), integers of their wire type."""
    if m.size != m.fixed_size:
        raise ValueError(f"{m.name} ends in text: its payloads have no fixed size")
    for p in payloads:
        if len(p) != m.size:
            raise FrameError("length", f"{m.name}: payload of {len(p)} bytes, expected {m.size}")
    if not m.fields:
        return {}
    wire = np.dtype([(f.name, "<" + WIRE[f.type]) for f in m.fields])
    raw = np.frombuffer(b"".join(payloads), wire)
    out = {}
    for f in m.fields:
        column = np.ascontiguousarray(raw[f.name])
        if f.type == "f32":
            out[f.name] = column.view(np.float32)
        elif f.scale is not None:
            out[f.name] = column * f.scale
        else:
            out[f.name] = column
    return out


def digest64(data: bytes) -> int:
    """The lockstep digest (firmware/proto wmr_link.h wmr_digest64): ``data`` as
    little-endian 32-bit words, the last zero-padded; h = (h ^ w) * FNV-64 prime,
    h ^= h >> 32, from FNV-64's offset basis."""
    h = 0xCBF29CE484222325
    tail = len(data) % 4
    if tail:
        data = bytes(data) + bytes(4 - tail)
    for (w,) in struct.iter_unpack("<I", data):
        h = ((h ^ w) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
        h ^= h >> 32
    return h


# STEP_RESULT's fields the digest covers: all but k and the two cycle counts, which a
# host's models do not compute
DIGEST_START = 12


def step_result_digest(values: dict) -> int:
    """The digest a board's STEP_DIGEST carries for a STEP_RESULT of these ``values``."""
    return digest64(pack("STEP_RESULT", values)[DIGEST_START:])


def encode(name: str, values: dict, seq: int, signer: Signer | None = None, counter: int | None = None) -> bytes:
    """A whole frame: COBS(header | payload [| signature] | crc) followed by the 0x00
    delimiter; signed when a signer (with the board's session) is given, with its next
    counter or ``counter``."""
    m = MESSAGES[name]
    payload = pack(name, values)
    if signer is None:
        raw = HEADER.pack(PROTO_VERSION, m.id, seq & 0xFFFF, len(payload)) + payload
    else:
        if signer.session is None:
            raise ValueError("signing needs the board's session (its HELLO)")
        n = signer.next_counter() if counter is None else counter
        header = HEADER.pack(PROTO_VERSION, m.id | SIGNED, seq & 0xFFFF, len(payload))
        t = tag(signer.key, signer.session, header, payload, signer.link_id, n)
        raw = header + payload + bytes([signer.link_id]) + n.to_bytes(6, "little") + t
    crc = crc32c.crc32c(raw, value=m.seed)
    return cobs.encode(raw + struct.pack("<I", crc)) + b"\x00"


def verify(msg: Message, frame: bytes, key: bytes, session: int) -> bool:
    """Whether a decoded signed frame's tag is right for key and session (the board's
    check, for tests and captures)."""
    if msg.signature is None:
        return False
    raw = cobs.decode(frame)
    length = HEADER.unpack_from(raw)[3]
    want = tag(key, session, raw[:HEADER.size], raw[HEADER.size:HEADER.size + length], msg.signature.link_id,
               msg.signature.counter)
    return hmac.compare_digest(want, msg.signature.tag)


def decode(frame: bytes) -> Message:
    """One frame's bytes between delimiters -> Message, or FrameError naming the failure
    (checked in the C decoder's order)."""
    if len(frame) > MAX_ENCODED:
        raise FrameError("overflow", f"{len(frame)} bytes between delimiters, more than {MAX_ENCODED}")
    try:
        raw = cobs.decode(frame)
    except cobs.DecodeError as exc:
        raise FrameError("cobs", f"not COBS: {exc}") from None
    if len(raw) < HEADER.size + 4:
        raise FrameError("short", f"{len(raw)} bytes, less than a header and a CRC")
    version, msg_id, seq, length = HEADER.unpack_from(raw)
    sig = SIGNATURE if msg_id & SIGNED else 0
    msg_id &= ~SIGNED
    if length + sig + HEADER.size + 4 != len(raw):
        raise FrameError("length", f"length field {length} for {len(raw) - HEADER.size - sig - 4} payload bytes")
    if len(raw) > MAX_RAW:
        raise FrameError("length", f"payload of {length} bytes, more than any message ({MAX_PAYLOAD})")
    m = BY_ID.get(msg_id)
    if m is None:
        raise FrameError("unknown", f"unknown message id {msg_id}")
    crc = struct.unpack_from("<I", raw, len(raw) - 4)[0]
    want = crc32c.crc32c(raw[:-4], value=m.seed)
    if crc != want:
        raise FrameError("crc", f"{m.name}: CRC 0x{crc:08x}, expected 0x{want:08x}")
    if version != PROTO_VERSION:
        raise FrameError("version", f"protocol version {version}, this host speaks {PROTO_VERSION}")
    end = HEADER.size + length
    signature = None
    if sig:
        signature = Signature(raw[end], int.from_bytes(raw[end + 1:end + 7], "little"), bytes(raw[end + 7:end + 7 + TAG]))
    payload = bytes(raw[HEADER.size:end])
    return Message(m.name, seq, unpack(m, payload), signature, payload)


class Overrun(bytes):
    """A piece of a span without a delimiter longer than any frame (MAX_ENCODED bytes).
    The first piece (``first``) is longer than MAX_ENCODED, so decoding it is one
    ``overflow`` error, as in the C decoder; the pieces after it, up to the next
    delimiter, are handed on as they arrive (a capture keeps them) and are not decoded."""

    first: bool

    def __new__(cls, data: bytes, first: bool):
        obj = super().__new__(cls, data)
        obj.first = first
        return obj


def is_continuation(frame: bytes) -> bool:
    """True for an over-long span's later pieces: nothing to decode, already counted."""
    return isinstance(frame, Overrun) and not frame.first


class Splitter:
    """Cuts a byte stream into frames at 0x00 delimiters, holding at most MAX_ENCODED
    bytes like the firmware's decoder: a longer span is handed on in Overrun pieces as
    it arrives (nothing is dropped, so a capture stays lossless). ``max_frames`` caps the
    frames per call."""

    def __init__(self):
        self.pending = bytearray()
        self.overrun = False          # inside a span already longer than MAX_ENCODED

    def _hold(self, piece, frames: list) -> None:
        if self.overrun:
            if piece:
                frames.append(Overrun(bytes(piece), False))
            return
        self.pending += piece
        if len(self.pending) > MAX_ENCODED:
            frames.append(Overrun(bytes(self.pending), True))
            self.pending.clear()
            self.overrun = True

    def feed(self, data: bytes, max_frames: int | None = None) -> tuple[list[bytes], bytes]:
        """-> (frames, bytes not yet consumed because max_frames was reached)"""
        frames: list[bytes] = []
        view = memoryview(data)
        start = 0
        while True:
            if max_frames is not None and len(frames) >= max_frames:
                return frames, bytes(view[start:])
            i = data.find(b"\x00", start)
            if i < 0:
                self._hold(view[start:], frames)
                return frames, b""
            piece = view[start:i]
            start = i + 1
            if self.overrun:                  # the delimiter ends the over-long span
                self._hold(piece, frames)
                self.overrun = False
                continue
            chunk = bytes(self.pending) + bytes(piece)
            self.pending.clear()
            if len(chunk) > MAX_ENCODED:
                frames.append(Overrun(chunk, True))
            elif chunk:
                frames.append(chunk)

