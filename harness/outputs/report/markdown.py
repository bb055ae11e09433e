"""report.md: the strategy, region and budget tables and the merging readings, the noise floor, run time
and provenance, without pictures.
"""
from __future__ import annotations

from harness.evaluate.results import RunResult
from harness.outputs.html import DASH
from harness.outputs.report.tables import (COLUMNS, REGION_COLUMNS, TableCell, budget_rows, floor_text, merge_rows,
                                           provenance_items, ratio_text, region_groups, report_summary, strategy_rows)
from harness.score.regions import REGIONS


def _md_cell(c: TableCell, *, explain: bool) -> str:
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
              "edges and interior), then the whole-path pooled PSNR if that region were synthesized perfectly (its error "
              "only the truth's own noise there) and the gain.", ""]
    merges = merge_rows(result)
    if merges:
        lines += ["Does merging help? Over the pixels where a second node supplied colour:", ""]
        lines += [f"- `{m.name}`: {m.reading} ({m.with_second.text} dB with it, {m.nearest_alone.text} dB with the "
                  f"nearest node alone); whole path {m.pooled_diff.text} dB against the nearest node alone." for m in merges]
        lines.append("")
    return lines


def render_markdown(result: RunResult) -> str:
    """The short Markdown report: strategy table, regions, budget, noise floor, headline ratio, provenance, links."""
    lines = [f"# {result.scene} / {result.path}", "", report_summary(result), ""]
    lines += [f"- **{d.code}**: {d.message}." for d in result.diagnostics] + ([""] if result.diagnostics else [])
    lines += _md_strategies(result) + _md_regions(result) + _md_budget(result)
    lines += ["## Noise floor", "", floor_text(result), "",
              "## Run time", "", ratio_text(result), "",
              "## Provenance", "", "| field | value |", "|---|---|"]
    lines += [f"| {k} | {v.replace('|', '/')} |" for k, v in provenance_items(result)]
    lines += [f"| uploads | {result.uploads} |", "",
              "Full report with pictures: [report.html](report.html); numbers: [metrics.json](metrics.json).", ""]
    return "\n".join(lines)
