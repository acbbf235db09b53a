"""Shared test set-up.

Hypothesis: the ``ci`` profile (selected when CI=true) is derandomized, so a CI run is
reproducible; locally the example database replays earlier failures. Both run at
least 300 examples per property unless a test asks for more.

``require_tool``: a test that needs an external tool skips locally when it is
missing, but fails under CI=true, where every tool must be installed.

``HYPOTHESIS_PROFILE=deep`` (``make test-deep``) runs the properties with a random seed
and 20 times the examples; it wins over CI=true's derandomized profile.

Tiers (markers, pyproject.toml): ``arm`` needs the ARM cross-compiler, ``qemu`` QEMU
(and so the image), ``hil`` runs the image on the virtual HIL (tests/test_hil.py; the
image, so ``arm`` too), ``fuzz`` clang with libFuzzer, ``slow`` takes more than about 10 s
on a 2-core machine; ``fast`` is given here to every test that is none of these (``make
test-fast``: the inner loop, no tool beyond gcc). A test that asks ``require_tool`` for a
tool its markers do not name fails, so the fast tier can never come to need one.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")

# A suite started as a background job of a non-interactive shell (`.ci/run &`, a CI
# runner's script) inherits SIGINT ignored, and so would every command it starts: their
# Ctrl-C tests (the board stops, the capture is closed) would then test nothing but a
# signal that never arrives. Ctrl-C is what they test, so they get it as a user does.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

settings.register_profile("ci", max_examples=300, derandomize=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", max_examples=300, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("deep", max_examples=6000, derandomize=False, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow], print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE") or ("ci" if IN_CI else "dev"))

#: the installed command of this environment (the tests run it as a user would)
WMRTRACK = Path(sys.executable).parent / "wmrtrack"


#: the marker a test must carry to use each tool (gcc is everyone's: it builds the extension)
TOOL_MARKERS = {"arm-none-eabi-gcc": "arm", "arm-none-eabi-objdump": "arm", "qemu-system-arm": "qemu",
                "clang": "fuzz", "gcc": None, "node": None}
TIER_MARKERS = ("arm", "qemu", "fuzz", "slow", "hil")
#: fixtures that take 10 s or more to make (setup in a full run's --durations): a test that
#: uses one is slow however quick its own body, whichever test happens to make it first
SLOW_FIXTURES = {"comparison", "paper_runs", "sensor_runs", "paper_run"}
#: the test running now (require_tool checks its markers)
_current: list[pytest.Item] = []


def pytest_collection_modifyitems(config, items):
    for item in items:
        names = set(item.fixturenames)
        if "qemu_image" in names:
            item.add_marker("qemu")
        if "firmware_image" in names or "qemu_image" in names:
            item.add_marker("arm")
        if names & SLOW_FIXTURES:
            item.add_marker("slow")
        if not any(item.get_closest_marker(m) for m in TIER_MARKERS):
            item.add_marker("fast")


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    _current[:] = [item]


def require_tool(name: str) -> str:
    marker = TOOL_MARKERS[name]
    if _current and marker and not _current[0].get_closest_marker(marker):
        pytest.fail(f"{_current[0].nodeid} uses {name} but is not marked @pytest.mark.{marker}: "
                    "its tier would not say what it needs")
    path = shutil.which(name)
    if path is None:
        msg = f"{name} is not installed"
        if IN_CI:
            pytest.fail(msg + " (CI=true: a missing tool is a failure, not a skip)")
        pytest.skip(msg)
    return path


@pytest.fixture(scope="session")
def paper():
    from wmrtrack.scenario import load_scenario
    return load_scenario("paper")


@pytest.fixture(scope="session")
def paper_runs(paper):
    """The full paper scenario in both modes, run once per session."""
    from wmrtrack.harness.closed_loop import run
    return {m: run(paper, m) for m in ("f64", "f32")}


#: the repository root
ROOT = Path(__file__).resolve().parent.parent


def make(target: str, *args: str) -> str:
    """``make -s TARGET ARGS`` at the repository root; its output, after asserting success."""
    import subprocess
    p = subprocess.run(["make", "-s", "-C", str(ROOT), target, *args], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    return p.stdout + p.stderr


@pytest.fixture(scope="session")
def firmware_image() -> Path:
    """The STM32F407 image users flash, built warning-free (``make firmware``)."""
    require_tool("arm-none-eabi-gcc")
    out = make("firmware")
    assert "warning" not in out.lower(), out
    return ROOT / "build" / "firmware" / "wmrtrack.elf"


@pytest.fixture(scope="session")
def mcap_check() -> list[str]:
    """The command that reads an MCAP file with the MCAP project's TypeScript reader and
    Foxglove's decoders (tools/mcap-check/check.mjs, installed by `make mcap-check`)."""
    node = require_tool("node")
    make("mcap-check")
    return [node, str(ROOT / "build" / "mcap-check" / "check.mjs")]


@pytest.fixture(scope="session")
def qemu_image(firmware_image) -> Path:
    """The same STM32F407 image, for QEMU's netduinoplus2 (there is no other image)."""
    require_tool("qemu-system-arm")
    return firmware_image


class RawFrames:
    """The frames of a link's socket read raw, for timing what the board and the wire do:
    frames ahead of the one waited for are only COBS-decoded to see their id and counted
    (``seen``), so the time measured is not this decoder's. Frames read past the one
    returned are kept for the next call."""

    def __init__(self, link):
        from collections import Counter, deque

        from wmrtrack.proto import codec
        self.link, self.splitter, self.queue, self.seen = link, codec.Splitter(), deque(), Counter()

    def first_of(self, ids: set[int], deadline: float):
        """The first frame with one of the message ids in ``ids`` and the time it was
        read, or (None, now) at the deadline."""
        from cobs import cobs

        from wmrtrack.proto import codec
        while True:
            while self.queue:
                f = self.queue.popleft()
                raw = cobs.decode(f)
                if len(raw) > 1 and raw[1] in ids:
                    return codec.decode(f), time.monotonic()
                if len(raw) > 1:
                    self.seen[raw[1]] += 1
            if time.monotonic() >= deadline:
                return None, time.monotonic()
            frames = self.splitter.feed(self.link.port.read(65536))[0]
            self.queue.extend(f for f in frames if not codec.is_continuation(f))


def virtual_board(key_file: Path | None = None):
    """`wmrtrack board --listen` on a free port (with ``key_file`` provisioned), as a
    context manager yielding (port, process); stopped when the block ends."""
    import contextlib
    import subprocess

    from wmrtrack.boards.pil import free_port

    @contextlib.contextmanager
    def serving():
        port = free_port()
        srv = subprocess.Popen([str(WMRTRACK), "board", "--listen", f"tcp://127.0.0.1:{port}",
                                *(["--key", str(key_file)] if key_file is not None else [])],
                               stdout=subprocess.PIPE, text=True)
        try:
            assert "listening" in srv.stdout.readline()
            yield port, srv
        finally:
            srv.terminate()
            srv.wait(10)
    return serving()
