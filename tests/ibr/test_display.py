"""ibr.display: the sRGB transfer (IEC 61966-2-1) to 8 bits, and PNG files that read back as written."""
from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

import ibr
from ibr.display import display_values, display_values_reusing, quantize
from ibr.errors import InputError


def test_to_display_is_the_srgb_curve_rounded_to_8_bits():
    # Linear values and their sRGB codes from the standard's formula, worked by hand: 12.92 x below
    # 0.0031308, 1.055 x^(1/2.4) - 0.055 above; out-of-range and NaN values clip.
    linear = np.array([[[0.0, 0.0031308, 0.5], [0.18, 1.0, 2.0], [np.nan, -1.0, 0.002]]])
    codes = np.array([[[0, 10, 188], [118, 255, 255], [0, 0, 7]]], dtype=np.uint8)
    np.testing.assert_array_equal(ibr.to_display(linear), codes)
    np.testing.assert_array_equal(ibr.to_display(linear / 4, exposure=4.0), codes)
    np.testing.assert_array_equal(quantize(np.array([-0.5, 0.0, 0.5 / 255, 0.7 / 255, 0.5, 1.0, 3.0])),
                                  [0, 0, 0, 1, 128, 255, 255])  # nearest code; ties to even (0.5 -> 127.5 -> 128)


def test_save_png_writes_what_reads_back_and_refuses_what_is_no_display_image(tmp_path):
    rng = np.random.default_rng(0)
    for name, shape in (("grey", (5, 7)), ("rgb", (5, 7, 3)), ("rgba", (5, 7, 4))):
        image = rng.integers(0, 256, size=shape, dtype=np.uint8)
        path = tmp_path / "sub" / f"{name}.png"
        ibr.save_png(path, image)
        np.testing.assert_array_equal(np.asarray(Image.open(path)), image)
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["grey.png", "rgb.png", "rgba.png"]  # no temporaries
    with pytest.raises(InputError, match="pass ibr.to_display"):
        ibr.save_png(tmp_path / "f.png", np.zeros((4, 4, 3)))
    with pytest.raises(InputError, match="HxW, HxWx3 or HxWx4"):
        ibr.save_png(tmp_path / "f.png", np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(InputError, match="HxWx3"):
        ibr.to_display(np.zeros((4, 4)))
    assert not (tmp_path / "f.png").exists()


def _formula(linear: np.ndarray, power=np.power) -> np.ndarray:
    """The transfer as numpy's vectorized operations (the independent reference for the compiled loops)."""
    x = np.clip(np.nan_to_num(np.asarray(linear, dtype=np.float64), nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    return np.where(x <= 0.0031308, x * 12.92, power(x, 1 / 2.4) * 1.055 - 0.055)


def test_display_values_are_the_vectorized_formula_bit_for_bit():
    rng = np.random.default_rng(4)
    edges = np.array([[[np.nan, np.inf, -np.inf], [0.0031308, np.nextafter(0.0031308, 0), 1.0], [-0.0, 1e-300, 7.0]]])
    for linear in (rng.random((33, 17, 3)).astype(np.float32), rng.normal(0.4, 0.6, (9, 11, 3)), edges):
        np.testing.assert_array_equal(display_values(linear).view(np.uint64), _formula(linear).view(np.uint64))
        # numpy's power is SIMD code on some CPUs (AVX-512): within a few ulp of C's scalar pow, not equal to it.
        np.testing.assert_array_max_ulp(display_values(linear),
                                        _formula(linear, np.vectorize(math.pow, otypes=[np.float64])), maxulp=4)


def test_display_values_reusing_converts_only_changed_pixels_and_shares_an_identical_image():
    rng = np.random.default_rng(5)
    base = rng.random((40, 30, 3)).astype(np.float32)
    base_display = display_values(base)
    changed = base.copy()
    changed[rng.random((40, 30)) < 0.1] *= 0.5  # a tenth of the pixels differ
    changed[3, 4, 1], changed[5, 6, 0] = np.nan, np.inf  # NaN never equals, so it is converted (to 0)
    got = display_values_reusing(changed, base, base_display)
    np.testing.assert_array_equal(got.view(np.uint64), display_values(changed).view(np.uint64))
    assert display_values_reusing(base.copy(), base, base_display) is base_display
    with pytest.raises(InputError, match="one shape"):
        display_values_reusing(base[:10], base, base_display)
