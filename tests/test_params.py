"""The one parameter table (firmware/core/params.toml) and what is generated from it:
the C core and the Python side name, default and check every parameter alike, and the
table's own language refuses what it cannot read, by name."""

import sys
from pathlib import Path

import numpy as np
import pytest

from wmrtrack import sil
from wmrtrack.config import ChannelGains, ControllerConfig, FrontEnd, Pwm, ReferenceConfig, Safety, broken_rules
from wmrtrack.params import CHOICES, DEFAULT, NAMES, PARAMS, RANGES, Range, controller_rules, reference_rules
from wmrtrack.proto.messages import MESSAGES

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools" / "gen"))
import parse  # noqa: E402


def _group(cls, prefix, **extra):
    return cls(**{k.removeprefix(prefix): v for k, v in DEFAULT.items() if k.startswith(prefix)}, **extra)


def default_config() -> tuple[ControllerConfig, ReferenceConfig]:
    """The typed configuration of the table's defaults, every value from DEFAULT."""
    top = {k: v for k, v in DEFAULT.items() if "." not in k}
    cfg = ControllerConfig(**top, v=_group(ChannelGains, "v."), omega=_group(ChannelGains, "omega."),
                           safety=_group(Safety, "safety."), frontend=_group(FrontEnd, "frontend."),
                           pwm=_group(Pwm, "pwm."))
    return cfg, _group(ReferenceConfig, "reference.")


def test_the_c_core_names_every_parameter_as_the_table():
    lib, ffi = sil.load().lib, sil.load().ffi
    assert lib.WMR_P_COUNT == len(PARAMS) + 1
    for i in range(lib.WMR_P_COUNT):
        assert ffi.string(lib.wmr_param_name(i)).decode() == NAMES[i], i
    assert ffi.string(lib.wmr_param_name(lib.WMR_P_COUNT)).decode() == "?"


def test_the_c_default_is_the_table_default_filled_by_python():
    """wmr_config_default (the C back-end's literals) and params.fill_config of the
    table's Python defaults (the Python back-end's) give the same bytes."""
    c = sil.load()
    want = c.ffi.new("wmr_config_t *")
    c.lib.wmr_config_default(want)
    cfg, ref = default_config()
    got = sil.make_config(c, cfg, ref)
    assert bytes(c.ffi.buffer(got)) == bytes(c.ffi.buffer(want))
    assert not broken_rules(cfg, ref, np.float32) and sil.first_broken(c, cfg, ref) == ""


def test_every_parameter_has_a_rule_and_a_wire_field():
    _, rules = parse.load_params()
    named = {r.param.name for r in rules}
    assert named == set(PARAMS), sorted(set(PARAMS) - named)
    wire = {f.map for f in MESSAGES["PARAMS"].fields}
    for p in PARAMS.values():
        assert p.c in wire or f"{p.c}[0][0]" in wire, p.name
    assert {f.map for f in MESSAGES["SET_PARAMS"].fields} | {f.map for f in MESSAGES["SET_TRAJECTORY"].fields} == wire


def test_rules_list_in_the_c_order_with_every_parameter_once_per_rule():
    cfg, ref = default_config()
    names = [n for n, *_ in controller_rules(cfg, np.float32)] + [n for n, *_ in reference_rules(ref, np.float32)]
    _, rules = parse.load_params()
    assert names == [r.param.name for r in rules]
    assert all(ok for _, _, ok, _ in controller_rules(cfg, np.float32))


def test_a_name_that_is_no_choice_is_refused_by_both():
    cfg, ref = default_config()
    for name in CHOICES:
        head, _, key = name.rpartition(".")
        if head == "reference":
            c2, r2 = cfg, ReferenceConfig(**{**ref.__dict__, key: "spiral"})
        elif head:
            c2, r2 = ControllerConfig(**{**cfg.__dict__, head: type(getattr(cfg, head))(
                **{**getattr(cfg, head).__dict__, key: "spiral"})}), ref
        else:
            c2, r2 = ControllerConfig(**{**cfg.__dict__, key: "spiral"}), ref
        assert broken_rules(c2, r2, np.float32)[0][0] == name
        assert sil.first_broken(sil.load(), c2, r2) == name


@pytest.mark.parametrize("src, says", [
    ("v.R > 0 and finite(v.Rx)", "unknown parameter 'v.Rx'"),
    ("v.R > 0 and positive(v.R)", "unknown function 'positive'"),
    ("v.R > 0 )", "')' left over"),
    ("v.R ? 0", "cannot read '? 0'"),
    ("frontend.cpr in {1, v.R}", "numbers in a set"),
])
def test_the_rule_language_refuses_what_it_cannot_read_by_name(src, says):
    params, _ = parse.load_params()
    with pytest.raises((ValueError, AssertionError)) as exc:
        parse.parse_expr(src, {p.name: p for p in params})
    assert says in str(exc.value)


def test_the_schema_hash_covers_the_parameter_numbering():
    """A NACK names a parameter by its id: a board whose table numbers them otherwise
    must not pass HELLO's schema check."""
    from dataclasses import replace

    from wmrtrack.proto.messages import SCHEMA_HASH
    proto, msgs = parse.load_schema()
    params, _ = parse.load_params()
    assert parse.schema_hash(proto, msgs, params) == SCHEMA_HASH
    a, b = params[0], params[1]
    swapped = [replace(a, id=b.id), replace(b, id=a.id), *params[2:]]
    assert parse.schema_hash(proto, msgs, swapped) != SCHEMA_HASH


@pytest.mark.parametrize("kind", ["circle", "line", "figure8", "square"])
def test_a_kinds_speeds_are_those_its_reference_follows(kind):
    """params.toml's `kinds` (REFERENCE_KEYS): changing a speed listed for a kind
    changes its first 400 steps of (vr, omegar); changing any other changes nothing."""
    from dataclasses import replace

    from wmrtrack.config import REFERENCE_KEYS
    from wmrtrack.numerics import numerics
    from wmrtrack.golden.reference import Reference
    base = ReferenceConfig(kind, v=0.3, omega=0.2, omega0=0.4, period=3.0, side=0.5, turn_rate=1.0)
    steps = np.arange(400)

    def speeds(ref):
        return np.concatenate(Reference(ref, 0.01, numerics("f32"), 1).velocities(steps))

    want = speeds(base)
    for key in ("v", "omega", "omega0", "period", "side", "turn_rate"):
        changed = speeds(replace(base, **{key: getattr(base, key) * 1.5}))
        assert (not np.array_equal(changed, want)) == (key in REFERENCE_KEYS[kind]), key


# ---- ranges (issue 30 §5): every gain and physical constant has one, with its reason ----

def with_value(cfg, ref, name: str, value):
    """(cfg, ref) with the parameter ``name`` set to ``value``."""
    from dataclasses import replace
    head, _, key = name.rpartition(".")
    if head == "reference":
        return cfg, replace(ref, **{key: value})
    if head:
        return replace(cfg, **{head: replace(getattr(cfg, head), **{key: value})}), ref
    return replace(cfg, **{key: value}), ref


def ekf_default():
    """The table's defaults with the EKF on, so that its ranges (rules with `when`) apply."""
    cfg, ref = default_config()
    cfg, ref = with_value(cfg, ref, "frontend.estimator", "ekf")
    cfg, ref = with_value(cfg, ref, "frontend.odometry", True)
    assert not broken_rules(cfg, ref, np.float32) and sil.first_broken(sil.load(), cfg, ref) == ""
    return cfg, ref


def beyond(name: str, r: Range) -> list[float]:
    """The values just outside a range, in float32 (the C core's and the wire's type): the
    next float below its bottom and above its top (or the end itself where open), NaN and
    the infinities (tau_max's +inf, no saturation, is inside); an integer's neighbours."""
    if PARAMS[name].type == "u32":
        return [int(r.lo) - 1 + int(r.lo_open), int(r.hi) + 1 - int(r.hi_open)]
    f32 = np.float32
    below = f32(r.lo) if r.lo_open else np.nextafter(f32(r.lo), f32(-np.inf))
    above = f32(r.hi) if r.hi_open else np.nextafter(f32(r.hi), f32(np.inf))
    out = [float(below), float(above), float("nan"), float("-inf")]
    return out + ([] if name == "tau_max" else [float("inf")])


def test_every_gain_and_physical_constant_has_a_range_with_its_reason():
    """Every float parameter but the choices, the anchors (anchors_span bounds them) and
    the signs has a two-sided range: nothing a real robot cannot have is accepted."""
    floats = {n for n, p in PARAMS.items() if p.type == "f32"}
    assert floats - set(RANGES) == set(), sorted(floats - set(RANGES))
    for name, r in RANGES.items():
        assert r.lo < r.hi and np.isfinite(r.lo) and np.isfinite(r.hi), name
        assert len(r.why) > 10, name


@pytest.mark.parametrize("name", sorted(RANGES))
def test_a_value_beyond_its_range_is_refused_by_both_naming_it(name):
    """Just beyond either end (one float32 step), NaN and the infinities: the Python rules
    (in both precisions) and the C core name the parameter first; its ends themselves
    (where closed) pass its own rule in float32, as the C core evaluates it."""
    cfg0, ref0 = ekf_default()
    r = RANGES[name]
    lib = sil.load()
    for value in beyond(name, r):
        cfg, ref = with_value(cfg0, ref0, name, value)
        for dtype in (np.float32, np.float64):
            broken = broken_rules(cfg, ref, dtype)
            assert broken and broken[0][0] == name, (value, dtype, broken[:1])
        assert sil.first_broken(lib, cfg, ref) == name, value
    for end, is_open in ((r.lo, r.lo_open), (r.hi, r.hi_open)):
        if is_open:
            continue
        value = float(np.float32(end)) if PARAMS[name].type == "f32" else int(end)
        cfg, ref = with_value(cfg0, ref0, name, value)
        rules = controller_rules(cfg, np.float32) if not name.startswith("reference.") else \
            reference_rules(ref, np.float32)
        own = [ok for n, _, ok, msg in rules if n == name and "<=" in msg]
        assert own and own[0], (name, value)


@pytest.mark.parametrize("value", [2, 255, 0xFFFFFFFF])
def test_a_bool_is_zero_or_one_in_both(value):
    """frontend.odometry (a C uint32_t) accepted 2 and 255 and a board echoed 255."""
    cfg, ref = with_value(*default_config(), "frontend.odometry", value)
    assert broken_rules(cfg, ref, np.float32)[0][0] == "frontend.odometry"
    lib = sil.load()
    cc = sil.make_config(lib, *default_config())
    cc.frontend.odometry = value                      # what a SET_PARAMS frame can carry
    bad = lib.ffi.new("wmr_param_t *")
    assert lib.lib.wmr_validate(cc, bad) == lib.lib.WMR_E_PARAM
    assert lib.ffi.string(lib.lib.wmr_param_name(bad[0])).decode() == "frontend.odometry"
    for ok in (0, 1):
        cc.frontend.odometry = ok
        assert lib.lib.wmr_validate(cc, bad) == lib.lib.WMR_OK, ok
