"""The report's pictures: images as PNG data URIs (pixelated when small), tear overlays, node contribution
images, region maps with their legends, the picture strips, and each node's unfolded cube faces (named,
skipped faces hatched) with its busiest face's wireframe.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from harness.evaluate.results import NodeSummary, RunResult, StrategyImages, Strip
from harness.outputs.html import DASH, FIGURE_DPI, figure_uri, num, percent, png_data_uri
from harness.outputs.images import REGION_COLOURS, region_image
from harness.outputs.report.tables import REGION_TEXT
from harness.score.regions import CLASSES, Regions
from ibr.cubemap import FACE_NAMES, unfold
from ibr.display import encode_png, quantize


NODE_COLOURS = np.array([[1.0, 0.15, 0.1], [0.15, 1.0, 0.1], [0.2, 0.35, 1.0], [1.0, 0.9, 0.1]])
"""Colour of each node slot in the contribution images (red, green, blue, yellow)."""


NODE_COLOUR_NAMES = ("red", "green", "blue", "yellow")
"""Names of `NODE_COLOURS`, for captions."""


PIXELATED_MAX_WIDTH = 160
"""Images up to this width are enlarged (at least twice, to about this width), pixelated."""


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


def css_colour(rgb) -> str:
    """An RGB colour in [0, 1] as CSS: ``rgb(r, g, b)``."""
    r, g, b = (round(255 * c) for c in rgb)
    return f"rgb({r}, {g}, {b})"


EDGE_SWATCH = "repeating-conic-gradient(rgb(20, 20, 20) 0 25%, rgb(235, 235, 235) 0 50%) 0 0 / 6px 6px"
"""CSS of the edges' swatch in a region legend: the region map's checkerboard."""


def region_legend(regions: Regions) -> tuple[LegendItem, ...]:
    """The legend of `region_image`: the four classes and the edges, each with its share of the frame."""
    items = [LegendItem(c, css_colour(REGION_COLOURS[c]), percent(float(np.mean(regions.mask(c)))), REGION_TEXT[c])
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
                bbox=dict(boxstyle="round,pad=0.15", facecolor="white", alpha=0.7, lw=0),
                in_layout=False)  # inside its face: the layout need not measure it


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
    fig = Figure(figsize=(13, 3.3), dpi=FIGURE_DPI, layout="constrained")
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
