"""`metrics.score_maps_reusing` equals full scoring, and evaluate's metrics do not depend on the reuse.

Tolerances: the SSIM crops run the same float64 filters over the same pixels, so the maps agree to float64
rounding (1e-12); FLIP runs in float32, so its maps agree to float32 rounding (1e-6). Identical images share the
very same maps (checked by identity).
"""
import dataclasses

import numpy as np
import pytest

from harness.evaluate import scoring
from harness.evaluate.config import RunConfig
from harness.evaluate.run import evaluate
from harness.score import metrics
from harness.score.regions import Regions

SSIM_TOL, FLIP_TOL = 1e-12, 1e-6


def _images(h=96, w=112):
    rng = np.random.default_rng(7)
    truth = rng.uniform(0, 1, size=(h, w, 3))
    base = np.clip(truth + rng.normal(0, 0.1, size=truth.shape), 0, 1)

    def patched(*boxes):
        im = base.copy()
        for y0, y1, x0, x1 in boxes:
            im[y0:y1, x0:x1] = rng.uniform(0, 1, size=im[y0:y1, x0:x1].shape)
        return im

    variants = {
        "base": base,
        "patch": patched((40, 44, 50, 53)),
        "identical": base.copy(),
        "one_pixel": patched((60, 61, 20, 21)),
        "border": patched((0, 2, 30, 60), (50, 70, w - 1, w)),
        "corners": patched((0, 1, 0, 1), (h - 3, h, w - 2, w), (0, 2, w - 4, w), (h - 1, h, 0, 5)),
        "two_patches": patched((10, 14, 10, 14), (80, 85, 90, 100)),
        "different": rng.uniform(0, 1, size=truth.shape),
        "patch_of_patch": None,
    }
    variants["patch_of_patch"] = variants["patch"].copy()
    variants["patch_of_patch"][5:8, 100:104] = 0.5
    return truth, variants


def _check(got, want):
    if want.ssim is None:
        assert got.ssim is None
    else:
        np.testing.assert_allclose(got.ssim, want.ssim, rtol=0, atol=SSIM_TOL)
        assert got.ssim_mean.value == pytest.approx(want.ssim_mean.value, abs=SSIM_TOL)
    np.testing.assert_allclose(got.flip, want.flip, rtol=0, atol=FLIP_TOL)
    assert got.flip_mean.value == pytest.approx(want.flip_mean.value, abs=FLIP_TOL)


@pytest.mark.parametrize("tile", [8, 32])
def test_reused_maps_equal_full_scoring(tile):
    truth, variants = _images()
    images = list(variants.values())
    got = metrics.score_maps_reusing(truth, images, data_range=1.0, tile=tile)
    full = metrics.score_maps_reusing(truth, images, data_range=1.0, reuse=False)
    for name, g, f in zip(variants, got, full):
        _check(g, f)
    assert got[2] is got[0]  # identical images share their maps outright


def test_full_maps_match_the_single_image_metrics():
    truth, variants = _images(40, 48)
    (m,) = metrics.score_maps_reusing(truth, [variants["patch"]], data_range=1.0, reuse=False)
    mean, smap = metrics.ssim_map(truth, variants["patch"], data_range=1.0)
    fl, fmap = metrics.flip(truth, variants["patch"])
    np.testing.assert_array_equal(m.ssim, smap)
    np.testing.assert_array_equal(m.flip, fmap)
    assert m.ssim_mean.value == pytest.approx(mean.value, abs=1e-12)
    assert m.flip_mean.value == pytest.approx(fl.value, abs=1e-6)


def test_images_smaller_than_the_ssim_window_reuse_flip_only():
    rng = np.random.default_rng(1)
    truth = rng.uniform(0, 1, size=(8, 40, 3))
    a = rng.uniform(0, 1, size=truth.shape)
    b = a.copy()
    b[3, 20] = 0.0
    got = metrics.score_maps_reusing(truth, [a, b], data_range=1.0)
    full = metrics.score_maps_reusing(truth, [a, b], data_range=1.0, reuse=False)
    for g, f in zip(got, full):
        assert g.ssim is None and g.ssim_mean.value is None
        _check(g, f)


def _job(truth, images):
    h, w = truth.shape[:2]
    label = np.zeros((h, w), dtype=np.uint8)
    label[h // 2:] = 1
    edges = np.zeros((h, w), dtype=bool)
    edges[:, w // 2] = True
    hit = np.ones((h, w), dtype=bool)
    hit[:4] = False
    reals = tuple(np.ones((h, w), dtype=bool) for _ in images)
    return truth, hit, label, edges, reals


def test_score_is_unchanged_by_reuse(monkeypatch):
    """Through evaluate's `score_frame`: every metric of every image equals the full-scoring run's."""
    truth, variants = _images(64, 72)
    images = tuple(variants[k] for k in ("base", "patch", "identical", "border", "corners", "different",
                                         "one_pixel"))
    ScoreJob = scoring.ScoreJob
    fields = {f.name for f in dataclasses.fields(ScoreJob)}
    truth_, hit, label, edges, reals = _job(truth, images)
    kw = dict(truth=truth_, hit=hit, images=images, reals=reals,
              regions=Regions(label=label, edges=edges) if "regions" in fields else None,
              second=tuple(None for _ in images[:-1]), want_maps=True)
    job = ScoreJob(**{k: v for k, v in kw.items() if k in fields})
    monkeypatch.setattr(scoring, "REUSE_MAPS", True)
    reused = scoring.score_frame(job)
    monkeypatch.setattr(scoring, "REUSE_MAPS", False)
    full = scoring.score_frame(job)
    for a, b in zip(reused.strategies + (reused.reference,), full.strategies + (full.reference,)):
        _same(a.score, b.score)
        np.testing.assert_allclose(a.error, b.error, rtol=0, atol=FLIP_TOL)


def _same(a, b):
    if isinstance(a, metrics.Value):
        if b.value is None:
            assert a == b
        else:
            assert a.value == pytest.approx(b.value, abs=FLIP_TOL)
    elif dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name))
    elif isinstance(a, tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y)
    elif isinstance(a, float) and np.isnan(a):
        assert np.isnan(b)
    else:
        assert a == b


def test_the_variants_detect_an_undersized_support(monkeypatch):
    """The test images are sharp enough that a margin one pixel short of either filter's support shows."""
    truth, variants = _images()
    images = list(variants.values())
    full = metrics.score_maps_reusing(truth, images, data_range=1.0, reuse=False)
    for name in ("SSIM_RADIUS", "FLIP_RADIUS"):
        with monkeypatch.context() as m:
            m.setattr(metrics, name, getattr(metrics, name) - 1)
            got = metrics.score_maps_reusing(truth, images, data_range=1.0, tile=4)
        attr = name.split("_")[0].lower()
        assert max(np.abs(getattr(g, attr) - getattr(f, attr)).max() for g, f in zip(got, full)) > 1e-5


_TIMING = ("ms", "seconds", "fps", "provenance", "time", "created", "render_over")


def _walk(a, b, where=""):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            if not any(t in k.lower() for t in _TIMING):
                _walk(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _walk(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, abs=FLIP_TOL, nan_ok=True), where
    else:
        assert a == b, where


def test_evaluate_metrics_are_unchanged_by_reuse(mitsuba_variant, tmp_path, monkeypatch):
    """A whole run on a tiny real scene: every metric but the timings equals the run without reuse."""
    from harness.render.cache import Cache
    from harness.scene.spec import load_scene, with_settings
    from harness.outputs.store import to_document

    spec = with_settings(load_scene("spheres"), face_resolution=32, spp=4)
    cache = Cache(tmp_path / "cache")
    docs = []
    for reuse in (True, False):
        monkeypatch.setattr(scoring, "REUSE_MAPS", reuse)
        result = evaluate(spec, spec.path("short"), config=RunConfig(noise_frames=2, workers=0),
                          variant=mitsuba_variant, cache=cache, progress=False)
        docs.append(to_document(result))
    _walk(*docs)


def test_pair_diffs_compare_each_pair_once(monkeypatch):
    _, variants = _images(24, 20)
    images = [variants["base"], variants["patch"], variants["base"], variants["identical"]]
    calls = []
    differs = metrics.differs
    monkeypatch.setattr(metrics, "differs", lambda a, b: calls.append(1) or differs(a, b))
    diffs = metrics.PairDiffs(images)
    for i in range(4):
        for j in range(4):
            np.testing.assert_array_equal(diffs(i, j), np.any(images[i] != images[j], axis=-1))
    # Six unordered pairs, the same array twice (0 and 2) needing no comparison; none compared twice.
    assert len(calls) == 5 and diffs(1, 0) is diffs(0, 1)
    assert not diffs(0, 1).flags.writeable  # shared between callers: nobody may edit it
