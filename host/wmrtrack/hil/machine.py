"""The robot's electronics as one machine: the STM32F407 (cpu.py, scs.py, stm32f4.py)
wired to its devices (devices.py) as the board's pin table says
(firmware/boards/<board>/board_pins.h, the file the image's drivers take their pins
from; :func:`board_wiring` reads it):

    TIM1_CH1 (AF1) -> left motor driver's PWM, BOARD_DIR_L -> its direction
    TIM1_CH2 (AF1) -> right motor driver's PWM, BOARD_DIR_R -> its direction
    left encoder A/B -> TIM3_CH1/CH2 (AF2); right encoder -> TIM4_CH1/CH2 (AF2)
    I2C1 SCL / SDA (AF4) -> MPU-9150 at 0x68 (its AK8975 at 0x0C behind the bypass)
    USART1 TX/RX (AF7) -> the host link, at BOARD_LINK_BAUD
    USART2 TX/RX (AF7) <- the UWB module, at BOARD_UWB_BAUD

The peripherals and their alternate-function numbers are the chip's (datasheet DS8626,
table 9: the models know them from there, not from the drivers); the pins, the crystal
and the far ends' baud rates are the board's.

A peripheral reaches its device only through a pin routed to its alternate function:
an image that leaves a pin as GPIO drives or hears nothing there. What the motors get
is read from the pins (:meth:`Machine.wheel_duties`), not from the image's report.
"""

from __future__ import annotations

import random
import re
import secrets
from dataclasses import dataclass
from pathlib import Path

from ..sil import REPO
from .bus import CORE_HZ, FLASH_BASE, Bus
from .cpu import Cpu
from .image import Image
from .devices import Ak8975, Encoder, Mpu9150, UwbModule
from .stm32f4 import Absent, Dma, FlashInterface, Gpio, I2c, I2cBus, Iwdg, Rcc, Rng, Timer, Usart

IRQ_USART1, IRQ_USART2 = 37, 38            # RM0090 table 61
BOARDS = REPO / "firmware" / "boards"

Pin = tuple[str, int]


class BoardPinsError(ValueError):
    """A board_pins.h the HIL cannot wire: its path, the line and what is wrong."""


@dataclass(frozen=True)
class Wiring:
    """A board's pins as (port, index), its crystal and the baud rates of the link's
    and the UWB module's far ends; the alternate function each peripheral needs is the
    chip's (DS8626 table 9)."""

    name: str
    hse_hz: int
    pwm_L: Pin
    dir_L: Pin
    pwm_R: Pin
    dir_R: Pin
    enc_L: tuple[Pin, Pin]
    enc_R: tuple[Pin, Pin]
    i2c_scl: Pin
    i2c_sda: Pin
    link: tuple[Pin, Pin]                  # (TX, RX)
    link_baud: int
    uwb: tuple[Pin, Pin]
    uwb_baud: int
    pwm_af: int = 1                        # TIM1
    enc_af: int = 2                        # TIM3, TIM4
    i2c_af: int = 4                        # I2C1
    usart_af: int = 7                      # USART1, USART2


_PIN = re.compile(r"PIN\('([A-I])',\s*(\d+)\)")
_NUMBER = re.compile(r"(\d+)u?")
_STRING = re.compile(r'"([^"]*)"')
_DEFINE = re.compile(r"^\s*#define\s+BOARD_(\w+)\s+(.*?)\s*(?:/\*.*)?$")


def read_board_pins(path: Path) -> dict[str, object]:
    """The ``#define BOARD_<NAME> <value>`` lines of a board_pins.h: a pin as
    ("E", 9), a number as int, a string as str. Anything else is refused, naming the line."""
    values: dict[str, object] = {}
    for number, line in enumerate(path.read_text().splitlines(), 1):
        m = _DEFINE.match(line)
        if not m:
            continue
        name, text = m.groups()
        if (p := _PIN.fullmatch(text)) is not None:
            value: object = (p.group(1), int(p.group(2)))
            if value[1] > 15:
                raise BoardPinsError(f"{path}:{number}: BOARD_{name}: pin index {value[1]} > 15")
        elif (n := _NUMBER.fullmatch(text)) is not None:
            value = int(n.group(1))
        elif (q := _STRING.fullmatch(text)) is not None:
            value = q.group(1)
        else:
            raise BoardPinsError(f"{path}:{number}: BOARD_{name}: {text!r} is not PIN('X', n), a number or a string")
        values[name] = value
    return values


def board_wiring(board: str = "stm32f407", boards: Path = BOARDS) -> Wiring:
    """The wiring firmware/boards/<board>/board_pins.h defines."""
    path = boards / board / "board_pins.h"
    if not path.is_file():
        raise BoardPinsError(f"board {board!r}: {path} does not exist")
    v = read_board_pins(path)
    need = ("NAME", "HSE_HZ", "PWM_L", "DIR_L", "PWM_R", "DIR_R", "ENC_L_A", "ENC_L_B", "ENC_R_A", "ENC_R_B",
            "I2C_SCL", "I2C_SDA", "LINK_TX", "LINK_RX", "LINK_BAUD", "UWB_TX", "UWB_RX", "UWB_BAUD")
    missing = [f"BOARD_{n}" for n in need if n not in v]
    if missing:
        raise BoardPinsError(f"{path}: no {', '.join(missing)}")
    pins = [v[n] for n in need if isinstance(v[n], tuple)]
    if len(set(pins)) != len(pins):
        twice = sorted({f"P{p}{i}" for p, i in pins if pins.count((p, i)) > 1})
        raise BoardPinsError(f"{path}: {', '.join(twice)} used twice")
    return Wiring(name=v["NAME"], hse_hz=v["HSE_HZ"], pwm_L=v["PWM_L"], dir_L=v["DIR_L"], pwm_R=v["PWM_R"],
                  dir_R=v["DIR_R"], enc_L=(v["ENC_L_A"], v["ENC_L_B"]), enc_R=(v["ENC_R_A"], v["ENC_R_B"]),
                  i2c_scl=v["I2C_SCL"], i2c_sda=v["I2C_SDA"], link=(v["LINK_TX"], v["LINK_RX"]),
                  link_baud=v["LINK_BAUD"], uwb=(v["UWB_TX"], v["UWB_RX"]), uwb_baud=v["UWB_BAUD"])


class Machine:
    """The STM32F407 board and its devices, running ``image``. ``link_out(bytes)``
    receives what USART1 sends; :meth:`link_in` sends to it. ``seed`` draws the RNG's
    words (``boot_seed``); None, the default, a seed from the OS's generator, as a chip's
    RNG is unpredictable: a machine powered on twice never has one session twice, so a
    session recorded on one does not replay on the next (issue 30). A seed given makes
    the words repeat, for a test that needs them to. ``dma`` False: a chip whose DMA2
    reads 0 and ignores writes, as QEMU's (the image's transmitter then works by
    interrupts)."""

    def __init__(self, image: Path | Image, cpr: float = 1320.0, anchors=((0.0, 0.0), (4.82, 0.0), (0.0, 3.52)),
                 seed: int | None = None, wiring: Wiring | None = None, hse_starts: bool = True, pll_locks: bool = True,
                 key: bytes | None = None, dma: bool = True):
        self.image = image if isinstance(image, Image) else Image.load(Path(image))
        self.wiring = wiring = board_wiring() if wiring is None else wiring
        self.bus = Bus()
        self.cpu = cpu = Cpu(self.image, self.bus)
        if key is not None:                              # the key sector, as `make provision` writes it
            from ..proto.keys import KEYSTORE_ADDRESS, key_image
            record = key_image(key)
            at = KEYSTORE_ADDRESS - FLASH_BASE
            cpu.flash[at:at + len(record)] = record
        self.rcc = Rcc(cpu, hse_hz=wiring.hse_hz, hse_starts=hse_starts, pll_locks=pll_locks)
        self.bus.add(self.rcc)
        self.bus.rcc = self.rcc
        self.bus.add(FlashInterface())
        self.gpio = {p: self.bus.add(Gpio(p)) for p in "ABCDEFGHI"}
        self.tim1 = self.bus.add(Timer(cpu, self.rcc, 1, 0x4001_0000, 2, (0x44, 0)))
        self.tim2 = self.bus.add(Timer(cpu, self.rcc, 2, 0x4000_0000, 1, (0x40, 0), bits=32))
        self.tim3 = self.bus.add(Timer(cpu, self.rcc, 3, 0x4000_0400, 1, (0x40, 1)))
        self.tim4 = self.bus.add(Timer(cpu, self.rcc, 4, 0x4000_0800, 1, (0x40, 2)))
        self.link = self.bus.add(Usart(cpu, self.rcc, 1, 0x4001_1000, 2, (0x44, 4), IRQ_USART1, wiring.link_baud))
        self.uwb_uart = self.bus.add(Usart(cpu, self.rcc, 2, 0x4000_4400, 1, (0x40, 17), IRQ_USART2, wiring.uwb_baud))
        self.dma = self.bus.add(Dma(cpu) if dma else Absent("DMA2", 0x4002_6400))
        self.i2c_bus = I2cBus()
        self.i2c = self.bus.add(I2c(cpu, self.i2c_bus))
        self.mpu = Mpu9150()
        self.mag = Ak8975(self.mpu)
        self.i2c_bus.attach(self.mpu, self.mag)
        self.boot_seed = secrets.randbits(64) if seed is None else seed
        self._rng = random.Random(self.boot_seed)
        self.rng = self.bus.add(Rng(self.rcc, lambda: self._rng.getrandbits(32)))
        self.iwdg = self.bus.add(Iwdg(cpu))
        self.enc_L, self.enc_R = Encoder(cpr), Encoder(cpr)
        self.uwb = UwbModule(anchors, self.uwb_uart.receive)
        self._wire()
        self.resets: list[tuple[float, int]] = []        # (time, RCC_CSR flags) of every reset
        cpu.on_reset.append(self._on_reset)

    def _pin(self, where: tuple[str, int]):
        return self.gpio[where[0]], where[1]

    def _routed(self, pins, af: int) -> bool:
        return all(self.gpio[p].af(n) == af for p, n in pins)

    def _wire(self) -> None:
        w = self.wiring
        self.tim3.encoder, self.tim4.encoder = self.enc_L.edges, self.enc_R.edges
        self.tim3.inputs_routed = lambda: self._routed(w.enc_L, w.enc_af)
        self.tim4.inputs_routed = lambda: self._routed(w.enc_R, w.enc_af)
        self.i2c.routed = lambda: self._routed((w.i2c_scl, w.i2c_sda), w.i2c_af)
        scl_port, scl_pin = self._pin(w.i2c_scl)
        sda_port, sda_pin = self._pin(w.i2c_sda)
        sda_port.inputs[sda_pin] = self.i2c_bus.sda
        scl_port.inputs[scl_pin] = lambda: 1            # the pull-up (no device stretches SCL)

        def scl_driven(pin, level):
            if pin == scl_pin and scl_port.mode(scl_pin) == 1:
                self.i2c_bus.scl_edge(level)
        scl_port.listeners.append(scl_driven)
        link_routed = lambda: self._routed(w.link, w.usart_af)      # noqa: E731
        uwb_routed = lambda: self._routed(w.uwb, w.usart_af)        # noqa: E731
        self.link.pins_routed = link_routed
        self.uwb_uart.pins_routed = uwb_routed

    def _on_reset(self) -> None:
        self.resets.append((self.cpu.seconds(), self.cpu.last_reset_flags))

    # ---- the host link
    def link_in(self, data: bytes) -> None:
        """Bytes from the host onto USART1's RX pin (at the line's rate)."""
        self.link.receive(data)

    def set_link_out(self, fn) -> None:
        self.link.tx_sink = fn

    # ---- what the motors get
    def _pin_duty(self, where, now: int) -> float:
        port, pin = self._pin(where)
        if port.af(pin) == self.wiring.pwm_af:
            ch = {self.wiring.pwm_L: 0, self.wiring.pwm_R: 1}[where]
            return self.tim1.duty(ch, now)
        if port.mode(pin) == 1:
            return float(port.odr >> pin & 1)          # a GPIO output: full on or off
        return 0.0

    def wheel_duties(self, now: int | None = None) -> tuple[float, float]:
        """The signed duty each motor driver gets now: the PWM pin's active fraction,
        negative when its direction pin is high."""
        now = self.cpu.now if now is None else now
        out = []
        for pwm, direction in ((self.wiring.pwm_L, self.wiring.dir_L), (self.wiring.pwm_R, self.wiring.dir_R)):
            d = self._pin_duty(pwm, now)
            port, pin = self._pin(direction)
            out.append(-d if port.level(pin) else d)
        return out[0], out[1]

    def patch(self, address: int, data: bytes) -> bytes:
        """Overwrite flash at ``address`` (fault injection, as a debugger writes memory);
        returns the bytes it replaced. The translated code there is dropped."""
        at = address - FLASH_BASE
        old = bytes(self.cpu.flash[at:at + len(data)])
        self.cpu.flash[at:at + len(data)] = data
        self.cpu.uc.ctl_remove_cache(address, address + len(data))
        self.cpu.uc.ctl_remove_cache(at, at + len(data))          # and at its alias at 0
        return old

    def run_for(self, seconds: float) -> None:
        self.cpu.run(self.cpu.now + int(round(seconds * CORE_HZ)))
