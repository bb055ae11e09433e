"""`harness.score.filters`: the compiled separable correlations against scipy.ndimage and a direct sum."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from harness.score import filters
from harness.score.metrics import SSIM_SIGMA, _SSIM_KERNEL


@pytest.mark.parametrize("shape", [(9, 256, 256), (3, 7, 9), (2, 37, 300), (1, 6, 6), (1, 3, 40)])
def test_gaussian_reflect_is_ndimage_bit_for_bit(shape):
    """SSIM's window equals ndimage's gaussian_filter exactly, at any size (lines shorter than the kernel too:
    reflect mode mirrors them again)."""
    planes = np.random.default_rng(sum(shape)).random(shape)
    want = ndimage.gaussian_filter(planes, sigma=(0, SSIM_SIGMA, SSIM_SIGMA), truncate=3.5, mode="reflect")
    np.testing.assert_array_equal(filters.gaussian_reflect(planes, _SSIM_KERNEL), want)


def test_gaussian_reflect_refuses_other_kernels():
    planes = np.zeros((1, 8, 8))
    with pytest.raises(ValueError, match="11 taps"):
        filters.gaussian_reflect(planes, np.ones(9) / 9)
    with pytest.raises(ValueError, match="symmetric"):
        filters.gaussian_reflect(planes, np.arange(11.0))
    with pytest.raises(ValueError, match="planes"):
        filters.gaussian_reflect(np.zeros((8, 8)), _SSIM_KERNEL)


@pytest.mark.parametrize("n", [5, 64, 65, 150])
@pytest.mark.parametrize("axis", [-1, -2])
def test_correlate_edge_is_a_clamped_correlation(n, axis):
    rng = np.random.default_rng(n)
    a = rng.uniform(-1, 1, (3, n, n + 3) if axis == -1 else (3, n + 3, n)).astype(np.float32)
    kernel = rng.uniform(-1, 1, 21).astype(np.float32)
    r = len(kernel) // 2
    moved = np.moveaxis(a.astype(np.float64), axis, -1)
    length = moved.shape[-1]
    want = sum(kernel[i] * moved[..., np.clip(np.arange(length) + i - r, 0, length - 1)] for i in range(len(kernel)))
    got, twice = filters.correlate_edge(a, [kernel, 2 * kernel], axis=axis)
    # float32 sums of 21 products of values below 1: a few float32 ulps of the sum's magnitude
    np.testing.assert_allclose(np.moveaxis(got, axis, -1), want, rtol=0, atol=1e-5)
    np.testing.assert_allclose(twice, 2 * got, rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="axis"):
        filters.correlate_edge(a, [kernel], axis=0)
    with pytest.raises(ValueError, match="odd length"):
        filters.correlate_edge(a, [kernel, kernel[:-2]], axis=axis)


def test_a_crop_sees_the_same_sums():
    """Each output is one sum in a fixed order, so a crop reaching the kernel's radius beyond a box gives the
    box's values bit for bit (what the scorer's tile reuse relies on)."""
    a = np.random.default_rng(7).random((2, 60, 70)).astype(np.float32)
    k = np.random.default_rng(8).random(21).astype(np.float32)
    whole = filters.correlate_edge(a, [k], axis=-1)[0]
    crop = filters.correlate_edge(a[:, 5:40, 3:60], [k], axis=-1)[0]
    np.testing.assert_array_equal(crop[:, :, 10:-10], whole[:, 5:40, 13:50])
