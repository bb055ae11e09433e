"""Display images: linear RGB to what an sRGB screen shows, and PNG files of them.

One transfer serves every display image: the harness scores metrics on `display_values` and writes
its pictures with them, so a saved PNG shows what the numbers measured.
"""
from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from ibr.atomic import atomic_path
from ibr.errors import InputError


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer curve (IEC 61966-2-1) of values in [0, 1], float64."""
    return _encode_in_place(np.array(linear, dtype=np.float64))


def _encode_in_place(x: np.ndarray) -> np.ndarray:
    """`srgb_encode` of the float64 array ``x``, which it overwrites with its clipped values: the same
    operations, in place (a 256 x 256 frame in a third of the time of the out-of-place formula)."""
    np.clip(x, 0.0, 1.0, out=x)
    out = np.power(x, 1 / 2.4)
    out *= 1.055
    out -= 0.055
    np.multiply(x, 12.92, out=out, where=x <= 0.0031308)
    return out


def display_values(linear: np.ndarray, *, exposure: float = 1.0) -> np.ndarray:
    """Display-referred image in [0, 1], float64: ``linear * exposure``, clipped, sRGB-encoded; NaN -> 0.

    Parameters
    ----------
    linear : ndarray, shape (H, W, 3)
        Linear scene-referred radiance.
    exposure : float, keyword-only
        Scale applied before clipping; the harness's built-in scenes are lit to stay within [0, 1] at 1.
    """
    a = np.array(linear, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"expected an HxWx3 image, got shape {a.shape}; drop alpha or add channels")
    if not (exposure > 0 and math.isfinite(exposure)):
        raise InputError(f"exposure must be a positive finite number, got {exposure}")
    if exposure != 1.0:
        a *= exposure
    return _encode_in_place(np.nan_to_num(a, copy=False, nan=0.0, posinf=1.0, neginf=0.0))


def quantize(display: np.ndarray) -> np.ndarray:
    """Display values in [0, 1] (clipped) as 8-bit codes, each the nearest of 0..255, uint8 (same shape)."""
    return np.rint(np.clip(np.asarray(display, dtype=np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)


def to_display(linear: np.ndarray, *, exposure: float = 1.0) -> np.ndarray:
    """8-bit sRGB image of linear RGB: `display_values`, `quantize`d, uint8 (H, W, 3).

    Parameters
    ----------
    linear : ndarray, shape (H, W, 3)
        Linear RGB (e.g. ``View.color``, ``Node.color[face]``).
    exposure : float, keyword-only
        Scale applied before clipping.
    """
    return quantize(display_values(linear, exposure=exposure))


def encode_png(image: np.ndarray) -> bytes:
    """An 8-bit image (`to_display`'s) as PNG file bytes.

    Parameters
    ----------
    image : ndarray of uint8, shape (H, W), (H, W, 3) or (H, W, 4)
        Grey, RGB or RGBA 8-bit codes (`to_display` of linear values, `quantize` of display values).
    """
    from PIL import Image

    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise InputError(f"a PNG takes 8-bit codes, got {a.dtype}; pass ibr.to_display(linear) for a linear "
                         f"image, ibr.display.quantize(display) for display values in [0, 1]")
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] in (3, 4))) or a.size == 0:
        raise InputError(f"a PNG takes an HxW, HxWx3 or HxWx4 image, got shape {a.shape}")
    buf = io.BytesIO()
    # zlib level 1: six times faster than the default 6, and as small on rendered frames within a few percent.
    Image.fromarray(np.ascontiguousarray(a)).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def save_png(path, image: np.ndarray) -> None:
    """Write an 8-bit image (`to_display`'s) to ``path`` as PNG (`encode_png`), atomically.

    Parameters
    ----------
    path : str or Path
        The file; its folder is made if missing.
    image : ndarray of uint8, shape (H, W), (H, W, 3) or (H, W, 4)
        Grey, RGB or RGBA 8-bit codes (`to_display` of linear values, `quantize` of display values).
    """
    png = encode_png(image)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(png)
