"""Faults that really execute on the target: the STM32F407 image on QEMU, running with
its motors on, takes a HardFault or an interrupt it has no handler for, made to happen
through QEMU's gdbstub; the handler must put the outputs to zero, leave its record,
reset the board, and the next boot must report both. QEMU models no TIM1: what the
image writes to it (and to the direction pins) is read from QEMU's log of accesses to
unmodelled peripherals (`-d unimp`), so the test sees the register writes themselves.
And what QEMU cannot model (the watchdog, RCC's reset flags), tested where it can be:
the reset flags' decoding against RM0090."""

import re
import struct
import subprocess
import time
from dataclasses import replace

import numpy as np
import pytest

from conftest import ROOT, require_tool
from wmrtrack.boards.gdb_remote import PC, GdbRemote
from wmrtrack.golden.controller import Mode
from wmrtrack.boards.pil import BoardController, Qemu
from wmrtrack.proto.messages import ENUM_MEMBERS
from wmrtrack.scenario import load_scenario

RESET = ENUM_MEMBERS["reset_cause"]
RECORD_FIELDS = ("magic", "exception", "exc_return", "pc", "lr", "xpsr", "cfsr", "hfsr", "bfar")
FAULT_MAGIC = 0x57A7FA17
FULL = 8400                                 # compare value of 100 % duty (arr 8399)
FRAME = {"x": np.float32(2.41), "y": np.float32(1.76), "theta": np.float32(0), "v": np.float32(0),
         "omega": np.float32(0)}


def symbols(elf):
    nm = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    return {m.group(2): int(m.group(1), 16) for m in re.finditer(r"^([0-9a-f]+) \w (\w+)$", nm, re.M)}


TIM1, GPIOE = "timer[1]", "GPIOE"
CCR1, CCR2, BDTR, BSRR = 0x34, 0x38, 0x44, 0x18
MOE = 1 << 15


class Writes:
    """The image's writes to unmodelled peripherals, from QEMU's -d unimp log."""

    def __init__(self, path):
        self.path, self.seen = path, 0

    def new(self) -> list[tuple[str, int, int]]:
        """(device, offset, value) of the writes logged since the last call; a line QEMU
        is still writing is left for the next call."""
        text = self.path.read_text()
        lines = text[:text.rfind("\n") + 1].splitlines()
        fresh, self.seen = lines[self.seen:], len(lines)
        return [(m.group(1), int(m.group(2), 16), int(m.group(3), 16)) for m in
                (re.match(r"(\S+): unimplemented device write \(size 4, offset (0x[0-9a-f]+), value (0x[0-9a-f]+)\)",
                          line) for line in fresh) if m]


def last(writes, device, offset):
    values = [v for d, o, v in writes if d == device and o == offset]
    return values[-1] if values else None


@pytest.fixture
def driving(qemu_image, tmp_path):
    """The image on QEMU with its gdbstub, RUN with both wheels at full duty (the
    standing robot far behind its reference, finite torque) in frames mode."""
    q = Qemu(qemu_image, gdb=True, trace=tmp_path / "unimp.log")
    q.writes = Writes(tmp_path / "unimp.log")
    link = q.connect()
    b = BoardController(link, timeout=5.0)
    assert b.hello().values["reset_cause"] == RESET["power_on"]
    b.streams()
    sc = load_scenario("paper")
    b.configure(replace(sc, controller=replace(sc.controller, tau_max=5.0)))
    assert b.start()[0]
    for k in range(3):
        out = b.step(k, FRAME)
    assert (out["pwmL"][0], out["pwmR"][0]) == (FULL, FULL) and out["mode"][0] == Mode.RUN
    b.link.recv(0.3, match=lambda m: False)      # (the writes of the last step reach the log)
    yield q, b, symbols(qemu_image)
    link.close(linger=False)
    q.stop()


def fault_and_stop_before_the_reset(q, sym, inject):
    """Stop the guest, let ``inject`` make the fault happen, run to the handler's reset
    request; the PWM as written to TIM1 (compare values, main output enable) and the
    record there; then let it reset."""
    g = GdbRemote("127.0.0.1", q.gdb_port)
    before = q.writes.new()
    assert (last(before, TIM1, CCR1), last(before, TIM1, CCR2)) == (FULL, FULL)
    assert last(before, TIM1, BDTR) & MOE
    g.break_at(sym["system_reset"])
    inject(g)
    assert g.cont(timeout=20.0).startswith("T05")          # stopped at the breakpoint
    handler = q.writes.new()
    deadline = time.monotonic() + 5.0                      # the log may lag on a busy machine
    while (last(handler, TIM1, BDTR) is None or last(handler, GPIOE, BSRR) is None) and time.monotonic() < deadline:
        time.sleep(0.05)
        handler += q.writes.new()
    assert not last(handler, TIM1, BDTR) & MOE, "the handler left TIM1's main output on"
    assert last(handler, GPIOE, BSRR) == (1 << 26) | (1 << 28), "direction pins not reset"
    pwm = (last(handler, TIM1, CCR1), last(handler, TIM1, CCR2))
    record = dict(zip(RECORD_FIELDS, struct.unpack("<9I", g.read(sym["fault_record"], 36))))
    g.clear_break(sym["system_reset"])
    g.detach()
    return pwm, record


def after_reset(b):
    """The HELLO and the error LOG of the boot after the reset; then the board is fresh
    (IDLE, outputs at rest) and reports the record only once."""
    hello = b.link.recv(5.0, match=lambda m: m.name == "HELLO")
    log = b.link.recv(2.0, match=lambda m: m.name == "LOG" and m.values["level"] == 3)
    assert hello is not None and log is not None, "no HELLO and error LOG after the reset"
    assert hello.values["input"] == ENUM_MEMBERS["input"]["sensors"]      # a boot: the defaults again
    b.streams()
    out = b.step(100, FRAME)
    assert out["mode"][0] == Mode.IDLE and (out["pwmL"][0], out["pwmR"][0]) == (0, 0)
    assert b.link.recv(0.3, match=lambda m: m.name == "LOG" and m.values["level"] == 3) is None
    return hello.values, log.values["text"]


def test_a_hardfault_zeroes_the_outputs_and_is_reported_after_the_reset(driving):
    """A jump to an address that cannot execute (a corrupted function pointer): the
    System region is never executable, so the fetch faults (MemManage IACCVIOL, which
    escalates to HardFault as MemManage is not enabled)."""
    q, b, sym = driving
    bad = 0xE0100000
    pwm, rec = fault_and_stop_before_the_reset(q, sym, lambda g: g.write_register(PC, bad))
    assert pwm == (0, 0), "the handler left the PWM on"
    assert rec["magic"] == FAULT_MAGIC and rec["exception"] == 3 and rec["pc"] == bad
    assert rec["cfsr"] & 0x1 and rec["hfsr"] & (1 << 30)     # IACCVIOL; HardFault FORCED
    hello, text = after_reset(b)
    assert hello["reset_cause"] == RESET["software"]
    assert (hello["fault_exception"], hello["fault_pc"]) == (3, bad)
    assert text.startswith(f"hardfault pc={bad:08x} ") and "cfsr=00000001 hfsr=40000000" in text


PEND_IRQ6 = """
    .syntax unified
    .thumb
    ldr r0, =0xE000E100     @ NVIC_ISER0: enable IRQ 6 (EXTI0), which has no handler
    movs r1, #(1 << 6)
    str r1, [r0]
    ldr r0, =0xE000E200     @ NVIC_ISPR0: and make it pending
    str r1, [r0]
    cpsie i                 @ the debugger may have stopped the guest in a masked section
1:  b 1b                    @ the interrupt preempts this loop
    .ltorg
"""


def test_an_interrupt_without_a_handler_zeroes_the_outputs_and_is_reported(driving, tmp_path):
    """The guest itself enables and pends IRQ 6 (QEMU ignores a debugger's writes to the
    NVIC, so a few instructions assembled here are loaded into free RAM and run)."""
    q, b, sym = driving
    (tmp_path / "pend.s").write_text(PEND_IRQ6)
    subprocess.run(["arm-none-eabi-as", "-mthumb", "-mcpu=cortex-m4", str(tmp_path / "pend.s"), "-o",
                    str(tmp_path / "pend.o")], check=True)
    subprocess.run(["arm-none-eabi-objcopy", "-O", "binary", str(tmp_path / "pend.o"), str(tmp_path / "pend.bin")],
                   check=True)
    code = (tmp_path / "pend.bin").read_bytes()
    at = (sym["_ebss"] + 0x107) & ~7       # the bottom of the stack section: never reached

    def inject(g):
        g.write(at, code)
        g.write_register(PC, at)

    pwm, rec = fault_and_stop_before_the_reset(q, sym, inject)
    assert pwm == (0, 0), "an unexpected interrupt left the PWM on"
    assert rec["magic"] == FAULT_MAGIC and rec["exception"] == 16 + 6
    assert at <= rec["pc"] < at + len(code)
    hello, text = after_reset(b)
    assert hello["reset_cause"] == RESET["software"] and text.startswith("irq 6 pc=")


# RCC_CSR flags (RM0090 7.3.21) as the hardware sets them for each kind of reset: every
# internal reset also pulls NRST (PINRSTF); a power-on also sets BORRSTF.
BOR, PIN, POR, SFT, IWDG, WWDG, LPWR = (1 << b for b in range(25, 32))
CSR_CASES = [
    (POR | BOR | PIN, "power_on"), (BOR | PIN, "brown_out"), (PIN, "pin"), (SFT | PIN, "software"),
    (IWDG | PIN, "watchdog"), (WWDG | PIN, "window_watchdog"), (LPWR | PIN, "low_power"), (0, "unknown"),
    (IWDG | SFT | PIN, "watchdog"),
]


def test_the_reset_flags_decode_as_rm0090_sets_them(tmp_path):
    """QEMU 7.2 does not model the STM32F405's RCC, IWDG or WWDG (`info mtree` lists them
    as unimplemented devices), so neither a watchdog reset nor a brown-out can happen
    there: the STM32F407 board's decoding of RCC_CSR is compiled for the host and run on
    the flag combinations the manual gives for each reset (a brown-out was once reported
    as "pin")."""
    require_tool("gcc")
    lines = "\n".join(f'    printf("%u\\n", (unsigned)reset_cause_from_csr({csr}u));' for csr, _ in CSR_CASES)
    (tmp_path / "t.c").write_text(f'#include <stdio.h>\n#include "reset_cause.h"\nint main(void)\n{{\n{lines}\n'
                                  "    return 0;\n}\n")
    exe = tmp_path / "t"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", f"-I{ROOT}/firmware/boards/family/stm32f4",
                    f"-I{ROOT}/firmware/proto", f"-I{ROOT}/firmware/core", str(tmp_path / "t.c"), "-o", str(exe)],
                   check=True)
    got = [int(x) for x in subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()]
    assert got == [RESET[name] for _, name in CSR_CASES]
