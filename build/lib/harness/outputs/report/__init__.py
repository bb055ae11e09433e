"""The report of an evaluation run: a self-contained report.html and a short report.md.

`write_report` turns a `RunResult` into tables (`tables`), pictures (`pictures`) and plots (`figures`), embeds
every picture as a base64 PNG data URI (the HTML needs no other file and no network; its one script is inline)
and writes both documents (`document`, `markdown`) atomically: each goes to a temporary file in the output
folder first and is moved into place with `os.replace`, so an interrupted run leaves the previous report.
"""
from ibr.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "COLUMNS": "tables:COLUMNS", "NODE_COLOURS": "pictures:NODE_COLOURS", "REGION_COLUMNS": "tables:REGION_COLUMNS",
    "REGION_TEXT": "tables:REGION_TEXT", "SECTIONS": "document:SECTIONS", "SKIPPED_HATCH": "pictures:SKIPPED_HATCH",
    "TableCell": "tables:TableCell", "best_strategy": "tables:best_strategy", "budget_figure": "figures:budget_figure",
    "budget_rows": "tables:budget_rows", "comparison_rows": "tables:comparison_rows",
    "contribution_image": "pictures:contribution_image", "curves_figure": "figures:curves_figure",
    "face_tiles": "pictures:face_tiles", "headline_ratio": "tables:headline_ratio",
    "merge_reading": "tables:merge_reading", "merge_rows": "tables:merge_rows", "node_figure": "pictures:node_figure",
    "region_groups": "tables:region_groups", "region_legend": "pictures:region_legend",
    "render_html": "document:render_html", "render_markdown": "markdown:render_markdown",
    "report_summary": "tables:report_summary", "strategy_rows": "tables:strategy_rows",
    "strip_view": "pictures:strip_view", "synth_id": "document:synth_id", "tear_overlay": "pictures:tear_overlay",
    "top_view_axes": "figures:top_view_axes", "top_view_figure": "figures:top_view_figure",
    "top_view_plane": "figures:top_view_plane", "tradeoff_figure": "figures:tradeoff_figure",
    "write_report": "document:write_report",
})
