"""report.html and `write_report`, which writes it and report.md atomically.

report.html: a table of contents (`SECTIONS`, each heading an anchor; frames and nodes too), the strategy
table (per-frame mean and pooled PSNR, the ``nearest_node`` reference row, the noise floor), the paired
comparisons (outcome, where the images differ), the region table, the error budget (chart and table), "does
merging help?", the metric curves, a top view of nodes and path, the picture strips (each labelled with why
its frame is pictured, with the frame's region map and a slider over truth and synthesis), triangle quality
(cube faces named, skipped faces marked, a face's wireframe), node contributions, noise floor, run time and
provenance. Its template is ``harness/outputs/templates/report.html.j2``, loaded through the reports' shared environment
(`harness.outputs.html.ENV`).
"""
from __future__ import annotations

from pathlib import Path

from harness.evaluate.results import RunResult
from harness.outputs.html import DASH, ENV, num
from harness.outputs.images import REGION_COLOURS
from harness.outputs.report.figures import (AXIS_NAMES, budget_figure, curves_figure, top_view_figure, top_view_plane,
                                            tradeoff_figure)
from harness.outputs.report.markdown import render_markdown
from harness.outputs.report.pictures import NodePanel, css_colour, node_figure, strip_view
from harness.outputs.report.tables import (COLUMNS, REGION_COLUMNS, REGION_TEXT, budget_rows, comparison_rows,
                                           floor_text, frame_table, merge_rows, provenance_items, ratio_text,
                                           region_groups, report_summary, strategy_rows)
from harness.score.regions import REGIONS, SPLIT
from ibr.atomic import write_text_atomic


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


_HTML = ENV.get_template("report.html.j2")
"""The report.html template (`harness/outputs/templates/report.html.j2`)."""


def _speedups(result: RunResult) -> tuple[tuple[str, str, str], ...]:
    r = result.render_ms_per_frame.mean
    out = []
    for s in result.strategies:
        ms = s.ms_per_frame.mean
        x = DASH if r is None or not ms else f"{r / ms:.1f}\u00d7"
        out.append((s.name, num(ms, 2), x))
    return tuple(out)


def _breakdown_sections(result: RunResult) -> dict:
    """The template's values for the sections that break the result down: the comparisons, regions, budget,
    merging and top view."""
    return dict(
        comparisons=comparison_rows(result), region_groups=region_groups(result), region_columns=REGION_COLUMNS,
        regions=REGIONS, split_first=SPLIT[0], region_text=REGION_TEXT,
        region_css={k: css_colour(v) for k, v in REGION_COLOURS.items()},
        budget_rows=budget_rows(result), budget_chart=budget_figure(result), merge_rows=merge_rows(result),
        top_view=top_view_figure(result),
        top_plane=DASH if (plane := top_view_plane(result)) is None else " and ".join(AXIS_NAMES[k] for k in plane))


def synth_id(frame: int, strategy: str) -> str:
    """The HTML id of a strategy's synthesized picture in a frame's strip (the slider's select names it)."""
    return f"synth-{frame}-{strategy}"


def render_html(result: RunResult) -> str:
    """The report as one self-contained HTML document."""
    return _HTML.render(
        r=result, summary=report_summary(result), columns=COLUMNS, rows=strategy_rows(result),
        curves=curves_figure(result),
        frame_tables=tuple((s.name, frame_table(s)) for s in result.strategies),
        strips=tuple(strip_view(s, result) for s in result.strips),
        nodes=tuple(NodePanel(n, node_figure(n)) for n in result.nodes),
        floor_text=floor_text(result), tradeoff=tradeoff_figure(result), ratio=ratio_text(result),
        speedups=_speedups(result), render_ms=num(result.render_ms_per_frame.mean, 1),
        provenance=provenance_items(result), sections=SECTIONS, section_title=dict(SECTIONS),
        section_number={key: k + 1 for k, (key, _) in enumerate(SECTIONS)}, synth_id=synth_id,
        **_breakdown_sections(result),
    )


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
