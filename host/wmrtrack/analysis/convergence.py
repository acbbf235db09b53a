"""How many RK4 substeps a scenario's plant needs: the convergence study of the
integrator (docs/measurements.md, "The plant's integrator"; tests/test_convergence.py).

The instrument isolates the integrator. The scenario runs once in closed loop (the C
core on the C plant, at the scenario's own substeps), and the commands it applied are
recorded. Then the float64 plant alone replays those same commands, period by period,
with the scenario's events, at each candidate number of substeps, and at a reference
of ``REFERENCE_FACTOR`` times the most substeps tried. A candidate's error is the
largest distance between its (x, y) and the reference's over the whole run.

Comparing closed-loop runs instead would measure the controller's sensitivity, not the
integrator's error. With raw sensors, an encoder count or a UWB fix that flips one
period earlier sends the loop onto a neighbouring trajectory. On `field-ramp`, 10 against
100 substeps in closed loop differ by up to 7.1 mm over 40 s, while the replay puts the
integrator's own error at 8.7e-7 m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..golden.controller import Mode
from ..scenario import Scenario
from ..sim.cplant import CPlant
from ..sim.events import EventClock
from ..sim.plant import STATE_FIELDS

#: the whole-run position error a plant's substeps must stay within, m
TOLERANCE_M = 1e-6
#: the reference integrates with this many times the largest candidate's substeps
REFERENCE_FACTOR = 10
#: the candidates tried by default
CANDIDATES = (1, 2, 3, 4, 5, 6, 8, 10)


@dataclass(frozen=True)
class Applied:
    """The commands a closed-loop run applied, period by period: rows (steps, N) of
    tauL, tauR, dutyL, dutyR, or, for the kin-only baseline, the velocities set."""

    command: dict[str, np.ndarray] | None
    velocity: tuple[np.ndarray, np.ndarray] | None
    steps: int


def applied_commands(sc: Scenario, plants=None) -> Applied:
    """The scenario's closed-loop run on the C core and the C plant (its robot, or one
    robot of each of ``plants``), and what it applied."""
    from ..harness.closed_loop import run
    r = run(sc, "c", plants=plants, plant_backend="c").columns
    steps = len(r["k"])
    if sc.controller.velocity_loop == "ideal":
        running = r["mode"] == Mode.RUN
        return Applied(None, (np.where(running, r["vK"].astype(float), 0.0),
                              np.where(running, r["omegaK"].astype(float), 0.0)), steps)
    return Applied({f: r[f].astype(float) for f in ("tauL", "tauR", "dutyL", "dutyR")}, None, steps)


def replay(sc: Scenario, applied: Applied, substeps: int, plants=None, per_robot: bool = True) -> np.ndarray:
    """The plant alone (its robot, or one of each of ``plants``) driven by ``applied``
    at ``substeps``, the scenario's robot's (each robot's own from them, as every run
    takes them: sim/plant.py robot_substeps; ``per_robot`` False: every robot at
    ``substeps``): x and y at every t_k, (steps, 2, N)."""
    plants = [sc.plant] if plants is None else list(plants)
    init = np.array([[getattr(sc.initial, f)] * len(plants) for f in STATE_FIELDS], float)
    plant = CPlant(plants, init, sc.actuator, sc.disturbances, substeps, sc.plant if per_robot else None)
    events = EventClock(sc.events, sc.controller.Ts)
    xy = np.empty((applied.steps, 2, len(plants)))
    for k in range(applied.steps):
        events.due(k, plant, None)
        xy[k] = plant.state[:2]
        if applied.velocity is not None:
            plant.advance(k, sc.controller.Ts, None, (applied.velocity[0][k], applied.velocity[1][k]))
        else:
            plant.advance(k, sc.controller.Ts, {f: a[k] for f, a in applied.command.items()})
    return xy


@dataclass(frozen=True)
class Study:
    """A scenario's errors: substeps -> the largest (x, y) distance to the reference, m."""

    scenario: str
    configured: int                 # the scenario's own substeps
    reference: int
    errors: dict[int, float]

    @property
    def fewest(self) -> int | None:
        """The fewest substeps tried whose error is within TOLERANCE_M (None: none is)."""
        ok = [n for n, e in sorted(self.errors.items()) if e <= TOLERANCE_M]
        return ok[0] if ok else None


def study(sc: Scenario, candidates=CANDIDATES) -> Study:
    """The convergence study of scenario ``sc`` over ``candidates`` substeps."""
    candidates = tuple(sorted(set(candidates)))
    reference = REFERENCE_FACTOR * max(candidates + (sc.substeps,))
    applied = applied_commands(sc)
    ref = replay(sc, applied, reference)
    errors = {n: float(distance(replay(sc, applied, n), ref).max()) for n in candidates}
    return Study(sc.name, sc.substeps, reference, errors)


def distance(xy: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Each robot's largest (x, y) distance to the reference over the run, (N,)."""
    return np.hypot(xy[:, 0] - ref[:, 0], xy[:, 1] - ref[:, 1]).max(axis=0)


def format_table(studies: list[Study]) -> str:
    """The Markdown table of docs/measurements.md."""
    cands = sorted({n for s in studies for n in s.errors})
    head = "| scenario | " + " | ".join(f"{n}" for n in cands) + " | fewest within 1e-6 m | configured |"
    rule = "|---|" + "---:|" * len(cands) + "---:|---:|"
    rows = [f"| {s.scenario} | " + " | ".join(f"{s.errors[n]:.1e}" for n in cands)
            + f" | {s.fewest if s.fewest is not None else 'none'} | {s.configured} |" for s in studies]
    return "\n".join([head, rule] + rows)


@dataclass(frozen=True)
class SweepErrors:
    """The integrator's error over a Monte Carlo's robots at the scenario's substeps."""

    scenario: str
    vary: str
    runs: int
    substeps: int
    per_robot: bool                 # each robot's substeps from its rates (False: all at `substeps`)
    median: float
    p90: float
    worst: float
    beyond: float                   # the share of robots beyond TOLERANCE_M (NaN counts as beyond)
    mean_substeps: float            # over the robots


def sweep_errors(sc: Scenario, vary: str = "m=±20%,J=±20%", runs: int = 300, seed: int = 0,
                 per_robot: bool = True) -> SweepErrors:
    """The study's error for the robots a sweep draws (harness/sweep.py's draws, same
    seed), at the substeps a run gives each (``per_robot``, as every run does) or at the
    scenario's for all: each robot's closed-loop commands replayed against the
    reference of REFERENCE_FACTOR times its substeps, all robots in one batch."""
    from ..harness.sweep import draw_runs, parse_vary
    from ..sim.plant import PlantArrays, robot_substeps
    plants = [d.plant for d in draw_runs(sc, parse_vary(vary), runs, seed)]
    applied = applied_commands(sc, plants)
    e = distance(replay(sc, applied, sc.substeps, plants, per_robot),
                 replay(sc, applied, REFERENCE_FACTOR * sc.substeps, plants, per_robot))
    e = np.where(np.isfinite(e), e, np.inf)
    counts = robot_substeps(sc.substeps, PlantArrays.of(plants), sc.plant if per_robot else None)
    return SweepErrors(sc.name, vary, runs, sc.substeps, per_robot, float(np.median(e)), float(np.quantile(e, 0.9)),
                       float(e.max()), float(np.mean(e > TOLERANCE_M)), float(counts.mean()))


def format_sweeps(sweeps: list[SweepErrors]) -> str:
    """The Markdown table of docs/measurements.md's sweeps."""
    rows = ["| sweep | robots | substeps | mean substeps | median | 90 % | worst | beyond 1e-6 m |",
            "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for s in sweeps:
        how = "each robot's" if s.per_robot else "all robots"
        rows.append(f"| {s.scenario}, {s.vary} | {s.runs} | {s.substeps}, {how} | {s.mean_substeps:.1f} "
                    f"| {s.median:.1e} | {s.p90:.1e} | {s.worst:.1e} | {100 * s.beyond:.1f} % |")
    return "\n".join(rows)


def main() -> int:
    """`make convergence`: the study of every shipped scenario, then the sweeps of paper
    and field at each robot's substeps and, for comparison, at the scenario's for all,
    as docs/measurements.md shows them."""
    import sys
    from ..scenario import list_scenarios, load_scenario
    print(format_table([study(sc) for sc in list_scenarios()]), flush=True)
    print()
    print(format_sweeps([sweep_errors(load_scenario(name), per_robot=per_robot)
                         for name in sys.argv[1:] or ("paper", "field") for per_robot in (True, False)]), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
