"""The float64 plant in C (sim/cplant.py, host/csrc/wmr_plant.c) against the numpy plant
it mirrors: one period for every actuator and disturbance model, robots that differ,
states drawn at random; whole closed-loop runs; the sweep on both; refusals by name."""

import subprocess
from dataclasses import replace

import numpy as np
import pytest

from wmrtrack.sim.plant import PlantParams
from wmrtrack.scenario import load_scenario, with_duration
from wmrtrack.sim.actuators import DcMotor, IdealTorque
from wmrtrack.harness.closed_loop import run
from wmrtrack.sim.cplant import GROUND_OMITTED, PLANT_BACKENDS, CPlant, PlantBackendError, ground_cutoff, make_plant
from wmrtrack.sim.disturbances import CasterStick, OmniRollers, PaperTauD, Ramp, UnevenGround
from wmrtrack.sim.plant import MAX_SUBSTEPS, Plant, PlantArrays, robot_substeps

#: one period's agreement, relative to max(1, |value|) per state component
TOLERANCE = 1e-12

MODELS = {
    "ideal, paper": (IdealTorque(), (PaperTauD(),)),
    "ideal, none": (IdealTorque(), ()),
    "dc motor with slip, rollers": (DcMotor(slip_max=0.3), (OmniRollers(),)),
    "dc motor, rollers, ground": (DcMotor(), (OmniRollers(), UnevenGround(seed=3))),
    "ideal, ground per robot": (IdealTorque(), (UnevenGround(bumps=200, area=3.0).per_robot(range(16)),)),
    # tall narrow bumps packed close: a wider cutoff (ground_cutoff), many bumps inside it
    "ideal, tall narrow bumps": (IdealTorque(), (UnevenGround(bumps=400, area=2.0, h_min=0.1, h_max=0.3,
                                                              width=0.04),)),
    # the stick's window opens inside period 7 (t = 0.07 ... 0.08): stages on both sides of it
    "dc motor, ramp, caster stick": (DcMotor(), (Ramp(grade_deg=5.0, direction=0.7),
                                                 CasterStick(t=0.0753, duration=0.01))),
}


def random_case(n, rng):
    params = [replace(PlantParams(), m=float(rng.uniform(8, 12)), J=float(rng.uniform(0.5, 0.7)),
                      r=float(rng.uniform(0.05, 0.07))) for _ in range(n)]
    init = np.stack([rng.uniform(0, 3, n), rng.uniform(0, 3, n), rng.uniform(-20, 20, n), rng.uniform(-1, 1, n),
                     rng.uniform(-2, 2, n)])
    wheels = rng.uniform(-50, 50, (3, n))
    command = {"tauL": rng.uniform(-3, 3, n), "tauR": rng.uniform(-3, 3, n), "dutyL": rng.uniform(-1.2, 1.2, n),
               "dutyR": rng.uniform(-1.2, 1.2, n)}
    command["dutyL"][:3] = [0.01, -0.02, 0.0]        # inside the dc motor's deadband
    return params, init, wheels, command


def agreement(a, b):
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(a))))


@pytest.mark.parametrize("name", list(MODELS))
def test_one_period_agrees_with_the_numpy_plant(name):
    actuator, dist = MODELS[name]
    rng = np.random.default_rng(len(name))
    params, init, wheels, command = random_case(16, rng)
    worst = 0.0
    for k in (0, 7, 1234):
        plants = []
        for make in (Plant, CPlant):
            p = make(params, init, actuator, dist, substeps=10)
            p.state[5:] = wheels
            p.advance(k, 0.01, command)
            plants.append(p.state)
        worst = max(worst, agreement(*plants))
    assert worst <= TOLERANCE, f"{name}: {worst:.3g}"


@pytest.mark.parametrize("ground", [UnevenGround(), UnevenGround(bumps=400, area=2.0, h_min=0.1, h_max=0.3, width=0.04),
                                    UnevenGround(bumps=5, width=1.0, h_max=0.5)], ids=["field", "tall narrow", "wide"])
def test_the_bumps_the_c_plant_skips_add_less_than_its_bound(ground):
    """Every term of the numpy sum from bumps beyond ground_cutoff, at wheels drawn over
    the field and just off it, in any heading: together at most GROUND_OMITTED in the
    slope and in the curvature (the bound is sum-free: it holds for every wheel)."""
    rng = np.random.default_rng(5)
    px, py = rng.uniform(-0.5, ground.area + 0.5, (2, 4000))
    theta = rng.uniform(-np.pi, np.pi, 4000)
    c, h, w2 = ground._c, ground._h, ground.width ** 2
    dx, dy = px[:, None] - c[:, 0], py[:, None] - c[:, 1]
    far = dx * dx + dy * dy > ground_cutoff(ground) ** 2
    e = h * np.exp(-(dx * dx + dy * dy) / (2 * w2))
    u = dx * np.cos(theta)[:, None] + dy * np.sin(theta)[:, None]
    slope = np.sum(np.where(far, np.abs(e * u / w2), 0.0), axis=1)
    curv = np.sum(np.where(far, np.abs(e * (u * u / w2 - 1.0) / w2), 0.0), axis=1)
    assert far.any(), "every bump is within the cutoff: the check checks nothing"
    assert slope.max() <= GROUND_OMITTED and curv.max() <= GROUND_OMITTED, (slope.max(), curv.max())


@pytest.mark.parametrize("ground", [UnevenGround(seed=3).per_robot(range(12)),
                                    UnevenGround(bumps=400, area=2.0, h_min=0.1, h_max=0.3, width=0.04),
                                    UnevenGround(bumps=3000, area=8.0)], ids=["field per robot", "tall narrow", "dense"])
def test_near_bump_lists_sum_what_a_scan_of_the_field_sums(ground, monkeypatch):
    """The C plant's lists of the bumps near each wheel (cplant.NEAR_MARGIN) against the
    scan of the field at every evaluation (NEAR_MARGIN 0): the same bits, period after
    period, for robots that drive through the field on torques, robots held at speeds
    that leave their list behind inside a period (the list made again), and a field too
    dense for a list (more than its 64 bumps near a wheel: the scan)."""
    import wmrtrack.sim.cplant as cplant
    rng = np.random.default_rng(21)
    params, init, wheels, command = random_case(12, rng)
    init[0:2] = rng.uniform(0, ground.area, (2, 12))
    fast = (np.concatenate([rng.uniform(-30, 30, 6), np.zeros(6)]), rng.uniform(-3, 3, 12))
    moved = 0.0
    for how in ("command", "velocity"):
        runs = []
        for margin in (cplant.NEAR_MARGIN, 0.0):
            monkeypatch.setattr(cplant, "NEAR_MARGIN", margin)
            p = CPlant(params, init, DcMotor(), (OmniRollers(), ground), substeps=10)
            p.state[5:] = wheels
            states = []
            for k in range(30):
                p.advance(k, 0.01, command, fast if how == "velocity" else None)
                states.append(p.state.copy())
            runs.append(np.stack(states))
        assert np.array_equal(runs[0].view(np.uint64), runs[1].view(np.uint64)), how
        moved = max(moved, float(np.max(np.hypot(*(runs[0][1:, :2] - runs[0][:-1, :2]).transpose(1, 0, 2)))))
    assert moved > cplant.NEAR_MARGIN * ground_cutoff(ground)       # some wheel outran its list in a period


def test_the_grounds_exp_is_within_an_ulp_of_libms():
    """wmr_plant.c's exp of the bumps against math.exp (glibc's, within half an ulp or
    so): at most 1 ulp over x in [-708, 0] drawn uniformly, near 0, and at the edges of
    the table's intervals; exp(0) = 1 exactly, 0 below -708 (libm's is below 3.3e-308
    there), down to -inf; NaN stays NaN. It works two values at a time: each one's
    result is the same bits whatever its neighbour (each alone, and beside every kind of
    other). Its table is 2^(j/32) correctly rounded, recomputed here to 40 digits with
    decimal (not read from the C)."""
    import math
    import re
    from decimal import Decimal, getcontext
    from pathlib import Path

    from wmrtrack.sim.cplant import load
    ext = load()

    def ground_exp(x):
        x = np.ascontiguousarray(x, dtype=np.float64)
        y = np.empty_like(x)
        ext.lib.wmr_sim_ground_exp(x.size, ext.ffi.from_buffer("double[]", x),
                                   ext.ffi.from_buffer("double[]", y, require_writable=True))
        return y

    getcontext().prec = 40
    source = (Path(__file__).resolve().parent.parent / "host/csrc/wmr_plant.c").read_text()
    table = re.search(r"two_to_j32\[32\] = \{[^\n]*\n(.*?)\};", source, re.S).group(1)
    got = [float.fromhex(t) for t in re.findall(r"0x[0-9a-f.]+p[+-]\d+", table)]
    assert got == [float(Decimal(2) ** (Decimal(j) / 32)) for j in range(32)]
    rng = np.random.default_rng(17)
    step = math.log(2) / 32
    edges = np.array([j * step for j in range(-200, 1)]) + rng.uniform(-1e-12, 1e-12, 201)
    xs = np.concatenate([-rng.uniform(0, 708, 60000), -rng.uniform(0, 1e-3, 5000), -(10.0 ** rng.uniform(-300, 0, 2000)),
                         np.minimum(edges, 0.0), [-0.0, -708.0, -707.99999]])
    ys = ground_exp(xs)
    worst = max(abs(y - math.exp(x)) / math.ulp(math.exp(x)) for x, y in zip(xs.tolist(), ys.tolist()))
    assert worst <= 1.0, worst
    special = np.array([0.0, -708.5, -1e300, -np.inf, np.nan])
    assert ground_exp(special)[:4].tolist() == [1.0, 0.0, 0.0, 0.0] and math.isnan(ground_exp(special)[4])
    assert math.exp(-708.5) < 3.3e-308
    # lanes: every value alone (an odd count: its lane's neighbour is itself) and beside
    # each kind of value, the ordinary, the special, the far below -708
    some = np.concatenate([xs[::997], special])
    alone = np.array([ground_exp(x[None])[0] for x in some])
    for other in (-1.0, 0.0, -800.0, -np.inf, np.nan):
        paired = ground_exp(np.stack([some, np.full_like(some, other)], axis=1).ravel())[0::2]
        assert np.array_equal(paired.view(np.uint64), alone.view(np.uint64)), other
        paired = ground_exp(np.stack([np.full_like(some, other), some], axis=1).ravel())[1::2]
        assert np.array_equal(paired.view(np.uint64), alone.view(np.uint64)), other


def _pi(digits: int = 50):
    """pi to ``digits`` digits by Machin's formula, 16 atan(1/5) - 4 atan(1/239), in decimal."""
    from decimal import Decimal, getcontext
    getcontext().prec = digits + 10

    def atan_inv(n):
        x, total, k, sign = Decimal(1) / n, Decimal(0), 1, 1
        power = x
        while power / k > Decimal(10) ** -(digits + 5):
            total += sign * power / k
            power, k, sign = power * x * x, k + 2, -sign
        return total
    return 16 * atan_inv(5) - 4 * atan_inv(239)


def test_the_plants_sin_cos_and_hypot_are_within_an_ulp_of_libms():
    """wmr_plant.c's sincos (every angle of the plant) and hypot (the caster's speed)
    against math.sin, math.cos and math.hypot (glibc's): at most 1 ulp over headings
    drawn uniformly within its range (|x| <= 8e5) and within [-10, 10], near the
    multiples of pi/4 (where the reduction cancels and the quadrant changes), tiny
    angles, and libm's own beyond its range (infinities and NaN included); hypot over
    magnitudes from 1e-300 to 1e300, with zeros, infinities and NaN. Its split of pi/2 is
    recomputed here from pi in decimal (not read from the C), and its first two parts
    hold at most 33 bits (so k P1 and k P2 are exact for |k| < 2^19)."""
    import math
    import re
    from fractions import Fraction
    from pathlib import Path

    from wmrtrack.sim.cplant import load
    module = load()
    lib, ffi = module.lib, module.ffi
    source = (Path(__file__).resolve().parent.parent / "host/csrc/wmr_plant.c").read_text()
    consts = dict(re.findall(r"\b(P[123]|two_over_pi) = (0x[0-9a-f.]+p[+-]\d+)", source))
    half_pi = Fraction(_pi()) / 2
    p1, p2, p3 = (float.fromhex(consts[k]) for k in ("P1", "P2", "P3"))
    assert float.fromhex(consts["two_over_pi"]) == float(1 / half_pi)
    assert float(half_pi - Fraction(p1) - Fraction(p2)) == p3
    for part in (p1, p2):
        mantissa = Fraction(part) / Fraction(2) ** math.frexp(part)[1]
        assert (mantissa * 2 ** 33).denominator == 1, part        # 33 significant bits or fewer
    assert abs(half_pi - Fraction(p1)) < Fraction(2) ** -33 and abs(half_pi - Fraction(p1) - Fraction(p2)) < Fraction(2) ** -66

    rng = np.random.default_rng(23)
    near = [k * math.pi / 4 + d for k in range(-4000, 4001) for d in (0.0, 1e-15, -1e-15, 1e-9, -1e-9)]
    xs = np.concatenate([rng.uniform(-8e5, 8e5, 40000), rng.uniform(-10, 10, 40000), near,
                         10.0 ** rng.uniform(-320, -5, 4000), -(10.0 ** rng.uniform(-320, -5, 4000)),
                         [0.0, -0.0, 2.0 ** -27, -(2.0 ** -27), 8e5, -8e5, 8.0000001e5, 1e22, -1e300]])
    s, c = ffi.new("double *"), ffi.new("double *")
    worst = 0.0
    for x in xs.tolist():
        lib.wmr_sim_sincos(x, s, c)
        for got, want in ((s[0], math.sin(x)), (c[0], math.cos(x))):
            worst = max(worst, abs(got - want) / math.ulp(want))
    assert worst <= 1.0, worst
    lib.wmr_sim_sincos(-0.0, s, c)
    assert math.copysign(1.0, s[0]) == -1.0 and c[0] == 1.0
    for x in (math.inf, -math.inf, math.nan):
        lib.wmr_sim_sincos(x, s, c)
        assert math.isnan(s[0]) and math.isnan(c[0])

    a = rng.normal(0, 1, 100000) * 10.0 ** rng.uniform(-300, 300, 100000)
    b = rng.normal(0, 1, 100000) * 10.0 ** rng.uniform(-300, 300, 100000)
    b[:20000] = a[:20000] * 10.0 ** rng.uniform(-5, 5, 20000)              # magnitudes alike
    worst = max(abs(lib.wmr_sim_hypot(x, y) - math.hypot(x, y)) / math.ulp(math.hypot(x, y))
                for x, y in zip(a.tolist(), b.tolist()))
    assert worst <= 1.0, worst
    for x, y in ((0.0, 0.0), (-0.0, 3.0), (5e-324, 0.0), (3.0, 4.0), (math.inf, math.nan), (math.nan, -math.inf),
                 (math.nan, 1.0), (0.0, math.nan), (1e308, 1e308), (5e-324, 5e-324)):
        got, want = lib.wmr_sim_hypot(x, y), math.hypot(x, y)
        assert got == want or (math.isnan(got) and math.isnan(want)), (x, y, got, want)


def test_a_payload_scales_both_plants_alike():
    """Plant.scale_mass (the payload event) on both: the next period agrees, and differs
    from the unloaded one."""
    rng = np.random.default_rng(11)
    params, init, wheels, command = random_case(8, rng)
    states = []
    for make in (Plant, CPlant):
        p = make(params, init, DcMotor(), (Ramp(),), substeps=10)
        p.scale_mass(1.5)
        p.advance(3, 0.01, command)
        states.append(p.state)
    unloaded = Plant(params, init, DcMotor(), (Ramp(),), substeps=10)
    unloaded.advance(3, 0.01, command)
    assert agreement(*states) <= TOLERANCE
    assert agreement(states[0], unloaded.state) > 1e-6


def test_held_velocity_agrees_and_keeps_the_velocity():
    """The kin-only baseline's path: v and omega set and held, no dynamics."""
    rng = np.random.default_rng(5)
    params, init, wheels, _ = random_case(8, rng)
    velocity = (rng.uniform(-1, 1, 8), rng.uniform(-1, 1, 8))
    states = []
    for make in (Plant, CPlant):
        p = make(params, init, IdealTorque(), (PaperTauD(),), substeps=4)
        p.advance(3, 0.02, None, velocity)
        states.append(p.state)
    assert agreement(*states) <= TOLERANCE
    assert np.array_equal(states[1][3], velocity[0]) and np.array_equal(states[1][4], velocity[1])


def with_rate(p: PlantParams, q: float) -> PlantParams:
    """p with J - m d^2 divided by q: its omega channel answers torque q times as fast."""
    return replace(p, J=p.m * p.d ** 2 + (p.J - p.m * p.d ** 2) / q)


def test_a_robot_q_times_as_fast_takes_the_power_of_two_nearest_q():
    """robot_substeps as its docstring states it: the reference's substeps times 2^j, the
    least j >= 0 with 2^j sqrt 2 >= q, so the counts change at q = 2^j sqrt 2 (1.4142,
    2.8284, ..., 22.627 for j = 0, 1, 4); q from either channel; at most MAX_SUBSTEPS."""
    ref = PlantParams()
    cases = [(ref, 1), (with_rate(ref, 0.3), 1), (with_rate(ref, 1.414), 1), (with_rate(ref, 1.415), 2),
             (with_rate(ref, 2.828), 2), (with_rate(ref, 2.829), 4), (with_rate(ref, 22.62), 16),
             (with_rate(ref, 22.64), 32),
             (replace(ref, m=ref.m / 3.0, J=ref.J / 3.0), 4),   # v and omega both 3 times as fast
             (replace(ref, r=ref.r / 1.5), 2)]                  # both channels 1.5 times
    got = robot_substeps(3, PlantArrays.of([p for p, _ in cases]), ref)
    assert got.tolist() == [3 * f for _, f in cases]
    assert robot_substeps(3, PlantArrays.of([p for p, _ in cases]), None).tolist() == [3] * len(cases)
    capped = robot_substeps(MAX_SUBSTEPS // 2 + 1, PlantArrays.of([with_rate(ref, 1000.0)]), ref)
    assert capped.tolist() == [MAX_SUBSTEPS // 2 + 1]


@pytest.mark.parametrize("name", ["ideal, paper", "dc motor, rollers, ground", "ideal, ground per robot"])
def test_robots_of_different_substeps_agree_with_the_numpy_plant(name):
    """A batch whose robots take 2 to hundreds of substeps (beyond the 64 a block of the C
    plant's substep times holds), and a payload that moves them: each period agrees, each robot
    as if alone, and the counts are the rule's on both plants."""
    actuator, dist = MODELS[name]
    rng = np.random.default_rng(3)
    params, init, wheels, command = random_case(16, rng)
    ref = params[0]
    params = [with_rate(p, q) for p, q in zip(params, np.geomspace(0.5, 600.0, 16))]
    plants = [make(params, init, actuator, dist, substeps=2, reference=ref) for make in (Plant, CPlant)]
    assert np.array_equal(plants[0].robot_substeps, plants[1].robot_substeps)
    counts = plants[0].robot_substeps
    assert counts.min() == 2 and counts.max() > 64 and len(set(counts.tolist())) >= 6, counts
    for p in plants:
        p.state[5:] = wheels
    for k in (0, 7):
        for p in plants:
            p.advance(k, 0.01, command)
        assert agreement(plants[0].state, plants[1].state) <= TOLERANCE, k
    for p in plants:
        p.scale_mass(4.0)
    assert np.array_equal(plants[0].robot_substeps, plants[1].robot_substeps)
    assert plants[0].robot_substeps.max() < counts.max()          # J - m d^2 four times as large
    for p in plants:
        p.advance(8, 0.01, command)
    assert agreement(plants[0].state, plants[1].state) <= TOLERANCE
    i = 13
    alone = Plant([params[i]], init[:, i:i + 1], actuator, dist if name != "ideal, ground per robot" else
                  (dist[0].robots(np.array([i])),), substeps=2, reference=ref)
    alone.state[5:] = wheels[:, i:i + 1]
    for k in (0, 7):
        alone.advance(k, 0.01, {f: a[i:i + 1] for f, a in command.items()})
    alone.scale_mass(4.0)
    alone.advance(8, 0.01, {f: a[i:i + 1] for f, a in command.items()})
    assert np.array_equal(alone.state[:, 0], plants[0].state[:, i])


def test_held_velocity_with_different_substeps_keeps_the_velocity():
    rng = np.random.default_rng(8)
    params, init, _, _ = random_case(6, rng)
    params = [with_rate(p, q) for p, q in zip(params, (1.0, 3.0, 90.0, 600.0, 0.5, 6.0))]
    velocity = (rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6))
    velocity[0][0] = -0.0
    states = []
    for make in (Plant, CPlant):
        p = make(params, init, IdealTorque(), (PaperTauD(),), substeps=1, reference=params[0])
        p.advance(3, 0.02, None, velocity)
        states.append(p.state)
    assert agreement(*states) <= TOLERANCE
    assert np.array_equal(states[1][3], states[0][3]) and np.array_equal(states[1][4], velocity[1])


@pytest.mark.parametrize("make", [Plant, CPlant], ids=["numpy", "c"])
def test_a_stick_pulse_inside_periods_adds_its_impulse_whatever_the_substeps(make):
    """Only the stick, no torque: v gains amp_v x duration over the pulse, to rounding, at
    1 substep as at 10, with its edges inside periods (0.0753 and 0.1253 s at Ts = 0.01)
    and at a period's boundary (0.2 s and 0.25 s); theta turns by amp_omega x duration^2 / 2
    plus amp_omega x duration times what is left of the run."""
    for stick in (CasterStick(t=0.0753, duration=0.05, amp_v=-1.0, amp_omega=3.0),
                  CasterStick(t=0.2, duration=0.05, amp_v=-1.0, amp_omega=3.0)):
        for substeps in (1, 10):
            p = make([PlantParams()], np.zeros((5, 1)), IdealTorque(), (stick,), substeps=substeps)
            zero = {f: np.zeros(1) for f in ("tauL", "tauR", "dutyL", "dutyR")}
            for k in range(40):
                p.advance(k, 0.01, zero)
            left = 0.4 - (stick.t + stick.duration)
            assert p.state[3, 0] == pytest.approx(-1.0 * 0.05, abs=1e-15), (stick.t, substeps)
            assert p.state[4, 0] == pytest.approx(3.0 * 0.05, abs=1e-15)
            assert p.state[2, 0] == pytest.approx(3.0 * 0.05 ** 2 / 2 + 3.0 * 0.05 * left, abs=1e-14)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper", "field"])
def test_whole_closed_loop_runs_follow_the_numpy_plant(name):
    """40 s with the C core: measured here, paper within 8.0e-15 m and 2.7e-15 rad (the C
    plant's own sin, cos and hypot, within an ulp of libm's), field within 9.8e-15 m and
    4.4e-15 rad (those and the bumps near the wheel, summed in another order); held to
    1e-9 m and 1e-9 rad."""
    sc = load_scenario(name)
    a, b = run(sc, "c", plant_backend="numpy"), run(sc, "c", plant_backend="c")
    for f in ("x", "y", "theta"):
        assert np.max(np.abs(a.columns[f] - b.columns[f])) <= 1e-9, f


def test_a_sweep_on_the_c_plant_gives_the_numpy_plants_statistics():
    from wmrtrack.harness.sweep import parse_vary, sweep
    sc = with_duration(load_scenario("field"), 3.0)
    kw = dict(vary=parse_vary("m=±10%,seed"), controllers=("dcl",), model="c", seed=4, chunk=3)
    a, b = sweep(sc, 3, plant="numpy", **kw), sweep(sc, 3, plant="c", **kw)
    for ra, rb in zip(a.metrics["dcl"], b.metrics["dcl"]):
        for key in ("true_xe_std", "true_ye_std", "duty_tv", "peak_tau"):
            assert ra[key] == pytest.approx(rb[key], rel=1e-9), key
    assert b.plant == "c"


def test_models_without_a_c_implementation_are_refused_by_name():
    class Gusts:
        def __call__(self, t, state, plant):
            return 0.0, 0.0
    with pytest.raises(PlantBackendError, match="no disturbance model Gusts"):
        make_plant("c", [PlantParams()], np.zeros(5), IdealTorque(), (Gusts(),))
    with pytest.raises(PlantBackendError, match="unknown plant 'fortran'"):
        make_plant("fortran", [PlantParams()], np.zeros(5), IdealTorque(), ())
    with pytest.raises(PlantBackendError, match="17 disturbance models: the C plant takes at most 16"):
        make_plant("c", [PlantParams()], np.zeros(5), IdealTorque(), (PaperTauD(),) * 17)
    for backend in PLANT_BACKENDS:
        with pytest.raises(ValueError, match="violates 1 <= substeps <= 100000"):
            make_plant(backend, [PlantParams()], np.zeros(5), IdealTorque(), (), substeps=100_001)


def test_the_c_plant_compiles_warning_free_with_strict_flags(tmp_path):
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / "bindings"))
    try:
        import build_host
    finally:
        sys.path.pop(0)
    for name, ext in build_host.EXTENSIONS.items():        # the plant, and the HIL's native part
        for source in ext.sources:                          # every source of each
            includes = [f"-I{d}" for d in ext.include_dirs]
            p = subprocess.run(["gcc", *build_host.STRICT_FLAGS, *build_host.FLAGS, *includes, "-c", str(source),
                                "-o", str(tmp_path / f"{name}-{source.stem}.o")], capture_output=True, text=True)
            assert p.returncode == 0, f"{name} {source.name}: {p.stderr}"


# ---- the closed loop of exact-state robots in C (host/csrc/wmr_loop.c) -------------------

def _per_step(k, cols):
    """An on_step that does nothing: it keeps closed_loop.run on its Python loop."""


def _first_difference(a: dict, b: dict) -> str | None:
    """The first step whose bits differ and the first column that differs there, or None."""
    first = None
    for name in a:
        x, y = np.ascontiguousarray(a[name]), np.ascontiguousarray(b[name])
        if x.dtype != y.dtype or x.shape != y.shape:
            return f"column {name}: {x.dtype}{x.shape} against {y.dtype}{y.shape}"
        rows = (x.reshape(len(x), -1).view(np.uint8) != y.reshape(len(y), -1).view(np.uint8)).any(axis=1)
        if rows.any() and (first is None or int(np.flatnonzero(rows)[0]) < first[0]):
            first = (int(np.flatnonzero(rows)[0]), name)
    return None if first is None else f"step {first[0]}, column {first[1]}"


EVENTS_SCENARIO = "paper with a lift, a push and a payload"


def _exact_scenario(name):
    from wmrtrack.sim.events import Lift, Payload, Push
    if name == EVENTS_SCENARIO:
        sc = load_scenario("paper")
        return replace(sc, events=(Lift(t=5.0, dx=0.05, dtheta=0.1), Push(t=5.0, dv=0.2), Payload(t=12.34)))
    return load_scenario(name)


@pytest.mark.parametrize("controller", ["dcl", "kin-pi", "kin-only"])
@pytest.mark.parametrize("name", ["paper", "figure8", "square", "line-bumps", "paper-table1", EVENTS_SCENARIO,
                                  "field", "paper-sensors", "field-push"])
def test_the_c_core_on_the_c_plant_runs_as_the_python_loop_to_the_bit(name, controller):
    """Every column of a run, C core on the C plant, against the Python loop that names
    each step's outputs as it goes (what a live view gets): the loop in C, one call from
    event to event (the events' scenario has two events in one period and one inside a
    run's period, t = 12.34 s), with exact measurements or raw sensor frames; bit for bit."""
    from wmrtrack.presets import with_controller
    sc = _exact_scenario(name)
    sc = with_duration(replace(sc, controller=with_controller(sc.controller, controller)), min(sc.duration, 20.0))
    in_c = run(sc, "c", plant_backend="c").columns
    in_python = run(sc, "c", plant_backend="c", on_step=_per_step).columns
    assert set(in_c) == set(in_python)
    assert _first_difference(in_python, in_c) is None, _first_difference(in_python, in_c)


def test_raw_sensors_in_c_draw_as_the_python_sensors_with_every_stream_on():
    """Raw frames made in C from the draws RawSensors.predraw takes beforehand: with noise
    on the gyro, the magnetometer and the UWB ranges, encoder, IMU and UWB dropouts, a UWB
    latency (ranges on their way across calls), an uwb-off event and a push splitting the
    run into three calls, three robots with their own seeds and plants; every column,
    the EKF's covariance included, equals the Python loop's bit for bit."""
    from wmrtrack.sim.events import Push, UwbOff
    sc = with_duration(load_scenario("field"), 8.0)
    sensors = replace(sc.sensors, enc_dropout=0.02, imu_dropout=0.02, uwb_dropout=0.3, mag_noise_lsb=3.0,
                      uwb_latency=0.05, gyro_noise_dps=0.2, uwb_noise_mm=20.0)
    sc = replace(sc, sensors=sensors, events=(Push(t=2.005, dv=0.1), UwbOff(t=6.0)))
    plants = [sc.plant, replace(sc.plant, m=sc.plant.m * 1.1), replace(sc.plant, r=sc.plant.r * 0.97)]
    in_c = run(sc, "c", plants=plants, seeds=[3, 4, 5], plant_backend="c").columns
    in_python = run(sc, "c", plants=plants, seeds=[3, 4, 5], plant_backend="c", on_step=_per_step).columns
    assert _first_difference(in_python, in_c) is None, _first_difference(in_python, in_c)
    assert np.any(in_c["cov_xx"][1:] != in_c["cov_xx"][:-1]), "the covariance moves: the EKF ran"


def test_the_loop_in_c_runs_several_robots_and_a_stale_build_is_refused():
    """N robots with their own plants in one call, each as it runs alone; struct sizes
    other than the build's are refused by name, nothing run."""
    sc = with_duration(load_scenario("paper"), 3.0)
    plants = [replace(sc.plant, m=m) for m in (4.0, 4.5, 5.2)]
    together = run(sc, "c", plants=plants, plant_backend="c")
    for i, p in enumerate(plants):
        alone = run(sc, "c", plants=[p], plant_backend="c")
        assert _first_difference(alone.robot(0), together.robot(i)) is None, i
    from wmrtrack.sil import CoreController
    plant = make_plant("c", [sc.plant], np.zeros((5, 1)), sc.actuator, sc.disturbances, sc.substeps)
    ctrl = CoreController(sc.controller, sc.reference, 1)
    ctrl.out_dtype = np.dtype([("pad", np.uint8, ctrl.out_dtype.itemsize + 4)])
    before = plant.state.copy()
    with pytest.raises(PlantBackendError, match="other C core structs"):
        plant.run_exact(ctrl, 0, 10, 0, sc.controller.Ts, False)
    assert np.array_equal(plant.state, before)
