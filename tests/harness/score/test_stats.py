"""Confidence intervals against scipy's own t-interval, their coverage on serially dependent series,
bounded intervals, and the paired verdicts."""
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import special

from harness.score.stats import (EQUIVALENCE_DB, INCONCLUSIVE, MIN_EFFECTIVE_FRAMES, TIED, TOO_CORRELATED, TOO_FEW,
                                 UNBOUNDED, mean_ci, paired, serial_dependence)


def test_interval_matches_scipy():
    from scipy import stats as sps  # here, not at the top: scipy.stats takes a second to import at collection

    rng = np.random.default_rng(11)
    x = rng.normal(30, 2, size=25)
    est = mean_ci(list(x))
    lo, hi = sps.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=sps.sem(x))
    assert (est.lo, est.hi) == pytest.approx((lo, hi), rel=1e-12)
    assert est.n == 25


def test_unbounded_independent_interval_is_bit_identical_to_the_t_interval():
    from scipy import stats as sps

    x = np.random.default_rng(12).normal(30, 2, size=25)
    h = float(sps.t.ppf(0.975, 24)) * (float(x.std(ddof=1)) / math.sqrt(25))
    m = float(x.mean())
    for est in (mean_ci(list(x), serial=False), mean_ci(list(x), bounds=UNBOUNDED, serial=False)):
        assert (est.mean, est.lo, est.hi, est.n_eff) == (m, m - h, m + h, 25)
    # too few frames to measure their dependence: taken as independent
    short = x[:11]
    assert mean_ci(list(short)) == mean_ci(list(short), serial=False)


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
    tears = [0.0] * 22 + [0.3, 0.6, 0.72]  # mean 6.48 %, as independent frames
    assert mean_ci(tears, serial=False).lo < 0  # the plain t interval leaves the range: [-1.35, 14.31] %
    est = mean_ci(tears, bounds=(0, 1), serial=False)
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
    # independent draws: this checks the transform alone (serial dependence is the next tests')
    rng = np.random.default_rng(0)
    trials = 4000
    bounded = plain = 0
    for _ in range(trials):
        x = list(draw(rng, n))
        e, t = mean_ci(x, bounds=bounds, serial=False), mean_ci(x, serial=False)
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
    d = np.random.default_rng(9).normal(0.08, 0.12, size=40)
    c = paired("x", list(d), "y", [0.0] * len(d))
    assert c.diff.lo > 0 and c.diff.mean < EQUIVALENCE_DB < c.diff.hi
    assert c.outcome == INCONCLUSIVE and c.verdict == "tie"


def test_undefined_intervals_and_bad_margins():
    assert paired("x", [31.0], "y", [30.0]).outcome == TOO_FEW  # one frame: no interval
    assert paired("x", [None], "y", [30.0]).outcome == INCONCLUSIVE  # no frame at all
    assert paired("x", [None], "y", [30.0]).verdict == "tie"
    assert paired("x", [30.0] * 12, "y", [30.0] * 12).outcome == TIED  # identical on every frame
    for bad in (-0.1, math.inf, math.nan):
        with pytest.raises(ValueError, match="margin"):
            paired("x", [1.0, 2.0], "y", [1.0, 2.0], margin=bad)


def _ar1(rng, phi: float, n: int, trials: int) -> np.ndarray:
    """``trials`` stationary AR(1) series of length ``n`` with unit innovations, mean 0 (one per row)."""
    e = rng.standard_normal((trials, n))
    y = np.empty_like(e)
    y[:, 0] = e[:, 0] / math.sqrt(1 - phi**2)
    for t in range(1, n):
        y[:, t] = phi * y[:, t - 1] + e[:, t]
    return y


@pytest.mark.parametrize("phi", [0.5, 0.9, 0.97])
def test_interval_covers_the_mean_of_autocorrelated_series(phi):
    rng = np.random.default_rng(int(phi * 100))
    trials = 2000
    series = _ar1(rng, phi, 250, trials)
    covered = sum(e.lo <= 0 <= e.hi for e in map(mean_ci, series))
    t_covered = sum(e.lo <= 0 <= e.hi for e in (mean_ci(y, serial=False) for y in series))
    # Band [0.92, 0.975]: 3 binomial standard errors of the estimate (sqrt(.95 * .05 / 2000) = 0.005, so 0.015)
    # below 0.95 plus 0.015 for the method's own under-coverage at strong persistence, where one path holds a
    # handful of effective frames; above, the 0.015 of sampling error and 0.01 of conservatism (the prewhitening's
    # bias correction errs wide). The t interval over the same frames covers far less (0.28 at phi 0.97).
    assert 0.92 <= covered / trials <= 0.975
    assert t_covered / trials < 0.85


def test_bounded_interval_covers_the_mean_of_an_autocorrelated_ssim_like_series():
    rng = np.random.default_rng(13)
    trials, phi = 1000, 0.9
    z = _ar1(rng, phi, 250, trials) * math.sqrt(1 - phi**2)  # unit variance
    x = special.expit(3.0 + 0.8 * z)  # near 1 and skewed towards it, like SSIM
    nodes, weights = np.polynomial.hermite_e.hermegauss(80)
    mu = float(np.sum(weights * special.expit(3.0 + 0.8 * nodes)) / np.sum(weights))  # E[expit(3 + 0.8 Z)]
    est = [mean_ci(row, bounds=(0, 1)) for row in x]
    assert all(0 <= e.lo <= e.mean <= e.hi <= 1 for e in est)
    # the same band as the unbounded series' test, with 1000 trials' sampling error (0.007, so 0.02 at 3 of them)
    assert 0.915 <= np.mean([e.lo <= mu <= e.hi for e in est]) <= 0.98


def test_interval_on_independent_frames_is_the_t_interval_within_ten_percent():
    rng = np.random.default_rng(21)
    ratios = []
    for y in rng.standard_normal((2000, 250)):
        e, t = mean_ci(y), mean_ci(y, serial=False)
        assert e.hi - e.lo >= (t.hi - t.lo) * (1 - 1e-12)  # never narrower than independence allows (but rounding)
        ratios.append((e.hi - e.lo) / (t.hi - t.lo))
    ratios = np.array(ratios)
    assert ratios.mean() < 1.1
    # the dependence estimate is noisy: a few series look correlated by chance; most give the t interval itself
    assert np.mean(ratios <= 1.1) > 0.85 and np.median(ratios) == pytest.approx(1.0, abs=1e-12)


def test_bootstrap_variance_is_arch_stationary_bootstrap_expectation():
    from arch.bootstrap import StationaryBootstrap

    from harness.score.stats import _stationary_bootstrap_variance

    y = _ar1(np.random.default_rng(4), 0.6, 250, 1)[0]
    e = y - y.mean()
    exact = _stationary_bootstrap_variance(e, 7.0) / e.size
    mc = float(np.squeeze(StationaryBootstrap(7.0, e, seed=5).var(np.mean, reps=20000)))
    # 20000 resamples: the Monte Carlo variance's relative standard error is about sqrt(2 / 20000) = 1%; 4%
    # allows 4 of them
    assert mc == pytest.approx(exact, rel=0.04)


def test_effective_frames_fall_with_persistence():
    rng = np.random.default_rng(8)
    n_eff = [serial_dependence(_ar1(rng, phi, 250, 1)[0]).n_eff for phi in (0.0, 0.5, 0.9, 0.99)]
    assert n_eff[0] > 150 and n_eff[0] >= n_eff[1] > n_eff[2] > n_eff[3] >= 1
    # AR(1)'s own effective size n (1 - phi) / (1 + phi) is 83 at 0.5 and 13 at 0.9; within a factor 2
    assert 41 < n_eff[1] < 166 and 6.5 < n_eff[2] < 26
    # a score that rises and falls once along the path: a look or two at it, and no fewer than one
    wave = np.sin(np.linspace(0, 3 * np.pi, 250)) + 0.05 * rng.standard_normal(250)
    assert 1 <= mean_ci(list(wave)).n_eff < MIN_EFFECTIVE_FRAMES
    with pytest.raises(ValueError, match="finite"):
        serial_dependence([1.0, math.nan, 2.0])


def test_verdicts_on_series_built_to_be_better_tied_and_inconclusive():
    rng = np.random.default_rng(10)
    n = 250
    base = 25 + 3 * _ar1(rng, 0.95, n, 1)[0]  # a strategy's PSNR along a smooth path
    jitter = lambda phi, scale: scale * _ar1(rng, phi, n, 1)[0]
    better = paired("x", list(base + 0.5 + jitter(0.5, 0.2)), "y", list(base))
    assert better.outcome == "x better" and better.diff.n_eff >= MIN_EFFECTIVE_FRAMES
    tied = paired("x", list(base + 0.01 + jitter(0.5, 0.05)), "y", list(base))
    assert tied.outcome == TIED
    # a difference that rises and falls along the path: its mean looks clear of zero to a t interval, but the
    # path holds a handful of independent looks at it
    drift = 0.3 + 0.25 * np.sin(np.linspace(0, 3 * np.pi, n)) + jitter(0.5, 0.02)
    correlated = paired("x", list(base + drift), "y", list(base))
    assert correlated.diff.n_eff < MIN_EFFECTIVE_FRAMES and correlated.outcome == TOO_CORRELATED
    assert correlated.winner is None and correlated.verdict == "tie"
    t = mean_ci(list(drift), serial=False)
    assert t.lo > 0  # the t interval would have called it
    assert paired("x", list(base[:11] + 5), "y", list(base[:11])).outcome == TOO_FEW
