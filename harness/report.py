"""The report of an evaluation run: a self-contained report.html and a short report.md.

`write_report` turns a `RunResult` into pictures (matplotlib, Agg, without pyplot's global state)
and tables, embeds every picture as a base64 PNG data URI (the HTML needs no other file, network
or script) and writes both files atomically: each goes to a temporary file in the output folder
first and is moved into place with `os.replace`, so an interrupted run leaves the previous report.
"""
from __future__ import annotations

import io
import math
from dataclasses import dataclass, fields
from pathlib import Path

import matplotlib.image
import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from harness.html import DASH, ENV, figure_uri, num, png_data_uri
from harness.metrics import Value
from harness.results import NodeSummary, RunResult, StrategyImages, StrategyResult, Strip
from harness.stats import Estimate
from ibr.atomic import write_text_atomic

PAPER_FPS = {
    "mesh_layering": 9.59,
    "binary_merge": 4.27,
    "weighted_blending": 3.58,
    "positional_weighted": 3.53,
}
"""Frames per second the paper reports (SGI R10000 / Infinite Reality, 256 px cube faces)."""

NODE_COLOURS = np.array([[1.0, 0.15, 0.1], [0.15, 1.0, 0.1], [0.2, 0.35, 1.0], [1.0, 0.9, 0.1]])
"""Colour of each node slot in the contribution images (red, green, blue, yellow)."""
NODE_COLOUR_NAMES = ("red", "green", "blue", "yellow")
"""Names of `NODE_COLOURS`, for captions."""

PIXELATED_MAX_WIDTH = 160
"""Images up to this width are enlarged (at least twice, to about this width), pixelated."""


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


COLUMNS = ("PSNR (dB)", "SSIM", "FLIP", "tears", "ms / frame", "ms synthesis", "fps", "paper fps")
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
class StripView:
    """One strip, ready to draw: ground truth, then a row of pictures per strategy."""

    frame: int
    """Frame number."""
    truth: Picture
    """The ground-truth image."""
    rows: tuple[tuple[str, tuple[Picture, ...]], ...]
    """(strategy name, its image, FLIP map, tear mask, contributions) per strategy."""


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


def strategy_rows(result: RunResult) -> tuple[Row, ...]:
    """The strategy table: one row per strategy, then the noise floor."""
    rows = []
    for s in result.strategies:
        paper = PAPER_FPS.get(s.name)
        rows.append(Row(s.name, s.source, (
            _estimate_cell(s.psnr, 2, [f.psnr for f in s.frames]),
            _estimate_cell(s.ssim, 4, [f.ssim for f in s.frames]),
            _estimate_cell(s.flip, 4, [f.flip for f in s.frames]),
            _estimate_cell(s.tear_coverage, 2, [f.tear_coverage for f in s.frames], scale=100, unit=" %"),
            _estimate_cell(s.ms_per_frame, 2),
            _estimate_cell(s.ms_synthesis, 2),
            _fps(s.ms_per_frame),
            Cell(f"{paper:.2f}", "SGI R10000 / Infinite Reality, 256 px faces") if paper is not None
            else Cell(DASH, "not in the paper"),
        )))
    nf = result.noise_floor
    na = Cell(DASH, "not applicable to two ground-truth renders")
    rows.append(Row("noise floor", f"ground truth vs. a second seed, frames {_frames(nf.frames)}", (
        _estimate_cell(nf.psnr, 2), _estimate_cell(nf.ssim, 4), _estimate_cell(nf.flip, 4),
        na, na, na, na, na), floor=True))
    return tuple(rows)


def _frames(frames: tuple[int, ...]) -> str:
    return ", ".join(str(f) for f in frames) if frames else "none"


def _ci_text(e: Estimate, digits: int, unit: str = "") -> str:
    if e.mean is None:
        return DASH
    ci = "" if e.lo is None else f" [{e.lo:.{digits}f}, {e.hi:.{digits}f}]"
    return f"{e.mean:.{digits}f}{unit}{ci}"


def summary(result: RunResult) -> str:
    """One sentence: the best strategy by mean PSNR and whether its lead exceeds the uncertainty."""
    ranked = [s for s in result.strategies if s.psnr.mean is not None]
    if not ranked:
        return "No strategy has a defined PSNR on any frame."
    best = max(ranked, key=lambda s: s.psnr.mean)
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
            ties.append(f"{other.name} ({diff})")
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


# ---- pictures -----------------------------------------------------------------------------

def _png_uri(rgb: np.ndarray) -> str:
    """A float image in [0, 1] (H, W, 3 or 4) as a PNG data URI; NaN shows as black."""
    a = np.clip(np.nan_to_num(np.asarray(rgb, dtype=np.float64)), 0.0, 1.0)
    buf = io.BytesIO()
    matplotlib.image.imsave(buf, a, format="png")
    return png_data_uri(buf.getvalue())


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


def strip_view(strip: Strip) -> StripView:
    """Pictures for one strip."""
    return StripView(strip.frame, _picture(strip.truth, "ground truth"),
                     tuple((s.name, _strategy_pictures(s)) for s in strip.strategies))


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


def node_figure(node: NodeSummary) -> str:
    """The unfolded colour cube map next to its |N.V| map with a colour bar (data URI)."""
    fig = Figure(figsize=(9, 3.2), layout="constrained")
    left, right = fig.subplots(1, 2)
    left.imshow(np.clip(np.nan_to_num(node.color_image), 0, 1), interpolation="nearest")
    left.set_title("colour", fontsize=10)
    cmap = colormaps["viridis"].with_extremes(bad="black")
    im = right.imshow(np.ma.masked_invalid(node.quality_image), cmap=cmap, vmin=0.0, vmax=1.0,
                      interpolation="nearest")
    right.set_title("triangle quality |N\u00b7V| (black: empty)", fontsize=10)
    for ax in (left, right):
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(im, ax=right, shrink=0.9, label="|N\u00b7V|")
    return figure_uri(fig)


def tradeoff_figure(result: RunResult) -> str:
    """ms per frame against mean PSNR per strategy, with 95% error bars (data URI)."""
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.subplots()
    colours = colormaps["tab10"].colors
    for i, s in enumerate(result.strategies):
        x, y = s.ms_per_frame, s.psnr
        if x.mean is None or y.mean is None:
            continue
        xerr = None if x.lo is None else [[x.mean - x.lo], [x.hi - x.mean]]
        yerr = None if y.lo is None else [[y.mean - y.lo], [y.hi - y.mean]]
        ax.errorbar([x.mean], [y.mean], xerr=xerr, yerr=yerr, fmt="o", capsize=3,
                    color=colours[i % 10], label=s.name)
        ax.annotate(s.name, (x.mean, y.mean), textcoords="offset points", xytext=(6, 4), fontsize=8)
    nf = result.noise_floor.psnr
    if nf.mean is not None:
        ax.axhline(nf.mean, color="0.4", ls=":", lw=1, label="noise floor")
    ax.set_xlabel("ms per frame (synthesis + readback) \u2190 faster")
    ax.set_ylabel("mean PSNR (dB) \u2191")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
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
{% endblock %}
{% block body %}
<h1>{{ r.scene }} <span class="muted">/</span> {{ r.path }}</h1>
<p class="muted">{{ r.frames }} frames, {{ r.strategies|length }} strategies,
{{ r.provenance.resolution[0] }}&times;{{ r.provenance.resolution[1] }} px, faces {{ r.provenance.face_resolution }} px,
{{ r.provenance.spp }} spp ground truth.</p>
<p class="summary">{{ summary }}</p>

<h2>1. Strategies</h2>
<table>
<tr><th class="name">strategy</th><th class="name">source</th>{% for c in columns %}<th>{{ c }}</th>{% endfor %}</tr>
{% for row in rows %}
<tr{% if row.floor %} class="floor"{% endif %}><td class="name">{{ row.name }}</td><td class="src">{{ row.source }}</td>
{% for c in row.cells %}<td><span title="{{ c.title }}">{{ c.text }}</span>{% if c.ci %}<span class="ci">{{ c.ci }}</span>{% endif %}</td>{% endfor %}
</tr>
{% endfor %}
</table>
<p class="muted">Means over frames with their 95% interval (Student t). Tears: the share of ground-truth
geometry pixels that no node covered with real geometry. Paper fps: SGI R10000 / Infinite Reality at
256 px faces; ours is this machine. Hover a number for how many frames entered it, or why it is undefined.</p>

<h2>2. Metrics along the path</h2>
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

<h2>3. Pictures</h2>
{% for st in strips %}
<h3>Frame {{ st.frame }}</h3>
<div class="strip-row"><h4>ground truth</h4>
<figure style="width: {{ st.truth.width }}px"><img class="{{ 'px' if st.truth.pixelated else '' }}" width="{{ st.truth.width }}" src="{{ st.truth.uri }}" alt="ground truth"><figcaption>{{ st.truth.caption }}</figcaption></figure></div>
{% for name, pics in st.rows %}
<div class="strip-row"><h4>{{ name }}</h4>
{% for p in pics %}<figure style="width: {{ p.width }}px"><img class="{{ 'px' if p.pixelated else '' }}" width="{{ p.width }}" src="{{ p.uri }}" alt="{{ name }}: {{ p.caption }}"><figcaption>{{ p.caption }}</figcaption></figure>
{% endfor %}</div>
{% endfor %}
{% else %}
<p class="muted">No picture strips in this run.</p>
{% endfor %}

<h2>4. Triangle quality (paper Figure 11)</h2>
{% for n in nodes %}
<h3>Node {{ n.summary.index }} at ({{ n.summary.center|map('round', 3)|join(', ') }})</h3>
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

<h2>5. Node contributions</h2>
<p>The last picture of each strategy's row shows how much each node contributed to every pixel:
the weight of the first node used is drawn in red, the second in green, the third in blue (a fourth in
yellow), so mixed colours are blends. Mesh layering and binary merge pick one node per pixel and show
pure colours with hard borders; the blending strategies show gradients where two nodes overlap.
Black pixels got no real geometry from any node (compare the tear mask).</p>

<h2>6. Noise floor</h2>
<p>Ground truth against a second ground-truth render with another seed (frames {{ floor_frames }}):
PSNR {{ floor.psnr }}, SSIM {{ floor.ssim }}, FLIP {{ floor.flip }}.
No strategy can be measured more precisely than this: differences in PSNR near this value are
Monte Carlo noise of the reference, not differences between strategies.</p>

<h2>7. Run time against error</h2>
<img class="plot" src="{{ tradeoff }}" alt="run time against error">
<p>{{ ratio }}</p>
<table>
<tr><th class="name">strategy</th><th>ms / frame</th><th>render / synthesis</th></tr>
{% for name, ms, x in speedups %}<tr><td class="name">{{ name }}</td><td>{{ ms }}</td><td>{{ x }}</td></tr>
{% endfor %}
<tr class="floor"><td class="name">Mitsuba render</td><td>{{ render_ms }}</td><td>1&times;</td></tr>
</table>

<h2>8. Provenance</h2>
<table>
{% for k, v in provenance %}<tr><th class="name">{{ k }}</th><td class="name">{{ v }}</td></tr>
{% endfor %}
<tr><th class="name">uploads</th><td class="name">{{ r.uploads }}</td></tr>
</table>
<p class="muted">uploads: node uploads to the GPU along the path (a path that keeps its nodes uploads each once).</p>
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


def render_html(result: RunResult) -> str:
    """The report as one self-contained HTML document."""
    nf = result.noise_floor
    return _HTML.render(
        r=result, summary=summary(result), columns=COLUMNS, rows=strategy_rows(result),
        curves=curves_figure(result),
        frame_tables=tuple((s.name, _frame_table(s)) for s in result.strategies),
        strips=tuple(strip_view(s) for s in result.strips),
        nodes=tuple(NodePanel(n, node_figure(n)) for n in result.nodes),
        floor=_FloorText(_ci_text(nf.psnr, 2, " dB"), _ci_text(nf.ssim, 4), _ci_text(nf.flip, 4)),
        floor_frames=_frames(nf.frames), tradeoff=tradeoff_figure(result), ratio=_ratio_text(result),
        speedups=_speedups(result), render_ms=num(result.render_ms_per_frame.mean, 1),
        provenance=provenance_items(result),
    )


def _md_cell(c: Cell, *, explain: bool) -> str:
    text = c.text + (f" {c.ci}" if c.ci else "")
    if explain and c.text == DASH and c.title:
        text += f" ({c.title})"
    return text.replace("|", "\\|")


def render_markdown(result: RunResult) -> str:
    """The short Markdown report: strategy table, noise floor, headline ratio, provenance, links."""
    nf = result.noise_floor
    lines = [f"# {result.scene} / {result.path}", "", summary(result), "",
             "| strategy | source | " + " | ".join(COLUMNS) + " |",
             "|---|---|" + "---:|" * len(COLUMNS)]
    for row in strategy_rows(result):
        name = f"*{row.name}*" if row.floor else f"`{row.name}`"
        lines.append(f"| {name} | {row.source.replace('|', '/')} | " + " | ".join(_md_cell(c, explain=not row.floor) for c in row.cells) + " |")
    lines += ["", "Means over frames with 95% intervals; tears in % of ground-truth geometry pixels.", "",
              "## Noise floor", "",
              f"Ground truth against a second seed (frames {_frames(nf.frames)}): PSNR {_ci_text(nf.psnr, 2, ' dB')}, "
              f"SSIM {_ci_text(nf.ssim, 4)}, FLIP {_ci_text(nf.flip, 4)}. "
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
