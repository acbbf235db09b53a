"""Monte Carlo robustness sweeps: many randomised runs of one scenario per controller.

``--vary "m=±20%,J=±20%,seed"`` names what each run draws:

* a plant parameter (m, d, r, b, J, caster_offset) with a relative spread (``±20%``:
  uniform in [0.8, 1.2] times the scenario's value) or an absolute one (``d=±0.02``:
  the value plus uniform in [-0.02, 0.02], in the parameter's SI unit);
* ``seed``: the run's own disturbance field (every seeded disturbance model, e.g. the
  uneven ground) and its own sensor noise.

Run i's draws come from ``numpy.random.default_rng([seed, i])`` in the order of the
variations, so a run's parameters depend only on the sweep's seed and its index, and
every controller meets the same robots, ground and noise (common random numbers).
Runs are cut into chunks of ``chunk`` robots, each chunk one batch call of the golden
model (f32, f64) or of the C core (c, ``wmr_step_many``), and the chunks go to an
executor: anything with ``submit(fn, *args) -> future`` whose futures have ``done()``
and ``result()``. That is concurrent.futures' executors (``serial`` and ``processes``
below) and a ``dask.distributed.Client`` alike, and the results are collected by run
index, so a sweep gives the same numbers whatever executes it.
"""

from __future__ import annotations

import csv
import difflib
import json
import os
import re
import time
from concurrent.futures import Executor, Future
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from ..analysis.metrics import batch_metrics
from ..analysis.runio import atomic_write
from ..analysis.statistics import median_ci, paired_difference
from ..children import WorkerPool
from ..config import ConfigError, ControllerConfig
from ..presets import CONTROLLERS, with_controller
from ..progress import QUIET, Progress
from ..scenario import MAX_STEPS, Scenario
from ..sim.cplant import PLANT_BACKENDS
from ..sim.plant import PlantArrays, PlantParams, robot_substeps, validate_plant

PLANT_PARAMS = ("m", "d", "r", "b", "J", "caster_offset")
#: the metrics a sweep summarises (median and p95 over runs), in table order
SUMMARY_METRICS = ("true_xe_std", "true_ye_std", "true_thetae_std", "true_xe_std_late", "true_ye_std_late",
                   "true_thetae_std_late", "true_pos_std_late", "xe_std", "ye_std", "thetae_std", "peak_tau",
                   "effort", "duty_tv", "eso_peak_v", "eso_peak_w")
#: the metrics a sweep gives intervals and paired differences for (analysis/statistics.py)
STAT_METRICS = (("true_pos_std_late", "late position error", "m"), ("true_thetae_std_late", "late heading error", "rad"),
                ("duty_tv", "duty total variation per s", "1/s"),
                ("est_pos_rms_late", "late estimate position error RMS", "m"),
                ("est_theta_rms_late", "late estimate heading error RMS", "rad"))


@dataclass(frozen=True)
class Variation:
    """One randomised quantity: a plant parameter's spread, or the run's seeds."""

    name: str                  # a PLANT_PARAMS name, or "seed"
    spread: float = 0.0        # half width of the uniform draw
    relative: bool = True      # spread is a fraction of the nominal value

    def __str__(self) -> str:
        if self.name == "seed":
            return "seed"
        return f"{self.name}=±{self.spread * 100:g}%" if self.relative else f"{self.name}=±{self.spread:g}"


_SPREAD = re.compile(r"^(?:±|\+-|\+/-)?\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(%?)$")


def parse_vary(text: str) -> tuple[Variation, ...]:
    """``"m=±20%,J=±20%,seed"`` -> Variations; a clear ConfigError for anything else."""
    out: list[Variation] = []
    for item in (p.strip() for p in text.split(",")):
        if not item:
            continue
        if item == "seed":
            out.append(Variation("seed"))
            continue
        name, eq, spread = item.partition("=")
        name = name.strip()
        if not eq or name not in PLANT_PARAMS:
            raise ConfigError(f"--vary: {item!r} is not 'seed' or PARAM=±SPREAD[%] with PARAM one of "
                              f"{', '.join(PLANT_PARAMS)}")
        m = _SPREAD.match(spread.strip())
        if not m:
            raise ConfigError(f"--vary: {item!r}: the spread must look like ±20% or ±0.02")
        value, pct = float(m.group(1)), m.group(2) == "%"
        if pct and value >= 100.0:
            raise ConfigError(f"--vary: {item!r}: a relative spread must stay below 100%")
        out.append(Variation(name, value / 100.0 if pct else value, pct))
    names = [v.name for v in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"--vary: {', '.join(dup)} given twice")
    return tuple(out)


@dataclass(frozen=True)
class RunDraw:
    """What run ``index`` draws: its plant, its sensor seed and its disturbance seed, and
    the RK4 substeps its plant starts with (sim/plant.py's robot_substeps; a payload event
    changes them)."""

    index: int
    plant: PlantParams
    sensor_seed: int
    disturbance_seed: int | None    # None: the seeded disturbances keep the scenario's seeds
    substeps: int = 0


#: draws of one run before its spreads are declared impossible
MAX_ATTEMPTS = 100


def _draw_plant(sc: Scenario, vary: Sequence[Variation], rng) -> tuple[PlantParams, int, int | None]:
    plant = sc.plant
    sensor_seed, dist_seed = sc.seed, None
    for v in vary:
        if v.name == "seed":
            sensor_seed, dist_seed = (int(s) for s in rng.integers(0, 2**31, 2))
            continue
        u = float(rng.uniform(-v.spread, v.spread))
        nominal = getattr(sc.plant, v.name)
        plant = replace(plant, **{v.name: nominal * (1.0 + u) if v.relative else nominal + u})
    return plant, sensor_seed, dist_seed


def draw_runs(sc: Scenario, vary: Sequence[Variation], runs: int, seed: int) -> list[RunDraw]:
    """The runs' parameters, each from its own generator default_rng([seed, index]).

    Independent spreads can make an impossible robot: J is the inertia about the axle,
    J = J_c + m d^2 (parallel axes), and the paper's J_c = J - m d^2 = 0.07 kg m^2 is
    small, so m and J at +-20 % reach J - m d^2 <= 0. Such a draw is rejected and run i
    draws again from its own generator (still a function of seed and i alone); the
    accepted plants are the joint distribution conditioned on being physical."""
    out = []
    for i in range(runs):
        rng = np.random.default_rng([seed, i])
        for _ in range(MAX_ATTEMPTS):
            plant, sensor_seed, dist_seed = _draw_plant(sc, vary, rng)
            try:
                validate_plant(plant)
                break
            except ConfigError as exc:
                why = str(exc).splitlines()[-1].strip()
        else:
            raise ConfigError(f"--vary: run {i} drew no possible plant in {MAX_ATTEMPTS} tries "
                              f"(last: {why}); narrow the spread")
        out.append(RunDraw(i, plant, sensor_seed, dist_seed))
    counts = robot_substeps(sc.substeps, PlantArrays.of([d.plant for d in out]), sc.plant) if out else []
    return [replace(d, substeps=int(c)) for d, c in zip(out, counts)]


def rejected_fraction(sc: Scenario, vary: Sequence[Variation], samples: int = 2000, seed: int = 0) -> float:
    """The share of independent draws that are physically impossible (reported by sweep)."""
    rng = np.random.default_rng([seed, 0x5eed])
    bad = 0
    for _ in range(samples):
        try:
            validate_plant(_draw_plant(sc, vary, rng)[0])
        except ConfigError:
            bad += 1
    return bad / samples


def _reseeded(models, seeds):
    """Each seeded disturbance model with one field per robot (per_robot), others as they are."""
    return tuple(m.per_robot(seeds) if hasattr(m, "per_robot") else m for m in models)


def run_chunk(sc: Scenario, controller: str | ControllerConfig, model: str, draws: Sequence[RunDraw],
              plant: str = "numpy", transient: float = 20.0) -> list[dict]:
    """One batch: every run of ``draws`` with ``controller`` (one of CONTROLLERS, or a
    whole configuration) -> one metrics dict per run (the plant in numpy or in C,
    ``plant``). A module-level function of picklable arguments, so any executor can ship it."""
    from ..sim.events import disturbed_at
    from .closed_loop import run

    cfg = with_controller(sc.controller, controller) if isinstance(controller, str) else controller
    sc = replace(sc, controller=cfg)
    if draws[0].disturbance_seed is not None:
        sc = replace(sc, disturbances=_reseeded(sc.disturbances, [d.disturbance_seed for d in draws]))
    rec = run(sc, model, plants=[d.plant for d in draws], seeds=[d.sensor_seed for d in draws],
              plant_backend=plant)
    return batch_metrics(rec.columns, transient, disturbed_at(sc))


# ---- executors ---------------------------------------------------------------------------

class SerialExecutor(Executor):
    """Runs each chunk when it is submitted, in this process."""

    def submit(self, fn, /, *args, **kwargs) -> Future:
        f: Future = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as exc:   # delivered by result(), as by the other executors
            f.set_exception(exc)
        return f


def make_executor(kind: str, workers: int | None = None, dask: str | None = None):
    """``serial``, ``processes`` (one worker per core by default), or a Dask client
    connected to the scheduler at ``dask`` (tcp://host:8786)."""
    if dask:
        try:
            from distributed import Client
        except ImportError as exc:
            raise ConfigError("--dask needs the distributed package (pip install 'wmrtrack[dask]')") from exc
        return Client(dask)
    if kind == "serial":
        return SerialExecutor()
    if workers is not None and not 1 <= workers <= 256:
        raise ConfigError(f"--workers {workers} violates 1 <= workers <= 256")
    if kind == "processes":
        return WorkerPool(max_workers=workers or os.cpu_count() or 1)
    raise ConfigError(f"unknown executor {kind!r}; expected serial or processes (or --dask ADDRESS)")


# ---- the sweep ---------------------------------------------------------------------------

@dataclass
class SweepResult:
    scenario: str
    model: str
    seed: int
    vary: tuple[Variation, ...]
    draws: list[RunDraw]
    metrics: dict[str, list[dict]]    # controller -> one metrics dict per run, by index
    seconds: float
    robot_steps: int
    plant: str = "c"

    def summary(self) -> dict[str, dict[str, dict[str, float | None]]]:
        """controller -> metric -> {median, p95}, over the runs that have the metric; plus
        the number of runs that ended in FAULT."""
        out = {}
        for ctrl, runs in self.metrics.items():
            s: dict[str, dict] = {}
            for name in SUMMARY_METRICS:
                vals = np.array([r[name] for r in runs if r.get(name) is not None], float)
                s[name] = ({"median": float(np.median(vals)), "p95": float(np.percentile(vals, 95))}
                           if vals.size else {"median": None, "p95": None})
            s["faults"] = {"count": sum(1 for r in runs if r["final_mode"] == "FAULT")}
            out[ctrl] = s
        return out

    def statistics(self, baseline: str | None = "kin-pi") -> dict[str, dict[str, dict | None]]:
        """controller -> metric -> median, its bootstrap 95 % interval, p95 and n over the
        runs (STAT_METRICS), and against ``baseline`` (when it ran) "paired": the same of
        the per-run differences controller - baseline, on the same draws."""
        out = {}
        for ctrl, runs in self.metrics.items():
            d: dict[str, dict | None] = {}
            for name, _, _ in STAT_METRICS:
                vals = [r.get(name) for r in runs]
                have = [v for v in vals if v is not None]
                d[name] = median_ci(have).as_dict() if have else None
                if d[name] is not None and baseline in self.metrics and ctrl != baseline:
                    base = [r.get(name) for r in self.metrics[baseline]]
                    pairs = [(a, b) for a, b in zip(vals, base) if a is not None and b is not None]
                    if pairs:
                        a, b = zip(*pairs)
                        d[name]["paired"] = {"baseline": baseline, **paired_difference(a, b).as_dict()}
            out[ctrl] = d
        return out

    def statistics_table(self, baseline: str | None = "kin-pi") -> str:
        """Per metric and controller: median [95 % CI], p95, and the paired difference
        against ``baseline`` [95 % CI], marked * where the interval excludes zero."""
        stats = self.statistics(baseline)
        lines = [f"medians with bootstrap 95 % intervals over {len(self.draws)} runs"
                 + (f"; paired: controller - {baseline} on the same runs (* the interval excludes 0)"
                    if baseline in self.metrics else "")]
        for name, label, unit in STAT_METRICS:
            lines.append(f"{label} [{unit}]:")
            for ctrl, d in stats.items():
                e = d[name]
                if e is None:
                    lines.append(f"  {ctrl:16s} -")
                    continue
                row = f"  {ctrl:16s} {e['median']:.4g} [{e['ci_low']:.4g}, {e['ci_high']:.4g}]  p95 {e['p95']:.4g}"
                p = e.get("paired")
                if p is not None:
                    star = "*" if p["ci_low"] > 0 or p["ci_high"] < 0 else " "
                    row += f"   {p['median']:+.4g} [{p['ci_low']:+.4g}, {p['ci_high']:+.4g}]{star}"
                lines.append(row)
        return "\n".join(lines)

    def table(self, metrics: Sequence[str] = SUMMARY_METRICS[:7] + ("peak_tau", "duty_tv")) -> str:
        """A fixed-width table: one row per metric, median / p95 per controller."""
        summ = self.summary()
        ctrls = list(self.metrics)
        head = f"{'metric (median / p95)':26s}" + "".join(f"{c:>24s}" for c in ctrls)
        lines = [head, "-" * len(head)]
        for name in metrics:
            cells = []
            for c in ctrls:
                v = summ[c][name]
                cells.append("-" if v["median"] is None else f"{v['median']:.4g} / {v['p95']:.4g}")
            lines.append(f"{name:26s}" + "".join(f"{x:>24s}" for x in cells))
        lines.append(f"{'runs ending in FAULT':26s}" + "".join(f"{summ[c]['faults']['count']:>24d}" for c in ctrls))
        return "\n".join(lines)

    def write(self, path: Path, baseline: str | None = "kin-pi") -> None:
        """All runs as CSV (``.csv``: one row per run and controller, its drawn plant,
        seeds and substeps, then every metric) or everything as JSON (``.json``, summary
        and the statistics against ``baseline`` included)."""
        check_sweep_output(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda tmp: self._write(tmp, path.suffix, baseline))

    def _write(self, path: Path, suffix: str, baseline: str | None = "kin-pi") -> None:
        if suffix == ".json":
            doc = {"scenario": self.scenario, "model": self.model, "plant": self.plant, "seed": self.seed,
                   "vary": [str(v) for v in self.vary], "runs": len(self.draws),
                   "summary": self.summary(), "statistics": self.statistics(baseline),
                   "draws": [{"index": d.index, **{p: getattr(d.plant, p) for p in PLANT_PARAMS},
                              "sensor_seed": d.sensor_seed, "disturbance_seed": d.disturbance_seed,
                              "substeps": d.substeps}
                             for d in self.draws],
                   "metrics": self.metrics}
            path.write_text(json.dumps(doc, indent=1) + "\n")
            return
        names = sorted({k for runs in self.metrics.values() for r in runs for k in r})
        if suffix == ".mcap":
            self._write_mcap(path, names)
            return
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["controller", "run", *PLANT_PARAMS, "sensor_seed", "disturbance_seed", "substeps", *names])
            for ctrl, runs in self.metrics.items():
                for d, r in zip(self.draws, runs):
                    w.writerow([ctrl, d.index, *(repr(getattr(d.plant, p)) for p in PLANT_PARAMS),
                                d.sensor_seed, "" if d.disturbance_seed is None else d.disturbance_seed,
                                d.substeps, *("" if r.get(n) is None else
                                              (repr(r[n]) if isinstance(r[n], float) else r[n]) for n in names)])


    def _write_mcap(self, path: Path, names: list[str]) -> None:
        """A topic per controller, /sweep/<controller>, of wmrtrack_msgs/msg/SweepRun: the
        run's index, drawn plant, seeds and substeps, then its metrics (a missing one NaN,
        or "" for a name), one message per run at t = run index seconds."""
        from ..analysis.mcap_log import McapLog

        # one type per metric over every controller's runs: every topic has the same definition
        every = {n: [r.get(n) for runs in self.metrics.values() for r in runs] for n in names}
        kind = {n: "str" if any(isinstance(v, str) for v in vs) else "int" if all(isinstance(v, int) for v in vs)
                else "float" for n, vs in every.items()}

        def column(n, values):
            if kind[n] == "str":
                return np.array(["" if v is None else str(v) for v in values])
            if kind[n] == "int":
                return np.array(values, np.int64)
            return np.array([np.nan if v is None else float(v) for v in values], np.float64)

        meta = {"kind": "sweep", "scenario": self.scenario, "model": self.model, "plant": self.plant,
                "seed": self.seed, "vary": ",".join(map(str, self.vary)), "runs": len(self.draws)}
        ns = np.array([d.index for d in self.draws], np.int64) * 1_000_000_000
        with McapLog(path, meta) as log:
            for ctrl, runs in self.metrics.items():
                cols = {"run": np.array([d.index for d in self.draws], np.int64)}
                cols.update({p: np.array([getattr(d.plant, p) for d in self.draws], float) for p in PLANT_PARAMS})
                cols["sensor_seed"] = np.array([d.sensor_seed for d in self.draws], np.int64)
                cols["disturbance_seed"] = np.array([-1 if d.disturbance_seed is None else d.disturbance_seed
                                                     for d in self.draws], np.int64)
                cols["substeps"] = np.array([d.substeps for d in self.draws], np.int64)
                cols.update({n: column(n, [r.get(n) for r in runs]) for n in names})
                log.table(f"/sweep/{ctrl}", "wmrtrack_msgs/msg/SweepRun", cols, ns)


def check_sweep_output(path: Path) -> Path:
    """A sweep's output path, checked before the sweep runs."""
    path = Path(path)
    if path.suffix not in (".csv", ".json", ".mcap"):
        raise ConfigError(f"--out {path}: a sweep writes FILE.csv (every run), FILE.json (runs and summary) or "
                          "FILE.mcap (every run, a topic per controller)")
    return path


def parse_controllers(text: str, option: str = "--controller") -> list[str]:
    """``--controller a,b``: known names, at least one, none twice."""
    names = [c.strip() for c in text.split(",") if c.strip()]
    if not names:
        raise ConfigError(f"{option} {text!r} names no controller; expected some of {', '.join(CONTROLLERS)}")
    for c in names:
        if c not in CONTROLLERS:
            close = difflib.get_close_matches(c, CONTROLLERS, n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise ConfigError(f"{option}: unknown controller {c!r}{hint}; expected some of {', '.join(CONTROLLERS)}")
    if len(set(names)) != len(names):
        raise ConfigError(f"{option} {text!r} names a controller twice")
    return names


def check_batch(sc: Scenario, runs: int, chunk: int) -> None:
    """A chunk of robots whose record fits in memory (each robot-step about 720 bytes)."""
    robots = min(chunk, runs)
    if sc.steps * robots > MAX_STEPS:
        raise ConfigError(f"{sc.steps} steps x {robots} robots per chunk is more than a batch's in-memory record "
                          f"holds ({MAX_STEPS} robot-steps, 2 GiB): use a smaller --chunk or --duration")


def sweep(sc: Scenario, runs: int, vary: Sequence[Variation], controllers: Sequence[str] = tuple(CONTROLLERS),
          model: str = "f32", seed: int = 0, chunk: int = 100, executor=None,
          progress: Progress = QUIET, plant: str = "c", transient: float = 20.0) -> SweepResult:
    """``runs`` randomised runs of ``sc`` with every controller. ``executor`` defaults
    to the serial one; ``progress`` shows the chunks as they complete. ``plant``:
    the float64 plant in C (default: the same to rounding as numpy's, pinned by
    tests/test_plant_c.py, and ten to twenty times faster) or the numpy reference."""
    if runs < 1:
        raise ConfigError(f"runs = {runs} violates runs >= 1")
    if chunk < 1:
        raise ConfigError(f"chunk = {chunk} violates chunk >= 1")
    if plant not in PLANT_BACKENDS:
        raise ConfigError(f"unknown plant {plant!r}; expected one of {', '.join(PLANT_BACKENDS)}")
    for c in controllers:
        if c not in CONTROLLERS:
            raise ConfigError(f"unknown controller {c!r}; expected some of {', '.join(CONTROLLERS)}")
    check_batch(sc, runs, chunk)
    executor = executor if executor is not None else SerialExecutor()
    draws = draw_runs(sc, vary, runs, seed)
    pieces = [draws[i:i + chunk] for i in range(0, runs, chunk)]
    # the heaviest chunks first (their robots' RK4 substeps: a stiff robot can take a
    # thousand times the nominal's), so that the pool's last chunks are light ones and
    # no worker finishes a heavy chunk alone at the end (a sweep's results do not depend
    # on the order: every run is its own)
    order = sorted(range(len(pieces)), key=lambda j: -sum(d.substeps for d in pieces[j]))
    t0 = time.perf_counter()
    pending = {}
    for c in controllers:
        for j in order:
            pending[(c, j)] = executor.submit(run_chunk, sc, c, model, pieces[j], plant, transient)
    results = {}
    with progress.stage(f"sweep {sc.name}", len(pending), "chunk") as bar:
        while pending:
            done = [key for key, f in pending.items() if f.done()]
            for key in done:
                results[key] = pending.pop(key).result()
            bar.update(len(done))
            if pending and not done:
                time.sleep(0.02)
    seconds = time.perf_counter() - t0
    metrics = {c: [m for j in range(len(pieces)) for m in results[(c, j)]] for c in controllers}
    from .closed_loop import calibration_steps
    steps = sc.steps + calibration_steps(sc)
    return SweepResult(sc.name, model, seed, tuple(vary), draws, metrics, seconds,
                       robot_steps=steps * runs * len(controllers), plant=plant)
