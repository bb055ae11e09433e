"""The report of an evaluation run: a self-contained report.html and a short report.md.

`write_report` turns a `RunResult` into pictures (matplotlib, Agg, without pyplot's global state)
and tables, embeds every picture as a base64 PNG data URI (the HTML needs no other file and no network;
its one script is inline) and writes both files atomically: each goes to a temporary file in the output
folder first and is moved into place with `os.replace`, so an interrupted run leaves the previous report.

report.html: a table of contents (`SECTIONS`, each heading an anchor; frames and nodes too), the strategy
table (per-frame mean and pooled PSNR, the ``nearest_node`` reference row, the noise floor), the paired
comparisons (outcome, where the images differ), the region table, the error budget (chart and table), "does
merging help?", the metric curves, a top view of nodes and path, the picture strips (each labelled with why
its frame is pictured, with the frame's region map and a slider over truth and synthesis), triangle quality
(cube faces named, skipped faces marked, a face's wireframe), node contributions, noise floor, run time and
provenance. report.md: the strategy, region and budget tables and the merging readings, without pictures.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.ticker import MaxNLocator

from harness.outputs.html import DASH, ENV, figure_uri, num, percent, place_labels, png_data_uri, signed
from harness.score.metrics import Value
from harness.score.regions import CLASSES, REGIONS, SPLIT, Regions
from harness.evaluate.results import BudgetShare, NodeSummary, RunResult, StrategyImages, StrategyResult, Strip
from harness.score.stats import Comparison, Estimate
from ibr.atomic import write_text_atomic
from ibr.cubemap import FACE_NAMES, unfold
from ibr.display import encode_png, quantize
from ibr.strategies import PAPER_FPS  # the registry's view of each Strategy.paper_fps

NODE_COLOURS = np.array([[1.0, 0.15, 0.1], [0.15, 1.0, 0.1], [0.2, 0.35, 1.0], [1.0, 0.9, 0.1]])
"""Colour of each node slot in the contribution images (red, green, blue, yellow)."""
NODE_COLOUR_NAMES = ("red", "green", "blue", "yellow")
"""Names of `NODE_COLOURS`, for captions."""

PIXELATED_MAX_WIDTH = 160
"""Images up to this width are enlarged (at least twice, to about this width), pixelated."""

REGION_COLOURS = {
    "background": (0.62, 0.75, 0.90),
    "unseen": (0.85, 0.15, 0.15),
    "seen_one": (0.97, 0.68, 0.15),
    "seen_many": (0.22, 0.62, 0.30),
    "edges": (0.22, 0.22, 0.22),
    "interior": (0.78, 0.78, 0.76),
}
"""Colour of each region (`harness.score.regions.REGIONS`) in the region maps and the budget chart: sky blue
for background, red for what no node saw, amber for one node, green for several; dark and light grey
for the edge/interior split."""
EDGE_HATCH = (0.08, 0.08, 0.08)
"""Edge pixels of a region map: every other pixel (a checkerboard) in this near-black, over the class colour."""
REGION_TEXT = {
    "background": "the truth sees no geometry",
    "unseen": "geometry no node of the frame sees (disocclusion)",
    "seen_one": "geometry exactly one node sees",
    "seen_many": "geometry two or more nodes see",
    "edges": "within 1 px of a depth, normal or silhouette discontinuity",
    "interior": "not an edge",
}
"""What each region is, for tooltips and legends."""


@dataclass(frozen=True)
class Cell:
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
    cells: tuple[Cell, ...]
    """Cells in `COLUMNS` order."""
    floor: bool = False
    """Whether this is the noise-floor row."""
    reference: bool = False
    """Whether this is a reference row (``RunResult.reference``), not a strategy."""


SECTIONS = (
    ("strategies", "Strategies"),
    ("comparisons", "Comparisons"),
    ("regions", "Regions"),
    ("budget", "Error budget"),
    ("merging", "Does merging help?"),
    ("curves", "Metrics along the path"),
    ("top-view", "Top view of the nodes and the path"),
    ("pictures", "Pictures"),
    ("triangles", "Triangle quality (paper Figure 11)"),
    ("contributions", "Node contributions"),
    ("noise-floor", "Noise floor"),
    ("run-time", "Run time against error"),
    ("provenance", "Provenance"),
)
"""The report's sections in order: (anchor, title); each heading is numbered and listed in the table of contents."""

COLUMNS = ("PSNR (dB)", "PSNR pooled (dB)", "SSIM", "FLIP", "tears", "ms / frame", "ms synthesis", "fps", "paper fps")
"""Headings of the numeric columns of the strategy table."""


@dataclass(frozen=True)
class Picture:
    """An embedded image with its caption."""

    uri: str
    """``data:image/png;base64,...``."""
    caption: str
    """Text under the image."""
    width: int
    """Display width in CSS pixels."""
    pixelated: bool
    """Whether the browser should scale it without smoothing."""


@dataclass(frozen=True)
class LegendItem:
    """One entry of a colour legend."""

    name: str
    """Region name."""
    css: str
    """CSS background of its swatch."""
    text: str
    """What follows the name (the region's share of the frame)."""
    title: str
    """Tooltip: what the region is."""


@dataclass(frozen=True)
class StripView:
    """One strip, ready to draw: ground truth and its region map, then a row of pictures per strategy."""

    frame: int
    """Frame number."""
    reason: str
    """Why the frame is pictured (`harness.evaluate.results.Strip.reason`)."""
    truth: Picture
    """The ground-truth image."""
    regions: Picture | None
    """The frame's region map (`region_image`), None where the run classified no regions."""
    legend: tuple[LegendItem, ...]
    """The region map's legend (empty without one)."""
    rows: tuple[tuple[str, str, tuple[Picture, ...]], ...]
    """(strategy name, its PSNR on the frame, its image, FLIP map, tear mask, contributions) per strategy."""


@dataclass(frozen=True)
class NodePanel:
    """One node's Figure-11 panel and its numbers."""

    summary: NodeSummary
    """The node's triangulation summary."""
    figure: str
    """Data URI of colour image and |N.V| map with its colour bar."""


# ---- formatting ---------------------------------------------------------------------------

def _reasons(values) -> str:
    return "; ".join(sorted({v.reason for v in values if v.value is None and v.reason}))


def _estimate_cell(e: Estimate, digits: int, frame_values=(), *, scale: float = 1.0,
                   unit: str = "") -> Cell:
    """A mean with its interval; undefined frames are named in the tooltip."""
    why = _reasons(frame_values)
    if e.mean is None:
        return Cell(DASH, f"undefined on every frame: {why}" if why else "no frame defined")
    ci = "" if e.lo is None else f"[{num(e.lo, digits, scale=scale)}, {num(e.hi, digits, scale=scale)}]"
    title = f"mean of {e.n} frame(s)"
    if why:
        title += f"; the others are undefined: {why}"
    if e.lo is None:
        title += "; no interval with fewer than two frames"
    return Cell(num(e.mean, digits, scale=scale) + unit, title, ci)


def _fps(e: Estimate) -> Cell:
    if e.mean is None or e.mean <= 0:
        return Cell(DASH, "no timing")
    return Cell(f"{1000.0 / e.mean:.1f}", "1000 / (ms per frame, synthesis + readback)")


POOLED = "PSNR of the squared error pooled over every pixel of every frame"
"""Tooltip of a pooled PSNR."""


def _value_cell(v: Value, digits: int, title: str = "") -> Cell:
    """One value; where it is undefined, a dash whose tooltip is the reason."""
    if v.value is None:
        return Cell(DASH, v.reason or "undefined")
    return Cell(num(v.value, digits), title)


def _strategy_row(s: StrategyResult, *, reference: bool = False) -> Row:
    paper = PAPER_FPS.get(s.name)
    return Row(s.name, s.source, (
        _estimate_cell(s.psnr, 2, [f.psnr for f in s.frames]),
        _value_cell(s.psnr_pooled, 2, POOLED),
        _estimate_cell(s.ssim, 4, [f.ssim for f in s.frames]),
        _estimate_cell(s.flip, 4, [f.flip for f in s.frames]),
        _estimate_cell(s.tear_coverage, 2, [f.tear_coverage for f in s.frames], scale=100, unit=" %"),
        _estimate_cell(s.ms_per_frame, 2),
        _estimate_cell(s.ms_synthesis, 2),
        _fps(s.ms_per_frame),
        Cell(f"{paper:.2f}", "SGI R10000 / Infinite Reality, 256 px faces") if paper is not None
        else Cell(DASH, "a reference, not a strategy of the paper" if reference else "not in the paper"),
    ), reference=reference)


def strategy_rows(result: RunResult) -> tuple[Row, ...]:
    """The strategy table: one row per strategy, then the reference rows, then the noise floor."""
    rows = [_strategy_row(s) for s in result.strategies]
    rows += [_strategy_row(s, reference=True) for s in result.reference]
    nf = result.noise_floor
    na = Cell(DASH, "not applicable to two ground-truth renders")
    rows.append(Row("noise floor", f"ground truth vs. a second seed, frames {_frames(nf.frames)}", (
        _estimate_cell(nf.psnr, 2), _value_cell(nf.psnr_pooled, 2, POOLED + " rendered twice"),
        _estimate_cell(nf.ssim, 4), _estimate_cell(nf.flip, 4),
        na, na, na, na, na), floor=True))
    return tuple(rows)


def _frames(frames: tuple[int, ...]) -> str:
    return ", ".join(str(f) for f in frames) if frames else "none"


def _ci_text(e: Estimate, digits: int, unit: str = "") -> str:
    if e.mean is None:
        return DASH
    ci = "" if e.lo is None else f" [{e.lo:.{digits}f}, {e.hi:.{digits}f}]"
    return f"{e.mean:.{digits}f}{unit}{ci}"


def best_strategy(result: RunResult) -> StrategyResult | None:
    """The strategy of highest mean PSNR (the first of equals); None where no PSNR is defined."""
    ranked = [s for s in result.strategies if s.psnr.mean is not None]
    return max(ranked, key=lambda s: s.psnr.mean) if ranked else None


def summary(result: RunResult) -> str:
    """One sentence: the best strategy by mean PSNR and whether its lead exceeds the uncertainty."""
    best = best_strategy(result)
    if best is None:
        return "No strategy has a defined PSNR on any frame."
    text = f"Best by mean PSNR: {best.name}, {_ci_text(best.psnr, 2, ' dB')}"
    beats, ties, loses, unknown = [], [], [], []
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
        if c.verdict == best.name:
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
    if unknown:
        parts.append("not compared with " + ", ".join(unknown))
    if not parts:
        parts.append("the only strategy")
    nf = result.noise_floor.psnr
    floor = ""
    if nf.mean is not None and best.psnr.hi is not None and best.psnr.hi >= (nf.lo if nf.lo is not None else nf.mean):
        floor = f" It reaches the noise floor ({_ci_text(nf, 2, ' dB')}): the ranking there is noise."
    return text + "; " + "; ".join(parts) + " (paired per-frame difference, 95% interval)." + floor


def headline_ratio(result: RunResult) -> float | None:
    """Mitsuba render time per frame over the slowest strategy's ms per frame (synthesis + readback).

    The slowest strategy makes the ratio a bound every strategy meets; None without timings.
    """
    r = result.render_ms_per_frame.mean
    ms = [s.ms_per_frame.mean for s in result.strategies if s.ms_per_frame.mean]
    if r is None or not ms:
        return None
    return r / max(ms)


def _ratio_text(result: RunResult) -> str:
    ratio = headline_ratio(result)
    if ratio is None:
        return "No render or synthesis timing was measured."
    return (f"Rendering a ground-truth frame with Mitsuba takes {_ci_text(result.render_ms_per_frame, 1, ' ms')}; "
            f"every strategy synthesises a frame at least {ratio:.1f}\u00d7 faster (synthesis + readback).")


# ---- comparisons, regions, budget, merging -------------------------------------------------

def _scored(result: RunResult) -> tuple[tuple[StrategyResult, bool], ...]:
    """Every scored row: (strategy, False) in run order, then (reference, True)."""
    return tuple((s, False) for s in result.strategies) + tuple((s, True) for s in result.reference)


@dataclass(frozen=True)
class ComparisonRow:
    """One pair of strategies: their paired PSNR difference, its outcome, and where their images differ."""

    a: str
    """First strategy."""
    b: str
    """Second strategy."""
    diff: Cell
    """Mean per-frame PSNR difference a - b (dB) with its 95% interval."""
    outcome: str
    """`harness.score.stats.Comparison.outcome`: "<name> better", "tied in practice" or "inconclusive"."""
    margin: str
    """The practical-equivalence margin, formatted."""
    differing: Cell
    """Share of all pixels of the path where the two images differ."""
    diff_differing: Cell
    """Pooled PSNR of a minus that of b over those pixels alone (dB)."""


def _diff_cell(c: Comparison) -> Cell:
    d = c.diff
    if d.mean is None:
        return Cell(DASH, "no frame where both PSNRs are defined")
    ci = "" if d.lo is None else f"[{signed(d.lo, 2)}, {signed(d.hi, 2)}]"
    return Cell(signed(d.mean, 2), f"mean over {d.n} frame(s) of PSNR({c.a}) - PSNR({c.b})", ci)


def comparison_rows(result: RunResult) -> tuple[ComparisonRow, ...]:
    """The comparisons table: one row per pair of ``result.comparisons``, with its pixel comparison."""
    pixels = {(p.a, p.b): p for p in result.pixel_comparisons}
    rows = []
    for c in result.comparisons:
        p = pixels.get((c.a, c.b))
        if p is None:
            differing = diff = Cell(DASH, "not measured by this run")
        else:
            differing = Cell(percent(p.differing_fraction, 2), "share of all pixels of the path where the two images differ")
            v = p.psnr_diff_differing
            diff = Cell(DASH, v.reason or "undefined") if v.value is None else \
                Cell(signed(v.value, 2), f"pooled PSNR of {c.a} minus {c.b}, over the differing pixels alone")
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
    rows: tuple[tuple[str, tuple[Cell, ...]], ...]
    """(region, cells in `REGION_COLUMNS` order), in `harness.score.regions.REGIONS` order."""


def _region_cells(s: StrategyResult, k: int) -> tuple[Cell, ...]:
    r = s.regions[k]
    per_frame = [x for f in s.frames for x in f.regions if x.name == r.name]
    return (Cell(percent(r.fraction), "mean share of a frame's pixels"),
            Cell(f"{r.frames}/{len(s.frames)}", "frames where the region is not empty"),
            _estimate_cell(r.psnr, 2, [x.psnr for x in per_frame]),
            _value_cell(r.psnr_pooled, 2, "PSNR of the squared error pooled over the region's pixels of every frame"),
            _estimate_cell(r.ssim, 4, [x.ssim for x in per_frame]),
            _estimate_cell(r.flip, 4, [x.flip for x in per_frame]))


def region_groups(result: RunResult) -> tuple[RegionGroup, ...]:
    """The region table: per strategy (then reference) with regions, one row per region."""
    return tuple(RegionGroup(s.name, ref, tuple((r.name, _region_cells(s, k)) for k, r in enumerate(s.regions)))
                 for s, ref in _scored(result) if s.regions)


@dataclass(frozen=True)
class BudgetRow:
    """One strategy's error budget, formatted."""

    name: str
    """Strategy name."""
    reference: bool
    """Whether it is a reference row."""
    pooled: Cell
    """The strategy's pooled PSNR."""
    cells: tuple[Cell, ...]
    """Per region (`harness.score.regions.REGIONS` order): share, and the PSNR with that region at the floor."""
    shares: tuple[BudgetShare, ...]
    """The budget's entries the cells show (classes, then the split)."""


def _share_cell(b: BudgetShare) -> Cell:
    fixed = b.psnr_if_at_floor
    if b.share is None:
        return Cell(DASH, "the strategy made no error")
    title = f"{b.region} ({REGION_TEXT.get(b.region, b.region)}): {percent(b.share)} of the squared error"
    if fixed.value is None:
        return Cell(percent(b.share), f"{title}; at the noise floor: undefined ({fixed.reason})")
    return Cell(percent(b.share), f"{title}; whole-path pooled PSNR if it were at the noise floor: "
                f"{num(fixed.value, 2)} dB ({signed(b.gain_db, 2)} dB)",
                f"\u2192 {num(fixed.value, 2)} dB ({signed(b.gain_db, 2)})")


def budget_rows(result: RunResult) -> tuple[BudgetRow, ...]:
    """The budget table: one row per strategy (then reference) that has a budget."""
    return tuple(BudgetRow(s.name, ref, _value_cell(s.budget.psnr_pooled, 2, POOLED),
                           tuple(_share_cell(b) for b in s.budget.classes + s.budget.split),
                           s.budget.classes + s.budget.split)
                 for s, ref in _scored(result) if s.budget is not None)


@dataclass(frozen=True)
class MergeRow:
    """Does merging help: one two-node strategy against the nearest node alone."""

    name: str
    """Strategy name."""
    fraction: str
    """Share of the path's pixels where a node other than the nearest supplied colour."""
    with_second: Cell
    """Pooled PSNR of the strategy over those pixels."""
    nearest_alone: Cell
    """Pooled PSNR of the nearest node alone over them."""
    diff: Cell
    """``with_second`` minus ``nearest_alone`` (dB)."""
    reading: str
    """One line: the second node helps or hurts by so much on so many pixels."""
    pooled: Cell
    """The strategy's pooled PSNR over the whole path."""
    pooled_diff: Cell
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
            Cell(signed(a - b, 2), "with the second node minus the nearest node alone") if a is not None and b is not None
            else Cell(DASH, "undefined on these pixels"),
            merge_reading(sn.fraction, sn.psnr_strategy, sn.psnr_nearest_alone), _value_cell(s.psnr_pooled, 2, POOLED),
            Cell(signed(p - ref.value, 2), "pooled PSNR minus the nearest node alone's, whole path")
            if p is not None and ref.value is not None else Cell(DASH, ref.reason or s.psnr_pooled.reason or "undefined")))
    return tuple(rows)


# ---- pictures -----------------------------------------------------------------------------

def _png_uri(rgb: np.ndarray) -> str:
    """A float image in [0, 1] (H, W, 3 or 4) as a PNG data URI; NaN shows as black."""
    # The same 8-bit codes and encoder as --save-images' PNGs (`ibr.display.quantize` rounds).
    return png_data_uri(encode_png(quantize(np.nan_to_num(np.asarray(rgb, dtype=np.float64)))))


def _picture(rgb: np.ndarray, caption: str) -> Picture:
    w = int(rgb.shape[1])
    small = w <= PIXELATED_MAX_WIDTH
    return Picture(_png_uri(rgb), caption, max(2, PIXELATED_MAX_WIDTH // w) * w if small else w, small)


def tear_overlay(image: np.ndarray, tear: np.ndarray) -> np.ndarray:
    """The image dimmed, with tear pixels in solid red."""
    return np.where(np.asarray(tear, dtype=bool)[..., None], NODE_COLOURS[0], 0.35 * np.asarray(image))


def contribution_image(contributions: np.ndarray) -> np.ndarray:
    """Node weights as colour: slot k's weight times `NODE_COLOURS`[k], summed and clipped."""
    w = np.nan_to_num(np.asarray(contributions, dtype=np.float64))
    n = w.shape[2]
    if n > len(NODE_COLOURS):
        raise ValueError(f"contribution images show at most {len(NODE_COLOURS)} nodes, got {n}; "
                         "pass fewer nodes per view")
    return np.clip(w @ NODE_COLOURS[:n], 0.0, 1.0)


def _strategy_pictures(s: StrategyImages) -> tuple[Picture, ...]:
    legend = ", ".join(f"node {k} {NODE_COLOUR_NAMES[i]}" for i, k in enumerate(s.nodes))
    flip = colormaps["magma"](np.clip(np.nan_to_num(s.error), 0.0, 1.0))[..., :3]
    tear_pct = 100.0 * float(np.mean(s.tear)) if s.tear.size else 0.0
    return (
        _picture(s.image, "synthesized"),
        _picture(flip, f"FLIP, mean {float(np.mean(s.error)):.4f}"),
        _picture(tear_overlay(s.image, s.tear), f"tears (red), {tear_pct:.2f} % of frame"),
        _picture(contribution_image(s.contributions), legend or "no nodes"),
    )


def region_image(regions: Regions) -> np.ndarray:
    """A frame's classes in `REGION_COLOURS`, edge pixels hatched: a checkerboard of `EDGE_HATCH`, (H, W, 3)."""
    colours = np.array([REGION_COLOURS[c] for c in CLASSES])
    label = np.asarray(regions.label, dtype=np.intp)
    image = colours[label]
    ii, jj = np.indices(label.shape)
    image[np.asarray(regions.edges, dtype=bool) & ((ii + jj) % 2 == 0)] = EDGE_HATCH
    return image


def _css(rgb) -> str:
    r, g, b = (round(255 * c) for c in rgb)
    return f"rgb({r}, {g}, {b})"


EDGE_SWATCH = "repeating-conic-gradient(rgb(20, 20, 20) 0 25%, rgb(235, 235, 235) 0 50%) 0 0 / 6px 6px"
"""CSS of the edges' swatch in a region legend: the region map's checkerboard."""


def region_legend(regions: Regions) -> tuple[LegendItem, ...]:
    """The legend of `region_image`: the four classes and the edges, each with its share of the frame."""
    items = [LegendItem(c, _css(REGION_COLOURS[c]), percent(float(np.mean(regions.mask(c)))), REGION_TEXT[c])
             for c in CLASSES]
    items.append(LegendItem("edges", EDGE_SWATCH, f"{percent(float(np.mean(regions.edges)))}, hatched over the class",
                            REGION_TEXT["edges"]))
    return tuple(items)


def _frame_psnr(result: RunResult | None, name: str, frame: int) -> str:
    s = next((s for s in result.strategies if s.name == name), None) if result is not None else None
    if s is None or not 0 <= frame < len(s.frames):
        return ""
    v = s.frames[frame].psnr
    return f"{num(v.value, 2)} dB" if v.value is not None else f"PSNR {DASH} ({v.reason})"


def strip_view(strip: Strip, result: RunResult | None = None) -> StripView:
    """Pictures for one strip (``result``, if given, adds each strategy's PSNR on the frame)."""
    regions = strip.regions
    return StripView(
        strip.frame, strip.reason, _picture(strip.truth, "ground truth"),
        None if regions is None else _picture(region_image(regions), "regions"),
        () if regions is None else region_legend(regions),
        tuple((s.name, _frame_psnr(result, s.name, strip.frame), _strategy_pictures(s)) for s in strip.strategies))


def _as_float(v: Value) -> float:
    return math.nan if v.value is None else v.value


def curves_figure(result: RunResult) -> str:
    """PSNR, SSIM, FLIP and tear coverage per frame, one line per strategy (data URI)."""
    fig = Figure(figsize=(11, 7), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    panels = (("psnr", "PSNR (dB) \u2191", 1.0), ("ssim", "SSIM \u2191", 1.0),
              ("flip", "FLIP \u2193", 1.0), ("tear_coverage", "tear coverage (%) \u2193", 100.0))
    colours = colormaps["tab10"].colors
    for ax, (metric, label, scale) in zip(axes.flat, panels):
        for i, s in enumerate(result.strategies):
            y = [scale * _as_float(getattr(f, metric)) for f in s.frames]
            ax.plot(range(len(y)), y, marker="o", ms=3, lw=1.6, color=colours[i % 10], label=s.name)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    nf = result.noise_floor.psnr
    if nf.mean is not None:
        ax = axes[0, 0]
        if nf.lo is not None:
            ax.axhspan(nf.lo, nf.hi, color="0.6", alpha=0.35, lw=0, label="noise floor (95%)")
        ax.axhline(nf.mean, color="0.35", lw=1, ls=":", label=None if nf.lo is not None else "noise floor")
    tears = axes[1, 1]
    for j, (node, values) in enumerate(zip(result.single_node_nodes, result.single_node_tears)):
        tears.plot(range(len(values)), [100.0 * _as_float(v) for v in values], ls="--", lw=1.2,
                   color=str(0.15 + 0.5 * j / max(1, len(result.single_node_nodes))),
                   label=f"node {node} alone")
    for ax in axes[1]:
        ax.set_xlabel("frame")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    # one legend for the strategies above all panels, so no line hides behind it
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside upper center",
               ncols=min(4, len(result.strategies) + 1), fontsize=9, frameon=False)
    if result.single_node_nodes:
        alone = [(h, lab) for h, lab in zip(*tears.get_legend_handles_labels()) if lab.endswith(" alone")]
        tears.legend(*zip(*alone), fontsize=8, loc="best")
    return figure_uri(fig)


def _bar_text_colour(rgb) -> str:
    return "white" if 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2] < 0.55 else "black"


def _stacked_shares(ax, rows: list[StrategyResult], parts: tuple[str, ...], attr: str) -> None:
    """Stacked horizontal bars of ``rows``' budget shares over ``parts`` (the budget's ``attr``), in %."""
    y = np.arange(len(rows))
    left = np.zeros(len(rows))
    for k, region in enumerate(parts):
        w = np.array([100.0 * (getattr(s.budget, attr)[k].share or 0.0) for s in rows])
        ax.barh(y, w, left=left, color=REGION_COLOURS[region], edgecolor="white", lw=0.6, label=region)
        for yi, x0, wi in zip(y, left, w):
            if wi >= 7.0:
                ax.text(x0 + wi / 2, yi, f"{wi:.0f}%", ha="center", va="center", fontsize=8,
                        color=_bar_text_colour(REGION_COLOURS[region]))
        left += w
    ax.set_xlim(0, 100)
    ax.set_xlabel("share of the squared error (%)")
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncols=len(parts), fontsize=8, frameon=False,
              handlelength=1.2, columnspacing=1.0)


def budget_figure(result: RunResult) -> str | None:
    """Each strategy's (and reference's) share of the squared error per region, stacked bars (data URI).

    Left the four classes, right the edge/interior split; None where no row has a budget.
    """
    rows = [(s, ref) for s, ref in _scored(result) if s.budget is not None]
    if not rows:
        return None
    fig = Figure(figsize=(10, 1.4 + 0.42 * len(rows)), layout="constrained")
    left, right = fig.subplots(1, 2, sharey=True, width_ratios=(2, 1))
    _stacked_shares(left, [s for s, _ in rows], CLASSES, "classes")
    _stacked_shares(right, [s for s, _ in rows], SPLIT, "split")
    left.set_yticks(np.arange(len(rows)), [f"{s.name} (reference)" if ref else s.name for s, ref in rows])
    left.invert_yaxis()
    return figure_uri(fig)


AXIS_NAMES = ("x", "y", "z")
"""Names of the scene axes, for the top view."""


FLAT_SPREAD = 1e-6
"""An axis whose spread is at most this fraction of the largest counts as flat in `top_view_axes`."""


def top_view_axes(points: np.ndarray) -> tuple[int, int]:
    """The two axes of ``points`` (N, 3) with the largest spread (max - min), in axis order.

    The built-in scenes have +y up, so for a path that moves mostly horizontally this is (x, z), a
    top view; a path that climbs more than it moves sideways is drawn in the plane it spans. A spread
    under `FLAT_SPREAD` of the largest counts as none (rounding in interpolated eyes), and equal
    spreads prefer x, then z, then y: a straight level path is drawn from above.
    """
    spread = np.ptp(np.asarray(points, dtype=np.float64).reshape(-1, 3), axis=0)
    spread = np.where(spread <= FLAT_SPREAD * spread.max(), 0.0, spread)
    ranked = sorted(range(3), key=lambda k: (-spread[k], (0, 2, 1).index(k)))
    a, b = sorted(ranked[:2])
    return a, b


def _top_view_points(result: RunResult) -> tuple[np.ndarray, np.ndarray]:
    """The eyes (frames, 3) and node centres (nodes, 3) of ``result``."""
    return (np.asarray(result.eyes, dtype=np.float64).reshape(-1, 3),
            np.asarray([n.center for n in result.nodes], dtype=np.float64).reshape(-1, 3))


def top_view_plane(result: RunResult) -> tuple[int, int] | None:
    """The top view's two axes (`top_view_axes` of eyes and nodes); None without either."""
    eyes, centers = _top_view_points(result)
    if not len(eyes) and not len(centers):
        return None
    return top_view_axes(np.concatenate([eyes, centers]))


def top_view_figure(result: RunResult) -> str | None:
    """Nodes and the path's eyes seen along the axis of least spread, eyes coloured by PSNR (data URI).

    The colour is the per-frame PSNR of `best_strategy`; None where the run has no eyes and no nodes.
    """
    plane = top_view_plane(result)
    if plane is None:
        return None
    (eyes, centers), (a, b) = _top_view_points(result), plane
    fig = Figure(figsize=(6, 4.4), layout="constrained")
    ax = fig.subplots()
    best = best_strategy(result)
    psnr = np.array([_as_float(f.psnr) for f in best.frames]) if best is not None else np.array([])
    if len(eyes):
        ax.plot(eyes[:, a], eyes[:, b], color="0.65", lw=1.0, zorder=1)
        if len(psnr) == len(eyes) and np.isfinite(psnr).any():
            dots = ax.scatter(eyes[:, a], eyes[:, b], c=psnr, cmap="viridis", s=30, zorder=2, edgecolors="0.3",
                              linewidths=0.4)
            fig.colorbar(dots, ax=ax, label=f"PSNR of {best.name} (dB)", shrink=0.85)
        else:
            ax.scatter(eyes[:, a], eyes[:, b], color="0.4", s=30, zorder=2)
    ax.scatter(centers[:, a], centers[:, b], marker="^", s=110, color="white", edgecolors="black", lw=1.4,
               zorder=3, label="node centre")
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.12)
    ax.set_xlabel(AXIS_NAMES[a])
    ax.set_ylabel(AXIS_NAMES[b])
    if (a, b) == (0, 2):
        ax.invert_yaxis()  # x right and z down: seen from +y, the built-in scenes' up
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    place_labels(ax, [(c[a], c[b]) for c in centers], [f"node {n.index}" for n in result.nodes], fontsize=9,
                 fontweight="bold")
    if len(eyes):
        labels = {st.frame: f"f{st.frame}" for st in result.strips if 0 <= st.frame < len(eyes)}
        labels[0] = f"{labels[0]} (start)" if 0 in labels else "start"
        place_labels(ax, [(eyes[i, a], eyes[i, b]) for i in sorted(labels)], [labels[i] for i in sorted(labels)],
                     fontsize=7, color="0.3")
    return figure_uri(fig)


def face_tiles(size: int) -> dict[int, tuple[int, int]]:
    """Where each face lies in `ibr.cubemap.unfold`'s cross of ``size`` px faces: face -> (top row, left column)."""
    cross = unfold(np.arange(6, dtype=np.float64).reshape(6, 1, 1))  # one pixel per face: its index
    return {int(cross[r, c]): (r * size, c * size) for r, c in zip(*np.nonzero(np.isfinite(cross)))}


SKIPPED_HATCH = "////"
"""Hatching of a face that was not rendered (no frame of the path sees it) in the node figures."""


def _label_faces(ax, node: NodeSummary, size: int) -> None:
    """Each face's name (+X .. -Z) on an unfolded cube map; skipped faces hatched and marked so."""
    for f, (r, c) in face_tiles(size).items():
        skipped = not node.faces[f]
        if skipped:
            ax.add_patch(Rectangle((c - 0.5, r - 0.5), size, size, facecolor="0.55", edgecolor="0.85",
                                   hatch=SKIPPED_HATCH, lw=0.0))
        ax.text(c + size / 2 - 0.5, r + size / 2 - 0.5, FACE_NAMES[f] + ("\nskipped" if skipped else ""),
                ha="center", va="center", fontsize=8, color="black", fontweight="bold",
                bbox=dict(boxstyle="round,pad=0.15", facecolor="white", alpha=0.7, lw=0))


def _wireframe_panel(ax, node: NodeSummary, size: int) -> None:
    """The face of ``node.wireframe`` with its triangles drawn over it (tears in red)."""
    w = node.wireframe
    ax.set_xticks([])
    ax.set_yticks([])
    if w is None:
        ax.set_title("no triangles", fontsize=10)
        ax.set_axis_off()
        return
    r, c = face_tiles(size)[w.face]
    ax.imshow(np.clip(np.nan_to_num(node.color_image[r:r + size, c:c + size]), 0, 1), interpolation="nearest")
    x, y = w.points[:, 0], w.points[:, 1]
    for tear, colour, lw in ((False, "white", 0.3), (True, "red", 0.5)):
        tris = w.triangles[w.tear == tear]
        if len(tris):
            ax.triplot(x, y, tris, color=colour, lw=lw, alpha=0.8)
    ax.set_xlim(-0.5, size - 0.5)
    ax.set_ylim(size - 0.5, -0.5)
    ax.set_title(f"{FACE_NAMES[w.face]}: {len(w.triangles):,} triangles (red: tears)", fontsize=10)


def node_figure(node: NodeSummary) -> str:
    """The unfolded colour cube map and its |N.V| map, faces named (skipped ones marked), with a colour bar;
    then the face with the most triangles under its wireframe (data URI)."""
    size = node.color_image.shape[0] // 3
    fig = Figure(figsize=(13, 3.3), layout="constrained")
    left, right, wire = fig.subplots(1, 3, width_ratios=(4, 4, 3))
    left.imshow(np.clip(np.nan_to_num(node.color_image), 0, 1), interpolation="nearest")
    left.set_title("colour", fontsize=10)
    cmap = colormaps["viridis"].with_extremes(bad="black")
    im = right.imshow(np.ma.masked_invalid(node.quality_image), cmap=cmap, vmin=0.0, vmax=1.0,
                      interpolation="nearest")
    right.set_title("triangle quality |N\u00b7V| (black: empty)", fontsize=10)
    for ax in (left, right):
        ax.set_xticks([])
        ax.set_yticks([])
        _label_faces(ax, node, size)
    fig.colorbar(im, ax=right, shrink=0.9, label="|N\u00b7V|")
    _wireframe_panel(wire, node, size)
    return figure_uri(fig)


def tradeoff_figure(result: RunResult) -> str:
    """ms per frame against mean PSNR per strategy, with 95% error bars (data URI)."""
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.subplots()
    colours = colormaps["tab10"].colors
    labelled = []
    for i, s in enumerate(result.strategies):
        x, y = s.ms_per_frame, s.psnr
        if x.mean is None or y.mean is None:
            continue
        xerr = None if x.lo is None else [[x.mean - x.lo], [x.hi - x.mean]]
        yerr = None if y.lo is None else [[y.mean - y.lo], [y.hi - y.mean]]
        ax.errorbar([x.mean], [y.mean], xerr=xerr, yerr=yerr, fmt="o", capsize=3,
                    color=colours[i % 10], label=s.name)
        labelled.append(((x.mean, y.mean), s.name))
    for s in result.reference:
        if s.ms_per_frame.mean is not None and s.psnr.mean is not None:
            ax.plot([s.ms_per_frame.mean], [s.psnr.mean], marker="D", ms=6, color="0.45", ls="none",
                    label=f"{s.name} (reference)")
    nf = result.noise_floor.psnr
    if nf.mean is not None:
        ax.axhline(nf.mean, color="0.4", ls=":", lw=1, label="noise floor")
    ax.set_xlabel("ms per frame (synthesis + readback) \u2190 faster")
    ax.set_ylabel("mean PSNR (dB) \u2191")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if labelled:
        place_labels(ax, *zip(*labelled), fontsize=8)
    return figure_uri(fig)


def _frame_table(s: StrategyResult) -> tuple[tuple[Cell, ...], ...]:
    def v(x: Value, digits: int, scale: float = 1.0) -> Cell:
        return Cell(num(x.value, digits, scale=scale), x.reason or "")
    return tuple((Cell(str(i)), v(f.psnr, 2), v(f.ssim, 4), v(f.flip, 4), v(f.tear_coverage, 2, 100.0),
                  v(f.psnr_geometry, 2), v(f.ssim_geometry, 4), v(f.flip_geometry, 4),
                  Cell(num(f.ms_total, 2), "" if math.isfinite(f.ms_total) else "not in the timed subset"),
                  Cell(num(f.ms_synthesis, 2), "" if math.isfinite(f.ms_synthesis) else "not in the timed subset"))
                 for i, f in enumerate(s.frames))


def provenance_items(result: RunResult) -> tuple[tuple[str, str], ...]:
    """Every field of the run's `Provenance`, as (name, text)."""
    p = result.provenance
    return tuple((f.name, DASH if getattr(p, f.name) is None else str(getattr(p, f.name))) for f in fields(p))


# ---- documents ----------------------------------------------------------------------------

_HTML = ENV.from_string("""{% extends "page.html" %}
{% block title %}{{ r.scene }} / {{ r.path }} — ibr-harness report{% endblock %}
{% block style %}
p.summary { font-size: 1.08em; background: #eef3fa; border-left: 4px solid #3b6db3; padding: 0.6em 0.9em; }
td.name, th.name { text-align: left; }
td.name { font-family: ui-monospace, "DejaVu Sans Mono", monospace; font-size: 0.92em; }
td.src { text-align: left; color: #666; font-size: 0.85em; max-width: 18em; }
tr.floor td { background: #f6f6f3; font-style: italic; }
tr.ref td { background: #f2f6fb; }
tr.ref:not(.ref + .ref) td, tr.floor td, tr.group td { border-top: 2px solid #d4d4cf; }
tr.split td { border-top: 2px dashed #c4c4be; }
th.region { white-space: nowrap; }
span.badge { font: 600 0.72em system-ui, sans-serif; color: #3b6db3; border: 1px solid #9db6dc;
             border-radius: 3px; padding: 0 0.3em; margin-left: 0.4em; vertical-align: 0.1em; }
td.reading { text-align: left; min-width: 16em; }
td.region { text-align: left; }
span.reason { font-weight: normal; color: #555; }
ul.legend { list-style: none; padding: 0; margin: 0.2em 0 0 0.3em; font-size: 0.8em; line-height: 1.7; }
ul.legend li { white-space: nowrap; }
span.swatch { display: inline-block; width: 1.1em; height: 1.1em; vertical-align: -0.2em; margin-right: 0.35em;
              border: 1px solid #888; }
div.strip-row h4 span { display: block; color: #555; font-size: 0.92em; }
span.ci { color: #888; font-size: 0.8em; display: block; white-space: nowrap; }
span[title] { cursor: help; }
figure { display: inline-block; margin: 0 0.5em 0.6em 0; vertical-align: top; }
figcaption { font-size: 0.78em; color: #555; line-height: 1.25; margin-top: 0.15em; }
img.px { image-rendering: pixelated; }
img { border: 1px solid #ddd; background: #000; }
img.plot { background: #fff; border: none; max-width: 100%; }
div.strip-row { display: flex; flex-wrap: wrap; align-items: flex-start; gap: 0.2em; }
div.strip-row h4 { width: 13em; overflow-wrap: anywhere; flex: none; margin: 0.4em 0; font: 0.9em ui-monospace, monospace; }
details { margin: 0.6em 0; }
.muted { color: #666; }
nav.toc { background: #f4f4f1; border: 1px solid #e4e4e0; padding: 0.5em 1em; display: inline-block; }
nav.toc ol { margin: 0.2em 0; padding-left: 1.6em; }
nav.toc ol.sub { font-size: 0.88em; columns: 2; }
div.compare { position: relative; line-height: 0; flex: none; margin: 0 0.5em 0.6em 0; }
div.compare div.over { position: absolute; top: 0; left: 0; bottom: 0; width: 50%; overflow: hidden;
                       border-right: 2px solid #fff; box-shadow: 1px 0 0 #000; }
div.compare div.over img { max-width: none; }
div.compare input[type=range] { position: absolute; left: 0; right: 0; bottom: 4px; width: 100%; margin: 0; }
label.compare-with { align-self: center; font-size: 0.85em; margin-left: 0.6em; }
{% endblock %}
{% block body %}
<h1>{{ r.scene }} <span class="muted">/</span> {{ r.path }}</h1>
<p class="muted">{{ r.frames }} frames, {{ r.strategies|length }} strategies,
{{ r.provenance.resolution[0] }}&times;{{ r.provenance.resolution[1] }} px, faces {{ r.provenance.face_resolution }} px,
{{ r.provenance.spp }} spp ground truth.</p>
<p class="summary">{{ summary }}</p>
{% macro h2(key) %}<h2 id="{{ key }}">{{ section_number[key] }}. {{ section_title[key] }}</h2>{% endmacro %}
<nav class="toc" aria-label="contents"><b>Contents</b>
<ol>
{% for key, title in sections %}
<li><a href="#{{ key }}">{{ title }}</a>{% if key == "pictures" and strips %}
<ol class="sub">{% for st in strips %}<li><a href="#frame-{{ st.frame }}">frame {{ st.frame }}</a>{% if st.reason %} <span class="muted">{{ st.reason }}</span>{% endif %}</li>{% endfor %}</ol>
{% elif key == "triangles" and nodes %}
<ol class="sub">{% for n in nodes %}<li><a href="#node-{{ n.summary.index }}">node {{ n.summary.index }}</a></li>{% endfor %}</ol>
{% endif %}</li>
{% endfor %}
</ol></nav>

{{ h2("strategies") }}
<table>
<tr><th class="name">strategy</th><th class="name">source</th>{% for c in columns %}<th>{{ c }}</th>{% endfor %}</tr>
{% for row in rows %}
<tr{% if row.floor %} class="floor"{% elif row.reference %} class="ref"{% endif %}><td class="name">{{ row.name }}{% if row.reference %}<span class="badge" title="scored like the strategies, not held to baselines">reference</span>{% endif %}</td><td class="src">{{ row.source }}</td>
{% for c in row.cells %}<td><span title="{{ c.title }}">{{ c.text }}</span>{% if c.ci %}<span class="ci">{{ c.ci }}</span>{% endif %}</td>{% endfor %}
</tr>
{% endfor %}
</table>
<p class="muted">Means over frames with their 95% interval (range-respecting). PSNR pooled: the PSNR of the
squared error pooled over every pixel of every frame (a frame with a large error weighs as much as its
pixels, not as one dB value). The <span class="badge">reference</span> row is the nearest node alone with
gap fill: what merging has to beat, not a strategy. Tears: the share of ground-truth geometry pixels that
no node covered with real geometry. Paper fps: SGI R10000 / Infinite Reality at 256 px faces; ours is this
machine. Hover a number for how many frames entered it, or why it is undefined.</p>

{{ h2("comparisons") }}
{% if comparisons %}
<table>
<tr><th class="name">a</th><th class="name">b</th><th>PSNR a &minus; b (dB)</th><th class="name">outcome</th><th>margin</th><th>pixels that differ</th><th>PSNR a &minus; b there (dB)</th></tr>
{% for c in comparisons %}
<tr><td class="name">{{ c.a }}</td><td class="name">{{ c.b }}</td>
<td><span title="{{ c.diff.title }}">{{ c.diff.text }}</span>{% if c.diff.ci %}<span class="ci">{{ c.diff.ci }}</span>{% endif %}</td>
<td class="reading">{{ c.outcome }}</td><td>{{ c.margin }}</td>
<td><span title="{{ c.differing.title }}">{{ c.differing.text }}</span></td>
<td><span title="{{ c.diff_differing.title }}">{{ c.diff_differing.text }}</span></td></tr>
{% endfor %}
</table>
<p class="muted">Paired per-frame PSNR difference with its 95% interval. A strategy is better where the interval
excludes zero and the mean exceeds the margin; "tied in practice" where the whole interval lies within the
margin; otherwise inconclusive. Most pixels of two strategies are often bit-identical, so the last two columns
say where they differ at all and by how much there.</p>
{% else %}
<p class="muted">Only one strategy: nothing to compare.</p>
{% endif %}

{{ h2("regions") }}
{% if region_groups %}
<table>
<tr><th class="name">strategy</th><th class="name">region</th>{% for c in region_columns %}<th>{{ c }}</th>{% endfor %}</tr>
{% for g in region_groups %}
{% for region, cells in g.rows %}
<tr class="{{ 'group' if loop.first else ('split' if region == split_first else '') }}{{ ' ref' if g.reference else '' }}">
{% if loop.first %}<td class="name" rowspan="{{ g.rows|length }}">{{ g.name }}{% if g.reference %}<span class="badge">reference</span>{% endif %}</td>{% endif %}
<td class="region"><span title="{{ region_text[region] }}"><span class="swatch" style="background: {{ region_css[region] }}"></span>{{ region }}</span></td>
{% for c in cells %}<td><span title="{{ c.title }}">{{ c.text }}</span>{% if c.ci %}<span class="ci">{{ c.ci }}</span>{% endif %}</td>{% endfor %}
</tr>
{% endfor %}
{% endfor %}
</table>
<p class="muted">Regions come from geometry alone, the same for every strategy: <b>background</b> the truth sees
no geometry; <b>unseen</b> geometry none of the frame's nodes sees (disocclusion); <b>seen_one</b> / <b>seen_many</b>
geometry one / several of them see. Orthogonally, <b>edges</b> lie within 1 px of a depth, normal or silhouette
discontinuity; the rest is <b>interior</b>. Fraction: mean share of a frame's pixels; frames: frames where the
region is not empty (an empty region counts for nothing in a frame: a dash, with the reason on hover).</p>
{% else %}
<p class="muted">This run measured no regions.</p>
{% endif %}

{{ h2("budget") }}
{% if budget_rows %}
<img class="plot" src="{{ budget_chart }}" alt="error budget: share of the squared error per region">
<table>
<tr><th class="name">strategy</th><th>PSNR pooled (dB)</th>{% for region in regions %}<th class="region"><span class="swatch" style="background: {{ region_css[region] }}"></span>{{ region }}</th>{% endfor %}</tr>
{% for b in budget_rows %}
<tr{% if b.reference %} class="ref"{% endif %}><td class="name">{{ b.name }}{% if b.reference %}<span class="badge">reference</span>{% endif %}</td>
<td><span title="{{ b.pooled.title }}">{{ b.pooled.text }}</span></td>
{% for c in b.cells %}<td><span title="{{ c.title }}">{{ c.text }}</span>{% if c.ci %}<span class="ci">{{ c.ci }}</span>{% endif %}</td>{% endfor %}
</tr>
{% endfor %}
</table>
<p class="muted">Each region's share of the strategy's squared error over the whole path (the four classes sum
to 100 %, and so do edges and interior), and below it the whole-path pooled PSNR if that region's error were the
noise floor's ({{ floor_pooled }}), with the gain in dB: what fixing the region would buy.</p>
{% else %}
<p class="muted">This run measured no error budget.</p>
{% endif %}

{{ h2("merging") }}
{% if merge_rows %}
<table>
<tr><th class="name">strategy</th><th>second node's pixels</th><th>PSNR with it (dB)</th><th>nearest node alone (dB)</th><th>difference (dB)</th><th class="name">reading</th><th>PSNR pooled, whole path</th><th>vs. nearest node alone</th></tr>
{% for m in merge_rows %}
<tr><td class="name">{{ m.name }}</td><td>{{ m.fraction }}</td>
{% for c in (m.with_second, m.nearest_alone, m.diff) %}<td><span title="{{ c.title }}">{{ c.text }}</span></td>{% endfor %}
<td class="reading">{{ m.reading }}</td>
{% for c in (m.pooled, m.pooled_diff) %}<td><span title="{{ c.title }}">{{ c.text }}</span></td>{% endfor %}</tr>
{% endfor %}
</table>
<p class="muted">Over the pixels where a node other than the nearest supplied colour, the pooled PSNR of the
strategy against that of the nearest node alone (gap fill on) on the same pixels; the last two columns compare
the whole path with the reference row.</p>
{% else %}
<p class="muted">No strategy of this run drew a second node.</p>
{% endif %}

{{ h2("curves") }}
<img class="plot" src="{{ curves }}" alt="metric curves">
<p class="muted">Dashed: each node's tear coverage alone; the gap between a dashed line and the strategies
is what merging filled. Grey band: the noise floor of PSNR.</p>
<details><summary>Per-frame numbers</summary>
{% for s, table in frame_tables %}
<h3>{{ s }}</h3>
<table>
<tr><th>frame</th><th>PSNR</th><th>SSIM</th><th>FLIP</th><th>tears %</th><th>PSNR geom.</th><th>SSIM geom.</th><th>FLIP geom.</th><th>ms</th><th>ms synth.</th></tr>
{% for line in table %}
<tr>{% for c in line %}<td><span title="{{ c.title }}">{{ c.text }}</span></td>{% endfor %}</tr>
{% endfor %}
</table>
{% endfor %}
</details>

{{ h2("top-view") }}
{% if top_view %}
<img class="plot" src="{{ top_view }}" alt="top view of the nodes and the path">
<p class="muted">Node centres (triangles) and the eye of every frame (dots, coloured by the per-frame PSNR of the
best strategy by mean PSNR; f<i>n</i>: the pictured frames), projected onto the two scene axes along which eyes
and nodes spread most: here {{ top_plane }}. The built-in scenes have +y up, so for a path that moves mostly
sideways this is the view from above (x to the right, z down); a path that climbs more than it moves sideways
is drawn in the vertical plane it spans.</p>
{% else %}
<p class="muted">This run recorded no eye positions or nodes.</p>
{% endif %}

{{ h2("pictures") }}
{% macro fig(p, alt, id="") %}<figure style="width: {{ p.width }}px"><img class="{{ 'px' if p.pixelated else '' }}" width="{{ p.width }}" src="{{ p.uri }}" alt="{{ alt }}"{% if id %} id="{{ id }}"{% endif %}><figcaption>{{ p.caption }}</figcaption></figure>{% endmacro %}
<p class="muted">The first, middle and last frames and the frames of lowest mean PSNR across strategies, each
labelled with why it is pictured. Next to the ground truth, the frame's region map; below, each strategy's
synthesis, FLIP error map, tears and node contributions.</p>
{% for st in strips %}
<h3 id="frame-{{ st.frame }}">Frame {{ st.frame }}{% if st.reason %} <span class="reason">&mdash; {{ st.reason }}</span>{% endif %}</h3>
<div class="strip-row"><h4>ground truth</h4>
{{ fig(st.truth, "ground truth") }}
{% if st.regions %}{{ fig(st.regions, "region map of frame " ~ st.frame) }}
<ul class="legend">{% for item in st.legend %}<li title="{{ item.title }}"><span class="swatch" style="background: {{ item.css }}"></span>{{ item.name }} <span class="muted">{{ item.text }}</span></li>{% endfor %}</ul>{% endif %}
</div>
{% if st.rows %}
{% set synth = st.rows[0][2][0] %}
<div class="strip-row"><h4>truth | synthesis<span>drag the slider</span></h4>
<div class="compare" id="compare-{{ st.frame }}" style="width: {{ synth.width }}px">
<img class="under {{ 'px' if synth.pixelated else '' }}" width="{{ synth.width }}" src="{{ synth.uri }}" alt="synthesis under the slider">
<div class="over"><img class="{{ 'px' if st.truth.pixelated else '' }}" width="{{ st.truth.width }}" src="{{ st.truth.uri }}" alt="ground truth over the slider"></div>
<input type="range" min="0" max="100" value="50" aria-label="share of the ground truth shown, from the left">
</div>
<label class="compare-with">synthesis of <select data-compare="compare-{{ st.frame }}">{% for name, psnr, pics in st.rows %}<option value="{{ synth_id(st.frame, name) }}">{{ name }}</option>{% endfor %}</select></label>
</div>
{% endif %}
{% for name, psnr, pics in st.rows %}
<div class="strip-row"><h4>{{ name }}{% if psnr %}<span>{{ psnr }}</span>{% endif %}</h4>
{% for p in pics %}{{ fig(p, name ~ ": " ~ p.caption, synth_id(st.frame, name) if loop.first else "") }}
{% endfor %}</div>
{% endfor %}
{% else %}
<p class="muted">No picture strips in this run.</p>
{% endfor %}

{{ h2("triangles") }}
{% for n in nodes %}
<h3 id="node-{{ n.summary.index }}">Node {{ n.summary.index }} at ({{ n.summary.center|map('round', 3)|join(', ') }})</h3>
<img class="plot" src="{{ n.figure }}" alt="node {{ n.summary.index }} triangle quality">
<p>{{ "{:,}".format(n.summary.triangles) }} triangles, {{ "{:,}".format(n.summary.tear_triangles) }} tear triangles,
measured reprojection error up to {{ "%.3f"|format(n.summary.error_px_max) }} px,
triangulated in {{ "%.2f"|format(n.summary.seconds) }} s.</p>
{% else %}
<p class="muted">No node summaries in this run.</p>
{% endfor %}
<p class="muted">|N&middot;V| is the cosine between a triangle's normal and the direction from the node centre:
near 1 the triangle faces the node and its texels are sharp; near 0 it is seen edge-on, stretched, and a
merge should prefer another node there.</p>

{{ h2("contributions") }}
<p>The last picture of each strategy's row shows how much each node contributed to every pixel:
the weight of the first node used is drawn in red, the second in green, the third in blue (a fourth in
yellow), so mixed colours are blends. Mesh layering and binary merge pick one node per pixel and show
pure colours with hard borders; the blending strategies show gradients where two nodes overlap.
Black pixels got no real geometry from any node (compare the tear mask).</p>

{{ h2("noise-floor") }}
<p>Ground truth against a second ground-truth render with another seed (frames {{ floor_frames }}):
PSNR {{ floor.psnr }} (pooled {{ floor_pooled }}), SSIM {{ floor.ssim }}, FLIP {{ floor.flip }}.
No strategy can be measured more precisely than this: differences in PSNR near this value are
Monte Carlo noise of the reference, not differences between strategies.</p>

{{ h2("run-time") }}
<img class="plot" src="{{ tradeoff }}" alt="run time against error">
<p>{{ ratio }}</p>
<table>
<tr><th class="name">strategy</th><th>ms / frame</th><th>render / synthesis</th></tr>
{% for name, ms, x in speedups %}<tr><td class="name">{{ name }}</td><td>{{ ms }}</td><td>{{ x }}</td></tr>
{% endfor %}
<tr class="floor"><td class="name">Mitsuba render</td><td>{{ render_ms }}</td><td>1&times;</td></tr>
</table>

{{ h2("provenance") }}
<table>
{% for k, v in provenance %}<tr><th class="name">{{ k }}</th><td class="name">{{ v }}</td></tr>
{% endfor %}
<tr><th class="name">uploads</th><td class="name">{{ r.uploads }}</td></tr>
</table>
<p class="muted">uploads: node uploads to the GPU along the path (a path that keeps its nodes uploads each once).</p>
<script>
// Comparison sliders (section Pictures): the range sets how much of the truth, from the left, covers the
// synthesis; the select puts another strategy's synthesis (an image of the strip, by id) under it.
document.addEventListener("input", function (e) {
  var box = e.target.closest("div.compare");
  if (box && e.target.type === "range") box.querySelector("div.over").style.width = e.target.value + "%";
});
document.addEventListener("change", function (e) {
  var id = e.target.dataset ? e.target.dataset.compare : null;
  if (id) document.getElementById(id).querySelector("img.under").src = document.getElementById(e.target.value).src;
});
</script>
{% endblock %}
""")


@dataclass(frozen=True)
class _FloorText:
    """The noise floor's numbers, formatted."""

    psnr: str
    """PSNR with interval."""
    ssim: str
    """SSIM with interval."""
    flip: str
    """FLIP with interval."""


def _speedups(result: RunResult) -> tuple[tuple[str, str, str], ...]:
    r = result.render_ms_per_frame.mean
    out = []
    for s in result.strategies:
        ms = s.ms_per_frame.mean
        x = DASH if r is None or not ms else f"{r / ms:.1f}\u00d7"
        out.append((s.name, num(ms, 2), x))
    return tuple(out)


def _new_sections(result: RunResult) -> dict:
    """The template's values for the comparisons, regions, budget, merging and top-view sections."""
    nf = result.noise_floor.psnr_pooled
    return dict(
        comparisons=comparison_rows(result), region_groups=region_groups(result), region_columns=REGION_COLUMNS,
        regions=REGIONS, split_first=SPLIT[0], region_text=REGION_TEXT,
        region_css={k: _css(v) for k, v in REGION_COLOURS.items()},
        budget_rows=budget_rows(result), budget_chart=budget_figure(result), merge_rows=merge_rows(result),
        floor_pooled=f"{num(nf.value, 2)} dB" if nf.value is not None else f"{DASH} ({nf.reason})",
        top_view=top_view_figure(result),
        top_plane=DASH if (plane := top_view_plane(result)) is None else " and ".join(AXIS_NAMES[k] for k in plane))


def synth_id(frame: int, strategy: str) -> str:
    """The HTML id of a strategy's synthesized picture in a frame's strip (the slider's select names it)."""
    return f"synth-{frame}-{strategy}"


def render_html(result: RunResult) -> str:
    """The report as one self-contained HTML document."""
    nf = result.noise_floor
    return _HTML.render(
        r=result, summary=summary(result), columns=COLUMNS, rows=strategy_rows(result),
        curves=curves_figure(result),
        frame_tables=tuple((s.name, _frame_table(s)) for s in result.strategies),
        strips=tuple(strip_view(s, result) for s in result.strips),
        nodes=tuple(NodePanel(n, node_figure(n)) for n in result.nodes),
        floor=_FloorText(_ci_text(nf.psnr, 2, " dB"), _ci_text(nf.ssim, 4), _ci_text(nf.flip, 4)),
        floor_frames=_frames(nf.frames), tradeoff=tradeoff_figure(result), ratio=_ratio_text(result),
        speedups=_speedups(result), render_ms=num(result.render_ms_per_frame.mean, 1),
        provenance=provenance_items(result), sections=SECTIONS, section_title=dict(SECTIONS),
        section_number={key: k + 1 for k, (key, _) in enumerate(SECTIONS)}, synth_id=synth_id, **_new_sections(result),
    )


def _md_cell(c: Cell, *, explain: bool) -> str:
    text = c.text + (f" {c.ci}" if c.ci else "")
    if explain and c.text == DASH and c.title:
        text += f" ({c.title})"
    return text.replace("|", "\\|")


def _md_row(cells) -> str:
    return "| " + " | ".join(cells) + " |"


def _md_strategies(result: RunResult) -> list[str]:
    lines = [_md_row(["strategy", "source", *COLUMNS]), "|---|---|" + "---:|" * len(COLUMNS)]
    for row in strategy_rows(result):
        name = f"*{row.name}*" if row.floor else f"`{row.name}` (reference)" if row.reference else f"`{row.name}`"
        lines.append(_md_row([name, row.source.replace("|", "/"),
                              *(_md_cell(c, explain=not row.floor) for c in row.cells)]))
    return lines + ["", "Means over frames with 95% intervals; PSNR pooled: over every pixel of every frame; "
                    "tears in % of ground-truth geometry pixels. The reference row is the nearest node alone "
                    "(gap fill on), not a strategy.", ""]


def _md_regions(result: RunResult) -> list[str]:
    groups = region_groups(result)
    if not groups:
        return []
    lines = ["## Regions", "", _md_row(["strategy", "region", *REGION_COLUMNS]), "|---|---|" + "---:|" * len(REGION_COLUMNS)]
    for g in groups:
        name = f"`{g.name}`" + (" (reference)" if g.reference else "")
        # only the pooled PSNR explains a dash: the means' reasons repeat it for every frame
        lines += [_md_row([name, region, *(_md_cell(c, explain=k == 3) for k, c in enumerate(cells))])
                  for region, cells in g.rows]
    return lines + ["", "background: the truth sees no geometry; unseen: no node of the frame sees it; seen_one / "
                    "seen_many: one / several do. edges: within 1 px of a discontinuity; interior: the rest.", ""]


def _md_budget(result: RunResult) -> list[str]:
    rows = budget_rows(result)
    if not rows:
        return []
    lines = ["## Error budget", "", _md_row(["strategy", "PSNR pooled (dB)", *REGIONS]), "|---|" + "---:|" * (1 + len(REGIONS))]
    for b in rows:
        name = f"`{b.name}`" + (" (reference)" if b.reference else "")
        lines.append(_md_row([name, _md_cell(b.pooled, explain=True), *(_md_cell(c, explain=True) for c in b.cells)]))
    lines += ["", "Each region's share of the squared error over the path (the classes sum to 100 %, and so do "
              "edges and interior), then the whole-path pooled PSNR if that region were at the noise floor and the gain.", ""]
    merges = merge_rows(result)
    if merges:
        lines += ["Does merging help? Over the pixels where a second node supplied colour:", ""]
        lines += [f"- `{m.name}`: {m.reading} ({m.with_second.text} dB with it, {m.nearest_alone.text} dB with the "
                  f"nearest node alone); whole path {m.pooled_diff.text} dB against the nearest node alone." for m in merges]
        lines.append("")
    return lines


def render_markdown(result: RunResult) -> str:
    """The short Markdown report: strategy table, regions, budget, noise floor, headline ratio, provenance, links."""
    nf = result.noise_floor
    lines = [f"# {result.scene} / {result.path}", "", summary(result), ""]
    lines += _md_strategies(result) + _md_regions(result) + _md_budget(result)
    lines += ["## Noise floor", "",
              f"Ground truth against a second seed (frames {_frames(nf.frames)}): PSNR {_ci_text(nf.psnr, 2, ' dB')} "
              f"(pooled {num(nf.psnr_pooled.value, 2)} dB), SSIM {_ci_text(nf.ssim, 4)}, FLIP {_ci_text(nf.flip, 4)}. "
              "No strategy can be measured more precisely than this.", "",
              "## Run time", "", _ratio_text(result), "",
              "## Provenance", "", "| field | value |", "|---|---|"]
    lines += [f"| {k} | {v.replace('|', '/')} |" for k, v in provenance_items(result)]
    lines += [f"| uploads | {result.uploads} |", "",
              "Full report with pictures: [report.html](report.html); numbers: [metrics.json](metrics.json).", ""]
    return "\n".join(lines)


def write_report(result: RunResult, out_dir: Path) -> tuple[Path, Path]:
    """Write ``out_dir/report.html`` and ``out_dir/report.md``, atomically.

    Parameters
    ----------
    result : RunResult
        What the run measured.
    out_dir : Path
        Output folder; created if missing. An existing report is replaced only once both new
        documents are built.

    Returns
    -------
    (Path, Path)
        The HTML and the Markdown file.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    html_path, md_path = out_dir / "report.html", out_dir / "report.md"
    # Both documents are built in memory first: a failure while drawing leaves the old report.
    html, md = render_html(result), render_markdown(result)
    write_text_atomic(html_path, html)
    write_text_atomic(md_path, md)
    return html_path, md_path
