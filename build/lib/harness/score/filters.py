"""Separable 1-D correlations for the scoring metrics, compiled with numba: SSIM's Gaussian window and FLIP's filters.

Each output sample is one independent sum, so the compiled loops run across a line (or across the rows of a
plane) in SIMD while every sum keeps a fixed order of operations:

- `gaussian_reflect` is scipy.ndimage's ``correlate1d`` for a symmetric kernel in ``reflect`` mode, operation
  for operation (the centre tap, then each pair of mirrored samples added before their weight multiplies them,
  outermost pair first), so SSIM keeps scikit-image's values bit for bit, faster than ndimage
  (`benchmarks/scoring_bench.py` times the SSIM maps against scikit-image's).
- `correlate_edge` is the plain left-to-right sum with clamp-to-edge borders, in float32, as FLIP's
  filters are (its values equal BLAS matrix products of the same kernels to float32 rounding, and it
  is faster than those products).

numba compiles them at their first call, once per machine (`ibr.jit`: a few seconds).
"""
from __future__ import annotations

import numpy as np

from ibr.jit import jit

RADIUS = 5
"""`gaussian_reflect`'s kernel radius: SSIM's window (sigma 1.5, truncated at 3.5 sigma)."""


@jit
def _reflect(j: int, n: int) -> int:
    """scipy.ndimage's ``reflect`` (half-sample symmetric) index of ``j`` into a line of ``n`` samples."""
    period = 2 * n
    j %= period
    return j if j < n else period - 1 - j


@jit
def _sym_rows(a, half, out):
    # half[0] is the centre weight, half[j] the weight of the samples j away on either side. The taps are
    # written out (radius 5): a loop over them kept the compiler from running across the line in SIMD.
    planes, rows, n = a.shape
    h0, h1, h2, h3, h4, h5 = half[0], half[1], half[2], half[3], half[4], half[5]
    line = np.empty(n + 10, a.dtype)
    for p in range(planes):
        for y in range(rows):
            src = a[p, y]
            line[5:5 + n] = src
            for j in range(5):
                line[j] = src[_reflect(j - 5, n)]
                line[n + 5 + j] = src[_reflect(n + j, n)]
            o = out[p, y]
            for x in range(n):
                c = x + 5
                acc = line[c] * h0
                acc += (line[c - 5] + line[c + 5]) * h5
                acc += (line[c - 4] + line[c + 4]) * h4
                acc += (line[c - 3] + line[c + 3]) * h3
                acc += (line[c - 2] + line[c + 2]) * h2
                acc += (line[c - 1] + line[c + 1]) * h1
                o[x] = acc


@jit
def _sym_cols(a, half, out):
    planes, n, cols = a.shape
    r = half.shape[0] - 1
    for p in range(planes):
        for y in range(n):
            o = out[p, y]
            c = a[p, y]
            for x in range(cols):
                o[x] = c[x] * half[0]
            for j in range(r, 0, -1):
                w = half[j]
                lo, hi = a[p, _reflect(y - j, n)], a[p, _reflect(y + j, n)]
                for x in range(cols):
                    o[x] += (lo[x] + hi[x]) * w


def gaussian_reflect(planes: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """``ndimage.gaussian_filter(planes, sigma=(0, s, s), mode="reflect")`` with its 1-D ``kernel``, bit for bit.

    Parameters
    ----------
    planes : ndarray, shape (C, H, W)
        float64 planes.
    kernel : ndarray, shape (11,)
        The symmetric 1-D weights (ndimage's for sigma 1.5 truncated at 3.5 sigma: SSIM's window), float64.

    Returns
    -------
    ndarray, shape (C, H, W)
        The planes filtered along H, then along W (ndimage's axis order).
    """
    a = np.ascontiguousarray(planes, dtype=np.float64)
    k = np.asarray(kernel, dtype=np.float64)
    r = k.shape[0] // 2
    if a.ndim != 3 or k.shape != (2 * RADIUS + 1,) or not np.array_equal(k, k[::-1]):
        raise ValueError(f"gaussian_reflect takes (C, H, W) planes and a symmetric 1-D kernel of {2 * RADIUS + 1} taps")
    half = np.ascontiguousarray(k[r:])
    mid = np.empty_like(a)
    _sym_cols(a, half, mid)
    out = np.empty_like(a)
    _sym_rows(mid, half, out)
    return out


@jit
def _edge_rows(a, k, out):
    lines, n = a.shape
    r = k.shape[0] // 2
    line = np.empty(n + 2 * r, a.dtype)
    for y in range(lines):
        src = a[y]
        line[r:r + n] = src
        line[:r] = src[0]
        line[n + r:] = src[n - 1]
        o = out[y]
        for x in range(n):
            o[x] = 0.0
        for i in range(k.shape[0]):
            w = k[i]
            for x in range(n):
                o[x] += w * line[x + i]


@jit
def _edge_cols(a, k, out):
    planes, n, cols = a.shape
    r = k.shape[0] // 2
    for p in range(planes):
        for y in range(n):
            o = out[p, y]
            for x in range(cols):
                o[x] = 0.0
            for i in range(k.shape[0]):
                w = k[i]
                src = a[p, min(max(y + i - r, 0), n - 1)]
                for x in range(cols):
                    o[x] += w * src[x]


def correlate_edge(a: np.ndarray, kernels, *, axis: int) -> np.ndarray:
    """``a`` correlated with each of ``kernels`` along ``axis`` (-1 or -2), clamp-to-edge borders, float32.

    Parameters
    ----------
    a : ndarray, shape (..., H, W)
        float32 planes.
    kernels : sequence of ndarray, each shape (2 r + 1,)
        Weights of one odd length; output sample x is sum_i kernel[i] a[x + i - r] (i ascending), the index
        clamped to the image.
    axis : int, keyword-only
        -1 (along rows) or -2 (along columns).

    Returns
    -------
    ndarray, shape (K, ..., H, W)
        One correlation per kernel, contiguous.
    """
    ks = [np.ascontiguousarray(k, dtype=np.float32) for k in kernels]
    if not ks or len({k.shape for k in ks}) != 1 or ks[0].ndim != 1 or ks[0].shape[0] % 2 == 0:
        raise ValueError("kernels must be one or more of a single odd length")
    if axis not in (-1, -2):
        raise ValueError(f"axis must be -1 or -2, got {axis}")
    src = np.ascontiguousarray(a, dtype=np.float32)
    h, w = src.shape[-2:]
    out = np.empty((len(ks),) + src.shape, np.float32)
    for k, o in zip(ks, out):
        if axis == -1:
            _edge_rows(src.reshape(-1, w), k, o.reshape(-1, w))
        else:
            _edge_cols(src.reshape(-1, h, w), k, o.reshape(-1, h, w))
    return out
