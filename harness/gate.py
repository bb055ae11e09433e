"""The regression gate: a run's metrics against a committed baseline."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    """How far each metric may worsen before the gate fails (improvements always pass)."""

    psnr_db: float = 0.5
    """PSNR may fall by this many dB."""
    ssim: float = 0.005
    """SSIM may fall by this much."""
    flip: float = 0.005
    """FLIP may rise by this much."""
    tear_coverage: float = 0.002
    """Tear coverage may rise by this fraction of the geometry pixels."""


@dataclass(frozen=True)
class Finding:
    """One comparison of the gate."""

    strategy: str
    """Strategy name ('' for settings)."""
    metric: str
    """Metric name, or the setting that differs."""
    baseline: object
    """Baseline value."""
    current: object
    """This run's value."""
    passed: bool
    """Whether it is within tolerance."""
    note: str = ""
    """Why it failed."""


_CHECKED = (("psnr", -1, "psnr_db"), ("ssim", -1, "ssim"), ("flip", +1, "flip"), ("tear_coverage", +1, "tear_coverage"))
_SETTINGS = ("variant", "gl_renderer", "resolution", "spp", "face_resolution", "frames", "triangulation")


def compare(baseline: dict, current: dict, tolerances: Tolerances = Tolerances()) -> list[Finding]:
    """Every check of ``current`` (a metrics document) against ``baseline``; failures have passed=False."""
    out = []
    for key in _SETTINGS:
        if key in baseline and baseline.get(key) != current.get(key):
            out.append(Finding("", key, baseline.get(key), current.get(key), False,
                               "settings differ: the numbers are not comparable; rerun with the baseline's "
                               "settings or --update-baseline"))
    for name, b in baseline["strategies"].items():
        c = current["strategies"].get(name)
        if c is None:
            out.append(Finding(name, "*", "present", "missing", False, "strategy not run; include it"))
            continue
        for metric, sign, tol_name in _CHECKED:
            bv, cv = b.get(metric), c.get(metric)
            if bv is None:
                continue  # undefined in the baseline: nothing to hold the run to
            if cv is None:
                out.append(Finding(name, metric, bv, None, False, c.get(f"{metric}_reason", "undefined")))
                continue
            worse = (cv - bv) * sign
            tol = getattr(tolerances, tol_name)
            out.append(Finding(name, metric, bv, cv, worse <= tol,
                               "" if worse <= tol else f"worse by {abs(cv - bv):.4g} (tolerance {tol:g})"))
    return out


def table(findings: list[Finding], *, failures_only: bool = True) -> str:
    """A plain-text table of the findings."""
    rows = [f for f in findings if not (failures_only and f.passed)]
    if not rows:
        return "all checks passed"
    fmt = lambda v: f"{v:.4f}" if isinstance(v, float) else str(v)
    lines = [f"{'strategy':<20} {'metric':<15} {'baseline':>12} {'current':>12}  note"]
    for f in rows:
        lines.append(f"{f.strategy or '-':<20} {f.metric:<15} {fmt(f.baseline):>12} {fmt(f.current):>12}  "
                     f"{'ok' if f.passed else f.note}")
    return "\n".join(lines)
