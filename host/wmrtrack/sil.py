"""The C core (firmware/core) through its cffi extension: software-in-the-loop.

:class:`CoreController` has the interface of the golden model's ``Controller`` (the
same ``step`` inputs and output names) for N robots, each with its own ``wmr_ctx_t``.
``run_frames`` runs one robot over many steps inside C (one call, no per-step Python).

A missing extension, or one built from other sources than those in the repository,
is an error that says how to build it (:class:`CoreBuildError`), never a silent skip.
"""

from __future__ import annotations

import importlib
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import ConfigError, ControllerConfig, ReferenceConfig
from .golden.controller import CHANNEL_FIELDS, FLOAT_FIELDS, INT_FIELDS, MEASURED_FIELDS
from .golden.frontend import P_ENTRIES, POSE_COVARIANCE, RAW_FIELDS
from .params import fill_config

BUILD_HINT = "run `make setup` (or `pip install -e .` at the repository root) to build it"
REPO = Path(__file__).resolve().parents[2]
#: ctx fields that hold state, compared by lockstep after every step
STATE_FIELDS = tuple(f"{p}{f}" for p in ("v_", "w_") for f in ("z1", "z2", "yhat", "dhat", "I")) \
    + ("xr_state", "yr_state", "thetar_state",
       "fe_bias", "fe_calib_sum", "fe_calib_count", "fe_calibrated", "fe_enc_init", "fe_prev_L", "fe_prev_R",
       "fe_age_enc", "fe_age_imu", "fe_age_mag", "fe_age_uwb",
       "fe_gbias", *(f"fe_P{e}" for e in P_ENTRIES), "fe_head", "fe_phase", "fe_refused", "fe_start_x", "fe_start_y")


class CoreBuildError(RuntimeError):
    """The C core extension is missing or stale."""


@dataclass(frozen=True)
class CoreLib:
    """A loaded build of the core: its cffi ``ffi`` and ``lib``."""

    ffi: object
    lib: object
    name: str


def check_fresh(mod) -> None:
    """Raise CoreBuildError when ``mod`` was built from other sources than the repository's."""
    build = REPO / "bindings" / "build_wmr.py"
    if not build.exists():      # an installed copy without the sources: nothing to compare
        return
    sys.path.insert(0, str(build.parent))
    try:
        import build_wmr
    finally:
        sys.path.pop(0)
    built = mod.ffi.string(mod.lib.wmr_bindings_build_hash()).decode()
    if built != build_wmr.source_hash():
        raise CoreBuildError(f"the C core extension {mod.__file__} is stale: the sources in "
                             f"{REPO} changed since it was built; {BUILD_HINT}")


_default: CoreLib | None = None


def load(module: str = "wmrtrack._wmr", fresh: bool = True) -> CoreLib:
    """The C core extension (the repository's build by default)."""
    global _default
    if module == "wmrtrack._wmr" and _default is not None:
        return _default
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise CoreBuildError(f"the C core extension {module} is not built ({exc}); {BUILD_HINT}") from None
    if fresh:
        check_fresh(mod)
    core = CoreLib(mod.ffi, mod.lib, module)
    if module == "wmrtrack._wmr":
        _default = core
    return core


def load_file(path: Path) -> CoreLib:
    """A build of the core from an extension file (variants built elsewhere, e.g. tests)."""
    import importlib.util
    name = Path(path).name.split(".")[0]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise CoreBuildError(f"{path} is not a loadable extension")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return CoreLib(mod.ffi, mod.lib, name)


def _np_dtype(ffi, ctype) -> np.dtype:
    """numpy structured dtype with the exact layout of a C struct (from cffi's offsets)."""
    t = ffi.typeof(ctype) if isinstance(ctype, str) else ctype
    prim = {"float": np.float32, "int32_t": np.int32, "uint32_t": np.uint32, "int": np.intc}
    names, formats, offsets = [], [], []
    def fmt(ft):
        if ft.kind == "struct":
            return _np_dtype(ffi, ft)
        if ft.kind == "array":
            return (fmt(ft.item), (ft.length,))
        if ft.kind == "primitive" and ft.cname in prim:
            return prim[ft.cname]
        if ft.kind == "pointer":          # a channel's law: an address, as an integer
            return np.uintp
        raise TypeError(f"{t.cname}: no numpy equivalent for {ft.cname}")
    prim.update({"uint8_t": np.uint8, "uint16_t": np.uint16})
    for name, field in t.fields:
        formats.append(fmt(field.type))
        names.append(name)
        offsets.append(field.offset)
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": ffi.sizeof(t)})
    assert dt.itemsize == ffi.sizeof(t)
    return dt


def make_config(core: CoreLib, cfg: ControllerConfig, ref: ReferenceConfig):
    """A wmr_config_t from the typed configuration (params.fill_config: every member, a
    name that is no choice as a value the C core refuses)."""
    c = core.ffi.new("wmr_config_t *")
    fill_config(c, cfg, ref)
    return c


def first_broken(core: CoreLib, cfg: ControllerConfig, ref: ReferenceConfig) -> str:
    """The parameter the C core's validation names ("" when the set is valid)."""
    bad = core.ffi.new("wmr_param_t *")
    core.lib.wmr_validate(make_config(core, cfg, ref), bad)
    return core.ffi.string(core.lib.wmr_param_name(bad[0])).decode()


class CoreController:
    """N robots' controllers in the C core, with the golden model's interface."""

    def __init__(self, cfg: ControllerConfig | None, ref: ReferenceConfig | None, n: int = 1,
                 core: CoreLib | None = None, cfg_c=None):
        """From the typed configuration, or (``cfg_c``) from a wmr_config_t as received."""
        self.core = core = core or load()
        ffi, lib = core.ffi, core.lib
        self.n = n
        self.cfg_c = cfg_c if cfg_c is not None else make_config(core, cfg, ref)
        self.ctx = ffi.new("wmr_ctx_t[]", n)
        bad = ffi.new("wmr_param_t *")
        for i in range(n):
            if lib.wmr_init(self.ctx + i, self.cfg_c, bad) != lib.WMR_OK:
                name = ffi.string(lib.wmr_param_name(bad[0])).decode()
                raise ConfigError(f"the C core refuses the parameters: {name} breaks its rule")
        self.in_dtype = _np_dtype(ffi, "wmr_input_t")
        self.out_dtype = _np_dtype(ffi, "wmr_output_t")
        self.ctx_dtype = _np_dtype(ffi, "wmr_ctx_t")
        self._in = ffi.new("wmr_input_t[]", n)
        self._out = ffi.new("wmr_output_t[]", n)
        self._in_np = np.frombuffer(ffi.buffer(self._in), self.in_dtype)
        self._out_np = np.frombuffer(ffi.buffer(self._out), self.out_dtype)
        self._ctx_np = np.frombuffer(ffi.buffer(self.ctx), self.ctx_dtype)

    def _each(self, fn, mask) -> None:
        mask = np.ones(self.n, bool) if mask is None else np.asarray(mask, bool)
        for i in np.flatnonzero(mask):
            fn(self.ctx + int(i))

    def reset(self, mask=None) -> None:
        self._each(self.core.lib.wmr_reset, mask)

    def start(self, mask=None) -> np.ndarray:
        """IDLE -> RUN where ready (as the golden model); returns the robots that started."""
        mask = np.ones(self.n, bool) if mask is None else np.asarray(mask, bool)
        before = self._ctx_np["mode"] == self.core.lib.WMR_MODE_RUN
        for i in np.flatnonzero(mask):
            self.core.lib.wmr_start(self.ctx + int(i))
        return mask & ~before & (self._ctx_np["mode"] == self.core.lib.WMR_MODE_RUN)

    def ready(self) -> np.ndarray:
        """The robots a start would not refuse as not ready (wmr_ready)."""
        return np.array([bool(self.core.lib.wmr_ready(self.ctx + i)) for i in range(self.n)])

    def stop(self, mask=None) -> None:
        self._each(self.core.lib.wmr_stop, mask)

    def step(self, k: int, frame: dict[str, np.ndarray], kind: str = "measured") -> dict[str, np.ndarray]:
        """One step of every robot (one C call for all of them); frames as the golden model's."""
        return outputs_as_columns(self.step_records(k, frame, kind))

    def step_records(self, k: int, frame: dict[str, np.ndarray], kind: str = "measured") -> np.ndarray:
        """As ``step``, the outputs as the n wmr_output_t records themselves (a buffer the
        next step overwrites): a run keeps them and names their columns once, at its end."""
        self._in_np["k"] = k
        if kind == "raw":
            self._in_np["kind"] = self.core.lib.WMR_FRAME_RAW
            for f in RAW_FIELDS:
                self._in_np["raw"][f] = frame[f]
        elif kind == "measured":
            self._in_np["kind"] = self.core.lib.WMR_FRAME_MEASURED
            for f in MEASURED_FIELDS:
                self._in_np["measured"][f] = frame[f]
        else:
            raise ValueError(f"unknown frame kind {kind!r}")
        self.core.lib.wmr_step_many(self.ctx, self.n, self._in, self._out)
        return self._out_np

    def pose_covariance(self) -> dict[str, np.ndarray]:
        """The estimator's covariance of the pose after the last step (frontend.POSE_COVARIANCE)."""
        return pose_covariance_columns(self._ctx_np["fe"]["P"])

    def state(self) -> dict[str, np.ndarray]:
        """The controller state after the last step, named as lockstep compares it."""
        c = self._ctx_np
        out = {}
        for p, i in (("v_", self.core.lib.WMR_CH_V), ("w_", self.core.lib.WMR_CH_OMEGA)):
            for f in ("z1", "z2", "yhat", "dhat", "I"):
                out[p + f] = c["ch"][:, i]["st"][f].copy()
        out.update(xr_state=c["xr"].copy(), yr_state=c["yr"].copy(), thetar_state=c["thetar"].copy(),
                   mode=c["mode"].astype(np.int8), fault=c["fault"].astype(np.int8))
        fe = c["fe"]
        out.update(fe_bias=fe["bias"].copy(), fe_calib_sum=fe["calib_sum"].astype(np.int64),
                   fe_calib_count=fe["calib_count"].astype(np.int64), fe_calibrated=fe["calibrated"].astype(bool),
                   fe_enc_init=fe["enc_init"].astype(bool), fe_prev_L=fe["prev_L"].astype(np.int64),
                   fe_prev_R=fe["prev_R"].astype(np.int64))
        for a in ("enc", "imu", "mag", "uwb"):
            out[f"fe_age_{a}"] = fe[f"age_{a}"].astype(np.int64)
        out["fe_gbias"] = fe["gbias"].copy()
        for i, e in enumerate(P_ENTRIES):
            out[f"fe_P{e}"] = fe["P"][:, i].copy()
        out["fe_head"] = fe["head"].astype(np.int64)
        out.update(fe_phase=fe["phase"].astype(np.int64), fe_refused=fe["refused"].astype(np.int64),
                   fe_start_x=fe["start_x"].copy(), fe_start_y=fe["start_y"].copy())
        return out

    def run_frames(self, frames: np.ndarray, robot: int = 0) -> np.ndarray:
        """Run robot ``robot`` over a structured array of wmr_input_t frames (``frame_array``)
        inside C; returns the structured wmr_output_t array."""
        ffi = self.core.ffi
        n = len(frames)
        frames = np.ascontiguousarray(frames, self.in_dtype)
        out = np.zeros(n, self.out_dtype)
        self.core.lib.wmr_run(self.ctx + robot, n, ffi.cast("wmr_input_t *", ffi.from_buffer(frames)),
                              ffi.cast("wmr_output_t *", ffi.from_buffer(out, require_writable=True)))
        return out

    def frame_array(self, k: np.ndarray, meas: dict[str, np.ndarray]) -> np.ndarray:
        """wmr_input_t frames (measured-state kind) from step indices and measurements."""
        frames = np.zeros(len(k), self.in_dtype)
        frames["k"] = k
        frames["kind"] = self.core.lib.WMR_FRAME_MEASURED
        for f in MEASURED_FIELDS:
            frames["measured"][f] = meas[f]
        return frames


def pose_covariance_columns(P: np.ndarray) -> dict[str, np.ndarray]:
    """The pose's covariance columns (frontend.POSE_COVARIANCE) of the C core's P, the
    10 entries of P_ENTRIES along the last axis (a ctx's, (N, 10); a run's, (steps, N, 10))."""
    return {c: P[..., P_ENTRIES.index(e)].astype(np.float64) for c, e in POSE_COVARIANCE.items()}


def _field_word(dtype: np.dtype, name: str) -> tuple[int, np.dtype]:
    """The word index in a wmr_output_t record of output ``name`` (v_z1: the v channel's
    z1), and its type."""
    if name[:2] in ("v_", "w_") and name[2:] in CHANNEL_FIELDS:
        inner, base = dtype.fields[name[0]]
        t, off = inner.fields[name[2:]][:2]
        off += base
    else:
        t, off = dtype.fields[name][:2]
    if t.itemsize != 4 or off % 4:
        raise TypeError(f"wmr_output_t's {name} is not a 4-byte word ({t} at byte {off})")
    return off // 4, t


#: records transposed at a time by outputs_as_columns
_BLOCK = 4096


def outputs_as_columns(out: np.ndarray) -> dict[str, np.ndarray]:
    """wmr_output_t records (a contiguous 1-D array) as the golden model's output names
    (v_z1, w_dhat, ...). Every field of the struct is a 4-byte word, so the records are
    transposed once as words, and each column is its word's row seen as the field's
    type (the same bits), converted where the golden model's type differs: one pass over
    the records instead of one a field."""
    records = np.ascontiguousarray(out).view(np.uint32).reshape(len(out), out.dtype.itemsize // 4)
    # transposed a block of records at a time: a block's words stay in the cache (one
    # np.transpose of the whole is ten times slower here)
    words = np.concatenate([records[i:i + _BLOCK].T for i in range(0, len(out), _BLOCK)], axis=1) if len(out) \
        else records.T.copy()
    cols = {}
    for f in FLOAT_FIELDS:
        w, t = _field_word(out.dtype, f)
        cols[f] = words[w].view(t)
    for f, target in INT_FIELDS.items():
        w, t = _field_word(out.dtype, f)
        cols[f] = words[w].view(t).astype(target)
    return cols

