"""What the self-contained HTML reports share: the jinja environment and page, CSS, numbers, pictures.

Both report.html of a run (`harness.outputs.report`) and bench.html (`harness.measure.bench_report`) extend the page
``page.html.j2`` of `ENV`: it holds the document head and the CSS they share; a report fills the
blocks ``title``, ``style`` (its own CSS) and ``body``. Pictures are embedded as base64 PNG data URIs,
so a report needs no other file and no network (a script, where one has it, is inline). `place_labels`
labels the points of a plot without overlaps.
"""
from __future__ import annotations

import base64
import io
import math
from collections.abc import Sequence
from pathlib import Path

import jinja2
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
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


def figure_uri(fig: Figure) -> str:
    """A matplotlib figure as a PNG data URI (for self-contained HTML)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight", pil_kwargs={"compress_level": 1})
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
    and legend; ``text_kw`` goes to ``annotate`` (font size, colour).
    """
    fig = ax.figure
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)  # a renderer to measure text with
    fig.draw_without_rendering()  # the layout first: it moves the axes, and so the points
    renderer = fig.canvas.get_renderer()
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
