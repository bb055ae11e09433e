"""Aggregates over frames: means with 95% confidence intervals, and paired differences."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats


@dataclass(frozen=True)
class Estimate:
    """A mean over frames with its 95% confidence interval (Student t)."""

    mean: float | None
    """Mean over the frames where the value is defined; None if none is."""
    lo: float | None
    """Lower end of the 95% interval (None with fewer than two defined frames)."""
    hi: float | None
    """Upper end of the 95% interval."""
    n: int
    """Number of frames that entered the mean."""


def mean_ci(values, *, confidence: float = 0.95) -> Estimate:
    """Mean and t-interval of the finite entries of ``values`` (None and non-finite are skipped)."""
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    x = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if x.size == 0:
        return Estimate(None, None, None, 0)
    m = float(x.mean())
    if x.size < 2:
        return Estimate(m, None, None, 1)
    sem = float(x.std(ddof=1)) / math.sqrt(x.size)
    h = float(stats.t.ppf(0.5 + confidence / 2, x.size - 1)) * sem
    return Estimate(m, m - h, m + h, int(x.size))


@dataclass(frozen=True)
class Comparison:
    """Frame-by-frame difference a - b of one metric between two strategies."""

    a: str
    """First strategy."""
    b: str
    """Second strategy."""
    diff: Estimate
    """Mean paired difference (a - b) with its 95% interval."""

    @property
    def verdict(self) -> str:
        """'a', 'b' or 'tie': a side wins only when the interval excludes zero."""
        d = self.diff
        if d.lo is None or d.hi is None:
            return "tie"
        if d.lo > 0:
            return self.a
        if d.hi < 0:
            return self.b
        return "tie"


def paired(a_name: str, a, b_name: str, b) -> Comparison:
    """Paired comparison over frames where both values are defined."""
    if len(a) != len(b):
        raise ValueError(f"paired values need equal lengths, got {len(a)} and {len(b)}")
    d = [x - y for x, y in zip(a, b) if x is not None and y is not None
         and math.isfinite(x) and math.isfinite(y)]
    return Comparison(a_name, b_name, mean_ci(d))
