"""`wmrtrack bench`: throughput of the golden model and the C core, a benchmark (never
a timed test). All on the paper scenario's recorded measurements:

- MIL: the golden model's step (controller only) and the closed loop with the
  float64 RK4 plant (the scenario's substeps: paper's 2), scalar (N = 1) and a batch of
  N robots;
- SIL: the C core through ``wmr_run`` (many steps in one cffi call), through one cffi
  call of ``wmr_step`` per step, and through ``wmr_step_many`` over N robots;
- the plant alone: one period of N robots, numpy against the C plant (sim/cplant.py),
  at each scenario's substeps (paper 2, field 10: the label says);
- whole runs of `sim --model c`: paper and field at full duration, the C core on the
  numpy plant and on the C plant (then in C whole);
- Monte Carlo: ``wmrtrack sweep`` end to end (draws, closed loops, metrics; each drawn
  robot at its own substeps, sim/plant.py's robot_substeps) over the machine's cores,
  batch MIL-f32 and the C batch call, N = 1, 100, 10 000 runs of the paper scenario
  shortened to 1 s, chunks of at most 1000 robots; the C core's rows on
  the numpy plant and on the C plant, in the same run; then field shortened to 1 s (its
  gyro calibration's 100 periods and 100 in RUN), N = 100 and 10 000, on the C plant;
- the virtual HIL: the image `make firmware` builds in sensors mode on `field` (10 s of
  the machine), its real-time factor against the wall clock, with the process's CPU
  time beside it (a wall clock far above the CPU time says the machine was busy), and
  the engine's own counts a period: instructions, starts of the emulator, register
  accesses that reached the Python models.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from .sil import CoreController
from .golden.controller import Controller
from .scenario import load_scenario
from .harness.closed_loop import measure_exact, run


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _frames(sc, steps: int, n: int) -> list[dict[str, np.ndarray]]:
    rec = run(sc, "f64", steps=steps)
    return [measure_exact(np.stack([np.repeat(rec.columns[f][k], n) for f in ("x", "y", "theta", "v", "omega")]))
            for k in range(steps)]


def _mil(sc, model: str, frames) -> float:
    ctrl = Controller(sc.controller, sc.reference, model, len(frames[0]["x"]))
    ctrl.start()
    return _timed(lambda: [ctrl.step(k, f) for k, f in enumerate(frames)])


def _closed_loop(sc, model: str, n: int, steps: int) -> float:
    return _timed(lambda: run(sc, model, plants=[sc.plant] * n, steps=steps))


def _sil_run(sc, frames) -> float:
    c = CoreController(sc.controller, sc.reference)
    c.start()
    arr = c.frame_array(np.arange(len(frames)), {f: np.concatenate([fr[f] for fr in frames]) for f in frames[0]})
    return _timed(lambda: c.run_frames(arr))


def _sil_per_call(sc, frames) -> float:
    """One cffi call of wmr_step per step, inputs prepared beforehand."""
    c = CoreController(sc.controller, sc.reference)
    c.start()
    ffi, lib = c.core.ffi, c.core.lib
    inputs = ffi.new("wmr_input_t[]", len(frames))
    for k, fr in enumerate(frames):
        inputs[k].k = k
        inputs[k].kind = lib.WMR_FRAME_MEASURED
        for f in fr:
            setattr(inputs[k].measured, f, float(fr[f][0]))
    out = ffi.new("wmr_output_t *")
    step, ctx = lib.wmr_step, c.ctx
    return _timed(lambda: [step(ctx, inputs + k, out) for k in range(len(frames))])


def _sil_many(sc, frames) -> float:
    c = CoreController(sc.controller, sc.reference, n=len(frames[0]["x"]))
    c.start()
    return _timed(lambda: [c.step(k, f) for k, f in enumerate(frames)])


def _plant(sc, backend: str, n: int, steps: int) -> float:
    from .sim.cplant import make_plant
    from .sim.plant import STATE_FIELDS
    init = np.array([[getattr(sc.initial, f)] * n for f in STATE_FIELDS], float)
    plant = make_plant(backend, [sc.plant] * n, init, sc.actuator, sc.disturbances, sc.substeps)
    command = {f: np.full(n, 0.5) for f in ("tauL", "tauR", "dutyL", "dutyR")}
    return _timed(lambda: [plant.advance(k, sc.controller.Ts, command) for k in range(steps)])


def whole_runs() -> list[tuple]:
    """(scenario, plant, simulated s, wall s) of whole runs as `sim --model c` makes them:
    the C core on the numpy plant (the reference) and on the C plant (the loop then goes
    in C whole, paper's exact measurements and field's raw sensors alike:
    host/csrc/wmr_loop.c)."""
    rows = []
    for name in ("paper", "field"):
        sc = load_scenario(name)
        for plant in ("numpy", "c"):
            rows.append((name, plant, sc.duration, _timed(lambda: run(sc, "c", plant_backend=plant))))
    return rows


def monte_carlo(sizes=(1, 100, 10_000), models=(("f32", "numpy"), ("c", "numpy"), ("c", "c")),
                duration: float = 1.0, scenario: str = "paper") -> list[tuple]:
    """(model, plant, N, robot-steps, seconds) of whole sweeps on a process pool of all
    cores (the sweep's own clock: from the first chunk submitted to the last result)."""
    from .scenario import with_duration
    from .harness.sweep import make_executor, parse_vary, sweep

    sc = with_duration(load_scenario(scenario), duration)
    cores = os.cpu_count() or 1
    rows = []
    with make_executor("processes", cores) as ex:
        sweep(sc, 2, parse_vary("seed"), ("dcl",), "f32", 0, 1, ex)   # warm the workers up
        for model, plant in models:
            for n in sizes:
                chunk = min(1000, max(1, math.ceil(n / cores)))
                res = sweep(sc, n, parse_vary("m=±20%,J=±20%,seed"), ("dcl",), model, 0, chunk, ex, plant=plant)
                rows.append((model, plant, n, res.robot_steps, res.seconds))
    return rows


def hil(duration: float = 10.0) -> dict:
    """One `field` run on the virtual HIL: the figures `main` prints."""
    from .boards.pil import build_image
    from .hil.session import run_hil
    from .scenario import with_duration
    sc = with_duration(load_scenario("field"), duration)
    image = build_image()
    wall, cpu = time.monotonic(), time.process_time()
    r = run_hil(sc, image)
    wall, cpu = time.monotonic() - wall, time.process_time() - cpu
    m = r.machine
    periods = m.cpu.seconds() / sc.controller.Ts
    return {"ok": r.ok, "machine_s": m.cpu.seconds(), "wall_s": wall, "cpu_s": cpu,
            "instructions": m.cpu.c.instructions / periods, "starts": m.cpu.starts / periods,
            "host_accesses": m.cpu.c.host_accesses / periods, "period_instructions": (r.period_cost or (0, 0))[0]}


def main(steps: int = 2000, batch: int = 1000) -> int:
    sc = load_scenario("paper")
    batch_steps = max(50, steps // 10)
    scalar, many = _frames(sc, steps, 1), _frames(sc, batch_steps, batch)
    rows = [
        ("MIL f64, controller only", 1, steps, _mil(sc, "f64", scalar)),
        ("MIL f32, controller only", 1, steps, _mil(sc, "f32", scalar)),
        ("MIL f64, closed loop (with plant)", 1, steps, _closed_loop(sc, "f64", 1, steps)),
        ("MIL f32, closed loop (with plant)", 1, steps, _closed_loop(sc, "f32", 1, steps)),
        ("MIL f64, controller only, batch", batch, batch_steps, _mil(sc, "f64", many)),
        ("MIL f32, controller only, batch", batch, batch_steps, _mil(sc, "f32", many)),
        ("MIL f32, closed loop, batch", batch, batch_steps, _closed_loop(sc, "f32", batch, batch_steps)),
        ("SIL C core, wmr_run (one call)", 1, steps, _sil_run(sc, scalar)),
        ("SIL C core, one cffi call per step", 1, steps, _sil_per_call(sc, scalar)),
        ("SIL C core, wmr_step_many, batch", batch, batch_steps, _sil_many(sc, many)),
        ("SIL C core, closed loop (with plant)", 1, steps, _closed_loop(sc, "c", 1, steps)),
        ("SIL C core, closed loop in C (C plant)", 1, steps,
         _timed(lambda: run(sc, "c", plant_backend="c", steps=steps))),
    ]
    for name in ("paper", "field"):
        plant_sc = load_scenario(name)
        for backend in ("numpy", "c"):
            rows.append((f"plant only, {name} ({plant_sc.substeps} substeps), {backend}", batch, batch_steps,
                         _plant(plant_sc, backend, batch, batch_steps)))
    print(f"wmrtrack bench: paper scenario, {steps} scalar steps, {batch_steps} steps of {batch} robots")
    print(f"{'measurement':40s} {'N':>6s} {'robot-steps/s':>14s} {'ns/robot-step':>14s}")
    for name, n, k, seconds in rows:
        rate = n * k / seconds
        print(f"{name:40s} {n:6d} {rate:14.0f} {1e9 / rate:14.0f}")
    print("\nwhole runs, C core (as `sim --model c`; the run alone, start-up excluded):")
    print(f"{'scenario, plant':40s} {'simulated s':>11s} {'wall s':>9s} {'x real time':>12s}")
    for name, plant, simulated, wall in whole_runs():
        print(f"{name + ', ' + plant + ' plant':40s} {simulated:11.1f} {wall:9.3f} {simulated / wall:12.0f}")
    from .analysis.accuracy import format_ulp_table, ulp_table
    print("\nfloat32 functions of the golden model and the C core, maximum error:")
    print(format_ulp_table(ulp_table()))
    cores = os.cpu_count() or 1
    print(f"\nMonte Carlo (wmrtrack sweep, dcl, m=±20%,J=±20%,seed, the scenario shortened to 1 s, {cores} worker "
          f"processes; field's robot-steps count its gyro calibration's):")
    print(f"{'scenario, model':48s} {'N':>6s} {'robot-steps/s':>14s} {'seconds':>14s}")
    for scenario, kw in (("paper", {}), ("field", {"sizes": (100, 10_000), "models": (("c", "c"),)})):
        for model, plant, n, rs, seconds in monte_carlo(scenario=scenario, **kw):
            label = f"{scenario}, " + ("MIL f32, batch golden model" if model == "f32" else "SIL C core") \
                + f", {plant} plant"
            print(f"{label:48s} {n:6d} {rs / seconds:14.0f} {seconds:14.2f}")
    h = hil()
    print(f"\nvirtual HIL (the image in sensors mode, field, {h['machine_s']:.1f} s of the machine, "
          f"{'bit-exact' if h['ok'] else 'NOT bit-exact'}):")
    print(f"  real-time factor {h['machine_s'] / h['wall_s']:.1f} x: {h['wall_s']:.2f} s wall clock, "
          f"{h['cpu_s']:.2f} s CPU time (the run, start-up excluded)")
    print(f"  a period: {h['instructions']:.0f} instructions on average ({h['period_instructions']} the median "
          f"in steady state), {h['starts']:.1f} starts of the emulator, {h['host_accesses']:.0f} register "
          f"accesses reaching the Python models")
    return 0
