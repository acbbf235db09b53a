"""The trace parser of `pil --profile` on a hand-written QEMU log: whole TBs, a TB
rewound at an I/O access, a TB stopped before it ran, calls, returns and an interrupt;
the window's counts per function and per instruction address."""

from wmrtrack.boards.profiling import Symbols, profile_trace

# three functions: main 0x100..0x120, wmr_step 0x200..0x220, isr 0x300..0x310
SYMBOLS = Symbols([0x100, 0x200, 0x300], [0x120, 0x220, 0x310], ["main", "wmr_step", "isr"])


def tb(host, pc, n, name, log):
    """The in_asm block of a TB of n two-byte instructions at pc and its execution."""
    log.append("----------------")
    log.append(f"IN: {name}")
    log += [f"0x{pc + 2 * i:08x}:  4613       mov      r3, r2" for i in range(n)]
    log.append("")
    log.append(f"Trace 0: 0x{host:x} [00800408/{pc:08x}/00000110/ff020200] {name}")


def run_again(host, pc, name, log):
    log.append(f"Trace 0: 0x{host:x} [00800408/{pc:08x}/00000110/ff020200] {name}")


def test_counts_follow_the_log(tmp_path):
    log = []
    tb(0xA0, 0x100, 3, "main", log)                 # main: 3
    tb(0xB0, 0x200, 4, "wmr_step", log)             # call wmr_step: 4
    tb(0xC0, 0x300, 2, "isr", log)                  # an interrupt inside it: 2
    tb(0xD0, 0x208, 5, "wmr_step", log)             # back in wmr_step: 5, rewound at its third
    log.append("cpu_io_recompile: rewound execution of TB to 0000020c")   # 2 of them ran
    tb(0xE0, 0x20C, 1, "wmr_step", log)             # the I/O instruction alone: 1
    tb(0xF0, 0x106, 2, "main", log)                 # return to main: 2
    run_again(0xB0, 0x200, "wmr_step", log)         # second call: entered and stopped at once
    log.append("Stopped execution of TB chain before 0xb0 [00000200] wmr_step")
    run_again(0xB0, 0x200, "wmr_step", log)         # then run: 4
    run_again(0xF0, 0x106, "main", log)             # return: 2
    path = tmp_path / "qemu.log"
    path.write_text("\n".join(log) + "\n")
    p = profile_trace(path, SYMBOLS)
    assert p.self_counts == {"main": 3 + 2 + 2, "wmr_step": 4 + 2 + 1 + 4, "isr": 2}
    assert p.total == 20 and p.rewinds == 1 and p.stopped == 1
    assert p.step_calls == [4 + 2 + 2 + 1, 4]       # the interrupt inside counts to the call
    # the window: from the first call's entry to the last one's, one period
    assert p.periods == 1
    assert p.window == {"wmr_step": 4 + 2 + 1, "isr": 2, "main": 2}
    assert p.inclusive["wmr_step"] == 4 + 2 + 2 + 1
    # each address of the window: the rewound TB's 0x20c onwards taken back, 0x20c run
    # again alone; the stopped TB is after the last call's entry (outside the window)
    assert p.window_addresses == {0x200: 1, 0x202: 1, 0x204: 1, 0x206: 1, 0x300: 1, 0x302: 1,
                                  0x208: 1, 0x20A: 1, 0x20C: 1, 0x106: 1, 0x108: 1}
    assert sum(p.window_addresses.values()) == sum(p.window.values())
