"""A path's results from its frames' scores: each strategy's means with confidence intervals, its pooled
and per-region PSNRs and error budget, and the paired comparisons between strategies.
"""
from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from harness.evaluate.config import METRIC_BOUNDS, REFERENCE, REFERENCE_SOURCE
from harness.evaluate.results import (Budget, BudgetShare, FrameScore, PixelComparison, RegionResult, SecondNode,
                                      StrategyResult)
from harness.evaluate.scoring import ScoredFrame, pooled_psnr
from harness.score import metrics
from harness.score.metrics import Value
from harness.score.regions import CLASSES, REGIONS, SPLIT
from harness.score.stats import Comparison, Estimate, mean_ci, paired
from ibr.merge import SOURCES


def _region_result(k: int, frames: tuple[FrameScore, ...]) -> RegionResult:
    """Region ``REGIONS[k]`` of a strategy over the path."""
    rs = [f.regions[k] for f in frames]
    n, se = sum(r.pixels for r in rs), sum(r.sq_error for r in rs)
    ci = lambda attr: mean_ci([getattr(r, attr).value for r in rs], bounds=METRIC_BOUNDS[attr])
    return RegionResult(name=REGIONS[k], fraction=float(np.mean([r.pixels / f.pixels for r, f in zip(rs, frames)])),
                        frames=sum(r.pixels > 0 for r in rs), psnr=ci("psnr"),
                        psnr_pooled=pooled_psnr(se, n, "region empty on every frame"), ssim=ci("ssim"), flip=ci("flip"),
                        pixels=n, mse=se / (3 * n) if n else None)


def _budget(frames: tuple[FrameScore, ...], regions: tuple[RegionResult, ...], noise_mse: float | None) -> Budget:
    """Each region's share of the squared error and the pooled PSNR with that region at the noise floor."""
    total, values = sum(f.sq_error for f in frames), 3 * sum(f.pixels for f in frames)
    pooled = metrics.psnr_of_mse(total / values, data_range=1.0)

    def share(r: RegionResult) -> BudgetShare:
        se = 0.0 if r.mse is None else r.mse * 3 * r.pixels
        if r.mse is None or noise_mse is None:
            fixed = Value(None, "region empty on every frame" if r.mse is None else "no noise floor measured")
        else:  # a region already below the floor keeps its own error
            fixed = metrics.psnr_of_mse((total - se + min(r.mse, noise_mse) * 3 * r.pixels) / values, data_range=1.0)
        gain = fixed.value - pooled.value if fixed.value is not None and pooled.value is not None else None
        return BudgetShare(region=r.name, share=se / total if total > 0 else None, psnr_if_at_floor=fixed,
                           gain_db=gain)

    by_name = {r.name: r for r in regions}
    return Budget(psnr_pooled=pooled, noise_mse=noise_mse, classes=tuple(share(by_name[c]) for c in CLASSES),
                  split=tuple(share(by_name[c]) for c in SPLIT))


def _second_node(frames: tuple[FrameScore, ...]) -> SecondNode | None:
    """Pooled PSNR with the strategy and with the nearest node alone where a second node coloured."""
    errs = [f.second_node for f in frames if f.second_node is not None]
    if not errs:
        return None
    n = sum(e.pixels for e in errs)
    why = "no node other than the nearest supplied colour on any frame"
    return SecondNode(fraction=n / sum(f.pixels for f in frames),
                      psnr_strategy=pooled_psnr(sum(e.sq_error for e in errs), n, why),
                      psnr_nearest_alone=pooled_psnr(sum(e.sq_error_other for e in errs), n, why))


def _strategy_result(name: str, source: str, frames: tuple[FrameScore, ...], noise_mse: float | None) -> StrategyResult:
    """``name``'s frames, their means with 95% intervals, and its pooled, per-region and budget scores."""
    def ci(attr: str) -> Estimate:
        return mean_ci([getattr(f, attr).value for f in frames], bounds=METRIC_BOUNDS[attr])

    regions = tuple(_region_result(k, frames) for k in range(len(REGIONS)))
    return StrategyResult(name=name, source=source, frames=frames, psnr=ci("psnr"), ssim=ci("ssim"),
                          flip=ci("flip"), tear_coverage=ci("tear_coverage"),
                          ms_per_frame=mean_ci([f.ms_total for f in frames], bounds=METRIC_BOUNDS["ms"]),
                          ms_synthesis=mean_ci([f.ms_synthesis for f in frames], bounds=METRIC_BOUNDS["ms"]),
                          psnr_pooled=pooled_psnr(sum(f.sq_error for f in frames), sum(f.pixels for f in frames),
                                              "no frames"),
                          regions=regions, budget=_budget(frames, regions, noise_mse), second_node=_second_node(frames))


def strategy_results(strategies: tuple[str, ...], scored: tuple[ScoredFrame, ...], ms: np.ndarray,
                      noise_mse: float | None) -> tuple[StrategyResult, ...]:
    """Each strategy's result, then the reference's, from the per-frame scores and the timed frames' ``ms``
    (frames, strategies + reference, synthesis and total: `harness.evaluate.run`'s timing phase)."""
    def timed(j: int) -> tuple[FrameScore, ...]:
        return tuple(dataclasses.replace((f.strategies[j] if j < len(strategies) else f.reference).score,
                                         ms_synthesis=float(t[j, 0]), ms_total=float(t[j, 1]))
                     for f, t in zip(scored, ms))

    rows = [(s, SOURCES[s]) for s in strategies] + [(REFERENCE, REFERENCE_SOURCE)]
    return tuple(_strategy_result(name, source, timed(j), noise_mse) for j, (name, source) in enumerate(rows))


def comparisons(results: tuple[StrategyResult, ...], *, margin: float) -> tuple[Comparison, ...]:
    """Paired PSNR differences between every two strategies, in report order (ties within ``margin`` dB)."""
    def psnr(r: StrategyResult) -> list:
        return [f.psnr.value for f in r.frames]

    return tuple(paired(a.name, psnr(a), b.name, psnr(b), margin=margin) for a, b in itertools.combinations(results, 2))


def pixel_comparisons(strategies: tuple[str, ...], scored: tuple[ScoredFrame, ...]) -> tuple[PixelComparison, ...]:
    """For every two strategies (`comparisons` order): where their images differ, and the PSNR difference there."""
    total = sum(f.reference.score.pixels for f in scored)
    out = []
    for k, (a, b) in enumerate(itertools.combinations(strategies, 2)):
        n = sum(f.pairs[k].pixels for f in scored)
        why = "the two images are identical on every pixel"
        pa = pooled_psnr(sum(f.pairs[k].sq_error for f in scored), n, why)
        pb = pooled_psnr(sum(f.pairs[k].sq_error_other for f in scored), n, why)
        diff = Value(pa.value - pb.value) if pa.value is not None and pb.value is not None \
            else Value(None, pa.reason or pb.reason)
        out.append(PixelComparison(a=a, b=b, differing_fraction=n / total, psnr_diff_differing=diff))
    return tuple(out)
