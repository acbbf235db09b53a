"""The firmware application on the host board (firmware/app + firmware/boards/host),
through the cffi extension: the real firmware logic, with the hardware replaced by
memory that the caller drives (ticks, sensor values, link bytes) and reads (PWM,
link output, watchdog)."""

from __future__ import annotations

from ..sil import load
from ..proto import codec


class HostApp:
    def __init__(self, key: bytes | None = None, **app_config):
        self.core = load()
        self.ffi, self.lib = self.core.ffi, self.core.lib
        self.lib.host_reset()
        if key is not None:
            self.lib.host_set_key(key)            # as provisioned at flash time
        self.acfg = self.ffi.new("wmr_app_config_t *")
        self.lib.wmr_app_config_default(self.acfg)
        for k, v in app_config.items():
            setattr(self.acfg, k, v)
        self.app = self.ffi.new("wmr_app_t *")
        self.splitter = codec.Splitter()
        self.received: list[codec.Message] = []

    def boot(self) -> "HostApp":
        self.lib.board_init()
        self.lib.wmr_app_init(self.app, self.acfg)
        return self

    def send(self, name: str, seq: int = 0, signer: codec.Signer | None = None, counter: int | None = None,
             **values) -> bytes:
        """Push one frame to the board (signed with ``signer``); returns its bytes."""
        data = codec.encode(name, values, seq, signer, counter)
        assert self.lib.host_link_push(data, len(data)) == len(data)
        return data

    def tick(self, n: int = 1, micros: int = 10_000) -> None:
        """n control periods: the tick, then the main loop body."""
        for _ in range(n):
            self.lib.host_tick(micros)
            self.lib.wmr_app_run_once(self.app)

    def poll(self) -> None:
        """One poll of the main loop: the link reads at most 256 bytes of what was sent."""
        self.lib.wmr_app_poll(self.app)

    def drain(self, most: int = 64) -> None:
        """Poll until the board has read everything sent to it (a SET_PARAMS alone is
        more than one poll's 256 bytes), at most ``most`` polls."""
        for _ in range(most):
            self.poll()
            if self.lib.host_link_rx_pending() == 0:
                return
        raise AssertionError(f"the board left {self.lib.host_link_rx_pending()} bytes unread after {most} polls")

    def output(self) -> list[codec.Message]:
        """Messages the board sent since the last call."""
        buf = self.ffi.new("uint8_t[]", 65536)
        n = self.lib.host_link_pop(buf, 65536)
        frames, _ = self.splitter.feed(bytes(self.ffi.buffer(buf, n)))
        msgs = [codec.decode(f) for f in frames if not codec.is_continuation(f)]
        self.received += msgs
        return msgs

    def pwm(self) -> tuple[int, int, int, int]:
        cl, dl, cr, dr = (self.ffi.new("uint32_t *"), self.ffi.new("int *"), self.ffi.new("uint32_t *"),
                          self.ffi.new("int *"))
        self.lib.host_pwm_get(cl, dl, cr, dr)
        return cl[0], dl[0], cr[0], dr[0]
