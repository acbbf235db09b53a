"""The virtual HIL's register models, each held to the text of its manual (RM0090 rev 19
for the STM32F407's peripherals, the ARMv7-M Architecture Reference Manual for the
System Control Space, InvenSense's MPU-9150 register map), driven register by register
as the manual's procedures say, never as the firmware's drivers do: a misread register
would otherwise pass both.

A peripheral model needs a clock, an event queue and an NVIC: :class:`Bench` gives it
the HIL's own Events and Nvic (its state native, in a hil_cpu_t of its own) on a clock
the test advances (no CPU is involved in a register's behaviour)."""

from __future__ import annotations

import re
from types import SimpleNamespace

import pytest

from wmrtrack.hil.bus import CORE_HZ, NEVER, Bus, Events, Unmodelled, load_native
from wmrtrack.hil.devices import Ak8975, Encoder, Mpu9150
from wmrtrack.hil.scs import Nvic, SysTick
from wmrtrack.hil.stm32f4 import Dma, Gpio, I2c, I2cBus, Iwdg, Rcc, Rng, Timer, Usart

FULL = 0xFFFFFFFF


class Bench:
    """What a peripheral model asks of the core: the time, the events, the NVIC."""

    def __init__(self):
        self.lib = load_native().lib
        self.events = Events()
        self.c = load_native().ffi.new("hil_cpu_t *")
        self.c.native_at = NEVER
        self.natives = []
        self.reset_request = None
        self.scs = SimpleNamespace()
        self.scs.nvic = Nvic(self)
        self.bus = Bus()

    @property
    def now(self) -> int:
        return self.c.cycles

    @now.setter
    def now(self, value: int) -> None:
        self.c.cycles = value

    def request_stop(self):
        self.c.stop_next = 1

    def advance(self, cycles: int) -> None:
        """The events up to ``cycles`` from now, the models' and the native ones, in time order."""
        end = self.now + cycles
        while min(self.events.next_time(), self.c.native_at) <= end:
            self.now = min(self.events.next_time(), self.c.native_at)
            self.lib.hil_native_fire(self.c)
            self.events.fire_due(self.now)
        self.now = end
        for n in self.natives:
            n.collect()


def w(p, off, value, mask=FULL):
    p.write(off, value & mask, mask)


def rcc_at_168mhz(bench) -> Rcc:
    """RCC programmed as RM0090 7.2 describes the 168 MHz set-up (8 MHz HSE, PLL M 8,
    N 336, P 2, Q 7; AHB /1, APB1 /4, APB2 /2)."""
    rcc = Rcc(bench)
    w(rcc, 0x00, rcc.read(0x00) | 1 << 16)                        # HSEON
    w(rcc, 0x04, 8 | 336 << 6 | 0 << 16 | 1 << 22 | 7 << 24)      # PLLSRC = HSE
    w(rcc, 0x00, rcc.read(0x00) | 1 << 24)                        # PLLON
    w(rcc, 0x08, 0x5 << 10 | 0x4 << 13 | 0x2)                     # PPRE1 /4, PPRE2 /2, SW = PLL
    return rcc


# ---- RCC (RM0090 7.3) ------------------------------------------------------------------------------

def test_rcc_reset_values_are_the_manuals():
    rcc = Rcc(Bench())
    assert rcc.read(0x00) == 0x0000_0083            # 7.3.1: HSION, HSIRDY, HSITRIM 16
    assert rcc.read(0x04) == 0x2400_3010            # 7.3.2
    assert rcc.read(0x08) == 0                      # 7.3.3: HSI is the system clock
    assert rcc.read(0x30) == 0x0010_0000            # 7.3.10: CCMDATARAMEN
    assert rcc.read(0x74) & 0xFE00_0000 == 0x0E00_0000    # 7.3.21 after a power-on: POR, PIN, BOR


def test_rcc_ready_flags_follow_the_oscillators_and_the_switch_follows_ready():
    bench = Bench()
    rcc = Rcc(bench)
    w(rcc, 0x08, 0x2)                               # SW = PLL before the PLL runs: SWS stays HSI
    assert rcc.read(0x08) >> 2 & 3 == 0
    rcc = rcc_at_168mhz(bench)
    cr = rcc.read(0x00)
    assert cr & 1 << 17 and cr & 1 << 25            # HSERDY, PLLRDY
    assert rcc.read(0x08) >> 2 & 3 == 2             # SWS = PLL
    assert rcc.sysclk_hz() == 168e6
    assert (rcc.pclk_hz(1), rcc.pclk_hz(2)) == (42e6, 84e6)
    assert (rcc.timer_hz(1), rcc.timer_hz(2)) == (84e6, 168e6)   # x2 where the APB prescaler is not 1
    assert rcc.pll48_hz() == 48e6


def test_rcc_without_a_crystal_hse_never_gets_ready():
    rcc = Rcc(Bench(), hse_starts=False)
    w(rcc, 0x00, rcc.read(0x00) | 1 << 16)
    assert not rcc.read(0x00) & 1 << 17
    w(rcc, 0x08, 0x1)                               # SW = HSE: no switch without HSERDY
    assert rcc.read(0x08) >> 2 & 3 == 0


def test_rcc_csr_reset_flags_are_cleared_by_rmvf():
    rcc = Rcc(Bench())
    w(rcc, 0x74, 1 << 24)
    assert rcc.read(0x74) & 0xFE00_0000 == 0
    rcc.csr |= 1 << 29                              # a watchdog reset's flag survives a system reset
    rcc.reset()
    assert rcc.read(0x74) & 1 << 29


def test_a_peripheral_whose_clock_is_off_reads_zero_and_ignores_writes():
    bench = Bench()
    rcc = Rcc(bench)
    bus = bench.bus
    bus.rcc = rcc
    gpio = bus.add(Gpio("E"))
    assert not bus.clocked(gpio)                    # RCC_AHB1ENR GPIOEEN (bit 4) is 0 out of reset
    w(rcc, 0x30, rcc.read(0x30) | 1 << 4)
    assert bus.clocked(gpio)


# ---- GPIO (RM0090 8.4) --------------------------------------------------------------------------------

def test_gpio_reset_values_of_ports_a_b_and_the_others():
    a, b, e = Gpio("A"), Gpio("B"), Gpio("E")
    assert (a.read(0x00), a.read(0x08), a.read(0x0C)) == (0xA800_0000, 0x0C00_0000, 0x6400_0000)
    assert (b.read(0x00), b.read(0x08), b.read(0x0C)) == (0x0000_0280, 0x0000_00C0, 0x0000_0100)
    assert (e.read(0x00), e.read(0x08), e.read(0x0C)) == (0, 0, 0)


def test_gpio_bsrr_sets_and_resets_and_set_wins():
    e = Gpio("E")
    w(e, 0x18, 1 << 10)
    assert e.read(0x14) == 1 << 10
    w(e, 0x18, 1 << (10 + 16))
    assert e.read(0x14) == 0
    w(e, 0x18, 1 << 12 | 1 << (12 + 16))            # 8.4.7: both set, BSx has priority
    assert e.read(0x14) == 1 << 12
    assert e.read(0x18) == 0                        # BSRR reads 0


def test_gpio_idr_reads_an_open_drain_pin_as_the_wire_and_a_push_pull_one_as_driven():
    b = Gpio("B")
    low = [0]
    b.inputs[9] = lambda: low[0]
    w(b, 0x00, 1 << 18)                             # PB9 output
    w(b, 0x04, 1 << 9)                              # open-drain
    w(b, 0x18, 1 << 9)                              # released (high)
    assert not b.read(0x10) & 1 << 9                # something holds the wire low
    low[0] = 1
    assert b.read(0x10) & 1 << 9
    w(b, 0x04, 0)                                   # push-pull: the pin is what it drives
    low[0] = 0
    assert b.read(0x10) & 1 << 9


def test_gpio_alternate_function_is_only_routed_in_af_mode():
    a = Gpio("A")
    w(a, 0x20, 7 << (4 * 2))                        # AFRL: AF7 on PA2
    assert a.af(2) is None                          # still input mode
    w(a, 0x00, (a.read(0x00) & ~(3 << 4)) | 2 << 4)
    assert a.af(2) == 7


# ---- USART (RM0090 30.6) ---------------------------------------------------------------------------------

def _usart(bench, baud=115200):
    rcc = rcc_at_168mhz(bench)
    u = Usart(bench, rcc, 2, 0x4000_4400, 1, (0x40, 17), 38, baud)
    return u


def test_usart_status_out_of_reset_and_the_baud_rate_from_brr():
    bench = Bench()
    u = _usart(bench)
    assert u.read(0x00) == 0x00C0                  # 30.6.1: TXE and TC set
    w(u, 0x08, 0x16D)                              # 42 MHz / 365 (oversampling by 16)
    assert u.baud() == pytest.approx(42e6 / 365)
    assert u.byte_cycles() == round(10 * CORE_HZ / (42e6 / 365))    # start, 8 data, stop


def test_usart_transmit_txe_and_tc_as_the_data_and_shift_registers_empty():
    bench = Bench()
    u = _usart(bench)
    sent = []
    u.tx_sink = sent.append
    w(u, 0x08, 0x16D)
    w(u, 0x0C, 1 << 13 | 1 << 3)                   # UE, TE
    w(u, 0x04, 0x41)                               # into the idle shift register: TXE stays set
    assert u.read(0x00) & u.SR_TXE and not u.read(0x00) & u.SR_TC
    w(u, 0x04, 0x42)                               # the data register is now full
    assert not u.read(0x00) & u.SR_TXE
    bench.advance(u.byte_cycles())
    assert sent == [b"A"] and u.read(0x00) & u.SR_TXE and not u.read(0x00) & u.SR_TC
    bench.advance(u.byte_cycles())
    assert sent == [b"A", b"B"] and u.read(0x00) & u.SR_TC


def test_usart_receive_rxne_and_the_overrun_cleared_by_reading_sr_then_dr():
    bench = Bench()
    u = _usart(bench)
    w(u, 0x08, 0x16D)
    w(u, 0x0C, 1 << 13 | 1 << 2 | 1 << 5)          # UE, RE, RXNEIE
    u.receive(b"xy")
    bench.advance(u.byte_cycles())
    assert u.read(0x00) & u.SR_RXNE
    assert 38 in bench.scs.nvic.levels             # RXNEIE: the line is asserted
    bench.advance(u.byte_cycles())                 # y arrives while x is unread: lost
    sr = u.read(0x00)
    assert sr & u.SR_ORE and sr & u.SR_RXNE
    assert u.read(0x04) == ord("x")                # DR still holds the first byte
    assert not u.read(0x00) & (u.SR_ORE | u.SR_RXNE)
    assert 38 not in bench.scs.nvic.levels


def test_usart_at_the_wrong_baud_rate_sends_nothing_legible():
    bench = Bench()
    u = _usart(bench, baud=460800)
    sent = []
    u.tx_sink = sent.append
    w(u, 0x08, 0x16D)                              # 115200 against a 460800 line
    w(u, 0x0C, 1 << 13 | 1 << 3)
    w(u, 0x04, 0x41)
    bench.advance(u.byte_cycles())
    assert sent == [] and u.garbled == 1


# ---- timers (RM0090 17, 18) -----------------------------------------------------------------------------

def _timer(bench, n=3, base=0x4000_0400, apb=1):
    return Timer(bench, rcc_at_168mhz(bench), n, base, apb, (0x40, 1))


def test_timer_reset_values_and_counting_the_clock_with_the_prescaler_at_an_update():
    bench = Bench()
    t = _timer(bench)
    assert t.read(0x2C) == 0xFFFF and t.read(0x24) == 0
    w(t, 0x28, 1)                                  # PSC 1: buffered until an update event
    w(t, 0x14, 1)                                  # UG
    w(t, 0x00, 1)                                  # CEN
    bench.advance(1000)
    assert t.read(0x24) == 1000 * 84 // 168 // 2   # 84 MHz / 2 counts per 168 MHz core cycle


def test_encoder_mode_3_counts_every_edge_of_both_inputs_up_and_down_with_wrap():
    bench = Bench()
    t = _timer(bench)
    enc = Encoder(1320)
    t.encoder = enc.edges
    w(t, 0x18, 1 | 1 << 8)                         # CC1S = TI1, CC2S = TI2
    w(t, 0x08, 3)                                  # SMS = 011
    w(t, 0x00, 1)
    enc.angle = 2 * 3.141592653589793              # one revolution forward: 1320 edges
    assert t.read(0x24) == 1319 or t.read(0x24) == 1320
    enc.angle = -1e-9                              # just behind the start: wraps to ARR
    assert t.read(0x24) == 0xFFFF
    w(t, 0x00, 0)                                  # CEN clear: the counter holds
    enc.angle = 1.0
    assert t.read(0x24) == 0xFFFF


def test_encoder_mode_1_counts_one_inputs_edges_and_inverting_an_input_reverses():
    bench = Bench()
    t = _timer(bench)
    enc = Encoder(1320)
    t.encoder = enc.edges
    w(t, 0x08, 1)
    w(t, 0x00, 1)
    enc.edges_per_rev, enc.angle = 400, 2 * 3.141592653589793
    assert t.read(0x24) in (199, 200)              # half the edges
    w(t, 0x20, 1 << 1)                             # CC1P: TI1 inverted
    before = t.read(0x24)
    enc.angle = 4 * 3.141592653589793
    assert (before - t.read(0x24)) & 0xFFFF in (199, 200, 201)


def test_encoder_inputs_not_routed_to_the_timer_count_nothing():
    bench = Bench()
    t = _timer(bench)
    enc = Encoder(1320)
    t.encoder, t.inputs_routed = enc.edges, lambda: False
    w(t, 0x08, 3)
    w(t, 0x00, 1)
    enc.angle = 3.0
    assert t.read(0x24) == 0


def test_pwm_mode_1_duty_preload_and_the_main_output_enable():
    bench = Bench()
    t = Timer(bench, rcc_at_168mhz(bench), 1, 0x4001_0000, 2, (0x44, 0))
    w(t, 0x2C, 8399)
    w(t, 0x18, 6 << 4 | 1 << 3)                    # OC1M = PWM mode 1, OC1PE
    w(t, 0x20, 1)                                  # CC1E
    w(t, 0x14, 1)
    w(t, 0x00, 1 << 7 | 1)
    w(t, 0x34, 2100)
    assert t.duty(0, bench.now) == 0               # no main output yet (17.4.18 MOE)
    w(t, 0x44, 1 << 15)
    assert t.duty(0, bench.now) == 0               # preloaded: not before the next update event
    bench.advance(8400)
    assert t.duty(0, bench.now) == pytest.approx(0.25)
    w(t, 0x34, 9000)                               # CCR beyond ARR: always active
    bench.advance(8400)
    assert t.duty(0, bench.now) == 1.0
    w(t, 0x44, 0)                                  # MOE cleared: the output is off at once
    assert t.duty(0, bench.now) == 0


# ---- DMA2 (RM0090 10) --------------------------------------------------------------------------------------

SRAM = 0x2000_0000
S7 = 0x10 + 0x18 * 7                               # stream 7's registers: CR, NDTR, PAR, M0AR, M1AR, FCR
USART1_DR = 0x4001_1004


def _dma_to_usart1(bench):
    """DMA2 and USART1 at 115200 baud (TE, UE, CR3 DMAT), and 64 bytes of RAM for the
    streams to read."""
    bench.ram = bytearray(64)
    bench._ram_c = load_native().ffi.from_buffer(bench.ram)
    bench.c.ram[0], bench.c.ram_base[0], bench.c.ram_size[0] = bench._ram_c, SRAM, len(bench.ram)
    rcc = rcc_at_168mhz(bench)
    bench.bus.rcc = rcc
    u = Usart(bench, rcc, 1, 0x4001_1000, 2, (0x44, 4), 37, 115200)
    w(rcc, 0x30, rcc.read(0x30) | 1 << 22)         # DMA2EN
    dma = Dma(bench)
    sent = []
    u.tx_sink = sent.append
    w(u, 0x08, 729)                                # 84 MHz / 729: 115226 baud
    w(u, 0x0C, 1 << 13 | 1 << 3)                   # UE, TE
    w(u, 0x14, 1 << 7)                             # CR3 DMAT: TXE requests the stream
    return dma, u, sent


def _stream7_m2p(dma, n, cr_extra=0, address=SRAM):
    w(dma, S7 + 0x04, n)                           # NDTR
    w(dma, S7 + 0x08, USART1_DR)                   # PAR
    w(dma, S7 + 0x0C, address)                     # M0AR
    # channel 4 (USART1_TX, table 43), memory to peripheral, memory increment, TCIE
    w(dma, S7, 4 << 25 | 1 << 10 | 1 << 6 | 1 << 4 | cr_extra)


def test_dma_reset_values_are_the_manuals():
    bench = Bench()
    dma, _, _ = _dma_to_usart1(bench)
    assert dma.read(0x00) == dma.read(0x04) == 0    # 10.5.1, 10.5.2: LISR, HISR
    for stream in range(8):
        base = 0x10 + 0x18 * stream
        assert dma.read(base) == 0 and dma.read(base + 0x04) == 0      # SxCR, SxNDTR
        assert dma.read(base + 0x14) == 0x21       # 10.5.10: SxFCR resets to 0x0000 0021


def test_dma_sends_memory_to_the_usart_each_time_txe_asks_and_ends_with_tcif_and_en_cleared():
    """10.3.6 (memory to peripheral, direct mode: an item per request), 10.5.5 (EN
    cleared by the hardware at the end of the transfer), 10.5.6 (NDTR counts down), and
    30.3.13 (the USART's TXE requests the stream while DMAT is set)."""
    bench = Bench()
    dma, u, sent = _dma_to_usart1(bench)
    bench.ram[0:4] = b"wxyz"
    w(dma, S7 + 0x00, 0)
    _stream7_m2p(dma, 4, cr_extra=1 << 3)          # HTIE as well
    w(dma, S7, dma.read(S7) | 1)                   # EN: TXE asks at once, twice (shift and data register)
    assert dma.read(S7 + 0x04) == 2                # two items moved, two to go
    assert dma.read(0x04) & 1 << 26                # HTIF7: half of the transfer
    assert 70 in bench.scs.nvic.levels             # HTIE: stream 7's interrupt
    w(dma, 0x0C, 1 << 26)                          # HIFCR CHTIF7
    assert not dma.read(0x04) & 1 << 26 and 70 not in bench.scs.nvic.levels
    for _ in range(4):
        bench.advance(u.byte_cycles())
    assert b"".join(sent) == b"wxyz"
    assert dma.read(S7 + 0x04) == 0 and not dma.read(S7) & 1     # done: EN cleared by the hardware
    assert dma.read(0x04) & 1 << 27 and 70 in bench.scs.nvic.levels   # TCIF7, TCIE
    w(dma, 0x0C, 1 << 27)                          # HIFCR CTCIF7
    assert dma.read(0x04) == 0 and 70 not in bench.scs.nvic.levels
    assert u.read(0x00) & u.SR_TC                  # the last byte out of the shift register


def test_dma_stream_registers_are_read_only_while_enabled_and_ndtr_zero_serves_nothing():
    """10.5.6: NDTR written only while the stream is disabled ("if the value of this
    register is zero, no transaction can be served even if the stream is enabled");
    10.5.5: the configuration is not to be changed while EN reads 1."""
    bench = Bench()
    dma, u, sent = _dma_to_usart1(bench)
    w(dma, S7 + 0x00, 0)
    _stream7_m2p(dma, 0)
    w(dma, S7, dma.read(S7) | 1)
    bench.advance(10 * u.byte_cycles())
    assert sent == [] and dma.read(S7) & 1         # enabled, serving nothing
    w(dma, S7 + 0x04, 3)                           # ignored while enabled
    w(dma, S7 + 0x0C, SRAM + 8)
    assert dma.read(S7 + 0x04) == 0 and dma.read(S7 + 0x0C) == SRAM
    w(dma, S7, dma.read(S7) & ~1)                  # EN cleared by software: now writable
    w(dma, S7 + 0x04, 3)
    assert dma.read(S7 + 0x04) == 3


def test_dma_reading_outside_memory_is_a_transfer_error():
    """10.3.14: a bus error on a transfer sets TEIF and clears EN."""
    bench = Bench()
    dma, u, sent = _dma_to_usart1(bench)
    w(dma, S7 + 0x00, 0)
    _stream7_m2p(dma, 2, cr_extra=1 << 2, address=0x6000_0000)     # TEIE; nothing there
    w(dma, S7, dma.read(S7) | 1)
    assert dma.read(0x04) & 1 << 25 and not dma.read(S7) & 1      # TEIF7, EN cleared
    assert 70 in bench.scs.nvic.levels and sent == []


@pytest.mark.parametrize("change, why", [
    (lambda dma: w(dma, S7, 4 << 25 | 1 << 10 | 1 << 6 | 1 << 8 | 1), "normal mode"),          # CIRC
    (lambda dma: w(dma, S7, 4 << 25 | 1 << 10 | 1 << 6 | 1 << 11 | 1), "bytes"),               # PSIZE 16 bits
    (lambda dma: w(dma, S7, 3 << 25 | 1 << 10 | 1 << 6 | 1), "channel 4"),                     # another request
    (lambda dma: w(dma, 0x10 + 0x18 * 6, 4 << 25 | 1 << 10 | 1 << 6 | 1), "stream 6"),         # another stream
])
def test_a_dma_configuration_not_modelled_is_refused_by_name_when_enabled(change, why):
    bench = Bench()
    dma, _, _ = _dma_to_usart1(bench)
    w(dma, S7 + 0x08, USART1_DR)
    with pytest.raises(Unmodelled, match=why):
        change(dma)


# ---- I2C and the MPU-9150 (RM0090 27.3.3, RM-MPU-9150A) ------------------------------------------------

def _i2c_with_mpu(bench):
    bus = I2cBus()
    mpu = Mpu9150()
    bus.attach(mpu, Ak8975(mpu))
    i2c = I2c(bench, bus)
    w(i2c, 0x00, 1)                                # PE
    return i2c, mpu, bus


def _start(i2c, address_rw):
    w(i2c, 0x00, i2c.read(0x00) | 1 << 8)          # START
    assert i2c.read(0x14) & i2c.SB                 # EV5: SB, cleared by reading SR1 then writing DR
    w(i2c, 0x10, address_rw)
    return i2c.read(0x14)


def test_i2c_master_reads_one_byte_as_the_manual_says_for_n_equals_1():
    bench = Bench()
    i2c, mpu, _ = _i2c_with_mpu(bench)
    assert _start(i2c, 0x68 << 1) & i2c.ADDR
    i2c.read(0x18)                                 # ADDR cleared by SR1 then SR2
    w(i2c, 0x10, 0x75)                             # the register pointer: WHO_AM_I
    assert i2c.read(0x14) & i2c.BTF
    sr1 = _start(i2c, 0x68 << 1 | 1)               # repeated START, read
    assert sr1 & i2c.ADDR
    # 27.3.3, a single byte: clear ACK in the ADDR event, clear ADDR, program STOP, read after RxNE
    w(i2c, 0x00, i2c.read(0x00) & ~(1 << 10))
    i2c.read(0x18)
    w(i2c, 0x00, i2c.read(0x00) | 1 << 9)
    assert i2c.read(0x14) & i2c.RXNE
    assert i2c.read(0x10) == 0x68                  # WHO_AM_I
    assert not i2c.read(0x18) & 1                  # MSL clear: the STOP went out
    assert mpu.pointer == 0x76


def test_i2c_address_nobody_acknowledges_sets_af():
    bench = Bench()
    i2c, mpu, _ = _i2c_with_mpu(bench)
    mpu.is_present = False
    assert _start(i2c, 0x68 << 1) & i2c.AF
    assert _start(i2c, 0x0C << 1) & i2c.AF         # the AK8975 is behind a bypass that is off


def test_i2c_start_waits_while_sda_is_held_low_and_nine_clocks_release_it():
    bench = Bench()
    i2c, _, bus = _i2c_with_mpu(bench)
    bus.sda_held, bus.sda_release_clocks = True, 3
    w(i2c, 0x00, i2c.read(0x00) | 1 << 8)
    assert not i2c.read(0x14) & i2c.SB and i2c.read(0x18) & 1 << 1      # no START, BUSY
    for _ in range(3):
        bus.scl_edge(0)
        bus.scl_edge(1)
    assert not bus.sda_held and bus.sda() == 1


def test_mpu9150_reset_state_sleep_and_the_gyro_full_scale():
    mpu = Mpu9150()
    assert mpu.regs[0x75] == 0x68 and mpu.regs[0x6B] == 0x40
    mpu.sample(gyro_dps=(0, 0, 10.0))
    assert mpu.regs[0x47:0x49] == b"\x00\x00"      # asleep: the data registers are not updated
    for reg, value in ((0x6B, 0x01), (0x1B, 1 << 3)):   # wake; FS_SEL = 1 (+-500 deg/s)
        mpu.start(write=True)
        mpu.write(reg)
        mpu.write(value)
        mpu.stop()
    mpu.sample(gyro_dps=(0, 0, 10.0))
    assert int.from_bytes(mpu.regs[0x47:0x49], "big", signed=True) == 655   # 65.5 LSB per deg/s
    mpu.sample(gyro_dps=(0, 0, -1000.0))
    assert int.from_bytes(mpu.regs[0x47:0x49], "big", signed=True) == -32768     # saturates
    assert mpu.sample_rate_hz() == 8000.0          # DLPF_CFG 0, SMPLRT_DIV 0


def test_ak8975_answers_only_behind_the_bypass_and_measures_on_request():
    mpu = Mpu9150()
    mag = Ak8975(mpu)
    assert not mag.present()
    mpu.regs[0x37] = 0x02                          # INT_PIN_CFG I2C_BYPASS_EN
    assert mag.present()
    mag.field_lsb = (100, -50, 0)
    mag.start(write=True)
    mag.write(0x0A)
    mag.write(0x01)                                # single measurement
    assert mag.regs[0x02] & 1 and mag.regs[0x0A] == 0
    mag.start(write=True)
    mag.write(0x03)
    mag.start(write=False)
    data = bytes(mag.read() for _ in range(6))
    assert int.from_bytes(data[0:2], "little", signed=True) == 100
    assert not mag.regs[0x02] & 1                  # reading the data cleared DRDY


# ---- SysTick, NVIC, SCB (ARMv7-M B3.3, B3.4, B3.2) ---------------------------------------------------------

def test_systick_reloads_from_rvr_and_countflag_reads_once():
    bench = Bench()
    st = SysTick(bench, bench.scs.nvic)
    st.write(0x4, 9, FULL, bench.now)              # RVR 9: a period of 10 clocks
    st.write(0x8, 123, FULL, bench.now)            # any write clears CVR
    st.write(0x0, 0b111, FULL, bench.now)          # ENABLE, TICKINT, CLKSOURCE = core
    assert st.read(0x8, bench.now) == 0
    bench.advance(1)
    assert st.read(0x8, bench.now) == 9            # reloaded
    bench.advance(9)
    assert 15 in bench.scs.nvic.pending            # counted to 0: the SysTick exception pends
    assert st.read(0x0, bench.now) >> 16 & 1 == 1
    assert st.read(0x0, bench.now) >> 16 & 1 == 0  # COUNTFLAG cleared by the read


def test_nvic_level_interrupts_pend_again_while_asserted_after_their_return():
    bench = Bench()
    nvic = bench.scs.nvic
    nvic.enable(37)
    nvic.set_level(37, True)
    assert nvic.candidate() == 16 + 37
    nvic.entered(16 + 37)
    assert nvic.candidate() is None                # active: not pending while its handler runs
    nvic.returned()
    assert 16 + 37 in nvic.pending                 # still asserted
    nvic.set_level(37, False)
    nvic.clear_pending(16 + 37)
    nvic.returned()
    assert nvic.candidate() is None


def test_nvic_priority_preemption_and_the_lower_number_first():
    nvic = Bench().scs.nvic
    nvic.enable(37)
    nvic.enable(38)
    nvic.set_priority(16 + 37, 0x20)
    nvic.set_priority(16 + 38, 0x10)
    nvic.set_pending(16 + 37)
    nvic.set_pending(16 + 38)
    assert nvic.candidate() == 16 + 38             # the higher priority (lower value)
    nvic.set_priority(16 + 38, 0x20)
    assert nvic.candidate() == 16 + 37             # equal: the lower exception number
    nvic.entered(16 + 37)
    assert nvic.candidate() is None                # the same priority does not preempt


# ---- IWDG and RNG (RM0090 19, 24) -------------------------------------------------------------------------

def test_iwdg_needs_the_unlock_key_and_resets_after_its_timeout_with_iwdgrstf():
    bench = Bench()
    dog = Iwdg(bench)
    w(dog, 0x04, 4)
    assert dog.read(0x04) == 0                     # locked: PR not written
    w(dog, 0x00, 0x5555)
    w(dog, 0x04, 4)                                # /64
    w(dog, 0x08, 49)
    w(dog, 0x00, 0xCCCC)
    timeout = 50 * 64 * CORE_HZ // 32000           # (RLR + 1) x 64 / 32 kHz = 100 ms
    bench.advance(timeout // 2)
    w(dog, 0x00, 0xAAAA)                           # reloaded halfway
    bench.advance(timeout - 1000)
    assert bench.reset_request is None
    bench.advance(2000)
    assert bench.reset_request & 1 << 29           # IWDGRSTF


def test_rng_gives_words_only_with_its_48_mhz_clock():
    bench = Bench()
    rng = Rng(Rcc(bench), iter(range(1, 100)).__next__)
    w(rng, 0x00, 1 << 2)                           # RNGEN without the PLL: clock error
    assert rng.read(0x04) & 1 << 1 and not rng.read(0x04) & 1
    rng.rcc = rcc_at_168mhz(bench)
    assert rng.read(0x04) & 1
    assert rng.read(0x08) != rng.read(0x08)        # a new word per read


def test_an_unmodelled_register_is_refused_by_name():
    with pytest.raises(Unmodelled) as exc:
        Iwdg(Bench()).read(0x40)
    assert "IWDG" in exc.value.why


# ---- the cycle estimate (Cortex-M4 TRM r0p1 table 3-1; encodings ARMv7-M ARM A5, A7) ---------------

@pytest.mark.parametrize("hw1, hw2, cycles, size", [
    (0x6808, 0, 2, 2),            # LDR r0, [r1]
    (0x4800, 0, 2, 2),            # LDR r0, [pc, #0]
    (0xB5F0, 0, 6, 2),            # PUSH {r4-r7, lr}: 1 + N
    (0x1840, 0, 1, 2),            # ADDS r0, r0, r1
    (0xEE80, 0x0A81, 14, 4),      # VDIV.F32 s0, s1, s2
    (0xEEB1, 0x0AC1, 14, 4),      # VSQRT.F32 s0, s2
    (0xED91, 0x0A00, 2, 4),       # VLDR s0, [r1]
    (0xFB91, 0xF0F2, 7, 4),       # SDIV r0, r1, r2: 2 to 12, the mid value
    (0xFB01, 0x3002, 2, 4),       # MLA r0, r1, r2, r3
    (0xFB01, 0xF002, 1, 4),       # MUL r0, r1, r2
    (0xE9D1, 0x2300, 3, 4),       # LDRD r2, r3, [r1]
    (0xEE30, 0x0A01, 1, 4),       # VADD.F32 s0, s0, s2
])
def test_the_cycle_estimate_costs_each_instruction_as_the_trm_does(hw1, hw2, cycles, size):
    from wmrtrack.hil.timing import cost_of
    assert cost_of(hw1, hw2) == (cycles, size)


# ---- the board's pin table (firmware/boards/<board>/board_pins.h) ------------------------------

def test_the_hil_wires_the_robot_board_from_its_pin_table_and_docs_hardware_md_lists_the_same_pins():
    """The HIL takes its pins from the header the image is built with; the first-run
    table of docs/hardware.md, written for people, names the same pins."""
    import re
    from pathlib import Path

    from wmrtrack.hil.machine import board_wiring
    w = board_wiring("stm32f407")
    assert (w.name, w.hse_hz, w.link_baud, w.uwb_baud) == ("stm32f407", 8_000_000, 460_800, 115_200)
    assert (w.pwm_L, w.pwm_R, w.dir_L, w.dir_R) == (("E", 9), ("E", 11), ("E", 10), ("E", 12))
    doc = (Path(__file__).resolve().parent.parent / "docs" / "hardware.md").read_text()

    def row(label):
        cells = next(r for r in doc.splitlines() if r.startswith("| " + label))
        return re.findall(r"P([A-I])(\d+)", cells.split("|")[2])
    named = lambda *pins: [(p, str(n)) for p, n in pins]          # noqa: E731
    assert row("left / right motor PWM") == named(w.pwm_L, w.pwm_R)
    assert row("left / right direction") == named(w.dir_L, w.dir_R)
    assert row("left encoder") == named(*w.enc_L)
    assert row("right encoder") == named(*w.enc_R)
    assert row("MPU-9150 SCL / SDA") == named(w.i2c_scl, w.i2c_sda)
    assert row("host link TX / RX") == named(*w.link)
    assert row("UWB tag TX / RX") == named(*w.uwb)


@pytest.mark.parametrize("edit, why", [
    (("BOARD_DIR_L         PIN('E', 10)", "BOARD_DIR_L         PIN('E', 16)"), "BOARD_DIR_L: pin index 16 > 15"),
    (("BOARD_DIR_L         PIN('E', 10)", "BOARD_DIR_L         GPIOE_10"), "BOARD_DIR_L: 'GPIOE_10' is not"),
    (("BOARD_DIR_L         PIN('E', 10)", "BOARD_DIR_L         PIN('E', 9)"), "PE9 used twice"),
    (("#define BOARD_UWB_BAUD", "#define NOT_UWB_BAUD"), "no BOARD_UWB_BAUD"),
])
def test_a_pin_table_the_hil_cannot_wire_is_refused_naming_the_line(tmp_path, edit, why):
    from pathlib import Path

    from wmrtrack.hil.machine import BoardPinsError, board_wiring
    text = (Path(__file__).resolve().parent.parent / "firmware/boards/stm32f407/board_pins.h").read_text()
    assert edit[0] in text
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "board_pins.h").write_text(text.replace(edit[0], edit[1]))
    with pytest.raises(BoardPinsError, match=re.escape(why)):
        board_wiring("mine", boards=tmp_path)
    with pytest.raises(BoardPinsError, match="does not exist"):
        board_wiring("nowhere", boards=tmp_path)
