"""The receiving end of the live view (udp.py): a window of four panels drawn from the
UDP JSON stream, for a machine without PlotJuggler or Foxglove, and the way the
README's screenshot is taken.

    wmrtrack view udp://127.0.0.1:9870            # a window, redrawn 10 times a second
    wmrtrack view udp://127.0.0.1:9870 --snapshot live.png --count 2000

The panels: the path (the robot and its reference, the whole stream), the tracking errors,
the duties and the disturbance estimates (the last ``window`` seconds). Every panel
reads one source, the first the stream names of ``sim`` (a simulation), ``STEP_RESULT``
(a board's step, its pose as measured) and ``TELEMETRY`` (a board's summary, no
estimates); datagrams of another source or not JSON are counted and left out.
"""

from __future__ import annotations

import bisect
import json
import socket
import sys
import time

from ..config import ConfigError
from .udp import parse_udp

# The columns each source gives a panel: its name in the source, its label, its scale.
# A source without a column leaves that line out (TELEMETRY has no disturbance estimate).
PANELS = (
    ("path", "x / m", "y / m", (("x", "robot", 1.0), ("xr", "reference", 1.0))),
    ("errors", "t / s", "error / mm", (("xe", "$x_e$", 1e3), ("ye", "$y_e$", 1e3))),
    ("duties", "t / s", "PWM duty", (("dutyL", "left", 1.0), ("dutyR", "right", 1.0))),
    ("estimates", "t / s", r"$\hat d$", (("v_dhat", r"$\hat d_v$", 1.0), ("w_dhat", r"$\hat d_\omega$", 1.0))),
)
# The path's y column of each of its x columns.
PATH_Y = {"x": "y", "xr": "yr"}
# Each source's names for the columns it calls otherwise: a board's step measures its pose.
SOURCES = {
    "sim": {},
    "STEP_RESULT": {"x": "meas_x", "y": "meas_y"},
    "TELEMETRY": {},
}


class LiveView:
    """The stream's samples and the figure drawn from them; ``feed`` takes one datagram's
    object, ``draw`` brings the lines up to date. No socket here (the test feeds it)."""

    def __init__(self, window: float = 10.0):
        import matplotlib.pyplot as plt

        self.window = window
        self.source: str | None = None
        self.t: list[float] = []
        self.columns: dict[str, list[float]] = {}
        self.ignored = 0
        self.fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), layout="constrained")
        self.axes = dict(zip((p[0] for p in PANELS), axes.flat))
        self.lines: dict[tuple[str, str], object] = {}
        self.scales: dict[tuple[str, str], float] = {}
        for name, xlabel, ylabel, cols in PANELS:
            ax = self.axes[name]
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            for col, label, scale in cols:
                style = "--" if col == "xr" else "-"
                (self.lines[name, col],) = ax.plot([], [], style, lw=1.0, label=label)
                self.scales[name, col] = scale
            ax.legend(loc="upper right", fontsize=8)
        self.axes["path"].set_aspect("equal", adjustable="datalim")
        self.title = self.fig.suptitle("waiting for the stream")

    def feed(self, doc: dict) -> bool:
        """One datagram's object; False if it is not of the source being drawn."""
        if not isinstance(doc, dict) or not isinstance(doc.get("t"), (int, float)):
            self.ignored += 1
            return False
        if self.source is None:
            self.source = next((s for s in SOURCES if isinstance(doc.get(s), dict)), None)
        values = doc.get(self.source) if self.source else None
        if not isinstance(values, dict):
            self.ignored += 1
            return False
        names = SOURCES[self.source]
        self.t.append(float(doc["t"]))
        for col in {c for _, _, _, cols in PANELS for c, _, _ in cols} | set(PATH_Y.values()):
            v = values.get(names.get(col, col))
            self.columns.setdefault(col, []).append(float(v) if isinstance(v, (int, float)) else float("nan"))
        return True

    def series(self, panel: str, col: str) -> tuple[list[float], list[float]]:
        """The (x, y) a line shows: the whole path, or the last ``window`` s of a time series."""
        scale = self.scales[panel, col]
        if panel == "path":
            return self.columns.get(col, []), self.columns.get(PATH_Y[col], [])
        first = bisect.bisect_left(self.t, self.t[-1] - self.window) if self.t else 0
        return self.t[first:], [v * scale for v in self.columns.get(col, [])[first:]]

    def draw(self) -> None:
        for (panel, col), line in self.lines.items():
            line.set_data(*self.series(panel, col))
        for ax in self.axes.values():
            ax.relim()
            ax.autoscale_view()
        if self.t:
            self.title.set_text(f"{self.source}: {len(self.t)} samples, t = {self.t[-1]:.2f} s"
                                + (f" ({self.ignored} other datagrams left out)" if self.ignored else ""))


def _receive(sock: socket.socket, view: LiveView) -> int:
    """Every datagram waiting on the socket into the view; how many were drawn."""
    n = 0
    while True:
        try:
            data = sock.recv(65536)
        except (BlockingIOError, socket.timeout):
            return n
        try:
            n += view.feed(json.loads(data))
        except ValueError:
            view.ignored += 1


def serve(url: str, snapshot: str | None = None, count: int = 1000, timeout: float = 60.0,
          window: float = 10.0) -> int:
    """Listen on ``url``; with ``snapshot``, draw ``count`` samples (or what came in
    ``timeout`` s) into that PNG and return, else show a window until it is closed."""
    host, port = parse_udp(url)
    if snapshot:
        import matplotlib
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not snapshot and plt.get_backend().lower() == "agg":
        raise ConfigError("view: no display to draw on (matplotlib's backend is Agg); "
                          "use --snapshot FILE.png, or set MPLBACKEND")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, port))
    view = LiveView(window)
    print(f"listening on udp://{host}:{sock.getsockname()[1]}", file=sys.stderr, flush=True)
    try:
        if snapshot:
            sock.settimeout(0.1)
            deadline = time.monotonic() + timeout
            while len(view.t) < count and time.monotonic() < deadline:
                _receive(sock, view)
            view.draw()
            view.fig.savefig(snapshot, dpi=100)
            if not view.t:
                print(f"wrote {snapshot}, empty: nothing came to udp://{host}:{port} in {timeout:g} s",
                      file=sys.stderr)
                return 1
            print(f"wrote {snapshot}: {len(view.t)} samples of {view.source}", file=sys.stderr)
            return 0
        from matplotlib.animation import FuncAnimation

        sock.setblocking(False)

        def update(_frame):
            _receive(sock, view)
            view.draw()
        view.animation = FuncAnimation(view.fig, update, interval=100, cache_frame_data=False)
        plt.show()
        return 0
    finally:
        sock.close()
