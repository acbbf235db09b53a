"""The robot's devices outside the microcontroller, after their datasheets: the
InvenSense MPU-9150 (product specification PS-MPU-9150A-00 and register map
RM-MPU-9150A-00) with its AK8975 magnetometer (AKM datasheet) on the auxiliary bus, a
quadrature encoder per wheel, and a DWM1001-style UWB tag module reporting ranges over
its UART as type-length-value records (Decawave DWM1001 firmware API, the `dwm_loc_get`
response: 0x40 status, 0x41 position, 0x49 ranges with the anchors' positions).

The physical quantities come from the simulator (the plant's state, with the
scenario's sensor models and seeds); these models turn them into what the wires
carry: register bytes, counter edges, UART bytes.
"""

from __future__ import annotations

import math
import struct

from .bus import load_native

def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


class Mpu9150:
    """The MPU-9150 at I2C address 0x68 (AD0 low): a register pointer set by the first
    byte written, then writes or burst reads from it with auto-increment; WHO_AM_I
    (0x75) = 0x68; PWR_MGMT_1 (0x6B) resets to 0x40 (SLEEP: the sensor registers are not
    updated); GYRO_CONFIG FS_SEL and ACCEL_CONFIG AFS_SEL scale the samples; the sample
    rate is the gyro output rate (8 kHz with DLPF_CFG 0 or 7, else 1 kHz) over
    1 + SMPLRT_DIV; INT_PIN_CFG's I2C_BYPASS_EN (with USER_CTRL's I2C_MST_EN clear)
    connects the AK8975 to the host's bus. ``is_present`` False: it acknowledges nothing.

    Its state is native (host/csrc/hil_i2c.c, where I2C1's transfers reach it); ``regs``
    is a view of its registers."""

    address = 0x68

    def __init__(self):
        native = load_native()
        self.lib = native.lib
        self.native = native.ffi.new("hil_mpu_t *")
        self.regs = memoryview(native.ffi.buffer(self.native.regs))
        self.native.present = 1
        self.power_reset()
        self.gyro_dps = (0.0, 0.0, 0.0)
        self.accel_g = (0.0, 0.0, 1.0)
        self.temp_c = 25.0

    def power_reset(self) -> None:
        self.lib.hil_mpu_power_reset(self.native)

    is_present = property(lambda self: bool(self.native.present),
                          lambda self, v: setattr(self.native, "present", 1 if v else 0))
    pointer = property(lambda self: self.native.pointer)
    samples = property(lambda self: self.native.samples)
    bursts = property(lambda self: self.native.bursts)      # complete reads of the 14 sensor bytes from 0x3B

    def present(self) -> bool:
        return self.is_present

    @property
    def asleep(self) -> bool:
        return bool(self.regs[0x6B] & 0x40)

    @property
    def bypass(self) -> bool:
        return bool(self.regs[0x37] & 0x02) and not self.regs[0x6A] & 0x20

    def sample_rate_hz(self) -> float:
        dlpf = self.regs[0x1A] & 7
        return (8000.0 if dlpf in (0, 7) else 1000.0) / (1 + self.regs[0x19])

    def sample(self, gyro_dps=None, accel_g=None, temp_c=None) -> None:
        """A new sample of the physical quantities into the data registers (0x3B..0x48),
        unless asleep: each rounded to the nearest LSB (ties to even), saturated."""
        if gyro_dps is not None:
            self.gyro_dps = gyro_dps
        if accel_g is not None:
            self.accel_g = accel_g
        if temp_c is not None:
            self.temp_c = temp_c
        if self.lib.hil_mpu_sample(self.native, [float(v) for v in self.gyro_dps],
                                   [float(v) for v in self.accel_g], float(self.temp_c)) != 0:
            raise ValueError(f"MPU-9150: a sample that is not a number (gyro {self.gyro_dps} deg/s, "
                             f"accel {self.accel_g} g, {self.temp_c} C)")

    # -- the I2C device interface (stm32f4.I2cBus)
    def start(self, write: bool) -> None:
        self.lib.hil_mpu_start(self.native, 1 if write else 0)

    def write(self, byte: int) -> bool:
        return bool(self.lib.hil_mpu_write(self.native, byte))

    def read(self) -> int:
        return self.lib.hil_mpu_read(self.native)

    def stop(self) -> None:
        self.lib.hil_mpu_stop(self.native)


class Ak8975:
    """The AK8975 at 0x0C, reachable when the MPU-9150's bypass is on: WIA (0x00) = 0x48,
    a single measurement started by CNTL (0x0A) = 1 that completes at once (the datasheet's
    7.3 ms at most are not modelled) with DRDY in ST1 (0x02), the field in HXL..HZH
    (0x03..0x08, little-endian, 0.3 uT per LSB), DRDY cleared by reading ST2 (0x09) or
    the data, CNTL back to power-down after it; the fuse ROM's sensitivity adjustment
    ASAX..ASAZ (0x10..0x12) = 128 (no adjustment). Native, as the MPU-9150."""

    address = 0x0C

    def __init__(self, mpu: Mpu9150):
        native = load_native()
        self.lib, self.mpu = native.lib, mpu
        self.native = native.ffi.new("hil_ak_t *")
        self.lib.hil_ak_init(self.native, mpu.native)
        self.regs = memoryview(native.ffi.buffer(self.native.regs))
        self._field = (0.0, 0.0, 0.0)

    @property
    def field_lsb(self) -> tuple:
        """The field the next measurement gives, in LSB (rounded and saturated to 16 bits)."""
        return self._field

    @field_lsb.setter
    def field_lsb(self, value) -> None:
        self._field = tuple(value)
        for i, v in enumerate(self._field):
            self.native.field[i] = _i16(v)

    pointer = property(lambda self: self.native.pointer)
    measurements = property(lambda self: self.native.measurements)
    data_reads = property(lambda self: self.native.data_reads)   # reads that reached ST2: a measurement taken

    def present(self) -> bool:
        return bool(self.lib.hil_ak_present(self.native))

    def start(self, write: bool) -> None:
        self.lib.hil_ak_start(self.native, 1 if write else 0)

    def write(self, byte: int) -> bool:
        return bool(self.lib.hil_ak_write(self.native, byte))

    def read(self) -> int:
        return self.lib.hil_ak_read(self.native)

    def stop(self) -> None:
        self.lib.hil_ak_stop(self.native)


class Encoder:
    """A quadrature encoder: its position in edges (both channels' rising and falling
    edges: four per line), from the wheel angle; ``sign`` is how it is wired (-1: the
    channels swapped, counting backwards); ``frozen`` makes it stop counting (a cut wire)."""

    def __init__(self, edges_per_rev: float, sign: int = 1):
        self.edges_per_rev, self.sign = edges_per_rev, sign
        self.angle = 0.0
        self.frozen_at: int | None = None

    def edges(self) -> int:
        if self.frozen_at is not None:
            return self.frozen_at
        return math.floor(self.sign * self.angle * self.edges_per_rev / (2.0 * math.pi))

    def freeze(self, on: bool = True) -> None:
        self.frozen_at = self.edges() if on else None


class UwbModule:
    """A DWM1001-style UWB tag: each fix it sends, as the `dwm_loc_get` response, a status
    record (0x40, 1 byte: 0 = ok), the tag's position (0x41, 13 bytes: x, y, z in mm and
    a quality) and the ranges (0x49: the count, then per anchor its address u16, the
    distance u32 in mm, a quality u8 and its position, 13 bytes), all little-endian.
    ``garbage`` replaces every report by that many pseudo-random bytes; ``silent`` sends
    nothing."""

    def __init__(self, anchors, send):
        self.anchors = [tuple(a) for a in anchors]
        self.send = send                    # fn(bytes): onto the UART line
        self.silent = False
        self.garbage = 0
        self.anchors_heard = len(self.anchors)   # fewer: a report too short to locate the tag
        self.reports = 0
        self._lfsr = 0xACE1

    def report(self, ranges_mm, position_mm=(0, 0, 0)) -> bytes:
        entries = b""
        for i, (anchor, d) in enumerate(list(zip(self.anchors, ranges_mm))[:self.anchors_heard]):
            ax, ay = (int(round(1000 * c)) for c in anchor[:2])
            entries += struct.pack("<HIB", 0x1000 + i, int(d) & 0xFFFFFFFF, 100) + struct.pack("<iiiB", ax, ay, 0, 100)
        body = (bytes([0x40, 1, 0]) + bytes([0x41, 13]) + struct.pack("<iiiB", *position_mm, 0)
                + bytes([0x49, 1 + len(entries), min(self.anchors_heard, len(self.anchors))]) + entries)
        return body

    def fix(self, ranges_mm) -> None:
        if self.silent:
            return
        if self.garbage:
            out = bytearray()
            for _ in range(self.garbage):
                bit = ((self._lfsr >> 0) ^ (self._lfsr >> 2) ^ (self._lfsr >> 3) ^ (self._lfsr >> 5)) & 1
                self._lfsr = (self._lfsr >> 1) | (bit << 15)
                out.append(self._lfsr & 0xFF)
            self.send(bytes(out))
            return
        self.reports += 1
        self.send(self.report(ranges_mm))
