"""The plant's integrator (analysis/convergence.py): the RK4 substeps each shipped
scenario needs for a whole run within 1e-6 m of a reference with ten times as many,
the plant replaying the scenario's own closed-loop commands; docs/measurements.md's
table is this study's output."""

from pathlib import Path

import pytest

from wmrtrack.analysis.convergence import TOLERANCE_M, format_sweeps, format_table, study, sweep_errors
from wmrtrack.scenario import list_scenarios, load_scenario

DOC = Path(__file__).resolve().parents[1] / "docs" / "measurements.md"


@pytest.fixture(scope="module")
def studies():
    return [study(sc) for sc in list_scenarios()]


@pytest.mark.slow
def test_the_table_of_the_docs_is_the_study(studies):
    assert format_table(studies) in DOC.read_text(), \
        "docs/measurements.md's substeps table is stale: paste `make convergence`'s first table"


@pytest.mark.slow
def test_every_scenario_integrates_within_the_tolerance(studies):
    for s in studies:
        assert s.errors[s.configured] <= TOLERANCE_M, f"{s.scenario}: {s.errors[s.configured]:.2e} m"
        fewest = s.fewest
        assert fewest is not None and fewest <= s.configured
        # the fewest is the fewest: one substep less is beyond the tolerance
        below = [n for n in s.errors if n < fewest]
        assert all(s.errors[n] > TOLERANCE_M for n in below), s


@pytest.mark.slow
def test_the_caster_stick_converges_at_fourth_order(studies):
    """The stick's pulse switches inside a period; the plant cuts the period there and
    holds the pulse over each piece, so its run converges as a smooth one does: the error
    falls more than 10-fold when the substeps double (5 -> 10; at first order, with the
    edges between two stages of a substep, it halved)."""
    for name in ("field-stick", "field"):
        s = next(s for s in studies if s.scenario == name)
        assert s.errors[10] / s.errors[5] < 0.1, (name, s.errors)


@pytest.mark.slow
def test_each_robots_own_substeps_bring_a_paper_sweep_within_the_tolerance():
    """The 300 robots a `paper` sweep draws (seed 0), each at its own substeps (the
    scenario's 2 times the power of two nearest its rate ratio: sim/plant.py's
    robot_substeps): every robot within 1e-6 m of its reference. All at the scenario's 2,
    11 % of them are beyond it (the worst 1.9e-3 m). docs/measurements.md's rows are these."""
    sc = load_scenario("paper")
    own, same = sweep_errors(sc), sweep_errors(sc, per_robot=False)
    assert own.beyond == 0.0 and own.worst <= TOLERANCE_M, own
    assert same.beyond > 0.05, same
    doc = DOC.read_text()
    for row in format_sweeps([own, same]).splitlines()[2:]:
        assert row in doc, f"docs/measurements.md's sweep table is stale: paste `make convergence`'s row {row}"
