"""The evaluation chain end to end on a small real scene, metrics.json, and the regression gate."""
import copy
import json

import numpy as np
import pytest

from harness.score import metrics
from harness.render.cache import Cache
from harness.evaluate.config import REFERENCE, RunConfig
from harness.evaluate.run import evaluate
from harness.evaluate.scoring import ScoreJob, score_frame
from harness.score.regions import CLASSES, REGIONS, Regions
from harness.scene.spec import with_settings
from harness.errors import UserError
from harness.outputs.gate import Tolerances, compare
from harness.score.metrics import Value
from harness.scene.spec import load_scene
from harness.outputs.store import read_json, to_document, write_json
from ibr.cubemap import unfold
from ibr.merge import STRATEGIES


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
    for key in ("scene", "path", "variant", "gl_renderer", "cpu", "resolution", "frames", "noise_floor", "strategies"):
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


# Regions, pooled scores, budget, reference row, second node, pixel comparisons, strips (issue 10).

def test_region_scores_match_an_independent_recomputation_on_the_strip_frames(small_run):
    _, result = small_run
    assert {s.frame for s in result.strips} >= {0, result.frames // 2, result.frames - 1}
    for strip in result.strips:
        assert strip.regions is not None and strip.regions.label.shape == strip.truth.shape[:2]
        for j, images in enumerate(strip.strategies):
            frame = result.strategies[j].frames[strip.frame]
            _, fmap = metrics.flip(strip.truth, images.image)
            for r in frame.regions:
                mask = strip.regions.mask(r.name)
                assert r.pixels == mask.sum()
                if not mask.any():
                    assert r.psnr.value is None and "empty" in r.psnr.reason
                    continue
                # Same quantities from the pictures: display images, their own FLIP map.
                expected = metrics.psnr(strip.truth, images.image, data_range=1.0, mask=mask)
                np.testing.assert_allclose(r.psnr.value, expected.value, rtol=1e-12)
                np.testing.assert_allclose(r.flip.value, fmap[mask].mean(), rtol=1e-6)  # float32 FLIP map


def test_region_fractions_cover_the_frame_and_pooled_psnr_pools_frame_mse(small_run):
    _, result = small_run
    for s in result.strategies + result.reference:
        by = {r.name: r for r in s.regions}
        assert list(by) == list(REGIONS)
        np.testing.assert_allclose(sum(by[c].fraction for c in CLASSES), 1.0, rtol=1e-12)
        np.testing.assert_allclose(by["edges"].fraction + by["interior"].fraction, 1.0, rtol=1e-12)
        # Every frame has the same pixel count: the pooled MSE is the mean of the frames' MSEs.
        mse = np.mean([10 ** (-f.psnr.value / 10) for f in s.frames])
        np.testing.assert_allclose(s.psnr_pooled.value, -10 * np.log10(mse), rtol=1e-9)
        assert s.psnr_pooled.value <= s.psnr.mean + 1e-9  # pooling weights the worst frames most (Jensen)


def test_budget_shares_sum_to_one_and_fixing_a_region_never_loses(small_run):
    _, result = small_run
    floor = result.noise_floor
    assert floor.mse_pooled > 0 and floor.psnr_pooled.value > max(s.psnr_pooled.value for s in result.strategies)
    for s in result.strategies:
        b = s.budget
        assert b.psnr_pooled == s.psnr_pooled and b.noise_variance == floor.mse_pooled / 2
        for part in (b.classes, b.split):
            np.testing.assert_allclose(sum(x.share for x in part), 1.0, rtol=1e-9)
        for x in b.classes + b.split + (b.view_dependent,):
            k = REGIONS.index(x.region)
            region = s.regions[k]
            if region.mse is None:
                assert x.share == 0 and x.psnr_if_perfect.value is None
            else:
                # the target is the truth's own noise in the region (half the two seeds' difference there)
                target = floor.region_variance[k] if floor.region_variance[k] is not None else floor.variance
                assert x.gain_db >= -1e-9 and (x.gain_db > 0) == (region.mse > target)


def test_noise_corrected_scores_subtract_the_truths_noise_per_class(small_run):
    _, result = small_run
    floor = result.noise_floor
    assert floor.variance == floor.mse_pooled / 2 and len(floor.region_variance) == len(REGIONS)
    # the classes partition the noise frames' pixels: their variances, weighted by pixels, give the pooled one
    assert floor.perfect_psnr.value == pytest.approx(floor.psnr_pooled.value + 10 * np.log10(2), abs=1e-9)
    for s in result.strategies:
        n = s.noise_corrected
        noise = sum((floor.region_variance[k] if floor.region_variance[k] is not None else floor.variance)
                    * 3 * f.regions[k].pixels for f in s.frames for k in range(len(CLASSES)))
        clean = sum(f.sq_error for f in s.frames) - noise
        assert clean > 0  # these strategies' errors are far above the truth's noise
        values = 3 * sum(f.pixels for f in s.frames)
        assert n.psnr_pooled.value == pytest.approx(-10 * np.log10(clean / values), rel=1e-12)
        assert n.psnr_pooled.value > s.psnr_pooled.value and n.psnr.mean > s.psnr.mean


def test_reference_row_is_the_nearest_node_alone_with_gap_fill(small_run):
    spec, result = small_run
    (ref,) = result.reference
    assert ref.name == REFERENCE and ref.source.startswith("reference") and ref.second_node is None
    centres = np.array([n.center for n in result.nodes])
    for i, (eye, f) in enumerate(zip(result.eyes, ref.frames)):
        nearest = int(np.argmin(np.linalg.norm(centres - eye, axis=1)))
        # Its real geometry is exactly that node's own (drawn alone, without gap fill, by render_node:
        # test_single_node_tears_are_each_node_drawn_alone).
        assert f.tear_coverage == result.single_node_tears[nearest][i]
    assert len(result.eyes) == result.frames == len(result.frame_nodes)
    np.testing.assert_allclose(result.eyes, [c.eye for c in spec.path("short").cameras()])
    doc = to_document(result)
    assert REFERENCE in doc["reference"] and REFERENCE not in doc["strategies"]
    assert ref.ms_per_frame.mean > 0


def test_single_node_tears_are_each_node_drawn_alone(small_run, mitsuba_variant):
    """Each node's tears come from the frame's shared rasterization (`Synthesizer.render_frame`): frame by frame
    and node by node they equal `Synthesizer.render_node`'s (that node alone, no gap fill), and the reference
    view taken from it equals the one-node synthesizer's own."""
    import dataclasses

    from harness.evaluate import run as ev
    from harness.evaluate.config import REFERENCE_STRATEGY
    from harness.render.mitsuba import needed_faces, render_node, render_truth
    from ibr.gl import get_context
    from ibr.merge import STRATEGIES, Synthesizer
    from ibr.options import MergeOptions
    from ibr.glsl import COVERAGE_REAL
    from tests.ibr.views import assert_views_equal
    from ibr.triangulation import triangulate

    spec, result = small_run
    cache = Cache(None)
    faces = needed_faces(spec, spec.path("short"), variant=mitsuba_variant)
    nodes = [render_node(spec, k, faces=f, variant=mitsuba_variant, cache=cache) for k, f in enumerate(faces)]
    meshes = [triangulate(n, method="bottomup", max_error=0.5) for n in nodes]
    options = MergeOptions()
    with Synthesizer(get_context(), nodes, meshes, options=options) as syn, \
            Synthesizer(get_context(), nodes, meshes, options=dataclasses.replace(options, nodes_per_view=1)) as ref:
        gpu = ev._NodeSynthesis(nodes=tuple(nodes), syn=syn, reference=ref, digests=())
        for i, cam in enumerate(spec.path("short").cameras()):
            truth = render_truth(spec, cam, variant=mitsuba_variant, cache=cache)
            frame = syn.render_frame(cam, STRATEGIES, nearest=REFERENCE_STRATEGY, real=True)
            assert_views_equal(frame.nearest, ref.render(cam, REFERENCE_STRATEGY), f"reference, frame {i}")
            got = ev._single_node_tears(gpu, cam, truth, frame)
            want = tuple(metrics.tear_coverage(syn.render_node(k, cam).coverage == COVERAGE_REAL, truth.hit)
                         for k in range(len(nodes)))
            assert got == want, i
            assert got == tuple(t[i] for t in result.single_node_tears), i


def test_a_warm_run_takes_its_regions_and_truth_frames_from_the_cache(mitsuba_variant, tmp_path, monkeypatch):
    """The first run renders every truth frame (and the noise floor's second seeds) in its truth pass and
    classifies every frame; a second run on that cache renders and classifies nothing, with equal results."""
    from harness.evaluate import run as ev
    from harness.render import mitsuba as rn

    spec = with_settings(load_scene("spheres"), face_resolution=16, spp=4)
    cache = Cache(tmp_path / "cache")
    classified, rendered = [], []
    classify, truth = ev.classify, rn._geometry
    monkeypatch.setattr(ev, "classify", lambda *a, **k: classified.append(1) or classify(*a, **k))
    monkeypatch.setattr(rn, "_geometry", lambda loaded, cams: rendered.append(len(cams)) or truth(loaded, cams))
    config = RunConfig(noise_frames=2, workers=0)
    runs = []
    for _ in range(2):
        classified.clear()
        rendered.clear()
        runs.append(evaluate(spec, spec.path("short"), config=config, variant=mitsuba_variant, cache=cache,
                             progress=False))
        counts = (len(classified), len(rendered))
        if len(runs) == 1:
            frames = spec.path("short").frames
            # Every frame classified once (the worst frames' strips read the cache); nodes' faces aside, every
            # frame and the two second seeds rendered once, one camera each.
            assert counts[0] == frames and rendered.count(1) == frames + 2
    assert counts == (0, 0)
    for a, b in zip(runs[0].strategies, runs[1].strategies):
        assert [r.psnr for r in a.regions] == [r.psnr for r in b.regions] and a.psnr == b.psnr


def test_second_node_pixels_are_where_a_farther_node_coloured(small_run):
    _, result = small_run
    for strip in result.strips:
        for j, images in enumerate(strip.strategies):
            f = result.strategies[j].frames[strip.frame]
            mask = np.any(images.contributions[..., 1:] > 0, axis=-1)
            assert f.second_node.pixels == mask.sum()
            sq = np.sum((strip.truth - images.image) ** 2, axis=-1)
            np.testing.assert_allclose(f.second_node.sq_error, sq[mask].sum(), rtol=1e-12)
    for s in result.strategies:
        n = sum(f.second_node.pixels for f in s.frames)
        np.testing.assert_allclose(s.second_node.fraction, n / sum(f.pixels for f in s.frames), rtol=1e-12)


def test_strips_picture_the_worst_frames_with_their_reasons(small_run):
    _, result = small_run
    reasons = {s.frame: s.reason for s in result.strips}
    assert "first" in reasons[0] and "last" in reasons[result.frames - 1]
    assert "middle" in reasons[result.frames // 2]
    mean = [np.mean([s.frames[i].psnr.value for s in result.strategies]) for i in range(result.frames)]
    worst = sorted(range(result.frames), key=lambda i: mean[i])[:2]
    assert reasons[worst[0]].endswith("worst PSNR") and "2nd-worst PSNR" in reasons[worst[1]]


def test_score_counts_differing_pixels_and_region_errors_exactly():
    rng = np.random.default_rng(3)
    truth = rng.uniform(0, 1, (24, 32, 3))
    a = truth + 0.1
    b = a.copy()
    b[4:10, 5:9] += 0.05  # 24 pixels differ between the two strategies
    label = np.zeros((24, 32), np.int8)
    label[12:] = CLASSES.index("seen_many")
    edges = np.zeros((24, 32), bool)
    edges[:, :3] = True
    second = np.zeros((24, 32), bool)
    second[:2] = True
    job = ScoreJob(truth=truth, hit=label > 0, images=(a, b, truth), reals=(label > 0,) * 3,
                   second=(second, None), regions=Regions(label=label, edges=edges), want_maps=False)
    scored = score_frame(job)
    (pair,) = scored.pairs
    assert pair.pixels == 24
    np.testing.assert_allclose(pair.sq_error, 24 * 3 * 0.01)
    np.testing.assert_allclose(pair.sq_error_other, 24 * 3 * 0.15 ** 2)
    assert scored.strategies[1].score.second_node is None
    sn = scored.strategies[0].score.second_node
    assert sn.pixels == 64 and sn.sq_error_other == 0.0  # the reference here is the truth itself
    regions = {r.name: r for r in scored.strategies[0].score.regions}
    assert regions["background"].pixels == 12 * 32 and regions["edges"].pixels == 24 * 3
    assert regions["unseen"].pixels == 0 and regions["unseen"].psnr.value is None
    np.testing.assert_allclose(regions["seen_many"].psnr.value, 20.0)  # error 0.1 everywhere: 20 dB
    assert scored.reference.score.psnr.value is None  # identical to the truth


def test_metrics_json_holds_regions_budget_second_node_and_pixel_comparisons(small_run):
    _, result = small_run
    doc = json.loads(json.dumps(to_document(result, per_frame=False), allow_nan=False))
    for table in (doc["strategies"], doc["reference"]):
        for entry in table.values():
            assert set(entry["regions"]) == set(REGIONS) and entry["psnr_pooled"] is not None
            for r in entry["regions"].values():
                assert {"fraction", "psnr", "psnr_pooled", "ssim", "flip"} <= set(r)
                assert all(r[k] is not None or f"{k}_reason" in r for k in ("psnr", "psnr_pooled", "ssim", "flip"))
            assert set(entry["budget"]["classes"]) == set(CLASSES)
            assert set(entry["budget"]["split"]) == {"edges", "interior"}
    assert set(doc["strategies"]["binary_merge"]["second_node"]) == {"fraction", "psnr_strategy",
                                                                     "psnr_nearest_alone"}
    assert doc["reference"][REFERENCE]["second_node"] is None
    for c in doc["comparisons"]:
        assert 0.0 <= c["differing_fraction"] <= 1.0
        assert c["psnr_diff_differing"] is not None or c["psnr_diff_differing_reason"]
    assert doc["noise_floor"]["mse_pooled"] > 0 and "path_eyes" not in doc
    assert len(to_document(result)["path_eyes"]) == result.frames


def test_metrics_json_holds_effective_frames_noise_corrected_scores_and_diagnostics(small_run):
    _, result = small_run
    doc = json.loads(json.dumps(to_document(result), allow_nan=False))
    for name, entry in doc["strategies"].items():
        s = next(x for x in result.strategies if x.name == name)
        assert entry["psnr_n_eff"] == s.psnr.n_eff and 1 <= entry["psnr_n_eff"] <= result.frames
        nc = entry["noise_corrected"]
        assert nc["psnr_pooled"] == s.noise_corrected.psnr_pooled.value and len(nc["psnr_ci95"]) == 2
        assert set(entry["budget"]["view_dependent"]) >= {"share", "psnr_if_perfect", "gain_db"}
    nf = doc["noise_floor"]
    assert nf["variance"] == pytest.approx(nf["mse_pooled"] / 2) and set(nf["region_variance"]) == set(REGIONS)
    assert nf["perfect_psnr"] == pytest.approx(nf["psnr_pooled"] + 10 * np.log10(2))
    assert all("psnr_diff_n_eff" in c for c in doc["comparisons"])
    # the short path's views sample finer than its 32 px faces: named, and per frame in frames.csv
    assert [d["code"] for d in doc["diagnostics"]] == [d.code for d in result.diagnostics]
    assert "undersampled_nodes" in {d["code"] for d in doc["diagnostics"]}
    from harness.outputs.store import frames_csv
    rows = frames_csv(result).splitlines()
    col = rows[0].split(",").index("magnification")
    assert float(rows[1].split(",")[col]) == pytest.approx(result.magnification[0])
