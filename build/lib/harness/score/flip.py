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
- Each separable pass is a compiled loop (`harness.score.filters.correlate_edge`) that runs across whole lines in
  SIMD, each output's sum in a fixed order.
- Each power (the sRGB curve's, CIELab's cube root, ``** q_c``, ``** q_f``, ``** (1 - feature)``) is numpy's
  float32 ``power`` over a whole plane between compiled per-pixel loops (`_power`): SIMD code where the CPU has
  it (AVX-512; within one unit in the last place of ``powf``), ``powf`` itself elsewhere; q_f's 1/2 and the cube
  root are numpy's ``sqrt`` and ``cbrt``. On an AVX-512 machine a frame's scoring takes less CPU than with
  ``powf`` inside the loops (`benchmarks/scoring_bench.py` times a frame's scoring).

The maps equal flip-evaluator's to float32 rounding: identical inputs give identical zeros, and the
rest agree to a few units of the float32 HyAB distance (``tests/harness/score/test_flip.py`` checks both
against flip-evaluator, which stays the test's independent implementation). A test image costs far less
here than in flip-evaluator, which also redoes the reference half per call (`benchmarks/scoring_bench.py`
times both).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.score.filters import correlate_edge
from ibr.jit import jit

F = np.float32
PI = F(3.14159265358979)
"""FLIP.h's pi, in float32 (so are its squares and every constant below)."""
PPD = F(F(0.7) * (F(3840.0) / F(0.7)) * (PI / F(180.0)))
"""Pixels per degree: FLIP's default viewing (0.7 m from a 0.7 m wide 3840-pixel screen), 67.02."""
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


def _separable(a: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    return correlate_edge(correlate_edge(a, [kernel], axis=-1)[0], [kernel], axis=-2)[0]


def _power(base: np.ndarray, exponent) -> np.ndarray:
    """``base ** exponent`` in float32, elementwise, by numpy: where the CPU has SIMD code for it (AVX-512) several
    times faster than the compiled loops' scalar ``powf`` and within one unit in the last place of it; elsewhere
    that same ``powf``. The kernels below leave each power to it and do the rest around it. The exponents 1/2 (q_f)
    and 1/3 (CIELab's) are numpy's ``sqrt`` and ``cbrt``, faster still than ``power``: the square root
    correctly rounded, the cube root within an ulp of the true one (``powf`` raises to float32's 1/3, 1e-8
    above it)."""
    if np.ndim(exponent) == 0 and exponent == F(0.5):
        return np.sqrt(base, dtype=F)
    if np.ndim(exponent) == 0 and exponent == F(1.0) / F(3.0):
        return np.cbrt(base, dtype=F)
    return np.power(base, exponent, dtype=F)


_SRGB_GAMMA = F(2.4)


def _ycxcz(srgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Planes Y, Cx, Cz of an sRGB image (H, W, 3) in [0, 1]."""
    s = np.ascontiguousarray(srgb, dtype=F).reshape(-1, 3)
    clamped, base = np.empty((3, s.shape[0]), F), np.empty((3, s.shape[0]), F)
    _srgb_clamped(s, clamped, base)
    out = np.empty((3,) + srgb.shape[:2], F)
    _ycxcz_kernel(clamped, _power(base, _SRGB_GAMMA), _RGB_TO_XYZ, _INV_WHITE, out.reshape(3, -1))
    return out[0], out[1], out[2]


@jit
def _srgb_clamped(s, clamped, base):
    # FLIP.h's first clamp, and the base of the sRGB curve's power (taken by `_power`), per channel.
    for i in range(s.shape[0]):
        for c in range(3):
            v = min(max(s[i, c], np.float32(0.0)), np.float32(1.0))
            clamped[c, i] = v
            base[c, i] = (v + np.float32(0.055)) / np.float32(1.055)


@jit
def _linear(v, powered):
    """The sRGB curve at the clamped value ``v``, given ``powered`` = ((v + 0.055) / 1.055) ** 2.4; clamped."""
    v = v / np.float32(12.92) if v <= np.float32(0.04045) else powered
    return min(max(v, np.float32(0.0)), np.float32(1.0))


@jit
def _ycxcz_kernel(clamped, powered, m, iw, out):
    # Per pixel, in FLIP.h's float32 order: sRGB to linear, clamp, XYZ / white, YCxCz.
    for i in range(clamped.shape[1]):
        r, g, b = (_linear(clamped[0, i], powered[0, i]), _linear(clamped[1, i], powered[1, i]),
                   _linear(clamped[2, i], powered[2, i]))
        x = (m[0, 0] * r + m[0, 1] * g + m[0, 2] * b) * iw[0]
        y = (m[1, 0] * r + m[1, 1] * g + m[1, 2] * b) * iw[1]
        z = (m[2, 0] * r + m[2, 1] * g + m[2, 2] * b) * iw[2]
        out[0, i] = np.float32(116.0) * y - np.float32(16.0)
        out[1, i] = np.float32(500.0) * (x - y)
        out[2, i] = np.float32(200.0) * (y - z)


_DELTA = F(6.0) / F(29.0)
_DELTA_CUBE = _DELTA * (_DELTA * _DELTA)


_FACTOR, _TERM = F(1.0) / (F(3.0) * (_DELTA * _DELTA)), F(4.0) / F(29.0)


@jit
def _xyz_over_white(rgb, to_xyz, iw, t):
    # XYZ of linear RGB, each divided by the white's: CIELab's f takes them (`_hunt_lab_planes`).
    for i in range(rgb.shape[1]):
        r, g, b = rgb[0, i], rgb[1, i], rgb[2, i]
        for c in range(3):
            t[c, i] = (to_xyz[c, 0] * r + to_xyz[c, 1] * g + to_xyz[c, 2] * b) * iw[c]


@jit
def _hunt_lab_kernel(t, cube_root, delta_cube, factor, term, out):
    # CIELab's f (the cube root `_power` took, or the linear part near 0), then L and the Hunt-adjusted a, b.
    for i in range(t.shape[1]):
        fx = cube_root[0, i] if t[0, i] > delta_cube else factor * t[0, i] + term
        fy = cube_root[1, i] if t[1, i] > delta_cube else factor * t[1, i] + term
        fz = cube_root[2, i] if t[2, i] > delta_cube else factor * t[2, i] + term
        lum = np.float32(116.0) * fy - np.float32(16.0)
        out[0, i] = lum
        out[1, i] = np.float32(0.01) * lum * (np.float32(500.0) * (fx - fy))
        out[2, i] = np.float32(0.01) * lum * (np.float32(200.0) * (fy - fz))


def _hunt_lab_planes(rgb: np.ndarray) -> np.ndarray:
    """CIELab (L, a, b) with the Hunt adjustment of a and b (scaled by 0.01 L) of linear RGB planes (3, N) in
    [0, 1], float32 (3, N)."""
    t = np.empty(rgb.shape, F)
    _xyz_over_white(rgb, _RGB_TO_XYZ, _INV_WHITE, t)
    out = np.empty(rgb.shape, F)
    _hunt_lab_kernel(t, _power(t, F(1.0) / F(3.0)), _DELTA_CUBE, _FACTOR, _TERM, out)
    return out


def _filtered_lab(y, cx, cz) -> np.ndarray:
    """The contrast-filtered image as Hunt-adjusted CIELab planes, (3, H, W)."""
    fy = _separable(y, _Y)
    fcx = _separable(cx, _CX)
    cz1, cz2 = correlate_edge(cz, [_CZ1, _CZ2], axis=-1)
    fcz = correlate_edge(cz1, [_CZ1], axis=-2)[0] + correlate_edge(cz2, [_CZ2], axis=-2)[0]
    rgb = np.empty((3, y.size), F)
    _filtered_rgb(fy.ravel(), fcx.ravel(), fcz.ravel(), _XYZ_TO_RGB, _WHITE, rgb)
    return _hunt_lab_planes(rgb).reshape((3,) + y.shape)


@jit
def _filtered_rgb(fy_, fcx, fcz, to_rgb, white, rgb):
    # Filtered YCxCz to XYZ, to linear RGB clamped, per pixel in float32.
    one, zero = np.float32(1.0), np.float32(0.0)
    for i in range(fy_.shape[0]):
        fy = (fy_[i] + np.float32(16.0)) / np.float32(116.0)
        x = (fy + fcx[i] / np.float32(500.0)) * white[0]
        y = fy * white[1]
        z = (fy - fcz[i] / np.float32(200.0)) * white[2]
        rgb[0, i] = min(max(to_rgb[0, 0] * x + to_rgb[0, 1] * y + to_rgb[0, 2] * z, zero), one)
        rgb[1, i] = min(max(to_rgb[1, 0] * x + to_rgb[1, 1] * y + to_rgb[1, 2] * z, zero), one)
        rgb[2, i] = min(max(to_rgb[2, 0] * x + to_rgb[2, 1] * y + to_rgb[2, 2] * z, zero), one)


def _features(y) -> np.ndarray:
    """Edge and point magnitudes of the normalised achromatic plane, (2, ..., H, W)."""
    yn = y * (F(1.0) / F(116.0)) + F(16.0) / F(116.0)
    dx, ddx, gx = correlate_edge(yn, [_DG, _DDG, _G], axis=-1)
    dx, ddx = correlate_edge(np.stack([dx, ddx]), [_G], axis=-2)[0]
    dy, ddy = correlate_edge(gx, [_DG, _DDG], axis=-2)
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
        crop reaches the filters' radius (`harness.score.metrics.FLIP_RADIUS`) beyond them, clamped as FLIP clamps."""
        return Prepared(lab=self.lab[:, rows, cols], features=self.features[:, rows, cols])


def prepare(srgb: np.ndarray) -> Prepared:
    """The `Prepared` half of an sRGB display image (H, W, 3), values in [0, 1] (clipped)."""
    # One image at a time: a frame's seven prepared together are slower (their planes no longer fit the
    # cache).
    y, cx, cz = _ycxcz(srgb)
    return Prepared(lab=_filtered_lab(y, cx, cz), features=_features(y))


def _max_distance() -> F:
    """FLIP's largest colour distance: green against blue, Hunt-adjusted HyAB, to the power q_c."""
    green, blue = _hunt_lab_planes(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], F)).T
    d = np.abs(green[0] - blue[0]) + np.sqrt((green[1] - blue[1]) * (green[1] - blue[1])
                                             + (green[2] - blue[2]) * (green[2] - blue[2]))
    return F(np.power(d, _GQC))


_CMAX = _max_distance()


def flip_map(reference: Prepared, test: Prepared) -> np.ndarray:
    """The LDR-FLIP error map of ``test`` against ``reference``, float32 (H, W) in [0, 1]."""
    if reference.lab.shape != test.lab.shape:
        raise ValueError(f"images differ in shape: {reference.lab.shape[1:]} vs {test.lab.shape[1:]}")
    hyab, scaled = (np.empty(reference.lab.shape[1:], F) for _ in range(2))
    _hyab_kernel(reference.lab, test.lab, reference.features, test.features, hyab, scaled)
    colour, exponent = _redistributed(_power(hyab, _GQC), _CMAX), F(1.0) - _power(scaled, _GQF)
    return _power(colour, exponent)


@jit
def _hyab_kernel(lab_r, lab_t, feat_r, feat_t, hyab, scaled):
    # Per pixel, in FLIP.h's float32 order: the HyAB distance, and the feature difference over sqrt 2 (each then
    # goes through its power: `_power`).
    inv_sqrt2 = np.float32(1.0) / np.sqrt(np.float32(2.0))
    h, w = hyab.shape
    for y in range(h):
        for x in range(w):
            da = lab_r[1, y, x] - lab_t[1, y, x]
            db = lab_r[2, y, x] - lab_t[2, y, x]
            hyab[y, x] = abs(lab_r[0, y, x] - lab_t[0, y, x]) + np.sqrt(da * da + db * db)
            scaled[y, x] = inv_sqrt2 * max(abs(feat_r[0, y, x] - feat_t[0, y, x]), abs(feat_r[1, y, x] - feat_t[1, y, x]))


def _redistributed(c: np.ndarray, cmax: F) -> np.ndarray:
    """FLIP's error redistribution of the colour differences ``c`` (HyAB ** q_c), float32."""
    out = np.empty(c.shape, F)
    _redistribute_kernel(c.ravel(), F(_GPC * cmax), F(cmax), _GPT, out.ravel())
    return out


@jit
def _redistribute_kernel(c, pccmax, cmax, pt, out):
    for i in range(c.shape[0]):
        v = c[i]
        out[i] = v * (pt / pccmax) if v < pccmax else pt + ((v - pccmax) / (cmax - pccmax)) * (np.float32(1.0) - pt)
