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


SSIM_RADIUS = SSIM_WIN // 2
"""A pixel's SSIM depends on the truth and test pixels within this Chebyshev distance (the 11x11 window)."""
FLIP_RADIUS = 10
"""A pixel's LDR-FLIP (67 pixels per degree) depends on the pixels within this Chebyshev distance: the CSF
filters' radius is ceil(3 * sqrt(0.04 / (2 pi^2)) * 67) = 10 and the feature filters' ceil(3 * 0.5 * 0.082 * 67)
= 9, each applied once to the inputs, followed by per-pixel operations only (measured: flipping one pixel changes
the map in exactly the 21x21 square around it; clamp-to-edge at the image border)."""
REUSE_TILE = 16
"""Side of the tiles `score_maps_reusing` recomputes."""
_PAD_MODE = {"ssim": "symmetric", "flip": "edge"}
"""numpy padding that reproduces each filter's border: scipy.ndimage's 'reflect' (scikit-image's SSIM) is
numpy's 'symmetric'; flip-evaluator clamps to the edge."""


@dataclass(frozen=True, eq=False)
class Maps:
    """One display image's SSIM and FLIP maps against the truth, and their whole-frame means."""

    ssim: np.ndarray | None
    """SSIM averaged over channels, (H, W) float64; None for images smaller than the SSIM window."""
    flip: np.ndarray
    """LDR-FLIP error, (H, W) float64 (flip-evaluator's float32 values)."""
    ssim_mean: Value
    """`ssim` of the whole image: the map's mean away from the window-radius border (scikit-image's crop)."""
    flip_mean: Value
    """The FLIP map's mean."""


def _ssim_full_map(truth: np.ndarray, image: np.ndarray, *, data_range: float) -> np.ndarray:
    kw = dict(data_range=data_range, gaussian_weights=True, sigma=SSIM_SIGMA, use_sample_covariance=False,
              channel_axis=-1, full=True)
    return structural_similarity(truth, image, **kw)[1].mean(axis=-1)


def _flip_full_map(truth32: np.ndarray, image32: np.ndarray) -> np.ndarray:
    import flip_evaluator

    fmap, _, _ = flip_evaluator.evaluate(np.ascontiguousarray(truth32), np.ascontiguousarray(image32), "LDR",
                                         inputsRGB=True, applyMagma=False)
    return np.asarray(fmap, dtype=np.float64).reshape(truth32.shape[:2])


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


def _mosaic_maps(pairs, radius: int, compute) -> list[np.ndarray]:
    """``compute(truth, image)``'s map of each (padded truth, padded image, box) in ``pairs``, in one call.

    Each pair's images are padded by ``radius`` with the filter's own border rule, so a box's pixels see exactly
    the support they have in the whole image; the crops (box grown by ``radius``) are packed in shelves into one
    mosaic (filler between them lies outside every kept pixel's support) and the boxes cut back out of its map."""
    crops = [(t[y0:y1 + 2 * radius, x0:x1 + 2 * radius], i[y0:y1 + 2 * radius, x0:x1 + 2 * radius])
             for t, i, (y0, y1, x0, x1) in pairs]
    width = max(pairs[0][0].shape[1], max(c[0].shape[1] for c in crops))
    at, x, y, shelf = [None] * len(crops), 0, 0, 0
    for k in sorted(range(len(crops)), key=lambda k: -crops[k][0].shape[0]):
        ch, cw = crops[k][0].shape[:2]
        if x + cw > width:
            x, y, shelf = 0, y + shelf, 0
        at[k], x, shelf = (y, x), x + cw, max(shelf, ch)
    height = y + shelf
    mt, mi = (np.zeros((height, width, 3), dtype=pairs[0][0].dtype) for _ in range(2))
    for (t, i), (cy, cx) in zip(crops, at):
        mt[cy:cy + t.shape[0], cx:cx + t.shape[1]] = t
        mi[cy:cy + t.shape[0], cx:cx + t.shape[1]] = i
    fmap = compute(mt, mi)
    return [fmap[cy + radius:cy + radius + y1 - y0, cx + radius:cx + radius + x1 - x0]
            for (cy, cx), (_, _, (y0, y1, x0, x1)) in zip(at, pairs)]


def _worth(boxes, h: int, w: int, radius: int) -> list[tuple[int, int, int, int]]:
    """``boxes``, or the whole image where their crops (grown by ``radius``) hold more pixels than it: it is
    then scored directly, unpadded."""
    area = sum((y1 - y0 + 2 * radius) * (x1 - x0 + 2 * radius) for y0, y1, x0, x1 in boxes)
    return boxes if area < h * w else [(0, h, 0, w)]


def _maps(smap: np.ndarray | None, fmap: np.ndarray) -> Maps:
    if smap is None:
        ssim_mean = Value(None, f"image smaller than the {SSIM_WIN}-pixel SSIM window")
    else:
        r = SSIM_RADIUS
        ssim_mean = Value(float(np.mean(smap[r:-r, r:-r], dtype=np.float64)))
    return Maps(ssim=smap, flip=fmap, ssim_mean=ssim_mean, flip_mean=Value(float(np.mean(fmap, dtype=np.float64))))


def score_maps_reusing(truth: np.ndarray, images, *, data_range: float, reuse: bool = True,
                       tile: int = REUSE_TILE) -> list[Maps]:
    """SSIM (`ssim_map`'s) and FLIP (`flip`'s) maps of each display image against ``truth``, with their means.

    With ``reuse``, the first image is scored in full; each other image starts from the maps of the earlier
    image it differs from in the fewest pixels (an identical one shares its maps outright) and recomputes only
    the tiles within each filter's support (`SSIM_RADIUS`, `FLIP_RADIUS`) of a differing pixel, on crops padded
    by that support; the crops of the frame go through one SSIM and one FLIP evaluation (a mosaic), and an image
    whose crops would cost more than itself is scored in full, unpadded. SSIM and FLIP are local filters followed by
    per-pixel arithmetic, so the maps equal full scoring to rounding (float64 SSIM, float32 FLIP; in practice
    bit for bit). Without ``reuse`` every image is scored in full, one call each.
    """
    t64 = np.asarray(truth, dtype=np.float64)
    if t64.ndim != 3 or t64.shape[2] != 3:
        raise ValueError(f"FLIP needs HxWx3 images, got {t64.shape}")
    ims = [np.asarray(im, dtype=np.float64) for im in images]
    for im in ims:
        _check_pair(t64, im, None)
    h, w = t64.shape[:2]
    small = min(h, w) < SSIM_WIN
    t32 = np.clip(t64, 0, 1).astype(np.float32)
    i32 = [np.clip(im, 0, 1).astype(np.float32) for im in ims]
    if not reuse:
        return [_maps(None if small else _ssim_full_map(t64, im, data_range=data_range), _flip_full_map(t32, f))
                for im, f in zip(ims, i32)]
    plan = _reuse_plan(ims, small=small, tile=tile)
    inputs = {"ssim": (SSIM_RADIUS, t64, ims, lambda t, i: _ssim_full_map(t, i, data_range=data_range)),
              "flip": (FLIP_RADIUS, t32, i32, _flip_full_map)}
    crops = {name: _recompute(plan, name, *args) for name, args in inputs.items()}
    return _assemble(plan, crops, small=small, shape=(h, w))


def _reuse_plan(ims: list[np.ndarray], *, small: bool, tile: int) -> list[tuple[int | None, dict[str, list]]]:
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
        diffs = [np.any(im != ims[k], axis=-1) for k in distinct]
        n = [int(np.count_nonzero(d)) for d in diffs]
        b = int(np.argmin(n))
        if n[b] == 0:
            plan.append((distinct[b], {}))
            continue
        plan.append((distinct[b], {
            "ssim": [] if small else _worth(_boxes(diffs[b], SSIM_RADIUS, tile), h, w, SSIM_RADIUS),
            "flip": _worth(_boxes(diffs[b], FLIP_RADIUS, tile), h, w, FLIP_RADIUS)}))
        distinct.append(j)
    return plan


def _recompute(plan, name: str, r: int, t: np.ndarray, per_image, compute) -> tuple[list, dict[int, np.ndarray]]:
    """Map ``name``'s recomputed crops (in the order `_assemble` pops them) and its full maps by image."""
    # An image recomputed in full is scored directly (no padding); the partial ones share one mosaic.
    h, w = t.shape[:2]
    pad = ((r, r), (r, r), (0, 0))
    tp = np.pad(t, pad, mode=_PAD_MODE[name])
    pairs, full = [], {}
    for j, ((_, boxes), im) in enumerate(zip(plan, per_image)):
        if boxes.get(name) == [(0, h, 0, w)]:
            full[j] = compute(t, im)
        elif boxes.get(name):
            ip = np.pad(im, pad, mode=_PAD_MODE[name])
            pairs += [(tp, ip, box) for box in boxes[name]]
    return (_mosaic_maps(pairs, r, compute)[::-1] if pairs else []), full


def _assemble(plan, crops: dict, *, small: bool, shape: tuple[int, int]) -> list[Maps]:
    """Each image's `Maps`: shared, scored in full, or its base image's maps with the recomputed boxes pasted in."""
    whole = [(0, shape[0], 0, shape[1])]
    out: list[Maps] = []
    for base, boxes in plan:
        if base is not None and not boxes:
            out.append(out[base])
            continue
        maps = {}
        for name in ("ssim", "flip"):
            partial, full = crops[name]
            if name == "ssim" and small:
                maps[name] = None
            elif boxes[name] == whole:
                maps[name] = full[len(out)]
            else:
                m = getattr(out[base], name).copy()
                for y0, y1, x0, x1 in boxes[name]:
                    m[y0:y1, x0:x1] = partial.pop()
                maps[name] = m
        out.append(_maps(maps["ssim"], maps["flip"]))
    return out
