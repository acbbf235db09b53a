"""The wire protocol: the C codec and the Python codec against each other, every error
status, channel impairments, random bytes, and the frame budget of the radio link."""

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wmrtrack.proto import codec
from wmrtrack.boards.cframes import CCodec
from wmrtrack.proto.messages import MAX_PAYLOAD, MESSAGES, PROTO_VERSION

C = CCodec()
ffi, lib = C.ffi, C.lib
STATUS = {lib.WMR_LINK_E_COBS: "cobs", lib.WMR_LINK_E_SHORT: "short", lib.WMR_LINK_E_LENGTH: "length",
          lib.WMR_LINK_E_UNKNOWN: "unknown", lib.WMR_LINK_E_CRC: "crc", lib.WMR_LINK_E_VERSION: "version",
          lib.WMR_LINK_E_OVERFLOW: "overflow"}
RANGES = {"u8": (0, 255), "u16": (0, 65535), "u32": (0, 2**32 - 1), "i8": (-128, 127),
          "i16": (-32768, 32767), "i32": (-2**31, 2**31 - 1)}


def field_values(m):
    """Any value of every field: integers over their whole range, floats as any bit
    pattern (NaNs with payloads, infinities, subnormals, -0), text of any length."""
    parts = {}
    for f in m.fields:
        if f.text_max is not None:
            parts[f.name] = st.binary(max_size=f.text_max)
        elif f.type == "f32":
            parts[f.name] = st.integers(0, 2**32 - 1).map(lambda b: np.array(b, np.uint32).view(np.float32)[()])
        elif f.scale is not None:
            parts[f.name] = st.integers(*RANGES[f.type]).map(lambda r, s=f.scale: r * s)
        else:
            parts[f.name] = st.integers(*RANGES[f.type])
    return st.fixed_dictionaries(parts)


def c_unpack_pack(name, payload):
    """The C side: unpack the payload into the generated struct, pack it again."""
    low = name.lower()
    m = ffi.new(f"wmr_msg_{low}_t *")
    assert getattr(lib, f"wmr_msg_{low}_unpack")(m, payload, len(payload)) == 0
    buf = ffi.new("uint8_t[]", MAX_PAYLOAD)
    n = getattr(lib, f"wmr_msg_{low}_pack")(m, buf)
    return m, bytes(ffi.buffer(buf, n))


def bits_equal(a, b) -> bool:
    if isinstance(a, np.floating) or isinstance(b, np.floating):
        return np.asarray(a, np.float32).view(np.uint32) == np.asarray(b, np.float32).view(np.uint32)
    if isinstance(a, float) or isinstance(b, float):
        return abs(a - b) < 1e-9
    return a == b


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(MESSAGES))
@settings(max_examples=600)
@given(data=st.data(), seq=st.integers(0, 65535))
def test_every_message_round_trips_through_both_codecs(name, data, seq):
    m = MESSAGES[name]
    values = data.draw(field_values(m))
    payload = codec.pack(name, values)
    # Python -> C -> Python: the C unpack/pack reproduces the payload byte for byte
    _, again = c_unpack_pack(name, payload)
    assert again == payload
    # the framed bytes of the two encoders are identical
    py_frame = codec.encode(name, values, seq)
    c_frame = C.frame(name, seq, None, **{}) if not m.fields else None
    if m.fields:
        cm, _ = c_unpack_pack(name, payload)
        buf = ffi.new("uint8_t[]", MAX_PAYLOAD)
        n = getattr(lib, f"wmr_msg_{name.lower()}_pack")(cm, buf)
        out = ffi.new("uint8_t[]", int(lib.WMR_LINK_MAX_ENCODED))
        size = lib.wmr_link_encode(m.id, seq, buf, n, out, lib.WMR_LINK_MAX_ENCODED)
        c_frame = bytes(ffi.buffer(out, size))
    assert c_frame == py_frame
    # both decoders recover the values, bit for bit
    got = codec.decode(py_frame[:-1])
    assert (got.name, got.seq) == (name, seq)
    for f in m.fields:
        want = values[f.name]
        if f.text_max is not None:
            assert got.values[f.name].encode("utf-8", errors="replace") == want.decode("utf-8", errors="replace").encode(
                "utf-8", errors="replace")
        else:
            assert bits_equal(got.values[f.name], want), f.name
    events = C.decode_all(py_frame)
    assert len(events) == 1 and events[0][0] == lib.WMR_LINK_FRAME
    assert events[0][1] == (m.id, seq, payload)


def raw_frame(msg_id, payload, seq=1, version=PROTO_VERSION, seed=None, length=None):
    import crc32c
    from cobs import cobs
    head = struct.pack("<BBHH", version, msg_id, seq, len(payload) if length is None else length)
    raw = head + payload
    s = seed if seed is not None else codec.BY_ID[msg_id].seed if msg_id in codec.BY_ID else 0
    return cobs.encode(raw + struct.pack("<I", crc32c.crc32c(raw, value=s))) + b"\x00"


@pytest.mark.parametrize("kind, frame", [
    ("cobs", b"\x05\x01\x02\x00"),                                       # code says 4 more bytes, 2 follow
    ("short", b"\x04\x01\x02\x03\x00"),
    ("length", raw_frame(2, b"\x01\x00\x00\x00\x01\x00", length=9)),     # length field lies
    ("length", raw_frame(2, b"\x01\x00\x00\x00\x01")),                   # HEARTBEAT is 10 bytes, not 5
    ("unknown", raw_frame(100, b"")),                                    # (bit 7 of the id: the signed flag)
    ("crc", raw_frame(2, b"\x01\x00\x00\x00\x01\x00", seed=0x12345678)),  # another schema's seed
    ("version", raw_frame(2, b"\x01\x00\x00\x00\x01\x00", version=PROTO_VERSION + 1)),
    ("overflow", b"\x01" * (codec.MAX_ENCODED + 10) + b"\x00"),
])
def test_each_failure_has_its_own_status_in_both_decoders(kind, frame):
    events = C.decode_all(frame)
    assert [STATUS[s] for s, _ in events] == [kind]
    with pytest.raises(codec.FrameError) as exc:
        codec.decode(frame[:-1])
    assert exc.value.kind == kind


def test_schema_drift_is_a_crc_error():
    """A firmware built from a schema where HEARTBEAT's fields differ (here: renamed) has
    another seed: its frames are refused as CRC errors."""
    import crc32c
    m = MESSAGES["HEARTBEAT"]
    other = crc32c.crc32c(b"HEARTBEAT:uptime:u32;mode:u8;fault:u8")
    assert other != m.seed
    frame = raw_frame(m.id, struct.pack("<IBB", 1, 1, 0), seed=other)
    assert [STATUS[s] for s, _ in C.decode_all(frame)] == ["crc"]


def test_decoder_resynchronises_after_garbage():
    """Garbage without a delimiter spoils the frame it runs into (one error), and the
    decoder is back in step at the next delimiter; empty frames (0x00 0x00) are ignored."""
    good = codec.encode("HEARTBEAT", codec.values("HEARTBEAT", uptime_ms=5, mode=1), 9)
    events = C.decode_all(b"\x13\x37garbage" + good + b"\x00\x00" + good + good)
    assert len(events) == 3 and events[0][0] < 0
    assert [s for s, _ in events[1:]] == [lib.WMR_LINK_FRAME, lib.WMR_LINK_FRAME]


def test_decode_call_handles_at_most_one_frame_and_the_bytes_given():
    good = codec.encode("SET_MODE", {"mode": 1}, 3)
    data = good * 3
    d = C.decoder()
    used = ffi.new("size_t *")
    assert lib.wmr_link_decode(d, data, len(data), used) == lib.WMR_LINK_FRAME and used[0] == len(good)
    assert lib.wmr_link_decode(d, data, 4, used) == lib.WMR_LINK_NONE and used[0] == 4


# ---- impairments ------------------------------------------------------------------------

def stream(n=3000):
    from wmrtrack.scenario import load_scenario
    from wmrtrack.boards.cframes import board_stream
    data = board_stream(load_scenario("paper"), steps=n // 2)
    frames, _ = codec.Splitter().feed(data)
    return data, [f + b"\x00" for f in frames]


@pytest.fixture(scope="module")
def clean():
    return stream()


def impair(data: bytes, rng, ber=0.0, drop=0.0, insert=0.0, bursts=0, burst_len=20):
    b = np.frombuffer(data, np.uint8).copy()
    if ber:
        flips = rng.random(b.size * 8) < ber
        idx = np.flatnonzero(flips)
        np.bitwise_xor.at(b, idx // 8, (1 << (idx % 8)).astype(np.uint8))
    events = int(np.count_nonzero(b != np.frombuffer(data, np.uint8)))
    for _ in range(bursts):
        at = int(rng.integers(0, b.size - burst_len))
        b[at:at + burst_len] = rng.integers(0, 256, burst_len)
        events += 1
    out = []
    keep = rng.random(b.size) >= drop
    ins = rng.random(b.size) < insert
    for i in range(b.size):
        if keep[i]:
            out.append(int(b[i]))
        if ins[i]:
            out.append(int(rng.integers(0, 256)))
    events += int((~keep).sum() + ins.sum())
    return bytes(out), events


@pytest.mark.parametrize("case", [
    dict(ber=1e-5), dict(ber=1e-4), dict(ber=1e-3), dict(ber=1e-2),
    dict(drop=1e-3), dict(insert=1e-3), dict(bursts=30), dict(ber=1e-3, drop=1e-3, insert=1e-3, bursts=10),
], ids=lambda c: ",".join(f"{k}={v}" for k, v in c.items()))
def test_impaired_channel_never_delivers_a_corrupted_frame(clean, case, capsys):
    data, frames = clean
    originals = {}
    for f in frames:
        m = codec.decode(f[:-1])
        originals[(m.id, m.seq)] = codec.pack(m.name, m.values)
    rng = np.random.default_rng(12345)
    bad, events = impair(data, rng, **case)
    delivered = [p for s, p in C.decode_all(bad) if s == lib.WMR_LINK_FRAME]
    corrupted = [p for p in delivered if originals.get((p[0], p[1])) != p[2]]
    py_ok = 0
    for f in codec.Splitter().feed(bad)[0]:
        try:
            m = codec.decode(f)
        except codec.FrameError:
            continue
        assert originals.get((m.id, m.seq)) == codec.pack(m.name, m.values)
        py_ok += 1
    assert not corrupted, f"{len(corrupted)} corrupted frames accepted"
    assert py_ok == len(delivered)
    lost = len(frames) - len(delivered)
    with capsys.disabled():
        print(f"\n  impairment {case}: {len(frames)} frames, {events} error events, delivered {len(delivered)}, "
              f"lost {lost} ({lost / max(events, 1):.2f} per event), corrupted accepted 0")
    if list(case) == ["ber"]:
        # a frame survives when none of its bits, nor the delimiter before it, flips:
        # expected deliveries sum((1 - ber)^(8 (len + 1))); the decoder loses no more than that,
        # within three standard deviations of the count (seeded: the same figure every run)
        p = [(1 - case["ber"]) ** (8 * (len(f) + 1)) for f in frames]
        expected, sd = sum(p), np.sqrt(sum(q * (1 - q) for q in p))
        assert len(delivered) >= expected - 3 * sd


def test_truncated_frames_are_refused(clean):
    _, frames = clean
    rng = np.random.default_rng(7)
    for f in frames[:300]:
        cut = f[: int(rng.integers(1, len(f) - 1))] + b"\x00"
        assert all(s != lib.WMR_LINK_FRAME for s, _ in C.decode_all(cut))


def test_ten_megabytes_of_random_bytes(capsys):
    rng = np.random.default_rng(99)
    data = rng.integers(0, 256, 10_000_000, dtype=np.uint8).tobytes()
    d = C.decoder()
    events = C.decode_all(data, d)
    kinds = {s for s, _ in events}
    assert kinds <= set(STATUS) | {lib.WMR_LINK_FRAME}
    assert d.n <= ffi.sizeof(d.buf)
    frames = sum(1 for s, _ in events if s == lib.WMR_LINK_FRAME)
    assert frames == 0          # a random frame passing COBS, length, id and CRC-32C: ~1e-10
    with capsys.disabled():
        counts = {STATUS.get(s, "frame"): sum(1 for e, _ in events if e == s) for s in kinds}
        print(f"\n  10 MB random: {len(events)} events {counts}")


# ---- budgets ------------------------------------------------------------------------------

def test_the_link_budget_fits_hil_at_100_hz_on_the_boards_baud_rate(capsys):
    """The budget from the schema: TELEMETRY at 50 Hz fits half of a 115200-baud radio;
    HIL at 100 Hz (a STEP_RESULT every period) does not fit 115200 (190 % signed: the reason the
    link is faster) and fits under half of the STM32F407's link rate, the one HELLO
    reports; docs/protocol.md's table is the one budget.table() writes."""
    import re
    from pathlib import Path

    from wmrtrack.proto import budget
    root = Path(__file__).resolve().parent.parent
    radio, hil, hil_digests, pil_measured = list(budget.USES)
    assert budget.load(radio, 115200) <= 0.5
    assert budget.load(hil, 115200) > 1.0
    assert budget.load(hil_digests, 115200) < 1.0          # with STEP_DIGESTs HIL fits 115200
    assert budget.load(pil_measured, 115200) < budget.load(hil_digests, 115200)
    board = (root / "firmware/boards/stm32f407/board_pins.h").read_text()
    baud = int(re.search(r"#define BOARD_LINK_BAUD\s+(\d+)u", board).group(1))
    assert budget.load(hil, baud) <= 0.5, (baud, budget.load(hil, baud))
    assert budget.frame_bytes("STEP_RESULT") == 198
    assert budget.table() in (root / "docs" / "protocol.md").read_text(), \
        "docs/protocol.md's link budget is stale: paste budget.table()"
    with capsys.disabled():
        print("\n  bytes per frame: " + ", ".join(f"{k} {budget.frame_bytes(k)}" for k in sorted(MESSAGES)))
        print("  " + budget.table().replace("\n", "\n  "))


def test_telemetry_fixed_point_scales_and_saturation():
    m = MESSAGES["TELEMETRY"]
    values = {f.name: 0 for f in m.fields}
    values.update(x=1.2345, theta=-3.14159, v=0.4004, dutyL=-1.0, tauR=40.0)
    got = codec.decode(codec.encode("TELEMETRY", values, 0)[:-1]).values
    half = 0.5 * (1 + 1e-6)      # within half a count of the scale (1.2345 is a tie: rounds away)
    assert got["x"] == pytest.approx(1.2345, abs=half * 0.001)
    assert got["theta"] == pytest.approx(-3.14159, abs=half * 0.0001)
    assert got["v"] == pytest.approx(0.4004, abs=half * 0.001)
    assert got["dutyL"] == pytest.approx(-1.0, abs=4e-5)
    assert got["tauR"] == pytest.approx(32.767)          # +-32.767 N m range: saturated
    # the C encoder rounds and saturates the same way (wmr_q16)
    assert lib.wmr_q16(1.2345, 1000.0) == 1235 and lib.wmr_q16(40.0, 1000.0) == 32767
    assert lib.wmr_q16(float("nan"), 1000.0) == 0 and lib.wmr_q16(-1e30, 1.0) == -32768


# The published COBS examples (Cheshire and Baker, "Consistent Overhead Byte Stuffing",
# IEEE/ACM Trans. Networking 7(2), 1999; the table of examples on the COBS Wikipedia
# page), the long ones built from ranges: each input with its canonical encoding.
_R = lambda a, b: bytes(range(a, b + 1))  # noqa: E731
COBS_EXAMPLES = [
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (_R(0x01, 0xFE), b"\xff" + _R(0x01, 0xFE)),                           # 254 bytes -> 255
    (_R(0x00, 0xFE), b"\x01\xff" + _R(0x01, 0xFE)),                       # 255 bytes
    (_R(0x01, 0xFF), b"\xff" + _R(0x01, 0xFE) + b"\x02\xff"),             # 255 bytes
    (_R(0x02, 0xFF) + b"\x00", b"\xff" + _R(0x02, 0xFF) + b"\x01\x01"),   # 255 bytes
    (_R(0x03, 0xFF) + b"\x00\x01", b"\xfe" + _R(0x03, 0xFF) + b"\x02\x01"),
]


def c_cobs_encode(data: bytes) -> bytes:
    out = ffi.new("uint8_t[]", len(data) + len(data) // 254 + 2)
    n = lib.wmr_cobs_encode(data, len(data), out)
    return bytes(ffi.buffer(out, n))


def c_cobs_decode(data: bytes) -> bytes:
    out = ffi.new("uint8_t[]", len(data) + 1)
    n = lib.wmr_cobs_decode(data, len(data), out, len(data) + 1)
    assert n != ffi.cast("size_t", -1)
    return bytes(ffi.buffer(out, n))


@pytest.mark.parametrize("data, encoded", COBS_EXAMPLES, ids=lambda v: f"{len(v)}B" if isinstance(v, bytes) else v)
def test_both_cobs_encoders_give_the_published_encodings_byte_for_byte(data, encoded):
    from cobs import cobs
    assert c_cobs_encode(data) == encoded
    assert cobs.encode(data) == encoded
    assert c_cobs_decode(encoded) == data and cobs.decode(encoded) == data


@given(st.binary(max_size=1200))
def test_c_and_python_cobs_agree_on_any_bytes(data):
    from cobs import cobs
    assert c_cobs_encode(data) == cobs.encode(data)
    assert c_cobs_decode(cobs.encode(data)) == data


@given(st.binary(max_size=600))
def test_c_cobs_decoder_refuses_exactly_what_the_python_one_refuses(data):
    """Any bytes, valid COBS or not: the C decoder (a block's bounds checked once, its
    bytes copied) fails where the reference `cobs` package raises, else agrees."""
    from cobs import cobs
    out = ffi.new("uint8_t[]", len(data) + 1)
    n = lib.wmr_cobs_decode(data, len(data), out, len(data) + 1)
    try:
        want = cobs.decode(data)
    except cobs.DecodeError:
        want = None
    assert (None if n == ffi.cast("size_t", -1) else bytes(ffi.buffer(out, n))) == want


def crc32c_bitwise(data: bytes, crc: int = 0) -> int:
    """CRC-32C from its definition, a bit at a time (reflected polynomial 0x82F63B78):
    the reference the C core's table-driven one (generated tables, slice-by-4) answers to."""
    crc ^= 0xFFFFFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def test_crc32c_check_value():
    """The catalogue's check value of CRC-32C (CRC-32/ISCSI): "123456789" -> 0xE3069283."""
    assert crc32c_bitwise(b"123456789") == 0xE3069283
    assert lib.wmr_crc32c(0, b"123456789", 9) == 0xE3069283


@given(st.binary(max_size=300), st.integers(0, 3), st.integers(0, 2**32 - 1))
def test_c_crc32c_equals_the_bitwise_definition(data, offset, seed):
    """Every length (the slice-by-4 body and the byte-wise tail), every alignment of the
    data (the words are assembled from bytes), any starting value; and the crc32c
    package the host codec uses."""
    import crc32c
    buf = ffi.new("uint8_t[]", offset + len(data) + 1)
    ffi.memmove(buf + offset, data, len(data))
    got = lib.wmr_crc32c(seed, buf + offset, len(data))
    assert got == crc32c_bitwise(data, seed) == crc32c.crc32c(data, value=seed)


def test_digest64_of_the_empty_input_is_fnv64s_offset_basis_and_one_word_is_worked_by_hand():
    """The definition checked by hand, not by the code under test: no words leave the
    basis; one word is (basis ^ w) * prime mod 2**64, then folded."""
    out = ffi.new("uint32_t[2]")
    lib.wmr_digest64(b"", 0, out)
    assert (out[1] << 32 | out[0]) == codec.digest64(b"") == 0xCBF29CE484222325
    h = ((0xCBF29CE484222325 ^ 0x04030201) * 0x100000001B3) % 2**64
    h ^= h >> 32
    lib.wmr_digest64(b"\x01\x02\x03\x04", 4, out)
    assert (out[1] << 32 | out[0]) == codec.digest64(b"\x01\x02\x03\x04") == h
    assert codec.digest64(b"\x01\x02\x03") == codec.digest64(b"\x01\x02\x03\x00")    # zero-padded tail


FIXED = sorted(n for n, m in MESSAGES.items() if m.size == m.fixed_size)


@settings(max_examples=60)
@given(st.sampled_from(FIXED), st.data())
def test_many_payloads_as_columns_are_each_payloads_fields(name, data):
    """unpack_columns (the replay's columns) gives, field by field, what unpack gives
    each payload: the same values, float32 fields bit for bit (NaNs of any payload
    included), whatever bytes the payloads hold."""
    m = MESSAGES[name]
    payloads = data.draw(st.lists(st.binary(min_size=m.size, max_size=m.size), max_size=5))
    cols = codec.unpack_columns(m, payloads)
    for i, p in enumerate(payloads):
        one = codec.unpack(m, p)
        for f in m.fields:
            got, want = cols[f.name][i], one[f.name]
            if f.type == "f32":
                assert got.dtype == np.float32 and got.view(np.uint32) == want.view(np.uint32), f.name
            else:
                assert got == want, f.name
    with pytest.raises(codec.FrameError) as refused:
        codec.unpack_columns(m, [bytes(m.size + 1)])
    assert refused.value.kind == "length"


@given(st.binary(max_size=300), st.integers(0, 3))
def test_c_digest64_equals_the_python_one(data, offset):
    """Every length (whole words and the padded tail) and alignment."""
    buf = ffi.new("uint8_t[]", offset + len(data) + 1)
    ffi.memmove(buf + offset, data, len(data))
    out = ffi.new("uint32_t[2]")
    lib.wmr_digest64(buf + offset, len(data), out)
    assert (out[1] << 32 | out[0]) == codec.digest64(data)


def test_every_single_bit_flip_of_a_step_result_changes_its_digest():
    """Each stage is a bijection of the state, so one differing word always shows: all
    186 x 8 single-bit flips of a STEP_RESULT's digested bytes (a seeded random one),
    and every pair of flipped float sign bits, which a multiplication alone would keep
    out of the low word."""
    rng = np.random.default_rng(20261216)
    values = codec.values("STEP_RESULT")
    for f in MESSAGES["STEP_RESULT"].fields:
        if f.type == "f32":
            values[f.name] = np.float32(rng.normal())
    payload = codec.pack("STEP_RESULT", values)[codec.DIGEST_START:]
    base = codec.digest64(payload)
    assert base == codec.step_result_digest(values)
    seen = {base}
    for i in range(len(payload) * 8):
        flipped = bytearray(payload)
        flipped[i // 8] ^= 1 << (i % 8)
        seen.add(codec.digest64(bytes(flipped)))
    assert len(seen) == 1 + len(payload) * 8
    signs = [i for i in range(0, len(payload) - 3, 4)]
    lows = set()
    for a in range(len(signs)):
        for b in range(a + 1, len(signs)):
            flipped = bytearray(payload)
            flipped[signs[a] + 3] ^= 0x80
            flipped[signs[b] + 3] ^= 0x80
            lows.add(codec.digest64(bytes(flipped)) & 0xFFFFFFFF)
    assert len(lows) == len(signs) * (len(signs) - 1) // 2


def test_the_digest_leaves_out_exactly_step_results_k_and_cycle_counts():
    """The firmware's STEP_DIGEST_START (12) and codec.DIGEST_START are the bytes of
    STEP_RESULT's first three fields, each u32; the rest is digested."""
    import re
    from pathlib import Path
    first = [(f.name, f.type) for f in MESSAGES["STEP_RESULT"].fields[:4]]
    assert first == [("k", "u32"), ("cycles", "u32"), ("cycles_total", "u32"), ("xr", "f32")]
    assert codec.DIGEST_START == 12
    app = (Path(__file__).resolve().parent.parent / "firmware/app/wmr_app.c").read_text()
    assert int(re.search(r"#define STEP_DIGEST_START (\d+)u", app).group(1)) == codec.DIGEST_START


def test_the_protocol_docs_table_gives_the_frame_sizes_on_the_wire():
    """Every fixed-size message's 'bytes on the wire' in docs/protocol.md is what the
    codec writes (COBS, CRC and delimiter included)."""
    import re
    from pathlib import Path
    readme = (Path(__file__).resolve().parent.parent / "docs" / "protocol.md").read_text()
    rows = re.findall(r"^\| ([A-Z_ /]+) \| [\d /]+ \| [a-z /]+ \| ([\d /]+) \|", readme, re.M)
    checked = 0
    for names, sizes in rows:
        for name, size in zip(names.split(" / "), sizes.split(" / ")):
            if any(f.text_max for f in MESSAGES[name].fields):
                continue
            assert len(codec.encode(name, codec.values(name), 1)) == int(size), name
            checked += 1
    assert checked >= 12


@pytest.mark.parametrize("extra", [0, 1, 2])
def test_a_payload_too_long_for_any_message_is_a_length_error_in_both_decoders(extra):
    """MAX_PAYLOAD + 1 bytes (COBS-valid, correct CRC) is `length` in Python and C alike
    (the C decoder once called it `cobs`: its buffer was one message long)."""
    frame = raw_frame(2, b"\x01" * (MAX_PAYLOAD + extra))
    if len(frame) - 1 > codec.MAX_ENCODED:
        kind = "overflow"
    else:
        kind = "length"
    assert [STATUS[s] for s, _ in C.decode_all(frame)] == [kind]
    with pytest.raises(codec.FrameError) as exc:
        codec.decode(frame[:-1])
    assert exc.value.kind == kind


def verdicts(frame: bytes) -> tuple[list[str], str]:
    """What the C decoder and the Python codec make of one frame's bytes: "frame" or the
    error's name."""
    c = ["frame" if s == lib.WMR_LINK_FRAME else STATUS[s] for s, _ in C.decode_all(frame + b"\x00")]
    try:
        codec.decode(frame)
        return c, "frame"
    except codec.FrameError as exc:
        return c, exc.kind


@given(st.binary(min_size=1, max_size=430).map(lambda b: b.replace(b"\x00", b"\x01")))
def test_both_decoders_name_the_same_error_for_the_same_bytes(body):
    c, py = verdicts(body)
    assert c == [py]


@given(st.lists(st.binary(min_size=1, max_size=300).map(lambda b: b.replace(b"\x00", b"\x07")), min_size=1,
                max_size=4))
def test_both_decoders_name_the_same_error_for_cobs_framed_junk(bodies):
    """Valid COBS around random content: the later checks (short, length, unknown, crc)."""
    from cobs import cobs
    for body in bodies:
        c, py = verdicts(cobs.encode(body))
        assert c == [py]


def test_the_host_splitter_holds_no_more_than_one_frame_and_loses_nothing():
    """8 MB without a delimiter, then a good frame: the splitter never holds more than
    MAX_ENCODED bytes, reports the over-long span as one overflow (as the C decoder
    does), hands every byte on (the pieces concatenate to the input) and then decodes
    the good frame."""
    good = codec.encode("HEARTBEAT", codec.values("HEARTBEAT", uptime_ms=5, mode=1), 9)
    junk = bytes(range(1, 256)) * (8 * 1024 * 1024 // 255)
    s = codec.Splitter()
    pieces, held = [], 0
    for i in range(0, len(junk), 65536):
        frames, _ = s.feed(junk[i:i + 65536])
        pieces += frames
        held = max(held, len(s.pending))
    frames, _ = s.feed(b"\x00" + good)
    pieces += frames
    assert held <= codec.MAX_ENCODED
    assert b"".join(pieces[:-1]) == junk
    kinds = []
    for f in pieces:
        if codec.is_continuation(f):
            continue
        try:
            kinds.append(codec.decode(f).name)
        except codec.FrameError as exc:
            kinds.append(exc.kind)
    assert kinds == ["overflow", "HEARTBEAT"]
    assert [STATUS.get(st, "frame") for st, _ in C.decode_all(junk + b"\x00" + good)] == ["overflow", "frame"]


def test_the_schema_enums_are_the_core_and_golden_models():
    """Modes and fault codes named in messages.toml are the C core's (wmr.h, also checked
    at compile time in wmr_msgs.h) and the golden model's; NACK reasons and capabilities
    exist once, in the schema, for C and Python."""
    from wmrtrack.golden.controller import Fault, Mode
    from wmrtrack.proto.messages import ENUM_MEMBERS, ENUMS
    assert ENUM_MEMBERS["mode"] == {m.name.lower(): int(m) for m in Mode}
    assert ENUM_MEMBERS["fault"] == {f.name.lower(): int(f) for f in Fault}
    for member, value in ENUM_MEMBERS["fault"].items():
        assert getattr(lib, f"WMR_FAULT_{member.upper()}") == value
    assert ENUMS["nack_reason"][6] == "fault latched: reset first" and 5 in ENUMS["nack_reason"]
    assert sum(ENUMS["capability"]) == 0x7F          # frames (2), step results, telemetry, signing, digests, signed frames


def test_a_nack_is_printed_by_name():
    from wmrtrack.proto.link import nack_text
    assert nack_text(6, 1) == "fault latched: reset first (bad input)"
    assert nack_text(1, lib.WMR_P_V_ALPHA2) == f"invalid parameter (v.alpha2, detail {lib.WMR_P_V_ALPHA2})"
    assert nack_text(8, 4, 15) == "invalid field (SET_STREAMS.link_timeout_ms)"
    assert nack_text(3, 4 | 8).startswith("not ready (missing: MPU-9150 not answering on I2C; encoder timers")
    assert nack_text(7, 3) == ("not authenticated (signing is on) (counter not fresh (replay)): the board took a "
                               "higher counter on this link id this session (another host on it, or a host clock "
                               "that was ahead): use another --link-id, or reset the board")
    assert nack_text(3, 0) == ("not ready (the gyro is still calibrating at standstill, or the EKF has had no UWB "
                               "fix yet)")
    assert nack_text(99, 0) == "reason 99 (detail 0)"
