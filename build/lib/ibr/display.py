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
from ibr.jit import jit


@jit
def _clipped(v, exposure, scale):
    # The vectorized numpy formula's order of operations (scale, NaN and inf, clip; the curve in `_curve`), so
    # every output is bit for bit what that formula gives.
    if scale:
        v *= exposure
    if v != v:
        v = 0.0
    elif v == np.inf:
        v = 1.0
    elif v == -np.inf:
        v = 0.0
    return min(max(v, 0.0), 1.0)


@jit
def _curve(v, powered):
    """The sRGB curve at the clipped value ``v``, given ``powered`` = v ** (1 / 2.4)."""
    return v * 12.92 if v <= 0.0031308 else powered * 1.055 - 0.055


def _power(v: np.ndarray) -> np.ndarray:
    # numpy's power over the whole array, not C's pow inside the loops: SIMD code where the CPU has it (AVX-512:
    # several times faster, within a few units in the last place of pow), pow itself elsewhere.
    return np.power(v, 1 / 2.4)


@jit
def _clip_kernel(x, exposure, scale, out):
    for i in range(x.size):
        out[i] = _clipped(np.float64(x[i]), exposure, scale)


@jit
def _curve_kernel(v, powered, out):
    for i in range(v.size):
        out[i] = _curve(v[i], powered[i])


@jit
def _changed_kernel(x, base, pixels, clipped):
    # The pixels of x that differ from base's, and their clipped values (three each); returns how many.
    n = 0
    for p in range(x.shape[0]):
        if x[p, 0] != base[p, 0] or x[p, 1] != base[p, 1] or x[p, 2] != base[p, 2]:
            pixels[n] = p
            for c in range(3):
                clipped[3 * n + c] = _clipped(np.float64(x[p, c]), 1.0, False)
            n += 1
    return n


@jit
def _reusing_kernel(base_out, pixels, clipped, powered, out):
    out[:] = base_out
    for i in range(pixels.shape[0]):
        for c in range(3):
            out[pixels[i], c] = _curve(clipped[3 * i + c], powered[3 * i + c])


def _transfer(linear, exposure: float) -> np.ndarray:
    a = _float_array(linear).reshape(-1)
    clipped = np.empty(a.shape, dtype=np.float64)
    _clip_kernel(a, float(exposure), exposure != 1.0, clipped)
    out = np.empty(np.shape(linear), dtype=np.float64)
    _curve_kernel(clipped, _power(clipped), out.reshape(-1))
    return out


def _float_array(a) -> np.ndarray:
    a = np.ascontiguousarray(a)
    return a if a.dtype in (np.float32, np.float64) else a.astype(np.float64)


def display_values(linear: np.ndarray, *, exposure: float = 1.0) -> np.ndarray:
    """Display-referred image in [0, 1], float64: ``linear * exposure``, clipped, sRGB-encoded; NaN -> 0.

    Parameters
    ----------
    linear : ndarray, shape (H, W, 3)
        Linear scene-referred radiance.
    exposure : float, keyword-only
        Scale applied before clipping; the harness's built-in scenes are lit to stay within [0, 1] at 1.
    """
    shape = np.shape(linear)
    if len(shape) != 3 or shape[2] != 3:
        raise InputError(f"expected an HxWx3 image, got shape {shape}; drop alpha or add channels")
    if not (exposure > 0 and math.isfinite(exposure)):
        raise InputError(f"exposure must be a positive finite number, got {exposure}")
    return _transfer(linear, exposure)


def display_values_reusing(linear: np.ndarray, base: np.ndarray, base_display: np.ndarray) -> np.ndarray:
    """`display_values` of ``linear`` (exposure 1), given another image ``base`` of the same shape and its display
    values: the transfer is per pixel, so pixels equal to ``base``'s take ``base_display``'s values and only the
    others are converted (bit for bit `display_values`). ``base_display`` itself when no pixel differs, so
    callers can tell identical images apart by identity.

    Parameters
    ----------
    linear, base : ndarray, shape (H, W, 3)
        Linear images of one size (float32 or float64).
    base_display : ndarray, shape (H, W, 3)
        ``display_values(base)``.
    """
    shape = np.shape(linear)
    if len(shape) != 3 or shape[2] != 3 or np.shape(base) != shape or np.shape(base_display) != shape:
        raise InputError(f"expected HxWx3 images of one shape, got {shape}, {np.shape(base)} and "
                         f"{np.shape(base_display)}; render them at one size")
    x, b = _float_array(linear), _float_array(base)
    if x.dtype != b.dtype:
        x, b = x.astype(np.float64), b.astype(np.float64)
    flat = lambda a: a.reshape(-1, 3)
    pixels, clipped = np.empty(shape[0] * shape[1], np.int64), np.empty(x.size, np.float64)
    n = _changed_kernel(flat(x), flat(b), pixels, clipped)
    if n == 0:
        return base_display
    out = np.empty(shape, dtype=np.float64)
    _reusing_kernel(flat(np.ascontiguousarray(base_display, dtype=np.float64)), pixels[:n], clipped[:3 * n],
                    _power(clipped[:3 * n]), flat(out))
    return out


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
    # zlib level 1: much faster than the default 6, and nearly as small on rendered frames.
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
