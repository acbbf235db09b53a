"""A protocol link over any pyserial URL: a port (/dev/ttyUSB0, COM3), socket://host:port
(QEMU), loop:// (tests), a pty.

Commands (schema class "command") wait for the ACK or NACK that echoes their sequence
number and are retried on silence, with exponential backoff; streams are sent once and
never retried. Received frames are decoded as they arrive; statistics count frames
decoded, each kind of failure, and frames lost by the peer's sequence numbers.

With a recorder (``recorder=`` a wmrtrack.boards.capture.CaptureWriter), every frame is written to the
capture as it was on the wire, both directions, received ones before they are decoded.
With an observer (``observer=`` a callable, e.g. live.LiveStream.message), each frame
received is given to it once decoded (a live view).

With a key (``key=`` the 32 bytes of `wmrtrack keygen`), every frame sent is signed
(firmware/proto/wmr_auth.h): the board's session comes from its HELLO, which the link
asks for before its first signed frame when it has not seen one (a retried command is
signed afresh, so its counter is new and it is no replay). A board with a key signs
everything it sends too (its link id 255, a counter from 1 each session; HELLO's
capability signed_frames): the link then takes only frames whose tag is right for the
board's session and whose counter rises, and drops the rest as forged (counted in
``stats.forged``), so a stranger on a shared radio cannot feed it a "PWM 0" or replay
the board's frames of an earlier boot.
"""

from __future__ import annotations

import fcntl
import io
import logging
import secrets
import socket
import struct
import termios
import time
from collections import deque
from dataclasses import dataclass, field

import serial
from serial.urlhandler import protocol_socket

from . import codec
from ..params import NAMES as PARAM_NAMES
from .messages import ENUM_MEMBERS, ENUMS, MESSAGES

#: what a recorder is given with each chunk of the wire (the record kinds of a capture
#: file, wmrtrack.boards.capture): a received frame, the bytes left unframed at the end, a
#: frame received past its buffer (an overrun's continuation), a frame sent; and, from the
#: virtual HIL only, a SENSOR_FRAME of what its models gave the image's sensors in a period
#: (never on the wire)
FRAME, TAIL, OVERRUN, SENT, MODELS = 0, 1, 2, 3, 4

BY_ID = {m.id: m for m in MESSAGES.values()}

#: ports opened and commands retried, shown by `wmrtrack -v`
_log = logging.getLogger("wmrtrack.link")


class LinkError(RuntimeError):
    """A command that was refused (NACK: ``reason`` and ``detail`` as the board sent
    them) or never answered (both None)."""

    def __init__(self, text: str, reason: int | None = None, detail: int | None = None):
        super().__init__(text)
        self.reason, self.detail = reason, detail


NACK_REASONS = ENUMS["nack_reason"]
SIGNING = ENUM_MEMBERS["capability"]["signing"]
_AUTH = ENUM_MEMBERS["auth"]
#: what to do about a refused signature, after its reason
AUTH_REMEDIES = {
    _AUTH["replay"]: ": the board took a higher counter on this link id this session (another host on it, "
                     "or a host clock that was ahead): use another --link-id, or reset the board",
    _AUTH["ahead"]: ": this host's counter ran ahead of the board's own time since its last frame on this "
                    "link id (is the host clock right?); the board kept its last counter",
    _AUTH["streams_full"]: ": this session already has a counter for 4 link ids: use one of them, or reset "
                           "the board",
    _AUTH["no_session"]: ": the board has no RNG word and no launcher nonce, so its session could repeat",
}


def bits_named(enum: str, bits: int, sep: str = "; ") -> str:
    """The labels of the bits set in ``bits`` of a bit-set enumeration, "none" if none."""
    names = [label for value, label in ENUMS[enum].items() if bits & value]
    return sep.join(names) if names else "none"


def nack_text(reason: int, detail: int, msg_id: int | None = None) -> str:
    """A NACK by name: its reason, and its detail as the schema and the core name it:
    the parameter (params.toml's, as the C core's wmr_param_name) of an invalid one, the field of the
    command (``msg_id``) that is out of bounds, the fault that is latched, the
    peripherals a start needs and the board lacks, why a signature was refused."""
    r = ENUM_MEMBERS["nack_reason"]
    text = NACK_REASONS.get(reason, f"reason {reason}")
    if reason == r["fault_latched"]:
        return f"{text} ({ENUMS['fault'].get(detail, detail)})"
    if reason == r["param"]:
        return f"{text} ({PARAM_NAMES.get(detail, '?')}, detail {detail})"
    if reason == r["field"] and msg_id in BY_ID and detail < len(BY_ID[msg_id].fields):
        return f"{text} ({BY_ID[msg_id].name}.{BY_ID[msg_id].fields[detail].name})"
    if reason == r["not_ready"] and detail:
        return f"{text} (missing: {bits_named('peripheral', detail)})"
    if reason == r["not_ready"]:            # the core's own refusal (wmr_start)
        return f"{text} (the gyro is still calibrating at standstill, or the EKF has had no UWB fix yet)"
    if reason == r["unauthenticated"]:
        return f"{text} ({ENUMS['auth'].get(detail, detail)}){AUTH_REMEDIES.get(detail, '')}"
    return f"{text} (detail {detail})"


@dataclass
class LinkStats:
    frames_ok: int = 0
    errors: dict = field(default_factory=lambda: {k: 0 for k in codec.ERRORS})
    lost: int = 0          # sequence numbers skipped by the peer
    resyncs: int = 0       # frames that failed to decode (the decoder resynchronised after each)
    retries: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    forged: int = 0        # with a key: frames dropped as not the board's (tag, counter, session)
    unchecked: int = 0     # with a key: frames dropped before the board's HELLO gave its session

    def line(self) -> str:
        bad = ", ".join(f"{k} {v}" for k, v in self.errors.items() if v)
        return (f"frames ok {self.frames_ok}, lost {self.lost}, resyncs {self.resyncs}"
                f"{', ' + bad if bad else ''}, retries {self.retries}"
                f"{f', forged {self.forged} dropped' if self.forged else ''}"
                f"{f', {self.unchecked} before the HELLO dropped' if self.unchecked else ''}")


def endpoint(url: str) -> str:
    """A board's address as pyserial opens it: tcp://HOST:PORT (the spelling `board
    --listen` takes) is pyserial's socket://HOST:PORT; everything else as given."""
    return "socket://" + url[len("tcp://"):] if url.startswith("tcp://") else url


class Link:
    def __init__(self, url: str, baudrate: int = 115200, timeout: float = 0.02, retries: int = 3,
                 ack_timeout: float = 0.2, backoff: float = 2.0, port=None, key: bytes | None = None,
                 link_id: int = 0, recorder=None, observer=None):
        self.signer = codec.Signer(key, link_id) if key is not None else None
        self.recorder = recorder
        self.observer = observer
        if port is None:
            _log.info("opening %s at %d baud", endpoint(url), baudrate)
        self.port = port if port is not None else serial.serial_for_url(endpoint(url), baudrate=baudrate,
                                                                        timeout=timeout)
        self.retries, self.ack_timeout, self.backoff = retries, ack_timeout, backoff
        self.splitter = codec.Splitter()
        self.inbox: deque[codec.Message] = deque()
        self.last_log: str | None = None           # the text of the last LOG the board sent
        # with a key: whether the board's HELLO says it checks tags (None: no HELLO yet).
        # A board without a key accepts anyone's frames: with --key, nothing but a HELLO
        # request is sent to it (in clear, the user's key would be a false assurance)
        self.board_signs: bool | None = None
        # with a key: the board's own frames' counter in its session (None: the session's
        # first frame is still to come), and every session this link has taken, so that a
        # HELLO of an earlier boot, replayed, cannot take the link back to it
        self.rx_counter: int | None = None
        self.sessions_seen: set[int] = set()
        # the challenges of the last 8 HELLO requests: a signed HELLO of a session new to
        # this link counts only when it echoes one (an earlier boot's HELLO, replayed, cannot)
        self.challenges: deque[int] = deque(maxlen=8)
        self._confirm_session = False
        self._asked_at = 0.0
        self.forged_hello = False          # a signed HELLO whose tag this key does not give
        self.stats = LinkStats()
        self.seq = 0
        self.peer_seq: int | None = None

    def close(self, linger: bool = True) -> None:
        """Close the port. pyserial's socket:// port pauses 0.3 s after closing its socket,
        "in case of quick reconnects" to the same server; ``linger=False`` skips that
        pause, for a link whose server is stopped next (the QEMU a command started)."""
        if self.recorder is not None and self.splitter.pending:
            self.recorder.write(time.time_ns(), bytes(self.splitter.pending), TAIL)
            self.splitter.pending.clear()
        sock = getattr(self.port, "_socket", None)
        if not linger and isinstance(self.port, protocol_socket.Serial) and sock is not None:
            # what pyserial's close does before its pause (serial/urlhandler/protocol_socket.py)
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()
            self.port._socket = None
            self.port.is_open = False
            return
        self.port.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- sending -------------------------------------------------------------------
    def send(self, name: str, **values) -> int:
        """Send one frame; returns its sequence number."""
        if self.signer is not None and self.signer.session is None and name != "HELLO":
            self._learn_session()
        if self.board_signs is False and name != "HELLO":
            raise LinkError(f"{name} not sent: the board has no signing key (its HELLO says signing is off), so "
                            "with --key nothing would be authenticated; provision its key (`make provision "
                            "KEY_IMAGE=...`) or leave out --key to talk to it in clear")
        seq = self.seq
        self.seq = (self.seq + 1) & 0xFFFF
        # a HELLO request is never signed: it is open to anyone, and signed it would start
        # this link id's counter on the board (an automatic one could start it below a
        # counter the user meant to start from)
        signer = self.signer if self.signer is not None and self.signer.session is not None and name != "HELLO" \
            else None
        data = codec.encode(name, values, seq, signer)
        if self.recorder is not None:
            self.recorder.write(time.time_ns(), data[:-1], SENT)
        self.port.write(data)
        self.stats.bytes_out += len(data)
        return seq

    def hello(self, attempts: int = 3, wait: float = 1.0, boot_wait: float = 0.0) -> codec.Message | None:
        """The board's HELLO: one queued or arriving within ``boot_wait`` s (a board that
        just booted sends one), else asked for (a HELLO of zeroes) up to ``attempts``
        times, ``wait`` s each; None when it never answers."""
        def is_hello(m):
            return m.name == "HELLO"
        m = self.recv(boot_wait, match=is_hello)
        for _ in range(attempts):
            if m is not None:
                break
            self._ask_hello()
            m = self.recv(wait, match=is_hello)
            if m is None and self.forged_hello:
                raise LinkError(self.WRONG_KEY)
        return m

    WRONG_KEY = ("signing: the board's HELLO is not signed with this key (is --key the board's key file?), so "
                 "nothing it sends can be trusted, and nothing was sent to it")

    def _ask_hello(self) -> None:
        """A HELLO request with a fresh challenge, which the board's reply echoes (the
        last 8 are kept: replies to earlier requests still count)."""
        challenge = secrets.randbits(32) | 1
        self.challenges.append(challenge)
        self._asked_at = time.monotonic()
        self.send("HELLO", **dict(codec.values("HELLO"), challenge=challenge))

    def _learn_session(self) -> None:
        """The board's session for signing, from its HELLO (_pump takes it from a HELLO
        signed right that echoes a challenge); the HELLO stays queued for whoever waits
        for it. A board without a key leaves it unknown (send() then refuses)."""
        forged = self.stats.forged
        m = self.hello(self.retries + 1, self.ack_timeout)
        if m is not None:
            self.inbox.appendleft(m)
        if self.board_signs is False:
            return
        if m is None or self.signer.session is None:
            if self.forged_hello:
                raise LinkError(self.WRONG_KEY)
            raise LinkError("signing: the board sent no HELLO, so its session (for the tags) is unknown"
                            + (f" ({self.stats.forged - forged} forged frames dropped)" if self.stats.forged > forged
                               else ""))

    def command(self, name: str, **values) -> codec.Message:
        """Send a command and wait for its ACK; raises LinkError on NACK or silence."""
        if MESSAGES[name].klass != "command":
            raise ValueError(f"{name} is a {MESSAGES[name].klass}, not a command")
        wait = self.ack_timeout
        for attempt in range(self.retries + 1):
            if attempt:
                self.stats.retries += 1
                _log.info("%s: no ACK within %.2f s, retry %d of %d", name, wait / self.backoff, attempt,
                          self.retries)
            seq = self.send(name, **values)
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline:
                m = self.recv(deadline - time.monotonic(), match=lambda m, seq=seq: m.name in ("ACK", "NACK")
                              and m.values["seq"] == seq)
                if m is None:
                    break
                if m.name == "NACK":
                    v = m.values
                    raise LinkError(f"{name} refused: {nack_text(v['reason'], v['detail'], v['msg_id'])}",
                                    v["reason"], v["detail"])
                return m
            wait *= self.backoff
        raise LinkError(f"{name}: no ACK after {self.retries + 1} attempts")

    # --- receiving -----------------------------------------------------------------
    def _waiting(self) -> int:
        """Bytes the port holds now. A socket:// port's in_waiting says only 0 or 1 (a
        select), so a burst would come a byte per call; and pyserial's socket read that
        meets the peer's close drops what it had read in that call (the "busy" LOG a
        refusing board sends before closing was lost so): the kernel's count (FIONREAD)
        where the port has a descriptor, read exactly, never reaches into the close."""
        fileno = getattr(self.port, "fileno", None)
        if fileno is not None:
            try:
                return struct.unpack("i", fcntl.ioctl(fileno(), termios.FIONREAD, b"\0\0\0\0"))[0]
            except (OSError, ValueError, io.UnsupportedOperation):
                pass
        return self.port.in_waiting

    def _pump(self) -> None:
        """Read what is waiting (at most 4096 bytes: each call does bounded work) and decode it."""
        try:
            data = self.port.read(min(4096, max(1, self._waiting())))    # waits up to the timeout for one
            more = self._waiting() if data else 0
            if more:
                data += self.port.read(min(4096 - len(data), more))       # the rest of the burst, there now
        except serial.SerialException as exc:
            raise LinkError(self._closed_because(exc)) from None
        if not data:
            return
        self.stats.bytes_in += len(data)
        frames, _ = self.splitter.feed(data)
        now = time.time_ns()
        for f in frames:
            if self.recorder is not None:
                self.recorder.write(now, f, OVERRUN if codec.is_continuation(f) else FRAME)
            if codec.is_continuation(f):
                continue
            try:
                m = codec.decode(f)
            except codec.FrameError as exc:
                self.stats.errors[exc.kind] += 1
                self.stats.resyncs += 1
                continue
            if self.signer is not None:
                verdict = self._from_the_board(m, f)
                if verdict != "board":
                    self.stats.forged += verdict == "forged"
                    self.stats.unchecked += verdict == "unchecked"
                    continue
            self.stats.frames_ok += 1
            if self.peer_seq is not None:
                self.stats.lost += (m.seq - self.peer_seq - 1) & 0xFFFF
            self.peer_seq = m.seq
            if m.name == "LOG":
                self.last_log = m.values["text"]
            if self.observer is not None:
                self.observer(m)
            self.inbox.append(m)
        if self._confirm_session and time.monotonic() - self._asked_at > 0.2:
            self._confirm_session = False
            self._ask_hello()

    def _from_the_board(self, m: codec.Message, frame: bytes) -> str:
        """With a key: "board" for a decoded frame that is the board's own, "forged" for
        one that is not, "unchecked" for one that cannot be checked yet; the board's
        session is learnt from its HELLO.

        A keyed board signs everything (capability signed_frames): its frames count only
        with the right tag for its session, the board's link id and a counter above the
        last. A HELLO signed right starts a session's count (a reboot) when it echoes one
        of this link's challenges and its session was never this link's before; the
        board's boot HELLO, or an earlier boot's replayed, is unchecked and makes the
        link ask again. An unsigned HELLO saying the board has no key is believed only
        before any session was taken (the link then sends nothing: a stranger can only
        stop it talking); after one, or claiming signing, it is a forgery, as is anything
        else unsigned from a keyed board. Before the first HELLO nothing can be checked."""
        sig = m.signature
        if m.name == "HELLO":
            if sig is None:
                if m.values["capabilities"] & SIGNING or self.sessions_seen:
                    return "forged"
                self.board_signs = False
                return "board"
            session = m.values["session"]
            fresh = session != self.signer.session
            if not codec.verify(m, frame, self.signer.key, session):
                self.forged_hello = True          # another key, or forged: the error says which
                return "forged"
            if sig.link_id != codec.OWN_LINK_ID \
                    or (fresh and session in self.sessions_seen) \
                    or (not fresh and self.rx_counter is not None and sig.counter <= self.rx_counter):
                return "forged"
            if fresh and m.values["challenge"] not in self.challenges:
                self._confirm_session = True      # the board's boot HELLO, or an old one: ask
                return "unchecked"
            self.signer.session, self.rx_counter = session, sig.counter
            self.sessions_seen.add(session)
            self.board_signs = bool(m.values["capabilities"] & SIGNING)
            return "board"
        if self.board_signs is False:
            return "board"                    # a board without a key: nothing to check
        if self.signer.session is None:
            return "unchecked"
        if sig is None or sig.link_id != codec.OWN_LINK_ID \
                or (self.rx_counter is not None and sig.counter <= self.rx_counter) \
                or not codec.verify(m, frame, self.signer.key, self.signer.session):
            return "forged"
        self.rx_counter = sig.counter
        return "board"

    def _closed_because(self, exc: Exception) -> str:
        """Why the link went away: what the board said last (a virtual board refusing a
        second client says "busy: ..." before it closes), else the port's own error."""
        if self.last_log is not None:
            return f"the board closed the link; it said: {self.last_log}"
        return f"the link went away: {exc}"

    def drain(self) -> list[codec.Message]:
        """Decode every byte the port holds now, without waiting; returns every queued
        message, oldest first, and empties the queue."""
        wait = self.port.timeout
        self.port.timeout = 0
        try:
            while self.port.in_waiting:
                self._pump()
        finally:
            self.port.timeout = wait
        out = list(self.inbox)
        self.inbox.clear()
        return out

    def latest(self, name: str, timeout: float = 0.0) -> codec.Message | None:
        """The newest queued ``name`` stream message, dropping older ones (latest wins)."""
        self.recv(timeout, match=lambda m: False)
        found = [m for m in self.inbox if m.name == name]
        for m in found:
            self.inbox.remove(m)
        return found[-1] if found else None

    def recv(self, timeout: float = 0.1, match=None) -> codec.Message | None:
        """The next message (matching ``match``), or None after ``timeout`` seconds.
        Messages that do not match stay queued for later calls."""
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            for i, m in enumerate(self.inbox):
                if match is None or match(m):
                    del self.inbox[i]
                    return m
            if time.monotonic() >= deadline:
                return None
            self._pump()
