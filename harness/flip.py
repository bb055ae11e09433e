"""LDR-FLIP (Andersson et al., HPG 2020) in numpy: NVIDIA's float32 algorithm, the reference image's half shared.

The steps and constants are those of NVIDIA's ``FLIP.h`` (flip-evaluator 1.7, the LDR path with sRGB
inputs): sRGB to linear RGB, clamp, YCxCz; the contrast sensitivity filters (Gaussians of the paper's
constants, the blue-yellow one a sum of two, applied separably with clamp-to-edge borders); back to
linear RGB, clamp, CIELab with the Hunt adjustment, HyAB distance, ``** 0.7`` and the error
redistribution; the edge and point detectors (first and second Gaussian derivatives of the normalised
achromatic channel); ``colour ** (1 - feature)``. Everything is float32, as there.

What differs is how, not what:

- The reference image's filtered colours and features do not depend on the test image: `prepare`
  computes them once, and every test image of a frame is compared with them (`flip_map`).
- Each separable pass is a matrix product (BLAS) of the image, cut into blocks of `BLOCK` samples
  with the filter's reach on each side, with one banded matrix, instead of a scalar loop.

The maps equal flip-evaluator's to float32 rounding: identical inputs give identical zeros, and the
rest agree to a few units of the float32 HyAB distance (``tests/harness/test_flip.py`` checks both
against flip-evaluator, which stays the test's independent implementation). Measured on 256x256 on
the reference machine: 7 ms per test image against 86 ms for flip-evaluator (whose reference half is
also redone per call).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

F = np.float32
PI = F(3.14159265358979)
"""FLIP.h's pi, in float32 (so are its squares and every constant below)."""
PPD = F(F(0.7) * (F(3840.0) / F(0.7)) * (PI / F(180.0)))
"""Pixels per degree: FLIP's default viewing (0.7 m from a 0.7 m wide 3840-pixel screen), 67.02."""
BLOCK = 64
"""Output samples per block of a separable pass (one banded matrix of BLOCK + 2 r rows serves all blocks)."""
_GPT, _GPC, _GQC, _GW, _GQF = F(0.95), F(0.4), F(0.7), F(0.082), F(0.5)
"""FLIP's constants: error redistribution (p_t, p_c), colour exponent q_c, feature width w, feature exponent q_f."""
_RGB_TO_XYZ = np.array([[F(10135552.0) / F(24577794.0), F(8788810.0) / F(24577794.0), F(4435075.0) / F(24577794.0)],
                        [F(2613072.0) / F(12288897.0), F(8788810.0) / F(12288897.0), F(887015.0) / F(12288897.0)],
                        [F(1425312.0) / F(73733382.0), F(8788810.0) / F(73733382.0), F(70074185.0) / F(73733382.0)]])
_XYZ_TO_RGB = np.array([[3.241003275, -1.537398934, -0.498615861], [-0.969224334, 1.875930071, 0.041554224],
                        [0.055639423, -0.204011202, 1.057148933]], dtype=F)
_WHITE = np.array([0.950428545, 1.0, 1.088900371], dtype=F)
"""D65, FLIP's reference illuminant (and its inverse below)."""
_INV_WHITE = np.array([1.052156925, 1.0, 0.918357670], dtype=F)


def _sum(values) -> F:
    """Left-to-right float32 sum, as FLIP.h accumulates its filter weights."""
    total = F(0.0)
    for v in values:
        total = F(total + v)
    return total


def _exp(x) -> F:
    """``expf``: the correctly rounded float32 exponential."""
    return F(math.exp(float(x)))


def _spatial_filters() -> tuple[np.ndarray, ...]:
    """The contrast sensitivity filters (achromatic, red-green, the two blue-yellow Gaussians), 1-D float32."""
    pi_sq = PI * PI
    radius = int(math.ceil(F(3.0) * np.sqrt(F(0.04) / (F(2.0) * pi_sq)) * PPD))  # the widest Gaussian, b = 0.04
    rows = []
    for x in range(2 * radius + 1):
        ix = F(x - radius) * (F(1.0) / PPD)
        x2 = ix * ix
        g = lambda a, b: F(a) * np.sqrt(PI / F(b)) * _exp(-pi_sq * x2 / F(b))
        g_sqrt = lambda a, b: np.sqrt(F(a) * np.sqrt(PI / F(b))) * _exp(-pi_sq * x2 / F(b))
        rows.append((g(1.0, 0.0047), g(1.0, 0.0053), g_sqrt(34.1, 0.04), g_sqrt(13.5, 0.025)))
    y, cx, cz1, cz2 = np.array(rows, dtype=F).T
    s = [_sum(w) for w in (y, cx, cz1, cz2)]
    cz = F(1.0) / np.sqrt(s[2] * s[2] + s[3] * s[3])
    return y * (F(1.0) / s[0]), cx * (F(1.0) / s[1]), cz1 * cz, cz2 * cz


def _feature_filters() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Gaussian and its first and second derivatives (edges, points), 1-D float32, normalised as FLIP does."""
    sd = F(0.5) * _GW * PPD
    radius = int(math.ceil(F(3.0) * sd))
    xs = [F(x - radius) for x in range(2 * radius + 1)]
    g = np.array([_exp(-(x * x) / (F(2.0) * sd * sd)) for x in xs], dtype=F)
    dg = np.array([-x * w for x, w in zip(xs, g)], dtype=F)
    ddg = np.array([(x * x / (sd * sd) - F(1.0)) * w for x, w in zip(xs, g)], dtype=F)

    def signed(w):  # positive weights sum to 1, negative ones to -1
        return np.where(w > 0, w / _sum(w[w > 0]), w / _sum(-w[~(w > 0)])).astype(F)

    return g / _sum(g), signed(dg), signed(ddg)


_Y, _CX, _CZ1, _CZ2 = _spatial_filters()
_G, _DG, _DDG = _feature_filters()


@lru_cache(maxsize=16)
def _bands(kernels: tuple[tuple[float, ...], ...]) -> np.ndarray:
    """(BLOCK + 2 r, K BLOCK) matrix taking a block with its reach to the block's correlation with each of the
    K ``kernels``, side by side."""
    out = np.zeros((BLOCK + len(kernels[0]) - 1, len(kernels) * BLOCK), dtype=F)
    for j, kernel in enumerate(kernels):
        for i in range(BLOCK):
            out[i:i + len(kernel), j * BLOCK + i] = kernel
    return out


def correlate(a: np.ndarray, kernels, *, axis: int) -> np.ndarray:
    """``a`` correlated with each of ``kernels`` along ``axis`` (-1 or -2), clamp-to-edge borders, float32.

    Parameters
    ----------
    a : ndarray, shape (..., H, W)
        float32 planes.
    kernels : sequence of ndarray, each shape (2 r + 1,)
        Weights of one length; output sample x is sum_i kernel[i] a[x + i - r], the index clamped to the image.
    axis : int, keyword-only
        -1 (along rows) or -2 (along columns).

    Returns
    -------
    ndarray, shape (K, ..., H, W)
        One correlation per kernel, contiguous.
    """
    ks = tuple(tuple(float(w) for w in k) for k in kernels)
    if not ks or len({len(k) for k in ks}) != 1 or len(ks[0]) % 2 == 0:
        raise ValueError("kernels must be one or more of a single odd length")
    if axis == -2:
        return np.ascontiguousarray(np.swapaxes(correlate(np.swapaxes(a, -1, -2), ks, axis=-1), -1, -2))
    if axis != -1:
        raise ValueError(f"axis must be -1 or -2, got {axis}")
    r, n = len(ks[0]) // 2, a.shape[-1]
    blocks = -(-n // BLOCK)
    padded = np.pad(a, [(0, 0)] * (a.ndim - 1) + [(r, r + blocks * BLOCK - n)], mode="edge")
    # Blocks of BLOCK outputs, each with its reach: overlapping windows, copied into one matrix for BLAS, and
    # every kernel's band beside the others: one product for all of them.
    win = sliding_window_view(padded, BLOCK + 2 * r, axis=-1)[..., ::BLOCK, :].reshape(-1, BLOCK + 2 * r)
    out = (win @ _bands(ks)).reshape(-1, blocks, len(ks), BLOCK)
    return np.moveaxis(out, 2, 0).reshape(len(ks), *a.shape[:-1], blocks * BLOCK)[..., :n]


def _separable(a: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    return correlate(correlate(a, [kernel], axis=-1)[0], [kernel], axis=-2)[0]


def _matrix(m: np.ndarray, c) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``m`` (3, 3) applied to the planes ``c`` (3 of them), row by row as FLIP.h writes it."""
    return tuple(m[i, 0] * c[0] + m[i, 1] * c[1] + m[i, 2] * c[2] for i in range(3))


def _ycxcz(srgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Planes Y, Cx, Cz of sRGB images (..., H, W, 3) in [0, 1]."""
    s = np.moveaxis(np.clip(np.asarray(srgb, dtype=F), F(0.0), F(1.0)), -1, 0)
    lin = np.clip(np.where(s <= F(0.04045), s / F(12.92), np.power((s + F(0.055)) / F(1.055), F(2.4))),
                  F(0.0), F(1.0))
    x, y, z = (v * w for v, w in zip(_matrix(_RGB_TO_XYZ, lin), _INV_WHITE))
    return F(116.0) * y - F(16.0), F(500.0) * (x - y), F(200.0) * (y - z)


_DELTA = F(6.0) / F(29.0)
_DELTA_CUBE = _DELTA * (_DELTA * _DELTA)


def _hunt_lab(x, y, z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CIELab of XYZ planes with the Hunt adjustment of a and b (scaled by 0.01 L)."""
    factor, term = F(1.0) / (F(3.0) * (_DELTA * _DELTA)), F(4.0) / F(29.0)
    fx, fy, fz = (np.where(t > _DELTA_CUBE, np.power(t, F(1.0) / F(3.0)), factor * t + term)
                  for t in (v * w for v, w in zip((x, y, z), _INV_WHITE)))
    lum = F(116.0) * fy - F(16.0)
    return lum, F(0.01) * lum * (F(500.0) * (fx - fy)), F(0.01) * lum * (F(200.0) * (fy - fz))


def _filtered_lab(y, cx, cz) -> np.ndarray:
    """The contrast-filtered image as Hunt-adjusted CIELab planes, (3, ..., H, W)."""
    fy = (_separable(y, _Y) + F(16.0)) / F(116.0)
    fx = (fy + _separable(cx, _CX) / F(500.0)) * _WHITE[0]
    cz1, cz2 = correlate(cz, [_CZ1, _CZ2], axis=-1)
    fz = (fy - (correlate(cz1, [_CZ1], axis=-2)[0] + correlate(cz2, [_CZ2], axis=-2)[0]) / F(200.0)) * _WHITE[2]
    rgb = [np.clip(c, F(0.0), F(1.0)) for c in _matrix(_XYZ_TO_RGB, (fx, fy * _WHITE[1], fz))]
    return np.stack(_hunt_lab(*_matrix(_RGB_TO_XYZ, rgb)))


def _features(y) -> np.ndarray:
    """Edge and point magnitudes of the normalised achromatic plane, (2, ..., H, W)."""
    yn = y * (F(1.0) / F(116.0)) + F(16.0) / F(116.0)
    dx, ddx, gx = correlate(yn, [_DG, _DDG, _G], axis=-1)
    dx, ddx = correlate(np.stack([dx, ddx]), [_G], axis=-2)[0]
    dy, ddy = correlate(gx, [_DG, _DDG], axis=-2)
    return np.stack([np.sqrt(dx * dx + dy * dy), np.sqrt(ddx * ddx + ddy * ddy)])


@dataclass(frozen=True, eq=False)
class Prepared:
    """An image's half of LDR-FLIP, computed once (`prepare`) and compared with any image of its size."""

    lab: np.ndarray
    """Contrast-filtered, Hunt-adjusted CIELab planes, float32 (3, H, W)."""
    features: np.ndarray
    """Edge and point detector magnitudes, float32 (2, H, W)."""

    def window(self, rows: slice, cols: slice) -> "Prepared":
        """The part of this half over ``rows`` and ``cols`` (views): what a crop's own half holds there, if the
        crop reaches the filters' radius (`harness.metrics.FLIP_RADIUS`) beyond them, clamped as FLIP clamps."""
        return Prepared(lab=self.lab[:, rows, cols], features=self.features[:, rows, cols])


def prepare(srgb: np.ndarray) -> Prepared:
    """The `Prepared` half of an sRGB display image (H, W, 3), values in [0, 1] (clipped)."""
    # One image at a time: preparing a frame's seven together was slower (13 against 9.5 ms an image, their
    # planes no longer fit the cache).
    y, cx, cz = _ycxcz(srgb)
    return Prepared(lab=_filtered_lab(y, cx, cz), features=_features(y))


def _max_distance() -> F:
    """FLIP's largest colour distance: green against blue, Hunt-adjusted HyAB, to the power q_c."""
    green, blue = (_hunt_lab(*_matrix(_RGB_TO_XYZ, [np.array([v], F) for v in c])) for c in ((0, 1, 0), (0, 0, 1)))
    d = np.abs(green[0] - blue[0]) + np.sqrt((green[1] - blue[1]) * (green[1] - blue[1])
                                             + (green[2] - blue[2]) * (green[2] - blue[2]))
    return F(np.power(d, _GQC)[0])


_CMAX = _max_distance()
_PCCMAX = _GPC * _CMAX


def flip_map(reference: Prepared, test: Prepared) -> np.ndarray:
    """The LDR-FLIP error map of ``test`` against ``reference``, float32 (H, W) in [0, 1]."""
    if reference.lab.shape != test.lab.shape:
        raise ValueError(f"images differ in shape: {reference.lab.shape[1:]} vs {test.lab.shape[1:]}")
    (lr, ar, br), (lt, at, bt) = reference.lab, test.lab
    hyab = np.abs(lr - lt) + np.sqrt((ar - at) * (ar - at) + (br - bt) * (br - bt))
    c = np.power(hyab, _GQC)
    colour = np.where(c < _PCCMAX, c * (_GPT / _PCCMAX),
                      _GPT + ((c - _PCCMAX) / (_CMAX - _PCCMAX)) * (F(1.0) - _GPT))
    (er, pr), (et, pt) = reference.features, test.features
    diff = np.maximum(np.abs(er - et), np.abs(pr - pt))
    feature = np.power((F(1.0) / np.sqrt(F(2.0))) * diff, _GQF)
    return np.power(colour, F(1.0) - feature)
