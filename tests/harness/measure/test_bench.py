"""``ibr-harness bench``: the quick run's bench.json and bench.html, and the Pareto front."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from harness.measure import bench
from harness.measure import bench_report
from harness.measure.bench import pareto_front
from harness.cli import main
from harness.measure.levers import LeverPoint
from harness.measure.raster_floor import FloorTiming
from ibr.strategies import PAPER_FPS
from ibr.merge import PAPER_STRATEGIES, STRATEGIES

POINT_KEYS = ["face_resolution", "method", "max_error_px", "label", "nodes", "strategy", "triangles",
              "measured_max_px", "psnr", "ssim", "flip", "ms_per_frame", "ms_mean", "ms_synthesis_only",
              "preprocess_s", "triangle_bytes", "texture_bytes", "pareto", "pareto_ssim", "pareto_flip"]
"""bench.json's keys of a point, in order: what consumers of earlier bench.json files read."""
HEADLINE_KEYS = ["synthesis_vs_render", "synthesis_vs_render_strategy", "render_ms_per_frame",
                 "synthesis_ms_per_frame", "fps", "fps_of_median_frame", "paper_fps", "paper_triangles",
                 "paper_triangulation", "warm_run_s", "cold_run_s", "reprojection_vs_floor", "scoring_ms_per_frame"]
DOCUMENT_KEYS = ["format", "benchmark", "quick", "scene", "created", "package_version", "machine", "headline",
                 "targets", "targets_met", "frames", "render", "synthesis_vs_render", "timing_note",
                 "memory_peak_rss_bytes", "end_to_end", "floor", "points", "levers", "levers_note"]
LEVER_KEYS = ["lever", "command", "best_strategy", "best_pooled_psnr", "tear_coverage", "ms_synthesis",
              "face_resolutions", "nodes", "cold_run_s", "warm_run_s", "cold_cpu_s", "warm_cpu_s"]


def _point(j: int, strategy: str, nodes: int = 2) -> bench.BenchPoint:
    return bench.BenchPoint(
        face_resolution=64, method="bottomup", max_error_px=0.5, label="64 px bottomup 0.5", nodes=nodes,
        strategy=strategy, triangles=1000 + j, measured_max_px=0.4, psnr=None if j == 5 else 20.0 + j,
        ssim=0.8, flip=0.2, ms_per_frame=2.0 + j, ms_mean=2.1 + j, ms_synthesis_only=1.5 + j, preprocess_s=0.3,
        triangle_bytes=36_000, texture_bytes=1_000_000, pareto=j < 3, pareto_ssim=j == 0, pareto_flip=j == 0)


def _result() -> bench.BenchResult:
    """A hand-made bench run: the paper configuration's strategies, then two 1-node points."""
    plan = bench.quick_plan()
    points = tuple(_point(j, s) for j, s in enumerate(STRATEGIES))
    points += (_point(len(points), "mesh_layering", 1), _point(len(points) + 1, "mesh_layering", 1))
    return bench.BenchResult(
        scene="stonehenge", quick=True, created="2026-12-15T00:00:00+00:00", package_version="0.1.0", plan=plan,
        machine=bench.Machine(cores=2, gl_renderer="llvmpipe", variant="scalar_rgb", cpu="cpu", lp_num_threads="2",
                              python="3.12", load_average_start=1.0, load_average_end=1.5),
        frames=bench.Frames(path="short", path_frames=6, step=2, sweep_frames=(0, 2, 4), resolution=(64, 48)),
        render=bench.RenderTiming(spp=4, integrator="path", ms_per_frame=400.0, ms_per_frame_each=(390.0, 400.0, 410.0)),
        end_to_end=bench.EndToEnd(command="ibr-harness run stonehenge", cold_run_s=20.0, warm_run_s=70.0),
        floor=FloorTiming(reprojection_ms=4.0, floor_ms=2.0, ratio=2.0, triangles=30000, size=256, repeats=40,
                          renderer="llvmpipe"),
        memory_peak_rss_bytes={"start": 10**8, "end": 2 * 10**8},
        headline=bench.Headline(
            synthesis_vs_render=400.0 / points[len(STRATEGIES) - 1].ms_per_frame,
            synthesis_vs_render_strategy=STRATEGIES[-1], render_ms_per_frame=400.0,
            synthesis_ms_per_frame=points[len(STRATEGIES) - 1].ms_per_frame,
            fps={s: 100.0 + k for k, s in enumerate(PAPER_STRATEGIES)},
            fps_of_median_frame={s: 101.0 + k for k, s in enumerate(PAPER_STRATEGIES)}, paper_fps=dict(PAPER_FPS),
            paper_triangles=points[0].triangles, paper_triangulation=plan.paper, warm_run_s=70.0, cold_run_s=20.0,
            reprojection_vs_floor=2.0, scoring_ms_per_frame=120.0),
        points=points, levers=tuple(_lever(lever, k) for k, lever in enumerate(plan.levers)))


def _lever(lever, k: int) -> LeverPoint:
    return LeverPoint(lever=lever.name, command="ibr-harness run stonehenge " + " ".join(lever.args),
                      best_strategy="soft_z", best_pooled_psnr=22.0 + k, tear_coverage=0.01, ms_synthesis=10.0 + k,
                      face_resolutions=(256, 256), nodes=2, cold_run_s=20.0, warm_run_s=70.0, cold_cpu_s=30.0,
                      warm_cpu_s=60.0)


def test_document_keeps_the_bench_json_keys():
    result = _result()
    doc = bench.bench_document(result)
    assert list(doc) == DOCUMENT_KEYS
    assert list(doc["headline"]) == HEADLINE_KEYS and all(list(p) == POINT_KEYS for p in doc["points"])
    assert doc["headline"]["paper_triangulation"] == {"method": "bottomup", "max_error_px": 0.5,
                                                      "face_resolution": 64, "why": result.plan.paper_note}
    assert doc["targets"] == {"synthesis_vs_render": 100.0, "warm_run_s": 40.0, "cold_run_s": 120.0,
                              "reprojection_vs_floor": 1.5}
    assert doc["targets_met"] == {"synthesis_vs_render": False, "warm_run_s": False, "cold_run_s": True,
                                  "reprojection_vs_floor": False}
    assert doc["floor"]["ratio"] == 2.0 and doc["floor"]["triangles"] == 30000
    assert all(list(p) == LEVER_KEYS for p in doc["levers"]) and doc["levers"][0]["lever"] == "paper configuration"
    assert list(doc["synthesis_vs_render"]) == list(STRATEGIES)
    assert doc["synthesis_vs_render"]["mesh_layering"] == pytest.approx(400.0 / 2.0)
    assert doc["frames"]["sweep_frames"] == [0, 2, 4] and doc["frames"]["resolution"] == [64, 48]
    assert "every 2th frame" in doc["frames"]["note"]
    assert set(doc["render"]) == {"spp", "integrator", "ms_per_frame", "ms_per_frame_each", "note"}
    assert set(doc["end_to_end"]) == {"command", "cold_run_s", "warm_run_s", "note"}
    assert json.loads(json.dumps(doc, allow_nan=False)) == doc  # plain JSON, nothing typed left


def test_write_bench_writes_both_files_from_a_typed_result(tmp_path):
    json_path, html_path = bench_report.write_bench(_result(), tmp_path / "out")
    assert json.loads(json_path.read_text()) == bench.bench_document(_result())
    html = html_path.read_text()
    assert len(re.findall(r'<img[^>]*\ssrc="data:image/png;base64,', html)) == 4  # levers, Pareto, fps, times
    assert "<td>\u2014</td>" in html  # the undefined PSNR
    assert "+ supersample 2</td><td class=\"l\">soft_z</td><td>23.00</td>" in html  # the levers table's 2nd row
    assert html.count('<tr class="front">') == 3 and "warm ibr-harness run</td><td>70.0 s" in html


def test_pareto_front_matches_brute_force():
    rng = np.random.default_rng(7)
    cost, quality = rng.uniform(1, 10, 40), rng.uniform(10, 30, 40)
    cost[5], quality[5] = cost[3], quality[3]  # a tie: neither dominates the other, both may be on the front
    quality[9] = np.nan
    front = pareto_front(cost, quality)
    for i in range(40):
        dominated = any(cost[j] <= cost[i] and quality[j] >= quality[i] and (cost[j] < cost[i] or quality[j] > quality[i])
                        for j in range(40) if j != i and np.isfinite(quality[j]))
        assert front[i] == (np.isfinite(quality[i]) and not dominated), i
    # Hand-made: (1, 10) and (2, 20) are the front; (3, 15) is beaten by (2, 20).
    np.testing.assert_array_equal(pareto_front([1, 2, 3], [10, 20, 15]), [True, True, False])
    with pytest.raises(ValueError, match="one length"):
        pareto_front([1, 2], [1])


@pytest.mark.slow
def test_bench_quick_writes_json_and_self_contained_html(tmp_path, capsys, mitsuba_variant, gl_ctx):
    out = tmp_path / "bench"
    rc = main(["bench", "--quick", "--out", str(out), "--cache-dir", str(tmp_path / "cache"),
               "--variant", mitsuba_variant])
    stdout, err = capsys.readouterr()
    assert rc == 0, err
    assert "faster than rendering" in stdout and str(out / "bench.html") in stdout
    doc = json.loads((out / "bench.json").read_text())

    m = doc["machine"]
    assert isinstance(m["cores"], int) and m["cores"] >= 1
    assert m["variant"] == mitsuba_variant and m["gl_renderer"] and isinstance(m["cpu"], str)
    h = doc["headline"]
    assert h["synthesis_vs_render"] > 0
    assert set(h["fps"]) == set(PAPER_STRATEGIES) and all(v > 0 for v in h["fps"].values())
    assert h["paper_fps"]["mesh_layering"] == 9.59 and h["paper_fps"]["positional_weighted"] == 3.53
    assert 0 < h["warm_run_s"] and 0 < h["cold_run_s"]
    # The floor is measured at the paper's sizes even in quick mode; scoring as the run scores a frame.
    assert h["reprojection_vs_floor"] == doc["floor"]["ratio"] > 0 and doc["floor"]["size"] == 256
    assert 25_000 <= doc["floor"]["triangles"] <= 35_000
    assert h["scoring_ms_per_frame"] > 0
    assert h["render_ms_per_frame"] == pytest.approx(np.median(doc["render"]["ms_per_frame_each"]))
    assert doc["quick"] is True and doc["frames"]["path"] == "short" and doc["frames"]["step"] >= 1
    # The levers: the paper's configuration (the headline's end-to-end run) and supersampling on the same faces.
    paper, k2 = doc["levers"]
    assert paper["lever"] == "paper configuration" and k2["lever"] == "+ supersample 2"
    assert (h["cold_run_s"], h["warm_run_s"]) == (paper["cold_run_s"], paper["warm_run_s"])
    assert "--supersample 2" in k2["command"] and k2["face_resolutions"] == paper["face_resolutions"]
    assert all(p["best_pooled_psnr"] > 10 and p["ms_synthesis"] > 0 and 0 < p["warm_cpu_s"] for p in (paper, k2))

    points = doc["points"]
    assert len(points) >= 8
    keys = {"face_resolution", "method", "nodes", "strategy", "triangles", "psnr", "ssim", "flip", "ms_per_frame",
            "preprocess_s", "triangle_bytes", "texture_bytes", "pareto"}
    for p in points:
        assert keys <= set(p)
        assert isinstance(p["pareto"], bool) and p["nodes"] in (1, 2)
        assert p["ms_per_frame"] > 0 and p["triangles"] > 0 and p["texture_bytes"] > 0
        assert p["psnr"] is None or 5 < p["psnr"] < 60  # display images against truth: neither blank nor identical
    assert {p["nodes"] for p in points} == {1, 2} and len({p["face_resolution"] for p in points}) >= 2
    # The front flags are consistent: no front point is dominated, every other point is.
    scored = [p for p in points if p["psnr"] is not None]
    for p in scored:
        beaten = any(q["ms_per_frame"] <= p["ms_per_frame"] and q["psnr"] >= p["psnr"]
                     and (q["ms_per_frame"] < p["ms_per_frame"] or q["psnr"] > p["psnr"]) for q in scored)
        assert p["pareto"] == (not beaten), p
    assert any(p["pareto"] for p in points)

    html = (out / "bench.html").read_text()
    srcs = re.findall(r'<img[^>]*\ssrc="([^"]*)"', html)
    assert len(srcs) >= 3 and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "http://" not in html and "https://" not in html  # nothing to fetch
    assert not [f for f in out.iterdir() if f.name.startswith(".")]  # no temporaries left behind
