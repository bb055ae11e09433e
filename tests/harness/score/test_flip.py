"""`harness.score.flip` equals NVIDIA's flip-evaluator (the independent implementation) to float32 rounding.

Tolerance: both compute in float32, in different orders (flip-evaluator sums each filter tap by tap, we through
BLAS). Away from zero they agree to a few float32 units; near zero the HyAB distance of two colours a few units
apart goes through ``** 0.7`` (infinite slope at 0), so a pixel whose true error is almost nil may read up to
~5e-5 in one and 0 in the other (one unit of L at 100 is 7.6e-6, and 7.6e-6 ** 0.7 * 0.95 / p_c c_max is 3.5e-5).
`PIXEL_TOL` covers that, `MEAN_TOL` the maps' means.
"""
import numpy as np
import pytest

from harness.score import flip
from harness.score.metrics import FLIP_RADIUS

PIXEL_TOL, MEAN_TOL = 1e-4, 1e-6


def _reference(h, w, seed=5):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    ref = np.stack([0.5 + 0.4 * np.sin(6 * x + 2 * y), 0.5 + 0.3 * np.cos(5 * y), 0.3 + 0.5 * x * y], -1)
    return np.clip(ref + rng.normal(0, 0.02, ref.shape), 0, 1).astype(np.float32), rng


def _variants(ref, rng):
    h, w = ref.shape[:2]
    patch = ref.copy()
    patch[h // 4:h // 4 + 5, w // 3:w // 3 + 7] = rng.uniform(0, 1, patch[h // 4:h // 4 + 5, w // 3:w // 3 + 7].shape)
    blur = ref.copy()
    blur[:, 1:] = 0.5 * (ref[:, 1:] + ref[:, :-1])
    return {"patch": patch, "noise": np.clip(ref + rng.normal(0, 0.05, ref.shape), 0, 1).astype(np.float32),
            "blur": blur, "black": np.zeros_like(ref), "identical": ref.copy()}


@pytest.mark.parametrize("shape", [(64, 64), (37, 101), (130, 70), (9, 13), (256, 256)])
def test_maps_equal_flip_evaluator(shape):
    import flip_evaluator

    ref, rng = _reference(*shape)
    prepared = flip.prepare(ref)
    for name, test in _variants(ref, rng).items():
        want = flip_evaluator.evaluate(ref, test, "LDR", inputsRGB=True, applyMagma=False)[0].reshape(shape)
        got = flip.flip_map(prepared, flip.prepare(test))
        assert got.dtype == np.float32 and got.shape == shape
        np.testing.assert_allclose(got, want, rtol=0, atol=PIXEL_TOL, err_msg=name)
        assert abs(got.mean(dtype=np.float64) - want.mean(dtype=np.float64)) <= MEAN_TOL, name


def test_identical_surroundings_give_exact_zeros():
    """Beyond the filters' reach of a changed patch the test image is the reference: its error is exactly 0."""
    ref, rng = _reference(96, 80)
    test = _variants(ref, rng)["patch"]
    got = flip.flip_map(flip.prepare(ref), flip.prepare(test))
    near = np.zeros(ref.shape[:2], bool)
    near[24 - FLIP_RADIUS:29 + FLIP_RADIUS, 26 - FLIP_RADIUS:33 + FLIP_RADIUS] = True
    assert np.all(got[~near] == 0) and got[near].max() > 0.1
    assert np.all(flip.flip_map(flip.prepare(ref), flip.prepare(ref)) == 0)


def test_maps_of_different_sizes_are_refused():
    a, _ = _reference(20, 20)
    b, _ = _reference(20, 21)
    with pytest.raises(ValueError, match="differ in shape"):
        flip.flip_map(flip.prepare(a), flip.prepare(b))
