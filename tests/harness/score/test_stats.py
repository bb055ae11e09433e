"""Confidence intervals against scipy's own t-interval, bounded intervals, and the paired verdicts."""
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import stats as sps

from harness.score.stats import EQUIVALENCE_DB, INCONCLUSIVE, TIED, UNBOUNDED, mean_ci, paired


def test_interval_matches_scipy():
    rng = np.random.default_rng(11)
    x = rng.normal(30, 2, size=25)
    est = mean_ci(list(x))
    lo, hi = sps.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=sps.sem(x))
    assert (est.lo, est.hi) == pytest.approx((lo, hi), rel=1e-12)
    assert est.n == 25


def test_unbounded_interval_is_bit_identical_to_the_t_interval():
    # committed baselines store psnr_ci95: PSNR (unbounded) must keep exactly the same numbers
    x = np.random.default_rng(12).normal(30, 2, size=25)
    h = float(sps.t.ppf(0.975, 24)) * (float(x.std(ddof=1)) / math.sqrt(25))
    m = float(x.mean())
    for est in (mean_ci(list(x)), mean_ci(list(x), bounds=UNBOUNDED)):
        assert (est.mean, est.lo, est.hi) == (m, m - h, m + h)


def test_undefined_values_are_skipped_and_empty_is_none():
    est = mean_ci([1.0, None, float("inf"), 3.0])
    assert est.mean == 2.0 and est.n == 2
    assert mean_ci([None]).mean is None
    single = mean_ci([5.0])
    assert single.mean == 5.0 and single.lo is None
    # the same with bounds: NaN, inf and None are undefined frames, not values outside the range
    est = mean_ci([0.2, None, float("nan"), float("inf"), 0.4], bounds=(0, 1))
    assert est.n == 2 and est.mean == pytest.approx(0.3, rel=1e-15)
    assert mean_ci([None, float("nan")], bounds=(0, 1)) == mean_ci([])
    single = mean_ci([1.0], bounds=(0, 1))
    assert single.mean == 1.0 and single.lo is None and single.hi is None and single.n == 1


def test_issue_tear_interval_no_longer_goes_below_zero():
    # tear coverage as in issue 10: most frames have none, a few have many (6.48 % [-0.93, 13.89])
    tears = [0.0] * 22 + [0.3, 0.6, 0.72]  # mean 6.48 %
    assert mean_ci(tears).lo < 0  # the plain t interval leaves the range: [-1.35, 14.31] %
    est = mean_ci(tears, bounds=(0, 1))
    assert est.mean == pytest.approx(np.mean(tears), rel=1e-15)  # the mean stays the plain mean
    assert 0 < est.lo < est.mean < est.hi < 1
    # the transform shortens the side towards the bound: asymmetric, longer upwards
    assert est.hi - est.mean > est.mean - est.lo


@pytest.mark.parametrize("seed", range(4))
def test_intervals_never_leave_their_bounds(seed):
    rng = np.random.default_rng(seed)
    cases = [(lambda n: rng.beta(50, 1, n), (0, 1)),       # SSIM-like, near 1
             (lambda n: 1 - rng.beta(50, 1, n), (-1, 1)),  # SSIM on its full range
             (lambda n: rng.beta(0.3, 10, n), (0, 1)),     # tear coverage, near 0
             (lambda n: rng.exponential(5, n), (0, math.inf)),     # times
             (lambda n: -rng.exponential(5, n), (-math.inf, 0))]   # an upper bound only
    left = 0
    for draw, (lo, hi) in cases:
        for n in (2, 3, 5, 12):
            for _ in range(50):
                x = draw(n)
                est, t = mean_ci(list(x), bounds=(lo, hi)), mean_ci(list(x))
                assert lo <= est.lo <= est.mean <= est.hi <= hi
                left += t.lo < lo or t.hi > hi
    assert left > 100  # the plain t interval would have left the range in these draws


def test_one_sided_bounds_mirror():
    x = np.random.default_rng(3).exponential(5, 8)
    up, down = mean_ci(list(x), bounds=(0, math.inf)), mean_ci(list(-x), bounds=(-math.inf, 0))
    # the two transforms are mirror images; only rounding differs
    assert_allclose((down.mean, down.lo, down.hi), (-up.mean, -up.hi, -up.lo), rtol=1e-14)


@pytest.mark.parametrize(("values", "bounds", "want"), [
    ([0.0] * 6, (0, 1), 0.0),             # no tears on any frame
    ([1.0] * 6, (0, 1), 1.0),             # identical images on every frame
    ([0.25] * 6, (0, 1), 0.25),           # all equal, inside the range
    ([7.5] * 6, (0, math.inf), 7.5),
])
def test_no_spread_gives_a_point_interval(values, bounds, want):
    est = mean_ci(values, bounds=bounds)
    assert (est.mean, est.lo, est.hi, est.n) == (want, want, want, 6)


def test_mean_rounded_onto_a_bound_still_gets_a_finite_interval():
    # the mean of (0, 5e-324) rounds to 0: the logit there is infinite, so the clipped t interval is used
    est = mean_ci([0.0, 5e-324], bounds=(0, 1))
    assert est.mean == 0.0 and est.lo == 0.0 and math.isfinite(est.hi) and 0 <= est.hi <= 1


def test_bad_bounds_and_values_outside_them_are_errors():
    with pytest.raises(ValueError, match="must lie in"):
        mean_ci([0.5, 1.0006], bounds=(0, 1))
    for bad in ((1, 0), (0, 0), (math.nan, 1)):
        with pytest.raises(ValueError, match="lo < hi"):
            mean_ci([0.5], bounds=bad)


@pytest.mark.parametrize(("draw", "mu", "bounds", "n"), [
    (lambda rng, n: rng.beta(50, 1, n), 50 / 51, (0, 1), 12),           # SSIM-like, skewed towards 1
    (lambda rng, n: rng.beta(0.5, 8, n), 0.5 / 8.5, (0, 1), 25),       # tear-like, skewed towards 0
    (lambda rng, n: rng.gamma(4, 5, n), 20.0, (0, math.inf), 5),       # times, few frames
], ids=["ssim-like", "tear-like", "times"])
def test_bounded_interval_covers_the_true_mean(draw, mu, bounds, n):
    rng = np.random.default_rng(0)
    trials = 4000
    bounded = plain = 0
    for _ in range(trials):
        x = list(draw(rng, n))
        e, t = mean_ci(x, bounds=bounds), mean_ci(x)
        bounded += e.lo <= mu <= e.hi
        plain += t.lo <= mu <= t.hi
    # Tolerance 0.03: 3 binomial standard errors of the estimated coverage (sqrt(.95 * .05 / 4000)
    # = 0.0034, so 0.01) plus 0.02 for the method's own small-sample under-coverage on skewed data
    # (0.932, 0.935 and 0.945 for these three cases over 20000 trials; the plain t interval gives
    # 0.907, 0.913 and 0.930, so it fails the first two).
    assert_allclose(bounded / trials, 0.95, atol=0.03)
    assert bounded >= plain  # on the same draws the transform never covers worse than the t interval


def test_paired_difference_calls_a_win_only_outside_the_noise():
    rng = np.random.default_rng(5)
    base = rng.normal(30, 3, size=40)  # large frame-to-frame spread, shared by both strategies
    better = base + 0.2 + rng.normal(0, 0.05, size=40)
    c = paired("x", list(better), "y", list(base))
    assert c.verdict == "x" and c.winner == "x" and c.outcome == "x better"
    assert paired("y", list(base), "x", list(better)).outcome == "x better"
    noisy = base + rng.normal(0, 1.0, size=40)
    c = paired("x", list(noisy), "y", list(base))
    assert c.verdict == "tie" and c.winner is None and c.outcome == INCONCLUSIVE
    with pytest.raises(ValueError, match="equal lengths"):
        paired("x", [1.0], "y", [1.0, 2.0])


def test_a_significant_but_tiny_difference_is_tied_in_practice():
    rng = np.random.default_rng(6)
    base = rng.normal(30, 3, size=40)
    tiny = base + 0.01 + rng.normal(0, 0.005, size=40)  # +0.01 dB, interval well clear of zero
    c = paired("x", list(tiny), "y", list(base))
    assert c.diff.lo > 0 and c.margin == EQUIVALENCE_DB
    assert c.verdict == "tie" and c.winner is None and c.outcome == TIED
    # without a margin the old rule holds: any significant difference wins
    assert paired("x", list(tiny), "y", list(base), margin=0.0).verdict == "x"
    # a wider margin turns the 0.2 dB win of the test above into a tie as well
    assert paired("x", list(base + 0.2), "y", list(base), margin=0.5).outcome == TIED


def test_significant_below_the_margin_but_not_within_it_is_inconclusive():
    # mean 0.08 dB with an interval clear of zero that reaches past +0.1 dB: neither a win nor a tie
    d = [0.0, 0.02, 0.05, 0.08, 0.11, 0.14, 0.16]
    c = paired("x", d, "y", [0.0] * len(d))
    assert c.diff.lo > 0 and c.diff.mean < EQUIVALENCE_DB < c.diff.hi
    assert c.outcome == INCONCLUSIVE and c.verdict == "tie"


def test_undefined_intervals_and_bad_margins():
    assert paired("x", [31.0], "y", [30.0]).outcome == INCONCLUSIVE  # one frame: no interval
    assert paired("x", [None], "y", [30.0]).verdict == "tie"
    assert paired("x", [30.0, 30.0], "y", [30.0, 30.0]).outcome == TIED  # identical on every frame
    for bad in (-0.1, math.inf, math.nan):
        with pytest.raises(ValueError, match="margin"):
            paired("x", [1.0, 2.0], "y", [1.0, 2.0], margin=bad)
