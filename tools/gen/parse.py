"""The sources of the generated files, read and checked: the protocol schema
(firmware/proto/messages.toml), the parameter table (firmware/core/params.toml) and its
rule language. The back-ends (gen_c.py, gen_python.py) only render what this returns,
as pymavlink's mavparse stands apart from mavgen_c and mavgen_python."""

from __future__ import annotations

import re
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "host"))

SCHEMA = ROOT / "firmware" / "proto" / "messages.toml"
PARAMS = ROOT / "firmware" / "core" / "params.toml"

CTYPES = {"u8": ("uint8_t", 1), "u16": ("uint16_t", 2), "u32": ("uint32_t", 4), "i8": ("int8_t", 1),
          "i16": ("int16_t", 2), "i32": ("int32_t", 4), "f32": ("float", 4)}
CHANNELS = ("v", "omega")


def c_literal(v: np.float32) -> str:
    """Exact C99 hex float literal of a float32 (e.g. 0x1.921fb6p+1f)."""
    if v == 0:
        return "0.0f"
    h = float(v).hex()                      # like '0x1.921fb60000000p+1'
    mant, exp = h.split("p")
    mant = mant.rstrip("0")
    if mant.endswith("."):
        mant += "0"
    return f"{mant}p{exp}f"


# ---- parameters ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Param:
    id: int
    name: str          # the golden model's: "v.alpha2", "frontend.cpr", "reference.kind"
    c: str             # member path in wmr_config_t: "v.alpha2", "frontend.cpr", "ref.kind"
    type: str          # f32 u32 i32 bool enum f32[3][2]
    wire: str          # field type on the wire (f32 for an array's elements)
    unit: str
    default: object    # the Python value: float, int, bool, choice name, ((x, y), ...)
    doc: str
    choices: tuple = ()
    c_values: tuple = ()
    required: bool = False   # the Python dataclass has no default: a scenario names it
    py_default: object = None  # the Python dataclass's default where it is not `default`
    kinds: tuple = ()        # a reference speed: the kinds it applies to
    c_count: str = ""        # an enum whose C values the core counts itself: one_of(x) is x < c_count

    @property
    def group(self) -> str:
        """'reference' (SET_TRAJECTORY) or 'controller' (SET_PARAMS)."""
        return "reference" if self.name.startswith("reference.") else "controller"

    @property
    def enum(self) -> str:
        """Its wmr_param_t member: WMR_P_V_ALPHA2, WMR_P_FE_CPR, WMR_P_REF_KIND."""
        head, _, rest = self.name.rpartition(".")
        prefix = {"": "", "safety": "", "frontend": "FE_", "reference": "REF_", "pwm": "PWM_",
                  "v": "V_", "omega": "OMEGA_"}[head]
        return "WMR_P_" + (prefix + rest).upper()

    def wire_fields(self) -> list[tuple[str, str, str]]:
        """(field name, type, C path) of its SET_PARAMS/PARAMS fields."""
        name = self.c.replace(".", "_")
        if self.type == "f32[3][2]":
            return [(f"{name}{i}{j}", "f32", f"{self.c}[{i}][{j}]") for i in range(3) for j in range(2)]
        return [(name, self.wire, self.c)]


@dataclass(frozen=True)
class Rule:
    param: Param
    holds: tuple       # parsed expression
    when: tuple | None
    text: str          # holds (and when) as written, {ch} filled in
    why: str
    channel: str | None  # "v" / "omega" for a channel's rule


def _expand(rows: list[dict], key: str):
    """Yield (row, channel): channel None for a row without ``key``, and each run of rows
    with it repeated for "v", then for "omega"."""
    i = 0
    while i < len(rows):
        if not rows[i].get(key):
            yield rows[i], None
            i += 1
            continue
        j = i
        while j < len(rows) and rows[j].get(key):
            j += 1
        for ch in CHANNELS:
            for row in rows[i:j]:
                yield row, ch
        i = j


def _python_default(typ: str, v):
    if typ == "f32[3][2]":
        return tuple(tuple(float(x) for x in row) for row in v)
    if typ == "f32":
        return float(v)
    return v


def load_params() -> tuple[list[Param], list[Rule]]:
    data = tomllib.loads(PARAMS.read_text())
    params: list[Param] = []
    for row, ch in _expand(data["param"], "channel"):
        typ = row["type"]

        def pick(v):
            """A channel's own of a [v, omega] pair; anything else as it is."""
            return v[CHANNELS.index(ch)] if ch and isinstance(v, list) and typ != "f32[3][2]" else v
        name = f"{ch}.{row['name']}" if ch else row["name"]
        wire = row.get("wire", {"f32": "f32", "f32[3][2]": "f32", "u32": "u32", "i32": "i32"}.get(typ, ""))
        assert wire in CTYPES, f"params.toml {name}: wire type {wire!r}"
        choices = tuple(row.get("choices", ()))
        assert (typ == "enum") == bool(choices), f"params.toml {name}: choices go with type enum"
        c_values = tuple(row.get("c_values", ()))
        assert not c_values or len(c_values) == len(choices), f"params.toml {name}: a C value per choice"
        default = _python_default(typ, pick(row["default"]))
        assert typ != "enum" or default in choices, f"params.toml {name}: default not a choice"
        py_default = _python_default(typ, row["py_default"]) if "py_default" in row else default
        assert not (row.get("required") and "py_default" in row), f"params.toml {name}: required or py_default"
        params.append(Param(pick(row["id"]), name, f"{ch}.{row['c']}" if ch else row["c"], typ, wire,
                            row["unit"], default, row["doc"], choices, c_values, bool(row.get("required")),
                            py_default, tuple(row.get("kinds", ())), row.get("c_count", "")))
    ids = sorted(p.id for p in params)
    assert ids == list(range(1, len(params) + 1)), "params.toml: ids must be 1..N, each once"
    assert len({p.name for p in params}) == len(params), "params.toml: a name twice"
    by_name = {p.name: p for p in params}
    for p in params:
        assert set(p.kinds) <= set(by_name["reference.kind"].choices), f"params.toml {p.name}: kinds must be reference kinds"
    marked = [{**r, "_channel": r["param"].startswith("{ch}.")} for r in data["rule"]]
    rules = [_rule(row, ch, by_name) for row, ch in _expand(marked, "_channel")]
    groups = [r.param.group for r in rules]
    assert groups == sorted(groups), "params.toml: the reference's rules come after the controller's"
    return params, rules


def load_classes() -> list[tuple[str, str, str]]:
    """(class name, group, docstring) of the Python dataclasses, in the table's order;
    group "" is the top level, "v" stands for both channels."""
    data = tomllib.loads(PARAMS.read_text())
    return [(name, c["group"], c["doc"]) for name, c in data["class"].items()]


def _rule(row: dict, ch: str | None, by_name: dict[str, Param]) -> Rule:
    fill = (lambda s: s.replace("{ch}", ch)) if ch else (lambda s: s)
    name = fill(row["param"])
    assert name in by_name, f"params.toml rule for unknown parameter {name!r}"
    holds_src, when_src = fill(row["holds"]), fill(row["when"]) if "when" in row else None
    holds, when = parse_expr(holds_src, by_name), (parse_expr(when_src, by_name) if when_src else None)
    text = holds_src + (f" when {when_src}" if when_src else "")
    return Rule(by_name[name], holds, when, text, row["why"], ch)


# ---- the rule language --------------------------------------------------------------------
# Expressions parse into tuples: ("num", value) ("str", s) ("param", Param)
# ("call", name, args) ("bin", op, a, b) ("cmp", [a, op, b, op, c ...]) ("in", a, [numbers])
# ("and"/"or", a, b) ("not", a).

BUILTINS = {"finite", "one_of", "integer", "boolean"}
CUSTOM = {"boundary_layer", "anchors_span", "ekf_history"}
_TOKEN = re.compile(r"\s*(?:(\d+\.?\d*(?:e[-+]?\d+)?)|('[^']*')|([A-Za-z_][A-Za-z_0-9.]*)|(<=|>=|==|!=|[<>+\-*/(){},]))")


def _tokens(src: str) -> list[str]:
    out, pos = [], 0
    src = src.rstrip()
    while pos < len(src):
        m = _TOKEN.match(src, pos)
        if not m or m.end() == pos:
            raise ValueError(f"params.toml: cannot read {src[pos:].lstrip()!r} in {src!r}")
        out.append(m.group(0).strip())
        pos = m.end()
    return out


def parse_expr(src: str, by_name: dict[str, Param]) -> tuple:
    toks = _tokens(src)
    pos = 0

    def peek():
        return toks[pos] if pos < len(toks) else ""

    def take(expect=None):
        nonlocal pos
        t = peek()
        if expect is not None and t != expect:
            raise ValueError(f"params.toml: expected {expect!r}, found {t!r} in {src!r}")
        pos += 1
        return t

    def p_or():
        a = p_and()
        while peek() == "or":
            take()
            a = ("or", a, p_and())
        return a

    def p_and():
        a = p_not()
        while peek() == "and":
            take()
            a = ("and", a, p_not())
        return a

    def p_not():
        if peek() == "not":
            take()
            return ("not", p_not())
        return p_cmp()

    def p_cmp():
        a = p_sum()
        if peek() == "in":
            take()
            take("{")
            values = [p_unary()]
            while peek() == ",":
                take()
                values.append(p_unary())
            take("}")
            assert all(v[0] == "num" for v in values), f"params.toml: numbers in a set, {src!r}"
            return ("in", a, [v[1] for v in values])
        chain = [a]
        while peek() in ("<", "<=", ">", ">=", "==", "!="):
            chain += [take(), p_sum()]
        return ("cmp", chain) if len(chain) > 1 else a

    def p_sum():
        a = p_prod()
        while peek() in ("+", "-"):
            a = ("bin", take(), a, p_prod())
        return a

    def p_prod():
        a = p_unary()
        while peek() in ("*", "/"):
            a = ("bin", take(), a, p_unary())
        return a

    def p_unary():
        if peek() == "-":
            take()
            a = p_unary()
            return ("num", -a[1]) if a[0] == "num" else ("bin", "-", ("num", 0), a)
        return p_atom()

    def p_atom():
        t = take()
        if t == "(":
            a = p_or()
            take(")")
            return a
        if t[:1].isdigit():
            return ("num", float(t) if any(ch in t for ch in ".e") else int(t))
        if t.startswith("'"):
            return ("str", t[1:-1])
        if peek() == "(":
            take()
            args = []
            while peek() != ")":
                args.append(p_or())
                if peek() == ",":
                    take()
            take(")")
            assert t in BUILTINS | CUSTOM, f"params.toml: unknown function {t!r} in {src!r}"
            return ("call", t, args)
        assert t in by_name, f"params.toml: unknown parameter {t!r} in {src!r}"
        return ("param", by_name[t])

    tree = p_or()
    if pos != len(toks):
        raise ValueError(f"params.toml: {' '.join(toks[pos:])!r} left over in {src!r}")
    return tree


def number_kind(node) -> str | None:
    """'f' (float), 'u' (uint32_t: u32, bool, enum) or 'i' (int32_t) of a parameter or of
    arithmetic on one; None for a bare literal, which takes its neighbour's kind."""
    if node[0] == "param":
        return {"f32": "f", "f32[3][2]": "f", "i32": "i"}.get(node[1].type, "u")
    if node[0] == "bin":
        return number_kind(node[2]) or number_kind(node[3]) or "f"
    return None


def chain_kind(operands) -> str:
    """The kind a comparison's operands are compared in (float when all are literals)."""
    return next((k for k in map(number_kind, operands) if k), "f")


@dataclass(frozen=True)
class Range:
    """A parameter's range, from a rule ``lo <= p <= hi`` (``<`` where open) written
    alone or as a side of an ``and`` or an ``or`` (tau_max's: the range or inf); where a
    rule has a ``when``, its range applies under it."""
    lo: float
    lo_open: bool
    hi: float
    hi_open: bool
    why: str


def ranges(rules: list[Rule]) -> dict[str, Range]:
    """Parameter -> its range: the failsafes' limits and every gain's and constant's, for
    config.py and the tests that draw values from the whole accepted space."""
    out = {}
    for r in rules:
        t = r.holds
        candidates = [t] + (list(t[1:]) if t[0] in ("and", "or") else [])
        for node in candidates:
            if node[0] == "cmp" and len(node[1]) == 5:
                lo, op1, p, op2, hi = node[1]
                if (lo[0], p[0], hi[0]) == ("num", "param", "num") and p[1] is r.param \
                        and op1 in ("<", "<=") and op2 in ("<", "<="):
                    out[r.param.name] = Range(float(lo[1]), op1 == "<", float(hi[1]), op2 == "<", r.why)
                    break
    return out


# ---- protocol -----------------------------------------------------------------------------

def load_schema() -> tuple[dict, list[dict]]:
    """(protocol, messages): each message's fields as dicts, those of `fields_from`
    (parameter groups of params.toml) in place of a hand-written list."""
    data = tomllib.loads(SCHEMA.read_text())
    params, _ = load_params()
    msgs = []
    for m in data["message"]:
        fields = []
        for group in m.get("fields_from", ()):
            for p in params:
                if p.group == group:
                    fields += [{"name": n, "type": t, "map": path, **({"unit": p.unit} if p.unit else {})}
                               for n, t, path in p.wire_fields()]
        for spec in m.get("fields", ()):
            name, ftype = spec[0], spec[1]
            opts = spec[2] if len(spec) > 2 else {}
            fields.append({"name": name, "type": ftype, **opts})
        msgs.append({**m, "fields": fields})
    ids = [m["id"] for m in msgs]
    assert len(ids) == len(set(ids)), "duplicate message ids"
    return {**data["protocol"], "enums": _enums(data.get("enum", {}))}, msgs


def _enums(tables: dict) -> dict[str, dict]:
    """name -> {"core": bool, "values": [(member, value, label)]}, checked: distinct
    members and values."""
    out = {}
    for name, t in tables.items():
        values = [(str(m), int(v), str(label)) for m, v, label in t["values"]]
        assert len({m for m, _, _ in values}) == len(values), f"enum {name}: a member twice"
        assert len({v for _, v, _ in values}) == len(values), f"enum {name}: a value twice"
        out[name] = {"core": bool(t.get("core", False)), "values": values}
    return out


def char_len(ftype: str) -> int | None:
    m = re.fullmatch(r"char\[(\d+)\]", ftype)
    return int(m.group(1)) if m else None


def signature(m: dict) -> str:
    return m["name"] + ":" + ";".join(f"{f['name']}:{f['type']}" for f in m["fields"])


def seed(m: dict) -> int:
    import crc32c
    return crc32c.crc32c(signature(m).encode())


def schema_hash(proto: dict, msgs: list[dict], params: list[Param] | None = None) -> int:
    """CRC-32C of the protocol version, every enumeration, the parameter numbering (a
    NACK's detail names a parameter by its id) and every message's signature in id order:
    HELLO carries it, so a host tells a board built from another schema by name,
    enumerations and parameter ids included (a renumbered fault code or parameter changes
    no CRC seed)."""
    enums = [f"{name}:" + ",".join(f"{m}={v}" for m, v, _ in e["values"]) for name, e in proto["enums"].items()]
    params = load_params()[0] if params is None else params
    numbering = "params:" + ",".join(f"{p.id}={p.name}" for p in sorted(params, key=lambda p: p.id))
    text = "|".join([f"v{proto['version']}", *enums, numbering,
                     *(signature(m) for m in sorted(msgs, key=lambda m: m["id"]))])
    import crc32c
    return crc32c.crc32c(text.encode())


def payload_size(m: dict) -> tuple[int, bool]:
    """(fixed size, or maximum when the last field is text; variable?)"""
    size, variable = 0, False
    for f in m["fields"]:
        n = char_len(f["type"])
        if n is not None:
            size += n
            variable = True
        else:
            size += CTYPES[f["type"]][1]
    return size, variable


def payload_bounds(m: dict) -> tuple[int, int]:
    """(smallest, largest) payload: equal unless the message ends in text."""
    size, variable = payload_size(m)
    return (size - char_len(m["fields"][-1]["type"]) if variable else size), size
