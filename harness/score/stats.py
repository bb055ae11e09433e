"""Aggregates over frames: means with 95% confidence intervals that respect the frames' serial dependence,
and paired differences with their verdicts.

Frames along a camera path are not independent samples: a frame looks much like its neighbours, so its
score does too (PSNR along a path has lag-1 autocorrelation near 1). A t interval over the frames then
claims far more certainty than the path holds. `serial_dependence` measures how much, and `mean_ci` builds
every interval from it; `Estimate.n_eff` says how many independent frames the path was worth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

UNBOUNDED = (-math.inf, math.inf)
"""`mean_ci`'s default ``bounds``: no range."""

EQUIVALENCE_DB = 0.1
"""Default practical-equivalence margin of `paired`, in dB of PSNR (issue 10's default).

A mean difference whose whole interval lies within +-0.1 dB (a significant +0.01 dB, say) is no
reason to prefer one strategy: it reads "tied in practice". Callers pass another margin as
``paired(..., margin=)`` (the CLI option for it: ``--equivalence-db``).
"""

MIN_EFFECTIVE_FRAMES = 8.0
"""Fewest effective independent frames (`Estimate.n_eff`) a verdict ranks on; below, it says why it cannot."""

PHI_CAP = 0.99
"""Largest persistence `serial_dependence` prewhitens with: nearer 1 the recolouring factor
``1 / (1 - rho)^2`` explodes, and the path holds about one effective frame either way."""

MAX_ORDER = 4
"""Highest autoregression order `serial_dependence` tries."""

MIN_BLOCK_FRAMES = 12
"""Fewest frames whose serial dependence is measured; shorter series are taken as independent, and
`Comparison` ranks nothing on them."""

ARCH_MIN_ROWS = 11
"""Fewest values `arch.bootstrap.optimal_block_length` estimates a block length from; fewer residuals use 1."""

TIED = "tied in practice"
"""`Comparison.outcome` when the whole interval lies within +-margin."""

INCONCLUSIVE = "inconclusive"
"""`Comparison.outcome` when the interval is neither a win nor within +-margin (or undefined)."""

TOO_CORRELATED = "inconclusive: the path's frames are too correlated; lengthen or add paths"
"""`Comparison.outcome` when the difference has fewer than `MIN_EFFECTIVE_FRAMES` effective frames."""

TOO_FEW = "inconclusive: too few frames to rank; lengthen the path"
"""`Comparison.outcome` when fewer than `MIN_BLOCK_FRAMES` frames were compared at all."""


@dataclass(frozen=True)
class Estimate:
    """A mean over frames with its confidence interval (see `mean_ci` for the method)."""

    mean: float | None
    """Mean over the frames where the value is defined; None if none is."""
    lo: float | None
    """Lower end of the interval (None with fewer than two defined frames)."""
    hi: float | None
    """Upper end of the interval."""
    n: int
    """Number of frames that entered the mean."""
    n_eff: float | None = None
    """Effective number of independent frames (`Dependence.n_eff`; ``n`` for independent samples), in [1, n];
    None with fewer than two frames."""


@dataclass(frozen=True)
class Dependence:
    """How strongly a series' neighbouring values move together, and what that leaves of its length."""

    persistence: float
    """Sum of the coefficients of the autoregression the series was prewhitened with (Kendall's bias
    correction applied, capped at +-`PHI_CAP`); 0 for series taken as independent."""
    order: int
    """Order of that autoregression (by BIC); 0 for series taken as independent."""
    block: float
    """Mean block length of the stationary bootstrap on the prewhitened residuals (Politis & White)."""
    variance_of_mean: float
    """The sample mean's variance: the residuals' stationary-bootstrap long-run variance, recoloured, over n."""
    n_eff: float
    """Effective number of independent values, ``s^2 / variance_of_mean`` (``s`` the sample standard
    deviation), in [1, n]."""


def _check_bounds(bounds) -> tuple[float, float]:
    lo, hi = (float(b) for b in bounds)
    if not lo < hi:  # also rejects NaN
        raise ValueError(f"bounds need lo < hi, got {bounds}")
    return lo, hi


def _circular_autocovariance(c: np.ndarray) -> np.ndarray:
    """``C(i) = sum_j c_j c_(j+i mod n) / n`` for i = 0 .. n-1, of a centred series."""
    return np.fft.irfft(np.abs(np.fft.rfft(c)) ** 2, c.size) / c.size


def _block_length(e: np.ndarray) -> float:
    """Politis & White's (2004, corrected by Patton et al. 2009) stationary-bootstrap block length, >= 1."""
    if e.size < ARCH_MIN_ROWS or not np.ptp(e) > 0:
        return 1.0
    from arch.bootstrap import optimal_block_length  # a slow import, wanted only here

    b = float(optimal_block_length(e)["stationary"].iloc[0])
    return max(b, 1.0) if math.isfinite(b) else 1.0


def _stationary_bootstrap_variance(e: np.ndarray, block: float) -> float:
    """The stationary bootstrap's long-run variance of ``e`` (centred), as its exact expectation over resamples.

    Politis & Romano (1994), Lemma 1: with mean block length ``b`` (``p = 1 / b``) the bootstrap mean's
    variance is ``(C(0) + 2 sum_i (1 - i/n) (1 - p)^i C(i)) / n`` with circular autocovariances ``C``, so
    no resampling is needed: the interval has no Monte Carlo noise and needs no seed. `arch`'s
    ``StationaryBootstrap(...).var`` gives the same up to its resampling error (the tests check it).
    """
    n = e.size
    c = _circular_autocovariance(e)
    i = np.arange(1, n, dtype=np.float64)
    return float(c[0] + 2.0 * np.sum((1.0 - i / n) * (1.0 - 1.0 / block) ** i * c[1:]))


def _adf_design(c: np.ndarray, order: int, start: int) -> tuple[np.ndarray, np.ndarray]:
    """Regressors ``c_(t-1), dc_(t-1), ..., dc_(t-order+1)`` and targets ``c_t`` for t = start .. n-1."""
    t = np.arange(start, c.size)
    dc = np.diff(c)
    return np.stack([c[t - 1]] + [dc[t - 1 - j] for j in range(1, order)], axis=1), c[t]


def _autoregression(c: np.ndarray) -> tuple[int, np.ndarray]:
    """The order (1 .. `MAX_ORDER`, by BIC on a common sample) and least-squares coefficients of
    ``c_t = rho c_(t-1) + sum_j beta_j dc_(t-j) + e_t``, the augmented Dickey-Fuller form of an AR(order)."""
    best = None
    for order in range(1, MAX_ORDER + 1):
        x, y = _adf_design(c, order, MAX_ORDER)
        coef = np.linalg.lstsq(x, y, rcond=None)[0]
        rss = float(np.sum((y - x @ coef) ** 2))
        bic = y.size * math.log(max(rss, np.finfo(float).tiny) / y.size) + order * math.log(y.size)
        if best is None or bic < best[0]:
            best = (bic, order, coef)
    return best[1], best[2]


def serial_dependence(values) -> Dependence:
    """The serial dependence of a series and the variance of its mean, from the series alone.

    Parameters
    ----------
    values : array_like of float, shape (n,)
        Finite values in their serial order (frames along a path), n >= 2.

    Returns
    -------
    Dependence
        The persistence, block length, variance of the mean and effective number of values.

    Notes
    -----
    Prewhitened stationary bootstrap (Andrews & Monahan 1992 prewhitening; Politis & Romano 1994
    bootstrap; Politis & White 2004 block length, via `arch.bootstrap.optimal_block_length`):

    1. fit an autoregression to the centred series, its order chosen by BIC, written so that one
       coefficient ``rho`` is the sum of the AR coefficients (the augmented Dickey-Fuller form), and
       correct ``rho``'s downward bias, ``rho + (1 + 3 rho) / n`` (Kendall 1954), capped at +-`PHI_CAP`;
    2. the residuals keep what the autoregression leaves; their long-run variance is the stationary
       bootstrap's (`_stationary_bootstrap_variance`) with the data-driven block length;
    3. recolour: the series' long-run variance is the residuals' over ``(1 - rho)^2``.

    A bootstrap alone, on strongly persistent series, sees too few blocks to find the correlation and
    covers far less than its nominal level; prewhitening leaves it only the short-range rest, and a
    second order follows scores that rise and fall along a path rather than drift.

    The variance of the mean lies between the independent frames' ``s^2 / n`` (``s`` the sample
    standard deviation) and ``s^2`` (one effective frame): paths' frames are not anticorrelated, and an
    estimate below it is the estimator's noise, so on independent values the interval is the Student t
    interval. With fewer than `MIN_BLOCK_FRAMES` values the dependence cannot be measured and the
    values are taken as independent (`Comparison` ranks nothing on so few). Deterministic: the same
    values give the same numbers on every run.
    """
    x = np.asarray(values, dtype=np.float64)
    n = x.size
    if x.ndim != 1 or n < 2 or not np.all(np.isfinite(x)):
        raise ValueError(f"serial_dependence needs a 1-d series of at least 2 finite values, got shape {x.shape}")
    c = x - x.mean()
    s2 = float(np.dot(c, c)) / (n - 1)
    if n < MIN_BLOCK_FRAMES or not s2 > 0:
        return Dependence(persistence=0.0, order=0, block=1.0, variance_of_mean=s2 / n, n_eff=float(n))
    order, coef = _autoregression(c)
    rho = min(max(float(coef[0]) + (1.0 + 3.0 * float(coef[0])) / n, -PHI_CAP), PHI_CAP)
    design, target = _adf_design(c, order, order)
    e = target - design @ np.concatenate([[rho], coef[1:]])
    e = e - e.mean()
    block = _block_length(e)
    long_run = min(max(_stationary_bootstrap_variance(e, block) / (1.0 - rho) ** 2, s2), n * s2)
    return Dependence(persistence=rho, order=order, block=block, variance_of_mean=long_run / n,
                      n_eff=s2 / long_run * n)


def mean_ci(values, *, confidence: float = 0.95, bounds=UNBOUNDED, serial: bool = True) -> Estimate:
    """Mean of the finite entries of ``values`` with a confidence interval inside ``bounds``.

    Parameters
    ----------
    values : iterable of float or None
        Per-frame values in path order; None and non-finite entries are skipped (undefined frames).
    confidence : float, keyword-only
        Coverage of the interval, in (0, 1).
    bounds : (float, float), keyword-only
        The metric's range ``(lo, hi)``; either end may be infinite. Default `UNBOUNDED`.
    serial : bool, keyword-only
        True (default): the values are a series whose neighbours are dependent (frames along a path);
        the interval's standard error and degrees of freedom come from `serial_dependence`. False: the
        values are independent samples (one per run of a suite); the plain Student t interval.

    Returns
    -------
    Estimate
        The plain arithmetic mean (never transformed), the interval and the effective number of
        frames; ``lo`` and ``hi`` are None with fewer than two defined values, and everything is None
        (n = 0) with none.

    Raises
    ------
    ValueError
        If ``confidence`` is outside (0, 1), ``bounds`` is not ``lo < hi``, or a value lies outside
        ``bounds`` (the caller's range is wrong).

    Notes
    -----
    Unbounded, the interval is ``m +- t(n_eff - 1) * se`` (at least one degree of freedom), where
    ``se`` is the mean's standard error (`serial_dependence`'s, or ``s / sqrt(n)``). With a bound, the
    same interval is built on a scale where the bound is at infinity and mapped back (delta method),
    so it can never leave the range:

    - both ends finite: logit of ``u = (m - lo) / (hi - lo)``, half-width
      ``t * se / ((hi - lo) * u * (1 - u))``;
    - only ``lo`` finite: log of ``m - lo``, half-width ``t * se / (m - lo)``;
    - only ``hi`` finite: log of ``hi - m``, mirrored.

    Near the middle of the range this is the unbounded interval; near a bound it is asymmetric, short
    on the side of the bound, as the sampling distribution of a mean of bounded values is. If the mean
    lies on a bound, every value does (up to rounding) and the spread is zero or a few ulps: the
    unbounded interval, clipped to ``bounds``, is then used. Endpoints are clipped to ``bounds``
    against rounding in the inverse transform.
    """
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    lo, hi = _check_bounds(bounds)
    x = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if x.size == 0:
        return Estimate(None, None, None, 0)
    if x.min() < lo or x.max() > hi:
        raise ValueError(f"values must lie in {bounds}, got [{x.min()}, {x.max()}]")
    m = float(x.mean())
    if x.size < 2:
        return Estimate(m, None, None, 1)
    if serial:
        dep = serial_dependence(x)
        se, n_eff = math.sqrt(dep.variance_of_mean), dep.n_eff
    else:
        se, n_eff = float(x.std(ddof=1)) / math.sqrt(x.size), float(x.size)
    h = _t_quantile(max(n_eff - 1.0, 1.0), 0.5 + confidence / 2) * se
    a, b = _transformed(m, h, lo, hi)
    return Estimate(m, min(max(a, lo), hi), min(max(b, lo), hi), int(x.size), n_eff)


def _t_quantile(df: float, p: float) -> float:
    """Student's t quantile: scipy.stats.t.ppf's own function, without importing scipy.stats (a slow import in every
    process); scipy.special itself imported here, not by the command line's parser."""
    from scipy import special

    return float(special.stdtrit(df, p))


def _transformed(m: float, h: float, lo: float, hi: float) -> tuple[float, float]:
    """The interval ``m +- h`` built on the scale where ``lo`` and ``hi`` lie at infinity (see `mean_ci`)."""
    if (lo, hi) == UNBOUNDED or not lo < m < hi:
        return m - h, m + h
    if math.isfinite(lo) and math.isfinite(hi):
        from scipy import special

        u = (m - lo) / (hi - lo)
        w = h / ((hi - lo) * u * (1.0 - u))
        a, b = (lo + (hi - lo) * float(special.expit(special.logit(u) + s * w)) for s in (-1.0, 1.0))
        return a, b
    if math.isfinite(lo):
        return lo + (m - lo) * math.exp(-h / (m - lo)), lo + (m - lo) * math.exp(h / (m - lo))
    return hi - (hi - m) * math.exp(h / (hi - m)), hi - (hi - m) * math.exp(-h / (hi - m))


def decide(a: str, b: str, diff: Estimate, *, margin: float, short: str | None) -> tuple[str | None, str]:
    """The winner (or None) and the outcome in words of a difference a - b, by `Comparison`'s rule.

    ``short`` is why the evidence cannot rank at all (`Comparison.evidence_short`), or None: then the
    winner is the side the interval excludes zero for, where the mean also exceeds ``margin``; else
    `TIED` when the whole interval lies within +-margin; else `INCONCLUSIVE`.
    """
    if short is not None:
        return None, short
    if diff.lo is None or diff.hi is None:
        return None, INCONCLUSIVE
    if diff.lo > 0 and diff.mean > margin:
        return a, f"{a} better"
    if diff.hi < 0 and diff.mean < -margin:
        return b, f"{b} better"
    if -margin <= diff.lo and diff.hi <= margin:
        return None, TIED
    return None, INCONCLUSIVE


@dataclass(frozen=True)
class Comparison:
    """Frame-by-frame difference a - b of one metric between two strategies."""

    a: str
    """First strategy."""
    b: str
    """Second strategy."""
    diff: Estimate
    """Mean paired difference (a - b) with its 95% interval."""
    margin: float = EQUIVALENCE_DB
    """Practical-equivalence margin, in the metric's unit (dB for PSNR); >= 0."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"margin must be finite and >= 0, got {self.margin}")

    @property
    def winner(self) -> str | None:
        """The better strategy: the interval excludes zero and the mean difference exceeds the margin (`decide`)."""
        return decide(self.a, self.b, self.diff, margin=self.margin, short=self.evidence_short)[0]

    @property
    def outcome(self) -> str:
        """What the interval says, in words (`decide`).

        ``'<winner> better'`` (see `winner`); else `TIED` when the whole interval lies within
        +-margin, so a significant but tiny difference is a tie; else, or without an interval,
        `INCONCLUSIVE`. With fewer than `MIN_EFFECTIVE_FRAMES` effective frames it ranks nothing and says
        why (`evidence_short`).
        """
        return decide(self.a, self.b, self.diff, margin=self.margin, short=self.evidence_short)[1]

    @property
    def evidence_short(self) -> str | None:
        """`TOO_FEW` when fewer than `MIN_BLOCK_FRAMES` frames were compared (too few to measure their
        dependence), `TOO_CORRELATED` when they hold fewer than `MIN_EFFECTIVE_FRAMES` effective frames;
        None when there is an interval with enough of both."""
        d = self.diff
        if d.lo is None or d.n < MIN_BLOCK_FRAMES:
            return TOO_FEW if d.n >= 1 else None
        if d.n_eff is not None and d.n_eff < MIN_EFFECTIVE_FRAMES:
            return TOO_CORRELATED
        return None

    @property
    def verdict(self) -> str:
        """`winner`, or 'tie' when there is none (`TIED` and `INCONCLUSIVE` alike; see `outcome`)."""
        w = self.winner
        return "tie" if w is None else w


def paired(a_name: str, a, b_name: str, b, *, margin: float = EQUIVALENCE_DB) -> Comparison:
    """Paired comparison over frames where both values are defined.

    Parameters
    ----------
    a_name, b_name : str
        The two strategies.
    a, b : sequence of float or None
        Per-frame values of one metric, frame for frame; a frame counts only where both are finite.
    margin : float, keyword-only
        Practical-equivalence margin in the metric's unit (`EQUIVALENCE_DB` for PSNR); see
        `Comparison.outcome`. 0 gives a win to any significant difference.

    Returns
    -------
    Comparison
        The mean difference a - b with its (unbounded) interval over the frames in path order
        (`mean_ci`, so the frames' serial dependence widens it).
    """
    if len(a) != len(b):
        raise ValueError(f"paired values need equal lengths, got {len(a)} and {len(b)}")
    d = [x - y for x, y in zip(a, b) if x is not None and y is not None
         and math.isfinite(x) and math.isfinite(y)]
    return Comparison(a_name, b_name, mean_ci(d), margin)
