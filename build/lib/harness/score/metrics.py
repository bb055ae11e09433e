"""Image metrics on display-referred images: PSNR, SSIM (Wang et al.), FLIP and tear coverage.

Every metric compares *display* images: linear renders go through `display_floats` (exposure, clip to
[0, 1], then the sRGB transfer curve; `ibr.display` holds it), the same for ground truth and
synthesis, so the numbers are what a person sees on an sRGB screen. Metrics are in the scikit-image
manner: images positional, options keyword-only, explicit ``data_range``, float64 accumulation.

SSIM is scikit-image's `structural_similarity` with Wang et al.'s settings, bit for bit; FLIP is NVIDIA's
LDR-FLIP (`harness.score.flip`, equal to flip-evaluator to float32 rounding). A frame's images are scored against
one truth, whose half of each metric `score_maps_reusing` computes once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import ndimage

from harness.score import flip as ldr_flip
from harness.score.filters import gaussian_reflect
from ibr.jit import jit
from ibr.display import display_values

SSIM_SIGMA = 1.5
"""Gaussian window of Wang et al. (2004)."""
SSIM_WIN = 11
"""Window size that scikit-image derives from sigma 1.5 (2 * int(3.5 * sigma + 0.5) + 1)."""
SSIM_RADIUS = SSIM_WIN // 2
"""A pixel's SSIM depends on the truth and test pixels within this Chebyshev distance (the 11x11 window)."""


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


display_floats = display_values
"""Display-referred float image in [0, 1] (`ibr.display.display_values`, the one home of the transfer):
what every metric compares and every harness picture shows."""


def channel_sum(a: np.ndarray) -> np.ndarray:
    """``a.sum(axis=-1)`` of an (H, W, C) array, bit for bit (channels added left to right, as numpy does), without
    numpy's per-pixel reduction loop, which is slow for as few as three channels."""
    out = a[..., 0].copy() if a.shape[-1] == 1 else a[..., 0] + a[..., 1]
    for c in range(2, a.shape[-1]):
        out += a[..., c]
    return out


def differs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Where two (H, W, C) images differ in any channel, bool (H, W) (`channel_sum`'s speed for ``np.any``)."""
    ne = a != b
    out = ne[..., 0].copy()
    for c in range(1, ne.shape[-1]):
        out |= ne[..., c]
    return out


class PairDiffs:
    """`differs` of pairs of ``images`` (by index), each pair compared once: the reuse plan of
    `score_maps_reusing` and the caller's own pair comparisons share them. The very same array twice differs
    nowhere."""

    def __init__(self, images) -> None:
        self._images = list(images)
        self._masks: dict[tuple[int, int], np.ndarray] = {}

    def __call__(self, i: int, j: int) -> np.ndarray:
        """Where images ``i`` and ``j`` differ, bool (H, W); read-only (shared)."""
        key = (min(i, j), max(i, j))
        if key not in self._masks:
            a, b = self._images[key[0]], self._images[key[1]]
            mask = np.zeros(a.shape[:2], bool) if a is b else differs(a, b)
            mask.flags.writeable = False
            self._masks[key] = mask
        return self._masks[key]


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


_K1, _K2 = 0.01, 0.03
"""Wang et al.'s SSIM constants (scikit-image's defaults): C1 = (K1 R)^2, C2 = (K2 R)^2."""


def _gaussian_kernel() -> np.ndarray:
    """scikit-image's SSIM window in 1-D: ndimage's Gaussian weights for sigma 1.5, truncated at 3.5 sigma (the
    same expression, so the same float64 values)."""
    x = np.arange(-SSIM_RADIUS, SSIM_RADIUS + 1)
    phi = np.exp(-0.5 / (SSIM_SIGMA * SSIM_SIGMA) * x ** 2)
    return phi / phi.sum()


_SSIM_KERNEL = _gaussian_kernel()


def _gaussian(planes: np.ndarray) -> np.ndarray:
    """scikit-image's SSIM window on each of (C, H, W) planes: ndimage's ``gaussian_filter(sigma=(0, 1.5, 1.5),
    truncate=3.5, mode="reflect")`` operation for operation (`harness.score.filters.gaussian_reflect`), bit for bit."""
    return gaussian_reflect(planes, _SSIM_KERNEL)


def _planes(image: np.ndarray) -> np.ndarray:
    """An (H, W) or (H, W, C) image as contiguous float64 planes (C, H, W): per-pixel arithmetic then runs over
    whole planes rather than three values at a time."""
    a = np.asarray(image, dtype=np.float64)
    return np.ascontiguousarray(a[None] if a.ndim == 2 else np.moveaxis(a, -1, 0))


@dataclass(frozen=True, eq=False)
class SsimTruth:
    """The reference image's half of SSIM (its windowed mean and variance), computed once per frame."""

    image: np.ndarray
    """The image as planes, float64 (C, H, W)."""
    mean: np.ndarray
    """Its windowed mean per channel, float64 (C, H, W)."""
    mean_sq: np.ndarray
    """The mean squared, float64 (C, H, W)."""
    variance: np.ndarray
    """Its windowed variance per channel (population), float64 (C, H, W)."""


def ssim_truth(ref: np.ndarray) -> SsimTruth:
    """The `SsimTruth` of ``ref``, (H, W) or (H, W, C)."""
    x = _planes(ref)
    ux = _gaussian(x)
    mean_sq = ux * ux
    return SsimTruth(image=x, mean=ux, mean_sq=mean_sq, variance=_gaussian(x * x) - mean_sq)


def ssim_full_map(truth: SsimTruth, test: np.ndarray, *, data_range: float) -> np.ndarray:
    """SSIM map of ``test`` against ``truth``, averaged over channels, float64 (H, W).

    scikit-image's `structural_similarity` (Gaussian weights, sigma 1.5, population covariance, ``full=True``)
    with the reference's half shared: the same filters and the same arithmetic, in the same order (doubling
    and squaring are exact, so they may move), so the map equals scikit-image's bit for bit
    (tests/harness/score/test_metrics.py).
    """
    return _ssim_map(truth.mean, truth.mean_sq, truth.variance, truth.image, _planes(test), data_range=data_range,
                     margin=0)


def _ssim_map(ux, ux2, vx, x, y, *, data_range: float, margin: int) -> np.ndarray:
    """The SSIM map from the truth's half (``ux``, ``ux2``, ``vx``: planes of the output's size) and the planes
    ``x`` (truth) and ``y`` (test), which extend ``margin`` pixels beyond the output on every side."""
    c = x.shape[0]
    planes = np.empty((3 * c,) + y.shape[1:])
    planes[:c] = y
    np.multiply(y, y, out=planes[c:2 * c])
    np.multiply(x, y, out=planes[2 * c:])
    f = _gaussian(planes)
    if margin:
        f = f[:, margin:-margin, margin:-margin]
    c1, c2 = (_K1 * data_range) ** 2, (_K2 * data_range) ** 2
    out = np.empty(f.shape[1:])
    _ssim_combine(ux, ux2, vx, f[:c], f[c:2 * c], f[2 * c:], c1, c2, out)
    return out


@jit
def _ssim_combine(ux, ux2, vx, uy, uyy, uxy, c1, c2, out):
    # Per pixel and channel, scikit-image's arithmetic in its order (doubling is exact, so it may move):
    # A1 = 2 ux uy + C1, A2 = 2 vxy + C2, B1 = ux^2 + uy^2 + C1, B2 = vx + vy + C2, S = A1 A2 / (B1 B2);
    # then the channels' mean, as ``mean(axis=-1)`` sums them (left to right) and divides.
    channels, h, w = uy.shape
    for i in range(h):
        for j in range(w):
            total = 0.0
            for k in range(channels):
                a1 = ux[k, i, j] * uy[k, i, j]
                a2 = (uxy[k, i, j] - a1) * 2 + c2
                a1 = a1 * 2 + c1
                uy2 = uy[k, i, j] * uy[k, i, j]
                b1 = ux2[k, i, j] + uy2 + c1
                b2 = vx[k, i, j] + (uyy[k, i, j] - uy2) + c2
                s = a1 * a2 / (b1 * b2)
                total = s if k == 0 else total + s
            out[i, j] = total / channels


def ssim_map(ref: np.ndarray, test: np.ndarray, *, data_range: float) -> tuple[Value, np.ndarray | None]:
    """Whole-image mean SSIM (`ssim`) and the SSIM map averaged over channels, (H, W) float64.

    The map is None (and the mean None with the reason) for images smaller than the window.
    """
    if min(ref.shape[:2]) < SSIM_WIN:
        return Value(None, f"image smaller than the {SSIM_WIN}-pixel SSIM window"), None
    smap = ssim_full_map(ssim_truth(ref), test, data_range=data_range)
    return _ssim_mean(smap), smap


def _ssim_mean(smap: np.ndarray) -> Value:
    """The whole image's SSIM: the map's mean away from the window-radius border (scikit-image's crop)."""
    r = SSIM_RADIUS
    return Value(float(np.mean(smap[r:-r, r:-r], dtype=np.float64)))


def ssim_interior(mask) -> np.ndarray:
    """The pixels of ``mask`` whose whole SSIM window lies in it (the mask eroded by the window, outside the
    image counting as outside the mask), bool (H, W)."""
    inner = np.asarray(mask, bool).view(np.uint8)
    for axis in (0, 1):  # a square's erosion, one side at a time
        inner = ndimage.minimum_filter1d(inner, SSIM_WIN, axis=axis, mode="constant", cval=0)
    return inner > 0


def ssim_over(mean: Value, smap: np.ndarray | None, interior: np.ndarray | None) -> Value:
    """`ssim_masked` with the mask's `ssim_interior` already computed (None: the whole image's ``mean``)."""
    if interior is None or smap is None:
        return mean
    return Value(float(np.mean(smap[interior], dtype=np.float64))) if interior.any() \
        else Value(None, "mask too thin for the SSIM window")


def ssim_masked(mean: Value, smap: np.ndarray | None, mask) -> Value:
    """`ssim` over ``mask`` (None: the whole image) from `ssim_map`'s results: the map's mean over the
    mask eroded by the window."""
    return ssim_over(mean, smap, None if mask is None or smap is None else ssim_interior(mask))


def ssim_means(ref: np.ndarray, test: np.ndarray, *, data_range: float, masks) -> list[Value]:
    """`ssim` for several masks (None: the whole image) from one SSIM map."""
    for m in masks:
        _check_pair(ref, test, m)
    mean, smap = ssim_map(ref, test, data_range=data_range)
    return [ssim_masked(mean, smap, m) for m in masks]


def _flip_image(a: np.ndarray) -> np.ndarray:
    """A display image as FLIP takes it: float32 (H, W, 3), clipped to [0, 1]."""
    a = np.asarray(a)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"FLIP needs HxWx3 images, got {a.shape}")
    return np.clip(a.astype(np.float32), 0, 1)  # the same values as clipping first: 0 and 1 are exact in both


def flip(ref: np.ndarray, test: np.ndarray, *, mask=None) -> tuple[Value, np.ndarray]:
    """Mean LDR-FLIP (`harness.score.flip`: NVIDIA's algorithm) of sRGB display images in [0, 1], and its error
    map, float64 (H, W) of float32 values."""
    m = _check_pair(ref, test, mask)
    r, t = (ldr_flip.prepare(_flip_image(a)) for a in (ref, test))
    fmap = ldr_flip.flip_map(r, t).astype(np.float64)
    if m is None:
        return Value(float(np.mean(fmap))), fmap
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


FLIP_RADIUS = 10
"""A pixel's LDR-FLIP (67 pixels per degree) depends on the pixels within this Chebyshev distance: the CSF
filters' radius is ceil(3 * sqrt(0.04 / (2 pi^2)) * 67) = 10 and the feature filters' ceil(3 * 0.5 * 0.082 * 67)
= 9, each applied once to the inputs, followed by per-pixel operations only (measured with flip-evaluator: flipping
one pixel changes the map in exactly the 21x21 square around it; clamp-to-edge at the image border)."""
REUSE_TILE = 16
"""Side of the tiles `score_maps_reusing` recomputes."""
_PAD_MODE = {"ssim": "symmetric", "flip": "edge"}
"""numpy padding that reproduces each filter's border: scipy.ndimage's 'reflect' (scikit-image's SSIM) is
numpy's 'symmetric'; FLIP clamps to the edge."""


@dataclass(frozen=True, eq=False)
class Maps:
    """One display image's SSIM and FLIP maps against the truth, and their whole-frame means."""

    ssim: np.ndarray | None
    """SSIM averaged over channels, (H, W) float64; None for images smaller than the SSIM window."""
    flip: np.ndarray
    """LDR-FLIP error, (H, W) float64 (`harness.score.flip`'s float32 values)."""
    ssim_mean: Value
    """`ssim` of the whole image: the map's mean away from the window-radius border (scikit-image's crop)."""
    flip_mean: Value
    """The FLIP map's mean."""


@dataclass(frozen=True, eq=False)
class _Metric:
    """What `score_maps_reusing` needs of SSIM or FLIP for one frame: its reach, and the maps of a whole image
    and of a box of one, both against the truth's half computed once."""

    radius: int
    """Reach of the filters (`SSIM_RADIUS`, `FLIP_RADIUS`)."""
    images: list
    """Each image in the metric's input form (float64 for SSIM, float32 for FLIP)."""
    whole: Callable[[np.ndarray], np.ndarray]
    """``whole(image)``: the image's map."""
    box: Callable[[np.ndarray, tuple], np.ndarray]
    """``box(padded, (y0, y1, x0, x1))``: the map over the box, from the image padded by ``radius`` with the
    filter's own border rule (`_PAD_MODE`): the box's pixels see exactly the support they have in the whole image."""


def _flip_metric(t32: np.ndarray, images: list[np.ndarray]) -> _Metric:
    """FLIP's `_Metric` against the truth ``t32`` (float32), its half prepared once."""
    truth, r = ldr_flip.prepare(t32), FLIP_RADIUS

    def box(padded, b):
        y0, y1, x0, x1 = b
        test = ldr_flip.prepare(padded[y0:y1 + 2 * r, x0:x1 + 2 * r]).window(slice(r, -r), slice(r, -r))
        return ldr_flip.flip_map(truth.window(slice(y0, y1), slice(x0, x1)), test).astype(np.float64)

    return _Metric(r, images, lambda im: ldr_flip.flip_map(truth, ldr_flip.prepare(im)).astype(np.float64), box)


def _ssim_metric(t64: np.ndarray, images: list[np.ndarray], *, data_range: float) -> _Metric:
    """SSIM's `_Metric` against the truth ``t64``, its half (`ssim_truth`) computed once."""
    truth, r = ssim_truth(t64), SSIM_RADIUS
    tp = np.pad(truth.image, ((0, 0), (r, r), (r, r)), mode=_PAD_MODE["ssim"])

    def box(padded, b):
        y0, y1, x0, x1 = b
        inner = (slice(None), slice(y0, y1), slice(x0, x1))
        return _ssim_map(truth.mean[inner], truth.mean_sq[inner], truth.variance[inner],
                         tp[:, y0:y1 + 2 * r, x0:x1 + 2 * r], _planes(padded[y0:y1 + 2 * r, x0:x1 + 2 * r]),
                         data_range=data_range, margin=r)

    return _Metric(r, images, lambda im: ssim_full_map(truth, im, data_range=data_range), box)


def _boxes(diff: np.ndarray, radius: int, tile: int) -> list[tuple[int, int, int, int]]:
    """Bounding boxes (y0, y1, x0, x1) of the 8-connected groups of ``tile``-sided tiles holding a pixel
    within ``radius`` of a ``diff`` pixel: every pixel whose map value may differ lies in one."""
    h, w = diff.shape
    affected = diff.view(np.uint8)  # the square dilation, separably
    for axis in (0, 1):
        affected = ndimage.maximum_filter1d(affected, 2 * radius + 1, axis=axis, mode="constant")
    ty, tx = -(-h // tile), -(-w // tile)
    padded = np.zeros((ty * tile, tx * tile), dtype=bool)
    padded[:h, :w] = affected > 0
    tiles = padded.reshape(ty, tile, tx, tile).any(axis=(1, 3))
    groups, _ = ndimage.label(tiles, structure=np.ones((3, 3)))
    return [(s[0].start * tile, min(s[0].stop * tile, h), s[1].start * tile, min(s[1].stop * tile, w))
            for s in ndimage.find_objects(groups)]


def _worth(boxes, h: int, w: int, radius: int) -> list[tuple[int, int, int, int]]:
    """``boxes``, or the whole image where their crops (grown by ``radius``) hold more pixels than it: it is
    then scored directly, unpadded."""
    area = sum((y1 - y0 + 2 * radius) * (x1 - x0 + 2 * radius) for y0, y1, x0, x1 in boxes)
    return boxes if area < h * w else [(0, h, 0, w)]


def _maps(smap: np.ndarray | None, fmap: np.ndarray) -> Maps:
    ssim_mean = Value(None, f"image smaller than the {SSIM_WIN}-pixel SSIM window") if smap is None \
        else _ssim_mean(smap)
    return Maps(ssim=smap, flip=fmap, ssim_mean=ssim_mean, flip_mean=Value(float(np.mean(fmap, dtype=np.float64))))


def score_maps_reusing(truth: np.ndarray, images, *, data_range: float, reuse: bool = True,
                       tile: int = REUSE_TILE, diffs: PairDiffs | None = None) -> list[Maps]:
    """SSIM (`ssim_map`'s) and FLIP (`flip`'s) maps of each display image against ``truth``, with their means.

    The truth's half of each metric (`ssim_truth`, `harness.score.flip.prepare`) is computed once for all images.
    With ``reuse``, the first image is scored in full; each other image starts from the maps of the earlier
    image it differs from in the fewest pixels (an identical one shares its maps outright) and recomputes only
    the boxes of tiles within each filter's support (`SSIM_RADIUS`, `FLIP_RADIUS`) of a differing pixel, its own
    half on the box grown by that support (the image padded with the filter's border rule) and the truth's cut
    from the whole; an image whose grown boxes would hold more pixels than it is scored in full. SSIM and FLIP
    are local filters followed by per-pixel arithmetic, so the maps equal full scoring to rounding (float64
    SSIM, float32 FLIP; in practice bit for bit). Without ``reuse`` every image is scored in full. ``diffs``:
    the `PairDiffs` of these same ``images``, when the caller compares their pairs too (made here otherwise).
    """
    t64 = np.asarray(truth, dtype=np.float64)
    if t64.ndim != 3 or t64.shape[2] != 3:
        raise ValueError(f"FLIP needs HxWx3 images, got {t64.shape}")
    ims = [np.asarray(im, dtype=np.float64) for im in images]
    for im in ims:
        _check_pair(t64, im, None)
    h, w = t64.shape[:2]
    small = min(h, w) < SSIM_WIN
    metrics = {"flip": _flip_metric(_flip_image(t64), [_flip_image(im) for im in ims])}
    if not small:
        metrics["ssim"] = _ssim_metric(t64, ims, data_range=data_range)
    if not reuse:
        return [_maps(None if small else metrics["ssim"].whole(im), metrics["flip"].whole(f))
                for im, f in zip(ims, metrics["flip"].images)]
    plan = _reuse_plan(ims, small=small, tile=tile, diffs=PairDiffs(ims) if diffs is None else diffs)
    crops = {name: _recompute(plan, name, m, (h, w)) for name, m in metrics.items()}
    return _assemble(plan, crops, shape=(h, w))


def _reuse_plan(ims: list[np.ndarray], *, small: bool, tile: int,
                diffs: PairDiffs) -> list[tuple[int | None, dict[str, list]]]:
    """Per image, the earlier image its maps start from (None: scored in full) and, per map, the boxes
    to recompute (none at all: it shares the earlier image's maps)."""
    h, w = ims[0].shape[:2]
    whole = [(0, h, 0, w)]
    plan: list[tuple[int | None, dict[str, list]]] = []
    distinct: list[int] = []
    for j, im in enumerate(ims):
        if not distinct:
            plan.append((None, {"ssim": [] if small else whole, "flip": whole}))
            distinct.append(j)
            continue
        shared = next((k for k in distinct if ims[k] is im), None)
        if shared is not None:  # the very same array (the caller's views of identical colour)
            plan.append((shared, {}))
            continue
        masks = [diffs(j, k) for k in distinct]
        n = [int(np.count_nonzero(d)) for d in masks]
        b = int(np.argmin(n))
        if n[b] == 0:
            plan.append((distinct[b], {}))
            continue
        plan.append((distinct[b], {
            "ssim": [] if small else _worth(_boxes(masks[b], SSIM_RADIUS, tile), h, w, SSIM_RADIUS),
            "flip": _worth(_boxes(masks[b], FLIP_RADIUS, tile), h, w, FLIP_RADIUS)}))
        distinct.append(j)
    return plan


def _recompute(plan, name: str, metric: _Metric, shape: tuple[int, int]) -> tuple[dict, dict]:
    """Map ``name``'s recomputed boxes and its full maps, each by image."""
    r, (h, w) = metric.radius, shape
    partial, full = {}, {}
    for j, ((_, boxes), im) in enumerate(zip(plan, metric.images)):
        if boxes.get(name) == [(0, h, 0, w)]:
            full[j] = metric.whole(im)
        elif boxes.get(name):
            padded = np.pad(im, ((r, r), (r, r), (0, 0)), mode=_PAD_MODE[name])
            partial[j] = [metric.box(padded, b) for b in boxes[name]]
    return partial, full


def _assemble(plan, crops: dict, *, shape: tuple[int, int]) -> list[Maps]:
    """Each image's `Maps`: shared, scored in full, or its base image's maps with the recomputed boxes pasted in."""
    whole = [(0, shape[0], 0, shape[1])]
    out: list[Maps] = []
    for j, (base, boxes) in enumerate(plan):
        if base is not None and not boxes:
            out.append(out[base])
            continue
        maps = {}
        for name in ("ssim", "flip"):
            if name not in crops:  # SSIM of an image smaller than its window
                maps[name] = None
                continue
            partial, full = crops[name]
            if boxes[name] == whole:
                maps[name] = full[j]
            else:
                m = getattr(out[base], name).copy()
                for (y0, y1, x0, x1), values in zip(boxes[name], partial[j]):
                    m[y0:y1, x0:x1] = values
                maps[name] = m
        out.append(_maps(maps["ssim"], maps["flip"]))
    return out
