"""Image metrics on display-referred images: PSNR, SSIM (Wang et al.), FLIP and tear coverage.

Every metric compares *display* images: linear renders go through `to_display` (exposure, clip to
[0, 1], then the sRGB transfer curve), the same for ground truth and synthesis, so the numbers are
what a person sees on an sRGB screen. Metrics are in the scikit-image manner: images positional,
options keyword-only, explicit ``data_range``, float64 accumulation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from skimage.metrics import structural_similarity

SSIM_SIGMA = 1.5
"""Gaussian window of Wang et al. (2004)."""
SSIM_WIN = 11
"""Window size that scikit-image derives from sigma 1.5 (2 * int(3.5 * sigma + 0.5) + 1)."""


@dataclass(frozen=True)
class Value:
    """A metric value, or None with the reason it is undefined (identical images, empty mask...)."""

    value: float | None
    """The number, finite, or None."""
    reason: str | None = None
    """Why ``value`` is None (or why it is capped)."""

    @classmethod
    def of(cls, x: float, why_not_finite: str) -> "Value":
        """Wrap ``x``; non-finite becomes None with ``why_not_finite``."""
        return cls(float(x)) if math.isfinite(x) else cls(None, why_not_finite)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer curve (IEC 61966-2-1) of values in [0, 1], float64."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def to_display(linear: np.ndarray, *, exposure: float = 1.0) -> np.ndarray:
    """Display-referred image: ``linear * exposure``, clipped to [0, 1], sRGB-encoded; NaN -> 0.

    Parameters
    ----------
    linear : ndarray, shape (H, W, 3)
        Linear scene-referred radiance.
    exposure : float, keyword-only
        Scale applied before clipping; the built-in scenes are lit to stay within [0, 1] at 1.
    """
    a = np.asarray(linear, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"expected an HxWx3 image, got shape {a.shape}; drop alpha or add channels")
    if not (exposure > 0 and math.isfinite(exposure)):
        raise ValueError(f"exposure must be a positive finite number, got {exposure}")
    return srgb_encode(np.nan_to_num(a * exposure, nan=0.0, posinf=1.0, neginf=0.0))


def _check_pair(ref: np.ndarray, test: np.ndarray, mask) -> np.ndarray | None:
    if ref.shape != test.shape:
        raise ValueError(f"images differ in shape: {ref.shape} vs {test.shape}; render both at one size")
    if mask is None:
        return None
    m = np.asarray(mask, dtype=bool)
    if m.shape != ref.shape[:2]:
        raise ValueError(f"mask shape {m.shape} does not match the image's {ref.shape[:2]}")
    return m


def psnr_of_mse(mse: float, *, data_range: float) -> Value:
    """PSNR in dB of a mean squared error; None when it is 0 (identical) or undefined (NaN: no pixels)."""
    if not math.isfinite(mse):
        return Value(None, "no pixels")
    if mse == 0.0:
        return Value(None, "identical images (PSNR is +inf)")
    return Value(10.0 * math.log10(data_range**2 / mse))


def psnr(ref: np.ndarray, test: np.ndarray, *, data_range: float, mask=None) -> Value:
    """Peak signal-to-noise ratio in dB over all pixels or those in ``mask``; None if identical."""
    m = _check_pair(ref, test, mask)
    err = (np.asarray(ref, dtype=np.float64) - np.asarray(test, dtype=np.float64)) ** 2
    if m is not None:
        if not m.any():
            return Value(None, "empty mask")
        err = err[m]
    return psnr_of_mse(float(np.mean(err, dtype=np.float64)), data_range=data_range)


def ssim(ref: np.ndarray, test: np.ndarray, *, data_range: float, mask=None) -> Value:
    """Mean SSIM with Wang et al.'s settings (Gaussian sigma 1.5, population covariance).

    With ``mask``, the mean is over mask pixels whose whole window lies in the mask (the mask is
    eroded by the window), so pixels outside the mask do not leak into the score.
    """
    return ssim_means(ref, test, data_range=data_range, masks=(mask,))[0]


def ssim_map(ref: np.ndarray, test: np.ndarray, *, data_range: float) -> tuple[Value, np.ndarray | None]:
    """Whole-image mean SSIM (`ssim`) and the SSIM map averaged over channels, (H, W) float64.

    The map is None (and the mean None with the reason) for images smaller than the window.
    """
    if min(ref.shape[:2]) < SSIM_WIN:
        return Value(None, f"image smaller than the {SSIM_WIN}-pixel SSIM window"), None
    kw = dict(data_range=data_range, gaussian_weights=True, sigma=SSIM_SIGMA, use_sample_covariance=False)
    if ref.ndim == 3:
        kw["channel_axis"] = -1
    mean, smap = structural_similarity(np.asarray(ref, dtype=np.float64), np.asarray(test, dtype=np.float64),
                                       full=True, **kw)
    return Value(float(mean)), smap.mean(axis=-1) if smap.ndim == 3 else smap


def ssim_masked(mean: Value, smap: np.ndarray | None, mask) -> Value:
    """`ssim` over ``mask`` (None: the whole image) from `ssim_map`'s results: the map's mean over the
    mask eroded by the window."""
    if mask is None or smap is None:
        return mean
    inner = ndimage.binary_erosion(np.asarray(mask, bool), structure=np.ones((SSIM_WIN, SSIM_WIN)), border_value=0)
    return Value(float(np.mean(smap[inner], dtype=np.float64))) if inner.any() \
        else Value(None, "mask too thin for the SSIM window")


def ssim_means(ref: np.ndarray, test: np.ndarray, *, data_range: float, masks) -> list[Value]:
    """`ssim` for several masks (None: the whole image) from one SSIM map."""
    for m in masks:
        _check_pair(ref, test, m)
    mean, smap = ssim_map(ref, test, data_range=data_range)
    return [ssim_masked(mean, smap, m) for m in masks]


def flip(ref: np.ndarray, test: np.ndarray, *, mask=None) -> tuple[Value, np.ndarray]:
    """Mean LDR-FLIP (NVIDIA, flip-evaluator) of sRGB display images in [0, 1], and its error map."""
    import flip_evaluator

    m = _check_pair(ref, test, mask)
    r, t = (np.ascontiguousarray(np.clip(a, 0, 1), dtype=np.float32) for a in (ref, test))
    if r.ndim != 3 or r.shape[2] != 3:
        # flip-evaluator calls sys.exit on bad arguments: validate here instead.
        raise ValueError(f"FLIP needs HxWx3 images, got {r.shape}")
    fmap, mean, _ = flip_evaluator.evaluate(r, t, "LDR", inputsRGB=True, applyMagma=False)
    fmap = np.asarray(fmap, dtype=np.float64).reshape(r.shape[:2])
    if m is None:
        return Value(float(mean)), fmap
    if not m.any():
        return Value(None, "empty mask"), fmap
    return Value(float(np.mean(fmap[m], dtype=np.float64))), fmap


def tear_coverage(real: np.ndarray, truth_hit: np.ndarray) -> Value:
    """Fraction of the pixels where ground truth sees geometry that no node covered with real geometry."""
    real, truth_hit = np.asarray(real, dtype=bool), np.asarray(truth_hit, dtype=bool)
    if real.shape != truth_hit.shape:
        raise ValueError(f"coverage {real.shape} and truth mask {truth_hit.shape} differ in shape")
    n = int(truth_hit.sum())
    if n == 0:
        return Value(None, "ground truth sees no geometry")
    return Value(float(np.count_nonzero(truth_hit & ~real)) / n)
