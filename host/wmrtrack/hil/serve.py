"""`wmrtrack board --hil`: the virtual HIL machine as a serial device on a new
pseudo-terminal (its path alone on the first line), paced to real time, with the
scenario's plant and sensors behind its pins from power-on (the robot standing still
until its motors are first driven). Every command that talks to
a board works against it unchanged: `hello`, `params`, `configure`, `run --input
sensors` (how a user rehearses the robot), `capture`, `pil` (frames mode)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from ..scenario import Scenario
from .bus import CORE_HZ, MachineStop
from .session import Robot, check_scenario, machine_for


def serve_pty(sc: Scenario, image: Path, key: bytes | None = None, out=sys.stdout,
              stop_after: float | None = None) -> int:
    """Serve until interrupted (or ``stop_after`` seconds of wall time): exit 0, or 1 when
    the machine stopped on something it does not model (named on stderr)."""
    from ..boards.virtual_board import open_pty
    check_scenario(sc)
    machine = machine_for(sc, image, key)
    Robot(sc, machine, sc.seed, record=False, release_on_drive=True)

    def to_host(data: bytes) -> None:
        try:
            os.write(master, data)
        except (BlockingIOError, OSError):
            pass                        # nobody reads and the line's buffer is full: a UART does not wait
    master, slave = open_pty(out)
    machine.set_link_out(to_host)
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
