"""IV-PSNR against its definition: cases worked by hand, and a brute-force numpy version on random images."""
import math

import numpy as np
import pytest

from harness.score import metrics
from harness.score.ivpsnr import OFFSET_THRESHOLD, iv_psnr, one_sided_errors


def brute_one_sided(a, b, *, data_range, radius, offset_threshold):
    """Mean least error of ``a``'s pixels against ``b``'s, from the definition: windows clipped at the borders
    (out-of-image offsets are +inf, not replicated pixels, so this checks the padding independently)."""
    a = np.asarray(a, np.float64).reshape(a.shape[:2] + (-1,))
    b = np.asarray(b, np.float64).reshape(a.shape)
    m = (a - b).mean(axis=(0, 1))
    b = b + np.where(np.abs(m) < offset_threshold * data_range, m, 0.0)
    h, w, _ = a.shape
    best = np.full((h, w), np.inf)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            shifted = np.full(a.shape, np.inf)
            ys, xs = slice(max(0, -dy), min(h, h - dy)), slice(max(0, -dx), min(w, w - dx))
            shifted[ys, xs] = b[max(0, dy):min(h, h + dy), max(0, dx):min(w, w + dx)]
            best = np.minimum(best, ((a - shifted) ** 2).sum(axis=-1))
    return best.sum() / a.size


def brute_iv_psnr(a, b, *, data_range=1.0, radius=2, offset_threshold=OFFSET_THRESHOLD):
    opts = {"data_range": data_range, "radius": radius, "offset_threshold": offset_threshold}
    worst = max(brute_one_sided(a, b, **opts), brute_one_sided(b, a, **opts))
    return 10 * math.log10(data_range**2 / worst)


@pytest.mark.parametrize("shape, radius, seed", [((17, 23, 3), 2, 0), ((9, 11), 1, 1), ((12, 8, 2), 3, 2),
                                                 ((6, 7, 3), 0, 3), ((3, 3, 3), 2, 4)])
def test_matches_brute_force(shape, radius, seed):
    rng = np.random.default_rng(seed)
    a = rng.random(shape)
    # A small offset (forgiven) on top of noise, so the colour correction is exercised too.
    b = np.clip(a + 0.004 + rng.normal(0, 0.05, shape), 0, 1)
    got = iv_psnr(a, b, data_range=1.0, radius=radius).value
    assert got == pytest.approx(brute_iv_psnr(a, b, radius=radius), abs=1e-9)


def test_large_offset_matches_brute_force():
    rng = np.random.default_rng(5)
    a = rng.random((10, 13, 3))
    b = np.clip(a + np.array([0.03, -0.002, 0.0]) + rng.normal(0, 0.02, a.shape), 0, 1)
    assert iv_psnr(a, b, data_range=1.0).value == pytest.approx(brute_iv_psnr(a, b), abs=1e-9)


def test_one_bright_pixel_by_hand():
    # 3 x 3, two channels: image0 is black but for its centre (0.5, 0.3); image1 is black. Radius 1, no offset
    # correction (threshold 0). image0 -> image1: the centre's best match is any black pixel, error
    # 0.5^2 + 0.3^2 = 0.34; the other 8 pixels match exactly, so the mean per value is 0.34 / (9 * 2).
    # image1 -> image0: every black pixel has a black pixel of image0 in its window: 0.
    a = np.zeros((3, 3, 2))
    a[1, 1] = (0.5, 0.3)
    b = np.zeros_like(a)
    errs = one_sided_errors(a, b, data_range=1.0, radius=1, offset_threshold=0.0)
    assert errs == pytest.approx((0.34 / 18, 0.0), abs=1e-15)
    assert iv_psnr(a, b, data_range=1.0, radius=1, offset_threshold=0.0).value == \
        pytest.approx(10 * math.log10(18 / 0.34), abs=1e-12)


def test_one_sided_shift_by_hand():
    # One row, gray: image0 (0.2, 0.6), image1 (0.2, 0.2), radius 1. The mean offset 0.2 is far above
    # 0.01, so it stays. image0 -> image1: pixel 0 matches exactly, pixel 1's best is 0.4^2 = 0.16: mean 0.08.
    # image1 -> image0: both of image1's pixels have image0's 0.2 in their window: 0. IV-PSNR = PSNR of 0.08.
    a, b = np.array([[0.2, 0.6]]), np.array([[0.2, 0.2]])
    assert one_sided_errors(a, b, data_range=1.0, radius=1) == pytest.approx((0.08, 0.0), abs=1e-15)
    assert iv_psnr(a, b, data_range=1.0, radius=1).value == pytest.approx(10 * math.log10(1 / 0.08), abs=1e-12)


def test_offset_below_and_above_the_threshold_by_hand():
    # Radius 0 isolates the offset. (0.3, 0.5) against (0.296, 0.5): mean difference 0.002 < 0.01, so image1
    # becomes (0.298, 0.502) and both pixels are 0.002 off: MSE 4e-6. Against (0.27, 0.5): mean 0.015 >= 0.01,
    # not corrected: MSE (0.03^2 + 0) / 2 = 4.5e-4, plain PSNR.
    a = np.array([[0.3, 0.5]])
    below = iv_psnr(a, np.array([[0.296, 0.5]]), data_range=1.0, radius=0).value
    assert below == pytest.approx(10 * math.log10(1 / 4e-6), abs=1e-6)
    above = iv_psnr(a, np.array([[0.27, 0.5]]), data_range=1.0, radius=0).value
    assert above == pytest.approx(10 * math.log10(1 / 4.5e-4), abs=1e-9)
    assert above == pytest.approx(metrics.psnr(a, np.array([[0.27, 0.5]]), data_range=1.0).value, abs=1e-9)


def test_one_pixel_shift_scores_far_higher_than_psnr():
    rng = np.random.default_rng(7)
    a = rng.random((64, 64, 3))
    b = np.empty_like(a)
    b[:, 1:], b[:, 0] = a[:, :-1], a[:, 0]  # one pixel to the right, the first column repeated
    plain, iv = metrics.psnr(a, b, data_range=1.0).value, iv_psnr(a, b, data_range=1.0).value
    # White noise shifted by a pixel: PSNR is about 10 log10(6) = 7.8 dB (MSE twice the variance 1/12 per value).
    # IV-PSNR finds every pixel's match within the window but for image0's last column (1/64 of the pixels),
    # whose best of 15 random candidates is still off: its MSE is under a hundredth of PSNR's, so > 20 dB apart.
    assert iv - plain > 20.0
    assert iv == pytest.approx(brute_iv_psnr(a, b), abs=1e-9)


def test_constant_offset_below_the_threshold_is_forgiven():
    a = np.random.default_rng(8).uniform(0.1, 0.9, (32, 32, 3))
    v = iv_psnr(a, a + 0.005, data_range=1.0)
    # The offset's mean equals 0.005 to rounding, so what is left is rounding: +inf or hundreds of dB.
    assert v.value is None or v.value > 100.0


def test_constant_offset_above_the_threshold_is_an_error():
    a = np.full((16, 16, 3), 0.5)
    v = iv_psnr(a, a + 0.02, data_range=1.0)
    # A flat image: no shift helps, so IV-PSNR is the plain PSNR of a 0.02 error.
    assert v.value == pytest.approx(10 * math.log10(1 / 0.02**2), abs=1e-9)


def test_identical_images_are_infinite_with_psnrs_reason():
    a = np.random.default_rng(9).random((8, 9, 3))
    assert iv_psnr(a, a.copy(), data_range=1.0) == metrics.psnr(a, a.copy(), data_range=1.0)
    assert iv_psnr(a, a, data_range=1.0) == metrics.Value(None, "identical images (PSNR is +inf)")


def test_symmetric():
    rng = np.random.default_rng(10)
    a = rng.random((20, 30, 3))
    b = np.clip(np.roll(a, 1, axis=0) + 0.003 + rng.normal(0, 0.03, a.shape), 0, 1)
    assert iv_psnr(a, b, data_range=1.0) == iv_psnr(b, a, data_range=1.0)


def test_leaves_the_inputs_alone():
    rng = np.random.default_rng(11)
    a, b = rng.random((6, 6)), rng.random((6, 6))
    a0, b0 = a.copy(), b.copy()
    iv_psnr(a, b + 0.001, data_range=1.0)
    iv_psnr(a, b, data_range=1.0)
    np.testing.assert_array_equal(a, a0)
    np.testing.assert_array_equal(b, b0)


@pytest.mark.parametrize("b, kwargs, match", [
    (np.zeros((4, 6, 3)), {}, "differ in shape"),
    (np.where(np.eye(4, 5, dtype=bool)[..., None], np.nan, 0.5) * np.ones((4, 5, 3)), {}, "NaN"),
    (np.zeros((4, 5, 3)), {"radius": -1}, "radius"),
    (np.zeros((4, 5, 3)), {"data_range": 0.0}, "data_range"),
    (np.zeros((4, 5, 3)), {"offset_threshold": math.nan}, "offset_threshold"),
])
def test_rejects_bad_input_with_one_line(b, kwargs, match):
    opts = {"data_range": 1.0} | kwargs
    with pytest.raises(ValueError, match=match) as e:
        iv_psnr(np.zeros((4, 5, 3)), b, **opts)
    assert "\n" not in str(e.value)
