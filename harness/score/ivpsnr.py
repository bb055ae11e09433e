"""MPEG's immersive-video PSNR (IV-PSNR, ISO/IEC JTC 1/SC 29/WG 04): PSNR that forgives what a viewer does not see.

Dziembowski et al., "IV-PSNR -- the objective quality metric for immersive video applications", IEEE TCSVT 2022;
reference software github.com/mpeg-miv/IVPSNR. Synthesized views are often right but a pixel off, or a shade
off overall; plain PSNR punishes both as hard as wrong content. IV-PSNR takes, for each pixel of one image, the
best match within a small window of the other (the corresponding pixel shift) after removing a small global
colour offset (the global colour difference), in both directions, and keeps the worse.

The least errors come from a compiled loop (`ibr.jit`, as in `harness.score.filters`), each pixel's window
searched with its running minimum in a register.
"""
from __future__ import annotations

import math

import numpy as np

from harness.score.metrics import Value, psnr_of_mse
from ibr.jit import jit

SHIFT_RADIUS = 2
"""The reference's search range: a pixel is matched within the (2 r + 1) x (2 r + 1) window around it (5 x 5)."""
OFFSET_THRESHOLD = 0.01
"""The reference's unnoticeable colour difference, as a fraction of ``data_range`` (10 of 1023 at 10 bits): a
channel's global offset is removed only while its magnitude stays below it."""


@jit
def _least_errors(a, padded, offset, radius, out):
    # out[y, x]: the least squared difference, summed over channels, of a's pixel (y, x), less offset, to the
    # pixels of b within radius, b given edge-padded by radius: replicated borders never hold a value the
    # window's in-image pixels do not, so the least value is the clipped window's. The offset is subtracted from
    # the difference, (p - q) - m: the other side's (q - p) - (-m) is then its exact negative, so the score is
    # symmetric bit for bit. Three channels get their own loop: an inner loop over the channels halves its speed.
    rows, cols, channels = a.shape
    n = 2 * radius + 1
    for y in range(rows):
        for x in range(cols):
            best = np.inf
            if channels == 3:
                p0, p1, p2 = a[y, x, 0], a[y, x, 1], a[y, x, 2]
                m0, m1, m2 = offset[0], offset[1], offset[2]
                for dy in range(n):
                    row = padded[y + dy]
                    for dx in range(n):
                        t0 = p0 - row[x + dx, 0] - m0
                        t1 = p1 - row[x + dx, 1] - m1
                        t2 = p2 - row[x + dx, 2] - m2
                        v = t0 * t0 + t1 * t1 + t2 * t2
                        best = min(best, v)
            else:
                for dy in range(n):
                    row = padded[y + dy]
                    for dx in range(n):
                        v = 0.0
                        for c in range(channels):
                            t = a[y, x, c] - row[x + dx, c] - offset[c]
                            v += t * t
                        best = min(best, v)
            out[y, x] = best


def _edge_padded(image: np.ndarray, radius: int) -> np.ndarray:
    """(H, W, C) ``image`` with ``radius`` replicated pixels on every side (``np.pad``'s ``edge`` mode, faster)."""
    h, w = image.shape[:2]
    r = radius
    out = np.empty((h + 2 * r, w + 2 * r) + image.shape[2:], image.dtype)
    out[r:r + h, r:r + w] = image
    out[:r, r:r + w] = image[:1]
    out[r + h:, r:r + w] = image[-1:]
    out[:, :r] = out[:, r:r + 1]
    out[:, r + w:] = out[:, r + w - 1:r + w]
    return out


def _pixels(image: np.ndarray) -> np.ndarray:
    """An (H, W) or (H, W, C) image as a contiguous float64 (H, W, C) array."""
    a = np.asarray(image, dtype=np.float64)
    return np.ascontiguousarray(a[..., None] if a.ndim == 2 else a)


def _check_finite(planes: np.ndarray, which: str) -> None:
    # One sum reads the image once, with no boolean temporary; only a non-finite sum pays for the exact test.
    if not math.isfinite(float(planes.sum())) and not np.isfinite(planes).all():
        raise ValueError(f"iv_psnr: {which} holds NaN or infinite values; score finite display images")


def _check_inputs(image0, image1, data_range, radius, offset_threshold) -> tuple[np.ndarray, np.ndarray]:
    """Both images as float64 planes, or ValueError with one line naming what is wrong."""
    s0, s1 = np.shape(image0), np.shape(image1)
    if s0 != s1:
        raise ValueError(f"iv_psnr: images differ in shape: {s0} vs {s1}; render both at one size")
    if len(s0) not in (2, 3) or 0 in s0:
        raise ValueError(f"iv_psnr takes non-empty (H, W) or (H, W, C) images, got shape {s0}")
    if not (math.isfinite(data_range) and data_range > 0):
        raise ValueError(f"iv_psnr: data_range must be finite and positive, got {data_range}")
    if isinstance(radius, bool) or not isinstance(radius, (int, np.integer)) or radius < 0:
        raise ValueError(f"iv_psnr: radius must be a whole number of pixels >= 0, got {radius!r}")
    if not (math.isfinite(offset_threshold) and offset_threshold >= 0):
        raise ValueError(f"iv_psnr: offset_threshold must be finite and >= 0, got {offset_threshold}")
    a, b = _pixels(image0), _pixels(image1)
    _check_finite(a, "image0")
    _check_finite(b, "image1")
    return a, b


def colour_offset(a: np.ndarray, b: np.ndarray, *, limit: float) -> np.ndarray:
    """Per channel of (H, W, C) float64 ``a`` and ``b``, the mean of ``a - b``, or 0 where its magnitude is not below
    ``limit`` (an offset that large is visible, so it stays an error), float64 (C,)."""
    m = np.array([np.mean(a[..., c] - b[..., c], dtype=np.float64) for c in range(a.shape[-1])])
    return np.where(np.abs(m) < limit, m, 0.0)


def one_sided_errors(image0: np.ndarray, image1: np.ndarray, *, data_range: float, radius: int = SHIFT_RADIUS,
                     offset_threshold: float = OFFSET_THRESHOLD) -> tuple[float, float]:
    """IV-PSNR's two mean errors: ``image0`` against ``image1`` and ``image1`` against ``image0``.

    Parameters and checks are `iv_psnr`'s.

    Returns
    -------
    (float, float)
        The mean, over pixels, of each pixel's least squared difference (summed over channels) to the other
        image's pixels within ``radius``, after the colour offset; divided by the channel count (per value).
    """
    a, b = _check_inputs(image0, image1, data_range, radius, offset_threshold)
    offset = colour_offset(a, b, limit=offset_threshold * data_range)
    r = int(radius)
    err_a, err_b = np.empty(a.shape[:2]), np.empty(a.shape[:2])
    _least_errors(a, _edge_padded(b, r), offset, r, err_a)
    _least_errors(b, _edge_padded(a, r), -offset, r, err_b)
    values = float(a.size)
    return float(np.sum(err_a, dtype=np.float64)) / values, float(np.sum(err_b, dtype=np.float64)) / values


def iv_psnr(image0: np.ndarray, image1: np.ndarray, *, data_range: float, radius: int = SHIFT_RADIUS,
            offset_threshold: float = OFFSET_THRESHOLD) -> Value:
    """Immersive-video PSNR (MPEG's IV-PSNR) in dB: PSNR that forgives small pixel shifts and colour offsets.

    For each pixel of ``image0`` the error is the least squared difference, summed over channels, to any pixel
    of ``image1`` within ``radius`` (the window clipped at the borders, which for a least value equals the
    reference's replicated borders), once ``image1`` has been shifted by the global colour offset: per channel the
    mean of ``image0 - image1``, applied only where its magnitude is below ``offset_threshold * data_range``.
    The one-sided value is the PSNR of the mean of those errors per value; IV-PSNR is the lower of the two sides.

    Parameters
    ----------
    image0, image1 : ndarray, shape (H, W) or (H, W, C)
        The images, of one shape, finite; compared in float64.
    data_range : float, keyword-only
        The images' value range (1.0 for display images in [0, 1]).
    radius : int, keyword-only
        The search range in pixels (the reference's 2: a 5 x 5 window); 0 gives PSNR after the colour offset.
    offset_threshold : float, keyword-only
        The unnoticeable colour difference as a fraction of ``data_range`` (the reference's 0.01).

    Returns
    -------
    Value
        The IV-PSNR in dB; None where both sides' errors are 0 (+inf), with `harness.score.metrics.psnr`'s
        reason for identical images, or one saying the offset and shifts left no error for images that differ.

    Raises
    ------
    ValueError
        If the shapes differ, an image is not (H, W) or (H, W, C) or holds NaN or infinite values, or an option
        is out of range.

    Notes
    -----
    The reference software scores YCbCr video with component weights (4:1:1) and averages per-component PSNRs;
    these are RGB display images, so the channels weigh equally and the squared errors pool over them, as
    `harness.score.metrics.psnr` pools them. The reference also rounds the offset to whole code values; here it
    is the exact float64 mean.
    """
    err0, err1 = one_sided_errors(image0, image1, data_range=data_range, radius=radius,
                                  offset_threshold=offset_threshold)
    if err0 == err1 == 0.0 and not np.array_equal(image0, image1):
        return Value(None, "no error left after IV-PSNR's colour offset and pixel shifts (IV-PSNR is +inf)")
    # The lower PSNR is the larger mean error.
    return psnr_of_mse(max(err0, err1), data_range=data_range)
