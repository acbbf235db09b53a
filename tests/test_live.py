"""The live view: JSON over UDP (PlotJuggler's UDP server protocol), received here by a
real UDP socket from the real commands."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import threading
import time

import numpy as np
import pytest

from conftest import WMRTRACK
from wmrtrack.analysis.runio import read_run


class Listener:
    """A UDP socket read by a thread for as long as the test runs, as a live view reads:
    nothing waits in the kernel's buffer (a burst of 1 kB datagrams could overflow it)."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.url = f"udp://127.0.0.1:{self.sock.getsockname()[1]}"
        self.received: list[dict] = []
        self.running = True
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self):
        while self.running:
            try:
                self.received.append(json.loads(self.sock.recv(65536)))
            except socket.timeout:
                continue

    def docs(self, quiet: float = 0.5) -> list[dict]:
        """Everything received, once nothing more has come for ``quiet`` s."""
        n = -1
        while n != len(self.received):
            n = len(self.received)
            time.sleep(quiet)
        return list(self.received)

    def close(self):
        self.running = False
        self.thread.join(5)
        self.sock.close()


@pytest.fixture
def listener():
    lst = Listener()
    yield lst
    lst.close()


def test_sim_streams_every_step_at_the_pace_of_real_time(listener, tmp_path):
    url = listener.url
    t0 = time.monotonic()
    p = subprocess.run([str(WMRTRACK), "sim", "--scenario", "paper", "--duration", "1", "--model", "c",
                        "--live", url, "--out", str(tmp_path / "r.npz"), "--quiet"],
                       capture_output=True, text=True, timeout=120)
    wall = time.monotonic() - t0
    assert p.returncode == 0, p.stderr
    assert f"streamed 100 steps to {url}" in p.stderr
    docs = listener.docs()
    assert len(docs) == 100
    run = read_run(tmp_path / "r.npz")
    assert [d["t"] for d in docs] == run["t"].tolist()
    for c in ("x", "y", "theta", "xe", "tauL", "dutyR", "v_dhat", "meas_x"):
        # JSON carries the shortest repr of each float64: it reads back to the same bits
        assert np.array_equal(np.array([d["sim"][c] for d in docs]), run[c]), c
    assert {d["sim"]["mode"] for d in docs} == {"RUN"}
    # paced to real time: 1 s simulated takes at least about 1 s (the C core alone takes ~0.1 s)
    assert wall >= 0.9


def test_a_run_and_the_board_it_drives_stream_the_same_results(listener):
    at_run = Listener()
    board = subprocess.Popen([str(WMRTRACK), "board", "--pty", "--live", listener.url], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        port = board.stdout.readline().strip()
        assert port.startswith("/dev/pts/"), board.stderr.read()
        p = subprocess.run([str(WMRTRACK), "run", "--port", port, "--scenario", "paper-sensors", "--duration", "1",
                            "--input", "frames", "--link-timeout", "2000", "--live", at_run.url],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        seen_by_run = at_run.docs()
    finally:
        board.send_signal(signal.SIGINT)     # it sends HEARTBEATs for as long as it runs
        board.wait(10)
        at_run.close()
    seen_by_board = listener.docs()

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
