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


# -- the receiving end: `wmrtrack view` ------------------------------------------------------

def _free_udp_url() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"udp://127.0.0.1:{s.getsockname()[1]}"


def test_the_view_draws_what_the_stream_carries(listener, tmp_path):
    """The lines of every panel hold the run's own columns (in the panel's units), the
    time series only their last window, and a datagram of another source is left out."""
    import matplotlib
    matplotlib.use("Agg")
    from wmrtrack.live.view import LiveView

    p = subprocess.run([str(WMRTRACK), "sim", "--scenario", "paper", "--duration", "2", "--model", "c",
                        "--live", listener.url, "--out", str(tmp_path / "r.npz"), "--quiet"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    docs = listener.docs()
    run = read_run(tmp_path / "r.npz")
    view = LiveView(window=0.5)
    fed = [view.feed(d) for d in docs[:100]] + [view.feed({"t": 1.0, "HEARTBEAT": {"k": 3}}), view.feed([1])]
    fed += [view.feed(d) for d in docs[100:]]
    assert fed.count(False) == 2 and view.ignored == 2 and view.source == "sim"
    view.draw()
    x, y = view.lines["path", "x"].get_data()
    assert np.array_equal(x, run["x"]) and np.array_equal(y, run["y"])
    x, y = view.lines["path", "xr"].get_data()
    assert np.array_equal(x, run["xr"]) and np.array_equal(y, run["yr"])
    last = run["t"] >= run["t"][-1] - 0.5
    for panel, col, scale in (("errors", "ye", 1e3), ("duties", "dutyL", 1.0), ("estimates", "w_dhat", 1.0)):
        t, v = view.lines[panel, col].get_data()
        assert np.array_equal(t, run["t"][last]), panel
        assert np.array_equal(v, run[col][last] * scale), (panel, col)
    assert "sim: 200 samples, t = 1.99 s (2 other datagrams left out)" == view.title.get_text()


def test_the_view_of_a_board_draws_its_measured_pose():
    import matplotlib
    matplotlib.use("Agg")
    from wmrtrack.live.view import LiveView

    view = LiveView()
    for k in range(3):
        step = {"k": k, "meas_x": 0.1 * k, "meas_y": -0.2 * k, "xr": 1.0, "yr": 2.0, "xe": 0.001 * k, "ye": 0.0,
                "dutyL": 0.5, "dutyR": -0.5, "v_dhat": 1.0, "w_dhat": 2.0}
        assert view.feed({"t": 0.01 * k, "STEP_RESULT": step})
    view.feed({"t": 0.05, "TELEMETRY": {"x": 9.0, "y": 9.0}})      # another source of the same board
    view.draw()
    assert view.lines["path", "x"].get_data()[0] == [0.0, 0.1, 0.2]
    assert view.lines["path", "x"].get_data()[1] == [0.0, -0.2, -0.4]
    assert view.lines["errors", "xe"].get_data()[1] == [0.0, 1.0, 2.0]
    assert view.ignored == 1


def _view(url: str, *args: str) -> subprocess.Popen:
    """`wmrtrack view` started, returned once it listens."""
    v = subprocess.Popen([str(WMRTRACK), "view", url, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    assert v.stderr.readline().strip() == f"listening on {url}"
    return v


def test_a_snapshot_of_the_live_view_from_a_real_stream(tmp_path):
    url = _free_udp_url()
    png = tmp_path / "live.png"
    view = _view(url, "--snapshot", str(png), "--count", "150", "--timeout", "60")
    p = subprocess.run([str(WMRTRACK), "sim", "--scenario", "paper", "--duration", "2", "--model", "c",
                        "--live", url, "--quiet"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    _, err = view.communicate(timeout=60)
    assert view.returncode == 0, err
    n = int(err.split("wrote ")[1].split(": ")[1].split(" samples")[0])
    assert 150 <= n <= 200 and err.strip().endswith("samples of sim")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.image
    from wmrtrack.live.view import LiveView

    img = matplotlib.image.imread(png)
    assert img.shape[:2] == (750, 1100)
    empty = tmp_path / "empty.png"             # the same figure with no samples: frames, labels, legends
    LiveView().fig.savefig(empty, dpi=100)
    blank = matplotlib.image.imread(empty)

    def coloured(q):                            # pixels neither white nor black nor grey
        return int(((q[..., :3].max(axis=2) - q[..., :3].min(axis=2)) > 0.2).sum())
    # every panel has lines drawn in it: at least 0.2 % of its quarter more coloured pixels
    # than the empty figure's (2 s of `paper` is a short arc, 0.6 % of the path's quarter)
    for rows in (slice(0, 375), slice(375, 750)):
        for cols in (slice(0, 550), slice(550, 1100)):
            assert coloured(img[rows, cols]) - coloured(blank[rows, cols]) > 0.002 * 375 * 550, (rows, cols)


def test_a_snapshot_of_nothing_says_so(tmp_path):
    url = _free_udp_url()
    view = _view(url, "--snapshot", str(tmp_path / "x.png"), "--timeout", "1")
    _, err = view.communicate(timeout=60)
    assert view.returncode == 1
    assert f"empty: nothing came to {url} in 1 s" in err


def test_the_view_without_a_display_asks_for_a_snapshot():
    import os
    p = subprocess.run([str(WMRTRACK), "view", _free_udp_url()], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "MPLBACKEND": "Agg"})
    assert p.returncode == 2
    assert "no display to draw on" in p.stderr and "--snapshot FILE.png" in p.stderr
