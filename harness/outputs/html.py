"""What the self-contained HTML reports share: the jinja environment and page, CSS, numbers, pictures.

Both report.html of a run (`harness.outputs.report`) and bench.html (`harness.measure.bench_report`) extend the page
``page.html.j2`` of `ENV`: it holds the document head and the CSS they share; a report fills the
blocks ``title``, ``style`` (its own CSS) and ``body``. Pictures are embedded as base64 PNG data URIs,
so a report needs no other file and no network (a script, where one has it, is inline). `place_labels`
labels the points of a plot without overlaps; `settle_layout` lays a figure out once for all its later draws.
"""
from __future__ import annotations

import base64
import io
import math
from collections.abc import Sequence
from pathlib import Path

import jinja2
import numpy as np
from matplotlib import image as mimage
from matplotlib import rcParams
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.layout_engine import PlaceHolderLayoutEngine
from matplotlib.transforms import Bbox

DASH = "\u2014"
"""What an undefined number shows as."""

TEMPLATES = Path(__file__).resolve().parent / "templates"
"""The templates: ``page.html.j2``, the page every document extends (the document head and the CSS of pages,
headings and tables), and one per document (report, bench, suite)."""

ENV = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES),
                         autoescape=True, undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
"""The one jinja environment of the reports (escaping on, an undefined name is an error); templates come from
`TEMPLATES` (``ENV.get_template``), start with ``{% extends "page.html.j2" %}`` and may call `num`."""


def num(x: float | None, digits: int, *, scale: float = 1.0) -> str:
    """``x * scale`` with ``digits`` decimals; `DASH` where ``x`` is None or not finite."""
    return DASH if x is None or not math.isfinite(x) else f"{x * scale:.{digits}f}"


ENV.globals["num"] = num


FIGURE_DPI = 110
"""Resolution of the plots that `figure_uri` embeds (dots per inch)."""


def _agg_canvas(fig: Figure) -> FigureCanvasAgg:
    return fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)


def _laying_out(fig: Figure) -> bool:
    """Whether drawing ``fig`` runs a layout engine (one that `settle_layout` has not fixed yet)."""
    engine = fig.get_layout_engine()
    return engine is not None and not isinstance(engine, PlaceHolderLayoutEngine)


def settle_layout(fig: Figure) -> None:
    """Run ``fig``'s layout engine (constrained layout) once and keep the axes where it put them.

    Each draw of a figure with a layout engine lays it out again, and that is most of a plot's drawing time;
    after this, `place_labels`' measurements and `figure_uri`'s one render reuse this layout. Call it once the
    figure holds everything that takes room (data, axis labels, legends, colour bars). A figure without a
    layout engine, or one already settled, is left as it is.
    """
    if _laying_out(fig):
        _agg_canvas(fig)  # the renderer that measures the text is the one that draws it
        fig.get_layout_engine().execute(fig)
        fig.set_layout_engine("none")  # keeps the axes where they are, and colour bars valid


def figure_uri(fig: Figure) -> str:
    """A matplotlib figure as a PNG data URI (for self-contained HTML), at `FIGURE_DPI`, cropped to what it shows.

    A figure with a layout engine (settled or not) is drawn once and cropped to its drawn pixels plus
    ``savefig.pad_inches``: its layout keeps everything inside it. Any other figure goes through
    ``savefig(bbox_inches="tight")``, which also takes in artists outside the figure (and draws twice).
    """
    buf = io.BytesIO()
    if fig.get_layout_engine() is None:
        fig.savefig(buf, format="png", dpi=FIGURE_DPI, bbox_inches="tight", pil_kwargs={"compress_level": 1})
        return png_data_uri(buf.getvalue())
    canvas = _agg_canvas(fig)
    dpi = fig.dpi
    fig.dpi = FIGURE_DPI
    try:
        canvas.draw()
        rgba = np.asarray(canvas.buffer_rgba())
    finally:
        fig.dpi = dpi
    background = np.round(255 * np.asarray(to_rgba(fig.get_facecolor()))).astype(np.uint8)
    drawn = np.ascontiguousarray(rgba).view(np.uint32)[..., 0] != background.view(np.uint32)[0]  # a pixel at a time
    rows, cols = np.flatnonzero(drawn.any(axis=1)), np.flatnonzero(drawn.any(axis=0))
    if len(rows):
        pad = round(float(rcParams["savefig.pad_inches"]) * FIGURE_DPI)
        r0, r1, c0, c1 = rows[0] - pad, rows[-1] + 1 + pad, cols[0] - pad, cols[-1] + 1 + pad
        out = np.empty((r1 - r0, c1 - c0, 4), dtype=np.uint8)
        out[...] = background
        h, w = drawn.shape
        out[max(0, -r0):out.shape[0] - max(0, r1 - h), max(0, -c0):out.shape[1] - max(0, c1 - w)] = \
            rgba[max(0, r0):min(h, r1), max(0, c0):min(w, c1)]
        rgba = out
    mimage.imsave(buf, rgba, format="png", dpi=FIGURE_DPI, pil_kwargs={"compress_level": 1})
    return png_data_uri(buf.getvalue())


LABEL_OFFSETS = ((6, 4), (6, -4), (-6, 4), (-6, -4), (0, 8), (0, -8), (14, 10), (14, -10), (-14, 10),
                 (-14, -10), (0, 18), (0, -18))
"""Where `place_labels` tries a label, in points from its point: beside it first, then farther out."""
MARKER_PX = 5.0
"""Half the size of the box around each labelled point that labels keep off (display pixels)."""


def _overlap(a: Bbox, b: Bbox) -> float:
    w = min(a.x1, b.x1) - max(a.x0, b.x0)
    h = min(a.y1, b.y1) - max(a.y0, b.y0)
    return w * h if w > 0 and h > 0 else 0.0


def _label_cost(box: Bbox, taken: list[Bbox], inside: Bbox) -> float:
    """Display area a label at ``box`` shares with ``taken``, plus its area outside ``inside`` (the axes)."""
    outside = box.width * box.height - _overlap(box, inside)
    return sum(_overlap(box, t) for t in taken) + outside


def place_labels(ax, points: Sequence[tuple[float, float]], texts: Sequence[str], **text_kw) -> None:
    """Label each of ``points`` (data coordinates) with its text, keeping labels off each other and the points.

    Greedy, in order: each label takes the first of `LABEL_OFFSETS` where it overlaps no text already in
    the axes (labels of an earlier call included), no legend, no label placed before it and no point, and
    stays inside the axes; else the offset where it overlaps least. Call it once the axes hold their data
    and legend; ``text_kw`` goes to ``annotate`` (font size, colour). A figure whose layout engine still runs
    is laid out (drawn without rendering) by each call; after `settle_layout` no call draws.
    """
    fig = ax.figure
    renderer = _agg_canvas(fig).get_renderer()  # a renderer to measure text with
    if _laying_out(fig):
        fig.draw_without_rendering()  # the layout first: it moves the axes, and so the points
    else:  # a fixed layout (`settle_layout`): only what a draw does to these axes before it places them
        ax.viewLim  # noqa: B018 (autoscales the limits the data left stale)
        ax.apply_aspect()
    xy = ax.transData.transform(np.asarray(points, dtype=np.float64).reshape(-1, 2))
    taken = [Bbox.from_extents(x - MARKER_PX, y - MARKER_PX, x + MARKER_PX, y + MARKER_PX) for x, y in xy]
    taken += [t.get_window_extent(renderer) for t in ax.texts]
    if ax.get_legend() is not None:
        taken.append(ax.get_legend().get_window_extent(renderer))
    inside = ax.get_window_extent(renderer)
    for point, text in zip(points, texts):
        best = None
        for dx, dy in LABEL_OFFSETS:
            label = ax.annotate(text, point, xytext=(dx, dy), textcoords="offset points",
                                ha="left" if dx > 0 else "right" if dx < 0 else "center",
                                va="bottom" if dy > 0 else "top" if dy < 0 else "center", **text_kw)
            label.set_in_layout(False)  # placed after the layout: it must not move the axes again
            box = label.get_window_extent(renderer)
            cost = _label_cost(box, taken, inside)
            if best is not None and cost >= best[0]:
                label.remove()
                continue
            if best is not None:
                best[1].remove()
            best = (cost, label, box)
            if cost == 0:
                break
        taken.append(best[2])


def png_data_uri(png: bytes) -> str:
    """PNG bytes as a ``data:image/png;base64,...`` URI."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def signed(x: float | None, digits: int, *, scale: float = 1.0) -> str:
    """``x * scale`` with an explicit sign and ``digits`` decimals (a difference); `DASH` where undefined."""
    return DASH if x is None or not math.isfinite(x) else f"{x * scale:+.{digits}f}"


def percent(x: float | None, digits: int = 1) -> str:
    """A fraction in [0, 1] as a percentage with ``digits`` decimals and " %"; `DASH` where undefined."""
    return DASH if x is None or not math.isfinite(x) else f"{100.0 * x:.{digits}f} %"


ENV.globals["signed"] = signed
ENV.globals["percent"] = percent
