"""The Cortex-M4's System Control Space on the virtual HIL: NVIC, SCB, SysTick, DWT's cycle
counter, CoreDebug's DEMCR and the FPU's control registers, after the ARMv7-M
Architecture Reference Manual (B3.2 SCB, B3.3 SysTick, B3.4 NVIC, C1.8 DWT, C1.6.5
DEMCR) and the Cortex-M4 Technical Reference Manual (4 priority bits on the STM32F4:
RM0090 10.1; 82 interrupt lines, table 61).

Interrupt lines are level-sensitive as a peripheral drives them: asserted, the
interrupt becomes pending; still asserted when its handler returns, pending again
(B3.4.1). PRIMASK is the core's (read by the run loop); priority grouping follows
AIRCR.PRIGROUP. Every register of these blocks that the model does not implement stops
the machine when accessed, so an image relying on one is caught, not misled.
"""

from __future__ import annotations

from .cpu import CORE_HZ, HARDFAULT, HFSR_FORCED, IRQ0, NMI, PENDSV, RESET, SVCALL, SYSTICK, Peripheral, Unmodelled

IRQ_LINES = 82                              # STM32F407 (RM0090 table 61)
PRIORITY_BITS = 4                           # implemented priority bits (7:4)
PRIORITY_MASK = (0xFF << (8 - PRIORITY_BITS)) & 0xFF
CPUID = 0x410FC241                          # ARM, Cortex-M4 (0xC24), r0p1
AIRCR_VECTKEY = 0x05FA
RCC_CSR_SFTRSTF, RCC_CSR_PINRSTF = 1 << 28, 1 << 26


def _merge(old: int, value: int, mask: int) -> int:
    return (old & ~mask) | (value & mask)


class Nvic:
    """Enable, pending, active and priority of every exception; which one to take."""

    def __init__(self, cpu):
        self.cpu = cpu
        self.reset()

    def reset(self) -> None:
        self.enabled: set[int] = set()          # IRQ numbers (0..81)
        self.pending: set[int] = set()          # exception numbers
        self.active: list[int] = []             # exception numbers, innermost last
        self.levels: set[int] = set()           # IRQ lines asserted now
        self.irq_priority = [0] * IRQ_LINES
        self.system_priority = {n: 0 for n in range(4, 16)}
        self.prigroup = 0

    # -- what the peripherals do
    def set_level(self, irq: int, high: bool) -> None:
        if high and irq not in self.levels:
            self.levels.add(irq)
            self.set_pending(IRQ0 + irq)
        elif not high:
            self.levels.discard(irq)

    def set_pending(self, exc: int) -> None:
        if exc not in self.pending:
            self.pending.add(exc)
            self.cpu.c.pending_any = 1
            if exc < IRQ0 or exc - IRQ0 in self.enabled:
                self.cpu.request_stop()

    # -- what the core does
    def group_priority(self, exc: int) -> int:
        if exc == RESET:
            return -3
        if exc == NMI:
            return -2
        if exc == HARDFAULT:
            return -1
        p = self.irq_priority[exc - IRQ0] if exc >= IRQ0 else self.system_priority.get(exc, 0)
        subbits = self.prigroup + 1                 # PRIGROUP n: bits n..0 are the subpriority
        return (p >> subbits) << subbits

    def _takeable(self, exc: int) -> bool:
        if exc >= IRQ0:
            return exc - IRQ0 in self.enabled
        return True

    def execution_priority(self) -> int:
        return min((self.group_priority(e) for e in self.active), default=256)

    def candidate(self) -> int | None:
        """The pending exception that would preempt now (PRIMASK aside), or None."""
        if len(self.pending) == 1:                      # (the common case, without sorting)
            (best,) = self.pending
            if not self._takeable(best):
                return None
        else:
            ready = [e for e in self.pending if self._takeable(e)]
            if not ready:
                return None
            # the highest group priority, then the lowest exception number (B1.5.4)
            best = min(ready, key=lambda e: (self.group_priority(e), e))
        if not self.active:
            return best
        return best if self.group_priority(best) < self.execution_priority() else None

    def entered(self, exc: int) -> None:
        self.pending.discard(exc)
        self.active.append(exc)

    def returned(self) -> None:
        if self.active:
            exc = self.active.pop()
            if exc >= IRQ0 and exc - IRQ0 in self.levels:
                self.pending.add(exc)

    @property
    def vectactive(self) -> int:
        return self.active[-1] if self.active else 0


class SysTick:
    """The 24-bit down-counter (B3.3): reload from RVR after reaching 0, COUNTFLAG and the
    interrupt on each 1 -> 0 step, the core clock (CLKSOURCE 1) or the core clock / 8."""

    def __init__(self, cpu, nvic: Nvic):
        self.cpu, self.nvic = cpu, nvic
        self.listeners = []                  # fn(cycle) at each wrap (the robot's period)
        self.reset()

    def reset(self) -> None:
        self.csr = 0
        self.rvr = 0
        self.value0, self.t0 = 0, 0          # the counter read value0 at cycle t0
        self.countflag = 0
        self._event = None

    @property
    def enabled(self) -> bool:
        return bool(self.csr & 1)

    def _divider(self) -> int:
        return 1 if self.csr & 4 else 8

    def value(self, now: int) -> int:
        if not self.enabled:
            return self.value0
        n = (now - self.t0) // self._divider()
        if n <= self.value0:
            return self.value0 - n
        return self.rvr - ((n - self.value0 - 1) % (self.rvr + 1)) if self.rvr else 0

    def _anchor(self, now: int, value: int) -> None:
        self.value0, self.t0 = value, now
        self.cpu.events.cancel(self._event)
        self._event = None
        if self.enabled:
            self._schedule(now)

    def _schedule(self, now: int) -> None:
        """The next 1 -> 0 step after ``now``."""
        div = self._divider()
        n = (now - self.t0) // div
        if self.value0 >= 1 and n < self.value0:
            tick = self.value0
        elif self.rvr == 0:
            return
        else:
            period = self.rvr + 1
            j = max(1, -(-(n - self.value0) // period))
            tick = self.value0 + j * period
            if tick <= n:
                tick += period
        self._event = self.cpu.events.at(self.t0 + tick * div, self._wrap)

    def _wrap(self, now: int) -> None:
        self._event = None
        self.countflag = 1
        for fn in self.listeners:
            fn(now)
        if self.csr & 2:
            self.nvic.set_pending(SYSTICK)
        self._schedule(now + 1)

    def read(self, offset: int, now: int) -> int:
        if offset == 0x0:
            v = self.csr | (self.countflag << 16)
            self.countflag = 0               # COUNTFLAG reads as 1 once per wrap
            return v
        if offset == 0x4:
            return self.rvr
        if offset == 0x8:
            return self.value(now)
        raise Unmodelled(0x10 + offset, "SysTick CALIB is not modelled")

    def write(self, offset: int, value: int, mask: int, now: int) -> None:
        if offset == 0x0:
            was = self.value(now)
            self.csr = _merge(self.csr, value, mask) & 0x7
            rcc = self.cpu.bus.rcc
            if self.csr & 1 and rcc is not None and rcc.hclk_hz() != CORE_HZ:
                raise Unmodelled(0x10, f"SysTick with the core at {rcc.hclk_hz() / 1e6:g} MHz: the HIL runs "
                                       f"the core at {CORE_HZ / 1e6:g} MHz (one instruction a cycle)")
            self._anchor(now, was)
        elif offset == 0x4:
            was = self.value(now)
            self.rvr = _merge(self.rvr, value, mask) & 0xFFFFFF
            self._anchor(now, was)
        elif offset == 0x8:
            self.countflag = 0               # any write clears the counter and COUNTFLAG
            self._anchor(now, 0)
        else:
            raise Unmodelled(0x10 + offset, "SysTick CALIB is read-only and not modelled")


class ScsBlock(Peripheral):
    """0xE000_E000 .. 0xE000_EFFF: ICTR, SysTick, NVIC, SCB, CoreDebug, STIR, FPU."""

    name = "SCS"
    base = 0xE000_E000
    size = 0x1000

    def __init__(self, scs: "SystemControl"):
        self.scs = scs

    def read(self, offset: int) -> int:
        return self.scs.read(offset)

    def write(self, offset: int, value: int, mask: int) -> None:
        self.scs.write(offset, value, mask)


class DwtBlock(Peripheral):
    """0xE000_1000: DWT_CTRL and DWT_CYCCNT (C1.8.6, C1.8.7); the comparators are not
    modelled."""

    name = "DWT"
    base = 0xE000_1000
    size = 0x1000

    def __init__(self, scs: "SystemControl"):
        self.scs = scs
        self.reset()

    def reset(self) -> None:
        self.ctrl = 0x4000_0000                # NUMCOMP = 4, CYCCNTENA = 0
        self.cyccnt0, self.t0 = 0, 0

    def counting(self) -> bool:
        return bool(self.ctrl & 1) and bool(self.scs.demcr & (1 << 24))

    def cyccnt(self, now: int) -> int:
        return (self.cyccnt0 + (now - self.t0 if self.counting() else 0)) & 0xFFFFFFFF

    def read(self, offset: int) -> int:
        if offset == 0x0:
            return self.ctrl
        if offset == 0x4:
            return self.cyccnt(self.scs.cpu.now)
        raise Unmodelled(offset, "this DWT register is not modelled")

    def write(self, offset: int, value: int, mask: int) -> None:
        now = self.scs.cpu.now
        if offset == 0x0:
            self.cyccnt0, self.t0 = self.cyccnt(now), now
            self.ctrl = _merge(self.ctrl, value, mask & 0x1) | 0x4000_0000
        elif offset == 0x4:
            self.cyccnt0, self.t0 = _merge(self.cyccnt(now), value, mask), now
        else:
            raise Unmodelled(offset, "this DWT register is not modelled")


class SystemControl:
    """The registers of the SCS and DWT blocks, and what they control."""

    def __init__(self, cpu):
        self.cpu = cpu
        self.nvic = Nvic(cpu)
        self.systick = SysTick(cpu, self.nvic)
        self.nocp_at: int | None = None       # a VFP instruction found with the FPU disabled
        self._vfp_gate = None
        cpu.bus.add(ScsBlock(self))
        self.dwt = cpu.bus.add(DwtBlock(self))
        self.reset()

    def reset(self) -> None:
        self.nvic.reset()
        self.systick.reset()
        self.dwt.reset()
        self.vtor = 0
        self.scr = 0
        self.ccr = 0x200                      # STKALIGN
        self.cfsr = self.hfsr = self.bfar = self.mmfar = 0
        self.cpacr = 0
        self.demcr = 0
        self.actlr = 0
        self.fpccr = 0xC000_0000              # ASPEN, LSPEN
        self.fpcar = self.fpdscr = 0
        self._set_vfp_gate()

    # -- faults
    def fault(self, cfsr_bits: int, bfar: int | None = None) -> None:
        """A configurable fault escalated to HardFault (its own handler not enabled)."""
        self.cfsr |= cfsr_bits
        if bfar is not None:
            self.bfar = bfar & 0xFFFFFFFF
        self.hfsr |= HFSR_FORCED

    # -- the FPU's enable (B3.2.20: CP10 and CP11 full or privileged access)
    @property
    def fpu_enabled(self) -> bool:
        cp10, cp11 = (self.cpacr >> 20) & 3, (self.cpacr >> 22) & 3
        return cp10 in (1, 3) and cp11 in (1, 3) and cp10 == cp11

    def _set_vfp_gate(self) -> None:
        """Unicorn's M4 runs VFP instructions whatever CPACR says; while this model's CPACR
        disables the FPU, a hook over the code finds the first one (a coprocessor 10/11
        instruction) and makes it a NOCP UsageFault (escalated to HardFault)."""
        from unicorn import UC_HOOK_CODE
        from .cpu import FLASH_BASE, FLASH_SIZE
        uc = self.cpu.uc
        if self.fpu_enabled and self._vfp_gate is not None:
            uc.hook_del(self._vfp_gate)
            self._vfp_gate = None
        elif not self.fpu_enabled and self._vfp_gate is None:
            self._vfp_gate = uc.hook_add(UC_HOOK_CODE, self._vfp_check, begin=FLASH_BASE,
                                         end=FLASH_BASE + FLASH_SIZE - 1)

    def _vfp_check(self, uc, address, size, user) -> None:
        if size != 4:
            return
        off = address - 0x0800_0000
        flash = self.cpu.flash
        hw1 = flash[off] | flash[off + 1] << 8
        hw2 = flash[off + 2] | flash[off + 3] << 8
        # Thumb-2 coprocessor and floating-point space: hw1 111x 11xx, coprocessor 101x
        if (hw1 & 0xEC00) == 0xEC00 and ((hw2 >> 9) & 0x7) == 0x5:
            self.nocp_at = address
            uc.emu_stop()

    # -- registers (offsets in 0xE000_E000)
    def read(self, off: int) -> int:
        cpu, nvic = self.cpu, self.nvic
        if off == 0x004:
            return (IRQ_LINES + 31) // 32 - 1                  # ICTR.INTLINESNUM
        if off == 0x008:
            return self.actlr
        if 0x010 <= off < 0x020:
            return self.systick.read(off - 0x010, cpu.now)
        if 0x100 <= off < 0x120 or 0x180 <= off < 0x1A0:      # ISER, ICER: the enable bits
            return self._bits(lambda i: i in nvic.enabled, (off & 0x1F) // 4)
        if 0x200 <= off < 0x220 or 0x280 <= off < 0x2A0:      # ISPR, ICPR: the pending bits
            return self._bits(lambda i: IRQ0 + i in nvic.pending, (off & 0x1F) // 4)
        if 0x300 <= off < 0x320:                               # IABR
            return self._bits(lambda i: IRQ0 + i in nvic.active, (off & 0x1F) // 4)
        if 0x400 <= off < 0x400 + IRQ_LINES:
            i = off - 0x400
            return sum(nvic.irq_priority[i + b] << (8 * b) for b in range(4) if i + b < IRQ_LINES)
        if off == 0xD00:
            return CPUID
        if off == 0xD04:                                       # ICSR
            pend = nvic.candidate() or 0
            return (nvic.vectactive | (min(pend, 0x1FF) << 12) | ((1 << 22) if any(e >= IRQ0 for e in nvic.pending) else 0)
                    | ((1 << 26) if SYSTICK in nvic.pending else 0) | ((1 << 28) if PENDSV in nvic.pending else 0))
        if off == 0xD08:
            return self.vtor
        if off == 0xD0C:
            return (0xFA05 << 16) | (nvic.prigroup << 8)
        if off == 0xD10:
            return self.scr
        if off == 0xD14:
            return self.ccr
        if 0xD18 <= off < 0xD24:
            base = 4 + (off - 0xD18)
            return sum(nvic.system_priority.get(base + b, 0) << (8 * b) for b in range(4))
        if off == 0xD24:                                       # SHCSR: the active and pending bits
            return ((1 << 11) if SYSTICK in nvic.active else 0) | ((1 << 7) if SVCALL in nvic.active else 0)
        if off == 0xD28:
            return self.cfsr
        if off == 0xD2C:
            return self.hfsr
        if off == 0xD34:
            return self.mmfar
        if off == 0xD38:
            return self.bfar
        if off == 0xD88:
            return self.cpacr
        if off == 0xDF0:
            return 0                                           # DHCSR: no debugger attached
        if off == 0xDFC:
            return self.demcr
        if off == 0xF34:
            return self.fpccr
        if off == 0xF38:
            return self.fpcar
        if off == 0xF3C:
            return self.fpdscr
        raise Unmodelled(off, "this System Control Space register is not modelled")

    @staticmethod
    def _bits(test, word: int) -> int:
        return sum(1 << b for b in range(32) if 32 * word + b < IRQ_LINES and test(32 * word + b))

    def write(self, off: int, value: int, mask: int) -> None:
        cpu, nvic = self.cpu, self.nvic
        value &= mask
        if off == 0x008:
            self.actlr = _merge(self.actlr, value, mask)
        elif 0x010 <= off < 0x020:
            self.systick.write(off - 0x010, value, mask, cpu.now)
        elif 0x100 <= off < 0x120 or 0x180 <= off < 0x1A0:
            word, setting = (off & 0x1F) // 4, off < 0x180
            for b in range(32):
                i = 32 * word + b
                if value >> b & 1 and i < IRQ_LINES:
                    (nvic.enabled.add if setting else nvic.enabled.discard)(i)
            if setting:
                cpu.request_stop()                             # an interrupt pending now may be taken
        elif 0x200 <= off < 0x220 or 0x280 <= off < 0x2A0:
            word, setting = (off & 0x1F) // 4, off < 0x280
            for b in range(32):
                i = 32 * word + b
                if value >> b & 1 and i < IRQ_LINES:
                    if setting:
                        nvic.set_pending(IRQ0 + i)
                    else:
                        nvic.pending.discard(IRQ0 + i)
                        if i in nvic.levels:                   # still asserted: pending again
                            nvic.pending.add(IRQ0 + i)
        elif 0x400 <= off < 0x400 + IRQ_LINES:
            i = off - 0x400
            for b in range(4):
                if mask >> (8 * b) & 0xFF and i + b < IRQ_LINES:
                    nvic.irq_priority[i + b] = (value >> (8 * b)) & PRIORITY_MASK
        elif off == 0xD04:                                     # ICSR
            if value & (1 << 26):
                nvic.set_pending(SYSTICK)
            if value & (1 << 25):
                nvic.pending.discard(SYSTICK)
            if value & (1 << 28):
                nvic.set_pending(PENDSV)
            if value & (1 << 27):
                nvic.pending.discard(PENDSV)
            if value & (1 << 31):
                nvic.set_pending(NMI)
        elif off == 0xD08:
            self.vtor = _merge(self.vtor, value, mask) & 0x3FFF_FE00
        elif off == 0xD0C:                                     # AIRCR, only with its key
            if mask & 0xFFFF0000 == 0xFFFF0000 and value >> 16 == AIRCR_VECTKEY:
                nvic.prigroup = (value >> 8) & 7
                if value & (1 << 2):                           # SYSRESETREQ
                    cpu.reset_request = RCC_CSR_SFTRSTF | RCC_CSR_PINRSTF
                    cpu.request_stop()
                if value & 3:
                    raise Unmodelled(off, "AIRCR VECTRESET / VECTCLRACTIVE (debug only) are not modelled")
        elif off == 0xD10:
            self.scr = _merge(self.scr, value, mask) & 0x16
        elif off == 0xD14:
            ccr = _merge(self.ccr, value, mask) & 0x31B
            if ccr & 0x18 or not ccr & 0x200:
                raise Unmodelled(off, "CCR: the division-by-zero and unaligned traps, and STKALIGN = 0, are not modelled")
            self.ccr = ccr
        elif 0xD18 <= off < 0xD24:
            base = 4 + (off - 0xD18)
            for b in range(4):
                if mask >> (8 * b) & 0xFF:
                    nvic.system_priority[base + b] = (value >> (8 * b)) & PRIORITY_MASK
        elif off == 0xD24:
            if value & (7 << 16):
                raise Unmodelled(off, "SHCSR: MemManage, BusFault and UsageFault handlers are not modelled "
                                      "(faults escalate to HardFault)")
        elif off == 0xD28:
            self.cfsr &= ~value                                # write 1 to clear
        elif off == 0xD2C:
            self.hfsr &= ~value
        elif off == 0xD34:
            self.mmfar = _merge(self.mmfar, value, mask)
        elif off == 0xD38:
            self.bfar = _merge(self.bfar, value, mask)
        elif off == 0xD88:
            self.cpacr = _merge(self.cpacr, value, mask) & 0x00F0_0000
            self._set_vfp_gate()
        elif off == 0xDFC:
            self.demcr = _merge(self.demcr, value, mask) & 0x010F_07F1
        elif off == 0xF00:                                     # STIR
            if (value & 0x1FF) < IRQ_LINES:
                nvic.set_pending(IRQ0 + (value & 0x1FF))
        elif off == 0xF34:
            self.fpccr = _merge(self.fpccr, value, mask)
        elif off == 0xF38:
            self.fpcar = _merge(self.fpcar, value, mask) & ~7
        elif off == 0xF3C:
            self.fpdscr = _merge(self.fpdscr, value, mask) & 0x07C0_0000
        else:
            raise Unmodelled(off, "this System Control Space register is not modelled")

