"""Child processes that never outlive wmrtrack: QEMU (`board --qemu`, `pil`) and the
worker pools (`sweep`, `report`).

- SIGTERM (a service manager, a CI time-out, `kill`) and SIGHUP (the terminal gone) end
  a command as Ctrl-C does: raised as :class:`Terminated`, a KeyboardInterrupt, in the
  main thread, so every ``finally`` and ``with`` that stops a child runs.
- A child started with :func:`die_with_parent` gets SIGTERM when wmrtrack dies however
  it dies, SIGKILL included (Linux's PR_SET_PDEATHSIG, prctl(2)), and exits at once if
  wmrtrack was already gone when it started.
- :class:`WorkerPool` is a ProcessPoolExecutor whose workers are started so, keep the
  memory they free for their next task, and are terminated, not waited for, when the
  pool is left by an exception.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor

PR_SET_PDEATHSIG = 1                     # <linux/prctl.h>


class Terminated(KeyboardInterrupt):
    """The command was asked to stop by SIGTERM or SIGHUP (``signum``)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def stop_on_termination() -> None:
    """SIGTERM and SIGHUP raise :class:`Terminated` (the CLI's main installs this)."""
    def stop(signum, frame):
        raise Terminated(signum)
    for s in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, stop)


def die_with_parent(parent: int) -> None:
    """In a new child (Popen's preexec_fn, a pool worker's initializer): SIGTERM when the
    process ``parent`` dies; exit now if it already has (the child was re-parented
    before it could ask). Without prctl (not Linux) nothing: the parent's clean-up alone
    then stops its children."""
    # a forked worker inherits the CLI's handlers: SIGTERM must end it, not raise
    # Terminated into its task (whose result it would then try to hand to a dead parent)
    try:
        for s in (signal.SIGTERM, signal.SIGHUP):
            signal.signal(s, signal.SIG_DFL)
    except ValueError:                       # forked from a thread: not Python's main thread
        pass
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        return
    if os.getppid() != parent:
        os._exit(1)


def child_options(cpu: int | None = None) -> dict:
    """subprocess.Popen's keyword arguments for a child that dies with this process; with
    ``cpu``, one whose threads all run on that CPU (its affinity, set before the exec, is
    inherited by every thread it starts)."""
    parent = os.getpid()

    def prepare():
        die_with_parent(parent)
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})
    return {"preexec_fn": prepare}


def one_cpu() -> int | None:
    """The CPU to keep a chatty multi-threaded child on (QEMU: its main loop and its vCPU
    hand each received byte to each other), away from the CPU the scheduler will keep this
    process on, or None where this process may run on one CPU only (nothing to choose)."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return cpus[-1] if len(cpus) >= 2 else None


#: glibc's mallopt(3) parameters, <malloc.h>
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
#: freed memory a worker keeps for its next chunk at most
KEPT_FREE_BYTES = 256 << 20


def keep_freed_memory(limit: int = KEPT_FREE_BYTES) -> bool:
    """Keep blocks up to ``limit`` bytes in this process's heap when they are freed, not
    mapped afresh for each allocation and handed back to the kernel (glibc's mallopt).
    A worker allocates a chunk's records, tens of MB, chunk after chunk; by default each
    is a new mapping whose pages fault in zeroed, 5 % of a `paper` chunk's time. False
    where this is not glibc (nothing changed)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None)
        return bool(libc.mallopt(M_MMAP_THRESHOLD, limit)) and bool(libc.mallopt(M_TRIM_THRESHOLD, limit))
    except (OSError, AttributeError):         # another C library: no mallopt
        return False


def _start_worker(parent: int) -> None:
    die_with_parent(parent)
    keep_freed_memory()


class WorkerPool(ProcessPoolExecutor):
    """A process pool whose workers die with this process and are terminated when the
    pool is left by an exception (Ctrl-C, SIGTERM, an error): a worker busy with a
    minute-long run is not waited for. Its workers keep the memory they free
    (keep_freed_memory)."""

    def __init__(self, max_workers: int | None = None):
        super().__init__(max_workers=max_workers, initializer=_start_worker, initargs=(os.getpid(),))

    def terminate(self) -> None:
        """Cancel what has not started, and end the workers now."""
        # the executor's own table of its worker processes (pid -> Process): stable in
        # CPython since 3.2, and the only list of them there is
        workers = list((getattr(self, "_processes", None) or {}).values())
        self.shutdown(wait=False, cancel_futures=True)
        for p in workers:
            if p.is_alive():
                p.terminate()
        for p in workers:
            p.join(5)

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self.terminate()
        return super().__exit__(exc_type, exc, tb)
