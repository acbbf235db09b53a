"""The virtual HIL's Cortex-M4 core taking exceptions, held to the ARMv7-M Architecture
Reference Manual with small programs written for the purpose (not the firmware):
B1.5.4 (which exception first: the higher priority, then the lower number), B1.5.6
(entry), B1.5.8 (return), B3.4.1 (an interrupt pended by software), B5.2.2 (CPS: PRIMASK
masks every configurable exception; CPSIE lets a waiting one in).

The native NVIC takes an exception inside the emulation, before the first instruction
at which it is takeable; these tests also count the emulator's starts, so that a stop
per interrupt (the cost the native NVIC removes) would fail them."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from conftest import require_tool

pytestmark = [pytest.mark.hil, pytest.mark.arm]

SRAM = 0x2000_0000
LOG = SRAM                                     # the programs' log: one word an event

# A vector table at 0x08000000 (seen at 0), then the code. `log` appends r2 to the log
# at r4 (r5 counts); each handler logs its own mark. IRQ0 and IRQ1 share a priority.
PENDING_TWO = r"""
    .syntax unified
    .thumb
    .section .text
    .word 0x20001000
    .word reset
    .rept 14
    .word fault
    .endr
    .word irq0
    .word irq1

    .thumb_func
reset:
    ldr r4, =0x20000000
    movs r5, #0
    ldr r0, =0xE000E100         @ NVIC_ISER0: IRQ0 and IRQ1 enabled
    movs r1, #3
    str r1, [r0]
    ldr r0, =0xE000E200         @ NVIC_ISPR0: both pend with one store
    str r1, [r0]
    movs r2, #0xA0              @ main goes on: after both handlers
    bl log
    cpsid i
    movs r1, #1
    str r1, [r0]                @ IRQ0 pends again, masked by PRIMASK
    movs r2, #0xA1
    bl log
    cpsie i                     @ IRQ0 is taken right after this
    movs r2, #0xA2
    bl log
done:
    b done

    .thumb_func
log:
    lsls r3, r5, #2
    str r2, [r4, r3]
    adds r5, r5, #1
    bx lr

    .thumb_func
irq0:
    push {lr}
    movs r2, #0x10
    bl log
    pop {pc}

    .thumb_func
irq1:
    push {lr}
    movs r2, #0x11
    bl log
    pop {pc}

    .thumb_func
fault:
    b fault
"""

# The same, IRQ1 given the higher priority (a lower value) in NVIC_IPR0, and IRQ0's handler
# pends IRQ1: IRQ1 preempts IRQ0's handler at the store, before its next instruction.
PREEMPTION = PENDING_TWO.replace(
    """    ldr r0, =0xE000E200         @ NVIC_ISPR0: both pend with one store
    str r1, [r0]""",
    """    ldr r0, =0xE000E400         @ NVIC_IPR0: IRQ0 0x40, IRQ1 0x20
    ldr r1, =0x00002040
    str r1, [r0]
    ldr r0, =0xE000E200
    movs r1, #1                 @ IRQ0 alone pends
    str r1, [r0]""").replace(
    """irq0:
    push {lr}
    movs r2, #0x10
    bl log
    pop {pc}""",
    """irq0:
    push {lr}
    movs r2, #0x10
    bl log
    ldr r1, =0xE000E200
    movs r3, #2
    str r3, [r1]                @ IRQ1 pends: it preempts here
    movs r2, #0x1F              @ IRQ0's handler after IRQ1's
    bl log
    pop {pc}""")


# An interrupt pended inside an IT block (B1.5.4 allows taking it there, with the IT state
# stacked; the HIL never does: it takes it after the block, as QEMU's unicorn cannot be
# trusted with the IT bits between its exceptions). The block's else-instruction must stay
# skipped: r2 keeps 0xB0. Taken inside the block with the IT state lost, the return
# would run the last `movne` unconditionally. (Unicorn runs no hook for a skipped
# instruction: the first hook after the store is the block's third instruction, past a
# skipped one, which is where an interrupt would be taken.)
IT_BLOCK = PENDING_TWO.replace(
    """    ldr r0, =0xE000E200         @ NVIC_ISPR0: both pend with one store
    str r1, [r0]
    movs r2, #0xA0              @ main goes on: after both handlers
    bl log""",
    """    ldr r0, =0xE000E200
    movs r1, #1
    movs r2, #0xB0
    cmp r1, #1
    itete eq
    streq r1, [r0]              @ IRQ0 pends inside the block
    movne r2, #0xBB             @ skipped (eq)
    moveq r3, #0                @ runs: the first hook after the store (the interrupt waits)
    movne r2, #0xBB             @ skipped
    bl log
    movs r2, #0xA0
    bl log""")


def _image(tmp_path: Path, source: str) -> Path:
    gcc = require_tool("arm-none-eabi-gcc")
    src, elf = tmp_path / "prog.S", tmp_path / "prog.elf"
    src.write_text(source)
    subprocess.run([gcc, "-mcpu=cortex-m4", "-mthumb", "-nostdlib", "-Wl,-Ttext=0x08000000", "-Wl,-e,reset",
                    "-o", str(elf), str(src)], check=True, capture_output=True, text=True)
    return elf


def _run(elf: Path, cycles: int = 2000):
    from wmrtrack.hil.bus import Bus
    from wmrtrack.hil.cpu import Cpu
    from wmrtrack.hil.image import Image
    cpu = Cpu(Image.load(elf), Bus())
    starts = []
    execute = cpu._execute

    def counted(pc, deadline):
        starts.append(pc)
        execute(pc, deadline)
    cpu._execute = counted
    cpu.run(cycles)
    words = cpu.uc.mem_read(LOG, 4 * 8)
    log = [int.from_bytes(words[i:i + 4], "little") for i in range(0, len(words), 4)]
    return cpu, [v for v in log if v], starts


def test_two_pending_at_once_lower_number_first_then_tail_chained_and_cpsie_lets_the_masked_one_in(tmp_path):
    cpu, log, starts = _run(_image(tmp_path, PENDING_TWO))
    # B1.5.4: equal priority, IRQ0 (exception 16) first; IRQ1 still pending at IRQ0's
    # return is taken before main's next instruction; the one pended behind PRIMASK waits
    # for CPSIE and is taken before the instruction after it
    assert log == [0x10, 0x11, 0xA0, 0xA1, 0x10, 0xA2]
    assert cpu.c.entries == 3                  # each taken inside the emulation
    assert len(starts) == 1                    # one start of the emulator for the whole program
    assert cpu.scs.nvic.active == [] and not cpu.scs.nvic.pending


def test_an_interrupt_pended_inside_an_it_block_is_taken_after_the_block_and_the_block_runs_as_written(tmp_path):
    cpu, log, starts = _run(_image(tmp_path, IT_BLOCK))
    assert log[:3] == [0x10, 0xB0, 0xA0]
    assert len(starts) == 1


def test_a_higher_priority_interrupt_pended_in_a_handler_preempts_it_at_once(tmp_path):
    cpu, log, starts = _run(_image(tmp_path, PREEMPTION))
    # IRQ1 runs inside IRQ0's handler, between its store and its next instruction; the
    # second time (after CPSIE) the same
    assert log == [0x10, 0x11, 0x1F, 0xA0, 0xA1, 0x10, 0x11, 0x1F]
    assert cpu.c.entries == 4 and len(starts) == 1


def test_the_counters_read_natively_are_the_registers_the_manual_describes():
    """SYST_CVR, SYST_RVR, SYST_CSR (COUNTFLAG once per wrap) and DWT_CYCCNT read through
    the native path (hil_scs_read, what the core's loads get) agree with the model's
    registers, driven as B3.3 and C1.8.7 describe."""
    from test_hil_models import FULL, Bench
    from wmrtrack.hil.bus import load_native
    from wmrtrack.hil.scs import SysTick
    lib, ffi = load_native().lib, load_native().ffi
    bench = Bench()
    st = SysTick(bench, bench.scs.nvic)
    st.write(0x4, 99, FULL, bench.now)             # RVR 99: 100 clocks a period
    st.write(0x8, 0, FULL, bench.now)
    st.write(0x0, 0b111, FULL, bench.now)          # ENABLE, TICKINT, core clock
    value = ffi.new("uint32_t *")

    def native(address, now):
        """The register as the core's load at cycle ``now`` gets it (the bench's clock is c.cycles)."""
        bench.now = now
        assert lib.hil_scs_read(bench.c, address, value) == 1
        return value[0]
    assert native(0xE000E014, 0) == 99
    assert native(0xE000E018, 1) == 99             # reloaded from RVR
    assert native(0xE000E018, 31) == 69
    bench.advance(100)                             # the wrap: COUNTFLAG
    assert native(0xE000E010, bench.now) >> 16 & 1 == 1
    assert native(0xE000E010, bench.now) >> 16 & 1 == 0
    # cycle 138: reloaded at 1 and at 101, 37 counts down since: 99 - 37
    assert native(0xE000E018, bench.now + 7) == st.read(0x8, bench.now) == 62
    assert lib.hil_scs_read(bench.c, 0xE000E01C, value) == 0   # CALIB: the host's model (unmodelled)
    # DWT_CYCCNT counts only with TRCENA and CYCCNTENA (C1.8.7, C1.6.5)
    bench.c.dwt.counting = 0
    bench.c.dwt.cyccnt0, bench.c.dwt.t0 = 5, 0
    assert native(0xE0001004, 1000) == 5
    bench.c.dwt.counting = 1
    assert native(0xE0001004, 1000) == 1005
    bench.c.dwt.cyccnt0 = 0xFFFF_FFF0
    assert native(0xE0001004, 0x20) == 0x10        # 32 bits, wrapping
