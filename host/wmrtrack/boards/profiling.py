"""Instructions per function of the firmware image, from QEMU's execution trace: the
profiling report of `wmrtrack pil --profile`.

QEMU runs the image with ``-d in_asm,exec,nochain,int``: every translation block (TB)
it compiles is logged with its guest instructions (``IN:``), and with ``nochain`` every
execution of a TB is logged (``Trace 0: HOSTPTR [cs_base/pc/flags/cflags] symbol``).
A TB is a straight run of instructions, so an execution is its whole instruction list,
with two exceptions the log names and this parser honours:

- ``cpu_io_recompile: rewound execution of TB to X``: an I/O access in the middle of
  the TB (QEMU's icount mode must end a TB there); the instructions before X ran, X
  itself runs again as the next (one-instruction) TB.
- ``Stopped execution of TB chain before HOSTPTR [pc]``: the TB was entered and left at
  once (an interrupt or the instruction budget), none of it ran.

Each executed instruction is attributed to the ELF function containing its address
(self counts). Inclusive counts follow a shadow call stack: a TB starting at a
function's entry is a call (or an exception entry, or a tail call), one landing inside
a function already on the stack is a return to it. The instrument is checked against
the image's own boot-time loop of known length (`time_known_loop`: 200 000
instructions), and the inclusive count of ``wmr_step`` against the firmware's own
counter (TIM2 counts one per instruction on QEMU) in every STEP_RESULT.

A function's own instructions are those of its body, and of every function the
compiler inlined into it. ``source_lines`` splits them by source line and by the
function each line belongs to (the ELF's line table, read with addr2line): where
wmr_step's own instructions go among the static functions of wmr.c inlined into it.
"""

from __future__ import annotations

import bisect
import re
import subprocess
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: QEMU's log items for a profile
QEMU_LOG_ITEMS = "in_asm,exec,nochain,int"
#: the image's loop of known length and its length (firmware/app/main.c)
CALIBRATION_FUNCTION, CALIBRATION_INSTRUCTIONS = "time_known_loop", 200_000
#: the core's step, whose calls are counted one by one
STEP_FUNCTION = "wmr_step"

_TRACE = re.compile(r"Trace \d+: (0x[0-9a-f]+) \[[0-9a-f]+/([0-9a-f]+)/[0-9a-f]+/([0-9a-f]+)\]")
_INSN = re.compile(r"(0x[0-9a-f]{8}):\s")
_REWOUND = re.compile(r"cpu_io_recompile: rewound execution of TB to ([0-9a-f]+)")
_STOPPED = re.compile(r"Stopped execution of TB chain before (0x[0-9a-f]+)")


class ProfileError(RuntimeError):
    """The trace or the ELF could not be read as a profile."""


@dataclass
class Symbols:
    """The ELF's functions: sorted start addresses, ends and names (Thumb bit cleared)."""
    starts: list[int]
    ends: list[int]
    names: list[str]

    @classmethod
    def from_elf(cls, elf: Path, nm: str = "arm-none-eabi-nm") -> "Symbols":
        try:
            out = subprocess.run([nm, "-S", "--defined-only", str(elf)], capture_output=True, text=True,
                                 check=True).stdout
        except (OSError, subprocess.CalledProcessError) as exc:
            raise ProfileError(f"cannot read the symbols of {elf} with {nm}: {exc}") from None
        rows = []
        for line in out.splitlines():
            parts = line.split()
            if len(parts) == 4 and parts[2] in "tTwW":
                start, size = int(parts[0], 16) & ~1, int(parts[1], 16)
                if size:
                    rows.append((start, start + size, parts[3]))
        rows.sort()
        return cls([r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows])

    def index(self, address: int) -> int:
        """The function containing ``address``, or -1."""
        i = bisect.bisect_right(self.starts, address) - 1
        return i if i >= 0 and address < self.ends[i] else -1

    def name(self, i: int) -> str:
        return self.names[i] if i >= 0 else "(outside any function)"


@dataclass
class Profile:
    """A trace's instruction counts: ``self_counts[name]`` over the whole trace,
    ``window`` the same between the first and the last call of wmr_step (``periods``
    of them: everything the CPU ran per period, interrupts included), ``inclusive`` per
    function over the window, ``step_calls`` each wmr_step call's inclusive count."""
    total: int = 0
    self_counts: Counter = field(default_factory=Counter)
    window: Counter = field(default_factory=Counter)
    inclusive: Counter = field(default_factory=Counter)
    periods: int = 0
    step_calls: list[int] = field(default_factory=list)
    rewinds: int = 0
    stopped: int = 0
    firmware_step_counts: list[int] = field(default_factory=list)
    #: each instruction address's executions in the window (the same window as ``window``)
    window_addresses: Counter = field(default_factory=Counter)
    #: (function, source function, file, line, executions in the window), from source_lines
    source: list[tuple[str, str, str, int, int]] = field(default_factory=list)

    @property
    def calibration(self) -> int:
        return self.self_counts.get(CALIBRATION_FUNCTION, 0)

    def per_period(self, counts: Counter) -> list[tuple[str, float]]:
        n = max(self.periods, 1)
        return sorted(((name, c / n) for name, c in counts.items()), key=lambda r: -r[1])

    def lines(self, top: int = 25) -> list[str]:
        out = []
        cal = self.calibration
        out.append(f"instrument: {CALIBRATION_FUNCTION} counted {cal} instructions in the trace "
                   f"(the image runs {CALIBRATION_INSTRUCTIONS} in its loop, plus its own entry and exit); "
                   f"{self.rewinds} I/O rewinds and {self.stopped} stopped TBs accounted")
        if self.step_calls:
            s = np.array(self.step_calls)
            line = f"{STEP_FUNCTION} per call (trace): min {s.min()} median {int(np.median(s))} max {s.max()}"
            if self.firmware_step_counts:
                f = np.array([c for c in self.firmware_step_counts if c])
                line += (f"; the firmware's own count (step and PWM, TIM2): median {int(np.median(f))}"
                         if f.size else "")
            out.append(line)
        if self.periods:
            per = sum(self.window.values()) / self.periods
            out.append(f"per period over {self.periods} periods: {per:.0f} instructions (everything the CPU ran: "
                       f"receive interrupts, ticks, decode, step, transmit)")
            out.append(f"{'function':32s} {'self/period':>12s} {'share':>7s} {'incl/period':>12s}")
            for name, c in self.per_period(self.window)[:top]:
                inc = self.inclusive.get(name, 0) / self.periods
                out.append(f"{name:32s} {c:12.1f} {100 * c / per:6.1f}% {inc:12.1f}")
        own = Counter()
        for fn, src, _, _, c in self.source:
            if fn == STEP_FUNCTION:
                own[src] += c
        if own and self.periods:
            out.append(f"{STEP_FUNCTION}'s own instructions by the source function they come from "
                       f"(inlined; the ELF's line table):")
            for src, c in own.most_common(top):
                out.append(f"  {src:30s} {c / self.periods:12.1f}")
        return out

    def write_csv(self, path: Path) -> None:
        """Every function: self and inclusive instructions per period, and over the whole
        trace (boot included); beside it (lines_csv), each source line's instructions per
        period in the window, by the function they run in (source_lines)."""
        n = max(self.periods, 1)
        names = sorted(set(self.self_counts) | set(self.window), key=lambda k: -self.window.get(k, 0))
        with open(path, "w") as f:
            f.write("function,self_per_period,inclusive_per_period,self_total\n")
            for name in names:
                f.write(f"{name},{self.window.get(name, 0) / n:.3f},{self.inclusive.get(name, 0) / n:.3f},"
                        f"{self.self_counts.get(name, 0)}\n")
        if self.source:
            with open(lines_csv(path), "w") as f:
                f.write("function,source_function,file,line,per_period\n")
                for fn, src, file, line, c in sorted(self.source, key=lambda r: -r[4]):
                    f.write(f"{fn},{src},{file},{line},{c / n:.3f}\n")


def lines_csv(path: Path) -> Path:
    """Where write_csv puts the source lines' counts beside the functions' CSV."""
    return path.with_name(path.stem + ".lines.csv")


def source_lines(profile: Profile, symbols: Symbols, elf: Path,
                 addr2line: str = "arm-none-eabi-addr2line") -> None:
    """Fill ``profile.source``: the window's instructions by (function of the ELF, the
    source function the line table names for the address, which is the inlined one
    where the compiler inlined, file, line)."""
    addresses = sorted(profile.window_addresses)
    if not addresses:
        return
    try:
        out = subprocess.run([addr2line, "-f", "-e", str(elf)], input="\n".join(f"{a:#x}" for a in addresses),
                             capture_output=True, text=True, check=True).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError) as exc:
        raise ProfileError(f"cannot read the line table of {elf} with {addr2line}: {exc}") from None
    if len(out) != 2 * len(addresses):
        raise ProfileError(f"{addr2line} gave {len(out)} lines for {len(addresses)} addresses of {elf}")
    rows = Counter()
    for i, a in enumerate(addresses):
        src, where = out[2 * i], out[2 * i + 1]
        file, _, line = where.rpartition(":")
        line = line.split()[0] if line else "0"         # "123 (discriminator 2)"
        rows[(symbols.name(symbols.index(a)), src, Path(file).name, int(line) if line.isdigit() else 0)] += \
            profile.window_addresses[a]
    profile.source = [(*k, c) for k, c in rows.items()]


def profile_trace(log: Path, symbols: Symbols) -> Profile:
    """Parse QEMU's log (QEMU_LOG_ITEMS) into a Profile; see the module's docstring."""
    prof = Profile()
    blocks: dict[int, list[int]] = {}      # host pointer of a translation -> its instruction addresses
    pending: list[int] | None = None       # the translation just logged, not yet executed
    reading = False
    step_fn = symbols.names.index(STEP_FUNCTION) if STEP_FUNCTION in symbols.names else -2
    stack: list[tuple[int, int]] = []      # (function, total instructions when it was entered)
    last: tuple[list[int], int] | None = None   # the previous TB's addresses and what it was counted
    first_mark = last_mark = None          # (self, inclusive, per address) at the first and last step entry
    incl = Counter()
    executed = Counter()                   # each instruction address's executions

    def account(addresses: list[int], sign: int) -> None:
        for i, c in Counter(symbols.index(a) for a in addresses).items():
            prof.self_counts[symbols.name(i)] += sign * c
        if sign > 0:
            executed.update(addresses)
        else:
            executed.subtract(addresses)
        n = sign * len(addresses)
        prof.total += n
        for i in {f for f, _ in stack}:
            incl[symbols.name(i)] += n

    with open(log, errors="replace") as fh:
        for line in fh:
            if reading:
                m = _INSN.match(line)
                if m:
                    pending.append(int(m.group(1), 16))
                    continue
                reading = False
            if line.startswith("IN:"):
                pending, reading = [], True
                continue
            if line.startswith("Trace"):
                m = _TRACE.match(line)
                if not m:
                    continue
                host, pc = int(m.group(1), 16), int(m.group(2), 16)
                if pending is not None and pending and pending[0] == pc:
                    blocks[host] = pending
                pending = None
                addresses = blocks.get(host)
                if addresses is None:
                    raise ProfileError(f"{log}: TB at {pc:#x} executed before its translation was logged")
                fn = symbols.index(pc)
                if fn >= 0 and pc == symbols.starts[fn]:
                    # a call, an exception entry or a tail call (a loop back to a
                    # function's first instruction is none of these)
                    called = not stack or stack[-1][0] != fn
                    if called:
                        stack.append((fn, prof.total))
                    if called and fn == step_fn:
                        mark = (Counter(prof.self_counts), Counter(incl), Counter(executed))
                        if first_mark is None:
                            first_mark = mark
                        else:
                            prof.periods += 1
                        last_mark = mark
                else:
                    # a return (or an exception return) to a function on the stack, or
                    # a jump within the one on top; unknown: the stack starts again
                    depth = next((d for d in range(len(stack) - 1, -1, -1) if stack[d][0] == fn), None)
                    if depth is None:
                        stack = [(fn, prof.total)]
                    else:
                        while len(stack) > depth + 1:
                            f, t0 = stack.pop()
                            if f == step_fn:
                                prof.step_calls.append(prof.total - t0)
                account(addresses, +1)
                last = (addresses, len(addresses))
                continue
            m = _REWOUND.match(line)
            if m and last is not None:
                addresses, _ = last
                x = int(m.group(1), 16)
                if x in addresses:
                    account(addresses[addresses.index(x):], -1)   # X onwards did not run
                    prof.rewinds += 1
                last = None
                continue
            m = _STOPPED.match(line)
            if m and last is not None:
                account(last[0], -1)
                prof.stopped += 1
                last = None
    if prof.periods:
        (s0, i0, a0), (s1, i1, a1) = first_mark, last_mark
        prof.window = Counter({k: v - s0.get(k, 0) for k, v in s1.items() if v != s0.get(k, 0)})
        prof.inclusive = Counter({k: v - i0.get(k, 0) for k, v in i1.items() if v != i0.get(k, 0)})
        prof.window_addresses = Counter({k: v - a0.get(k, 0) for k, v in a1.items() if v != a0.get(k, 0)})
    return prof
