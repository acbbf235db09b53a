"""The one parameter table (firmware/core/params.toml) and what is generated from it:
the C core and the Python side name, default and check every parameter alike, and the
table's own language refuses what it cannot read, by name."""

import sys
from pathlib import Path

import numpy as np
import pytest

from wmrtrack import core
from wmrtrack.config import ChannelGains, ControllerConfig, FrontEnd, Pwm, ReferenceConfig, Safety, broken_rules
from wmrtrack.params import CHOICES, DEFAULT, NAMES, PARAMS, controller_rules, reference_rules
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
    lib, ffi = core.load().lib, core.load().ffi
    assert lib.WMR_P_COUNT == len(PARAMS) + 1
    for i in range(lib.WMR_P_COUNT):
        assert ffi.string(lib.wmr_param_name(i)).decode() == NAMES[i], i
    assert ffi.string(lib.wmr_param_name(lib.WMR_P_COUNT)).decode() == "?"


def test_the_c_default_is_the_table_default_filled_by_python():
    """wmr_config_default (the C back-end's literals) and params.fill_config of the
    table's Python defaults (the Python back-end's) give the same bytes."""
    c = core.load()
    want = c.ffi.new("wmr_config_t *")
    c.lib.wmr_config_default(want)
    cfg, ref = default_config()
    got = core.make_config(c, cfg, ref)
    assert bytes(c.ffi.buffer(got)) == bytes(c.ffi.buffer(want))
    assert not broken_rules(cfg, ref, np.float32) and core.first_broken(c, cfg, ref) == ""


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
        assert core.first_broken(core.load(), c2, r2) == name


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
    from wmrtrack.golden.numerics import numerics
    from wmrtrack.golden.reference import Reference
    base = ReferenceConfig(kind, v=0.3, omega=0.2, omega0=0.4, period=3.0, side=0.5, turn_rate=1.0)
    steps = np.arange(400)

    def speeds(ref):
        return np.concatenate(Reference(ref, 0.01, numerics("f32"), 1).velocities(steps))

    want = speeds(base)
    for key in ("v", "omega", "omega0", "period", "side", "turn_rate"):
        changed = speeds(replace(base, **{key: getattr(base, key) * 1.5}))
        assert (not np.array_equal(changed, want)) == (key in REFERENCE_KEYS[kind]), key
