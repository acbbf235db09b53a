"""Authenticated commands (firmware/proto/wmr_auth.h): the C BLAKE2s against RFC 7693
and hashlib, the C and Python signers against each other, and what a board with a key
answers to a stranger: unsigned, wrong key, tampered, replayed, another session's,
past the counter's end; a stranger's heartbeats cannot hold off link loss; and the
whole loop signed, on the virtual board and on QEMU with its key sector."""

import os
import stat
import subprocess
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import WMRTRACK, virtual_board
from wmrtrack.sil import load
from wmrtrack.golden.controller import Fault, Mode
from wmrtrack.boards.host_app import HostApp
from wmrtrack.boards.pil import BoardController, pil
from wmrtrack.proto.link import Link, LinkError
from wmrtrack.proto import codec
from wmrtrack.boards.cframes import default_config, values_from_c
from wmrtrack.proto.keys import KeyError_, key_image, load_key, write_key
from wmrtrack.proto.messages import ENUM_MEMBERS
from wmrtrack.scenario import load_scenario

lib, ffi = load().lib, load().ffi
KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
SESSION = 0x5EED0001                   # the host board's board_random32 after host_reset
NACK = ENUM_MEMBERS["nack_reason"]
AUTH = ENUM_MEMBERS["auth"]


def c_blake2s(data: bytes, key: bytes = b"", outlen: int = 32) -> bytes:
    out = ffi.new("uint8_t[]", outlen)
    assert lib.wmr_blake2s(out, outlen, key if key else ffi.NULL, len(key), data, len(data)) == 0
    return bytes(out)


def test_blake2s_matches_the_rfc_7693_vector():
    """RFC 7693 Appendix B: BLAKE2s-256("abc")."""
    assert c_blake2s(b"abc").hex() == "508c5e8c327c14e2e1a72ba34eeb452f37458b209ed63a294d999b4c86675982"


def test_blake2s_keyed_matches_the_blake2_reference_vector():
    """The BLAKE2 team's keyed known answer (blake2s-kat.txt): key 00..1f, message 00..fe,
    the first and the last entry (empty message; 255 bytes, several blocks)."""
    assert c_blake2s(b"", KEY).hex() == "48a8997da407876b3d79c0d92325ad3b89cbb754d86ab71aee047ad345fd2c49"
    assert c_blake2s(bytes(range(255)), KEY).hex() == \
        "3fb735061abc519dfe979e54c1ee5bfad0a9d858b3315bad34bde999efd724dd"


@settings(max_examples=200)
@given(data=st.binary(max_size=300), key=st.binary(max_size=32), outlen=st.integers(1, 32))
def test_blake2s_equals_hashlib_on_any_message_key_and_length(data, key, outlen):
    import hashlib
    assert c_blake2s(data, key, outlen) == hashlib.blake2s(data, key=key, digest_size=outlen).digest()


@settings(max_examples=100)
@given(data=st.binary(min_size=1, max_size=300), key=st.binary(min_size=1, max_size=32), outlen=st.integers(1, 32))
def test_a_key_block_compressed_ahead_gives_the_same_digest(data, key, outlen):
    """wmr_blake2s_flush right after a keyed init (what wmr_auth keeps, so that no tag
    compresses the key block again), then the message: hashlib's digest, for any message
    of a byte or more (a tag's is 17 at least)."""
    import hashlib
    s = ffi.new("wmr_blake2s_t *")
    assert lib.wmr_blake2s_init(s, outlen, key, len(key)) == 0
    lib.wmr_blake2s_flush(s)
    lib.wmr_blake2s_update(s, data, len(data))
    out = ffi.new("uint8_t[]", outlen)
    lib.wmr_blake2s_final(s, out)
    assert bytes(out) == hashlib.blake2s(data, key=key, digest_size=outlen).digest()


def test_bad_sizes_are_refused():
    out = ffi.new("uint8_t[]", 64)
    assert lib.wmr_blake2s(out, 0, ffi.NULL, 0, b"", 0) == -1
    assert lib.wmr_blake2s(out, 33, ffi.NULL, 0, b"", 0) == -1
    assert lib.wmr_blake2s(out, 8, bytes(33), 33, b"", 0) == -1


@settings(max_examples=100)
@given(name=st.sampled_from(["SET_MODE", "SET_PARAMS", "SENSOR_FRAME", "HEARTBEAT"]), seq=st.integers(0, 0xFFFF),
       link_id=st.integers(0, 254), counter=st.integers(0, codec.COUNTER_MAX), session=st.integers(0, 2**32 - 1))
def test_the_c_and_python_signers_write_the_same_frame(name, seq, link_id, counter, session):
    values = codec.values(name, mode=1) if name == "SET_MODE" else codec.values(name)
    want = codec.encode(name, values, seq, codec.Signer(KEY, link_id, session), counter)
    raw = codec.decode(want[:-1])
    auth = ffi.new("wmr_auth_t *")
    lib.wmr_auth_init(auth, KEY, session)
    f = ffi.new("wmr_link_frame_t *")
    f.msg_id, f.seq, f.link_id, f.counter = raw.id, seq, link_id, counter
    payload = codec.pack(name, values)
    f.len = len(payload)
    ffi.memmove(f.payload, payload, len(payload))
    lib.wmr_auth_sign(auth, f)
    out = ffi.new("uint8_t[]", int(lib.WMR_LINK_MAX_ENCODED))
    n = lib.wmr_link_encode_frame(f, out, lib.WMR_LINK_MAX_ENCODED)
    assert bytes(ffi.buffer(out, n)) == want
    assert codec.verify(raw, want[:-1], KEY, session) and not codec.verify(raw, want[:-1], OTHER, session)


# ---- a board with a key --------------------------------------------------------------------

def keyed_board(**app):
    b = HostApp(KEY, **{"telemetry_every": 0, "heartbeat_every": 0, **app}).boot()
    hello = [m for m in b.output() if m.name == "HELLO"][0]
    assert hello.values["capabilities"] & ENUM_MEMBERS["capability"]["signing"]
    assert hello.values["session"] == SESSION
    return b, codec.Signer(KEY, session=SESSION)


def answer(b):
    (m,) = [m for m in b.output() if m.name in ("ACK", "NACK")]
    return m


def refused(b, detail):
    m = answer(b)
    assert m.name == "NACK" and m.values["reason"] == NACK["unauthenticated"] and m.values["detail"] == AUTH[detail]


def test_a_valid_tag_is_obeyed():
    b, signer = keyed_board()
    b.send("SET_MODE", 1, signer, mode=1)
    b.poll()
    assert answer(b).name == "ACK" and b.app.ctx.mode == Mode.RUN


def test_a_board_whose_session_may_repeat_refuses_signed_mode_and_still_says_hello():
    """No RNG and no launcher nonce (board_random32 answers 0): with a key, every command
    that moves the robot is refused "no fresh session", signed or not, and HELLO is
    still answered so that the host can tell why."""
    b = HostApp(KEY, telemetry_every=0, heartbeat_every=0)
    b.lib.host_set_random_stale(SESSION)
    b.boot()
    signer = codec.Signer(KEY, session=SESSION)
    b.send("SET_MODE", 1, signer, mode=1)
    b.poll()
    refused(b, "no_session")
    assert b.app.ctx.mode == Mode.IDLE
    b.send("HELLO", 2, **codec.values("HELLO"))
    b.poll()
    assert [m.name for m in b.output()] == ["HELLO"]


def test_an_unsigned_command_is_refused_by_name_once_a_key_is_set():
    b, _ = keyed_board()
    b.send("SET_MODE", 1, mode=1)
    b.poll()
    refused(b, "unsigned")
    assert b.app.ctx.mode == Mode.IDLE and b.app.auth_refused == 1


def test_a_wrong_key_is_refused():
    b, _ = keyed_board()
    b.send("SET_MODE", 1, codec.Signer(OTHER, session=SESSION), mode=1)
    b.poll()
    refused(b, "bad_tag")
    assert b.app.ctx.mode == Mode.IDLE


def test_a_tampered_payload_is_refused_even_with_its_crc_recomputed():
    """An attacker can recompute the CRC (its seeds are public), not the tag."""
    from cobs import cobs
    b, signer = keyed_board()
    cfg = default_config()
    good = codec.encode("SET_PARAMS", values_from_c("SET_PARAMS", cfg), 3, signer)
    raw = bytearray(cobs.decode(good[:-1]))
    raw[6 + 16] ^= 0x40                           # a byte of tau_max
    body = bytes(raw[:-4])
    forged = cobs.encode(body + codec.crc32c.crc32c(body, value=codec.MESSAGES["SET_PARAMS"].seed).to_bytes(4, "little"))
    codec.decode(forged)                          # a frame the decoder takes: only the tag can tell
    lib.host_link_push(forged + b"\x00", len(forged) + 1)
    b.poll()
    b.poll()                   # a poll takes at most 256 bytes; a signed SET_PARAMS is more
    refused(b, "bad_tag")


def test_a_replayed_frame_is_refused():
    b, signer = keyed_board()
    frame = b.send("SET_MODE", 1, signer, mode=1)
    b.poll()
    assert answer(b).name == "ACK"
    b.send("SET_MODE", 2, signer, mode=0)
    b.poll()
    assert answer(b).name == "ACK" and b.app.ctx.mode == Mode.IDLE
    lib.host_link_push(frame, len(frame))          # the recorded start, again
    b.poll()
    refused(b, "replay")
    assert b.app.ctx.mode == Mode.IDLE


def test_a_frame_of_another_session_is_refused():
    """Recorded before a reset (another session) and replayed after it: its counter would
    be fresh, its tag is not (the session is in it)."""
    b, _ = keyed_board()
    b.send("SET_MODE", 1, codec.Signer(KEY, session=SESSION + 1), mode=1)
    b.poll()
    refused(b, "bad_tag")


def test_the_counter_ends_at_2_48_minus_1():
    b, signer = keyed_board()
    b.send("SET_MODE", 1, signer, counter=codec.COUNTER_MAX, mode=2)
    b.poll()
    assert answer(b).name == "ACK"
    b.send("SET_MODE", 2, signer, counter=0, mode=2)          # what a wrapped counter would send
    b.poll()
    refused(b, "replay")
    with pytest.raises(ValueError, match="exhausted"):
        codec.Signer(KEY, session=SESSION, counter=codec.COUNTER_MAX).next_counter()


def test_one_frame_far_ahead_cannot_lock_the_owner_out():
    """Issue 30 section 4: one validly signed frame with the counter 10^12 ahead (a host
    clock 116 days fast), or at 2^48 - 1, used to leave every later command "not fresh"
    until a power cycle. The step a stream's counter may take is bounded by the board's
    own time since its last frame (plus 60 s): the frame far ahead is refused by name and
    the last accepted counter kept, so the owner goes on."""
    b, signer = keyed_board()
    now = signer.next_counter()
    b.send("SET_MODE", 1, signer, counter=now, mode=0)
    b.poll()
    assert answer(b).name == "ACK"
    for ahead in (now + 10**12, codec.COUNTER_MAX):
        b.send("SET_MODE", 2, signer, counter=ahead, mode=0)
        b.poll()
        refused(b, "ahead")
    b.send("SET_MODE", 3, signer, counter=now + 1000, mode=0)       # 10 ms later, by the host's clock
    b.poll()
    assert answer(b).name == "ACK"
    # the board's own time lets a stream step as far as it has run: 2 hours later, 2 hours on
    b.tick(720_000 // 10, micros=100_000)                             # 2 h of the board's clock
    b.send("SET_MODE", 4, signer, counter=now + 1000 + 720_000_000, mode=0)
    b.poll()
    assert answer(b).name == "ACK"


# ---- the board's own frames, signed (issue 30 §6) -------------------------------------------

def board_frames(b) -> list[bytes]:
    """The raw frames (COBS-decoded, CRC last) the host board sent since the last call."""
    from cobs import cobs
    buf = ffi.new("uint8_t[]", 65536)
    n = lib.host_link_pop(buf, 65536)
    return [cobs.decode(f) for f in bytes(ffi.buffer(buf, n)).split(b"\x00") if f]


def test_a_keyed_board_signs_everything_it_sends_and_a_keyless_one_nothing():
    """Every frame of a keyed board (HELLO, ACK, NACK, HEARTBEAT, TELEMETRY, STEP_RESULT)
    carries link id 255, a counter rising by one from 1 in its session, and a tag that
    hashlib's BLAKE2s gives for the bytes docs/firmware.md names; HELLO says so
    (capability signed_frames). A board without a key sends no signature and says nothing."""
    import hashlib
    b = HostApp(KEY, telemetry_every=1, heartbeat_every=1).boot()
    signer = codec.Signer(KEY, session=SESSION)
    b.send("SET_MODE", 1, signer, mode=0)                   # an ACK
    b.send("SET_MODE", 2, mode=1)                           # a NACK: unsigned
    b.poll()
    b.tick(3)
    raws = board_frames(b)
    names = [BY_ID_NAME[r[1] & 0x7F] for r in raws]
    assert {"HELLO", "ACK", "NACK", "HEARTBEAT", "TELEMETRY"} <= set(names), names
    for i, raw in enumerate(raws, start=1):
        assert raw[1] & 0x80, names[i - 1]
        length = int.from_bytes(raw[4:6], "little")
        header, payload, sig = raw[:6], raw[6:6 + length], raw[6 + length:6 + length + 15]
        assert sig[0] == 255 and int.from_bytes(sig[1:7], "little") == i, (names[i - 1], sig[:7].hex())
        want = hashlib.blake2s(SESSION.to_bytes(4, "little") + header + payload + sig[:7], key=KEY, digest_size=8)
        assert sig[7:] == want.digest(), names[i - 1]
    hello = codec.decode(codec.cobs.encode(raws[0]))
    assert hello.values["capabilities"] & ENUM_MEMBERS["capability"]["signed_frames"]
    plain = HostApp(telemetry_every=1, heartbeat_every=1).boot()
    plain.tick(2)
    raws = board_frames(plain)
    assert raws and not any(r[1] & 0x80 for r in raws)
    assert not codec.decode(codec.cobs.encode(raws[0])).values["capabilities"] & \
        ENUM_MEMBERS["capability"]["signed_frames"]


BY_ID_NAME = {m.id: name for name, m in codec.MESSAGES.items()}


def test_the_boards_own_frame_sent_back_to_it_is_refused():
    """Link id 255 is the board's: its HEARTBEAT reflected back by a stranger (which
    would otherwise keep the link alive, as a signed HEARTBEAT from the owner does) is
    refused and counted, and a command signed with the key on link 255 is NACKed
    board_link."""
    b = HostApp(KEY, telemetry_every=0, heartbeat_every=1).boot()
    b.tick(2)
    beat = [r for r in board_frames(b) if r[1] & 0x7F == codec.MESSAGES["HEARTBEAT"].id][-1]
    before = b.app.auth_refused
    wire = codec.cobs.encode(beat) + b"\x00"
    lib.host_link_push(wire, len(wire))
    b.poll()
    assert b.app.auth_refused == before + 1
    signer = codec.Signer(KEY, session=SESSION)
    signer.link_id = codec.OWN_LINK_ID                      # past the host signer's own check
    b.send("SET_MODE", 7, signer, mode=0)
    b.poll()
    (m,) = [m for m in b.output() if m.name in ("ACK", "NACK")]
    assert m.name == "NACK" and m.values["detail"] == AUTH["board_link"]
    with pytest.raises(ValueError, match="board's own"):
        codec.Signer(KEY, codec.OWN_LINK_ID)


class BoardPort:
    """pyserial's interface on the host board, for a Link: every read that finds nothing
    waiting runs one period; ``inject`` puts bytes in front of the host, as a stranger on
    a shared radio would. What the host wrote and what the board sent are kept."""

    def __init__(self, board):
        self.board, self.rx, self.timeout = board, bytearray(), 0.01
        self.sent: list[bytes] = []
        self.from_board = b""

    @property
    def in_waiting(self) -> int:
        return len(self.rx)

    def inject(self, data: bytes):
        self.rx += data

    def read(self, size: int = 1) -> bytes:
        if not self.rx:
            self.board.tick(1)
            buf = ffi.new("uint8_t[]", 65536)
            n = lib.host_link_pop(buf, 65536)
            self.from_board += bytes(ffi.buffer(buf, n))
            self.rx += bytes(ffi.buffer(buf, n))
        out, self.rx = bytes(self.rx[:size]), self.rx[size:]
        return out

    def write(self, data: bytes) -> int:
        self.sent.append(data)
        assert lib.host_link_push(data, len(data)) == len(data)
        self.board.poll()
        return len(data)

    def close(self):
        pass


def test_the_link_takes_only_the_boards_own_frames():
    """A forged "PWM 0" on a shared radio: a HEARTBEAT unsigned, one signed with another
    key, one signed for another session, one of the board's own replayed, the host's own
    signed frame sent back to it, an unsigned HELLO saying the board has no key (which
    would have the link believe anything unsigned): each is dropped and counted
    (stats.forged). The HELLO
    of an earlier boot, replayed (signed right, for a session this link never had): not
    taken without this link's fresh challenge in it, counted unchecked, and the link
    asks the board again. None reaches the inbox, the session stays, and the owner's
    commands are still answered."""
    old = HostApp(KEY, telemetry_every=0, heartbeat_every=1)
    lib.host_set_random(0x0BAD5E55)              # an earlier boot, in another session
    old.boot()
    old_hello = codec.cobs.encode(board_frames(old)[0]) + b"\x00"
    b = HostApp(KEY, telemetry_every=0, heartbeat_every=1).boot()
    port = BoardPort(b)
    link = Link("board", port=port, timeout=0.01, ack_timeout=0.5, key=KEY)
    assert link.hello(boot_wait=0.1).values["session"] == SESSION
    link.command("SET_MODE", mode=0)
    assert link.latest("HEARTBEAT", 0.05) is not None and link.stats.forged == 0
    board_beat = [f for f in port.from_board.split(b"\x00")
                  if f and codec.decode(f).name == "HEARTBEAT"][-1] + b"\x00"
    mark = dict(codec.values("HEARTBEAT"), uptime_ms=0xDEADBEEF)     # PWM 0, and a mark to find it by
    forgeries = [codec.encode("HEARTBEAT", mark, 9),                               # unsigned
                 codec.encode("HEARTBEAT", mark, 9, codec.Signer(OTHER, 254, SESSION), 1 << 40),  # another key
                 codec.encode("HEARTBEAT", mark, 9, codec.Signer(KEY, 0, SESSION + 1), 1 << 40),  # another session
                 board_beat,                                                         # the board's own, again
                 port.sent[-1],                                                      # the host's own, reflected
                 codec.encode("HELLO", dict(codec.values("HELLO"), session=SESSION), 9),    # "no key here"
                 old_hello]                                                          # an earlier boot's HELLO
    unchecked = link.stats.unchecked
    for forged in forgeries:
        port.inject(forged)
    link.recv(0.05, match=lambda m: False)
    assert link.stats.forged == len(forgeries) - 1 and link.stats.unchecked == unchecked + 1, link.stats.line()
    assert not [m for m in link.drain() if m.values.get("uptime_ms") == 0xDEADBEEF
                or (m.name == "HELLO" and m.values["session"] != SESSION)]
    assert link.signer.session == SESSION and link.board_signs
    link.command("SET_MODE", mode=0)             # the owner goes on
    assert link.latest("HEARTBEAT", 0.05) is not None


def test_the_cli_names_a_counter_lockout_and_another_link_id_recovers_from_it(tmp_path):
    """On a keyed `board --pty` (one line, the board keeps its state between clients): a
    host whose clock was 116 days fast started link 0 there; the owner's `stop` is then
    refused naming the cause and the remedy, and `stop --link-id 1` goes through."""
    key_file = tmp_path / "k"
    write_key(key_file, KEY)
    board = subprocess.Popen([str(WMRTRACK), "board", "--pty", "--key", str(key_file)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        port = board.stdout.readline().strip()
        fast = Link(port, timeout=0.01, ack_timeout=1.0, key=KEY)
        assert fast.hello(attempts=3, wait=0.5) is not None
        fast.signer.counter = fast.signer.next_counter() + 10**12      # the fast clock's next counter
        assert fast.command("SET_MODE", mode=0).name == "ACK"
        fast.close()
        stop = subprocess.run([str(WMRTRACK), "stop", "--port", port, "--key", str(key_file)], capture_output=True,
                              text=True, timeout=60)
        assert stop.returncode == 1, stop.stdout + stop.stderr
        assert "counter not fresh" in stop.stderr and "use another --link-id" in stop.stderr, stop.stderr
        again = subprocess.run([str(WMRTRACK), "stop", "--port", port, "--key", str(key_file), "--link-id", "1"],
                               capture_output=True, text=True, timeout=60)
        assert again.returncode == 0, again.stdout + again.stderr
    finally:
        board.terminate()
        board.wait(10)


def test_each_link_id_is_a_stream_of_its_own_and_there_are_four():
    """A counter per link id (MAVLink keeps one per link): a stream that started far
    ahead is left by using another link id; a fifth link id is refused by name."""
    b, _ = keyed_board()
    ahead = codec.Signer(KEY, link_id=0, session=SESSION).next_counter() + 10**12
    b.send("SET_MODE", 1, codec.Signer(KEY, link_id=0, session=SESSION), counter=ahead, mode=0)   # link 0 starts 116 days ahead
    b.poll()
    assert answer(b).name == "ACK"
    on_link_0 = codec.Signer(KEY, link_id=0, session=SESSION)
    b.send("SET_MODE", 2, on_link_0, mode=0)
    b.poll()
    refused(b, "replay")                                          # below link 0's counter
    for link_id in (1, 2, 3):
        b.send("SET_MODE", 2 + link_id, codec.Signer(KEY, link_id=link_id, session=SESSION), mode=0)
        b.poll()
        assert answer(b).name == "ACK", link_id
    b.send("SET_MODE", 9, codec.Signer(KEY, link_id=4, session=SESSION), mode=0)
    b.poll()
    refused(b, "streams_full")


def test_a_keyed_board_answers_hello_to_anyone_and_its_configuration_only_to_the_owner():
    """Issue 30 section 6, decided: on a keyed board HELLO is open (its session is what a
    host signs with) and so is HEARTBEAT (answered by nothing, and no liveness unless
    signed); the configuration (GET_PARAMS) and the results (GET_STEP_RESULT) are the
    owner's: unsigned, NACK "not authenticated (unsigned)"; signed, answered."""
    b, signer = keyed_board()
    b.send("HELLO", 5, **codec.values("HELLO"))
    b.poll()
    assert [m.name for m in b.output()] == ["HELLO"]
    for seq, name in ((6, "GET_PARAMS"), (7, "GET_STEP_RESULT")):
        b.send(name, seq, **codec.values(name))
        b.poll()
        refused(b, "unsigned")
    b.send("GET_PARAMS", 8, signer)
    b.poll()
    names = [m.name for m in b.output()]
    assert "PARAMS" in names and "ACK" in names, names


def test_a_strangers_heartbeats_do_not_hold_off_link_loss():
    """Unsigned HEARTBEATs are answered by nothing and are no liveness: a RUN board whose
    host went silent faults link_lost after the timeout, whoever else is talking."""
    b, signer = keyed_board(frames_drive=1, step_results=1)
    b.send("SET_PARAMS", 1, signer, **values_from_c("SET_PARAMS", default_config()))
    b.send("SET_MODE", 2, signer, mode=1)
    b.poll()
    v = codec.values("SENSOR_FRAME", measured_x=np.float32(2.41), measured_y=np.float32(1.76))
    b.send("SENSOR_FRAME", 3, signer, **v)
    b.poll()
    assert b.app.ctx.mode == Mode.RUN
    for i in range(60):
        b.send("HEARTBEAT", 100 + i, **codec.values("HEARTBEAT", mode=1))
        b.send("SENSOR_FRAME", 200 + i, **{**v, "k": i})          # unsigned frames: not stepped
        b.tick()
    assert b.app.ctx.mode == Mode.FAULT and b.app.ctx.fault == Fault.LINK_LOST
    assert b.pwm() == (0, 0, 0, 0)
    assert b.app.auth_refused == 60                                # the frames; heartbeats pass unsigned


def test_heartbeat_reports_the_refused_frames():
    b, _ = keyed_board(heartbeat_every=5)
    for i in range(3):
        b.send("SET_MODE", i, codec.Signer(OTHER, session=SESSION), mode=1)
    b.tick(5)
    (hb,) = [m for m in b.output() if m.name == "HEARTBEAT"]
    assert hb.values["auth_refused"] == 3


def test_without_a_key_signing_is_off():
    b = HostApp(telemetry_every=0, heartbeat_every=0).boot()
    hello = [m for m in b.output() if m.name == "HELLO"][0]
    assert not hello.values["capabilities"] & ENUM_MEMBERS["capability"]["signing"]
    b.send("SET_MODE", 1, mode=1)
    b.poll()
    assert answer(b).name == "ACK"


# ---- keys ------------------------------------------------------------------------------------

def test_keygen_writes_a_private_key_and_its_sector_image(tmp_path):
    """Under the usual umask 022 both files are 0600 (the sector image holds the same 32
    bytes: issue 30 found it 0644), and neither is ever overwritten: a second keygen naming
    either existing file writes nothing at all."""
    out = tmp_path / "robot.key"
    image = tmp_path / "robot.bin"
    keygen = lambda *args: subprocess.run([str(WMRTRACK), "keygen", *args], capture_output=True, text=True,  # noqa: E731
                                          preexec_fn=lambda: os.umask(0o022))
    p = keygen("--out", str(out), "--image", str(image))
    assert p.returncode == 0, p.stderr
    assert stat.S_IMODE(out.stat().st_mode) == 0o600
    assert stat.S_IMODE(image.stat().st_mode) == 0o600
    key = load_key(out)
    assert image.read_bytes() == key_image(key) and len(image.read_bytes()) == 40
    again = keygen("--out", str(out))
    assert again.returncode == 2 and "never overwritten" in again.stderr
    other = tmp_path / "other.key"
    again = keygen("--out", str(other), "--image", str(image))
    assert again.returncode == 2 and f"{image} exists" in again.stderr
    assert not other.exists(), "a key was written without the image that goes with it"
    assert load_key(out) == key and image.read_bytes() == key_image(key)


@pytest.mark.parametrize("text, mode, why", [
    ("00" * 32, 0o644, "readable by others"), ("zz" * 32, 0o600, "not hex"), ("00" * 16, 0o600, "16 bytes")])
def test_a_bad_key_file_is_refused_naming_why(tmp_path, text, mode, why):
    p = tmp_path / "k"
    p.write_text(text)
    os.chmod(p, mode)
    with pytest.raises(KeyError_, match=why):
        load_key(p)


def test_pil_with_a_key_needs_the_same_key(tmp_path):
    """The whole loop signed, against the virtual board with the key provisioned; and with
    another key the host refuses the board, naming why: its HELLO is not signed with
    that key (the board signs its frames), so nothing it says is believed and no command
    goes out."""
    key_file, other_file = tmp_path / "k", tmp_path / "other"
    write_key(key_file, KEY)
    write_key(other_file, OTHER)
    with virtual_board(key_file) as (port, srv):
        r = pil(load_scenario("paper"), steps=200, url=f"socket://127.0.0.1:{port}", key=KEY)
        assert r.ok, "\n".join(r.lines())
        bad = subprocess.run([str(WMRTRACK), "pil", "--scenario", "paper", "--duration", "1", "--port",
                              f"socket://127.0.0.1:{port}", "--key", str(other_file)], capture_output=True, text=True,
                             timeout=60)
        assert bad.returncode != 0 and "HELLO is not signed with this key" in bad.stdout + bad.stderr, bad.stderr


def test_a_key_against_a_board_without_one_refuses_to_talk_in_clear(tmp_path):
    """Issue 30: `--key` against a board that has no key provisioned used to send the
    commands anyway, signed but checked by nobody. Now nothing but the HELLO request goes
    out: `stop --key` is refused naming why, and `hello --key` says so beside the HELLO."""
    key_file = tmp_path / "k"
    write_key(key_file, KEY)
    with virtual_board() as (port, srv):
        url = f"socket://127.0.0.1:{port}"
        stop = subprocess.run([str(WMRTRACK), "stop", "--port", url, "--key", str(key_file)], capture_output=True,
                              text=True, timeout=60)
        assert stop.returncode == 1 and "the board has no signing key" in stop.stderr, stop.stdout + stop.stderr
        hello = subprocess.run([str(WMRTRACK), "hello", "--port", url, "--key", str(key_file)], capture_output=True,
                               text=True, timeout=60)
        assert hello.returncode == 0, hello.stderr
        assert "the board has no signing key" in hello.stderr
        plain = subprocess.run([str(WMRTRACK), "stop", "--port", url], capture_output=True, text=True, timeout=60)
        assert plain.returncode == 0, plain.stdout + plain.stderr      # in clear, without --key, as before


def _owner_session(link) -> bytes:
    """The owner's session as a stranger on the line records it: every byte sent (the
    streams, the configuration, a start, ten frames, a stop), signed with KEY."""
    sent = []
    write = link.port.write
    link.port.write = lambda data: (sent.append(bytes(data)), write(data))[1]
    b = BoardController(link, timeout=5.0)
    b.hello()
    b.streams()
    b.configure(load_scenario("paper"))
    assert b.start()[0]
    for k in range(10):
        b.step(k, {"x": np.float32(2.41), "y": np.float32(1.76), "theta": np.float32(0), "v": np.float32(0),
                   "omega": np.float32(0)})
    link.command("SET_MODE", mode=0)
    link.port.write = write
    return b"".join(sent)


def _replay_accepts(link, recorded: bytes) -> list[str]:
    """The recording written to a freshly booted board by a client without the key:
    what it accepted (ACKs, and a HEARTBEAT not IDLE or with PWM on)."""
    link.inbox.clear()
    link.port.write(recorded)
    accepted, deadline = [], time.monotonic() + 1.5      # (a keyed virtual board drops a stranger 3 s after boot)
    beat = None
    while time.monotonic() < deadline:
        m = link.recv(0.1)
        if m is None:
            continue
        if m.name == "ACK":
            accepted.append(f"ACK of message {m.values['msg_id']}")
        if m.name in ("STEP_RESULT", "STEP_DIGEST"):
            accepted.append(f"a step ({m.name})")
        if m.name == "HEARTBEAT":
            beat = m.values
    assert beat is not None, "no HEARTBEAT after the replay"
    if beat["mode"] != 0 or beat["pwm_L"] or beat["pwm_R"]:
        accepted.append(f"mode {beat['mode']}, PWM {beat['pwm_L']}/{beat['pwm_R']}")
    assert beat["auth_refused"] > 0, beat
    return accepted


@pytest.mark.slow
def test_a_session_recorded_on_qemu_never_replays_after_a_reboot(qemu_image):
    """Issue 30 section 1: three fresh boots of QEMU with a key all had session
    0xb596d4f9 (no RNG: the fallback is deterministic under -icount), and the owner's
    recorded session, replayed byte for byte after a reboot by a client without the key,
    ran the motors. With the launcher's nonce every boot has its own session, and the
    replay is refused whole on each of the next two boots; without one, the image
    refuses signed mode (below)."""
    from wmrtrack.boards.pil import Qemu
    sessions, recorded = [], None
    for boot in range(3):
        q = Qemu(qemu_image, key=KEY)
        try:
            if recorded is None:
                link = q.connect(key=KEY)
                recorded = _owner_session(link)
                sessions.append(link.signer.session)
            else:
                link = q.connect()
                h = link.hello(attempts=3, wait=1.0, boot_wait=1.0)
                sessions.append(h.values["session"])
                assert _replay_accepts(link, recorded) == [], f"boot {boot + 1} accepted the replay"
            link.close()
        finally:
            q.stop()
    assert len(set(sessions)) == 3, [hex(s) for s in sessions]


@pytest.mark.slow
def test_qemu_without_a_launch_nonce_repeats_its_session_and_refuses_signed_mode(qemu_image):
    """What the launcher's nonce prevents, pinned: without it two fresh boots have the
    same session (measured: 0xb596d4f9 before this change), and the image, which knows
    its session may repeat (no RNG word), refuses every signed command by name while
    still answering HELLO."""
    from wmrtrack.boards.pil import Qemu
    sessions = []
    for _ in range(2):
        q = Qemu(qemu_image, key=KEY, launch_nonce=False)
        try:
            link = q.connect(key=KEY)
            h = link.hello(attempts=3, wait=1.0, boot_wait=1.0)
            sessions.append(h.values["session"])
            assert h.values["missing"] & ENUM_MEMBERS["peripheral"]["rng"]
            with pytest.raises(LinkError, match="no fresh session"):
                link.command("SET_MODE", mode=0)
            link.close()
        finally:
            q.stop()
    assert sessions[0] == sessions[1], [hex(s) for s in sessions]


def test_the_virtual_board_and_the_hil_never_boot_twice_into_one_session(tmp_path, firmware_image):
    """The virtual board (a fresh boot per client, its session from the OS) and the HIL
    machine (its RNG seeded from the OS at power-on): an owner's recorded session is
    refused whole on the next boot of each."""
    from wmrtrack.hil.port import HilPort
    from wmrtrack.hil.session import Robot, machine_for
    key_file = tmp_path / "k"
    write_key(key_file, KEY)
    with virtual_board(key_file) as (port, srv):
        owner = Link(f"socket://127.0.0.1:{port}", timeout=0.01, ack_timeout=2.0, key=KEY)
        recorded = _owner_session(owner)
        first = owner.signer.session
        owner.close()
        while "left" not in srv.stdout.readline():          # the owner's session over: the next boots
            pass
        stranger = Link(f"socket://127.0.0.1:{port}", timeout=0.01, ack_timeout=2.0)
        assert stranger.hello(attempts=3, wait=0.5).values["session"] != first
        assert _replay_accepts(stranger, recorded) == []
        stranger.close()
    sc = load_scenario("field")
    machines = [machine_for(sc, firmware_image, KEY) for _ in range(2)]
    assert machines[0].boot_seed != machines[1].boot_seed
    sessions = []
    for m in machines:
        Robot(sc, m, sc.seed)
        link = Link("hil", port=HilPort(m), timeout=0.01, ack_timeout=0.5)
        sessions.append(link.hello(attempts=3, wait=0.5, boot_wait=0.5).values["session"])
    assert sessions[0] != sessions[1], [hex(s) for s in sessions]


@pytest.mark.slow
def test_qemu_reads_its_key_sector_and_checks_every_frame(qemu_image, capsys):
    """The image on QEMU with a key sector loaded where `make provision` writes it: the
    paper scenario signed is bit-exact; what a signed frame costs the firmware is its
    own instruction count (a period, from the poll that receives its SENSOR_FRAME to the
    STEP_DIGEST sent, signed on a board with a key against unsigned on one without): the
    tag check of the SENSOR_FRAME, the signing of the board's STEP_DIGEST, and the CRC
    and COBS of the two signatures' 30 bytes."""
    sc = load_scenario("paper")
    signed = pil(sc, steps=300, elf=qemu_image, key=KEY)
    assert signed.ok, "\n".join(signed.lines())
    plain = pil(sc, steps=300, elf=qemu_image)
    assert plain.ok
    cost = np.median([c for c in signed.cycles_total if c]) - np.median([c for c in plain.cycles_total if c])

    def compressions(name: str) -> int:
        """Keyed BLAKE2s-64 over session, header, payload, link id and counter: one
        compression per 64 bytes begun (the key block is compressed once, at boot)."""
        return -(-(4 + 6 + len(codec.pack(name, codec.values(name))) + 7) // 64)
    n = compressions("SENSOR_FRAME") + compressions("STEP_DIGEST")
    with capsys.disabled():
        print(f"\n  QEMU: a signed period costs {cost:.0f} instructions more than an unsigned one "
              f"(median of 300 periods each): the SENSOR_FRAME's tag checked and the STEP_DIGEST's signed, "
              f"{n} BLAKE2s compressions, {cost / n:.0f} instructions each with the CRC and COBS of 30 bytes")
    # 6 500 instructions a compression: the bound the check alone had (20 000 for three)
    assert n == 3 and 0 < cost < 6_500 * n
