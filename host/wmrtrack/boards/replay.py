"""Replay: captured SENSOR_FRAMEs and MEASURED_FRAMEs through the host C core, compared
with the captured STEP_RESULTs bit for bit (ArduPilot's check_replay, on our protocol),
or with the captured STEP_DIGESTs where the board sent those (`wmrtrack pil`'s default):
the digest of the replayed STEP_RESULT against the board's, and a whole STEP_RESULT the
host fetched for a step preferred to its digest.

The configuration is the capture's PARAMS frame in force at each SENSOR_FRAME (a
capture asks for it at the start, `run` again after configuring; a PARAMS that differs
from the one before is a new configuration, applied in IDLE, on a fresh controller),
from the ACK of the SET_PARAMS or SET_TRAJECTORY that set it (the board re-initialises
its controller there: with its own sensors, periods run before the PARAMS is read back).
SENSOR_FRAMEs are the host's, or in a virtual HIL capture its models'. Mode
changes are not on the board's link, so they are inferred from the results: a step
whose captured mode is not IDLE while the replayed controller is IDLE was preceded by
a start; a captured IDLE after FAULT by a reset; after RUN by a stop. Every field of
STEP_RESULT but ``cycles`` and ``cycles_total`` (timings of the board's) must match exactly.
A capture with nothing to compare (no STEP_RESULT or STEP_DIGEST answering a
SENSOR_FRAME) is not a pass.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..sil import CoreController, load
from ..proto import codec
from ..proto.messages import MESSAGES
from .capture import Capture, CaptureError, decoded

#: the messages that carry a step's input (a MEASURED_FRAME is a SENSOR_FRAME of kind
#: measured whose raw fields are zero)
FRAMES = ("SENSOR_FRAME", "MEASURED_FRAME")


@dataclass
class ReplayResult:
    steps: int
    fields: int
    first_mismatch: str | None
    unmatched_results: int
    by_digest: int = 0              # steps compared by their STEP_DIGEST
    results: dict = field(default_factory=dict)   # keep=True: k -> the replayed STEP_RESULT's payload

    def columns(self, ks) -> dict[str, np.ndarray]:
        """The replayed STEP_RESULTs of steps ``ks`` (kept: keep=True) as a column per field."""
        return codec.unpack_columns(MESSAGES["STEP_RESULT"], [self.results[k] for k in ks])

    @property
    def ok(self) -> bool:
        return self.first_mismatch is None and self.steps > 0

    def __str__(self) -> str:
        if self.first_mismatch is not None:
            return self.first_mismatch
        if not self.steps:
            return "replay compared nothing: no STEP_RESULT or STEP_DIGEST in the capture answers a SENSOR_FRAME"
        digests = f" ({self.by_digest} by their STEP_DIGEST)" if self.by_digest else ""
        return f"replay bit-exact: {self.steps} steps x {self.fields} fields{digests}"


def _bits(v) -> int:
    return int(np.asarray(v, np.float32).view(np.uint32)) if isinstance(v, np.floating) else v


def replay(cap: Capture, keep: bool = False) -> ReplayResult:
    """Replay ``cap`` (module docstring); with ``keep``, the result holds every replayed
    STEP_RESULT's payload by step (what the board's digests or results were compared
    with: ReplayResult.columns)."""
    core = load()
    ffi, lib = core.ffi, core.lib
    # every frame decoded once: SENSOR_FRAMEs from the models or the host, the rest from the board
    frames = [(o, m) for _, o, m in decoded(cap) if isinstance(m, codec.Message)]
    msgs = [m for _, m in frames]
    params = [m for o, m in frames if m.name == "PARAMS" and o == "board"]
    if not params:
        raise CaptureError("the capture holds no PARAMS frame: the configuration is unknown")
    pm = ffi.new("wmr_msg_params_t *")

    def controller(params: codec.Message) -> CoreController:
        cfg_c = ffi.new("wmr_config_t *")
        payload = codec.pack("PARAMS", params.values)
        assert lib.wmr_msg_params_unpack(pm, payload, len(payload)) == 0
        lib.wmr_msg_params_to_c(pm, cfg_c)
        return CoreController(None, None, core=core, cfg_c=cfg_c)

    # a whole STEP_RESULT (sent, or fetched for a digest that differed) before a digest
    results = {m.values["k"]: m for o, m in frames if m.name == "STEP_DIGEST" and o == "board"}
    results.update({m.values["k"]: m for o, m in frames if m.name == "STEP_RESULT" and o == "board"})
    compared = [f.name for f in MESSAGES["STEP_RESULT"].fields if f.name not in ("cycles", "cycles_total")]
    sf = ffi.new("wmr_msg_sensor_frame_t *")
    mf = ffi.new("wmr_msg_measured_frame_t *")
    rm = ffi.new("wmr_msg_step_result_t *")
    inp = ffi.new("wmr_input_t *")
    out = ffi.new("wmr_output_t *")
    buf = ffi.new("uint8_t[]", int(lib.WMR_PROTO_MAX_PAYLOAD))
    digest = ffi.new("uint32_t[2]")
    steps = by_digest = 0
    kept: dict = {}
    config_of = _configurations(msgs)
    ctrl, in_force = None, None
    for m in msgs:
        if m.name not in FRAMES:
            continue
        epoch = config_of.get(m.values["k"])
        if epoch is None:
            continue
        if epoch is not in_force:
            ctrl, in_force = controller(epoch.params), epoch
        want = results.pop(m.values["k"], None)
        if want is None:
            continue
        p = m.payload or codec.pack(m.name, m.values)      # (as it was on the wire)
        if m.name == "MEASURED_FRAME":          # the board's input: a measured kind, raw fields zero
            lib.wmr_msg_measured_frame_unpack(mf, p, len(p))
            ffi.memmove(inp, bytes(ffi.sizeof("wmr_input_t")), ffi.sizeof("wmr_input_t"))
            lib.wmr_msg_measured_frame_to_c(mf, inp)
        else:
            lib.wmr_msg_sensor_frame_unpack(sf, p, len(p))
            lib.wmr_msg_sensor_frame_to_c(sf, inp)
        mode, captured_mode = ctrl.ctx[0].mode, want.values["mode"]
        if mode == lib.WMR_MODE_FAULT and captured_mode != lib.WMR_MODE_FAULT:
            lib.wmr_reset(ctrl.ctx)
            mode = lib.WMR_MODE_IDLE
        if mode == lib.WMR_MODE_RUN and captured_mode == lib.WMR_MODE_IDLE:
            lib.wmr_stop(ctrl.ctx)
        if mode == lib.WMR_MODE_IDLE and captured_mode != lib.WMR_MODE_IDLE:
            lib.wmr_start(ctrl.ctx)
        lib.wmr_step(ctrl.ctx, inp, out)
        lib.wmr_msg_step_result_from_c(rm, out)
        rm.k = m.values["k"]
        rm.cycles = want.values["cycles"]
        rm.cycles_total = want.values["cycles_total"]
        n = lib.wmr_msg_step_result_pack(rm, buf)
        payload = bytes(ffi.buffer(buf, n))
        steps += 1
        if keep:
            kept[m.values["k"]] = payload
        if want.name == "STEP_DIGEST":
            by_digest += 1
            # the host's C core digests its own result, as the image does (the same
            # function, held to codec.digest64 by tests/test_proto.py)
            lib.wmr_digest64(buf + codec.DIGEST_START, n - codec.DIGEST_START, digest)
            mine = digest[1] << 32 | digest[0]
            theirs = want.values["digest_hi"] << 32 | want.values["digest_lo"]
            if mine != theirs:
                return ReplayResult(steps, len(compared),
                                    f"first mismatch at step k={m.values['k']}: captured STEP_DIGEST "
                                    f"0x{theirs:016x} != replayed 0x{mine:016x} (the capture has no whole "
                                    f"STEP_RESULT of this step to name the field)", len(results), by_digest, kept)
            continue
        got = codec.unpack(MESSAGES["STEP_RESULT"], payload)
        for f in compared:
            if _bits(got[f]) != _bits(want.values[f]):
                return ReplayResult(steps, len(compared),
                                    f"first mismatch at step k={m.values['k']}, field {f}: captured "
                                    f"{_show(want.values[f])} != replayed {_show(got[f])}", len(results),
                                    by_digest, kept)
    return ReplayResult(steps, len(compared), None, len(results), by_digest, kept)


def _configurations(msgs) -> dict:
    """Step k -> the PARAMS in force when the board computed step k's result: a new
    configuration takes effect at the ACK of the SET_PARAMS or SET_TRAJECTORY that set it
    (the board re-initialises its controller there) and is the one the next PARAMS reads
    back; a PARAMS that differs from the one in force is a new one from where it stands.
    The results are on the wire in the board's order, so this holds with the board's own
    sensors too, where periods go on between an ACK and the PARAMS after it."""
    config_ids = {MESSAGES["SET_PARAMS"].id, MESSAGES["SET_TRAJECTORY"].id}
    config_of, in_force = {}, None
    for i, m in enumerate(msgs):
        if m.name == "ACK" and m.values["msg_id"] in config_ids:
            later = next((p for p in msgs[i + 1:] if p.name == "PARAMS"), None)
            if later is not None:
                in_force = _Epoch(later)            # a fresh controller, even with the same values
        elif m.name == "PARAMS":
            if in_force is None or codec.pack("PARAMS", m.values) != codec.pack("PARAMS", in_force.params.values):
                in_force = _Epoch(m)
        elif m.name in ("STEP_DIGEST", "STEP_RESULT") and in_force is not None:
            config_of.setdefault(m.values["k"], in_force)
    return config_of


@dataclass(eq=False)
class _Epoch:
    """One initialisation of the board's controller, with the PARAMS it was given."""

    params: codec.Message


def _show(v) -> str:
    if isinstance(v, np.floating):
        return f"{float(v)!r} (0x{int(np.asarray(v, np.float32).view(np.uint32)):08x})"
    return repr(v)
