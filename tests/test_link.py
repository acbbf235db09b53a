"""The pyserial Link against a peer on a pty, and capture / export / replay end to end."""

import os
import signal
import subprocess
import threading
import time
import tty

import numpy as np
import pytest

from conftest import WMRTRACK
from wmrtrack.analysis.runio import read_run
from wmrtrack.proto import codec
from wmrtrack.boards.capture import CaptureWriter, read_capture
from wmrtrack.boards.cframes import CCodec, board_stream, default_config, values_from_c
from wmrtrack.proto.link import Link, LinkError
from wmrtrack.proto.messages import ENUM_MEMBERS
from wmrtrack.boards.replay import replay
from wmrtrack.scenario import load_scenario



class Peer(threading.Thread):
    """The far end of a pty, decoding with the C decoder and answering commands with the
    C encoder: ACK, or NACK for SET_PARAMS the C core's validation refuses. It ignores the
    first ``drop`` commands (to exercise retries)."""

    def __init__(self, fd, drop=0):
        super().__init__(daemon=True)
        self.fd, self.drop, self.stop = fd, drop, False
        self.c = CCodec()
        self.seen = []
        self.seq = 100

    def reply(self, name, **fields):
        os.write(self.fd, self.c.frame(name, self.seq, None, **fields))
        self.seq += 1

    def run(self):
        d = self.c.decoder()
        lib, ffi = self.c.lib, self.c.ffi
        while not self.stop:
            try:
                data = os.read(self.fd, 4096)
            except OSError:
                return
            for status, frame in self.c.decode_all(data, d):
                if status != lib.WMR_LINK_FRAME:
                    continue
                msg_id, seq, payload = frame
                name = ffi.string(lib.wmr_msg_name(msg_id)).decode()
                self.seen.append((name, seq))
                if not name.startswith(("SET_", "GET_")):
                    continue
                if self.drop:
                    self.drop -= 1
                    continue
                if name == "SET_PARAMS":
                    cfg = ffi.new("wmr_config_t *")
                    lib.wmr_config_default(cfg)
                    m = ffi.new("wmr_msg_set_params_t *")
                    lib.wmr_msg_set_params_unpack(m, payload, len(payload))
                    lib.wmr_msg_set_params_to_c(m, cfg)
                    bad = ffi.new("wmr_param_t *")
                    if lib.wmr_validate(cfg, bad) != lib.WMR_OK:
                        self.reply("NACK", seq=seq, msg_id=msg_id, reason=1, detail=bad[0])
                        continue
                self.reply("ACK", seq=seq, msg_id=msg_id)


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    os.close(master)
    os.close(slave)


def params_values(**changes):
    values = values_from_c("SET_PARAMS", default_config())
    values.update(changes)
    return values


def test_command_is_acknowledged(pty_pair):
    master, name = pty_pair
    peer = Peer(master)
    peer.start()
    with Link(name) as link:
        ack = link.command("SET_MODE", mode=1)
        assert ack.name == "ACK" and ack.values["msg_id"] == 3
        assert link.command("SET_PARAMS", **params_values()).name == "ACK"
        assert link.stats.retries == 0 and link.stats.frames_ok == 2
    peer.stop = True


def test_silence_is_retried_with_backoff_then_acknowledged(pty_pair):
    master, name = pty_pair
    peer = Peer(master, drop=2)
    peer.start()
    with Link(name, ack_timeout=0.05) as link:
        t0 = time.monotonic()
        assert link.command("SET_MODE", mode=2).name == "ACK"
        assert link.stats.retries == 2
        assert time.monotonic() - t0 >= 0.05 + 0.1      # waits 0.05 s, then 0.1 s before the third try
    # every attempt is a new frame with its own sequence number
    assert [s for n, s in peer.seen if n == "SET_MODE"] == [0, 1, 2]
    peer.stop = True


def test_refusal_names_the_reason_and_the_parameter(pty_pair):
    master, name = pty_pair
    peer = Peer(master)
    peer.start()
    with Link(name) as link:
        with pytest.raises(LinkError, match="invalid parameter") as exc:
            link.command("SET_PARAMS", **params_values(v_alpha2=1.0))   # breaks Theorem 3
        lib = CCodec().lib
        assert f"detail {lib.WMR_P_V_ALPHA2}" in str(exc.value)
        # and as numbers, for a caller that acts on the reason (operate's wait for the gyro)
        assert (exc.value.reason, exc.value.detail) == (ENUM_MEMBERS["nack_reason"]["param"],
                                                        lib.WMR_P_V_ALPHA2)
    peer.stop = True


def test_no_answer_is_an_error_not_a_hang(pty_pair):
    master, name = pty_pair
    with Link(name, ack_timeout=0.02, retries=2) as link:
        with pytest.raises(LinkError, match="no ACK after 3 attempts") as exc:
            link.command("SET_MODE", mode=1)
        assert (exc.value.reason, exc.value.detail) == (None, None)


@pytest.mark.parametrize("linger", [True, False])
def test_a_socket_link_closes_with_or_without_pyserials_pause(linger):
    """close() as pyserial does it, with its 0.3 s pause for a quick reconnect; with
    linger=False (a QEMU stopped next) at once: the socket closed all the same, as the
    server sees (end of file), and the port closed."""
    import socket
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    link = Link(f"socket://127.0.0.1:{server.getsockname()[1]}")
    peer, _ = server.accept()
    link.send("HEARTBEAT", **codec.values("HEARTBEAT"))
    t = time.monotonic()
    link.close(linger=linger)
    took = time.monotonic() - t
    peer.settimeout(2.0)
    got = b""
    while True:
        chunk = peer.recv(4096)
        if not chunk:
            break                                  # end of file: the link's socket is closed
        got += chunk
    peer.close()
    server.close()
    assert codec.decode(got.split(b"\0")[0]).name == "HEARTBEAT"
    assert not link.port.is_open
    assert (took >= 0.3) if linger else (took < 0.2), took


def test_streams_are_sent_once_and_gaps_counted():
    with Link("loop://") as link:
        for seq in (0, 1, 2, 5, 6):            # a peer whose frames 3 and 4 were lost
            link.port.write(codec.encode("HEARTBEAT", codec.values("HEARTBEAT", uptime_ms=seq, mode=1), seq))
        link.port.write(b"\x11\x22\x33\x00")    # and one undecodable frame
        got = [link.recv(0.5) for _ in range(5)]
        assert [m.values["uptime_ms"] for m in got] == [0, 1, 2, 5, 6]
        link.recv(0.1)
        assert link.stats.lost == 2 and link.stats.resyncs == 1 and link.stats.errors["cobs"] == 1
        for seq in (7, 8, 9):
            link.port.write(codec.encode("HEARTBEAT", codec.values("HEARTBEAT", uptime_ms=seq, mode=1), seq))
        assert link.latest("HEARTBEAT", 0.3).values["uptime_ms"] == 9        # latest wins
        assert link.latest("HEARTBEAT") is None
        with pytest.raises(ValueError, match="HEARTBEAT is a stream"):
            link.command("HEARTBEAT", uptime_ms=0, mode=0, fault=0)


def wait_for_the_host(master, timeout=30.0):
    """Until the command on the other end has opened the line: it asks for HELLO as soon
    as it has (a fixed sleep raced a slow start on a loaded machine)."""
    import select
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.1)
        if ready and os.read(master, 4096):
            return
    raise AssertionError(f"the command did not open the line within {timeout} s")


def feed_pty(master, data, chunk=1000):
    for i in range(0, len(data), chunk):
        os.write(master, data[i:i + chunk])
        time.sleep(0.001)


def test_capture_export_replay_over_a_pty(pty_pair, tmp_path):
    master, name = pty_pair
    out = tmp_path / "run.cap"
    p = subprocess.Popen([str(WMRTRACK), "capture", "--port", name, "--out", str(out), "--duration", "3"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for_the_host(master)
    data = board_stream(load_scenario("paper-sensors"), steps=300)
    feed_pty(master, data)
    stdout, stderr = p.communicate(timeout=30)
    assert p.returncode == 0, stderr
    cap = read_capture(out)
    frames = [r for r in cap.records if r[1] == 0]
    assert b"".join(f + b"\x00" for _, _, f in frames) == data         # lossless
    assert "frames" in stderr and "undecodable" in stderr              # the progress line
    r = subprocess.run([str(WMRTRACK), "replay", str(out)], capture_output=True, text=True)
    assert r.returncode == 0 and "replay bit-exact: 400 steps x 48 fields" in r.stdout, r.stdout + r.stderr
    csv = tmp_path / "run.csv"
    r = subprocess.run([str(WMRTRACK), "export", str(out), "--out", str(csv)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    cols = read_run(csv)
    assert len(cols["k"]) == 400 and np.isclose(cols["t"][1] - cols["t"][0], 0.01)
    # the spellings before --out alone decided, kept for this release: the same file, and a note
    for old, name in (("--csv", "old.csv"), ("--npz", "old")):
        r = subprocess.run([str(WMRTRACK), "export", str(out), old, str(tmp_path / name)], capture_output=True,
                           text=True)
        assert r.returncode == 0 and f"export {old} FILE is now --out" in r.stderr, r.stderr
    assert (tmp_path / "old.csv").read_bytes() == csv.read_bytes()
    assert read_run(tmp_path / "old.npz")["k"].tolist() == cols["k"].tolist()


def test_ctrl_c_closes_the_capture_cleanly(pty_pair, tmp_path):
    master, name = pty_pair
    out = tmp_path / "c.cap"
    p = subprocess.Popen([str(WMRTRACK), "capture", "--port", name, "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for_the_host(master)
    data = board_stream(load_scenario("paper"), steps=50)
    feed_pty(master, data + b"\x01\x02partial")                         # ends mid-frame
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    stdout, _ = p.communicate(timeout=20)
    assert p.returncode == 0 and "wrote" in stdout
    cap = read_capture(out)
    assert not cap.truncated
    assert cap.records[-1][1] == 1 and cap.records[-1][2] == b"\x01\x02partial"   # kept, marked
    assert sum(1 for r in cap.records if r[1] == 0) == 102


def test_replay_names_the_first_mismatch(tmp_path):
    data = board_stream(load_scenario("paper"), steps=60)
    frames, _ = codec.Splitter().feed(data)
    path = tmp_path / "m.cap"
    with CaptureWriter(path, {}) as w:
        for f in frames:
            m = codec.decode(f)
            if m.name == "STEP_RESULT" and m.values["k"] == 37:
                m.values["w_dhat"] = np.nextafter(m.values["w_dhat"], np.float32(np.inf))
                f = codec.encode(m.name, m.values, m.seq)[:-1]
            w.write(time.time_ns(), f)
    r = replay(read_capture(path))
    assert not r.ok and "step k=37, field w_dhat" in str(r) and "0x" in str(r)


@pytest.mark.parametrize("case", ["digests", "one digest off", "no results"])
def test_replay_compares_step_digests_and_refuses_a_capture_with_nothing_to_compare(tmp_path, case):
    """Each STEP_RESULT of a board's stream turned into the STEP_DIGEST a digesting board
    sends: replay passes by digest; one digest's low bit flipped (step 37) is named;
    with every result left out the replay compared nothing and does not pass."""
    data = board_stream(load_scenario("paper"), steps=60)
    frames, _ = codec.Splitter().feed(data)
    path = tmp_path / "d.cap"
    with CaptureWriter(path, {}) as w:
        for f in frames:
            m = codec.decode(f)
            if m.name == "STEP_RESULT":
                if case == "no results":
                    continue
                d = codec.step_result_digest(m.values) ^ (1 if case == "one digest off" and m.values["k"] == 37 else 0)
                f = codec.encode("STEP_DIGEST", codec.values("STEP_DIGEST", k=m.values["k"], mode=m.values["mode"],
                                                            digest_lo=d & 0xFFFFFFFF, digest_hi=d >> 32), m.seq)[:-1]
            w.write(time.time_ns(), f)
    r = replay(read_capture(path))
    if case == "digests":
        assert r.ok and r.steps == r.by_digest == 60 and "(60 by their STEP_DIGEST)" in str(r), str(r)
    elif case == "one digest off":
        assert not r.ok and "step k=37: captured STEP_DIGEST" in str(r) and r.steps == 38, str(r)
    else:
        assert not r.ok and r.steps == 0 and "compared nothing" in str(r)


def test_truncated_capture_keeps_what_came_before(tmp_path):
    data = board_stream(load_scenario("paper"), steps=10)
    frames, _ = codec.Splitter().feed(data)
    path = tmp_path / "t.cap"
    with CaptureWriter(path, {"port": "x"}) as w:
        for f in frames:
            w.write(1, f)
    path.write_bytes(path.read_bytes()[:-5])
    cap = read_capture(path)
    assert cap.truncated and len(cap.records) == len(frames) - 1
    bad = tmp_path / "bad.cap"
    bad.write_bytes(b"NOTACAPTURE")
    r = subprocess.run([str(WMRTRACK), "replay", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2 and "not a wmrtrack capture" in r.stderr
