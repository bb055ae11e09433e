"""Aggregates over frames: means with 95% confidence intervals, and paired differences."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special

UNBOUNDED = (-math.inf, math.inf)
"""`mean_ci`'s default ``bounds``: no range, the plain Student t interval."""

EQUIVALENCE_DB = 0.1
"""Default practical-equivalence margin of `paired`, in dB of PSNR (issue 10's default).

A mean difference whose whole interval lies within +-0.1 dB (a significant +0.01 dB, say) is no
reason to prefer one strategy: it reads "tied in practice". Callers pass another margin as
``paired(..., margin=)`` (the CLI option for it: ``--equivalence-db``).
"""

TIED = "tied in practice"
"""`Comparison.outcome` when the whole interval lies within +-margin."""

INCONCLUSIVE = "inconclusive"
"""`Comparison.outcome` when the interval is neither a win nor within +-margin (or undefined)."""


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


def _check_bounds(bounds) -> tuple[float, float]:
    lo, hi = (float(b) for b in bounds)
    if not lo < hi:  # also rejects NaN
        raise ValueError(f"bounds need lo < hi, got {bounds}")
    return lo, hi


def mean_ci(values, *, confidence: float = 0.95, bounds=UNBOUNDED) -> Estimate:
    """Mean of the finite entries of ``values`` with a confidence interval inside ``bounds``.

    Parameters
    ----------
    values : iterable of float or None
        Per-frame values; None and non-finite entries are skipped (they are undefined frames).
    confidence : float, keyword-only
        Coverage of the interval, in (0, 1).
    bounds : (float, float), keyword-only
        The metric's range ``(lo, hi)``; either end may be infinite. Default `UNBOUNDED`.

    Returns
    -------
    Estimate
        The plain arithmetic mean (never transformed) and the interval; ``lo`` and ``hi`` are None
        with fewer than two defined values, and everything is None (n = 0) with none.

    Raises
    ------
    ValueError
        If ``confidence`` is outside (0, 1), ``bounds`` is not ``lo < hi``, or a value lies outside
        ``bounds`` (the caller's range is wrong).

    Notes
    -----
    Unbounded, the interval is the plain Student's t, ``m +- t(n-1) * s / sqrt(n)``. With a bound,
    the same t interval is built on a scale where the bound is at infinity and mapped back (delta
    method), so it can never leave the range:

    - both ends finite: logit of ``u = (m - lo) / (hi - lo)``, half-width
      ``t * s / sqrt(n) / ((hi - lo) * u * (1 - u))``;
    - only ``lo`` finite: log of ``m - lo``, half-width ``t * s / sqrt(n) / (m - lo)``;
    - only ``hi`` finite: log of ``hi - m``, mirrored.

    Near the middle of the range this is the t interval; near a bound it is asymmetric, short on
    the side of the bound, as the sampling distribution of a mean of bounded values is. It is
    deterministic (no resampling). If the mean lies on a bound, every value does (up to rounding)
    and the spread is zero or a few ulps: the t interval, clipped to ``bounds``, is then used.
    Endpoints are clipped to ``bounds`` against rounding in the inverse transform.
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
    sem = float(x.std(ddof=1)) / math.sqrt(x.size)
    # Student's t quantile: scipy.stats.t.ppf's own function, without importing scipy.stats (a slow import in
    # every process).
    h = float(special.stdtrit(x.size - 1, 0.5 + confidence / 2)) * sem
    a, b = _transformed(m, h, lo, hi)
    return Estimate(m, min(max(a, lo), hi), min(max(b, lo), hi), int(x.size))


def _transformed(m: float, h: float, lo: float, hi: float) -> tuple[float, float]:
    """The t interval ``m +- h`` built on the scale where ``lo`` and ``hi`` lie at infinity (see `mean_ci`)."""
    if (lo, hi) == UNBOUNDED or not lo < m < hi:
        return m - h, m + h
    if math.isfinite(lo) and math.isfinite(hi):
        u = (m - lo) / (hi - lo)
        w = h / ((hi - lo) * u * (1.0 - u))
        a, b = (lo + (hi - lo) * float(special.expit(special.logit(u) + s * w)) for s in (-1.0, 1.0))
        return a, b
    if math.isfinite(lo):
        return lo + (m - lo) * math.exp(-h / (m - lo)), lo + (m - lo) * math.exp(h / (m - lo))
    return hi - (hi - m) * math.exp(h / (hi - m)), hi - (hi - m) * math.exp(-h / (hi - m))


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
        """The better strategy: the interval excludes zero and the mean difference exceeds the margin."""
        d = self.diff
        if d.lo is None or d.hi is None:
            return None
        if d.lo > 0 and d.mean > self.margin:
            return self.a
        if d.hi < 0 and d.mean < -self.margin:
            return self.b
        return None

    @property
    def outcome(self) -> str:
        """What the interval says, in words.

        ``'<winner> better'`` (see `winner`); else `TIED` when the whole interval lies within
        +-margin, so a significant but tiny difference is a tie; else, or without an interval,
        `INCONCLUSIVE`.
        """
        w, d = self.winner, self.diff
        if w is not None:
            return f"{w} better"
        if d.lo is not None and -self.margin <= d.lo and d.hi <= self.margin:
            return TIED
        return INCONCLUSIVE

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
        The mean difference a - b with its (unbounded) t interval.
    """
    if len(a) != len(b):
        raise ValueError(f"paired values need equal lengths, got {len(a)} and {len(b)}")
    d = [x - y for x, y in zip(a, b) if x is not None and y is not None
         and math.isfinite(x) and math.isfinite(y)]
    return Comparison(a_name, b_name, mean_ci(d), margin)
