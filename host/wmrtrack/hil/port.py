"""The machine's USART1 as a pyserial port, in virtual time: what a :class:`~wmrtrack.proto.link.Link`
(and so every command that talks to a board) reads and writes. Reading runs the
machine: up to ``timeout`` seconds of the machine's time, returning as soon as bytes
came. Writing puts the bytes on USART1's RX line, one byte time apart.

With a recorder, the port writes the capture itself, in the machine's time order:
every frame the board sent (when its last byte arrived), every frame the host sent,
and each period's SENSOR_FRAME of what the models gave the image's peripherals (record
kind MODELS). Timestamps are the capture's start plus the machine's time.
"""

from __future__ import annotations

import time

from ..proto import codec
from ..proto.link import FRAME, MODELS, OVERRUN, SENT


class HilPort:
    """pyserial's Serial interface (read, write, in_waiting, timeout, close) on a Machine."""

    def __init__(self, machine, timeout: float = 0.01, recorder=None):
        self.machine = machine
        self.timeout = timeout
        self.recorder = recorder
        self.rx = bytearray()
        self.is_open = True
        self.epoch_ns = time.time_ns()
        self._splitter = codec.Splitter()
        machine.set_link_out(self._from_board)

    # -- the capture
    def stamp(self) -> int:
        return self.epoch_ns + int(self.machine.cpu.seconds() * 1e9)

    def record_models(self, frame_bytes: bytes) -> None:
        if self.recorder is not None:
            self.recorder.write(self.stamp(), frame_bytes, MODELS)

    def _from_board(self, data: bytes) -> None:
        self.rx += data
        if self.recorder is not None:
            frames, _ = self._splitter.feed(data)
            for f in frames:
                self.recorder.write(self.stamp(), f, OVERRUN if codec.is_continuation(f) else FRAME)

    # -- pyserial
    @property
    def in_waiting(self) -> int:
        return len(self.rx)

    def read(self, size: int = 1) -> bytes:
        if not self.rx and self.timeout:
            end = self.machine.cpu.now + int(self.timeout * 168e6)
            while not self.rx and self.machine.cpu.now < end:
                self.machine.cpu.run(min(end, self.machine.cpu.now + 168_000))    # 1 ms slices
        out = bytes(self.rx[:size])
        del self.rx[:size]
        return out

    def write(self, data: bytes) -> int:
        if self.recorder is not None:
            for f in bytes(data).split(b"\x00"):
                if f:
                    self.recorder.write(self.stamp(), f, SENT)
        self.machine.link_in(bytes(data))
        return len(data)

    def flush(self) -> None:
        pass

    def reset_input_buffer(self) -> None:
        self.rx.clear()

    def close(self) -> None:
        self.is_open = False
