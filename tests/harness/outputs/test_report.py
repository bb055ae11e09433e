"""The run report: written atomically, self-contained, and a real browser shows its pictures."""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from harness.outputs import report
from harness.outputs.html import DASH
from harness.outputs.images import EDGE_HATCH, REGION_COLOURS, region_image
from harness.outputs.report import document, pictures, tables
from harness.score.metrics import Value
from harness.score.regions import CLASSES, REGIONS, Regions
from harness.evaluate.results import (Budget, BudgetShare, FaceWireframe, FrameScore, NodeSummary, NoiseFloor, PixelComparison,
                             Provenance, RegionResult, RegionScore, RunResult, SecondNode, StrategyImages,
                             StrategyResult, Strip)
from harness.score.stats import mean_ci, paired
from ibr.camera import Camera
from ibr.cubemap import FACE_NAMES, unfold
from ibr.merge import PAPER_STRATEGIES
from ibr.strategies import PAPER_FPS
from tests.harness.browser import CHROMIUM, MISSING, screenshot

NAMES = ("mesh_layering", "weighted_blending", "soft_z")
FRAMES = 5
SIZE = 32
UNDEFINED = "identical images on this frame"
EMPTY_FRAME = "region empty in this frame"
EMPTY_PATH = "region empty on every frame"
SHARES = {  # per strategy (and the reference): the four classes' shares, then edges' (interior: the rest)
    "mesh_layering": (0.0, 0.58, 0.27, 0.15, 0.40),
    "weighted_blending": (0.0, 0.50, 0.30, 0.20, 0.35),
    "soft_z": (0.0, 0.45, 0.30, 0.25, 0.30),
    "nearest_node": (0.0, 0.60, 0.25, 0.15, 0.42),
}
SECOND = {  # fraction, PSNR with the second node, PSNR of the nearest node alone on those pixels
    "weighted_blending": (0.12, 28.5, 28.0),
    "soft_z": (0.2, 27.0, 28.25),
}
REASONS = {0: "first", 4: "last, worst PSNR", 3: "2nd-worst PSNR"}
EYES = tuple((0.5 * i, 1.7, 0.2 * i) for i in range(FRAMES))  # a path along x and z at eye height
CAMERAS = tuple(Camera(eye, (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), 60.0, SIZE, SIZE) for eye in EYES)
SKIPPED = (True, True, True, True, True, False)  # node 1 skipped -Z


def _regions_of(name: str, frames: tuple[FrameScore, ...]) -> tuple[RegionResult, ...]:
    """Region results with known numbers: background empty everywhere, the others defined."""
    out = []
    for k, region in enumerate(REGIONS):
        if region == "background":
            empty = mean_ci([])
            out.append(RegionResult(region, 0.0, 0, empty, Value(None, EMPTY_PATH), empty, empty, 0, None))
            continue
        psnrs = [20.0 + k + 0.1 * i for i in range(len(frames))]
        out.append(RegionResult(region, (0.1, 0.3, 0.6, 0.25, 0.75, 0.05)[k - 1], len(frames), mean_ci(psnrs),
                                Value(20.0 + k + 0.05), mean_ci([0.8, 0.82]), mean_ci([0.1, 0.12]), 1000, 0.01))
    return tuple(out)


def _budget_of(name: str) -> Budget:
    *classes, edges = SHARES[name]
    def share(region: str, s: float) -> BudgetShare:
        if s == 0.0:
            return BudgetShare(region, 0.0, Value(None, EMPTY_PATH), None)
        return BudgetShare(region, s, Value(30.0 + 4 * s), 4 * s)
    return Budget(Value(30.0), 1e-4, tuple(share(c, s) for c, s in zip(CLASSES, classes)),
                  (share("edges", edges), share("interior", 1.0 - edges)))


def _frame_regions() -> tuple[RegionScore, ...]:
    return tuple(RegionScore(r, 0, 0.0, Value(None, EMPTY_FRAME), Value(None, EMPTY_FRAME), Value(None, EMPTY_FRAME))
                 if r == "background" else RegionScore(r, 200, 2.0, Value(21.0), Value(0.8), Value(0.1))
                 for r in REGIONS)


def _with_regions(s: StrategyResult) -> StrategyResult:
    """``s`` with the per-region, pooled, budget and second-node numbers of the tables above."""
    frames = tuple(dataclasses.replace(f, regions=_frame_regions(), pixels=SIZE * SIZE, sq_error=3.0)
                   for f in s.frames)
    second = SECOND.get(s.name)
    return dataclasses.replace(
        s, frames=frames, psnr_pooled=Value(29.5 + NAMES.index(s.name) if s.name in NAMES else 31.0),
        regions=_regions_of(s.name, frames), budget=_budget_of(s.name),
        second_node=None if second is None else SecondNode(second[0], Value(second[1]), Value(second[2])))


def _label_map(rng) -> Regions:
    label = rng.integers(0, len(CLASSES), (SIZE, SIZE)).astype(np.int8)
    edges = np.zeros((SIZE, SIZE), dtype=bool)
    edges[10:13, :] = True
    return Regions(label=label, edges=edges)


def _run_result(seed: int = 7) -> RunResult:
    """A hand-made run: 3 strategies, 5 frames, 32x32 pictures; soft_z's PSNR is undefined on frame 2."""
    rng = np.random.default_rng(seed)
    strategies, psnrs = [], {}
    for k, name in enumerate(NAMES):
        frames = []
        for i in range(FRAMES):
            p = Value(None, UNDEFINED) if (name == "soft_z" and i == 2) else Value(30.0 + 2 * k + rng.normal(0, 0.5))
            frames.append(FrameScore(
                psnr=p, ssim=Value(0.9 + 0.01 * k), flip=Value(0.1 - 0.01 * k), psnr_geometry=p,
                ssim_geometry=Value(0.88), flip_geometry=Value(0.12),
                tear_coverage=Value(0.02 * (3 - k) + 0.001 * i),
                ms_synthesis=4.0 + k, ms_total=5.0 + k + rng.uniform(0, 0.2)))
        psnrs[name] = [f.psnr.value for f in frames]
        strategies.append(StrategyResult(
            name=name, source=f"source of {name}", frames=tuple(frames),
            psnr=mean_ci(psnrs[name]), ssim=mean_ci([f.ssim.value for f in frames]),
            flip=mean_ci([f.flip.value for f in frames]),
            tear_coverage=mean_ci([f.tear_coverage.value for f in frames]),
            ms_per_frame=mean_ci([f.ms_total for f in frames]),
            ms_synthesis=mean_ci([f.ms_synthesis for f in frames])))
    comparisons = tuple(paired(a, psnrs[a], b, psnrs[b]) for i, a in enumerate(NAMES) for b in NAMES[i + 1:])
    pixel_comparisons = tuple(PixelComparison(c.a, c.b, 0.05 * (k + 1), Value(-0.3 * (k + 1)))
                              for k, c in enumerate(comparisons))
    reference = dataclasses.replace(strategies[0], name="nearest_node",
                                    source="reference: the nearest node alone, gap fill on")
    strategies = [_with_regions(s) for s in strategies]
    reference = _with_regions(reference)

    def strategy_images(name: str) -> StrategyImages:
        w = rng.uniform(0, 1, (SIZE, SIZE, 2))
        return StrategyImages(name=name, image=rng.uniform(0, 1, (SIZE, SIZE, 3)),
                              error=rng.uniform(0, 1, (SIZE, SIZE)), tear=rng.uniform(0, 1, (SIZE, SIZE)) < 0.1,
                              contributions=w / w.sum(axis=2, keepdims=True), nodes=(0, 1))

    strips = tuple(Strip(frame=f, truth=rng.uniform(0, 1, (SIZE, SIZE, 3)), reason=REASONS[f], regions=_label_map(rng),
                         strategies=tuple(strategy_images(n) for n in NAMES)) for f in (0, 3, 4))
    s = 8
    quality = rng.uniform(0, 1, (3 * s, 4 * s))
    quality[:s, :s] = np.nan  # the unfolded cross's empty corner
    # one face's wireframe: two triangles over the face's four corners, the second a tear
    wire = FaceWireframe(face=4, points=np.array([[0, 0], [s - 1, 0], [0, s - 1], [s - 1, s - 1]], dtype=np.float32),
                         triangles=np.array([[0, 1, 2], [1, 3, 2]], dtype=np.int32), tear=np.array([False, True]))
    nodes = tuple(NodeSummary(index=k, center=(float(k), 1.0, 0.5), triangles=1200 + k, tear_triangles=30,
                              error_px_max=0.45, seconds=0.8, quality_image=quality,
                              color_image=rng.uniform(0, 1, (3 * s, 4 * s, 3)), faces=SKIPPED if k else (True,) * 6,
                              wireframe=wire if k == 0 else None) for k in range(2))
    return RunResult(
        scene="spheres", path="orbit", frames=FRAMES,
        provenance=Provenance(scene_hash="abc123", variant="llvm_ad_rgb", gl_renderer="llvmpipe (LLVM 19)",
                              cpu="Test CPU", spp=64, face_resolution=32, node_face_resolutions=(32, 32),
                              resolution=(SIZE, SIZE),
                              triangulation="bottomup 0.5 px", supersample=1, package_version="0.1.0", git_commit=None,
                              created="2026-12-13T20:00:00+00:00"),
        strategies=tuple(strategies), comparisons=comparisons,
        noise_floor=NoiseFloor(psnr=mean_ci([38.0, 38.4]), ssim=mean_ci([0.99, 0.991]),
                               flip=mean_ci([0.01, 0.012]), frames=(0, 4), psnr_pooled=Value(38.15), mse_pooled=1.5e-4),
        single_node_tears=tuple(tuple(Value(0.2 + 0.05 * j + 0.01 * i) for i in range(FRAMES)) for j in range(2)),
        single_node_nodes=(0, 1), render_ms_per_frame=mean_ci([900.0, 950.0, 1000.0]),
        strips=strips, nodes=nodes, uploads=2, reference=(reference,), pixel_comparisons=pixel_comparisons,
        cameras=CAMERAS, frame_nodes=tuple((0, 1) for _ in range(FRAMES)))


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[RunResult, Path, Path]:
    """One report written for the module's tests (drawing it takes a few seconds)."""
    result = _run_result()
    html, md = report.write_report(result, tmp_path_factory.mktemp("report"))
    return result, html, md


def test_writes_both_files_and_no_temporaries(written):
    _, html, md = written
    assert html.name == "report.html" and md.name == "report.md"
    assert html.stat().st_size > 10_000 and md.stat().st_size > 500
    assert sorted(p.name for p in html.parent.iterdir()) == ["report.html", "report.md"]


def test_html_is_self_contained(written):
    _, html, _ = written
    text = html.read_text(encoding="utf-8")
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:|//)""", text, re.IGNORECASE)
    assert "<link" not in text.lower() and "@import" not in text and "url(" not in text
    scripts = re.findall(r"<script\b([^>]*)>", text, re.IGNORECASE)
    assert scripts == [""]  # one inline script (the sliders), nothing loaded
    imgs = re.findall(r"<img\b[^>]*>", text)
    # truth + region map + slider (synthesis, truth) + 3 strategies x 4 pictures per strip, 3 strips; curves,
    # tradeoff, budget, top view, 2 node figures
    assert len(imgs) == 3 * (2 + 2 + 3 * 4) + 4 + 2
    for tag in imgs:
        assert re.search(r'src="data:image/png;base64,[A-Za-z0-9+/=]{100,}"', tag), tag[:120]


def test_html_names_strategies_and_explains_undefined_values(written):
    result, html, _ = written
    text = html.read_text(encoding="utf-8")
    for name in NAMES:
        assert name in text
    # the frame where soft_z's PSNR is undefined: a dash whose tooltip gives the reason
    assert f'<span title="{UNDEFINED}">{DASH}</span>' in text
    # the strategy table says the mean left that frame out, and why
    assert f"the others are undefined: {UNDEFINED}" in text
    headings = re.findall(r'<h2 id="[\w-]+">(.*?)</h2>', text)
    assert [h.split(". ", 1)[1] for h in headings] == [
        "Strategies", "Comparisons", "Regions", "Error budget", "Does merging help?", "Metrics along the path",
        "Top view of the nodes and the path", "Pictures", "Triangle quality (paper Figure 11)",
        "Node contributions", "Noise floor", "Run time against error", "Provenance"]
    assert [h.split(". ", 1)[0] for h in headings] == [str(k) for k in range(1, len(headings) + 1)]
    for field in ("scene_hash", "variant", "gl_renderer", "spp", "face_resolution", "resolution",
                  "triangulation", "package_version", "git_commit", "created", "uploads"):
        assert f">{field}</th>" in text
    # the paper's fps appears next to ours for the paper strategies only
    assert tuple(PAPER_FPS) == PAPER_STRATEGIES
    assert ">9.59</span>" in text and ">3.58</span>" in text and ">4.27</span>" not in text


def test_summary_names_best_and_respects_uncertainty():
    result = _run_result()
    text = report.report_summary(result)
    assert text.startswith("Best by mean PSNR: soft_z")  # 34 dB against 30 and 32, 0.5 dB noise
    # five frames are too few to measure their dependence: nothing is ranked, and the summary says why
    assert "not ranked against mesh_layering" in text and "too few frames" in text and "significantly" not in text
    a, b = result.strategies[0], result.strategies[1]
    b_close = StrategyResult(b.name, b.source, b.frames, a.psnr, b.ssim, b.flip, b.tear_coverage,
                             b.ms_per_frame, b.ms_synthesis)
    rng = np.random.default_rng(3)
    vals_a = list(30 + rng.normal(0, 2, 40))  # 40 independent frames: enough to rank
    clear = dataclasses.replace(result, strategies=(a, b_close), comparisons=(
        paired(a.name, vals_a, b.name, [v - 1.0 + rng.normal(0, 0.1) for v in vals_a]),))
    assert f"significantly better than {b.name}" in report.report_summary(clear)
    # two strategies whose per-frame difference straddles zero are a tie, not a win
    jitter = [v + d for v, d in zip(vals_a, rng.normal(0, 0.3, 40))]
    tie = dataclasses.replace(clear, comparisons=(paired(a.name, vals_a, b.name, jitter),))
    assert tie.comparisons[0].verdict == "tie"
    assert "tied with" in report.report_summary(tie) and "significantly" not in report.report_summary(tie)


def test_markdown_has_table_floor_ratio_and_relative_links(written):
    result, _, md = written
    text = md.read_text(encoding="utf-8")
    strategies = text.split("## Regions")[0]
    table = [line for line in strategies.splitlines() if line.startswith("| `")]
    assert [line.split("|")[1].strip() for line in table] == [f"`{n}`" for n in NAMES] + ["`nearest_node` (reference)"]
    assert "*noise floor*" in text and "38.20 dB" in text
    ratio = report.headline_ratio(result)
    # 950 ms render over the slowest strategy's ~7.1 ms per frame
    assert ratio == pytest.approx(950.0 / result.strategies[-1].ms_per_frame.mean)
    assert f"{ratio:.1f}\u00d7" in text
    assert "[report.html](report.html)" in text and "[metrics.json](metrics.json)" in text
    assert "abc123" in text and "llvmpipe (LLVM 19)" in text


def test_failure_while_drawing_keeps_previous_report(tmp_path, monkeypatch):
    (tmp_path / "report.html").write_text("old html")
    (tmp_path / "report.md").write_text("old md")

    def broken(*args, **kwargs):
        raise RuntimeError("template failed")

    monkeypatch.setattr(document._HTML, "render", broken)
    with pytest.raises(RuntimeError, match="template failed"):
        report.write_report(_run_result(), tmp_path)
    assert (tmp_path / "report.html").read_text() == "old html"
    assert (tmp_path / "report.md").read_text() == "old md"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.html", "report.md"]


def test_interrupt_while_writing_leaves_no_temporary(tmp_path, monkeypatch):
    (tmp_path / "report.html").write_text("old html")
    real_replace = os.replace

    def interrupted(src, dst):
        raise KeyboardInterrupt  # as if Ctrl-C arrived between writing and moving into place

    import ibr.atomic

    monkeypatch.setattr(ibr.atomic.os, "replace", interrupted)
    monkeypatch.setattr(document, "render_html", lambda result: "new html")
    monkeypatch.setattr(document, "render_markdown", lambda result: "new md")
    with pytest.raises(KeyboardInterrupt):
        report.write_report(_run_result(), tmp_path)
    assert (tmp_path / "report.html").read_text() == "old html"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.html"]
    monkeypatch.setattr(ibr.atomic.os, "replace", real_replace)
    report.write_report(_run_result(), tmp_path)
    assert (tmp_path / "report.html").read_text() == "new html"


def test_undefined_mean_shows_dash_with_every_reason():
    frames = [Value(None, "empty mask"), Value(None, "identical images")]
    cell = tables._estimate_cell(mean_ci([None, None]), 2, frames)
    assert cell.text == DASH and cell.ci == ""
    assert cell.title == "undefined on every frame: empty mask; identical images"


def test_picture_helpers():
    image = np.full((2, 2, 3), 0.8)
    tear = np.array([[True, False], [False, False]])
    over = report.tear_overlay(image, tear)
    np.testing.assert_allclose(over[0, 0], report.NODE_COLOURS[0])
    np.testing.assert_allclose(over[1, 1], 0.35 * 0.8)
    w = np.zeros((1, 3, 3))
    w[0, 0, 0] = w[0, 1, 1] = w[0, 2, 2] = 1.0
    np.testing.assert_allclose(report.contribution_image(w)[0], report.NODE_COLOURS[:3])
    with pytest.raises(ValueError, match="at most 4 nodes"):
        report.contribution_image(np.ones((1, 1, 5)))


@pytest.mark.skipif(CHROMIUM is None, reason=MISSING)
def test_chromium_shows_the_pictures(written, tmp_path):
    _, html, _ = written
    shot = tmp_path / "shot.png"
    px = screenshot(html, shot, width=1200, height=6000)
    keep = os.environ.get("IBR_REPORT_SHOT")  # to look at the screenshot by hand
    if keep:
        shutil.copy(shot, keep)
    assert px.shape[:2] == (6000, 1200)
    flat = (np.round(px * 255).astype(np.int32) @ np.array([65536, 256, 1])).ravel()
    # the random 32x32 pictures and plots give thousands of colours; a blank or text-only page gives few
    assert np.unique(flat).size > 2000
    assert float(px.std()) > 0.05  # not a blank page
    # the metric curves and pictures bring saturated colour that the page's grey CSS does not have
    saturation = px.max(axis=2) - px.min(axis=2)
    assert float(np.mean(saturation > 0.5)) > 0.01


def _html(written) -> str:
    return written[1].read_text(encoding="utf-8")


def _section(text: str, title: str) -> str:
    """The HTML between heading ``title`` and the next h2."""
    start = re.search(rf'<h2 id="[\w-]+">\d+\. {re.escape(title)}</h2>', text)
    assert start, title
    end = text.find("<h2 ", start.end())
    return text[start.end():end if end >= 0 else None]


def test_headline_has_pooled_psnr_and_the_reference_row(written):
    result, _, _ = written
    rows = report.strategy_rows(result)
    assert [r.name for r in rows] == [*NAMES, "nearest_node", "noise floor"]
    assert [r.reference for r in rows] == [False] * len(NAMES) + [True, False]
    pooled = report.COLUMNS.index("PSNR pooled (dB)")
    assert pooled == report.COLUMNS.index("IV-PSNR (dB)") + 1 == report.COLUMNS.index("PSNR (dB)") + 2
    assert [r.cells[pooled].text for r in rows] == ["29.50", "30.50", "31.50", "31.00", "38.15"]
    table = _section(_html(written), "Strategies")
    # the reference row is marked as such, not as a strategy
    ref = re.search(r'<tr class="ref"><td class="name">nearest_node<span class="badge"[^>]*>reference</span>', table)
    assert ref, table[:2000]
    assert table.count('<tr class="ref">') == 1 and table.count('<tr class="floor">') == 1


def test_comparisons_table_has_outcome_and_differing_pixels(written):
    result, _, _ = written
    rows = report.comparison_rows(result)
    assert [(r.a, r.b) for r in rows] == [(c.a, c.b) for c in result.comparisons]
    for r, c, p in zip(rows, result.comparisons, result.pixel_comparisons):
        assert r.outcome == c.outcome
        assert r.differing.text == f"{100 * p.differing_fraction:.2f} %"
        assert r.diff_differing.text == f"{p.psnr_diff_differing.value:+.2f}"
        assert r.diff.text == f"{c.diff.mean:+.2f}"
    # five frames: too few to measure their dependence, so no comparison ranks
    assert all(r.outcome.startswith("inconclusive: too few frames") for r in rows)
    table = _section(_html(written), "Comparisons")
    for r in rows:
        assert f'<td class="reading">{r.outcome}</td>' in table
        assert f">{r.differing.text}</span>" in table and f">{r.diff_differing.text}</span>" in table
    # and the summary says so rather than ranking
    assert "not ranked against" in report.report_summary(result)


def test_region_table_numbers_and_null_reasons(written):
    result, _, _ = written
    groups = report.region_groups(result)
    assert [g.name for g in groups] == [*NAMES, "nearest_node"] and groups[-1].reference
    col = {c: k for k, c in enumerate(report.REGION_COLUMNS)}
    for g, s in zip(groups, (*result.strategies, *result.reference)):
        assert [region for region, _ in g.rows] == list(REGIONS)
        for (region, cells), r in zip(g.rows, s.regions):
            assert cells[col["fraction"]].text == f"{100 * r.fraction:.1f} %"
            if region == "background":
                # empty on every frame: dashes whose tooltips give the reason
                assert cells[col["PSNR pooled (dB)"]].text == DASH
                assert cells[col["PSNR pooled (dB)"]].title == EMPTY_PATH
                assert cells[col["PSNR (dB)"]].title == f"undefined on every frame: {EMPTY_FRAME}"
                continue
            assert cells[col["PSNR (dB)"]].text == f"{r.psnr.mean:.2f}"
            assert cells[col["PSNR pooled (dB)"]].text == f"{r.psnr_pooled.value:.2f}"
            assert cells[col["SSIM"]].text == f"{r.ssim.mean:.4f}" and cells[col["FLIP"]].text == f"{r.flip.mean:.4f}"
    table = _section(_html(written), "Regions")
    assert table.count(f'<span title="{EMPTY_PATH}">{DASH}</span>') == len(groups)
    for region in REGIONS:
        assert table.count(f"</span>{region}</span>") == len(groups)


def test_budget_table_shares_match_and_sum_to_one(written):
    result, _, _ = written
    rows = report.budget_rows(result)
    assert [b.name for b in rows] == [*NAMES, "nearest_node"]
    section = _section(_html(written), "Error budget")
    assert 'alt="error budget: share of the squared error per region"' in section
    for b, s in zip(rows, (*result.strategies, *result.reference)):
        assert b.shares == s.budget.classes + s.budget.split
        assert sum(x.share for x in b.shares[:len(CLASSES)]) == pytest.approx(1.0)
        assert sum(x.share for x in b.shares[len(CLASSES):]) == pytest.approx(1.0)
        assert [c.text for c in b.cells] == [f"{100 * x.share:.1f} %" for x in b.shares]
        for c, x in zip(b.cells, b.shares):
            if x.gain_db is not None:  # the PSNR with that region perfect, and the gain
                assert c.ci == f"\u2192 {x.psnr_if_perfect.value:.2f} dB ({x.gain_db:+.2f})"
                assert f'<span class="ci">{c.ci}</span>' in section
            else:
                assert c.ci == "" and EMPTY_PATH in c.title
    unseen = rows[0].cells[REGIONS.index("unseen")]
    assert unseen.text == "58.0 %" and f">{unseen.text}</span>" in section


def test_merging_section_reads_help_and_hurt(written):
    result, _, _ = written
    rows = report.merge_rows(result)
    assert [m.name for m in rows] == ["weighted_blending", "soft_z"]  # mesh_layering drew no second node here
    helps, hurts = rows
    assert helps.reading == "the second node helps by 0.50 dB on 12.0 % of the pixels"
    assert hurts.reading == "the second node hurts by 1.25 dB on 20.0 % of the pixels"
    assert (helps.with_second.text, helps.nearest_alone.text, helps.diff.text) == ("28.50", "28.00", "+0.50")
    assert helps.pooled_diff.text == "-0.50"  # 30.50 pooled against the reference's 31.00
    section = _section(_html(written), "Does merging help?")
    assert helps.reading in section and hurts.reading in section
    assert report.merge_reading(0.5, Value(None, "no pixels"), Value(20.0)) == "undefined on 50.0 % of the pixels: no pixels"


def test_strips_are_labelled_and_show_region_maps_with_a_legend(written):
    result, _, _ = written
    section = _section(_html(written), "Pictures")
    for st in result.strips:
        assert f'<h3 id="frame-{st.frame}">Frame {st.frame} <span class="reason">&mdash; {st.reason}</span></h3>' in section
        assert f'alt="region map of frame {st.frame}"' in section
    legends = re.findall(r'<ul class="legend">(.*?)</ul>', section, re.S)
    assert len(legends) == len(result.strips)
    for legend in legends:
        names = re.findall(r"</span>(\w+) <span", legend)
        assert names == [*CLASSES, "edges"]
    # each strategy's row names its PSNR on the frame
    s = result.strategies[0]
    assert f"{s.name}<span>{s.frames[4].psnr.value:.2f} dB</span>" in section
    legend = report.region_legend(result.strips[0].regions)
    assert [i.name for i in legend] == [*CLASSES, "edges"]
    assert legend[-1].text.startswith(f"{100 * 3 / SIZE:.1f} %")  # rows 10-12 of 32 are edges


def test_region_image_colours_and_hatches_edges():
    label = np.array([[0, 1], [2, 3]], dtype=np.int8)
    edges = np.array([[False, False], [True, True]])
    image = region_image(Regions(label=label, edges=edges))
    np.testing.assert_allclose(image[0, 0], REGION_COLOURS["background"])
    np.testing.assert_allclose(image[0, 1], REGION_COLOURS["unseen"])
    np.testing.assert_allclose(image[1, 0], REGION_COLOURS["seen_one"])  # (1 + 0) odd: class colour
    np.testing.assert_allclose(image[1, 1], EDGE_HATCH)  # (1 + 1) even: the hatch
    assert set(REGION_COLOURS) == set(REGIONS)


def test_top_view_is_drawn_in_the_plane_of_largest_spread(written):
    result, _, _ = written
    section = _section(_html(written), "Top view of the nodes and the path")
    assert re.search(r'<img class="plot" src="data:image/png;base64,[A-Za-z0-9+/=]{100,}" alt="top view', section)
    # eyes move along x and z at constant height, nodes at y = 1: x and z, seen from above
    assert report.top_view_plane(result) == (0, 2) and "here x and z" in section
    climb = np.array([[0.0, 0.0, 0.0], [0.1, 3.0, 1.0], [0.2, 6.0, 2.0]])
    assert report.top_view_axes(climb) == (1, 2)
    assert report.top_view_axes(np.zeros((3, 3))) == (0, 2)  # no spread: x and z
    bare = dataclasses.replace(result, cameras=(), nodes=())
    assert report.top_view_figure(bare) is None and report.top_view_plane(bare) is None


def test_markdown_has_pooled_psnr_regions_and_budget(written):
    result, _, md = written
    text = md.read_text(encoding="utf-8")
    assert "| PSNR (dB) | PSNR pooled (dB) |" in text
    regions = text.split("## Regions", 1)[1].split("##", 1)[0]
    rows = [line for line in regions.splitlines() if line.startswith("| `")]
    assert len(rows) == len(REGIONS) * (len(NAMES) + 1)
    first = rows[REGIONS.index("unseen")].split("|")
    assert first[1].strip() == "`mesh_layering`" and first[2].strip() == "unseen"
    assert first[3].strip() == "10.0 %" and first[6].strip() == f"{result.strategies[0].regions[1].psnr_pooled.value:.2f}"
    assert f"— ({EMPTY_PATH})" in regions
    budget = text.split("## Error budget", 1)[1].split("## Noise floor", 1)[0]
    line = next(l for l in budget.splitlines() if l.startswith("| `mesh_layering`"))
    assert "58.0 % \u2192 32.32 dB (+2.32)" in line and "| 30.00 |" in line
    assert "the second node helps by 0.50 dB on 12.0 % of the pixels" in budget
    assert "data:image" not in text


def test_top_view_ignores_rounding_in_flat_axes():
    # a level straight path along x whose interpolated eyes carry rounding in y: still drawn from above
    points = np.array([[-1.5, 1.7, 0.5], [-1.2, 1.7 + 1e-15, 0.5], [1.5, 1.7, 0.5 + 2e-16]])
    assert report.top_view_axes(points) == (0, 2)


def test_table_of_contents_links_every_section_frame_and_node(written):
    result, _, _ = written
    text = _html(written)
    toc = re.search(r'<nav class="toc".*?</nav>', text, re.S).group(0)
    links = re.findall(r'<a href="#([\w-]+)">', toc)
    assert links[:2] == ["strategies", "comparisons"] and set(links) == (
        {k for k, _ in report.SECTIONS} | {f"frame-{st.frame}" for st in result.strips}
        | {f"node-{n.index}" for n in result.nodes})
    ids = set(re.findall(r'\bid="([\w-]+)"', text))
    assert set(links) <= ids


def test_every_slider_starts_at_half_with_each_strategy_to_choose(written):
    result, _, _ = written
    section = _section(_html(written), "Pictures")
    assert section.count('<div class="compare"') == len(result.strips)
    for st in result.strips:
        options = re.search(rf'<select data-compare="compare-{st.frame}">(.*?)</select>', section, re.S).group(1)
        ids = re.findall(r'<option value="([\w-]+)">', options)
        assert ids == [report.synth_id(st.frame, s.name) for s in st.strategies]
        assert all(f'id="{i}"' in section for i in ids)  # each option names a picture of the strip
    assert 'type="range" min="0" max="100" value="50"' in section


def test_face_tiles_are_where_unfold_puts_each_face():
    s = 3
    faces = np.arange(6, dtype=np.float64)[:, None, None] * np.ones((6, s, s)) + 10.0
    cross = unfold(faces)
    tiles = report.face_tiles(s)
    assert sorted(tiles) == list(range(6))
    for f, (r, c) in tiles.items():
        np.testing.assert_array_equal(cross[r:r + s, c:c + s], faces[f])


def test_node_figure_names_faces_and_marks_skipped_ones(written):
    from matplotlib.figure import Figure

    result, _, _ = written
    node = result.nodes[1]  # -Z skipped
    size = node.color_image.shape[0] // 3
    ax = Figure().subplots()
    ax.imshow(node.color_image)
    pictures._label_faces(ax, node, size)
    texts = {t.get_text(): t.get_position() for t in ax.texts}
    assert set(texts) == {"+X", "-X", "+Y", "-Y", "+Z", "-Z\nskipped"}
    for f, (r, c) in report.face_tiles(size).items():
        x, y = texts[next(k for k in texts if k.startswith(FACE_NAMES[f]))]
        assert c <= x < c + size and r <= y < r + size  # each name inside its own face
    assert [p.get_hatch() for p in ax.patches] == [report.SKIPPED_HATCH]


def test_place_labels_keeps_labels_apart():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from harness.outputs.html import place_labels

    # a Pareto front's crowded corner: six points a few pixels apart, long labels
    points = [(1.0 + 0.02 * k, 30.0 + 0.03 * k) for k in range(6)]
    texts = [f"256 px bottomup {k}.5, 2n" for k in range(6)]

    def boxes(place) -> list:
        fig = Figure(figsize=(5, 4))
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        ax.scatter(*zip(*points))
        ax.set_xlim(0.5, 2.0)
        ax.set_ylim(29.0, 32.0)
        place(ax)
        renderer = fig.canvas.get_renderer()
        return [t.get_window_extent(renderer) for t in ax.texts]

    def overlaps(bs) -> int:
        return sum(a.overlaps(b) for i, a in enumerate(bs) for b in bs[i + 1:])

    naive = boxes(lambda ax: [ax.annotate(t, p, xytext=(5, 3), textcoords="offset points", fontsize=7)
                              for p, t in zip(points, texts)])
    placed = boxes(lambda ax: place_labels(ax, points, texts, fontsize=7))
    assert overlaps(naive) > 0  # the same offset for all: they pile up
    assert len(placed) == len(points) and overlaps(placed) == 0
