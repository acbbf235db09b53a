"""`wmrtrack board --hil`: the virtual HIL machine as a serial device on a new
pseudo-terminal (its path alone on the first line), paced to real time, with the
scenario's plant and sensors behind its pins from power-on. Every command that talks to
a board works against it unchanged: `hello`, `params`, `configure`, `run --input
sensors` (how a user rehearses the robot), `capture`, `pil` (frames mode)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from ..scenario import Scenario
from .cpu import CORE_HZ, MachineStop
from .session import Robot, check_scenario, machine_for


def serve_pty(sc: Scenario, image: Path, key: bytes | None = None, out=sys.stdout,
              stop_after: float | None = None) -> int:
    """Serve until interrupted (or ``stop_after`` seconds of wall time): exit 0, or 1 when
    the machine stopped on something it does not model (named on stderr)."""
    import fcntl
    import tty
    check_scenario(sc)
    machine = machine_for(sc, image, key)
    Robot(sc, machine, sc.seed, held=False, record=False)
    master, slave = os.openpty()
    tty.setraw(slave)                   # a serial line: no echo, no line editing, 8-bit clean
    fcntl.fcntl(master, fcntl.F_SETFL, fcntl.fcntl(master, fcntl.F_GETFL) | os.O_NONBLOCK)

    def to_host(data: bytes) -> None:
        try:
            os.write(master, data)
        except (BlockingIOError, OSError):
            pass                        # nobody reads and the line's buffer is full: a UART does not wait
    machine.set_link_out(to_host)
    print(os.ttyname(slave), file=out, flush=True)
    start = time.monotonic()
    try:
        while stop_after is None or time.monotonic() - start < stop_after:
            try:
                data = os.read(master, 65536)
            except (BlockingIOError, OSError):
                data = b""
            if data:
                machine.link_in(data)
            # the machine's clock follows the wall clock (a slower machine falls behind)
            target = int((time.monotonic() - start) * CORE_HZ)
            if machine.cpu.now < target:
                machine.cpu.run(min(target, machine.cpu.now + int(0.01 * CORE_HZ)))
            else:
                time.sleep(0.002)
    except MachineStop as exc:
        print(f"wmrtrack: the HIL machine stopped: {exc}", file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        pass
    finally:
        os.close(master)
        os.close(slave)
    return 0
