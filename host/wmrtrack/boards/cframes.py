"""Frames encoded by the firmware's C codec (firmware/proto, through the cffi extension).

``board_stream`` is the stream a board in frames mode sends, made without one: the host C
core runs a scenario and every frame is packed and framed by the C encoder
(``wmr_msg_*_pack``, ``wmr_link_encode``): HELLO, PARAMS, then for every step the
SENSOR_FRAME it consumed and the STEP_RESULT it produced. The C decoder is exposed here too, for the tests that
check the two codecs against each other.
"""

from __future__ import annotations

from typing import Callable



from ..sil import CoreController, CoreLib, load
from ..scenario import Scenario
from ..version import firmware_code


class CCodec:
    """The C side of the wire format for one build of the extension."""

    def __init__(self, core: CoreLib | None = None):
        self.core = core or load()
        self.ffi, self.lib = self.core.ffi, self.core.lib
        self._payload = self.ffi.new("uint8_t[]", int(self.lib.WMR_PROTO_MAX_PAYLOAD))
        self._out = self.ffi.new("uint8_t[]", int(self.lib.WMR_LINK_MAX_ENCODED))

    def frame(self, name: str, seq: int, source=None, /, **fields) -> bytes:
        """Encode message ``name``: from a C struct (``source``, through the generated
        ``_from_c`` mapping) and/or field values, packed and framed in C."""
        low = name.lower()
        m = self.ffi.new(f"wmr_msg_{low}_t *")
        if source is not None:
            getattr(self.lib, f"wmr_msg_{low}_from_c")(m, source)
        for k, v in fields.items():
            if isinstance(v, (bytes, str)):
                data = v.encode() if isinstance(v, str) else v
                setattr(m, k + "_len", len(data))
                getattr(m, k)[0:len(data)] = data
            else:
                setattr(m, k, v)
        n = getattr(self.lib, f"wmr_msg_{low}_pack")(m, self._payload)
        size = self.lib.wmr_link_encode(getattr(self.lib, f"WMR_MSG_{name}"), seq & 0xFFFF, self._payload, n,
                                        self._out, self.lib.WMR_LINK_MAX_ENCODED)
        assert size > 0, name
        return bytes(self.ffi.buffer(self._out, size))

    def decoder(self):
        d = self.ffi.new("wmr_link_decoder_t *")
        self.lib.wmr_link_decoder_init(d)
        return d

    def decode_all(self, data: bytes, d=None) -> list[tuple[int, object]]:
        """Every event of the C decoder over ``data``: (status, (msg_id, seq, payload) or None)."""
        d = d if d is not None else self.decoder()
        used = self.ffi.new("size_t *")
        buf = self.ffi.from_buffer(data)
        pos, events = 0, []
        while pos < len(data):
            status = self.lib.wmr_link_decode(d, buf + pos, len(data) - pos, used)
            pos += used[0]
            if status == self.lib.WMR_LINK_FRAME:
                f = d.frame
                events.append((status, (f.msg_id, f.seq, bytes(self.ffi.buffer(f.payload, f.len)))))
            elif status != self.lib.WMR_LINK_NONE:
                events.append((status, None))
        return events


def values_from_c(name: str, source, core: CoreLib | None = None) -> dict:
    """The field values of message ``name`` mirroring a C struct (through the generated
    ``wmr_msg_<name>_from_c`` mapping and the C packer), as the Python codec decodes them."""
    from ..proto import codec
    from ..proto.messages import MESSAGES
    core = core or load()
    ffi, lib = core.ffi, core.lib
    m = ffi.new(f"wmr_msg_{name.lower()}_t *")
    getattr(lib, f"wmr_msg_{name.lower()}_from_c")(m, source)
    buf = ffi.new("uint8_t[]", int(lib.WMR_PROTO_MAX_PAYLOAD))
    n = getattr(lib, f"wmr_msg_{name.lower()}_pack")(m, buf)
    return codec.unpack(MESSAGES[name], bytes(ffi.buffer(buf, n)))


def default_config(core: CoreLib | None = None):
    """The C core's default configuration (the paper preset) as a wmr_config_t."""
    core = core or load()
    cfg = core.ffi.new("wmr_config_t *")
    core.lib.wmr_config_default(cfg)
    return cfg


class EmittingController(CoreController):
    """The C core, sending a SENSOR_FRAME and a STEP_RESULT frame for every step."""

    def __init__(self, sc: Scenario, emit: Callable[[bytes], None], codec: CCodec | None = None):
        super().__init__(sc.controller, sc.reference, 1, codec.core if codec else None)
        self.codec = codec or CCodec(self.core)
        self.emit = emit
        self.seq = 0

    def send(self, name: str, source=None, **fields) -> None:
        self.emit(self.codec.frame(name, self.seq, source, **fields))
        self.seq = (self.seq + 1) & 0xFFFF

    def hello(self) -> None:
        self.send("HELLO", proto_version=int(self.core.lib.WMR_PROTO_VERSION), fw_version=firmware_code(),
                  capabilities=0b1111, reset_cause=0)
        self.send("PARAMS", self.cfg_c)

    def step(self, k, frame, kind="measured"):
        out = super().step(k, frame, kind)
        self.send("SENSOR_FRAME", self._in)
        self.send("STEP_RESULT", self._out, k=int(k))
        return out


def board_stream(sc: Scenario, steps: int | None = None, emit: Callable[[bytes], None] | None = None) -> bytes:
    """The bytes a board running ``sc`` would send (see module docstring); with ``emit``,
    each frame is also handed to it as soon as it is encoded."""
    from ..harness.closed_loop import run
    chunks: list[bytes] = []

    def sink(frame: bytes) -> None:
        chunks.append(frame)
        if emit is not None:
            emit(frame)

    ctrl = EmittingController(sc, sink)
    ctrl.hello()
    run(sc, "c", steps=steps, controller=ctrl, plant_backend="c")
    return b"".join(chunks)



