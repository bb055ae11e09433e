"""Confidence intervals against scipy's own t-interval, and the paired verdicts."""
import numpy as np
import pytest
from scipy import stats as sps

from harness.stats import mean_ci, paired


def test_interval_matches_scipy():
    rng = np.random.default_rng(11)
    x = rng.normal(30, 2, size=25)
    est = mean_ci(list(x))
    lo, hi = sps.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=sps.sem(x))
    assert (est.lo, est.hi) == pytest.approx((lo, hi), rel=1e-12)
    assert est.n == 25


def test_undefined_values_are_skipped_and_empty_is_none():
    est = mean_ci([1.0, None, float("inf"), 3.0])
    assert est.mean == 2.0 and est.n == 2
    assert mean_ci([None]).mean is None
    single = mean_ci([5.0])
    assert single.mean == 5.0 and single.lo is None


def test_paired_difference_calls_a_win_only_outside_the_noise():
    rng = np.random.default_rng(5)
    base = rng.normal(30, 3, size=40)  # large frame-to-frame spread, shared by both strategies
    better = base + 0.2 + rng.normal(0, 0.05, size=40)
    assert paired("x", list(better), "y", list(base)).verdict == "x"
    noisy = base + rng.normal(0, 1.0, size=40)
    assert paired("x", list(noisy), "y", list(base)).verdict == "tie"
    with pytest.raises(ValueError, match="equal lengths"):
        paired("x", [1.0], "y", [1.0, 2.0])
