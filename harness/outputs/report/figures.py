"""The report's plots, drawn with matplotlib (Agg, without pyplot's global state) and embedded as data URIs:
the metric curves along the path, the error budget's bars, the top view of nodes and path, and run time
against PSNR.
"""
from __future__ import annotations

import math

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from harness.evaluate.results import RunResult, StrategyResult
from harness.outputs.html import FIGURE_DPI, figure_uri, place_labels, settle_layout
from harness.outputs.images import REGION_COLOURS
from harness.outputs.report.tables import best_strategy, scored_rows
from harness.score.metrics import Value
from harness.score.regions import CLASSES, SPLIT


def _as_float(v: Value) -> float:
    return math.nan if v.value is None else v.value


def curves_figure(result: RunResult) -> str:
    """PSNR, SSIM, FLIP and tear coverage per frame, one line per strategy (data URI)."""
    fig = Figure(figsize=(11, 7), dpi=FIGURE_DPI, layout="constrained")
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
    # Lines, not the floor's interval: over a dozen frames of one path that interval is wide, and would set the
    # panel's scale rather than the strategies.
    floor, perfect = result.noise_floor.psnr_pooled.value, result.noise_floor.perfect_psnr.value
    if floor is not None:
        axes[0, 0].axhline(floor, color="0.35", lw=1, ls=":", label="noise floor (two seeds, pooled)")
    if perfect is not None:
        axes[0, 0].axhline(perfect, color="0.35", lw=1, ls="--", label="a perfect synthesis (truth's own noise)")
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
                        color=_bar_text_colour(REGION_COLOURS[region]), in_layout=False)  # inside its bar
        left += w
    ax.set_xlim(0, 100)
    ax.set_xlabel("share of the squared error (%)")
    ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncols=len(parts), fontsize=8, frameon=False,
              handlelength=1.2, columnspacing=1.0)


def budget_figure(result: RunResult) -> str | None:
    """Each strategy's (and reference's) share of the squared error per region, stacked bars (data URI).

    Left the four classes, right the edge/interior split; None where no row has a budget.
    """
    rows = [(s, ref) for s, ref in scored_rows(result) if s.budget is not None]
    if not rows:
        return None
    fig = Figure(figsize=(10, 1.4 + 0.42 * len(rows)), dpi=FIGURE_DPI, layout="constrained")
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
    fig = Figure(figsize=(6, 4.4), dpi=FIGURE_DPI, layout="constrained")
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
    settle_layout(fig)  # once: the labels go into this layout, and the render keeps it
    place_labels(ax, [(c[a], c[b]) for c in centers], [f"node {n.index}" for n in result.nodes], fontsize=9,
                 fontweight="bold")
    if len(eyes):
        labels = {st.frame: f"f{st.frame}" for st in result.strips if 0 <= st.frame < len(eyes)}
        labels[0] = f"{labels[0]} (start)" if 0 in labels else "start"
        place_labels(ax, [(eyes[i, a], eyes[i, b]) for i in sorted(labels)], [labels[i] for i in sorted(labels)],
                     fontsize=7, color="0.3")
    return figure_uri(fig)


def tradeoff_figure(result: RunResult) -> str:
    """ms per frame against mean PSNR per strategy, with 95% error bars (data URI)."""
    fig = Figure(figsize=(7, 4.5), dpi=FIGURE_DPI, layout="constrained")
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
    if ax.get_legend_handles_labels()[0]:  # a run without timings or a floor has nothing to name
        ax.legend(fontsize=8)
    if labelled:
        settle_layout(fig)  # once: the labels go into this layout, and the render keeps it
        place_labels(ax, *zip(*labelled), fontsize=8)
    return figure_uri(fig)
