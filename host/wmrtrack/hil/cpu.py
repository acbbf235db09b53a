"""The virtual HIL's Cortex-M4 core: unicorn's CPU, the STM32F407's memory map, the
System Control Space (NVIC, SCB, SysTick, DWT, FPU), exceptions, time and events.

Time: one instruction = one cycle of the 168 MHz core clock (as QEMU's ``-icount
shift=0`` in the PIL tests), kept in native code (host/csrc/hil_cpu.c) by a hook on
every instruction; a WFI sleep jumps the clock to the next event. Peripherals schedule
their events (a byte shifted out, a timer's wrap) on :class:`Events`; the run loop stops
the core exactly at the next one and fires it. An interrupt is taken inside the
emulation, by the native NVIC (host/csrc/hil_scs.c), before the first instruction at
which the core's priority and PRIMASK allow it (never inside an IT block: after it);
the run loop takes one that pends while the core is stopped.

Memory (RM0090 2.3, table 1): flash 1 MB at 0x0800_0000 aliased at 0 (BOOT0 = 0, the
vector table fetched from 0), SRAM 128 KB at 0x2000_0000 (kept across a reset, as the
silicon keeps it: the fault record survives), CCM 64 KB at 0x1000_0000; the peripheral
buses and the Private Peripheral Bus are MMIO with a model per register block
(:class:`Bus`). An access to a block no model covers stops the machine naming the
address, the instruction and its function (:class:`MachineStop`); an access where the
memory map has nothing is a bus fault taken as a HardFault (HFSR.FORCED, CFSR.PRECISERR
and BFAR), as the Cortex-M4 escalates a BusFault whose handler is not enabled.
"""

from __future__ import annotations

import contextlib
import ctypes
import signal
import struct
import threading
import weakref
from typing import Callable

from .bus import (CCM_BASE, CCM_SIZE, CFSR_BFARVALID, CFSR_NOCP, CFSR_PRECISERR, CFSR_UNDEFINSTR, CORE_HZ,
                  EXCP_DATA_ABORT, EXCP_PREFETCH_ABORT, EXCP_SWI, EXCP_UDEF, FLASH_BASE, FLASH_SIZE, HARDFAULT,
                  MMIO_WINDOWS, NEVER, NMI, SRAM_BASE, SRAM_SIZE, SVCALL, Bus, Events, MachineStop, Unmodelled,
                  _machine_numbers, _machines, load_native)
from . import timing
from .coverage import collect
from .image import Image
from .scs import SystemControl


def _outside(regions) -> list[tuple[int, int]]:
    """The inclusive address ranges of the 32-bit space outside ``regions`` (base, size)."""
    ranges, at = [], 0
    for base, size in sorted(regions):
        if base > at:
            ranges.append((at, base - 1))
        at = base + size
    if at <= 0xFFFF_FFFF:
        ranges.append((at, 0xFFFF_FFFF))
    return ranges


# ---- the core -----------------------------------------------------------------------------------

class Cpu:
    """The core running an :class:`Image` with the register blocks on ``bus``; the System
    Control Space's blocks are its own (scs.py). ``run(until)`` runs to that cycle."""

    def __init__(self, image: Image, bus: Bus):
        from unicorn import UC_ARCH_ARM, UC_HOOK_CODE, UC_HOOK_INTR, UC_HOOK_MEM_UNMAPPED, UC_MODE_THUMB, Uc
        from unicorn import UC_HOOK_MEM_WRITE_PROT, UC_PROT_EXEC, UC_PROT_READ, UC_PROT_WRITE
        from unicorn import arm_const as A
        from unicorn.unicorn_py3.unicorn import uc_hook_h, uclib

        self.A = A
        self.image, self.bus = image, bus
        self.native = load_native()
        ffi, lib = self.native.ffi, self.native.lib
        self.uc = uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB)
        # UC_MODE_MCLASS would give a Cortex-M33 whatever is asked (SPEC 13)
        uc.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M4)
        self.flash = bytearray(FLASH_SIZE)
        for addr, data in image.segments:
            if FLASH_BASE <= addr and addr + len(data) <= FLASH_BASE + FLASH_SIZE:
                self.flash[addr - FLASH_BASE:addr - FLASH_BASE + len(data)] = data
        # flash is read-only to the core (a store is a bus fault); its alias at 0 is the same bytes
        self._flash_buf = (ctypes.c_char * FLASH_SIZE).from_buffer(self.flash)
        for base in (0, FLASH_BASE):
            uc.mem_map_ptr(base, FLASH_SIZE, UC_PROT_READ | UC_PROT_EXEC, ctypes.addressof(self._flash_buf))
        # The RAMs, on the host's buffers (exception entry and return move their frames
        # there directly: hil_cpu.c). Mapped without execute: the image runs from flash,
        # and unicorn sends every store to an executable page through its check for
        # translated code there (a fetch from SRAM is a bus fault naming its address).
        # The CCM is on the D-bus alone, data and never code (RM0090 2.3.1).
        self.ram = {SRAM_BASE: bytearray(SRAM_SIZE), CCM_BASE: bytearray(CCM_SIZE)}
        self._ram_bufs = {}
        for base, buf in self.ram.items():
            self._ram_bufs[base] = cbuf = (ctypes.c_char * len(buf)).from_buffer(buf)
            uc.mem_map_ptr(base, len(buf), UC_PROT_READ | UC_PROT_WRITE, ctypes.addressof(cbuf))
        for addr, data in image.segments:
            if SRAM_BASE <= addr < SRAM_BASE + SRAM_SIZE:
                uc.mem_write(addr, data)          # (the startup code copies .data itself: this is what a loader leaves)
        # the MMIO windows, dispatched natively (hil_window_t) to _mmio_read / _mmio_write
        self.number = next(_machine_numbers)
        _machines[self.number] = weakref.ref(self)
        weakref.finalize(self, _machines.pop, self.number, None)
        self._windows = ffi.new("hil_window_t[]", len(MMIO_WINDOWS))
        self.c = c = ffi.new("hil_cpu_t *")
        c.native_at = NEVER
        self.natives: list = []                     # the models with a native part (the USARTs)
        callbacks = lib.hil_callbacks             # the functions' own addresses (hil_cpu.h)
        read_cb = ctypes.c_void_p(int(ffi.cast("uintptr_t", callbacks.mmio_read)))
        write_cb = ctypes.c_void_p(int(ffi.cast("uintptr_t", callbacks.mmio_write)))
        for i, (base, size) in enumerate(MMIO_WINDOWS):
            w = self._windows[i]
            w.machine, w.base, w.cpu = self.number, base, c
            user = ctypes.c_void_p(int(ffi.cast("uintptr_t", ffi.addressof(self._windows, i))))
            err = uclib.uc_mmio_map(uc._uch, base, size, read_cb, user,
                                    write_cb, user)
            if err:
                raise MachineStop(f"unicorn refused the MMIO window at {base:#010x} (error {err})")
        self._callback_error: BaseException | None = None
        self._blocks = bus.blocks                   # the Bus's own dict: models added later are seen

        # the native part: clock, coverage, exceptions, the NVIC and the counters

        def fn(name, ctype):
            p = ctypes.cast(getattr(uclib, name), ctypes.c_void_p).value
            return ffi.cast(ctype, p)
        api = c.api
        api.reg_read_batch = fn("uc_reg_read_batch", "int (*)(void *, const int *, void **, int)")
        api.reg_write_batch = fn("uc_reg_write_batch", "int (*)(void *, const int *, void *const *, int)")
        api.reg_write = fn("uc_reg_write", "int (*)(void *, int, const void *)")
        api.mem_read = fn("uc_mem_read", "int (*)(void *, uint64_t, void *, uint64_t)")
        api.mem_write = fn("uc_mem_write", "int (*)(void *, uint64_t, const void *, uint64_t)")
        api.emu_stop = fn("uc_emu_stop", "int (*)(void *)")
        regs = c.regs
        for i in range(13):
            regs.r[i] = getattr(A, f"UC_ARM_REG_R{i}")
        for i in range(16):
            regs.s[i] = getattr(A, f"UC_ARM_REG_S{i}")
        regs.sp, regs.lr, regs.pc = A.UC_ARM_REG_SP, A.UC_ARM_REG_LR, A.UC_ARM_REG_PC
        regs.xpsr, regs.control, regs.fpscr = A.UC_ARM_REG_XPSR, A.UC_ARM_REG_CONTROL, A.UC_ARM_REG_FPSCR
        self._code = ffi.from_buffer(self.flash)
        self.executed = bytearray(FLASH_SIZE // 2)
        self._executed = ffi.from_buffer(self.executed)
        c.code, c.code_base, c.code_size, c.executed = self._code, FLASH_BASE, FLASH_SIZE, self._executed
        self._ram_c = [ffi.from_buffer(buf) for buf in self.ram.values()]
        for i, (base, buf) in enumerate(self.ram.items()):
            c.ram[i], c.ram_base[i], c.ram_size[i] = self._ram_c[i], base, len(buf)
        self.cost = timing.cost_table(self.flash, FLASH_BASE, image.functions)
        self._cost = ffi.from_buffer(self.cost)
        c.cost, c.est_refill, c.est_exception = self._cost, timing.BRANCH_REFILL, timing.EXCEPTION_LATENCY
        collect(self.executed, image.digest)
        c.deadline = 1 << 62
        self._hooks = []
        user = ctypes.c_void_p(int(ffi.cast("uintptr_t", c)))
        for kind, callback in ((UC_HOOK_CODE, callbacks.code_hook), (UC_HOOK_INTR, callbacks.intr_hook)):
            hh = uc_hook_h()
            err = uclib.uc_hook_add(uc._uch, ctypes.byref(hh), kind, ctypes.c_void_p(int(ffi.cast("uintptr_t", callback))),
                                    user, ctypes.c_uint64(1), ctypes.c_uint64(0))
            if err:
                raise MachineStop(f"unicorn refused the native hook (error {err})")
            self._hooks.append(hh)
        # The bus errors, hooked everywhere but the RAMs: unicorn sends every store to a
        # page a memory hook covers through its slow path, and to an executable page
        # through its check for translated code as well (notdirty_write), which would
        # cost each store to the stack and .bss that; no RAM address is unmapped or
        # read-only, so nothing is lost.
        for begin, end in _outside(((CCM_BASE, CCM_SIZE), (SRAM_BASE, SRAM_SIZE))):
            uc.hook_add(UC_HOOK_MEM_UNMAPPED | UC_HOOK_MEM_WRITE_PROT, self._bus_error, begin=begin, end=end)

        self._uch = ffi.cast("void *", uc._uch.value)
        self._handle = uc._uch
        self._emu_start = uclib.uc_emu_start
        c.primask_reg = A.UC_ARM_REG_PRIMASK
        self.running = False
        self.starts = 0                              # starts of the emulator (`wmrtrack bench`)
        self.events = Events()
        self.sleeping = False
        self.stopped: str | None = None            # why the machine stopped for good (MachineStop text)
        self._bus_fault: tuple[int, str] | None = None
        self.reset_request: int | None = None      # RCC_CSR flags of a reset asked for (SYSRESETREQ, IWDG)
        self.on_reset: list[Callable[[], None]] = []
        self.scs = SystemControl(self)
        self.power_on()

    # ---- time ---------------------------------------------------------------------------
    @property
    def now(self) -> int:
        """Core cycles since power-on (in an MMIO callback: at the accessing instruction)."""
        return self.c.cycles

    @property
    def pc(self) -> int:
        """The instruction executing (in an MMIO callback), or the last one executed."""
        return self.c.pc

    def seconds(self) -> float:
        return self.c.cycles / CORE_HZ

    def where(self, pc: int | None = None) -> str:
        pc = self.c.pc if pc is None else pc
        return f"pc {pc:#010x} ({self.image.function_at(pc)})"

    # ---- reset --------------------------------------------------------------------------
    def power_on(self) -> None:
        self._reset_core()

    def _reset_core(self) -> None:
        """The core out of reset (ARMv7-M B1.5.5 TakeReset): SP and PC from the vector
        table at 0, thread mode, PRIMASK clear, the FPU disabled (CPACR 0)."""
        A, uc = self.A, self.uc
        sp, pc = struct.unpack("<II", bytes(self.flash[0:8]))
        for i in range(13):
            uc.reg_write(getattr(A, f"UC_ARM_REG_R{i}"), 0)
        uc.reg_write(A.UC_ARM_REG_CONTROL, 0)
        uc.reg_write(A.UC_ARM_REG_PRIMASK, 0)
        uc.reg_write(A.UC_ARM_REG_BASEPRI, 0)
        uc.reg_write(A.UC_ARM_REG_FAULTMASK, 0)
        uc.reg_write(A.UC_ARM_REG_XPSR, 1 << 24)
        uc.reg_write(A.UC_ARM_REG_SP, sp & ~3)
        uc.reg_write(A.UC_ARM_REG_LR, 0xFFFFFFFF)
        uc.reg_write(A.UC_ARM_REG_PC, pc & ~1)
        self.c.next_pc = pc & ~1
        self.sleeping = False
        self.c.stop_next = 0
        self.c.attention = 0

    def system_reset(self, csr_flags: int) -> None:
        """A system reset (SYSRESETREQ, the watchdog, a brown-out): every peripheral and the
        core back to reset, SRAM kept, the reset flags left in RCC_CSR."""
        self.events.clear()
        self.last_reset_flags = csr_flags
        for fn in self.on_reset:
            fn()
        for p in set(self.bus.blocks.values()):
            p.reset()
        self.scs.reset()
        if self.bus.rcc is not None:
            self.bus.rcc.csr |= csr_flags
        for n in self.natives:
            n.refresh()
        self._reset_core()

    # ---- MMIO ---------------------------------------------------------------------------
    # The hottest Python of a run (hundreds of accesses a period): one dict lookup for the
    # block, its clock gate, the model. A byte or halfword access reads the aligned word.
    def _unmapped(self, address: int) -> None:
        self._stop_machine(f"{address:#010x}: no register block here is modelled ({self.where()})")

    def _callback_failed(self, exc: BaseException) -> None:
        if self._callback_error is None:
            self._callback_error = exc
        self.c.stop_next = 1

    def _mmio_read(self, address: int, size: int) -> int:
        p = self._blocks.get(address & ~0x3FF)
        if p is None:
            self._unmapped(address)
            return 0
        if p.clock is not None and not self.bus.clocked(p):
            return 0
        try:
            value = p.read((address & ~3) - p.base)
        except Unmodelled as exc:
            self._stop_machine(f"read of {p.name} at {address:#010x} (offset {exc.offset:#x}): {exc.why} ({self.where()})")
            return 0
        if size == 4 and not address & 3:
            return value & 0xFFFF_FFFF
        return (value >> (8 * (address & 3))) & ((1 << (8 * size)) - 1)

    def _mmio_write(self, address: int, size: int, value: int) -> None:
        p = self._blocks.get(address & ~0x3FF)
        if p is None:
            self._unmapped(address)
            return
        if p.clock is not None and not self.bus.clocked(p):
            return
        if size == 4 and not address & 3:
            mask = 0xFFFF_FFFF
            value &= mask
        else:
            shift = 8 * (address & 3)
            mask = ((1 << (8 * size)) - 1) << shift
            value = (value << shift) & mask
        offset = (address & ~3) - p.base
        try:
            p.write(offset, value, mask)
        except Unmodelled as exc:
            self._stop_machine(f"write of {value:#x} to {p.name} at {address:#010x} (offset {exc.offset:#x}): "
                               f"{exc.why} ({self.where()})")
        if p.configures(offset):
            for n in self.natives:
                n.refresh()

    def _stop_machine(self, why: str) -> None:
        if self.stopped is None:
            self.stopped = why
        self.c.stop_next = 1

    def request_stop(self) -> None:
        """Stop before the next instruction (a model changed what the core should see
        now: an interrupt became pending, a reset was asked for). Never uc.emu_stop() from
        an MMIO callback: see hil_cpu.h's stop_next. Between runs (an event fired by the
        run loop, bytes from the host) there is nothing to stop: the loop looks at the
        interrupts and the reset request before it resumes the core, and a stop asked for
        then would only cost an empty start of the emulator."""
        if self.running:
            self.c.stop_next = 1

    def _bus_error(self, uc, access, address, size, value, user):
        from unicorn import UC_MEM_FETCH_UNMAPPED, UC_MEM_WRITE_PROT
        kind = {UC_MEM_FETCH_UNMAPPED: "fetch", UC_MEM_WRITE_PROT: "write to read-only memory"}.get(access, "access")
        self._bus_fault = (address, kind)
        return False

    # ---- running ------------------------------------------------------------------------
    def run(self, until: int) -> None:
        """Run to core cycle ``until`` (events fired, interrupts taken, sleep skipped).
        Raises MachineStop when the machine met what it does not model, and
        KeyboardInterrupt on Ctrl-C.

        Ctrl-C is deferred to this loop, between instructions: raised where the signal
        lands, inside a model's MMIO callback (most of a run's Python time), the binding's
        guard would stop the emulator from inside the callback, which re-executes
        instructions (hil_cpu.h, stop_next), and leave the machine in no state to go on."""
        try:
            self._run_interruptible(until)
        finally:
            for n in self.natives:                   # what the USARTs sent, to their far ends
                n.collect()

    def _run_interruptible(self, until: int) -> None:
        if self._interrupted is None:                # not inside a session's ctrl_c_deferred
            with self.ctrl_c_deferred():
                self._run_deferred(until)
            return
        self._run_deferred(until)

    def _run_deferred(self, until: int) -> None:
        self._run(until)
        if self._interrupted:
            self._interrupted.clear()
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def ctrl_c_deferred(self):
        """Ctrl-C deferred to the run loop (see :meth:`run`) for the whole block: a session
        that runs the machine in thousands of slices installs the handler once (Python's
        signal.signal costs about 20 us a call, more than a slice's own Python). Outside
        the main thread, or with a SIGINT handler of the caller's own, nothing changes."""
        if self._interrupted is not None or threading.current_thread() is not threading.main_thread() \
                or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
            yield
            return
        interrupted: list = []

        def defer(signum, frame):
            interrupted.append(signum)
            self.c.stop_next = 1                     # out of the emulator at the next instruction
        previous = signal.signal(signal.SIGINT, defer)
        self._interrupted = interrupted
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)
            self._interrupted = None
        if interrupted:                              # a Ctrl-C that no run took after it: now
            raise KeyboardInterrupt

    _interrupted: list | None = None

    def _run(self, until: int) -> None:
        c, lib = self.c, self.native.lib
        events, natives = self.events, self.natives
        while True:
            if self._interrupted:
                return
            if self.stopped is not None:
                raise MachineStop(self.stopped)
            for n in natives:                        # what the USARTs sent since the last look
                n.collect()
            lib.hil_native_fire(c)
            events.fire_due(c.cycles)
            if self.reset_request is not None:
                flags, self.reset_request = self.reset_request, None
                self.system_reset(flags)
                continue
            if c.cycles >= until:
                return
            exc = lib.hil_nvic_candidate(c)
            state = lib.hil_interrupt_state(c, self._uch, c.next_pc) if exc else 0
            if exc and (exc in (NMI, HARDFAULT) or not state & 1):
                if not self.sleeping and state & 2:
                    # inside an IT block: one more instruction, then look again
                    self._execute(c.next_pc, c.cycles + 1)
                    continue
                self.sleeping = False
                self._enter(exc, c.next_pc)
                continue
            nxt = min(events.next_time(), until)
            if self.sleeping:
                # through the native events (a byte may wake the core) to the next of the host's
                woken = exc or lib.hil_sleep(c, nxt)   # pending and enabled: WFI wakes, PRIMASK or not
                if woken:
                    self.sleeping = False
                    continue
                c.cycles = max(c.cycles, nxt)
                continue
            self._execute(c.next_pc, nxt)
            stop = c.stop
            if stop == lib.HIL_STOP_WFI:
                self.sleeping = True
            elif stop == lib.HIL_STOP_EXCEPTION:
                self._core_exception(c.intno, c.pc)
            elif stop == lib.HIL_STOP_UNSUPPORTED:
                self._stop_machine(f"an exception entry or return the model does not do (EXC_RETURN "
                                   f"{c.exc_return:#010x}, process stack?) ({self.where()})")

    def _execute(self, pc: int, deadline: int) -> None:
        c = self.c
        c.deadline = deadline
        c.stop = 0
        self.starts += 1
        self.running = True
        # unicorn's own uc_emu_start, without the binding's wrapper (a stop per event makes
        # this the hottest call of a run); what the wrapper does after it, done here: a
        # Python hook's exception (the binding keeps it) raised
        self.uc._hook_exception = None
        err = self._emu_start(self._handle, pc | 1, 0, 0, 0)
        self.running = False
        if self._callback_error is not None:
            exc, self._callback_error = self._callback_error, None
            raise exc
        if self.uc._hook_exception is not None:
            raise self.uc._hook_exception
        if err:
            self._emu_error(err)
        if self.scs.nocp_at is not None:          # a VFP instruction with the FPU off (CPACR)
            pc, self.scs.nocp_at = self.scs.nocp_at, None
            self.scs.fault(CFSR_NOCP)
            self._enter(HARDFAULT, pc)

    def _emu_error(self, err: int) -> None:
        from unicorn import UC_ERR_INSN_INVALID, UcError
        c = self.c
        if self.stopped is not None:
            return
        if self._bus_fault is not None:
            address, kind = self._bus_fault
            self._bus_fault = None
            self.scs.fault(CFSR_PRECISERR | CFSR_BFARVALID, bfar=address)
            self._enter(HARDFAULT, c.pc)
            return
        if err == UC_ERR_INSN_INVALID:              # UDF or no such encoding: UsageFault UNDEFINSTR
            self.scs.fault(CFSR_UNDEFINSTR)
            self._enter(HARDFAULT, c.pc)
            return
        self._stop_machine(f"unicorn stopped: {UcError(err)} ({self.where()})")

    def _core_exception(self, intno: int, pc: int) -> None:
        if intno == EXCP_UDEF:
            self.scs.fault(CFSR_UNDEFINSTR)
            self._enter(HARDFAULT, pc)
        elif intno in (EXCP_PREFETCH_ABORT, EXCP_DATA_ABORT):
            self.scs.fault(CFSR_PRECISERR)
            self._enter(HARDFAULT, pc)
        elif intno == EXCP_SWI:
            self.scs.nvic.set_pending(SVCALL)
        else:
            self._stop_machine(f"the core raised exception {intno} (unicorn's numbering), not modelled ({self.where(pc)})")

    def _enter(self, exc: int, return_address: int) -> None:
        """Take exception ``exc`` (the NVIC marks it active), or escalate: a fault during
        the entry (a stack outside memory) is a HardFault, during HardFault a lockup."""
        if self.native.lib.hil_exception_enter(self.c, self._uch, exc, return_address) != 0:
            if self.c.stop == self.native.lib.HIL_STOP_UNSUPPORTED:
                self._stop_machine(f"exception {exc} taken on the process stack: not modelled ({self.where()})")
                return
            if exc == HARDFAULT:
                self._stop_machine(f"lockup: the HardFault's own entry faulted (stack pointer outside memory?) "
                                   f"({self.where(return_address)})")
                return
            self.scs.fault(CFSR_PRECISERR)
            self._enter(HARDFAULT, return_address)
