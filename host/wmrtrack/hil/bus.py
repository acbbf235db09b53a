"""What every part of the virtual HIL stands on: the STM32F407's memory map and the
ARMv7-M exception numbers, the core clock, the native part (wmrtrack._hil) with the
entry points through which its MMIO windows reach the register models, the event
queue, and the register blocks (:class:`Peripheral`) on the :class:`Bus` that
dispatches the accesses to them. The core itself is cpu.py; the models are scs.py,
stm32f4.py and devices.py."""

from __future__ import annotations

import heapq
import itertools
import weakref
from typing import Callable


CORE_HZ = 168_000_000
NEVER = (1 << 64) - 1                  # a native event that never comes (UINT64_MAX)
FLASH_BASE, FLASH_SIZE = 0x0800_0000, 1 << 20
SRAM_BASE, SRAM_SIZE = 0x2000_0000, 128 << 10
CCM_BASE, CCM_SIZE = 0x1000_0000, 64 << 10
#: the MMIO windows (page-aligned, as unicorn maps them): APB1, APB2, AHB1, AHB2 (RNG), PPB
MMIO_WINDOWS = ((0x4000_0000, 0x8000), (0x4001_0000, 0x8000), (0x4002_0000, 0x6_0000),
                (0x5006_0000, 0x1000), (0xE000_0000, 0x10_0000))

# exception numbers (ARMv7-M B1.5.2)
RESET, NMI, HARDFAULT, MEMMANAGE, BUSFAULT, USAGEFAULT, SVCALL, PENDSV, SYSTICK = 1, 2, 3, 4, 5, 6, 11, 14, 15
IRQ0 = 16
# unicorn's (QEMU's) exception numbers as the interrupt hook gets them
EXCP_UDEF, EXCP_SWI, EXCP_PREFETCH_ABORT, EXCP_DATA_ABORT, EXCP_BKPT = 1, 2, 3, 4, 7
# HardFault status (ARMv7-M B3.2.16) and the configurable fault status (B3.2.15)
HFSR_FORCED = 1 << 30
CFSR_PRECISERR, CFSR_BFARVALID = 1 << 9, 1 << 15
CFSR_UNDEFINSTR, CFSR_NOCP = 1 << 16, 1 << 19


class MachineStop(RuntimeError):
    """The machine met something it does not model (an unmodelled register, an
    exception the core cannot take): it stops, never guesses."""


class HilBuildError(RuntimeError):
    """The native part (wmrtrack._hil) is missing or stale."""


def load_native():
    """wmrtrack._hil, checked against its sources in the repository, with the register
    models' entry points (its extern "Python+C" functions) defined."""
    from ..native import load_extension
    native = load_extension("hil", "the virtual HIL's native part", HilBuildError)
    if not getattr(native, "_mmio_defined", False):
        _define_mmio_entries(native.ffi)
        native._mmio_defined = True
    return native


# The machines alive, by the number their MMIO windows carry (hil_window_t.machine).
_machines: dict[int, weakref.ref] = {}         # -> Cpu (cpu.py)
_machine_numbers = itertools.count(1)


def _define_mmio_entries(ffi) -> None:
    """hil_mmio_read / _write (host/csrc/hil_cpu.c) land here, with the absolute address.
    Whatever a model raises is kept and re-raised out of the run (Cpu._execute), never
    from inside the emulator."""

    @ffi.def_extern()
    def hil_host_mmio_read(machine, address, size):
        cpu = _machines[machine]()
        try:
            return cpu._mmio_read(address, size)
        except BaseException as exc:              # noqa: B902 (kept and raised by _execute)
            cpu._callback_failed(exc)
            return 0

    @ffi.def_extern()
    def hil_host_mmio_write(machine, address, size, value):
        cpu = _machines[machine]()
        try:
            cpu._mmio_write(address, size, value)
        except BaseException as exc:              # noqa: B902
            cpu._callback_failed(exc)


# ---- events ---------------------------------------------------------------------------------

class Events:
    """Callbacks at given times (core cycles): a heap, cancellable by handle."""

    def __init__(self):
        self._heap: list[tuple[int, int, Callable[[int], None]]] = []
        self._seq = itertools.count()
        self._cancelled: set[int] = set()

    def at(self, when: int, fn: Callable[[int], None]) -> int:
        seq = next(self._seq)
        heapq.heappush(self._heap, (int(when), seq, fn))
        return seq

    def cancel(self, handle: int | None) -> None:
        if handle is not None:
            self._cancelled.add(handle)

    def next_time(self) -> int:
        while self._heap and self._heap[0][1] in self._cancelled:
            self._cancelled.discard(heapq.heappop(self._heap)[1])
        return self._heap[0][0] if self._heap else 1 << 62

    def fire_due(self, now: int) -> None:
        while self.next_time() <= now:
            _, _, fn = heapq.heappop(self._heap)
            fn(now)

    def clear(self) -> None:
        self._heap.clear()
        self._cancelled.clear()


# ---- the MMIO bus ------------------------------------------------------------------------------

class Peripheral:
    """A register block: ``read(offset)`` of the 32-bit register at the aligned offset,
    ``write(offset, value, mask)`` with the bytes the access wrote set in ``mask`` (a
    byte or halfword store: the value is already shifted into place). A block whose
    RCC enable bit is clear reads 0 and ignores writes (RM0090 7.3.10: its clock is
    stopped); ``clock`` names that bit (None: always clocked)."""

    name = "?"
    base = 0
    size = 0x400
    clock: tuple[str, int] | None = None

    def read(self, offset: int) -> int:
        raise Unmodelled(offset)

    def write(self, offset: int, value: int, mask: int) -> None:
        raise Unmodelled(offset)

    def reset(self) -> None:
        """Back to the reset values (a system or watchdog reset)."""

    def configures(self, offset: int) -> bool:
        """A write here changes what a native peripheral takes from this block (the clock
        tree, a pin's function): the machine refreshes them after it."""
        return False


class Unmodelled(Exception):
    """Raised by a model for a register it does not cover."""

    def __init__(self, offset: int, why: str = "no model of this register"):
        super().__init__(offset, why)
        self.offset, self.why = offset, why


class Bus:
    """Dispatches the MMIO windows' accesses to the register blocks by address."""

    def __init__(self):
        self.blocks: dict[int, Peripheral] = {}          # 1 KB block base -> model
        self.rcc = None                                  # set by the RCC model: clock gating

    def add(self, p: Peripheral) -> Peripheral:
        for b in range(p.base, p.base + p.size, 0x400):
            if b in self.blocks:
                raise ValueError(f"{p.name} overlaps {self.blocks[b].name} at {b:#x}")
            self.blocks[b] = p
        return p

    def clocked(self, p: Peripheral) -> bool:
        return p.clock is None or self.rcc is None or self.rcc.enabled(*p.clock)
