"""Metrics agree with scikit-image and flip-evaluator called directly on the same arrays (`harness.score.flip`'s own
tests compare the FLIP maps)."""
import numpy as np
import pytest

from harness.score import metrics


def peak_signal_noise_ratio(*args, **kwargs):
    """scikit-image's, imported on first use: importing skimage.metrics imports scipy.stats, a second of every
    collection of the suite."""
    from skimage.metrics import peak_signal_noise_ratio

    return peak_signal_noise_ratio(*args, **kwargs)


def structural_similarity(*args, **kwargs):
    """scikit-image's, imported on first use (as `peak_signal_noise_ratio`)."""
    from skimage.metrics import structural_similarity

    return structural_similarity(*args, **kwargs)


@pytest.fixture
def pair():
    rng = np.random.default_rng(3)
    ref = rng.uniform(0, 1, size=(40, 48, 3))
    test = np.clip(ref + rng.normal(0, 0.05, size=ref.shape), 0, 1)
    return ref, test


def test_psnr_matches_scikit_image(pair):
    ref, test = pair
    got = metrics.psnr(ref, test, data_range=1.0).value
    # Both accumulate in float64: agreement to rounding.
    assert got == pytest.approx(peak_signal_noise_ratio(ref, test, data_range=1.0), abs=1e-9)


def test_ssim_matches_scikit_image_wang_settings(pair):
    ref, test = pair
    want = structural_similarity(ref, test, channel_axis=-1, gaussian_weights=True, sigma=1.5,
                                 use_sample_covariance=False, data_range=1.0)
    assert metrics.ssim(ref, test, data_range=1.0).value == pytest.approx(want, abs=1e-12)


def test_ssim_map_is_scikit_images_bit_for_bit(pair):
    """The reference's half computed once (`metrics.ssim_truth`) and shared: the same map, not just close."""
    ref, test = pair
    truth = metrics.ssim_truth(ref)
    for t in (test, np.clip(test[..., ::-1] * 0.9, 0, 1)):
        _, want = structural_similarity(ref, t, channel_axis=-1, gaussian_weights=True, sigma=1.5,
                                        use_sample_covariance=False, data_range=1.0, full=True)
        np.testing.assert_array_equal(metrics.ssim_full_map(truth, t, data_range=1.0), want.mean(axis=-1))
    _, want = structural_similarity(ref[..., 0], test[..., 0], gaussian_weights=True, sigma=1.5,
                                    use_sample_covariance=False, data_range=1.0, full=True)
    np.testing.assert_array_equal(metrics.ssim_full_map(metrics.ssim_truth(ref[..., 0]), test[..., 0],
                                                        data_range=1.0), want)


@pytest.mark.parametrize("shape", [(64, 80), (7, 30), (40, 41)])
def test_ssim_interior_is_the_erosion_by_the_window(shape):
    from scipy import ndimage

    rng = np.random.default_rng(shape[0])
    mask = ndimage.binary_opening(rng.random(shape) > 0.3, iterations=2) | (rng.random(shape) > 0.99)
    mask[:, :3] = True  # touching the border: outside the image is outside the mask
    want = ndimage.binary_erosion(mask, structure=np.ones((metrics.SSIM_WIN, metrics.SSIM_WIN)), border_value=0)
    np.testing.assert_array_equal(metrics.ssim_interior(mask), want)


def test_flip_matches_flip_evaluator(pair):
    import flip_evaluator

    ref, test = pair
    _, want, _ = flip_evaluator.evaluate(ref.astype(np.float32), test.astype(np.float32), "LDR", applyMagma=False)
    got, fmap = metrics.flip(ref, test)
    assert got.value == pytest.approx(want, rel=1e-6)
    assert fmap.shape == ref.shape[:2]


def test_identical_images_give_undefined_psnr_and_unit_ssim(pair):
    ref, _ = pair
    p = metrics.psnr(ref, ref, data_range=1.0)
    assert p.value is None and "identical" in p.reason
    assert metrics.ssim(ref, ref, data_range=1.0).value == pytest.approx(1.0, abs=1e-12)
    assert metrics.flip(ref, ref)[0].value == pytest.approx(0.0, abs=1e-7)


def test_masked_metrics_ignore_pixels_outside_the_mask(pair):
    ref, test = pair
    mask = np.zeros(ref.shape[:2], bool)
    mask[5:35, 5:30] = True
    wrecked = test.copy()
    wrecked[~mask] = 1.0 - wrecked[~mask]
    # FLIP is left out: its spatial filters see across the mask's edge by design.
    for fn in (lambda a, b: metrics.psnr(a, b, data_range=1.0, mask=mask),
               lambda a, b: metrics.ssim(a, b, data_range=1.0, mask=mask)):
        assert fn(ref, test).value == pytest.approx(fn(ref, wrecked).value, abs=1e-12)
    assert metrics.psnr(ref, test, data_range=1.0, mask=np.zeros_like(mask)).value is None


def test_tear_coverage_counts_uncovered_geometry_only():
    truth = np.zeros((4, 4), bool)
    truth[:, :2] = True
    real = np.zeros((4, 4), bool)
    real[:2, :] = True
    assert metrics.tear_coverage(real, truth).value == pytest.approx(0.5)
    assert metrics.tear_coverage(real, np.zeros_like(truth)).value is None


def test_display_transform_is_srgb_and_rejects_bad_input():
    lin = np.array([[[0.0, 0.0031308, 1.0]]])
    np.testing.assert_allclose(metrics.display_floats(lin)[0, 0], [0.0, 12.92 * 0.0031308, 1.0], atol=1e-12)
    assert metrics.display_floats(np.full((1, 1, 3), np.nan)).max() == 0.0
    with pytest.raises(ValueError, match="HxWx3"):
        metrics.display_floats(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="exposure"):
        metrics.display_floats(np.zeros((2, 2, 3)), exposure=-1)


def test_small_images_have_undefined_ssim_not_a_crash():
    a = np.zeros((3, 7, 3))
    v = metrics.ssim(a, a, data_range=1.0)
    assert v.value is None and "window" in v.reason
