"""The report's calculations: the runs (every scenario with every controller, in parallel),
the Monte Carlo sweeps, and the numbers the text argues from. No figure and no Markdown
here (render.py, figures.py); every number is computed from the runs it returns."""

from __future__ import annotations

import math
import os
from concurrent.futures import as_completed
from dataclasses import dataclass, replace

import numpy as np

from ..analysis.metrics import robot_frame_errors, run_metrics
from ..analysis.runio import with_mode_names
from ..children import WorkerPool
from ..harness.closed_loop import run
from ..presets import CONTROLLERS, with_controller
from ..progress import QUIET, Progress
from ..scenario import Scenario, load_scenario, with_duration

SCENARIOS = ("paper", "field-raw", "field")
#: the paper's own pose path on the field (held raw UWB), where the sensitivity analysis looks
RAW = "field-raw"
#: the Monte Carlo comparison: scenarios, controllers, runs each, what each run draws
MONTE_CARLO = (("field-raw", "field", "field-uwb100"), ("dcl", "dcl-const-eso", "dcl-bl", "kin-pi", "kin-only"), 50,
               "m=±10%,J=±10%,seed")
#: the disturbance family (issue 31 section 4): where the paper's method should win. Each
#: scenario is `field` with one disturbance; `field` itself is the undisturbed baseline.
#: Controllers: the three of the Monte Carlo and DIRECTED_FF, on the same draws.
DISTURBANCE_FAMILY = (("field", "field-ramp", "field-payload", "field-stick", "field-push"),
                      ("dcl", "dcl-bl", "kin-pi"), 50, "m=±10%,J=±10%,seed")
#: direction-keeping saturation and the motor's back-EMF feedforward (ke N / V) on a
#: controller: name -> the controller it is built on. Each is compared with the kin-pi of
#: the same actuator handling (like for like: both options help kin-pi too)
DIRECTED_FF = {"dcl-bl+dir+emf": "dcl-bl", "kin-pi+dir+emf": "kin-pi"}


def baseline_of(controller: str) -> str:
    """The kin-pi a controller is compared with: the one with the same actuator handling."""
    return "kin-pi+dir+emf" if controller in DIRECTED_FF else "kin-pi"

#: an ESO-based controller "wins" where it beats kin-pi by at least this fraction of
#: kin-pi's error, paired interval excluding 0, while no worse than FIELD_MARGIN on field
WIN_FRACTION, FIELD_MARGIN = 0.20, 0.001
#: what the example runs are held against the Monte Carlo on (typical_runs)
TYPICAL_METRICS = (("true_pos_std_late", "late position error", 1e3, "mm"),
                   ("est_pos_rms_late", "late estimate position error", 1e3, "mm"),
                   ("est_theta_rms_late", "late estimate heading error", 1e3, "mrad"))
#: the sensitivity check: field with a 100 Hz UWB, for these controllers
SENSITIVITY = ("field-uwb100", ("dcl", "dcl-bl", "kin-pi", "kin-only"))


def actuator_variants() -> dict[str, Scenario]:
    """field-uwb100 with the motor changed, to find where dcl's own offset comes from:
    a 48 V supply (4 x the torque range, tau_max to match) and a motor without back-EMF."""
    base = load_scenario(SENSITIVITY[0])
    a = base.actuator
    v48 = replace(a, V_batt=4 * a.V_batt)
    return {"uwb100-48V": replace(base, actuator=v48, controller=replace(base.controller, tau_max=v48.stall_torque),
                                  description="field-uwb100, 48 V supply"),
            "uwb100-no-emf": replace(base, actuator=replace(a, ke=0.0), description="field-uwb100, no back-EMF")}


#: Table 2 of the paper: standard deviations of the x, y, theta errors on the real robot
PAPER_TABLE2 = {"this paper (dcl)": (0.25, 0.06, 0.35), "compared method": (0.37, 0.07, 1.14)}


@dataclass
class ReportRun:
    scenario: Scenario
    controller: str
    cols: dict[str, np.ndarray]      # one robot's columns, mode and fault as names
    metrics: dict[str, object]


def _one_run(sc: Scenario, controller: str, model: str) -> ReportRun:
    """One run: the C core on the C plant (model c, as `sim --model c`), the golden model
    on the numpy plant (f32, f64)."""
    sc = replace(sc, controller=with_controller(sc.controller, controller))
    cols = with_mode_names(run(sc, model, plant_backend="c" if model == "c" else "numpy").robot(0))
    return ReportRun(sc, controller, cols, run_metrics(cols, transient=min(20.0, sc.duration / 2)))


def run_all(duration: float | None = None, model: str = "f32", jobs: tuple = (),
            workers: int | None = None, variants: dict | None = None,
            progress: Progress = QUIET) -> dict[tuple[str, str], ReportRun]:
    """Every (scenario, controller) of ``jobs``, in parallel over the machine's cores. A
    scenario is a name, or a label of ``variants`` (label -> Scenario)."""
    variants = variants or {}
    scs = {name: with_duration(variants[name] if name in variants else load_scenario(name), duration)
           for name, _ in jobs}
    with WorkerPool(max_workers=workers or os.cpu_count() or 1) as ex, \
            progress.stage("report: runs", len(jobs), "run") as bar:
        futures = {(name, c): ex.submit(_one_run, scs[name], c, model) for name, c in jobs}
        for f in as_completed(futures.values()):
            bar.update(1)
        return {key: f.result() for key, f in futures.items()}


def felt_disturbance(cols: dict[str, np.ndarray], sc: Scenario) -> dict[str, np.ndarray]:
    """The lumped disturbance each channel felt over period k, as the ESO defines it:
    (y_{k+1} - y_k)/Ts - b0 u_k, from the true plant velocities (NaN on the last row)."""
    Ts = sc.controller.Ts
    out = {}
    for ch, y, b0 in (("v", "v", sc.controller.v.b0), ("w", "omega", sc.controller.omega.b0)):
        yy = np.asarray(cols[y], float)
        d = np.full(len(yy), np.nan)
        d[:-1] = np.diff(yy) / Ts - b0 * np.asarray(cols[f"{ch}_u"], float)[:-1]
        out[ch] = d
    return out


def monte_carlo(duration: float | None, progress: Progress = QUIET) -> dict:
    """MONTE_CARLO's sweeps, scenario -> SweepResult (C core and C plant: the C core is
    bit-exact with MIL-f32, test_lockstep.py), every controller on the same draws; late
    is t > 20 s, or the second half of a shortened run."""
    from ..harness.sweep import make_executor, parse_vary, sweep
    scenarios, controllers, runs, vary = MONTE_CARLO
    ex = make_executor("processes")
    try:
        out = {}
        for name in scenarios:
            sc = with_duration(load_scenario(name), duration)
            out[name] = sweep(sc, runs, parse_vary(vary), controllers, model="c", seed=0, chunk=runs, executor=ex,
                              plant="c", transient=min(20.0, sc.duration / 2), progress=progress)
        return out
    except BaseException:
        ex.terminate()                       # Ctrl-C, SIGTERM: the workers end now
        raise
    finally:
        ex.shutdown()


def robot_frame_offsets(cols, after: float) -> dict[str, float]:
    """Mean and std of the true pose error in the robot frame after ``after`` s in RUN:
    along the track (ex, > 0: behind the reference) and lateral (ey, > 0: to the left)."""
    t = np.asarray(cols["t"], float)
    late = (cols["mode"] == "RUN") & (t > after)
    ex, ey = (e[late] for e in robot_frame_errors(cols))
    return {"along": float(ex.mean()), "along_std": float(ex.std()),
            "lateral": float(ey.mean()), "lateral_std": float(ey.std())}


def peaking_ratios(runs) -> dict[tuple[str, str], float]:
    """(scenario, channel) -> ESO peaking of dcl-const-eso / dcl (> 1: Remark 3 holds)."""
    out = {}
    for scn in SCENARIOS:
        a, b = runs.get((scn, "dcl")), runs.get((scn, "dcl-const-eso"))
        if a is None or b is None:
            continue
        for ch in ("v", "w"):
            pa, pb = a.metrics[f"eso_peak_{ch}"], b.metrics[f"eso_peak_{ch}"]
            out[(scn, ch)] = float(pb / pa) if pa else float("inf")
    return out


def field_ratios(runs) -> tuple[dict[str, float], float]:
    """On field: kin-pi's late standard deviation over dcl's per error (> 1: dcl tracks
    better), and dcl's duty total variation over kin-pi's."""
    f_dcl, f_pi = runs[("field", "dcl")].metrics, runs[("field", "kin-pi")].metrics
    ratios = {e: (f_pi[f"true_{e}_std_late"] / f_dcl[f"true_{e}_std_late"])
              if f_dcl[f"true_{e}_std_late"] else float("nan") for e in ("xe", "ye", "thetae")}
    tv = (f_dcl["duty_tv"] / f_pi["duty_tv"]) if f_pi["duty_tv"] else float("nan")
    return ratios, tv


@dataclass
class OffsetAnalysis:
    """Where dcl's difference from kin-pi on RAW comes from: the late position errors, the
    robot-frame offsets, their superposition and the motor variants (render.py says it)."""
    late_pos: dict                # (scenario, controller) -> sqrt(sx^2 + sy^2) late
    off: dict                     # (scenario, controller) -> robot_frame_offsets, RAW and SENSITIVITY
    pred: dict[str, float]        # dcl's offset on RAW predicted: its own plus the held position's
    adds_up: bool                 # the prediction within 1 cm of the measurement
    opposite: bool                # dcl's own lateral offset opposes the held position's
    var: dict                     # (variant, controller) -> robot_frame_offsets
    gone: bool                    # with either motor change dcl's offset within 1 cm of kin-pi's
    emf: float                    # the back-EMF's share of the supply at the reference speed


def offset_analysis(runs, late: float, variants: dict) -> OffsetAnalysis:
    sens = SENSITIVITY[0]
    late_pos = {k: math.hypot(r.metrics["true_xe_std_late"] or 0.0, r.metrics["true_ye_std_late"] or 0.0)
                for k, r in runs.items()}
    off = {k: robot_frame_offsets(r.cols, late) for k, r in runs.items() if k[0] in (RAW, sens)}
    # superposition: dcl's own offset (good sensors) + what the held 10 Hz position costs
    # the ideal velocity loop (kin-only, field-raw minus field-uwb100)
    pred = {q: off[(sens, "dcl")][q] + off[(RAW, "kin-only")][q] - off[(sens, "kin-only")][q]
            for q in ("along", "lateral")}
    adds_up = all(abs(pred[q] - off[(RAW, "dcl")][q]) < 0.01 for q in pred)
    hold = off[(RAW, "kin-only")]["lateral"] - off[(sens, "kin-only")]["lateral"]
    opposite = hold * off[(sens, "dcl")]["lateral"] < 0
    var = {k: robot_frame_offsets(r.cols, late) for k, r in runs.items() if k[0] in variants}
    gone = all(abs(var[(v, "dcl")]["lateral"] - var[(v, "kin-pi")]["lateral"]) < 0.01 for v in variants)
    motor, sc_s = runs[(sens, "dcl")].scenario.actuator, runs[(sens, "dcl")].scenario
    emf = motor.ke * motor.N * sc_s.reference.v / sc_s.plant.r / motor.V_batt
    return OffsetAnalysis(late_pos, off, pred, adds_up, opposite, var, gone, emf)


def best_on_field(runs) -> str:
    """The controller with a velocity loop whose late true position error on field is least."""
    return min((c for c in CONTROLLERS if ("field", c) in runs and c != "kin-only"),
               key=lambda c: runs[("field", c)].metrics["true_pos_std_late"] or math.inf)


def monte_carlo_verdicts(results) -> dict[str, tuple[dict, float]]:
    """Scenario -> (dcl-bl's paired difference against kin-pi, its duty TV over dcl's)."""
    verdict = {}
    for name, res in results.items():
        st = res.statistics("kin-pi")
        bl = st["dcl-bl"]["true_pos_std_late"]
        if bl is not None:
            verdict[name] = (bl["paired"], st["dcl-bl"]["duty_tv"]["median"] / st["dcl"]["duty_tv"]["median"])
    return verdict


@dataclass
class Typical:
    """One example run's metric against the Monte Carlo's runs of the same scenario and
    controller: the example's value, the Monte Carlo's median and interval, and where the
    example sits among the runs (the percent of them at or below it)."""
    example: float
    median: float
    low: float
    high: float
    percentile: float
    n: int


def typical_runs(runs, results) -> dict[tuple[str, str, str], Typical]:
    """(scenario, controller, metric) -> Typical, for every example run (``runs``: one
    seed, the scenario's own, the nominal plant) whose scenario and controller the Monte
    Carlo (``results``) also ran, and every TYPICAL_METRICS the run has."""
    from ..analysis.statistics import median_ci
    out = {}
    for name, res in results.items():
        for ctrl, per_run in res.metrics.items():
            r = runs.get((name, ctrl))
            if r is None:
                continue
            for metric, _, _, _ in TYPICAL_METRICS:
                ex = r.metrics.get(metric)
                vals = np.array([m[metric] for m in per_run if m.get(metric) is not None], float)
                if ex is None or not vals.size:
                    continue
                est = median_ci(vals)
                out[(name, ctrl, metric)] = Typical(float(ex), est.median, est.low, est.high,
                                                    float(100.0 * np.mean(vals <= ex)), int(vals.size))
    return out


def directed_ff(sc: Scenario, controller: str) -> Scenario:
    """``sc`` with ``controller``, direction-keeping saturation and its motor's back-EMF
    feedforward (ke N / V_batt per rad/s of wheel speed)."""
    motor = sc.actuator
    cfg = replace(with_controller(sc.controller, controller), saturation="direction",
                  emf_duty=motor.ke * motor.N / motor.V_batt)
    return replace(sc, controller=cfg)


def disturbance_family(duration: float | None, progress: Progress = QUIET) -> dict:
    """DISTURBANCE_FAMILY's sweeps, scenario -> SweepResult with DIRECTED_FF's runs added
    under their names (the same draws: sweeps of the same seed and variation)."""
    from ..harness.sweep import make_executor, parse_vary, sweep
    scenarios, controllers, runs, vary = DISTURBANCE_FAMILY
    ex = make_executor("processes")
    try:
        out = {}
        for name in scenarios:
            sc = with_duration(load_scenario(name), duration)
            # a chunk per core: the +dir+emf sweeps run one controller each (the metrics do not
            # depend on the chunking, harness/sweep.py)
            kw = dict(model="c", seed=0, chunk=max(1, runs // (os.cpu_count() or 1)), executor=ex, plant="c",
                      transient=min(20.0, sc.duration / 2), progress=progress)
            res = sweep(sc, runs, parse_vary(vary), controllers, **kw)
            for label, base in DIRECTED_FF.items():
                ff = sweep(directed_ff(sc, base), runs, parse_vary(vary), (base,), **kw)
                res.metrics[label] = ff.metrics[base]
            out[name] = res
        return out
    except BaseException:
        ex.terminate()
        raise
    finally:
        ex.shutdown()


@dataclass
class Versus:
    """One controller against its kin-pi (baseline_of) on one scenario's runs (the same draws)."""
    baseline: str
    late: object             # Estimate of the late position error, m
    paired: object           # Estimate of the per-run difference against the baseline, m
    relative: object         # Estimate of the per-run difference over the baseline's, 1
    recovery: object | None  # Estimate of the recovery time, s (None: no timed disturbance)
    faults: int


def disturbance_verdicts(results) -> dict[tuple[str, str], Versus]:
    """(scenario, controller) -> Versus, the baselines' own rows included (paired 0)."""
    from ..analysis.statistics import median_ci, paired_difference
    out = {}
    for name, res in results.items():
        for ctrl, per_run in res.metrics.items():
            base = [r["true_pos_std_late"] for r in res.metrics[baseline_of(ctrl)]]
            late = [r["true_pos_std_late"] for r in per_run]
            pairs = [(a, b) for a, b in zip(late, base) if a is not None and b is not None]
            a, b = zip(*pairs)
            rec = [r["recovery_s"] for r in per_run if r.get("recovery_s") is not None]
            out[(name, ctrl)] = Versus(baseline_of(ctrl), median_ci(a), paired_difference(a, b),
                                       median_ci([(x - y) / y for x, y in pairs]),
                                       median_ci(rec) if rec else None,
                                       sum(1 for r in per_run if r["final_mode"] == "FAULT"))
    return out


def regimes_won(verdicts) -> list[tuple[str, str]]:
    """The (scenario, controller) where an ESO-based controller beats its kin-pi by
    WIN_FRACTION with the paired interval excluding 0 and is no worse than FIELD_MARGIN
    on field (the paired median)."""
    won = []
    for (name, ctrl), v in verdicts.items():
        if ctrl.startswith("kin-pi") or name == "field":
            continue
        field = verdicts.get(("field", ctrl))
        if (v.relative.median <= -WIN_FRACTION and v.paired.high < 0
                and field is not None and field.paired.median <= FIELD_MARGIN):
            won.append((name, ctrl))
    return won


def peaking_medians(results) -> dict[tuple[str, str], object]:
    """(scenario, channel) -> the Monte Carlo's median [95 %] of the per-run ESO peaking
    ratio dcl-const-eso / dcl (Remark 3 over seeds, not one run)."""
    from ..analysis.statistics import median_ci
    out = {}
    for name, res in results.items():
        a, b = res.metrics.get("dcl"), res.metrics.get("dcl-const-eso")
        if a is None or b is None:
            continue
        for ch in ("v", "w"):
            ratios = [rb[f"eso_peak_{ch}"] / ra[f"eso_peak_{ch}"] for ra, rb in zip(a, b)
                      if ra.get(f"eso_peak_{ch}") and rb.get(f"eso_peak_{ch}") is not None]
            if ratios:
                out[(name, ch)] = median_ci(ratios)
    return out


def offset_medians(results, scenarios, controllers) -> dict[tuple[str, str, str], object]:
    """(scenario, controller, along|lateral) -> the Monte Carlo's median [95 %] of the
    late mean offset in the robot frame."""
    from ..analysis.statistics import median_ci
    out = {}
    for name in scenarios:
        res = results.get(name)
        for ctrl in controllers:
            if res is None or ctrl not in res.metrics:
                continue
            for q in ("along", "lateral"):
                vals = [r[f"{q}_late_mean"] for r in res.metrics[ctrl] if r.get(f"{q}_late_mean") is not None]
                if vals:
                    out[(name, ctrl, q)] = median_ci(vals)
    return out
