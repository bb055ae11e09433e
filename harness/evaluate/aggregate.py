"""A path's results from its frames' scores: each strategy's means with confidence intervals, its pooled
and per-region PSNRs and error budget, and the paired comparisons between strategies.
"""
from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from harness.evaluate.config import METRIC_BOUNDS, REFERENCE, REFERENCE_SOURCE, REFERENCE_STRATEGY, time_estimate
from harness.evaluate.results import (Budget, BudgetShare, FrameScore, NoiseCorrected, NoiseFloor, PixelComparison,
                                      RegionResult, SecondNode, StrategyResult)
from harness.evaluate.methods import MethodImages, method_digest, method_source
from harness.evaluate.scoring import ScoredFrame, pooled_psnr
from harness.score import metrics
from harness.score.metrics import Value
from harness.score.regions import CLASSES, REGIONS, SPLIT, VIEW_DEPENDENT
from harness.score.stats import Comparison, Estimate, mean_ci, paired
from ibr.merge import SOURCES
from ibr.strategies import get as get_strategy


def _region_result(k: int, frames: tuple[FrameScore, ...]) -> RegionResult:
    """Region ``REGIONS[k]`` of a strategy over the path."""
    rs = [f.regions[k] for f in frames]
    n, se = sum(r.pixels for r in rs), sum(r.sq_error for r in rs)
    ci = lambda attr: mean_ci([getattr(r, attr).value for r in rs], bounds=METRIC_BOUNDS[attr])
    return RegionResult(name=REGIONS[k], fraction=float(np.mean([r.pixels / f.pixels for r, f in zip(rs, frames)])),
                        frames=sum(r.pixels > 0 for r in rs), psnr=ci("psnr"),
                        psnr_pooled=pooled_psnr(se, n, "region empty on every frame"), ssim=ci("ssim"), flip=ci("flip"),
                        pixels=n, mse=se / (3 * n) if n else None)


def _region_noise(noise: NoiseFloor | None, k: int) -> float | None:
    """The truth's noise variance per value in region ``REGIONS[k]``: the region's own, else the pooled one."""
    if noise is None or noise.variance is None:
        return None
    v = noise.region_variance[k] if k < len(noise.region_variance) else None
    return noise.variance if v is None else v


def _budget(frames: tuple[FrameScore, ...], regions: tuple[RegionResult, ...], noise: NoiseFloor | None) -> Budget:
    """Each region's share of the squared error and the pooled PSNR with that region synthesized perfectly."""
    total, values = sum(f.sq_error for f in frames), 3 * sum(f.pixels for f in frames)
    pooled = metrics.psnr_of_mse(total / values, data_range=1.0)

    def share(k: int, r: RegionResult) -> BudgetShare:
        se = 0.0 if r.mse is None else r.mse * 3 * r.pixels
        target = _region_noise(noise, k)
        if r.mse is None or target is None:
            fixed = Value(None, "region empty on every frame" if r.mse is None else "no noise floor measured")
        else:  # a region already below its noise keeps its own error
            fixed = metrics.psnr_of_mse((total - se + min(r.mse, target) * 3 * r.pixels) / values, data_range=1.0)
        gain = fixed.value - pooled.value if fixed.value is not None and pooled.value is not None else None
        return BudgetShare(region=r.name, share=se / total if total > 0 else None, psnr_if_perfect=fixed,
                           gain_db=gain)

    shares = {r.name: share(k, r) for k, r in enumerate(regions)}
    return Budget(psnr_pooled=pooled, noise_variance=None if noise is None else noise.variance,
                  classes=tuple(shares[c] for c in CLASSES), split=tuple(shares[c] for c in SPLIT),
                  view_dependent=shares[VIEW_DEPENDENT])


def _frame_noise(f: FrameScore, noise: NoiseFloor) -> float:
    """The truth's noise in frame ``f``'s squared error: each class's variance times the frame's values in it."""
    if not f.regions:
        return noise.variance * 3 * f.pixels
    return sum(_region_noise(noise, k) * 3 * f.regions[k].pixels for k in range(len(CLASSES)))


def _noise_corrected(frames: tuple[FrameScore, ...], noise: NoiseFloor) -> NoiseCorrected | None:
    """The strategy's PSNRs against the clean image (`NoiseCorrected`); None without a noise floor."""
    if noise.variance is None or not frames:
        return None
    clean = [f.sq_error - _frame_noise(f, noise) for f in frames]
    within = "the error is within the truth's own Monte Carlo noise (its squared error less the noise is not " \
             "above zero): raise spp to resolve it"
    total = sum(clean)
    pooled = pooled_psnr(total, sum(f.pixels for f in frames), "no frames") if total > 0 else Value(None, within)
    below = sum(not c > 0 for c in clean)
    if below:
        psnr, why = mean_ci([]), f"on {below} of {len(frames)} frames {within}"
    else:
        psnr, why = mean_ci([pooled_psnr(c, f.pixels, "no pixels").value for c, f in zip(clean, frames)]), None
    return NoiseCorrected(psnr_pooled=pooled, psnr_pooled_at_least=None if total > 0 else noise.resolvable_psnr.value,
                          psnr=psnr, psnr_reason=why)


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


def _strategy_result(name: str, source: str, digest: str, frames: tuple[FrameScore, ...],
                     noise: NoiseFloor) -> StrategyResult:
    """``name``'s frames, their means with 95% intervals, and its pooled, per-region and budget scores."""
    def ci(attr: str) -> Estimate:
        return mean_ci([getattr(f, attr).value for f in frames], bounds=METRIC_BOUNDS[attr])

    regions = tuple(_region_result(k, frames) for k in range(len(REGIONS)))
    return StrategyResult(name=name, source=source, source_digest=digest, frames=frames, psnr=ci("psnr"),
                          iv_psnr=ci("iv_psnr"), ssim=ci("ssim"), flip=ci("flip"), tear_coverage=ci("tear_coverage"),
                          ms_per_frame=time_estimate([f.ms_total for f in frames]),
                          ms_synthesis=time_estimate([f.ms_synthesis for f in frames]),
                          psnr_pooled=pooled_psnr(sum(f.sq_error for f in frames), sum(f.pixels for f in frames),
                                              "no frames"),
                          regions=regions, budget=_budget(frames, regions, noise), second_node=_second_node(frames),
                          noise_corrected=_noise_corrected(frames, noise))


def strategy_results(strategies: tuple[str, ...], scored: tuple[ScoredFrame, ...], ms: np.ndarray,
                     noise: NoiseFloor, *, methods: tuple[MethodImages, ...] = ()) -> tuple[StrategyResult, ...]:
    """Each strategy's result, each imported method's, then the reference's, from the per-frame scores, the timed
    frames' ``ms`` (frames, strategies + reference, synthesis and total: `harness.evaluate.run`'s timing phase;
    imported methods are not timed) and the truth's noise (``noise``: budgets' targets and the noise-corrected
    scores)."""
    n = len(strategies)
    ms = np.insert(ms, [n] * len(methods), np.nan, axis=1) if methods else ms

    def timed(j: int) -> tuple[FrameScore, ...]:
        return tuple(dataclasses.replace((f.strategies[j] if j < len(f.strategies) else f.reference).score,
                                         ms_synthesis=float(t[j, 0]), ms_total=float(t[j, 1]))
                     for f, t in zip(scored, ms))

    rows = ([(s, SOURCES[s], get_strategy(s).digest) for s in strategies]
            + [(m.name, method_source(m), method_digest(m)) for m in methods]
            + [(REFERENCE, REFERENCE_SOURCE, get_strategy(REFERENCE_STRATEGY).digest)])
    return tuple(_strategy_result(*row, timed(j), noise) for j, row in enumerate(rows))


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
