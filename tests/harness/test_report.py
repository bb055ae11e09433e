"""The run report: written atomically, self-contained, and a real browser shows its pictures."""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
import subprocess
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from harness import report
from harness.metrics import Value
from harness.results import (FrameScore, NodeSummary, NoiseFloor, Provenance, RunResult, StrategyImages,
                             StrategyResult, Strip)
from harness.stats import mean_ci, paired
from ibr.merge import PAPER_STRATEGIES

NAMES = ("mesh_layering", "weighted_blending", "soft_z")
FRAMES = 5
SIZE = 32
UNDEFINED = "identical images on this frame"
CHROMIUM = Path("/usr/bin/chromium")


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

    def strategy_images(name: str) -> StrategyImages:
        w = rng.uniform(0, 1, (SIZE, SIZE, 2))
        return StrategyImages(name=name, image=rng.uniform(0, 1, (SIZE, SIZE, 3)),
                              error=rng.uniform(0, 1, (SIZE, SIZE)), tear=rng.uniform(0, 1, (SIZE, SIZE)) < 0.1,
                              contributions=w / w.sum(axis=2, keepdims=True), nodes=(0, 1))

    strips = tuple(Strip(frame=f, truth=rng.uniform(0, 1, (SIZE, SIZE, 3)),
                         strategies=tuple(strategy_images(n) for n in NAMES)) for f in (0, 4))
    s = 8
    quality = rng.uniform(0, 1, (3 * s, 4 * s))
    quality[:s, :s] = np.nan  # the unfolded cross's empty corner
    nodes = tuple(NodeSummary(index=k, center=(float(k), 1.0, 0.5), triangles=1200 + k, tear_triangles=30,
                              error_px_max=0.45, seconds=0.8, quality_image=quality,
                              color_image=rng.uniform(0, 1, (3 * s, 4 * s, 3))) for k in range(2))
    return RunResult(
        scene="spheres", path="orbit", frames=FRAMES,
        provenance=Provenance(scene_hash="abc123", variant="llvm_ad_rgb", gl_renderer="llvmpipe (LLVM 19)",
                              spp=64, face_resolution=32, resolution=(SIZE, SIZE),
                              triangulation="bottomup 0.5 px", package_version="0.1.0", git_commit=None,
                              created="2026-12-13T20:00:00+00:00"),
        strategies=tuple(strategies), comparisons=comparisons,
        noise_floor=NoiseFloor(psnr=mean_ci([38.0, 38.4]), ssim=mean_ci([0.99, 0.991]),
                               flip=mean_ci([0.01, 0.012]), frames=(0, 4)),
        single_node_tears=tuple(tuple(Value(0.2 + 0.05 * j + 0.01 * i) for i in range(FRAMES)) for j in range(2)),
        single_node_nodes=(0, 1), render_ms_per_frame=mean_ci([900.0, 950.0, 1000.0]),
        strips=strips, nodes=nodes, uploads=2)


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
    assert "<script" not in text.lower() and "<link" not in text.lower()
    imgs = re.findall(r"<img\b[^>]*>", text)
    # truth + 3 strategies x 4 pictures per strip, 2 strips; curves, tradeoff, 2 node figures
    assert len(imgs) == 2 * (1 + 3 * 4) + 2 + 2
    for tag in imgs:
        assert re.search(r'src="data:image/png;base64,[A-Za-z0-9+/=]{100,}"', tag), tag[:120]


def test_html_names_strategies_and_explains_undefined_values(written):
    result, html, _ = written
    text = html.read_text(encoding="utf-8")
    for name in NAMES:
        assert name in text
    # the frame where soft_z's PSNR is undefined: a dash whose tooltip gives the reason
    assert f'<span title="{UNDEFINED}">{report.DASH}</span>' in text
    # the strategy table says the mean left that frame out, and why
    assert f"the others are undefined: {UNDEFINED}" in text
    headings = re.findall(r"<h2>(.*?)</h2>", text)
    assert [h.split(". ", 1)[1] for h in headings] == [
        "Strategies", "Metrics along the path", "Pictures", "Triangle quality (paper Figure 11)",
        "Node contributions", "Noise floor", "Run time against error", "Provenance"]
    for field in ("scene_hash", "variant", "gl_renderer", "spp", "face_resolution", "resolution",
                  "triangulation", "package_version", "git_commit", "created", "uploads"):
        assert f">{field}</th>" in text
    # the paper's fps appears next to ours for the paper strategies only
    assert tuple(report.PAPER_FPS) == PAPER_STRATEGIES
    assert ">9.59</span>" in text and ">3.58</span>" in text and ">4.27</span>" not in text


def test_summary_names_best_and_respects_uncertainty():
    result = _run_result()
    text = report.summary(result)
    assert text.startswith("Best by mean PSNR: soft_z")  # 34 dB against 30 and 32, 0.5 dB noise
    assert "significantly better than mesh_layering" in text and "tied" not in text
    # two strategies whose per-frame difference straddles zero are a tie, not a win
    a, b = result.strategies[0], result.strategies[1]
    b_close = StrategyResult(b.name, b.source, b.frames, a.psnr, b.ssim, b.flip, b.tear_coverage,
                             b.ms_per_frame, b.ms_synthesis)
    vals_a = [f.psnr.value for f in a.frames]
    jitter = [v + d for v, d in zip(vals_a, (0.3, -0.2, 0.1, -0.3, 0.15))]
    tie = dataclasses.replace(result, strategies=(a, b_close),
                              comparisons=(paired(a.name, vals_a, b.name, jitter),))
    assert tie.comparisons[0].verdict == "tie"
    assert "tied with" in report.summary(tie) and "significantly" not in report.summary(tie)
    # a best strategy whose interval reaches the noise floor is flagged: its lead there is noise
    assert "noise floor" not in text
    floor = dataclasses.replace(result.noise_floor, psnr=mean_ci([33.0, 34.0]))
    assert "reaches the noise floor" in report.summary(dataclasses.replace(result, noise_floor=floor))


def test_markdown_has_table_floor_ratio_and_relative_links(written):
    result, _, md = written
    text = md.read_text(encoding="utf-8")
    table = [line for line in text.splitlines() if line.startswith("| `")]
    assert [line.split("|")[1].strip(" `") for line in table] == list(NAMES)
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

    monkeypatch.setattr(report._HTML, "render", broken)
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
    monkeypatch.setattr(report, "render_html", lambda result: "new html")
    monkeypatch.setattr(report, "render_markdown", lambda result: "new md")
    with pytest.raises(KeyboardInterrupt):
        report.write_report(_run_result(), tmp_path)
    assert (tmp_path / "report.html").read_text() == "old html"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.html"]
    monkeypatch.setattr(ibr.atomic.os, "replace", real_replace)
    report.write_report(_run_result(), tmp_path)
    assert (tmp_path / "report.html").read_text() == "new html"


def test_undefined_mean_shows_dash_with_every_reason():
    frames = [Value(None, "empty mask"), Value(None, "identical images")]
    cell = report._estimate_cell(mean_ci([None, None]), 2, frames)
    assert cell.text == report.DASH and cell.ci == ""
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


@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium: apt-get install chromium")
def test_chromium_shows_the_pictures(written, tmp_path):
    _, html, _ = written
    shot = tmp_path / "shot.png"
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--hide-scrollbars", f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}",
           "--window-size=1200,2000", html.resolve().as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert shot.exists(), f"chromium wrote no screenshot (rc {proc.returncode}): {proc.stderr[-2000:]}"
    keep = os.environ.get("IBR_REPORT_SHOT")  # to look at the screenshot by hand
    if keep:
        shutil.copy(shot, keep)
    px = matplotlib.image.imread(shot)[..., :3]
    assert px.shape[:2] == (2000, 1200)
    flat = (np.round(px * 255).astype(np.int32) @ np.array([65536, 256, 1])).ravel()
    # the random 32x32 pictures and plots give thousands of colours; a blank or text-only page gives few
    assert np.unique(flat).size > 2000
    assert float(px.std()) > 0.05  # not a blank page
    # the metric curves and pictures bring saturated colour that the page's grey CSS does not have
    saturation = px.max(axis=2) - px.min(axis=2)
    assert float(np.mean(saturation > 0.5)) > 0.01
