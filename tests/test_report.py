"""`wmrtrack report` on a short duration: the Markdown, its figures, its runs."""

import re
import subprocess
from pathlib import Path

from conftest import WMRTRACK
from wmrtrack.config import CONTROLLERS
from wmrtrack.report import MONTE_CARLO, SCENARIOS, SENSITIVITY

FIGURES = ("fig06_td.png", "fig07_eso.png", "fig08_velocity.png", "fig09_torques.png", "fig10_trajectories.png",
           "fig11_xe.png", "fig12_ye.png", "fig13_thetae.png", "fig14_trajectory.png", "fig15_monte_carlo.png")


def test_report_on_a_short_duration(tmp_path):
    out = tmp_path / "report"
    p = subprocess.run([str(WMRTRACK), "report", "--out", str(out), "--duration", "2"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    md = (out / "report.md").read_text()
    # every figure is referenced once and is a real PNG
    linked = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert sorted(linked) == sorted(FIGURES)
    for name in FIGURES:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert (out / name).stat().st_size > 10_000, name
    # Table 2 analogue: a row per scenario and controller, next to the paper's values
    for scn in SCENARIOS:
        for c in CONTROLLERS:
            assert re.search(rf"^\| {scn} \| {c} \| [0-9.e-]+ \|", md, re.M), (scn, c)
    assert "| paper's Table 2 | this paper (dcl) | 0.25 | 0.06 | 0.35 |" in md
    assert "| paper's Table 2 | compared method | 0.37 | 0.07 | 1.14 |" in md
    assert "## Remark 3" in md and "Measured:" in md
    # the estimator section: field-raw -> field for every controller
    assert "## The pose estimate: `field-raw` against `field`" in md
    for c in CONTROLLERS:
        assert re.search(rf"^\| {c} \| [0-9.]+ → [0-9.]+ \| [0-9.]+ → [0-9.]+ \| [0-9.]+ → [0-9.]+ \|$", md, re.M), c
    assert "runs shortened to 2 s" in md
    # the Monte Carlo section: a row per scenario and controller, from the sweeps it wrote
    import json
    scenarios, controllers, runs_each, _ = MONTE_CARLO
    for scn in scenarios:
        doc = json.loads((out / "monte_carlo" / f"{scn}.json").read_text())
        assert doc["runs"] == runs_each and sorted(doc["metrics"]) == sorted(controllers)
        for c in controllers:
            med = doc["statistics"][c]["true_pos_std_late"]["median"]
            assert re.search(rf"^\| {scn} × {runs_each} \| {c} \| {1e3 * med:.1f} \[", md, re.M), (scn, c)
        assert f"- `{scn}`: dcl-bl is " in md
    # the runs behind the numbers are there and readable
    runs = sorted((out / "runs").glob("*.npz"))
    assert len(runs) == len(SCENARIOS) * len(CONTROLLERS) + len(SENSITIVITY[1]) + 2 * 2   # ...; field-uwb100; motors
    m = subprocess.run([str(WMRTRACK), "metrics", str(out / "runs" / "field-dcl.npz")],
                       capture_output=True, text=True, timeout=120)
    assert m.returncode == 0 and "xe std [m]" in m.stdout, m.stderr
    check_table2_against_runs(md, out)


def check_table2_against_runs(md: str, out: Path):
    """Every Table 2 row holds the metrics of the run file it names: σx, σy, σθ (whole
    run and late), against the true pose, recomputed here from runs/SCENARIO-CONTROLLER.npz.
    (Swapped columns, or a statistic other than the standard deviation, fail this.)"""
    from wmrtrack.analysis.metrics import run_metrics
    from wmrtrack.analysis.runio import read_run
    late = float(re.search(r"after the transient \(t > ([0-9.]+) s\)", md).group(1))
    rows = re.findall(r"^\| ([a-z0-9-]+) \| ([a-z-]+) \| ([^|]+) \| ([^|]+) \| ([^|]+) \| ([^|]+) \| ([^|]+) \| ([^|]+) \|",
                      md, re.M)
    checked = 0
    for scn, ctrl, *cells in rows:
        path = out / "runs" / f"{scn}-{ctrl}.npz"
        if not path.exists():
            continue
        m = run_metrics(read_run(path), transient=late)
        keys = ("true_xe_std", "true_ye_std", "true_thetae_std", "true_xe_std_late", "true_ye_std_late",
                "true_thetae_std_late")
        for key, cell in zip(keys, cells):
            cell = cell.strip()
            if m[key] is None:
                assert cell in ("–", "-", ""), (scn, ctrl, key, cell)
                continue
            assert cell == f"{m[key]:.4g}", (scn, ctrl, key, cell, m[key])   # the table's 4 digits
        checked += 1
    assert checked >= 2 * len(CONTROLLERS)
