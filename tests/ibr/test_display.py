"""ibr.display: the sRGB transfer (IEC 61966-2-1) to 8 bits, and PNG files that read back as written."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

import ibr
from harness import metrics
from ibr.display import display_values, quantize
from ibr.errors import InputError


def test_to_display_is_the_srgb_curve_rounded_to_8_bits():
    # Linear values and their sRGB codes from the standard's formula, worked by hand: 12.92 x below
    # 0.0031308, 1.055 x^(1/2.4) - 0.055 above; out-of-range and NaN values clip.
    linear = np.array([[[0.0, 0.0031308, 0.5], [0.18, 1.0, 2.0], [np.nan, -1.0, 0.002]]])
    codes = np.array([[[0, 10, 188], [118, 255, 255], [0, 0, 7]]], dtype=np.uint8)
    np.testing.assert_array_equal(ibr.to_display(linear), codes)
    np.testing.assert_array_equal(ibr.to_display(linear / 4, exposure=4.0), codes)
    assert metrics.to_display is display_values  # the harness scores what ibr shows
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
