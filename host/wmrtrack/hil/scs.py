"""The Cortex-M4's System Control Space on the virtual HIL: NVIC, SCB, SysTick, DWT's cycle
counter, CoreDebug's DEMCR and the FPU's control registers, after the ARMv7-M
Architecture Reference Manual (B3.2 SCB, B3.3 SysTick, B3.4 NVIC, C1.8 DWT, C1.6.5
DEMCR) and the Cortex-M4 Technical Reference Manual (4 priority bits on the STM32F4:
RM0090 10.1; 82 interrupt lines, table 61).

Interrupt lines are level-sensitive as a peripheral drives them: asserted, the
interrupt becomes pending; still asserted when its handler returns, pending again
(B3.4.1). PRIMASK is the core's (read before an interrupt is taken); priority grouping
follows AIRCR.PRIGROUP. Every register of these blocks that the model does not implement
stops the machine when accessed, so an image relying on one is caught, not misled.

The NVIC's state and rules, and SysTick's and DWT's counters, are native
(host/csrc/hil_scs.c): the core takes interrupts and reads the counters without
leaving the emulator. The registers' writes and the SCB are here.
"""

from __future__ import annotations

from .bus import (CORE_HZ, FLASH_BASE, FLASH_SIZE, HFSR_FORCED, IRQ0, NMI, PENDSV, SVCALL, SYSTICK, Peripheral,
                  Unmodelled, load_native)

IRQ_LINES = 82                              # STM32F407 (RM0090 table 61)
PRIORITY_BITS = 4                           # implemented priority bits (7:4)
PRIORITY_MASK = (0xFF << (8 - PRIORITY_BITS)) & 0xFF
CPUID = 0x410FC241                          # ARM, Cortex-M4 (0xC24), r0p1
AIRCR_VECTKEY = 0x05FA
RCC_CSR_SFTRSTF, RCC_CSR_PINRSTF = 1 << 28, 1 << 26


def _merge(old: int, value: int, mask: int) -> int:
    return (old & ~mask) | (value & mask)


class Nvic:
    """Enable, pending, active and priority of every exception; which one to take. The
    state and the rules are native (host/csrc/hil_scs.c), so that the core takes an
    interrupt inside the emulation; this is the models' and the registers' view of them."""

    def __init__(self, cpu):
        self.cpu = cpu
        self.c = cpu.c
        self.lib = load_native().lib
        self.reset()

    def reset(self) -> None:
        self.lib.hil_nvic_reset(self.c)

    # -- what the peripherals do
    def set_level(self, irq: int, high: bool) -> None:
        self.lib.hil_nvic_set_level(self.c, irq, 1 if high else 0)

    def set_pending(self, exc: int) -> None:
        self.lib.hil_nvic_set_pending(self.c, exc)

    def clear_pending(self, exc: int) -> None:
        """ICPR and ICSR's PENDxxCLR: an IRQ whose line is still asserted pends again."""
        self.lib.hil_nvic_clear_pending(self.c, exc)

    # -- the registers
    def enable(self, irq: int) -> None:
        self.c.nvic.enabled[irq] = 1
        self.c.attention = 1                      # an interrupt pending now may be taken

    def disable(self, irq: int) -> None:
        self.c.nvic.enabled[irq] = 0

    def set_priority(self, exc: int, value: int) -> None:
        self.c.nvic.priority[exc] = value & PRIORITY_MASK
        self.c.attention = 1                      # (a raised priority may preempt now)

    def priority(self, exc: int) -> int:
        return self.c.nvic.priority[exc]

    @property
    def prigroup(self) -> int:
        return self.c.nvic.prigroup

    @prigroup.setter
    def prigroup(self, value: int) -> None:
        self.c.nvic.prigroup = value
        self.c.attention = 1

    # -- snapshots, for the registers and the tests
    @property
    def enabled(self) -> frozenset[int]:
        """The IRQ numbers enabled."""
        e = self.c.nvic.enabled
        return frozenset(i for i in range(IRQ_LINES) if e[i])

    @property
    def pending(self) -> frozenset[int]:
        """The exception numbers pending."""
        p = self.c.nvic.pending
        return frozenset(e for e in range(1, IRQ0 + IRQ_LINES) if p[e])

    @property
    def levels(self) -> frozenset[int]:
        """The IRQ lines asserted now."""
        lv = self.c.nvic.level
        return frozenset(i for i in range(IRQ_LINES) if lv[i])

    @property
    def active(self) -> list[int]:
        """The active exceptions, innermost last."""
        n = self.c.nvic
        return [n.active[i] for i in range(n.nactive)]

    # -- what the core does
    def group_priority(self, exc: int) -> int:
        return self.lib.hil_nvic_group_priority(self.c, exc)

    def candidate(self) -> int | None:
        """The pending exception that would preempt now (PRIMASK aside), or None."""
        return self.lib.hil_nvic_candidate(self.c) or None

    def entered(self, exc: int) -> None:
        self.lib.hil_nvic_entered(self.c, exc)

    def returned(self) -> None:
        self.lib.hil_nvic_returned(self.c)

    @property
    def vectactive(self) -> int:
        n = self.c.nvic
        return n.active[n.nactive - 1] if n.nactive else 0


class SysTick:
    """The 24-bit down-counter (B3.3): reload from RVR after reaching 0, COUNTFLAG and the
    interrupt on each 1 -> 0 step, the core clock (CLKSOURCE 1) or the core clock / 8.
    The counter's state and arithmetic are native (hil_scs.c: the core reads CVR without
    the host); the wrap is an event here, where the robot's period hangs on it."""

    def __init__(self, cpu, nvic: Nvic):
        self.cpu, self.nvic = cpu, nvic
        self.s = cpu.c.systick
        self.lib = nvic.lib
        self.listeners = []                  # fn(cycle) at each wrap (the robot's period)
        self._event = None
        self.reset()

    def reset(self) -> None:
        self.s.csr = self.s.rvr = self.s.value0 = self.s.countflag = 0
        self.s.t0 = 0
        self._event = None

    @property
    def csr(self) -> int:
        return self.s.csr

    @property
    def rvr(self) -> int:
        return self.s.rvr

    @property
    def enabled(self) -> bool:
        return bool(self.s.csr & 1)

    def value(self, now: int) -> int:
        return self.lib.hil_systick_value(self.cpu.c, now)

    def _anchor(self, now: int, value: int) -> None:
        self.s.value0, self.s.t0 = value, now
        self.cpu.events.cancel(self._event)
        self._event = None
        if self.enabled:
            self._schedule(now)

    def _schedule(self, now: int) -> None:
        """The next 1 -> 0 step after ``now``."""
        at = self.lib.hil_systick_next_wrap(self.cpu.c, now)
        if at < 1 << 62:
            self._event = self.cpu.events.at(at, self._wrap)

    def _wrap(self, now: int) -> None:
        self._event = None
        self.s.countflag = 1
        for fn in self.listeners:
            fn(now)
        if self.s.csr & 2:
            self.nvic.set_pending(SYSTICK)
        self._schedule(now + 1)

    def read(self, offset: int, now: int) -> int:
        if offset == 0x0:
            v = self.s.csr | (self.s.countflag << 16)
            self.s.countflag = 0             # COUNTFLAG reads as 1 once per wrap
            return v
        if offset == 0x4:
            return self.s.rvr
        if offset == 0x8:
            return self.value(now)
        raise Unmodelled(0x10 + offset, "SysTick CALIB is not modelled")

    def write(self, offset: int, value: int, mask: int, now: int) -> None:
        if offset == 0x0:
            was = self.value(now)
            self.s.csr = _merge(self.s.csr, value, mask) & 0x7
            rcc = self.cpu.bus.rcc
            if self.s.csr & 1 and rcc is not None and rcc.hclk_hz() != CORE_HZ:
                raise Unmodelled(0x10, f"SysTick with the core at {rcc.hclk_hz() / 1e6:g} MHz: the HIL runs "
                                       f"the core at {CORE_HZ / 1e6:g} MHz (one instruction a cycle)")
            self._anchor(now, was)
        elif offset == 0x4:
            was = self.value(now)
            self.s.rvr = _merge(self.s.rvr, value, mask) & 0xFFFFFF
            self._anchor(now, was)
        elif offset == 0x8:
            self.s.countflag = 0             # any write clears the counter and COUNTFLAG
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
    modelled. The counter is native (hil_scs.c: the core reads it without the host); it
    counts while CYCCNTENA and DEMCR.TRCENA are both set."""

    name = "DWT"
    base = 0xE000_1000
    size = 0x1000

    def __init__(self, scs: "SystemControl"):
        self.scs = scs
        self.d = scs.cpu.c.dwt
        self.reset()

    def reset(self) -> None:
        self.d.ctrl = 0x4000_0000                # NUMCOMP = 4, CYCCNTENA = 0
        self.d.cyccnt0, self.d.t0, self.d.counting = 0, 0, 0

    @property
    def ctrl(self) -> int:
        return self.d.ctrl

    def counting(self) -> bool:
        return bool(self.d.ctrl & 1) and bool(self.scs.demcr & (1 << 24))

    def cyccnt(self, now: int) -> int:
        return self.scs.lib.hil_dwt_cyccnt(self.scs.cpu.c, now)

    def recount(self, now: int) -> None:
        """CYCCNTENA or TRCENA changed: the count so far kept, counting from now as they say."""
        self.d.cyccnt0, self.d.t0 = self.cyccnt(now), now
        self.d.counting = 1 if self.counting() else 0

    def read(self, offset: int) -> int:
        if offset == 0x0:
            return self.d.ctrl
        if offset == 0x4:
            return self.cyccnt(self.scs.cpu.now)
        raise Unmodelled(offset, "this DWT register is not modelled")

    def write(self, offset: int, value: int, mask: int) -> None:
        now = self.scs.cpu.now
        if offset == 0x0:
            self.d.ctrl = _merge(self.d.ctrl, value, mask & 0x1) | 0x4000_0000
            self.recount(now)
        elif offset == 0x4:
            self.d.cyccnt0, self.d.t0 = _merge(self.cyccnt(now), value, mask), now
        else:
            raise Unmodelled(offset, "this DWT register is not modelled")


class SystemControl:
    """The registers of the SCS and DWT blocks, and what they control."""

    def __init__(self, cpu):
        self.cpu = cpu
        self.lib = load_native().lib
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
        self.demcr = 0
        self.dwt.reset()
        self.vtor = 0
        self.scr = 0
        self.ccr = 0x200                      # STKALIGN
        self.cfsr = self.hfsr = self.bfar = self.mmfar = 0
        self.cpacr = 0
        self.actlr = 0
        self.fpccr = 0xC000_0000              # ASPEN, LSPEN
        self.fpcar = self.fpdscr = 0
        self._set_vfp_gate()

    @property
    def vtor(self) -> int:
        return self.cpu.c.vtor

    @vtor.setter
    def vtor(self, value: int) -> None:
        self.cpu.c.vtor = value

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
            return self._bits(nvic.enabled.__contains__, (off & 0x1F) // 4)
        if 0x200 <= off < 0x220 or 0x280 <= off < 0x2A0:      # ISPR, ICPR: the pending bits
            pending = nvic.pending
            return self._bits(lambda i: IRQ0 + i in pending, (off & 0x1F) // 4)
        if 0x300 <= off < 0x320:                               # IABR
            active = nvic.active
            return self._bits(lambda i: IRQ0 + i in active, (off & 0x1F) // 4)
        if 0x400 <= off < 0x400 + IRQ_LINES:
            i = off - 0x400
            return sum(nvic.priority(IRQ0 + i + b) << (8 * b) for b in range(4) if i + b < IRQ_LINES)
        if off == 0xD00:
            return CPUID
        if off == 0xD04:                                       # ICSR
            pend, pending = nvic.candidate() or 0, nvic.pending
            return (nvic.vectactive | (min(pend, 0x1FF) << 12) | ((1 << 22) if any(e >= IRQ0 for e in pending) else 0)
                    | ((1 << 26) if SYSTICK in pending else 0) | ((1 << 28) if PENDSV in pending else 0))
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
            return sum(nvic.priority(base + b) << (8 * b) for b in range(4))
        if off == 0xD24:                                       # SHCSR: the active and pending bits
            active = nvic.active
            return ((1 << 11) if SYSTICK in active else 0) | ((1 << 7) if SVCALL in active else 0)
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
                    (nvic.enable if setting else nvic.disable)(i)
        elif 0x200 <= off < 0x220 or 0x280 <= off < 0x2A0:
            word, setting = (off & 0x1F) // 4, off < 0x280
            for b in range(32):
                i = 32 * word + b
                if value >> b & 1 and i < IRQ_LINES:
                    (nvic.set_pending if setting else nvic.clear_pending)(IRQ0 + i)
        elif 0x400 <= off < 0x400 + IRQ_LINES:
            i = off - 0x400
            for b in range(4):
                if mask >> (8 * b) & 0xFF and i + b < IRQ_LINES:
                    nvic.set_priority(IRQ0 + i + b, value >> (8 * b))
        elif off == 0xD04:                                     # ICSR
            if value & (1 << 26):
                nvic.set_pending(SYSTICK)
            if value & (1 << 25):
                nvic.clear_pending(SYSTICK)
            if value & (1 << 28):
                nvic.set_pending(PENDSV)
            if value & (1 << 27):
                nvic.clear_pending(PENDSV)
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
                    nvic.set_priority(base + b, value >> (8 * b))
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
            self.dwt.recount(cpu.now)                          # TRCENA gates DWT_CYCCNT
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

