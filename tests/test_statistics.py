"""The sweep's statistics (analysis/statistics.py): the bootstrap interval of a median,
checked for its coverage on samples of a known distribution, and paired differences."""

import numpy as np
import pytest

from wmrtrack.analysis.statistics import median_ci, paired_difference


def test_the_interval_is_reproducible_and_holds_the_median():
    x = np.random.default_rng(1).exponential(size=60)
    a, b = median_ci(x), median_ci(x)
    assert a == b
    assert a.low <= a.median <= a.high and a.n == 60
    assert a.median == float(np.median(x)) and a.p95 == float(np.percentile(x, 95))


def test_the_95_percent_interval_covers_the_true_median_about_95_percent_of_the_time():
    """The instrument checked: 300 seeded samples of 101 values from N(2, 1) (true median
    2): the percentile bootstrap's interval holds 2 in 90-99 % of them (binomial spread
    of 300 trials at 0.95: +-3.8 % at two sigma, and the bootstrap's own slack)."""
    rng = np.random.default_rng(20261216)
    hits = sum(1 for _ in range(300) if (e := median_ci(rng.normal(2.0, 1.0, 101), resamples=1000)).low <= 2.0 <= e.high)
    assert 0.90 <= hits / 300 <= 0.99, hits


def test_a_paired_difference_sees_through_the_noise_both_runs_share():
    """Two controllers on the same runs, B = A + 0.01 plus a little noise of its own: the
    paired interval is narrow around +0.01 and excludes 0, although the two medians'
    own intervals overlap widely."""
    rng = np.random.default_rng(3)
    shared = rng.normal(0.05, 0.02, 50)
    a = shared
    b = shared + 0.01 + rng.normal(0.0, 0.001, 50)
    d = paired_difference(b, a)
    assert d.low <= 0.01 <= d.high and d.excludes_zero() and d.high - d.low < 0.002
    ea, eb = median_ci(a), median_ci(b)
    assert ea.high > eb.low                                  # unpaired, they overlap
    same = paired_difference(a, a)
    assert (same.median, same.low, same.high) == (0.0, 0.0, 0.0) and not same.excludes_zero()


@pytest.mark.parametrize("bad, fragment", [([], "non-empty"), ([1.0, float("nan")], "not finite")])
def test_bad_values_are_refused(bad, fragment):
    with pytest.raises(ValueError, match=fragment):
        median_ci(bad)
    with pytest.raises(ValueError, match="differ in number"):
        paired_difference([1.0, 2.0], [1.0])
