"""Nothing left running: every command that starts a child (QEMU for `board --qemu` and
`pil`, the worker pool of `sweep`) ends it when it is stopped by SIGTERM (a service
manager, a CI time-out, `kill`), SIGHUP (its terminal gone) or Ctrl-C, and when it is
killed outright (SIGKILL: the child is told by the kernel, PR_SET_PDEATHSIG).

The children are found as the kernel lists them (/proc/<pid>/stat's parent field), not
as wmrtrack remembers them."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from conftest import WMRTRACK

SIGNALS = [signal.SIGTERM, signal.SIGHUP, signal.SIGINT, signal.SIGKILL]


def children_of(pid: int) -> dict[int, str]:
    """pid -> command name of every live process whose parent is ``pid``."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # "pid (comm) state ppid ...": comm may hold spaces and parentheses
        comm, rest = stat[stat.index("(") + 1:stat.rindex(")")], stat[stat.rindex(")") + 2:].split()
        if int(rest[1]) == pid and rest[0] != "Z":
            out[int(entry.name)] = comm
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def wait_for(fn, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = fn()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError(f"no {what} within {timeout} s")


def stop_and_check(proc: subprocess.Popen, children: list[int], sig: signal.Signals) -> int | None:
    """Send ``sig`` to the command; every child gone within 10 s; the command's exit code
    (None after SIGKILL, whose code is the kernel's)."""
    os.kill(proc.pid, sig)
    rc = proc.wait(30)
    deadline = time.monotonic() + 10
    while any(alive(c) for c in children) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = [c for c in children if alive(c)]
    for c in left:
        os.kill(c, signal.SIGKILL)
    assert not left, f"{sig.name}: {len(left)} child(ren) left running: {left}"
    return None if sig == signal.SIGKILL else rc


@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_board_qemu_ends_its_qemu_however_it_is_stopped(qemu_image, sig):
    board = subprocess.Popen([str(WMRTRACK), "board", "--qemu", "--image", str(qemu_image)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        url = board.stdout.readline().strip()
        assert url.startswith("socket://"), board.stderr.read()
        qemu = wait_for(lambda: [p for p, name in children_of(board.pid).items() if name == "qemu-system-arm"], 10,
                        "QEMU child")
        rc = stop_and_check(board, qemu, sig)
        # a server stopped is a clean end (exit 0), whichever signal asked
        assert rc in (None, 0), (rc, board.stderr.read())
    finally:
        if board.poll() is None:
            board.kill()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_a_sweep_stopped_mid_run_ends_its_workers_at_once(sig):
    """A sweep of 40 runs in chunks of 5 on 2 workers, stopped while they compute: the
    workers are terminated, not waited for (their chunks take seconds each), and the
    command exits 128 + the signal's number."""
    sweep = subprocess.Popen([str(WMRTRACK), "sweep", "--scenario", "paper", "--runs", "40", "--chunk", "5",
                              "--workers", "2", "--duration", "20", "--quiet"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        workers = wait_for(lambda: list(children_of(sweep.pid)) if len(children_of(sweep.pid)) >= 2 else [], 60,
                           "two workers")
        time.sleep(0.5)                                  # busy with their first chunks
        t0 = time.monotonic()
        rc = stop_and_check(sweep, workers, sig)
        assert time.monotonic() - t0 < 10
        if rc is not None:
            assert rc == 128 + sig, (rc, sweep.stderr.read())
    finally:
        if sweep.poll() is None:
            sweep.kill()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_pil_stopped_mid_run_ends_its_qemu(qemu_image, sig):
    pil = subprocess.Popen([str(WMRTRACK), "pil", "--scenario", "paper", "--duration", "30", "--image",
                            str(qemu_image)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        qemu = wait_for(lambda: [p for p, name in children_of(pil.pid).items() if name == "qemu-system-arm"], 30,
                        "QEMU child")
        time.sleep(2.0)                                  # in the loop, steps going both ways
        rc = stop_and_check(pil, qemu, sig)
        if rc is not None:
            assert rc == 128 + sig, (rc, pil.stderr.read())
    finally:
        if pil.poll() is None:
            pil.kill()


#: run in a fresh interpreter, so that the workers fork from a small heap, not pytest's
_WHERE_BLOCKS_LIVE = """
import ctypes, json
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from wmrtrack.children import WorkerPool


class Mallinfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                     "fsmblks", "uordblks", "fordblks", "keepcost")]


def where_a_block_lives(nbytes):
    libc = ctypes.CDLL(None)
    libc.mallinfo2.restype = Mallinfo2
    before = libc.mallinfo2()
    block = np.ones(nbytes // 8)
    mapped = libc.mallinfo2().hblkhd - before.hblkhd
    del block
    return mapped, libc.mallinfo2().fordblks - before.fordblks


if __name__ == "__main__":
    out = {}
    for name, pool in (("kept", WorkerPool), ("plain", ProcessPoolExecutor)):
        with pool(max_workers=1) as ex:
            out[name] = ex.submit(where_a_block_lives, 48 << 20).result()
    print(json.dumps(out))
"""


def test_a_pools_workers_keep_the_memory_they_free(tmp_path):
    """A WorkerPool's worker takes a 48 MB block (a chunk's records are tens of MB) from
    its heap, and keeps it there when it is freed, for the next chunk; a plain process
    pool's worker, with glibc's defaults, maps such a block on its own and hands it back
    to the kernel when it is freed (the instrument sees what it is meant to). glibc's own
    account (mallinfo2(3)): the bytes mapped on their own while the block is held, and the
    bytes free in the heap once it is freed, each against before it (the heap's own
    bookkeeping moves either by kilobytes)."""
    import json
    import sys
    script = tmp_path / "where.py"
    script.write_text(_WHERE_BLOCKS_LIVE)
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)
    nbytes = 48 << 20
    mapped, freed = got["kept"]
    assert mapped < nbytes // 2 and freed > nbytes // 2, got
    mapped, freed = got["plain"]
    assert mapped >= nbytes and freed < nbytes // 2, got
