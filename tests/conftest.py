"""Shared test set-up.

Hypothesis: the ``ci`` profile (selected when CI=true) is derandomized, so a CI run is
reproducible; locally the example database replays earlier failures. Both run at
least 300 examples per property unless a test asks for more.

``require_tool``: a test that needs an external tool skips locally when it is
missing, but fails under CI=true, where every tool must be installed.
"""

from __future__ import annotations

import os
import shutil

import pytest
from hypothesis import HealthCheck, settings

IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")

settings.register_profile("ci", max_examples=300, derandomize=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", max_examples=300, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci" if IN_CI else os.environ.get("HYPOTHESIS_PROFILE", "dev"))


def require_tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        msg = f"{name} is not installed"
        if IN_CI:
            pytest.fail(msg + " (CI=true: a missing tool is a failure, not a skip)")
        pytest.skip(msg)
    return path


@pytest.fixture(scope="session")
def paper():
    from wmrtrack.scenario import load_scenario
    return load_scenario("paper")


@pytest.fixture(scope="session")
def paper_runs(paper):
    """The full paper scenario in both modes, run once per session."""
    from wmrtrack.sim.closed_loop import run
    return {m: run(paper, m) for m in ("f64", "f32")}
