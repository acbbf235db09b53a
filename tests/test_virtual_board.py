"""The virtual board (`wmrtrack board`) as a stranger or a flooding host meets it: one
client at a time, silence dropped, no command lost behind a flood."""

import socket
import subprocess
import time

import numpy as np
import pytest

from conftest import WMRTRACK, RawFrames, virtual_board
from wmrtrack.golden.controller import Fault, Mode
from wmrtrack.boards.pil import BoardController, free_port
from wmrtrack.proto import codec
from wmrtrack.proto.link import Link
from wmrtrack.proto.messages import MESSAGES
from wmrtrack.scenario import load_scenario


@pytest.fixture
def board_server():
    port = free_port()
    srv = subprocess.Popen([str(WMRTRACK), "board", "--listen", f"tcp://127.0.0.1:{port}"],
                           stdout=subprocess.PIPE, text=True)
    assert "listening" in srv.stdout.readline()
    yield port, srv
    srv.terminate()
    srv.wait(10)


def sensor_frame(k):
    return codec.values("SENSOR_FRAME", k=k, kind=0, measured_x=np.float32(2.41), measured_y=np.float32(1.76))


def running_board(port):
    link = Link(f"socket://127.0.0.1:{port}", timeout=0.01, ack_timeout=2.0)
    b = BoardController(link, timeout=5.0)
    b.hello()
    b.configure(load_scenario("paper"))
    assert b.start()[0]
    b.step(0, {"x": np.float32(2.41), "y": np.float32(1.76), "theta": np.float32(0), "v": np.float32(0),
               "omega": np.float32(0)})
    return link


def test_a_stop_behind_a_flood_of_5000_frames_is_acknowledged_and_the_pwm_is_zero(board_server):
    """5000 SENSOR_FRAMEs (325 kB) and then SET_MODE stop: the board handles each poll's
    commands before its newest frame and skips the older ones, so the stop is
    acknowledged long before the flood could have been stepped, the PWM is zero, and
    the skipped frames are counted in HEARTBEAT. The instrument is this machine: the
    time the board takes to step one frame and answer it is measured first (100 frames
    one at a time), and the stop must come within a fifth of 5000 of those (measured
    52-101 ms for the stop on different days; 66-69 ms against 3.4-3.9 s of serial stepping
    on 2026-12-16)."""
    port, _ = board_server
    # built first: composing it takes longer than the 0.5 s of silence a RUN board allows
    flood = b"".join(codec.encode("SENSOR_FRAME", sensor_frame(k), 1000 + k) for k in range(1, 5001))
    link = running_board(port)
    b = BoardController(link, timeout=5.0)
    t = time.monotonic()
    for k in range(1, 101):
        b.step(k, {"x": np.float32(2.41), "y": np.float32(1.76), "theta": np.float32(0), "v": np.float32(0),
                   "omega": np.float32(0)})
    per_frame = (time.monotonic() - t) / 100
    link.inbox.clear()
    raw = RawFrames(link)
    link.port.write(flood + codec.encode("SET_MODE", {"mode": 0}, 7))
    t0 = time.monotonic()
    ack, t1 = raw.first_of({MESSAGES["ACK"].id}, t0 + 5.0)
    assert ack is not None and ack.values["seq"] == 7
    serial = 5000 * per_frame
    print(f"\n  stop behind 5000 frames: ACK after {1000 * (t1 - t0):.1f} ms; stepping them one by one would "
          f"take {1000 * serial:.0f} ms here ({1e6 * per_frame:.0f} us a frame)")
    assert t1 - t0 < serial / 5, f"ACK {1000 * (t1 - t0):.0f} ms after the stop was sent"
    hb, _ = raw.first_of({MESSAGES["HEARTBEAT"].id}, time.monotonic() + 1.0)
    assert hb is not None and hb.values["mode"] == Mode.IDLE and (hb.values["pwm_L"], hb.values["pwm_R"]) == (0, 0)
    assert hb.values["frames_skipped"] > 3000          # the flood was coalesced, and said so
    assert hb.values["rx_dropped"] == 0 and hb.values["rx_refused"] == 0
    link.close()


def test_a_second_client_is_refused_with_a_message(board_server):
    port, srv = board_server
    first = Link(f"socket://127.0.0.1:{port}", timeout=0.01, ack_timeout=2.0)
    assert first.hello(attempts=5, boot_wait=0.5) is not None    # asked for: pyserial may drop the boot one
    with socket.create_connection(("127.0.0.1", port), timeout=5) as second:
        data = b""
        while not data.endswith(b"\x00"):
            chunk = second.recv(4096)
            if not chunk:
                break
            data += chunk
    (msg,) = [codec.decode(f) for f in data.split(b"\x00") if f]
    assert msg.name == "LOG" and "busy" in msg.values["text"]
    first.command("SET_MODE", mode=0)          # the first client is still served
    first.close()


def test_a_silent_client_is_dropped_after_a_few_seconds_while_idle(board_server):
    port, srv = board_server
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        t0 = time.monotonic()
        while s.recv(4096):
            pass
        waited = time.monotonic() - t0
    assert 2.9 < waited < 5.0, waited
    line = ""
    while "dropped" not in line:
        line = srv.stdout.readline()
    assert "silent for more than 3 s while IDLE" in line


def test_a_client_silent_while_running_is_dropped_after_the_link_timeout(board_server):
    """RUN, then silence: the board faults link_lost (its FAULT frame still goes out) and
    the session ends one link timeout later."""
    port, srv = board_server
    link = running_board(port)
    t0 = time.monotonic()
    fault = link.recv(5.0, match=lambda m: m.name == "FAULT")
    waited = time.monotonic() - t0
    assert fault is not None and fault.values["code"] == Fault.LINK_LOST
    assert 0.4 < waited < 1.5, waited
    line = ""
    while "dropped" not in line:
        line = srv.stdout.readline()
    assert "link timeout (0.5 s) while RUN or FAULT" in line


def test_a_stranger_cannot_hold_the_connection_of_a_keyed_board_and_the_owner_gets_in(tmp_path):
    """Issue 30: a client sending a 0x00 byte (and an unsigned HELLO request) every half
    second held the only connection for good, as any byte counted as life. Only an
    authenticated frame does now: the stranger is dropped after the idle silence and the
    owner, with the key, is served."""
    from wmrtrack.boards.virtual_board import IDLE_SILENCE_S
    from wmrtrack.proto.keys import generate, write_key
    key_file = tmp_path / "robot.key"
    key = generate()
    write_key(key_file, key)
    with virtual_board(key_file) as (port, srv):
        hello_request = codec.encode("HELLO", codec.values("HELLO"), 1)     # a HELLO of zeroes asks for one
        with socket.create_connection(("127.0.0.1", port), timeout=10) as hog:
            hog.settimeout(0.5)
            t0 = time.monotonic()
            dropped_after = None
            while time.monotonic() - t0 < 3 * IDLE_SILENCE_S:
                try:
                    hog.sendall(b"\x00" + hello_request)
                    if hog.recv(4096) == b"":
                        dropped_after = time.monotonic() - t0
                        break
                except socket.timeout:
                    pass
                except (BrokenPipeError, ConnectionResetError):
                    dropped_after = time.monotonic() - t0
                    break
        assert dropped_after is not None, "the stranger still holds the connection"
        assert IDLE_SILENCE_S - 0.1 < dropped_after < IDLE_SILENCE_S + 2.0, dropped_after
        owner = Link(f"socket://127.0.0.1:{port}", timeout=0.01, ack_timeout=2.0, key=key)
        assert owner.hello(attempts=5, boot_wait=0.5) is not None
        assert owner.command("SET_MODE", mode=0).name == "ACK"
        owner.close()


def test_a_refused_client_is_told_busy_not_a_socket_error(board_server):
    """The second client's CLI prints what the board said before it closed (its "busy"
    LOG), not pyserial's "read failed: socket disconnected"."""
    port, srv = board_server
    first = Link(f"socket://127.0.0.1:{port}", timeout=0.01, ack_timeout=2.0)
    assert first.hello(attempts=5, boot_wait=0.5) is not None    # asked for: pyserial may drop the boot one
    p = subprocess.run([str(WMRTRACK), "hello", "--port", f"socket://127.0.0.1:{port}"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 1, p.stdout + p.stderr
    assert "busy: another client is connected" in p.stderr and "read failed" not in p.stderr, p.stderr
    first.close()
