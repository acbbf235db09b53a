"""The live view: JSON over UDP (PlotJuggler's UDP server protocol), received here by a
real UDP socket from the real commands."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import time

import numpy as np
import pytest

from conftest import WMRTRACK
from wmrtrack.analysis.runio import read_run


@pytest.fixture
def listener():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    yield s, f"udp://127.0.0.1:{s.getsockname()[1]}"
    s.close()


def _drain(sock, quiet: float = 0.5) -> list[dict]:
    sock.settimeout(quiet)
    out = []
    try:
        while True:
            out.append(json.loads(sock.recv(65536)))
    except socket.timeout:
        return out


def test_sim_streams_every_step_at_the_pace_of_real_time(listener, tmp_path):
    sock, url = listener
    t0 = time.monotonic()
    p = subprocess.run([str(WMRTRACK), "sim", "--scenario", "paper", "--duration", "1", "--model", "c",
                        "--live", url, "--out", str(tmp_path / "r.npz"), "--quiet"],
                       capture_output=True, text=True, timeout=120)
    wall = time.monotonic() - t0
    assert p.returncode == 0, p.stderr
    assert f"streamed 100 steps to {url}" in p.stderr
    docs = _drain(sock)
    assert len(docs) == 100
    run = read_run(tmp_path / "r.npz")
    assert [d["t"] for d in docs] == run["t"].tolist()
    for c in ("x", "y", "theta", "xe", "tauL", "dutyR", "v_dhat", "meas_x"):
        # JSON carries the shortest repr of each float64: it reads back to the same bits
        assert np.array_equal(np.array([d["sim"][c] for d in docs]), run[c]), c
    assert {d["sim"]["mode"] for d in docs} == {"RUN"}
    # paced to real time: 1 s simulated takes at least about 1 s (the C core alone takes ~0.1 s)
    assert wall >= 0.9


def test_a_run_and_the_board_it_drives_stream_the_same_results(listener, tmp_path):
    board_sock, board_url = listener
    run_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    run_sock.bind(("127.0.0.1", 0))
    run_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    run_url = f"udp://127.0.0.1:{run_sock.getsockname()[1]}"
    board = subprocess.Popen([str(WMRTRACK), "board", "--pty", "--live", board_url], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        port = board.stdout.readline().strip()
        assert port.startswith("/dev/pts/"), board.stderr.read()
        p = subprocess.run([str(WMRTRACK), "run", "--port", port, "--scenario", "paper-sensors", "--duration", "1",
                            "--input", "frames", "--link-timeout", "2000", "--live", run_url],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        seen_by_run = _drain(run_sock)
    finally:
        board.send_signal(signal.SIGINT)     # it sends HEARTBEATs for as long as it runs
        board.wait(10)
        run_sock.close()
    seen_by_board = _drain(board_sock)

    def results(docs):
        return [d["STEP_RESULT"]["k"] for d in docs if "STEP_RESULT" in d]
    ks = results(seen_by_board)
    assert len(ks) == 200                       # 100 calibration periods, then 100 steps
    assert results(seen_by_run) == ks           # what the host received is what the board sent
    assert any("HEARTBEAT" in d for d in seen_by_run) and any("ACK" in d for d in seen_by_run)
    assert all(isinstance(d["t"], float) for d in seen_by_run)


def test_a_bad_live_address_is_refused_before_anything_runs():
    p = subprocess.run([str(WMRTRACK), "sim", "--scenario", "paper", "--live", "tcp://127.0.0.1:9870"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "--live tcp://127.0.0.1:9870: expected udp://HOST:PORT" in p.stderr
