"""``ibr-harness bench``: the quick run's bench.json and bench.html, and the Pareto front."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from harness.bench import pareto_front
from harness.cli import main
from ibr.merge import PAPER_STRATEGIES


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
    assert doc["quick"] is True and doc["frames"]["path"] == "short" and doc["frames"]["step"] >= 1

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
