"""Monte Carlo sweeps: parsing of --vary, the draws, determinism whatever the executor
(serial, processes, a local Dask cluster), and the outputs."""

import json
import subprocess

import distributed
import numpy as np
import pytest

from conftest import WMRTRACK
from wmrtrack.config import ConfigError
from wmrtrack.scenario import load_scenario, with_duration
from wmrtrack.sim.disturbances import UnevenGround
from wmrtrack.harness.sweep import (SerialExecutor, Variation, draw_runs, make_executor, parse_vary, rejected_fraction,
                            run_chunk, sweep)

VARY = "m=±20%,J=±20%,d=±0.01,seed"


@pytest.fixture(scope="module")
def field_short():
    return with_duration(load_scenario("field"), 0.6)


def test_vary_parses_relative_absolute_and_seed():
    assert parse_vary(VARY) == (Variation("m", 0.2, True), Variation("J", 0.2, True),
                                Variation("d", 0.01, False), Variation("seed"))
    assert parse_vary("m=+-5%, r=0.001") == (Variation("m", 0.05, True), Variation("r", 0.001, False))


@pytest.mark.parametrize("text, fragment", [
    ("mass=±20%", "'mass=±20%' is not 'seed' or PARAM"),
    ("m=±abc", "the spread must look like"),
    ("m=±120%", "below 100%"),
    ("m=±1%,m=±2%", "m given twice"),
    ("J", "'J' is not 'seed'"),
])
def test_bad_vary_is_refused_by_name(text, fragment):
    with pytest.raises(ConfigError, match=fragment.replace("(", r"\(").replace("+", r"\+")):
        parse_vary(text)


def test_draws_stay_in_their_ranges_and_depend_only_on_seed_and_index(field_short):
    draws = draw_runs(field_short, parse_vary(VARY), 200, seed=3)
    p0 = field_short.plant
    m = np.array([d.plant.m for d in draws])
    J = np.array([d.plant.J for d in draws])
    dd = np.array([d.plant.d for d in draws])
    assert np.all(np.abs(m / p0.m - 1) <= 0.2) and np.all(np.abs(J / p0.J - 1) <= 0.2)
    assert np.all(np.abs(dd - p0.d) <= 0.01)
    assert m.std() > 0.05 * p0.m                  # they do spread (uniform: 0.115 m0)
    assert len({d.sensor_seed for d in draws}) == 200 and len({d.disturbance_seed for d in draws}) == 200
    assert draw_runs(field_short, parse_vary(VARY), 50, seed=3) == draws[:50]
    assert draw_runs(field_short, parse_vary(VARY), 50, seed=4) != draws[:50]
    # without "seed", the scenario's seeds stay
    plain = draw_runs(field_short, parse_vary("m=±10%"), 3, seed=0)
    assert {d.disturbance_seed for d in plain} == {None} and {d.sensor_seed for d in plain} == {field_short.seed}


def test_impossible_robots_are_redrawn_and_counted():
    """The issue's own example m=±20%,J=±20% reaches J - m d^2 <= 0 (J_c = 0.07 kg m^2 is
    small against m d^2 = 0.18): those draws are rejected, every accepted plant is
    physical, and the share is measured."""
    sc = load_scenario("paper")
    vary = parse_vary("m=±20%,J=±20%")
    draws = draw_runs(sc, vary, 300, seed=0)
    assert all(d.plant.J - d.plant.m * d.plant.d ** 2 > 0 for d in draws)
    share = rejected_fraction(sc, vary)
    assert 0.005 < share < 0.05, share            # measured: 0.017 of 2000 draws
    # a spread that almost never gives a physical robot (d must lie in [0, 0.236) m)
    with pytest.raises(ConfigError, match=r"run 0 drew no possible plant in 100 tries \(last: plant\.[dJ] = "):
        draw_runs(sc, parse_vary("d=±1000"), 1, seed=0)


def test_per_robot_ground_is_each_robots_own_field():
    g = UnevenGround(seed=5)
    both = g.per_robot([5, 9])
    px, py = np.array([1.0, 2.0]), np.array([3.0, 4.0])
    assert np.array_equal(both.height(px, py)[0:1], g.height(px[0:1], py[0:1]))
    assert np.array_equal(both.height(px, py)[1:2], UnevenGround(seed=9).height(px[1:2], py[1:2]))


def test_a_batch_chunk_equals_single_runs(field_short):
    """A robot's metrics do not depend on the batch it ran in, so chunking is free."""
    draws = draw_runs(field_short, parse_vary(VARY), 3, seed=1)
    batch = run_chunk(field_short, "dcl", "f32", draws)
    single = [run_chunk(field_short, "dcl", "f32", [d])[0] for d in draws]
    assert batch == single


@pytest.mark.slow
def test_sweep_is_deterministic_whatever_the_executor_and_chunking(field_short):
    vary = parse_vary(VARY)
    kw = dict(controllers=("dcl", "kin-pi"), model="f32", seed=11)
    ref = sweep(field_short, 6, vary, chunk=6, executor=SerialExecutor(), **kw)
    with make_executor("processes", workers=2) as ex:
        par = sweep(field_short, 6, vary, chunk=2, executor=ex, **kw)
    assert par.metrics == ref.metrics
    again = sweep(field_short, 6, vary, chunk=4, **kw)
    assert again.metrics == ref.metrics
    other = sweep(field_short, 6, vary, chunk=6, **{**kw, "seed": 12})
    assert other.metrics != ref.metrics
    # the C core's batch call gives the float32 golden model's numbers bit for bit
    c = sweep(field_short, 6, vary, chunk=3, **{**kw, "model": "c"})
    assert c.metrics == ref.metrics


def test_sweep_on_a_local_dask_cluster_gives_the_same_numbers(field_short):
    vary = parse_vary("m=±20%,seed")
    kw = dict(controllers=("dcl",), model="f32", seed=2)
    ref = sweep(field_short, 4, vary, chunk=2, **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        client = make_executor("processes", dask=cluster.scheduler_address)
        try:
            assert len(client.scheduler_info()["workers"]) == 2
            res = sweep(field_short, 4, vary, chunk=2, executor=client, **kw)
        finally:
            client.close()
    assert res.metrics == ref.metrics


def test_summary_table_and_files(field_short, tmp_path):
    res = sweep(field_short, 5, parse_vary(VARY), controllers=("dcl", "kin-only"), chunk=5, seed=0)
    s = res.summary()
    vals = [r["true_xe_std"] for r in res.metrics["dcl"]]
    assert s["dcl"]["true_xe_std"]["median"] == pytest.approx(float(np.median(vals)))
    assert s["dcl"]["true_xe_std"]["p95"] == pytest.approx(float(np.percentile(vals, 95)))
    assert s["kin-only"]["peak_tau"]["median"] == 0.0        # no torque: the plant follows vK, omegaK
    table = res.table()
    assert "dcl" in table and "kin-only" in table and "runs ending in FAULT" in table
    res.write(tmp_path / "s.csv")
    rows = (tmp_path / "s.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 5 and rows[0].startswith("controller,run,m,d,r,b,J")
    res.write(tmp_path / "s.json")
    doc = json.loads((tmp_path / "s.json").read_text())
    assert doc["runs"] == 5 and doc["vary"] == ["m=±20%", "J=±20%", "d=±0.01", "seed"]
    assert doc["metrics"]["dcl"] == res.metrics["dcl"]


def test_each_run_records_the_substeps_its_plant_is_integrated_with(tmp_path):
    """The CSV and JSON say each run's RK4 substeps: `paper`'s 2 times the power of two
    nearest q, q the larger ratio of the run's input gains 1/(m r) and b/((J - m d^2) r)
    to the scenario robot's (computed here from the drawn parameters the file holds)."""
    import csv
    import math
    sc = with_duration(load_scenario("paper"), 0.05)
    res = sweep(sc, 200, parse_vary("m=±20%,J=±20%"), controllers=("dcl",), model="c", chunk=200, seed=3)
    res.write(tmp_path / "s.csv")
    res.write(tmp_path / "s.json")
    rows = list(csv.DictReader((tmp_path / "s.csv").open()))
    p0 = sc.plant

    def expected(r):
        m, d, radius, b, J = (float(r[k]) for k in ("m", "d", "r", "b", "J"))
        q = max((p0.m * p0.r) / (m * radius),
                (b / ((J - m * d * d) * radius)) / (p0.b / ((p0.J - p0.m * p0.d ** 2) * p0.r)))
        j = 0
        while 2 ** j * math.sqrt(2) < q:
            j += 1
        return 2 * 2 ** j
    got = [int(r["substeps"]) for r in rows]
    assert got == [expected(r) for r in rows]
    assert min(got) == 2 and max(got) >= 32, sorted(got)[-5:]
    doc = json.loads((tmp_path / "s.json").read_text())
    assert [d["substeps"] for d in doc["draws"]] == got


def test_the_heaviest_chunks_go_first_and_the_results_keep_the_runs_order():
    """The sweep hands its chunks to the executor by their robots' RK4 substeps summed,
    the most first (so that no worker is left with a heavy chunk alone at the end), and
    its results are the runs' in their own order all the same (each run's plant matches
    its draw)."""
    class Recording(SerialExecutor):
        def __init__(self):
            self.order = []

        def submit(self, fn, /, *args, **kwargs):
            self.order.append([d.index for d in args[3]])
            return super().submit(fn, *args, **kwargs)

    sc = with_duration(load_scenario("paper"), 0.05)
    ex = Recording()
    res = sweep(sc, 120, parse_vary("m=±20%,J=±20%"), controllers=("dcl",), model="c", chunk=10, seed=3, executor=ex)
    cost = [sum(res.draws[i].substeps for i in chunk) for chunk in ex.order]
    assert cost == sorted(cost, reverse=True) and cost[0] > cost[-1], cost
    assert sorted(i for chunk in ex.order for i in chunk) == list(range(120))
    assert ex.order != sorted(ex.order)                      # not the runs' order: the test sees a reordering
    alone = sweep(sc, 120, parse_vary("m=±20%,J=±20%"), controllers=("dcl",), model="c", chunk=120, seed=3)
    assert res.metrics == alone.metrics


def test_cli_sweep(tmp_path):
    out = tmp_path / "sweep.json"
    p = subprocess.run([str(WMRTRACK), "sweep", "--scenario", "paper", "--runs", "4", "--duration", "0.5",
                        "--vary", "m=±20%,J=±20%,seed", "--controllers", "dcl,kin-pi", "--executor", "serial",
                        "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "true_xe_std" in p.stdout and "robot-steps/s" in p.stdout
    assert "sweep paper: 4 runs x 2 controllers" in p.stderr
    assert "chunk/s" not in p.stderr        # the progress bar is for a terminal (test_cli.py), not a pipe
    assert "paired: controller - kin-pi on the same runs" in p.stdout and "duty total variation per s [1/s]:" in p.stdout
    doc = json.loads(out.read_text())
    assert doc["runs"] == 4
    counts = [d["substeps"] for d in doc["draws"]]
    said = (f"the runs' {min(counts)} to {max(counts)}, {sum(counts) / 4:.1f} on average" if min(counts) < max(counts)
            else "every run's the same")
    assert f"RK4 substeps a period: 2 for the scenario's robot, {said}" in p.stdout
    tv = doc["statistics"]["dcl"]["duty_tv"]
    diffs = [a["duty_tv"] - b["duty_tv"] for a, b in zip(doc["metrics"]["dcl"], doc["metrics"]["kin-pi"])]
    assert tv["paired"]["baseline"] == "kin-pi" and tv["paired"]["median"] == pytest.approx(float(np.median(diffs)))
    assert "paired" not in doc["statistics"]["kin-pi"]["duty_tv"]
    other = subprocess.run([str(WMRTRACK), "sweep", "--scenario", "paper", "--runs", "2", "--controllers", "dcl",
                            "--baseline", "kin-pi"], capture_output=True, text=True, timeout=120)
    assert other.returncode == 2 and "--baseline kin-pi is not among the controllers run (dcl)" in other.stderr
    bad = subprocess.run([str(WMRTRACK), "sweep", "--scenario", "paper", "--runs", "2", "--vary", "mass=±1%"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "'mass=±1%' is not 'seed'" in bad.stderr
