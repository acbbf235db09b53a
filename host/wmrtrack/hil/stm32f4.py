"""The STM32F407's peripherals the robot uses, at register level, after the reference
manual RM0090 (rev 19): RCC (7.3), the flash interface's ACR (3.9), GPIO (8.4), TIM1
(17.4: PWM), TIM2 to TIM4 (18.4: counting, encoder interface 18.3.16), USART (30.6), I2C
(27.6), RNG (24.4) and the independent watchdog (19.4).

Each model keeps the registers as the manual lays them out, their reset values, which
bits software may write, and the behaviour the robot's firmware depends on; a register
or a mode a model does not cover raises :class:`~.cpu.Unmodelled`, which stops the
machine naming it. Time is the core's cycle count (168 MHz): a peripheral's own clock is
derived from the RCC model's clock tree (the prescalers the image programmed), so a
mis-set prescaler shows as a wrong baud rate or PWM frequency.

Zero-time simplification, stated once: an I2C transfer completes when the core next
looks at the peripheral's status (SR1 or SR2), not after its 22.5 us per byte at
400 kHz. The order of events the firmware sees is the bus's (a byte's ACK or NACK is
decided when it completes, with the ACK bit then in force; RxNE after a STOP request in
a one-byte read); its duration (about 0.4 ms for the 14-byte burst of each period) is
not in the HIL's cycle counts.
"""

from __future__ import annotations

from typing import Callable

from .bus import CORE_HZ, Peripheral, Unmodelled, load_native


def _merge(old: int, value: int, mask: int, writable: int = 0xFFFFFFFF) -> int:
    m = mask & writable
    return (old & ~m) | (value & m)


# ---- RCC ---------------------------------------------------------------------------------------

class Rcc(Peripheral):
    """Reset and clock control (RM0090 7.3): oscillators and the PLL with their ready
    flags, the clock switch (SWS follows SW once the source is ready), the bus
    prescalers, the peripheral clock enables (a block whose bit is clear reads 0), and
    CSR's reset flags (kept across a system reset, cleared by RMVF)."""

    name = "RCC"
    base = 0x4002_3800

    # reset values (7.3.1 .. 7.3.24)
    RESET = {0x00: 0x0000_0083, 0x04: 0x2400_3010, 0x08: 0, 0x0C: 0, 0x10: 0, 0x14: 0, 0x18: 0, 0x20: 0, 0x24: 0,
             0x30: 0x0010_0000, 0x34: 0, 0x38: 0, 0x40: 0, 0x44: 0, 0x50: 0x7E67_91FF, 0x54: 0x0000_00F1,
             0x58: 0x0000_0001, 0x60: 0x36FE_C9FF, 0x64: 0x0007_5F33, 0x70: 0, 0x80: 0, 0x84: 0x2000_3000}
    HSI_HZ, LSI_HZ = 16_000_000, 32_000

    def __init__(self, cpu, hse_hz: int = 8_000_000, hse_starts: bool = True, pll_locks: bool = True):
        self.cpu = cpu
        self.hse_hz, self.hse_starts, self.pll_locks = hse_hz, hse_starts, pll_locks
        self.csr = 0x0E00_0000            # power-on: PORRSTF, PINRSTF, BORRSTF (7.3.21)
        self.reset()

    def reset(self) -> None:
        self.regs = dict(self.RESET)
        self._pclk: dict[int, float] = {}                  # pclk_hz's, until the next write
        self.lsion = 0
        self.sws = 0                                       # the system clock in use: HSI out of reset

    def _settle(self) -> None:
        """The clock switch (7.3.3): SWS follows SW once the selected source is ready."""
        sw = self.regs[0x08] & 3
        ready = self._ready(self.regs[0x00])
        if {0: ready & 2, 1: ready & (1 << 17), 2: ready & (1 << 25)}.get(sw, 0):
            self.sws = sw

    def enabled(self, reg: int, bit: int) -> bool:
        return bool(self.regs[reg] >> bit & 1)

    # -- the clock tree
    def _ready(self, cr: int) -> int:
        r = 0
        if cr & 1:
            r |= 1 << 1                                    # HSIRDY
        if cr & (1 << 16) and self.hse_starts:
            r |= 1 << 17                                   # HSERDY
        pllsrc_hse = self.regs[0x04] >> 22 & 1
        if cr & (1 << 24) and self.pll_locks and (r & (1 << 17) if pllsrc_hse else r & (1 << 1)):
            r |= 1 << 25                                   # PLLRDY
        return r

    def pll_hz(self) -> float:
        p = self.regs[0x04]
        m, n, pdiv = p & 0x3F, p >> 6 & 0x1FF, 2 * ((p >> 16 & 3) + 1)
        src = self.hse_hz if p >> 22 & 1 else self.HSI_HZ
        return src / m * n / pdiv if m else 0.0

    def pll48_hz(self) -> float:
        p = self.regs[0x04]
        m, n, q = p & 0x3F, p >> 6 & 0x1FF, p >> 24 & 0xF
        src = self.hse_hz if p >> 22 & 1 else self.HSI_HZ
        return src / m * n / q if m and q else 0.0

    def sysclk_hz(self) -> float:
        return {0: self.HSI_HZ, 1: self.hse_hz, 2: self.pll_hz()}.get(self.sws, self.HSI_HZ)

    def hclk_hz(self) -> float:
        hpre = self.regs[0x08] >> 4 & 0xF
        return self.sysclk_hz() / ((2 << (hpre - 8)) if hpre >= 8 else 1) if hpre < 12 else \
            self.sysclk_hz() / (64 << (hpre - 12))

    def pclk_hz(self, bus: int) -> float:
        """APB1 (bus 1) or APB2 (bus 2) clock (kept until the next write: a USART asks for
        it at every byte)."""
        hz = self._pclk.get(bus)
        if hz is None:
            ppre = self.regs[0x08] >> (10 if bus == 1 else 13) & 7
            hz = self._pclk[bus] = self.hclk_hz() / ((2 << (ppre - 4)) if ppre >= 4 else 1)
        return hz

    def timer_hz(self, bus: int) -> float:
        """The timers' clock: PCLK, doubled when the APB prescaler is not 1 (7.2, figure 21)."""
        ppre = self.regs[0x08] >> (10 if bus == 1 else 13) & 7
        return self.pclk_hz(bus) * (2 if ppre >= 4 else 1)

    def core_cycles_per(self, hz: float) -> float:
        """Core cycles (the HIL's time base) per cycle of a clock at ``hz``."""
        return CORE_HZ / hz if hz > 0 else float("inf")

    def configures(self, offset: int) -> bool:
        return True                                        # clocks and enables: the native USARTs'

    # -- registers
    def read(self, off: int) -> int:
        if off == 0x00:
            cr = self.regs[0x00]
            return (cr & ~((1 << 1) | (1 << 17) | (1 << 25))) | self._ready(cr)
        if off == 0x08:
            return (self.regs[0x08] & ~0xC) | (self.sws << 2)
        if off == 0x74:
            return self.csr | self.lsion | ((1 << 1) if self.lsion else 0)
        if off in self.regs:
            return self.regs[off]
        raise Unmodelled(off, "this RCC register is not modelled")

    def write(self, off: int, value: int, mask: int) -> None:
        self._pclk.clear()
        if off == 0x00:
            # HSICAL and the ready flags are the hardware's
            self.regs[0x00] = _merge(self.regs[0x00], value, mask, 0x0F0D_00F9)
            if not self.regs[0x00] & 1 and self.sws == 0:
                self.regs[0x00] |= 1                       # HSI cannot stop while it clocks the system
            self._settle()
        elif off == 0x74:
            if value & mask & (1 << 24):                   # RMVF: clear the reset flags
                self.csr &= ~0xFE00_0000
            self.lsion = value & mask & 1
        elif off in (0x10, 0x14, 0x18, 0x20, 0x24):
            if value & mask:
                raise Unmodelled(off, "a peripheral reset through RCC is not modelled")
        elif off in self.regs:
            self.regs[off] = _merge(self.regs[off], value, mask, 0xFFFF_FFF3 if off == 0x08 else 0xFFFF_FFFF)
            self._settle()
        else:
            raise Unmodelled(off, "this RCC register is not modelled")


class FlashInterface(Peripheral):
    """The flash interface (RM0090 3.9): ACR (latency, caches, prefetch) is kept; erasing
    and programming are not modelled (the image only reads its flash)."""

    name = "FLASH"
    base = 0x4002_3C00

    def reset(self) -> None:
        self.acr = 0

    def __init__(self):
        self.reset()

    def read(self, off: int) -> int:
        if off == 0x00:
            return self.acr
        if off == 0x0C:
            return 0                                       # SR: not busy, no error
        if off == 0x10:
            return 0x8000_0000                             # CR: LOCK
        raise Unmodelled(off, "this flash interface register is not modelled")

    def write(self, off: int, value: int, mask: int) -> None:
        if off == 0x00:
            self.acr = _merge(self.acr, value, mask, 0x1F07)
        else:
            raise Unmodelled(off, "erasing or programming the flash is not modelled")


# ---- GPIO ---------------------------------------------------------------------------------------

class Gpio(Peripheral):
    """A GPIO port (RM0090 8.4): mode, output type, speed, pull, input and output data,
    BSRR (set wins over reset), the alternate-function selection. ``inputs[pin]`` is a
    function giving the level an external circuit drives (None: only the pull);
    ``on_output(pin, level)`` listeners see every change of an output pin's level."""

    RESETS = {"A": (0xA800_0000, 0x0C00_0000, 0x6400_0000), "B": (0x0000_0280, 0x0000_00C0, 0x0000_0100)}

    def __init__(self, port: str):
        self.port = port
        self.name = f"GPIO{port}"
        self.base = 0x4002_0000 + 0x400 * (ord(port) - ord("A"))
        self.clock = (0x30, ord(port) - ord("A"))          # RCC_AHB1ENR GPIOxEN
        self.inputs: dict[int, Callable[[], int]] = {}
        self.listeners: list[Callable[[int, int], None]] = []
        self.reset()

    def reset(self) -> None:
        self.moder, self.ospeedr, self.pupdr = self.RESETS.get(self.port, (0, 0, 0))
        self.otyper = 0
        self.odr = 0
        self.afr = 0                                        # AFRH:AFRL as one 64-bit value
        self.lckr = 0

    def configures(self, offset: int) -> bool:
        return offset in (0x00, 0x20, 0x24)                # MODER, AFRL, AFRH: a USART's pins

    def mode(self, pin: int) -> int:
        return self.moder >> (2 * pin) & 3                  # 0 input, 1 output, 2 alternate, 3 analog

    def af(self, pin: int) -> int | None:
        """The alternate function routed to ``pin``, or None when it is not in AF mode."""
        return self.afr >> (4 * pin) & 0xF if self.mode(pin) == 2 else None

    def level(self, pin: int) -> int:
        """The pin's level: what drives it (an output's ODR, open-drain wired-AND with the
        outside), else the outside, else the pull (pull-down or floating read 0)."""
        outside = self.inputs.get(pin)
        ext = outside() if outside is not None else None
        if self.mode(pin) == 1:
            own = self.odr >> pin & 1
            if self.otyper >> pin & 1:                      # open-drain: it can only pull low
                return own & (1 if ext is None else ext)
            return own
        if ext is not None:
            return ext
        return 1 if (self.pupdr >> (2 * pin) & 3) == 1 else 0

    def _set_odr(self, odr: int) -> None:
        changed, self.odr = self.odr ^ odr, odr & 0xFFFF
        for pin in range(16):
            if changed >> pin & 1:
                for fn in self.listeners:
                    fn(pin, odr >> pin & 1)

    def read(self, off: int) -> int:
        if off == 0x00:
            return self.moder
        if off == 0x04:
            return self.otyper
        if off == 0x08:
            return self.ospeedr
        if off == 0x0C:
            return self.pupdr
        if off == 0x10:
            return sum(self.level(p) << p for p in range(16))
        if off == 0x14:
            return self.odr
        if off == 0x18:
            return 0                                        # BSRR is write-only
        if off == 0x1C:
            return self.lckr
        if off == 0x20:
            return self.afr & 0xFFFFFFFF
        if off == 0x24:
            return self.afr >> 32
        raise Unmodelled(off, "this GPIO register is not modelled")

    def write(self, off: int, value: int, mask: int) -> None:
        if off == 0x00:
            self.moder = _merge(self.moder, value, mask)
        elif off == 0x04:
            self.otyper = _merge(self.otyper, value, mask, 0xFFFF)
        elif off == 0x08:
            self.ospeedr = _merge(self.ospeedr, value, mask)
        elif off == 0x0C:
            self.pupdr = _merge(self.pupdr, value, mask)
        elif off == 0x14:
            self._set_odr(_merge(self.odr, value, mask, 0xFFFF))
        elif off == 0x18:
            v = value & mask
            self._set_odr((self.odr & ~(v >> 16)) | (v & 0xFFFF))
        elif off == 0x20:
            self.afr = (self.afr & ~0xFFFFFFFF) | _merge(self.afr & 0xFFFFFFFF, value, mask)
        elif off == 0x24:
            self.afr = (self.afr & 0xFFFFFFFF) | (_merge(self.afr >> 32, value, mask) << 32)
        elif off == 0x1C:
            raise Unmodelled(off, "GPIO configuration locking (LCKR) is not modelled")
        else:
            raise Unmodelled(off, "this GPIO register is not modelled")


# ---- timers ----------------------------------------------------------------------------------------

class Timer(Peripheral):
    """TIM1 (advanced: RCR, BDTR) or TIM2..TIM4 (general purpose; TIM2's counter is 32
    bits), RM0090 17.4 and 18.4, in the modes the robot uses:

    - counting its clock (SMS = 0), up, modulo ARR + 1, the prescaler buffered until an
      update event (UG, or the counter's wrap);
    - encoder interface (SMS = 1, 2, 3: counting the edges of TI2, TI1, or both), the
      counter following ``encoder`` (a function giving the wheel's quadrature position in
      edges), up or down, modulo ARR + 1, only while CEN is set and the two input pins
      are routed to the timer (``inputs_routed``);
    - PWM mode 1 or 2 on channels 1..4, the compare values preloaded (OCxPE) until the
      next update event; an output is on when CCxE and (TIM1) BDTR.MOE are set.
    """

    def __init__(self, cpu, rcc: Rcc, number: int, base: int, apb: int, clock_bit: tuple[int, int], bits: int = 16):
        self.cpu, self.rcc = cpu, rcc
        self.number, self.name, self.base, self.apb, self.clock = number, f"TIM{number}", base, apb, clock_bit
        self.advanced = number in (1, 8)
        self.top = (1 << bits) - 1
        self.encoder: Callable[[], int] | None = None
        self.inputs_routed: Callable[[], bool] = lambda: True
        self.reset()

    def reset(self) -> None:
        self.cr1 = self.cr2 = self.smcr = self.dier = self.sr = 0
        self.ccmr = [0, 0]
        self.ccer = 0
        self.psc = self.psc_active = 0
        self.arr = self.top                                  # reset value: all ones
        self.rcr = self.bdtr = 0
        self.ccr = [0, 0, 0, 0]                              # preload
        self.ccr_shadow = [0, 0, 0, 0]
        self.ccr_written = [0, 0, 0, 0]                      # when each preload was written
        self.cnt0, self.t0 = 0, 0                            # counting mode: the counter read cnt0 at t0
        self.enc0, self.edges0 = 0, 0                        # encoder mode: cnt enc0 at position edges0
        self.last_update = 0

    # -- counting
    def _counts_per_cycle(self) -> float:
        return self.rcc.timer_hz(self.apb) / CORE_HZ / (self.psc_active + 1)

    def encoder_mode(self) -> int:
        return self.smcr & 7 if (self.smcr & 7) in (1, 2, 3) else 0

    def _edges(self) -> int:
        return self.encoder() if self.encoder is not None and self.inputs_routed() else self.edges0

    def cnt(self, now: int) -> int:
        if self.encoder_mode():
            if not self.cr1 & 1:
                return self.enc0
            delta = self._edges() - self.edges0
            if self.encoder_mode() != 3:
                delta = (self._edges() >> 1) - (self.edges0 >> 1)   # one input's edges: half the count
            if (self.ccer >> 1 & 1) ^ (self.ccer >> 5 & 1):         # one input inverted: counting reverses
                delta = -delta
            return (self.enc0 + delta) % (self.arr + 1)
        if not self.cr1 & 1:
            return self.cnt0
        return (self.cnt0 + int((now - self.t0) * self._counts_per_cycle())) % (self.arr + 1)

    def _anchor(self, now: int) -> None:
        if self.encoder_mode():
            self.enc0, self.edges0 = self.cnt(now), self._edges()
        else:
            self.cnt0, self.t0 = self.cnt(now), now

    def _update_event(self, now: int) -> None:
        """UEV: the preloaded prescaler and compare values take effect, the counter restarts."""
        self.psc_active = self.psc
        self.ccr_shadow = list(self.ccr)
        self.cnt0, self.t0 = 0, now
        self.last_update = now
        self.sr |= 1                                        # UIF

    def _next_update_after(self, t: int) -> int:
        """The first wrap of the free-running counter after core cycle t."""
        rate = self._counts_per_cycle()
        if not self.cr1 & 1 or rate <= 0:
            return 1 << 62
        period = (self.arr + 1) / rate
        k = int((t - self.t0 + (self.cnt0 / rate)) // period) + 1
        return int(self.t0 - self.cnt0 / rate + k * period)

    def compare(self, ch: int, now: int) -> int:
        """The compare value in force on channel ch (0-based) at ``now``."""
        preload = self.ccmr[ch // 2] >> (8 * (ch % 2) + 3) & 1
        if not preload or now >= self._next_update_after(self.ccr_written[ch]):
            return self.ccr[ch]
        return self.ccr_shadow[ch]

    def duty(self, ch: int, now: int) -> float:
        """The fraction of each PWM period the output of channel ch is active (0 when it
        is not a PWM output, disabled, or, TIM1, its main output is off)."""
        ocm = self.ccmr[ch // 2] >> (8 * (ch % 2) + 4) & 7
        enabled = self.ccer >> (4 * ch) & 1 and (not self.advanced or self.bdtr >> 15 & 1) and self.cr1 & 1
        if ocm not in (6, 7) or not enabled:
            return 0.0
        d = min(self.compare(ch, now), self.arr + 1) / (self.arr + 1)
        if ocm == 7:
            d = 1.0 - d
        if self.ccer >> (4 * ch + 1) & 1:                   # CCxP: active low
            d = 1.0 - d
        return d

    # -- registers
    def read(self, off: int) -> int:
        now = self.cpu.now
        if off == 0x00:
            direction = 0
            return self.cr1 | direction
        if off == 0x04:
            return self.cr2
        if off == 0x08:
            return self.smcr
        if off == 0x0C:
            return self.dier
        if off == 0x10:
            return self.sr
        if off == 0x14:
            return 0
        if off in (0x18, 0x1C):
            return self.ccmr[(off - 0x18) // 4]
        if off == 0x20:
            return self.ccer
        if off == 0x24:
            return self.cnt(now)
        if off == 0x28:
            return self.psc
        if off == 0x2C:
            return self.arr
        if off == 0x30 and self.advanced:
            return self.rcr
        if 0x34 <= off <= 0x40:
            return self.ccr[(off - 0x34) // 4]
        if off == 0x44 and self.advanced:
            return self.bdtr
        raise Unmodelled(off, f"this {self.name} register is not modelled")

    def write(self, off: int, value: int, mask: int) -> None:
        now = self.cpu.now
        if off == 0x00:
            self._anchor(now)
            cr1 = _merge(self.cr1, value, mask, 0x3FF)
            if cr1 & 0x70 & ~0x10:
                raise Unmodelled(off, f"{self.name}: center-aligned counting is not modelled")
            self.cr1 = cr1
            self._anchor(now)
        elif off == 0x04:
            self.cr2 = _merge(self.cr2, value, mask)
        elif off == 0x08:
            self._anchor(now)
            smcr = _merge(self.smcr, value, mask, 0xFFF7)
            if smcr & 7 in (4, 5, 6, 7):
                raise Unmodelled(off, f"{self.name}: slave mode {smcr & 7} is not modelled")
            self.smcr = smcr
            self._anchor(now)
        elif off == 0x0C:
            self.dier = _merge(self.dier, value, mask)
            if self.dier & 0x5F:
                raise Unmodelled(off, f"{self.name}: timer interrupts are not modelled")
        elif off == 0x10:
            self.sr &= value | ~mask                        # rc_w0
        elif off == 0x14:
            if value & mask & 1:                            # UG
                self._update_event(now)
                if self.encoder_mode():
                    self.enc0, self.edges0 = 0, self._edges()
        elif off in (0x18, 0x1C):
            self.ccmr[(off - 0x18) // 4] = _merge(self.ccmr[(off - 0x18) // 4], value, mask)
        elif off == 0x20:
            self._anchor(now)
            self.ccer = _merge(self.ccer, value, mask)
            self._anchor(now)
        elif off == 0x24:
            self._anchor(now)
            if self.encoder_mode():
                self.enc0 = _merge(self.enc0, value, mask, self.top)
            else:
                self.cnt0, self.t0 = _merge(self.cnt0, value, mask, self.top), now
        elif off == 0x28:
            self.psc = _merge(self.psc, value, mask, 0xFFFF)
        elif off == 0x2C:
            self._anchor(now)
            self.arr = _merge(self.arr, value, mask, self.top)
        elif off == 0x30 and self.advanced:
            self.rcr = _merge(self.rcr, value, mask, 0xFF)
        elif 0x34 <= off <= 0x40:
            ch = (off - 0x34) // 4
            if now >= self._next_update_after(self.ccr_written[ch]):
                self.ccr_shadow[ch] = self.ccr[ch]          # the update since the last write happened
            self.ccr[ch] = _merge(self.ccr[ch], value, mask, self.top)
            self.ccr_written[ch] = now
        elif off == 0x44 and self.advanced:
            self.bdtr = _merge(self.bdtr, value, mask)
        else:
            raise Unmodelled(off, f"this {self.name} register is not modelled")


# ---- USART --------------------------------------------------------------------------------------------

class Usart(Peripheral):
    """A USART (RM0090 30.6) in asynchronous 8N1/9N1 mode: transmit data register and
    shift register (TXE when the data register is free, TC when both are), receive with
    RXNE and overrun (ORE: the byte arriving while RXNE is set is lost), their
    interrupts on ``irq``, bytes at the baud rate BRR and the bus clock give. The far end
    is ``tx_sink(bytes)`` and ``receive(bytes)``, at ``line_baud``: a USART set to
    another rate (off by more than 2.5 %) exchanges nothing legible, and what it sends
    is counted in ``garbled``.

    The registers a byte touches (SR, DR, CR1) and the byte times are native
    (host/csrc/hil_usart.c: a byte and its interrupt cost no stop of the core); this
    model writes the configuration and refuses what is not modelled, and keeps the
    native part's view of the clock tree and the pins current (:meth:`refresh`, on every
    write to RCC or to a GPIO's mode or alternate function). What the USART sends is
    collected by :meth:`collect` (the run loop does, after every stop)."""

    SR_PE, SR_FE, SR_NF, SR_ORE, SR_IDLE, SR_RXNE, SR_TC, SR_TXE = (1 << b for b in range(8))

    def __init__(self, cpu, rcc: Rcc, number: int, base: int, apb: int, clock_bit, irq: int, line_baud: int):
        native = load_native()
        self.lib, self.ffi = native.lib, native.ffi
        self.cpu, self.rcc = cpu, rcc
        self.name, self.base, self.apb, self.clock, self.irq = f"USART{number}", base, apb, clock_bit, irq
        self.line_baud = line_baud
        c = cpu.c
        if c.nusarts >= self.lib.HIL_USARTS:
            raise ValueError(f"{self.name}: the native part has room for {self.lib.HIL_USARTS} USARTs")
        self.u = self.ffi.addressof(c.usart, c.nusarts)
        c.nusarts += 1
        self.u.base, self.u.irq, self.u.line_baud = base, irq, float(line_baud)
        self.tx_sink: Callable[[bytes], None] = lambda data: None
        self._backlog = bytearray()               # from the far end, beyond the native ring
        self._pins_routed: Callable[[], bool] = lambda: True
        cpu.natives.append(self)
        self.reset()

    def reset(self) -> None:
        self.lib.hil_usart_reset(self.cpu.c, self.u)
        self._backlog.clear()
        self.refresh()

    # -- what the native part takes from the rest of the machine
    @property
    def pins_routed(self) -> Callable[[], bool]:
        return self._pins_routed

    @pins_routed.setter
    def pins_routed(self, fn: Callable[[], bool]) -> None:
        self._pins_routed = fn
        self.refresh()

    def refresh(self) -> None:
        """The bus clock, the clock enable and the pins' routing, as the models have them now."""
        u = self.u
        u.pclk_hz = self.rcc.pclk_hz(self.apb)
        u.clocked = 1 if self.rcc.enabled(*self.clock) else 0
        u.routed = 1 if self._pins_routed() else 0
        self.lib.hil_native_reschedule(self.cpu.c)

    def collect(self) -> None:
        """Hand what was sent to the far end, and give the receiver what waits beyond its ring."""
        u = self.u
        if u.tx_len:
            data = bytes(self.ffi.buffer(u.tx_out, u.tx_len))
            u.tx_len = 0
            self.tx_sink(data)
        if u.tx_lost:
            raise RuntimeError(f"{self.name}: {u.tx_lost} bytes sent found no room in the native buffer "
                               f"(the HIL's fault, not the image's)")
        if self._backlog:
            self._take(self._backlog)

    # -- the state, for the machine and the tests
    @property
    def sr(self) -> int:
        return self.u.sr

    @property
    def cr1(self) -> int:
        return self.u.cr1

    @property
    def brr(self) -> int:
        return self.u.brr

    @property
    def garbled(self) -> int:
        return self.u.garbled

    @property
    def overruns(self) -> int:
        return self.u.overruns

    @property
    def overrun_events(self) -> int:
        return self.u.overrun_events

    # -- timing
    def baud(self) -> float:
        return self.lib.hil_usart_baud(self.u)

    def byte_cycles(self) -> int:
        return self.lib.hil_usart_byte_cycles(self.u)

    def legible(self) -> bool:
        """The far end understands this USART: its pins routed and its baud within 2.5 %."""
        return bool(self.lib.hil_usart_legible(self.u))

    # -- receiving
    def receive(self, data: bytes) -> None:
        """Bytes from the far end, arriving one byte time apart from now on."""
        if self._backlog:
            self._backlog += data
        else:
            self._take(bytearray(data))

    def _take(self, data: bytearray) -> None:
        n = self.lib.hil_usart_receive(self.cpu.c, self.u, bytes(data), len(data))
        self._backlog = bytearray(data[n:])

    # -- registers
    def read(self, off: int) -> int:
        value = self.ffi.new("uint32_t *")
        if self.lib.hil_usart_read(self.cpu.c, self.u, off, value):
            return value[0]
        raise Unmodelled(off, f"this {self.name} register is not modelled")

    def write(self, off: int, value: int, mask: int) -> None:
        u = self.u
        if self.lib.hil_usart_write(self.cpu.c, u, off, value & 0xFFFFFFFF, mask):
            return
        if off == 0x08:
            u.brr = _merge(u.brr, value, mask, 0xFFFF)
        elif off == 0x0C:
            raise Unmodelled(off, f"{self.name}: parity is not modelled")
        elif off == 0x10:
            cr2 = _merge(u.cr2, value, mask)
            if cr2 & (1 << 11):
                raise Unmodelled(off, f"{self.name}: synchronous mode is not modelled")
            u.cr2 = cr2
        elif off == 0x14:
            cr3 = _merge(u.cr3, value, mask)
            if cr3 & 0x40:
                raise Unmodelled(off, f"{self.name}: DMA for reception (DMAR) is not modelled")
            u.cr3 = cr3
            self.lib.hil_usart_dma_look(self.cpu.c)     # DMAT: a TXE asking is served now
        elif off == 0x18:
            u.gtpr = _merge(u.gtpr, value, mask)
        else:
            raise Unmodelled(off, f"this {self.name} register is not modelled")


# ---- DMA ------------------------------------------------------------------------------------------------

class Absent(Peripheral):
    """A block that reads 0 and ignores writes, as an emulator's unimplemented device
    (QEMU's DMA2): for the image's own detection of what the chip has."""

    def __init__(self, name: str, base: int):
        self.name, self.base = name, base

    def read(self, offset: int) -> int:
        return 0

    def write(self, offset: int, value: int, mask: int) -> None:
        pass


class Dma(Peripheral):
    """DMA2 (RM0090 10): the streams' registers, the interrupt flags (LISR/HISR, cleared
    through LIFCR/HIFCR) and each stream's interrupt; the transfers of the request the
    image uses, memory to USART1's data register on stream 7, channel 4, a byte each
    time the USART's TXE asks (its CR3 DMAT set), with HTIF, TCIF and EN cleared at the
    end. Native (host/csrc/hil_dma.c), as the USART it feeds; this is its face, which
    raises what the native part refuses: a stream enabled in a configuration or for a
    request that is not modelled."""

    def __init__(self, cpu, base: int = 0x4002_6400, clock_bit=(0x30, 22)):
        native = load_native()
        self.lib, self.ffi = native.lib, native.ffi
        self.cpu = cpu
        self.name, self.base, self.clock = "DMA2", base, clock_bit
        self.d = self.ffi.new("hil_dma_t *")
        self.d.base = base
        cpu.c.dma = self.d
        cpu.natives.append(self)
        self.reset()

    def reset(self) -> None:
        self.lib.hil_dma_reset(self.cpu.c, self.d)
        self.refresh()

    def refresh(self) -> None:
        """The clock enable, as RCC has it now."""
        rcc = getattr(getattr(self.cpu, "bus", None), "rcc", None)
        self.d.clocked = 1 if rcc is None or rcc.enabled(*self.clock) else 0

    def collect(self) -> None:
        """(What a stream moves goes to its peripheral natively.)"""

    def _refused(self, off: int) -> Unmodelled:
        why = {1: "this DMA register is not modelled",
               2: f"stream {self.d.refused_stream}: only stream 7, channel 4 to USART1's data register "
                  f"(USART1_TX) is modelled",
               3: f"stream {self.d.refused_stream}: only memory to peripheral, bytes, the memory address "
                  f"incremented, direct mode, single transfers, normal mode is modelled"}[self.d.refused]
        return Unmodelled(off, why)

    def read(self, off: int) -> int:
        value = self.ffi.new("uint32_t *")
        if not self.lib.hil_dma_read(self.cpu.c, self.d, off, value):
            raise self._refused(off)
        return value[0]

    def write(self, off: int, value: int, mask: int) -> None:
        if not self.lib.hil_dma_write(self.cpu.c, self.d, off, value & 0xFFFFFFFF, mask):
            raise self._refused(off)
        self.lib.hil_usart_dma_look(self.cpu.c)        # a stream just enabled serves a TXE asking


# ---- I2C -------------------------------------------------------------------------------------------------

class I2cBus:
    """The two wires and the devices on them (:meth:`attach`: the MPU-9150 and the AK8975
    behind it). A device may hold SDA low (``sda_held``, a transfer cut mid-byte) until
    it has seen ``sda_release_clocks`` more SCL pulses (the bus recovery's nine). The
    state is native (host/csrc/hil_i2c.c), where I2C1 reads it."""

    def __init__(self):
        native = load_native()
        self.lib = native.lib
        self.b = native.ffi.new("hil_i2c_bus_t *")
        self.devices: tuple = ()

    def attach(self, *devices) -> None:
        """Devices on the bus: an Mpu9150, an Ak8975 (one of each at most)."""
        for d in devices:
            kind = {0x68: "mpu", 0x0C: "ak"}.get(getattr(d, "address", None))
            if kind is None or getattr(self.b, kind) != load_native().ffi.NULL:
                raise ValueError(f"I2C bus: {d!r} is not a device this bus has room for (an MPU-9150, an AK8975)")
            setattr(self.b, kind, d.native)
        self.devices += devices

    sda_held = property(lambda self: bool(self.b.sda_held), lambda self, v: setattr(self.b, "sda_held", int(v)))
    sda_release_clocks = property(lambda self: self.b.sda_release_clocks,
                                  lambda self, v: setattr(self.b, "sda_release_clocks", int(v)))
    scl_pulses = property(lambda self: self.b.scl_pulses, lambda self, v: setattr(self.b, "scl_pulses", int(v)))

    def sda(self) -> int:
        return 0 if self.b.sda_held else 1

    def scl_edge(self, level: int) -> None:
        """SCL driven by a GPIO (recovery): a rising edge clocks a holding device."""
        self.lib.hil_i2c_scl_edge(self.b, 1 if level else 0)


class I2c(Peripheral):
    """I2C1 as master (RM0090 27.3.3, 27.6): START/SB, the address and ADDR or AF (NACK),
    ADDR cleared by reading SR1 then SR2, transmit with TxE/BTF, receive with RxNE/BTF and
    ACK/NACK per byte, STOP; SR2's MSL, BUSY (SDA or SCL held low: a START then waits) and
    TRA. A byte on the bus completes when the core next reads SR1 or SR2: reading DR
    starts the next one, which then takes the ACK bit as it is when the core looks again.
    The bus reaches the peripheral only through SCL and SDA pins routed to AF4
    (``routed``).

    The model is native (host/csrc/hil_i2c.c: the gyro's burst is most of a period's
    register accesses, none of them reaching Python); this is its face: the registers
    for the tests and for what the native part refuses, which it raises as Unmodelled,
    and the native part's view of the clock and the pins kept current (:meth:`refresh`,
    on every write to RCC or to a GPIO's mode or alternate function)."""

    SB, ADDR, BTF, STOPF, RXNE, TXE, BERR, ARLO, AF = 1, 2, 4, 16, 64, 128, 256, 512, 1024

    def __init__(self, cpu, bus: I2cBus, base: int = 0x4000_5400, clock_bit=(0x40, 21)):
        native = load_native()
        self.lib, self.ffi = native.lib, native.ffi
        self.cpu, self.bus = cpu, bus
        self.name, self.base, self.clock = "I2C1", base, clock_bit
        self.i = self.ffi.new("hil_i2c_t *")
        self.i.base, self.i.bus = base, bus.b
        self._routed: Callable[[], bool] = lambda: True
        if getattr(cpu, "c", None) is not None:
            cpu.c.i2c = self.i
            cpu.natives.append(self)
        self.reset()

    def reset(self) -> None:
        self.lib.hil_i2c_reset(self.i)
        self.refresh()

    @property
    def routed(self) -> Callable[[], bool]:
        return self._routed

    @routed.setter
    def routed(self, fn: Callable[[], bool]) -> None:
        self._routed = fn
        self.refresh()

    def refresh(self) -> None:
        """The clock enable and the pins' routing, as the models have them now."""
        rcc = getattr(getattr(self.cpu, "bus", None), "rcc", None)
        self.i.clocked = 1 if rcc is None or rcc.enabled(*self.clock) else 0
        self.i.routed = 1 if self._routed() else 0

    def collect(self) -> None:
        """(Nothing leaves I2C1 but through its registers.)"""

    _REFUSED = {1: "this I2C register is not modelled",
                2: "I2C: SMBus, PEC, general call and clock-stretching options are not modelled",
                3: "I2C interrupts and DMA are not modelled"}

    def read(self, off: int) -> int:
        value = self.ffi.new("uint32_t *")
        if not self.lib.hil_i2c_read(self.i, off, value):
            raise Unmodelled(off, self._REFUSED[self.i.refused])
        return value[0]

    def write(self, off: int, value: int, mask: int) -> None:
        if not self.lib.hil_i2c_write(self.i, off, value, mask):
            raise Unmodelled(off, self._REFUSED[self.i.refused])

    def scl_hz(self) -> float:
        """The SCL frequency CCR and the APB1 clock give (27.6.8), for the record."""
        ccr = self.i.ccr & 0xFFF
        if not ccr:
            return 0.0
        fast, duty = self.i.ccr >> 15 & 1, self.i.ccr >> 14 & 1
        pclk = self.cpu.bus.rcc.pclk_hz(1)
        return pclk / (ccr * (25 if duty else 3)) if fast else pclk / (2 * ccr)


# ---- RNG, IWDG --------------------------------------------------------------------------------------------

class Rng(Peripheral):
    """The random number generator (RM0090 24): with RNGEN and the 48 MHz PLL48CLK a new
    word is ready (DRDY) at each read of DR; no PLL48CLK is a clock error (CECS). The words
    come from ``source`` (the host's: a fresh one per boot)."""

    name = "RNG"
    base = 0x5006_0800
    clock = (0x34, 6)                                   # RCC_AHB2ENR RNGEN

    def __init__(self, rcc: Rcc, source: Callable[[], int]):
        self.rcc, self.source = rcc, source
        self.seed_error = False                 # a faulty noise source: SECS (24.3.2)
        self.reset()

    def reset(self) -> None:
        self.cr = 0

    def _clock_ok(self) -> bool:
        return bool(self.rcc.read(0x00) & (1 << 25)) and abs(self.rcc.pll48_hz() - 48e6) <= 1e6

    def read(self, off: int) -> int:
        if off == 0x00:
            return self.cr
        if off == 0x04:
            if not self.cr & 4:
                return 0
            if self.seed_error:
                return (1 << 2) | (1 << 6)                          # SECS and SEIS: no word
            return 1 if self._clock_ok() else (1 << 1) | (1 << 5)   # DRDY, or CECS and CEIS
        if off == 0x08:
            return self.source() & 0xFFFFFFFF if self.cr & 4 and self._clock_ok() and not self.seed_error else 0
        raise Unmodelled(off, "this RNG register is not modelled")

    def write(self, off: int, value: int, mask: int) -> None:
        if off == 0x00:
            self.cr = _merge(self.cr, value, mask, 0xC)
            if self.cr & 8:
                raise Unmodelled(off, "the RNG interrupt is not modelled")
        elif off == 0x04:
            pass                                            # CEIS/SEIS: rc_w0, never set while the clock is fine
        else:
            raise Unmodelled(off, "this RNG register is not modelled")


class Iwdg(Peripheral):
    """The independent watchdog (RM0090 19.4): 0xCCCC starts it (for good), 0xAAAA reloads
    the down-counter from RLR, 0x5555 opens PR and RLR for writing; at zero it resets
    the system with IWDGRSTF. Its clock is the LSI, nominally 32 kHz."""

    name = "IWDG"
    base = 0x4000_3000
    LSI_HZ = 32_000

    def __init__(self, cpu):
        self.cpu = cpu
        self.resets = 0
        self.reset()

    def reset(self) -> None:
        self.pr, self.rlr = 0, 0xFFF
        self.unlocked = False
        self.running = False
        self._event = None
        self.kicks = 0

    def timeout_cycles(self) -> int:
        return int((self.rlr + 1) * (4 << self.pr) * CORE_HZ / self.LSI_HZ)

    def _reload(self) -> None:
        self.cpu.events.cancel(self._event)
        self._event = self.cpu.events.at(self.cpu.now + self.timeout_cycles(), self._expire)

    def _expire(self, now: int) -> None:
        self._event = None
        self.resets += 1
        self.cpu.reset_request = 1 << 29 | 1 << 26          # IWDGRSTF (and the NRST pulse: PINRSTF)

    def read(self, off: int) -> int:
        if off == 0x04:
            return self.pr
        if off == 0x08:
            return self.rlr
        if off == 0x0C:
            return 0                                        # PVU, RVU: updates take no time here
        if off == 0x00:
            return 0
        raise Unmodelled(off, "this IWDG register is not modelled")

    def write(self, off: int, value: int, mask: int) -> None:
        v = value & mask & 0xFFFF
        if off == 0x00:
            self.unlocked = v == 0x5555
            if v == 0xCCCC:
                self.running = True
                self._reload()
            elif v == 0xAAAA:
                self.kicks += 1
                if self.running:
                    self._reload()
        elif off == 0x04:
            if self.unlocked:
                self.pr = v & 7
        elif off == 0x08:
            if self.unlocked:
                self.rlr = v & 0xFFF
        else:
            raise Unmodelled(off, "this IWDG register is not modelled")
