"""``ibr-harness bench --scaling``: the slope fits on synthetic costs, the scene files, and a tiny real grid's
scaling.json and scaling.html."""
from __future__ import annotations

import json

import numpy as np
import pytest

from harness.errors import UserError
from harness.measure import scaling
from harness.measure.bench_report import write_scaling
from harness.measure.scaling import Config, ScalingPlan, fit_line, fit_slope
from harness.scene.spec import load_scene

FACTOR_KEYS = ["size", "cost", "points", "slope", "cpu_slope", "rss_slope"]
POINT_KEYS = ["value", "label", "frames", "wall_s", "cpu_s", "peak_rss_bytes", "wall_per_frame_s", "cpu_per_frame_s",
              "startup_s", "wall_per_pixel_s"]
SLOPES = ["frames_slope", "resolution_slope", "face_resolution_slope", "nodes_slope", "strategies_slope"]


@pytest.mark.parametrize("slope", [0.5, 1.0, 1.1, 2.0])
def test_fit_slope_recovers_a_power_law(slope):
    x = np.array([128, 256, 512, 1024, 1920 * 1080], dtype=float)
    assert fit_slope(x, 3e-6 * x**slope) == pytest.approx(slope, abs=1e-9)


def test_fit_slope_is_least_squares_through_noise():
    rng = np.random.default_rng(0)
    x = np.geomspace(60, 1000, 12)
    y = 0.02 * x * np.exp(rng.normal(0, 0.02, x.size))
    assert fit_slope(x, y) == pytest.approx(1.0, abs=0.05)
    assert fit_slope(x, y) == pytest.approx(np.polyfit(np.log(x), np.log(y), 1)[0])


@pytest.mark.parametrize("sizes, costs", [([256], [1.0]), ([256, 256], [1.0, 2.0]), ([128, 256], [1.0, -0.1]),
                                          ([128, 256], [1.0, None]), ([128, 256], [0.0, 1.0])])
def test_fit_slope_is_none_where_undefined(sizes, costs):
    assert fit_slope(sizes, [np.nan if c is None else c for c in costs]) is None


def test_fit_line_separates_start_up_from_cost_per_frame():
    frames = np.array([60, 125, 250, 500, 1000])
    a, b = fit_line(frames, 7.5 + 0.04 * frames)
    assert (a, b) == (pytest.approx(7.5), pytest.approx(0.04))
    # The total time's slope is below 1 because of the start-up; the marginal cost is what scales.
    assert fit_slope(frames, 7.5 + 0.04 * frames) < 0.9


def test_scene_toml_varies_one_factor_and_keeps_the_scene(tmp_path):
    spec = load_scene("stonehenge")
    path = spec.path("paper")
    toml = tmp_path / "stonehenge.toml"
    toml.write_text(scaling.scaling_scene_toml(spec, path, Config(30, (1920, 1080), 64, 5, 2), spp=3))
    got = load_scene(toml)
    assert got.mitsuba == spec.mitsuba and got.up == pytest.approx(spec.up)
    assert got.render.face_resolution == 64 and got.render.spp == 3
    (p,) = got.paths
    assert (p.name, p.frames, p.resolution, p.keys) == ("paper", 30, (1920, 1080), path.keys)
    assert len(got.nodes) == 5
    # Spread along the path's eyes: its ends are the two scene nodes, the rest between.
    assert np.allclose(got.nodes[0], spec.nodes[0]) and np.allclose(got.nodes[-1], spec.nodes[1])
    assert all(-1.5 <= c[0] <= 1.5 and c[1:] == (1.7, 0.5) for c in got.nodes)


def test_a_path_with_one_eye_cannot_spread_nodes(tmp_path):
    spec = load_scene("stonehenge")
    one = spec.path("paper").keys[-2:]  # two keys at the same eye, turning
    path = type(spec.path("paper"))("turn", 2, 60.0, (32, 32), one)
    with pytest.raises(UserError, match="two distinct key eyes"):
        scaling.scaling_scene_toml(spec, path, Config(2, (32, 32), 16, 2, 1), spp=1)


def _tiny_plan() -> ScalingPlan:
    """The quick grid cut to two configurations: the base at its frame pair, every factor's one value."""
    base = Config(2, (16, 16), 16, 2, 1)
    return ScalingPlan("short", base, (1, 2), (1, 2), ((16, 16),), (16,), (2,), (1,), 1, 0, 1, True)


def test_a_tiny_real_grid_writes_the_scaling_table(tmp_path, mitsuba_variant):
    result = scaling.run_scaling("stonehenge", quick=True, variant=mitsuba_variant, plan=_tiny_plan())
    json_path, html_path = write_scaling(result, tmp_path)
    doc = json.loads(json_path.read_text())
    assert (doc["benchmark"], doc["quick"], doc["scene"]) == ("scaling", True, "stonehenge")
    s = doc["scaling"]
    assert (s["spp"], s["frame_pair"], s["path"]) == (1, [1, 2], "short")
    assert list(s["factors"]) == list(scaling.FACTORS) and list(s["slopes"]) == SLOPES
    for name, f in s["factors"].items():
        assert list(f)[:len(FACTOR_KEYS)] == FACTOR_KEYS
        for p in f["points"]:
            assert list(p) == POINT_KEYS
            assert all(w > 0 for w in p["wall_s"]) and all(m > 10**7 for m in p["peak_rss_bytes"])
    frames = s["factors"]["frames"]
    assert [p["frames"] for p in frames["points"]] == [[1], [2]] and frames["slope"] is not None
    assert set(frames["line"]) == {"startup_s", "wall_per_frame_s"}
    (res,) = s["factors"]["resolution"]["points"]
    # The base configuration is run once and shared: the resolution point is the frames factor's two runs.
    assert res["wall_s"] == [p["wall_s"][0] for p in frames["points"]]
    assert res["wall_per_frame_s"] == pytest.approx(res["wall_s"][1] - res["wall_s"][0])
    assert res["wall_per_pixel_s"] == pytest.approx(res["wall_per_frame_s"] / 256)
    assert s["slopes"]["resolution_slope"] is None  # one point has no slope
    assert s["hd"] is None and s["targets_met"] == {"resolution_slope": None, "per_pixel_1024_vs_256": None}
    html = html_path.read_text()
    assert "cost against the work" in html and html.count("data:image/png;base64,") == 1
