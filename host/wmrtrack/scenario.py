"""Scenario files (TOML): one run's plant, disturbances, actuator, reference and controller.

A scenario is named by a file in ``wmrtrack/scenarios/`` (``paper`` is
``scenarios/paper.toml``) or given as a path. ``[scenario] extends = "paper"`` starts
from another scenario (a built-in name, or a path relative to the file that says it)
and overrides what the file sets (tables merge key by key; an
array of tables such as ``[[disturbance]]``, or a table whose ``kind`` changes, is
replaced whole). Every key is checked:
an unknown key, a wrong type or a value that breaks a rule is refused with the file,
the table and the key. The README documents every table and key.
"""

from __future__ import annotations

import math
import tomllib
import typing
from dataclasses import MISSING, dataclass, fields, is_dataclass, replace
from importlib import resources
from pathlib import Path

from .config import (REFERENCE_KEYS, ChannelGains, ConfigError, ControllerConfig, FrontEnd, Pwm, ReferenceConfig,
                     Safety, check_rules, validate_controller, validate_reference)
from .sim.plant import MAX_SUBSTEPS, PlantParams, validate_plant
from .sim.sensors import SensorSim, validate_sensor_sim
from .sim.actuators import ACTUATORS
from .sim.disturbances import DISTURBANCES
from .sim.events import EVENTS


class ScenarioError(ConfigError):
    """A scenario file that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class InitialState:
    """The robot's state at t = 0 (m, m, rad, m/s, rad/s)."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    v: float = 0.0
    omega: float = 0.0


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration: float          # s
    seed: int
    plant: PlantParams
    initial: InitialState
    substeps: int
    actuator: object
    disturbances: tuple
    reference: ReferenceConfig
    controller: ControllerConfig
    sensors: SensorSim = SensorSim()
    source: str = ""         # the file it was read from
    events: tuple = ()       # sim/events.py: what happens once, at a time of the run

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.controller.Ts))


def scenario_dir() -> Path:
    return Path(str(resources.files("wmrtrack") / "scenarios"))


def list_scenarios() -> list[Scenario]:
    return [load_scenario(p) for p in sorted(scenario_dir().glob("*.toml"))]


def resolve(name_or_path: str | Path, relative_to: Path | None = None) -> Path:
    """A scenario's file: a path (relative to ``relative_to``, the folder of the file
    that names it, when given) or the name of a built-in scenario."""
    p = Path(name_or_path)
    if relative_to is not None and not p.is_absolute():
        p = relative_to / p
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ScenarioError(f"scenario file {p} does not exist")
        return p
    candidate = scenario_dir() / f"{name_or_path}.toml"
    if not candidate.is_file():
        known = ", ".join(sorted(q.stem for q in scenario_dir().glob("*.toml")))
        raise ScenarioError(f"unknown scenario {str(name_or_path)!r}; known: {known}")
    return candidate


def _read(path: Path, chain: tuple[Path, ...] = ()) -> dict:
    """The merged TOML tables of ``path`` and the scenarios it extends."""
    if path.resolve() in chain:
        raise ScenarioError(f"{path}: 'extends' forms a cycle")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    base_name = data.get("scenario", {}).get("extends")
    if base_name is None:
        return data
    if not isinstance(base_name, str):
        raise ScenarioError(f"{path}: [scenario] key 'extends' must be a string")
    try:        # relative to the file that says it, as includes are everywhere
        base_path = resolve(base_name, relative_to=path.parent)
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: [scenario] extends = {base_name!r}: {exc}") from None
    base = _read(base_path, chain + (path.resolve(),))
    return _merge(base, data)


def _merge(base: dict, over: dict) -> dict:
    """Tables merge key by key; an array of tables, or a table whose ``kind`` changes
    (another reference or actuator model), is replaced whole."""
    out = dict(base)
    for key, val in over.items():
        kind_changes = isinstance(val, dict) and "kind" in val and out.get(key, {}).get("kind") != val["kind"]
        if isinstance(val, dict) and isinstance(out.get(key), dict) and not kind_changes:
            out[key] = _merge(out[key], val)
        else:
            out[key] = val
    return out


class _Reader:
    """Takes typed values out of one TOML table, refusing unknown keys and wrong types."""

    def __init__(self, path: Path, table: str, data):
        if not isinstance(data, dict):
            raise ScenarioError(f"{path}: [{table}] must be a table")
        self.path, self.table, self.data = path, table, dict(data)

    def error(self, key: str, msg: str) -> ScenarioError:
        where = f"[{self.table}]" if self.table else "top level"
        return ScenarioError(f"{self.path}: {where} key '{key}' {msg}")

    def take(self, key: str, kind, default=MISSING):
        if key not in self.data:
            if default is MISSING:
                raise self.error(key, "is required")
            return default
        val = self.data.pop(key)
        if kind is bool:
            if not isinstance(val, bool):
                raise self.error(key, f"must be true or false, got {type(val).__name__} {val!r}")
            return val
        if kind is float:
            if isinstance(val, bool) or not isinstance(val, (int, float)):
                raise self.error(key, f"must be a number, got {type(val).__name__} {val!r}")
            return float(val)
        if kind is int:
            if isinstance(val, bool) or not isinstance(val, int):
                raise self.error(key, f"must be an integer, got {type(val).__name__} {val!r}")
            return val
        if kind is str:
            if not isinstance(val, str):
                raise self.error(key, f"must be a string, got {type(val).__name__} {val!r}")
            return val
        if kind is list:
            if not isinstance(val, list):
                raise self.error(key, f"must be an array of tables, got {type(val).__name__}")
            return val
        if kind is dict:
            if not isinstance(val, dict):
                raise self.error(key, f"must be a table, got {type(val).__name__}")
            return val
        raise AssertionError(kind)

    def dataclass(self, cls, skip=(), **overrides):
        """Fill dataclass ``cls`` from this table's scalar keys (types from its annotations)."""
        hints = typing.get_type_hints(cls)
        kw = dict(overrides)
        for f in fields(cls):
            if f.name in kw or f.name in skip:
                continue
            kind = hints[f.name]
            if is_dataclass(kind):
                continue
            if f.name in self.data:
                kw[f.name] = self.take(f.name, kind)
            elif f.default is MISSING and f.default_factory is MISSING:
                raise self.error(f.name, "is required")
        return cls(**kw)

    def done(self) -> None:
        if self.data:
            key = sorted(self.data)[0]
            raise self.error(key, "is unknown")


def _model(path: Path, table: str, spec, registry: dict):
    r = _Reader(path, table, spec)
    kind = r.take("kind", str)
    if kind not in registry:
        raise r.error("kind", f"= {kind!r} is not one of {sorted(registry)}")
    try:
        model = r.dataclass(registry[kind])
    except ConfigError as exc:
        raise ScenarioError(f"{path}: [{table}] key {exc}") from None
    r.done()
    return model


def _channel(path: Path, data: dict, ch: str, plant: PlantParams) -> ChannelGains:
    r = _Reader(path, f"controller.{ch}", data)
    b0 = r.data.get("b0")
    if isinstance(b0, str):
        if b0 != "plant":
            raise r.error("b0", f"must be a number or \"plant\", got {b0!r}")
        r.data.pop("b0")
        gains = r.dataclass(ChannelGains, b0=plant.b0_v if ch == "v" else plant.b0_omega)
    else:
        gains = r.dataclass(ChannelGains)
    r.done()
    return gains


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read, check and resolve a scenario; raises ScenarioError or ConfigError."""
    path = resolve(name_or_path)
    data = _read(path)
    top = _Reader(path, "", data)

    meta = _Reader(path, "scenario", top.take("scenario", dict, {}))
    meta.take("extends", str, None)
    name = meta.take("name", str, path.stem)
    description = meta.take("description", str, "")
    duration = meta.take("duration", float)
    seed = meta.take("seed", int, 0)
    meta.done()
    if not (duration > 0 and math.isfinite(duration)):
        raise meta.error("duration", f"= {duration!r} violates duration > 0 and finite")

    pr = _Reader(path, "plant", top.take("plant", dict, {}))
    initial_tbl = pr.take("initial", dict, {})
    substeps = pr.take("substeps", int, 10)
    plant = pr.dataclass(PlantParams)
    pr.done()
    if not 1 <= substeps <= MAX_SUBSTEPS:
        raise pr.error("substeps", f"= {substeps} violates 1 <= substeps <= {MAX_SUBSTEPS}")
    ir = _Reader(path, "plant.initial", initial_tbl)
    initial = ir.dataclass(InitialState)
    ir.done()
    try:
        check_rules(initial)
    except ConfigError as exc:
        raise ScenarioError(f"{path}: [plant.initial] key {exc}") from None
    try:
        validate_plant(plant)
    except ConfigError as exc:
        raise ScenarioError(f"{path}: {exc}") from None

    actuator = _model(path, "actuator", top.take("actuator", dict, {"kind": "ideal"}), ACTUATORS)
    disturbances = tuple(_model(path, f"disturbance #{i + 1}", spec, DISTURBANCES)
                         for i, spec in enumerate(top.take("disturbance", list, [])))
    events = tuple(_model(path, f"event #{i + 1}", spec, EVENTS)
                   for i, spec in enumerate(top.take("event", list, [])))

    rr = _Reader(path, "reference", top.take("reference", dict))
    kind = rr.take("kind", str)
    if kind not in REFERENCE_KEYS:
        raise rr.error("kind", f"= {kind!r} is not one of {sorted(REFERENCE_KEYS)}")
    allowed = {"x0", "y0", "theta0", *REFERENCE_KEYS[kind]}
    extra = sorted(set(rr.data) - allowed)
    if extra:
        raise rr.error(extra[0], f"is unknown for kind {kind!r} (allowed: {', '.join(sorted(allowed))})")
    for key in REFERENCE_KEYS[kind]:
        if key not in rr.data:
            raise rr.error(key, f"is required for kind {kind!r}")
    reference = rr.dataclass(ReferenceConfig, kind=kind)
    rr.done()

    cr = _Reader(path, "controller", top.take("controller", dict))
    v_tbl = cr.take("v", dict)
    w_tbl = cr.take("omega", dict)
    sr = _Reader(path, "controller.safety", cr.take("safety", dict, {}))
    safety = sr.dataclass(Safety)
    sr.done()
    fr = _Reader(path, "controller.frontend", cr.take("frontend", dict, {}))
    anchors = fr.data.pop("anchors", None)
    frontend = fr.dataclass(FrontEnd, skip=("anchors",))
    fr.done()
    if anchors is not None:
        ok = (isinstance(anchors, list) and len(anchors) == 3
              and all(isinstance(a, list) and len(a) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                                  for v in a) for a in anchors))
        if not ok:
            raise fr.error("anchors", f"must be three [x, y] pairs of numbers, got {anchors!r}")
        frontend = replace(frontend, anchors=tuple((float(a[0]), float(a[1])) for a in anchors))
    pw = _Reader(path, "controller.pwm", cr.take("pwm", dict, {}))
    pwm = pw.dataclass(Pwm)
    pw.done()
    controller = cr.dataclass(ControllerConfig, v=_channel(path, v_tbl, "v", plant),
                              omega=_channel(path, w_tbl, "omega", plant), safety=safety,
                              frontend=frontend, pwm=pwm)
    cr.done()
    snr = _Reader(path, "sensors", top.take("sensors", dict, {}))
    sensors = snr.dataclass(SensorSim)
    snr.done()
    broken = validate_sensor_sim(sensors)
    if broken:
        raise ScenarioError(f"{path}: invalid sensors:\n  " + "\n  ".join(broken))
    top.done()

    try:
        validate_reference(reference)
        validate_controller(controller)
    except ConfigError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    try:
        check_duration(duration, controller.Ts, "[scenario] duration =")
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    return Scenario(name=name, description=description, duration=duration, seed=seed, plant=plant,
                    initial=initial, substeps=substeps, actuator=actuator, disturbances=disturbances,
                    reference=reference, controller=controller, sensors=sensors, source=str(path),
                    events=events)


#: a run is recorded in memory, about 90 columns of 8 bytes per step and robot: at most
#: this many steps per robot (2 GiB of record; 8.3 hours at Ts = 10 ms)
MAX_STEPS = (2 << 30) // (90 * 8)


def check_duration(duration: float, Ts: float, what: str) -> None:
    """A duration that gives at least one step and a record that fits in memory."""
    if not (duration > 0 and math.isfinite(duration)):
        raise ScenarioError(f"{what} {duration!r} violates duration > 0 and finite")
    steps = int(round(duration / Ts))
    if steps < 1:
        raise ScenarioError(f"{what} {duration!r} s is shorter than one control period (Ts = {Ts:g} s)")
    if steps > MAX_STEPS:
        raise ScenarioError(f"{what} {duration!r} s is {steps:.3g} steps; a run is recorded in memory and at most "
                            f"{MAX_STEPS} steps ({MAX_STEPS * Ts / 3600:.1f} h at Ts = {Ts:g} s) fit its 2 GiB")


def with_duration(sc: Scenario, duration: float | None) -> Scenario:
    if duration is None:
        return sc
    check_duration(duration, sc.controller.Ts, "--duration")
    return replace(sc, duration=duration)
