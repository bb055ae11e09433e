"""The evaluation chain end to end on a small real scene, metrics.json, and the regression gate."""
import copy
import json

import numpy as np
import pytest

from harness.cache import Cache
from harness.evaluate import RunConfig, evaluate
from harness.spec import with_settings
from harness.errors import UserError
from harness.gate import Tolerances, compare
from harness.metrics import Value
from harness.spec import load_scene
from harness.store import read_json, to_document, write_json
from ibr.cubemap import unfold
from ibr.merge import STRATEGIES


@pytest.fixture(scope="module")
def small_run(mitsuba_variant, tmp_path_factory):
    spec = with_settings(load_scene("spheres"), face_resolution=32, spp=4)
    cache = Cache(tmp_path_factory.mktemp("cache"))
    result = evaluate(spec, spec.path("short"), config=RunConfig(noise_frames=2, workers=0),
                      variant=mitsuba_variant, cache=cache, progress=False)
    return spec, result


def test_every_strategy_is_scored_on_every_frame(small_run):
    spec, result = small_run
    assert [s.name for s in result.strategies] == list(STRATEGIES)
    for s in result.strategies:
        assert len(s.frames) == spec.path("short").frames
        for f in s.frames:
            # Synthesis never equals a Monte Carlo render: every metric is defined and in range.
            assert 5.0 < f.psnr.value < 80.0 and -1.0 <= f.ssim.value <= 1.0 and 0.0 <= f.flip.value <= 1.0
            assert 0.0 <= f.tear_coverage.value <= 1.0
            assert f.ms_total >= f.ms_synthesis > 0
        assert s.psnr.lo <= s.psnr.mean <= s.psnr.hi
    assert result.uploads == 2  # both nodes stay in the working set along the path
    assert len(result.single_node_tears) == 2
    # Two nodes fill at least what the better single node fills, frame by frame.
    for i in range(result.frames):
        best_single = min(t[i].value for t in result.single_node_tears)
        assert result.strategies[0].frames[i].tear_coverage.value <= best_single + 1e-12


def test_noise_floor_and_render_time_are_measured(small_run):
    _, result = small_run
    nf = result.noise_floor
    # Two seeds at 4 spp disagree (finite PSNR) but far less than synthesis does.
    assert nf.psnr.mean is not None and nf.psnr.mean > max(s.psnr.mean for s in result.strategies)
    assert result.render_ms_per_frame.mean > 0


def test_metrics_json_is_strict_and_complete(small_run, tmp_path):
    _, result = small_run
    doc = to_document(result)
    write_json(tmp_path / "metrics.json", doc)
    back = json.loads((tmp_path / "metrics.json").read_text())  # strict: no NaN tokens allowed
    for key in ("scene", "path", "variant", "gl_renderer", "resolution", "frames", "noise_floor", "strategies"):
        assert key in back
    s = back["strategies"]["positional_weighted"]
    assert len(s["per_frame"]) == result.frames and len(s["psnr_ci95"]) == 2
    assert "per_frame" not in to_document(result, per_frame=False)["strategies"]["positional_weighted"]
    assert not list(tmp_path.glob(".*tmp"))


def test_undefined_values_become_null_with_a_reason(small_run):
    _, result = small_run
    import dataclasses

    s = result.strategies[0]
    f0 = dataclasses.replace(s.frames[0], psnr=Value(None, "identical images (PSNR is +inf)"))
    broken = dataclasses.replace(result, strategies=(dataclasses.replace(s, frames=(f0,) + s.frames[1:]),))
    d = to_document(broken)["strategies"][s.name]["per_frame"][0]
    assert d["psnr"] is None and "identical" in d["psnr_reason"]
    json.dumps(to_document(broken), allow_nan=False)


def test_gate_fails_on_a_degraded_run_and_passes_an_improved_one(small_run):
    _, result = small_run
    base = to_document(result, per_frame=False)
    assert all(f.passed for f in compare(base, base))
    worse = copy.deepcopy(base)
    worse["strategies"]["binary_merge"]["psnr"] -= 1.0
    worse["strategies"]["soft_z"]["flip"] += 0.05
    failed = [(f.strategy, f.metric) for f in compare(base, worse) if not f.passed]
    assert failed == [("binary_merge", "psnr"), ("soft_z", "flip")]
    better = copy.deepcopy(base)
    better["strategies"]["binary_merge"]["psnr"] += 3.0
    better["strategies"]["soft_z"]["tear_coverage"] = 0.0
    assert all(f.passed for f in compare(base, better))
    # A tolerance wide enough lets the drop through.
    assert all(f.passed for f in compare(base, worse, Tolerances(psnr_db=2.0, flip=0.1)))


def test_unreadable_baseline_is_a_user_error(tmp_path):
    (tmp_path / "b.json").write_text("{not json")
    with pytest.raises(UserError, match="not readable JSON"):
        read_json(tmp_path / "b.json")
    with pytest.raises(UserError, match="does not exist"):
        read_json(tmp_path / "missing.json")


def test_run_config_rejects_bad_options():
    with pytest.raises(UserError, match="unknown strategy"):
        RunConfig(strategies=("mesh_layering", "nope"))
    with pytest.raises(UserError, match="method"):
        RunConfig(method="voronoi")
    with pytest.raises(UserError, match="spp"):
        with_settings(load_scene("spheres"), spp=0)


def test_unfold_places_faces_in_a_cross():
    faces = np.arange(6, dtype=float)[:, None, None] * np.ones((6, 2, 2))
    cross = unfold(faces)
    assert cross.shape == (6, 8)
    assert cross[0, 6] == 2 and cross[2, 0] == 0 and cross[2, 2] == 4 and cross[2, 4] == 1
    assert cross[2, 6] == 5 and cross[4, 6] == 3 and np.isnan(cross[0, 0])
