"""Statistics of a Monte Carlo sweep: medians with bootstrap confidence intervals, and
paired differences between controllers that met the same robots, ground and noise.

A sweep runs every controller on the same draws (common random numbers), so controller
A against B is judged on the per-run differences a_i - b_i: the noise both saw cancels
and the interval is far narrower than the two medians' intervals side by side. The
intervals are percentile bootstraps of the median (resampling runs with replacement),
seeded, so a report's numbers are reproducible.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

#: resamples of a bootstrap, and its generator's seed (fixed: the same sweep gives the same interval)
RESAMPLES = 4000
SEED = 20261216


@dataclass(frozen=True)
class Estimate:
    """The median of some values and a bootstrap interval of it."""

    median: float
    low: float
    high: float
    p95: float
    n: int

    def excludes_zero(self) -> bool:
        return self.low > 0.0 or self.high < 0.0

    def as_dict(self) -> dict[str, float | int]:
        return {"median": self.median, "ci_low": self.low, "ci_high": self.high, "p95": self.p95, "n": self.n}


def median_ci(values: Sequence[float], level: float = 0.95, resamples: int = RESAMPLES,
              seed: int = SEED) -> Estimate:
    """The median of ``values``, its percentile-bootstrap ``level`` interval and the 95th percentile."""
    x = np.asarray(values, float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"median_ci needs a non-empty list of values, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("median_ci: a value is not finite")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level = {level!r} violates 0 < level < 1")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(resamples, x.size))
    meds = np.median(x[idx], axis=1)
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(meds, [tail, 100.0 - tail])
    return Estimate(float(np.median(x)), float(low), float(high), float(np.percentile(x, 95)), int(x.size))


def paired_difference(a: Sequence[float], b: Sequence[float], level: float = 0.95) -> Estimate:
    """Median of the per-run differences a_i - b_i (runs of the same draws), with its interval."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        raise ValueError(f"paired runs differ in number: {a.shape} against {b.shape}")
    return median_ci(a - b, level)
