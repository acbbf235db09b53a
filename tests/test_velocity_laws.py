"""A velocity law is one block per language: a toy law (proportional only, u = kp e / b0)
added from this test alone, in C as one source compiled beside the core (WMR_EXTRA_LAW)
and in the golden model as one class registered under a velocity_loop choice, runs in
lockstep bit for bit and through the per-step agreement with MIL-f64, which asks the law
for its rounding. docs/design.md, "adding a velocity law", is the recipe this follows."""

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT
from wmrtrack import params, sil
from wmrtrack.config import ConfigError, validate_controller
from wmrtrack.golden import inner
from wmrtrack.golden.controller import Controller
from wmrtrack.harness.lockstep import check_scenario, lockstep_scenario
from wmrtrack.scenario import with_duration

sys.path.insert(0, str(ROOT / "bindings"))
import build_wmr  # noqa: E402

TOY_C = r"""
/* A proportional velocity law: u = kp e / b0, no state. */
#include "wmr_laws.h"

static wmr_law_out_t p_law(const wmr_channel_t *ch, const wmr_channel_state_t *st, float yK, float y)
{
    wmr_law_out_t l;
    (void)st;
    l.e = yK - y;
    l.s = l.e;
    l.e1 = 0.0f;
    l.fal_e = 0.0f;
    l.u_cmd = ch->g.kp * l.e / ch->g.b0;
    return l;
}

static wmr_channel_state_t p_update(const wmr_channel_t *ch, wmr_law_time_t *time, const wmr_channel_state_t *st,
                                    const wmr_law_out_t *l, float yK, float u_applied, int hold)
{
    (void)ch;
    (void)time;
    (void)l;
    (void)yK;
    (void)u_applied;
    (void)hold;
    return *st;
}

/* no constants, every state 0 at the start: the shared init and start */
const wmr_velocity_law_t wmr_law_p_only = {wmr_law_init_none, wmr_law_start_zero, p_law, p_update};
"""


class POnly:
    """The same law in the golden model: u = kp e / b0, in the same operation order."""

    name = "p-only"

    def __init__(self, num, gains):
        self.num, self.gains = num, gains
        self.kp, self.b0 = num.c(gains.kp), num.c(gains.b0)

    def start(self, yK, y):
        return inner.zero_state(y)

    def law(self, st, yK, y):
        e = yK - y
        zero = np.zeros_like(e)
        return inner.ChannelLaw(e, e, zero, zero, self.kp * e / self.b0)

    def update(self, time, st, law, yK, u_applied, hold):
        return st

    # its float32 rounding: kp e / b0 from e's scale; continuous, nothing integrated
    def command_rounding(self, a, scale, p, ch):
        u = self.gains.kp * scale[p + "e"] / self.gains.b0
        return u, np.zeros_like(u), {}

    def integrand(self, e):
        return np.zeros_like(e), 0.0

    def command64(self, val):
        return self.gains.kp * val["e"] / self.gains.b0


@pytest.fixture
def toy_law(monkeypatch):
    """POnly registered as velocity_loop "p-only" (what params.toml's choices and
    inner.VELOCITY_LAWS would list), for this test only."""
    monkeypatch.setitem(params.CHOICES, "velocity_loop", params.CHOICES["velocity_loop"] + ("p-only",))
    monkeypatch.setitem(inner.VELOCITY_LAWS, "p-only", POnly)
    return "p-only"


@pytest.fixture(scope="module")
def toy_core(tmp_path_factory):
    """The C core with the toy law compiled beside it, built as the real one is."""
    tmp = tmp_path_factory.mktemp("toy_law")
    src = tmp / "wmr_law_p_only.c"
    src.write_text(TOY_C)
    # the law builds clean with the core's own strict flags, for the host and the robot
    warn = build_wmr._make_variable("CORE_WARN_FLAGS")
    includes = [f"-I{ROOT / d}" for d in ("firmware/core", "firmware/proto")]
    for cc, extra in (("gcc", []), ("arm-none-eabi-gcc", build_wmr._make_variable("CORE_ARM_FLAGS"))):
        subprocess.run([cc, *build_wmr.ARITHMETIC_FLAGS, *warn, *extra, "-DWMR_EXTRA_LAW=wmr_law_p_only", *includes,
                        "-c", str(src), "-o", str(tmp / f"{cc}.o")], check=True)
    ffi = build_wmr.make_builder("_wmr_p_only", extra_flags=("-DWMR_EXTRA_LAW=wmr_law_p_only",), extra_sources=(src,))
    return sil.load_file(Path(ffi.compile(tmpdir=str(tmp / "build"))))


def p_only(sc):
    return replace(sc, controller=replace(sc.controller, velocity_loop="p-only"))


@pytest.mark.slow
def test_a_toy_law_added_from_the_test_runs_in_lockstep_bit_for_bit(toy_law, toy_core, paper):
    sc = p_only(paper)
    r = lockstep_scenario(sc, steps=1000, core=toy_core)
    assert r.ok, str(r)
    assert r.run_steps == 1000 and not r.last_fault, str(r)
    # and it is the toy law that ran: u = kp e / b0 in each channel, no state moving
    ctrl = Controller(sc.controller, sc.reference, "f64")
    ctrl.start()
    out = ctrl.step(0, {"x": np.array([3.4]), "y": np.array([2.1]), "theta": np.array([1.6]),
                        "v": np.array([0.05]), "omega": np.array([0.3])})
    g = sc.controller.v
    assert out["v_u"][0] == pytest.approx(g.kp * out["v_e"][0] / g.b0, rel=1e-12)
    assert out["v_z1"][0] == out["v_I"][0] == out["w_dhat"][0] == 0.0


@pytest.mark.slow
def test_the_toy_law_passes_the_whole_lockstep_verdict_with_its_own_rounding_bound(toy_law, toy_core, paper):
    verdict = check_scenario(with_duration(p_only(paper), 3.0), core=toy_core)
    assert verdict.ok, "\n".join(verdict.lines())
    assert verdict.lines()[-1] == "lockstep: ok"


def test_a_law_neither_language_has_is_refused_by_name(toy_core, paper):
    """Without the registration the golden model refuses "p-only"; the repository's core
    refuses index 3 (its table has three laws), the toy build takes it and refuses 4."""
    with pytest.raises(ConfigError, match="velocity_loop"):
        validate_controller(p_only(paper).controller, np.float32)
    for lib, index, refused in ((sil.load(), 3, True), (toy_core, 3, False), (toy_core, 4, True)):
        cfg = lib.ffi.new("wmr_config_t *")
        lib.lib.wmr_config_default(cfg)
        cfg.velocity_loop = index
        bad = lib.ffi.new("wmr_param_t *")
        status = lib.lib.wmr_validate(cfg, bad)
        assert (status == lib.lib.WMR_E_PARAM) == refused, (lib.name, index)
        if refused:
            assert lib.ffi.string(lib.lib.wmr_param_name(bad[0])).decode() == "velocity_loop"
