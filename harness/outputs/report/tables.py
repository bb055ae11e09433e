"""The report's tables as cells (text, tooltip, interval): the strategy table, the comparisons, regions,
error budget and merging tables, the per-frame tables and provenance; and the sentences that sum a run up.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from harness.evaluate.results import Budget, BudgetShare, RunResult, StrategyResult
from harness.outputs.html import DASH, num, percent, signed
from harness.score.metrics import Value
from harness.score.stats import INCONCLUSIVE, Comparison, Estimate
from ibr.strategies import PAPER_FPS  # the registry's view of each Strategy.paper_fps


REGION_TEXT = {
    "background": "the truth sees no geometry",
    "unseen": "geometry no node of the frame sees (disocclusion)",
    "seen_one": "geometry exactly one node sees",
    "seen_many": "geometry two or more nodes see",
    "edges": "within 1 px of a depth, normal or silhouette discontinuity",
    "interior": "not an edge",
    "view_dependent": "a glossy or specular surface: shading that moves with the viewer",
}
"""What each region is, for tooltips and legends."""


@dataclass(frozen=True)
class TableCell:
    """One table cell: its text and the tooltip that explains it."""

    text: str
    """What the cell shows."""
    title: str = ""
    """Tooltip (why a value is undefined, or how many frames entered a mean)."""
    ci: str = ""
    """The 95% interval, shown smaller next to ``text``."""


@dataclass(frozen=True)
class Row:
    """One row of the strategy table."""

    name: str
    """Strategy name (or "noise floor")."""
    source: str
    """Where the strategy comes from."""
    cells: tuple[TableCell, ...]
    """Cells in `COLUMNS` order."""
    floor: bool = False
    """Whether this is the noise-floor row."""
    reference: bool = False
    """Whether this is a reference row (``RunResult.reference``), not a strategy."""


COLUMNS = ("PSNR (dB)", "IV-PSNR (dB)", "PSNR pooled (dB)", "PSNR clean (dB)", "SSIM", "FLIP", "tears", "ms / frame",
           "ms synthesis", "fps", "paper fps")
"""Headings of the numeric columns of the strategy table."""


def _reasons(values) -> str:
    return "; ".join(sorted({v.reason for v in values if v.value is None and v.reason}))


def _estimate_cell(e: Estimate, digits: int, frame_values=(), *, scale: float = 1.0,
                   unit: str = "") -> TableCell:
    """A mean with its interval; undefined frames are named in the tooltip."""
    why = _reasons(frame_values)
    if e.mean is None:
        return TableCell(DASH, f"undefined on every frame: {why}" if why else "no frame defined")
    ci = "" if e.lo is None else f"[{num(e.lo, digits, scale=scale)}, {num(e.hi, digits, scale=scale)}]"
    title = f"mean of {e.n} frame(s)"
    if e.n_eff is not None and e.lo is not None:
        title += f"; the interval rests on {e.n_eff:.1f} effective independent frames (neighbouring frames are alike)"
    if why:
        title += f"; the others are undefined: {why}"
    if e.lo is None:
        title += "; no interval with fewer than two frames"
    return TableCell(num(e.mean, digits, scale=scale) + unit, title, ci)


def _fps(e: Estimate) -> TableCell:
    if e.mean is None or e.mean <= 0:
        return TableCell(DASH, "no timing")
    return TableCell(f"{1000.0 / e.mean:.1f}", "1000 / (ms per frame, synthesis + readback)")


POOLED = "PSNR of the squared error pooled over every pixel of every frame"
"""Tooltip of a pooled PSNR."""


def _value_cell(v: Value, digits: int, title: str = "") -> TableCell:
    """One value; where it is undefined, a dash whose tooltip is the reason."""
    if v.value is None:
        return TableCell(DASH, v.reason or "undefined")
    return TableCell(num(v.value, digits), title)


CLEAN = ("PSNR against the clean image: the pooled squared error less the truth's own Monte Carlo noise "
         "(measured on the noise floor's frames)")
"""Tooltip of a noise-corrected pooled PSNR."""


def _clean_cell(s: StrategyResult) -> TableCell:
    """The noise-corrected pooled PSNR, or the bound it is at least, with the reason."""
    n = s.noise_corrected
    if n is None:
        return TableCell(DASH, "no noise floor measured")
    if n.psnr_pooled.value is None and n.psnr_pooled_at_least is not None:
        return TableCell(f"\u2265 {num(n.psnr_pooled_at_least, 2)}", n.psnr_pooled.reason or "")
    return _value_cell(n.psnr_pooled, 2, CLEAN)


def _strategy_row(s: StrategyResult, *, reference: bool = False) -> Row:
    paper = PAPER_FPS.get(s.name)
    return Row(s.name, s.source, (
        _estimate_cell(s.psnr, 2, [f.psnr for f in s.frames]),
        _estimate_cell(s.iv_psnr, 2, [f.iv_psnr for f in s.frames]),
        _value_cell(s.psnr_pooled, 2, POOLED),
        _clean_cell(s),
        _estimate_cell(s.ssim, 4, [f.ssim for f in s.frames]),
        _estimate_cell(s.flip, 4, [f.flip for f in s.frames]),
        _estimate_cell(s.tear_coverage, 2, [f.tear_coverage for f in s.frames], scale=100, unit=" %"),
        _estimate_cell(s.ms_per_frame, 2),
        _estimate_cell(s.ms_synthesis, 2),
        _fps(s.ms_per_frame),
        TableCell(f"{paper:.2f}", "SGI R10000 / Infinite Reality, 256 px faces") if paper is not None
        else TableCell(DASH, "a reference, not a strategy of the paper" if reference else "not in the paper"),
    ), reference=reference)


def strategy_rows(result: RunResult) -> tuple[Row, ...]:
    """The strategy table: one row per strategy, then the reference rows, then the noise floor."""
    rows = [_strategy_row(s) for s in result.strategies]
    rows += [_strategy_row(s, reference=True) for s in result.reference]
    nf = result.noise_floor
    na = TableCell(DASH, "not applicable to two ground-truth renders")
    rows.append(Row("noise floor", f"ground truth vs. a second seed, frames {frame_list(nf.frames)}", (
        _estimate_cell(nf.psnr, 2), TableCell(DASH, "not measured for two ground-truth renders"),
        _value_cell(nf.psnr_pooled, 2, POOLED + " rendered twice"),
        _value_cell(nf.perfect_psnr, 2, "not a clean score: where a perfect synthesis sits against one noisy truth "
                    "(the PSNR of the truth's noise variance, 3 dB above the two renders' pooled PSNR)"),
        _estimate_cell(nf.ssim, 4), _estimate_cell(nf.flip, 4),
        na, na, na, na, na), floor=True))
    return tuple(rows)


def frame_list(frames: tuple[int, ...]) -> str:
    """Frame numbers for a sentence: ``0, 4, 8``, or ``none``."""
    return ", ".join(str(f) for f in frames) if frames else "none"


def ci_text(e: Estimate, digits: int, unit: str = "") -> str:
    """A mean with its 95% interval as text: ``31.20 dB [30.90, 31.50]``; `DASH` without a mean."""
    if e.mean is None:
        return DASH
    ci = "" if e.lo is None else f" [{e.lo:.{digits}f}, {e.hi:.{digits}f}]"
    return f"{e.mean:.{digits}f}{unit}{ci}"


def best_strategy(result: RunResult) -> StrategyResult | None:
    """The strategy of highest mean PSNR (the first of equals); None where no PSNR is defined."""
    ranked = [s for s in result.strategies if s.psnr.mean is not None]
    return max(ranked, key=lambda s: s.psnr.mean) if ranked else None


def report_summary(result: RunResult) -> str:
    """One sentence: the best strategy by mean PSNR and whether its lead exceeds the uncertainty."""
    best = best_strategy(result)
    if best is None:
        return "No strategy has a defined PSNR on any frame."
    text = f"Best by mean PSNR: {best.name}, {ci_text(best.psnr, 2, ' dB')}"
    beats, ties, loses, unknown = [], [], [], []
    unranked: dict[str, list[str]] = {}  # why -> the strategies it holds for (one reason, said once)
    for other in result.strategies:
        if other is best:
            continue
        c = next((c for c in result.comparisons if {c.a, c.b} == {best.name, other.name}), None)
        if c is None:
            unknown.append(other.name)
            continue
        sign = 1.0 if c.a == best.name else -1.0
        d = c.diff
        diff = DASH if d.mean is None else f"{sign * d.mean:+.2f} dB"
        if d.lo is not None:
            lo, hi = sorted((sign * d.lo, sign * d.hi))
            diff += f" [{lo:+.2f}, {hi:+.2f}]"
        if c.evidence_short is not None:
            unranked.setdefault(c.evidence_short, []).append(f"{other.name} ({diff})")
        elif c.verdict == best.name:
            beats.append(f"{other.name} ({diff})")
        elif c.verdict == "tie":
            ties.append(f"{other.name} ({diff}, {c.outcome})")
        else:
            loses.append(f"{other.name} ({diff})")
    parts = []
    if beats:
        parts.append("significantly better than " + ", ".join(beats))
    if ties:
        parts.append("tied with " + ", ".join(ties) + " within uncertainty")
    if loses:
        parts.append("but worse frame by frame than " + ", ".join(loses))
    for why, names in unranked.items():
        parts.append(f"not ranked against {', '.join(names)}: {why.removeprefix(INCONCLUSIVE + ': ')}")
    if unknown:
        parts.append("not compared with " + ", ".join(unknown))
    if not parts:
        parts.append("the only strategy")
    return text + "; " + "; ".join(parts) + " (paired per-frame difference, 95% interval respecting the path's " \
        "serially dependent frames)."


def floor_text(result: RunResult) -> str:
    """The noise floor in words: what it measures, where a perfect synthesis would sit, what the spp resolves."""
    nf = result.noise_floor
    text = (f"Ground truth against a second ground-truth render with another seed (frames {frame_list(nf.frames)}): "
            f"PSNR {ci_text(nf.psnr, 2, ' dB')} (pooled {num(nf.psnr_pooled.value, 2)} dB), SSIM "
            f"{ci_text(nf.ssim, 4)}, FLIP {ci_text(nf.flip, 4)}. The two renders' squared difference is twice the "
            "truth's own noise variance, so a perfect synthesis, scored against one noisy truth, would sit at ")
    perfect = nf.perfect_psnr
    if perfect.value is None:
        return text + f"an unknown PSNR ({perfect.reason})."
    text += (f"{num(perfect.value, 2)} dB pooled, about 3 dB above the floor, not at it. The “PSNR clean” "
             "column subtracts that noise (per region class) from each strategy's squared error.")
    resolvable = nf.resolvable_psnr
    if resolvable.value is not None:
        text += (f" Clean errors below a pooled PSNR of about {num(resolvable.value, 1)} dB cannot be told from none "
                 "at this spp (twice the noise estimate's standard error over the frames); raise spp to resolve more.")
    return text + (" Paired differences between strategies are less affected: both are scored against the same "
                   "truth, so its noise adds to both.")


def headline_ratio(result: RunResult) -> float | None:
    """Mitsuba render time per frame over the slowest strategy's ms per frame (synthesis + readback).

    The slowest strategy makes the ratio a bound every strategy meets; None without timings.
    """
    r = result.render_ms_per_frame.mean
    ms = [s.ms_per_frame.mean for s in result.strategies if s.ms_per_frame.mean]
    if r is None or not ms:
        return None
    return r / max(ms)


def ratio_text(result: RunResult) -> str:
    """The run-time sentence: Mitsuba's time per frame and how many times faster every strategy is."""
    ratio = headline_ratio(result)
    if ratio is None:
        return "No render or synthesis timing was measured."
    return (f"Rendering a ground-truth frame with Mitsuba takes {ci_text(result.render_ms_per_frame, 1, ' ms')}; "
            f"every strategy synthesises a frame at least {ratio:.1f}\u00d7 faster (synthesis + readback).")


def scored_rows(result: RunResult) -> tuple[tuple[StrategyResult, bool], ...]:
    """Every scored row: (strategy, False) in run order, then (reference, True)."""
    return tuple((s, False) for s in result.strategies) + tuple((s, True) for s in result.reference)


@dataclass(frozen=True)
class ComparisonRow:
    """One pair of strategies: their paired PSNR difference, its outcome, and where their images differ."""

    a: str
    """First strategy."""
    b: str
    """Second strategy."""
    diff: TableCell
    """Mean per-frame PSNR difference a - b (dB) with its 95% interval."""
    outcome: str
    """`harness.score.stats.Comparison.outcome`: "<name> better", "tied in practice" or "inconclusive"."""
    margin: str
    """The practical-equivalence margin, formatted."""
    differing: TableCell
    """Share of all pixels of the path where the two images differ."""
    diff_differing: TableCell
    """Pooled PSNR of a minus that of b over those pixels alone (dB)."""


def _diff_cell(c: Comparison) -> TableCell:
    d = c.diff
    if d.mean is None:
        return TableCell(DASH, "no frame where both PSNRs are defined")
    ci = "" if d.lo is None else f"[{signed(d.lo, 2)}, {signed(d.hi, 2)}]"
    return TableCell(signed(d.mean, 2), f"mean over {d.n} frame(s) of PSNR({c.a}) - PSNR({c.b})", ci)


def comparison_rows(result: RunResult) -> tuple[ComparisonRow, ...]:
    """The comparisons table: one row per pair of ``result.comparisons``, with its pixel comparison."""
    pixels = {(p.a, p.b): p for p in result.pixel_comparisons}
    rows = []
    for c in result.comparisons:
        p = pixels.get((c.a, c.b))
        if p is None:
            differing = diff = TableCell(DASH, "not measured by this run")
        else:
            differing = TableCell(percent(p.differing_fraction, 2),
                                  "share of all pixels of the path where the two images differ")
            v = p.psnr_diff_differing
            diff = TableCell(DASH, v.reason or "undefined") if v.value is None else \
                TableCell(signed(v.value, 2), f"pooled PSNR of {c.a} minus {c.b}, over the differing pixels alone")
        rows.append(ComparisonRow(c.a, c.b, _diff_cell(c), c.outcome, f"\u00b1{num(c.margin, 2)} dB", differing, diff))
    return tuple(rows)


REGION_COLUMNS = ("fraction", "frames", "PSNR (dB)", "PSNR pooled (dB)", "SSIM", "FLIP")
"""Headings of the numeric columns of the region table."""


@dataclass(frozen=True)
class RegionGroup:
    """One strategy's rows of the region table."""

    name: str
    """Strategy name."""
    reference: bool
    """Whether it is a reference row (``RunResult.reference``)."""
    rows: tuple[tuple[str, tuple[TableCell, ...]], ...]
    """(region, cells in `REGION_COLUMNS` order), in `harness.score.regions.REGIONS` order."""


def _region_cells(s: StrategyResult, k: int) -> tuple[TableCell, ...]:
    r = s.regions[k]
    per_frame = [x for f in s.frames for x in f.regions if x.name == r.name]
    return (TableCell(percent(r.fraction), "mean share of a frame's pixels"),
            TableCell(f"{r.frames}/{len(s.frames)}", "frames where the region is not empty"),
            _estimate_cell(r.psnr, 2, [x.psnr for x in per_frame]),
            _value_cell(r.psnr_pooled, 2, "PSNR of the squared error pooled over the region's pixels of every frame"),
            _estimate_cell(r.ssim, 4, [x.ssim for x in per_frame]),
            _estimate_cell(r.flip, 4, [x.flip for x in per_frame]))


def region_groups(result: RunResult) -> tuple[RegionGroup, ...]:
    """The region table: per strategy (then reference) with regions, one row per region."""
    return tuple(RegionGroup(s.name, ref, tuple((r.name, _region_cells(s, k)) for k, r in enumerate(s.regions)))
                 for s, ref in scored_rows(result) if s.regions)


@dataclass(frozen=True)
class BudgetRow:
    """One strategy's error budget, formatted."""

    name: str
    """Strategy name."""
    reference: bool
    """Whether it is a reference row."""
    pooled: TableCell
    """The strategy's pooled PSNR."""
    cells: tuple[TableCell, ...]
    """Per region (`harness.score.regions.REGIONS` order): share, and the PSNR with that region perfect."""
    shares: tuple[BudgetShare, ...]
    """The budget's entries the cells show (classes, the split, then the view-dependent pixels)."""


def _share_cell(b: BudgetShare) -> TableCell:
    fixed = b.psnr_if_perfect
    if b.share is None:
        return TableCell(DASH, "the strategy made no error")
    title = f"{b.region} ({REGION_TEXT.get(b.region, b.region)}): {percent(b.share)} of the squared error"
    if fixed.value is None:
        return TableCell(percent(b.share), f"{title}; if synthesized perfectly: undefined ({fixed.reason})")
    return TableCell(percent(b.share), f"{title}; whole-path pooled PSNR if it were synthesized perfectly (its "
                f"error only the truth's own noise there): "
                f"{num(fixed.value, 2)} dB ({signed(b.gain_db, 2)} dB)",
                f"\u2192 {num(fixed.value, 2)} dB ({signed(b.gain_db, 2)})")


def budget_rows(result: RunResult) -> tuple[BudgetRow, ...]:
    """The budget table: one row per strategy (then reference) that has a budget."""
    def shares(b: Budget) -> tuple[BudgetShare, ...]:
        return b.classes + b.split + (() if b.view_dependent is None else (b.view_dependent,))

    return tuple(BudgetRow(s.name, ref, _value_cell(s.budget.psnr_pooled, 2, POOLED),
                           tuple(_share_cell(b) for b in shares(s.budget)), shares(s.budget))
                 for s, ref in scored_rows(result) if s.budget is not None)


@dataclass(frozen=True)
class MergeRow:
    """Does merging help: one two-node strategy against the nearest node alone."""

    name: str
    """Strategy name."""
    fraction: str
    """Share of the path's pixels where a node other than the nearest supplied colour."""
    with_second: TableCell
    """Pooled PSNR of the strategy over those pixels."""
    nearest_alone: TableCell
    """Pooled PSNR of the nearest node alone over them."""
    diff: TableCell
    """``with_second`` minus ``nearest_alone`` (dB)."""
    reading: str
    """One line: the second node helps or hurts by so much on so many pixels."""
    pooled: TableCell
    """The strategy's pooled PSNR over the whole path."""
    pooled_diff: TableCell
    """That minus the reference's pooled PSNR over the whole path (dB)."""


def merge_reading(fraction: float, with_second: Value, alone: Value) -> str:
    """"the second node helps (hurts) by X dB on Y % of the pixels", or why that is undefined."""
    where = f"on {percent(fraction)} of the pixels"
    if with_second.value is None or alone.value is None:
        return f"undefined {where}: {with_second.reason or alone.reason}"
    d = with_second.value - alone.value
    verb = "helps" if d > 0 else "hurts" if d < 0 else "changes nothing"
    return f"the second node {verb} by {abs(d):.2f} dB {where}"


def merge_rows(result: RunResult) -> tuple[MergeRow, ...]:
    """One row per strategy that drew a second node (``StrategyResult.second_node``)."""
    ref = result.reference[0].psnr_pooled if result.reference else Value(None, "no reference row in this run")
    rows = []
    for s in result.strategies:
        sn = s.second_node
        if sn is None:
            continue
        a, b, p = sn.psnr_strategy.value, sn.psnr_nearest_alone.value, s.psnr_pooled.value
        rows.append(MergeRow(
            s.name, percent(sn.fraction), _value_cell(sn.psnr_strategy, 2), _value_cell(sn.psnr_nearest_alone, 2),
            TableCell(signed(a - b, 2), "with the second node minus the nearest node alone")
            if a is not None and b is not None
            else TableCell(DASH, "undefined on these pixels"),
            merge_reading(sn.fraction, sn.psnr_strategy, sn.psnr_nearest_alone), _value_cell(s.psnr_pooled, 2, POOLED),
            TableCell(signed(p - ref.value, 2), "pooled PSNR minus the nearest node alone's, whole path")
            if p is not None and ref.value is not None
            else TableCell(DASH, ref.reason or s.psnr_pooled.reason or "undefined")))
    return tuple(rows)


def frame_table(s: StrategyResult) -> tuple[tuple[TableCell, ...], ...]:
    """``s``'s per-frame table: frame, whole-frame and geometry scores, and the two times."""
    def v(x: Value, digits: int, scale: float = 1.0) -> TableCell:
        return TableCell(num(x.value, digits, scale=scale), x.reason or "")
    return tuple((TableCell(str(i)), v(f.psnr, 2), v(f.ssim, 4), v(f.flip, 4), v(f.tear_coverage, 2, 100.0),
                  v(f.psnr_geometry, 2), v(f.ssim_geometry, 4), v(f.flip_geometry, 4),
                  TableCell(num(f.ms_total, 2), "" if math.isfinite(f.ms_total) else "not in the timed subset"),
                  TableCell(num(f.ms_synthesis, 2), "" if math.isfinite(f.ms_synthesis) else "not in the timed subset"))
                 for i, f in enumerate(s.frames))


def provenance_items(result: RunResult) -> tuple[tuple[str, str], ...]:
    """Every field of the run's `Provenance`, as (name, text)."""
    p = result.provenance
    return tuple((f.name, DASH if getattr(p, f.name) is None else str(getattr(p, f.name))) for f in fields(p))
