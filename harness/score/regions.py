"""Regions of a ground-truth frame, from geometry alone: what the frame's nodes saw, and where its edges are.

Every pixel of a frame falls in exactly one of four classes (`CLASSES`):

- ``background``: the truth sees no geometry there;
- ``unseen``: geometry that none of the frame's nodes sees (disocclusion);
- ``seen_one``: geometry exactly one of them sees;
- ``seen_many``: geometry two or more of them see.

"Seen" is `ibr.visibility.seen_by` of the truth pixel's hit point (the test and its tolerance are
documented there). The frame's nodes are those its strategies may draw: `harness.evaluate.run` passes
the union of every strategy's `ibr.merge.View.nodes` for the frame, so the classes say what the
strategies had to work with, independent of how they merged it.

Orthogonally, ``edges`` are the pixels within 1 px (8-neighbourhood) of a discontinuity of the truth:
a depth jump (`EDGE_DEPTH_REL`), a crease (`EDGE_NORMAL_DEG`) or a silhouette (hit next to miss);
the rest is ``interior``. Orthogonally again, ``view_dependent`` are the pixels whose first hit has a
glossy or specular BSDF (`harness.render.shading`): shading that moves with the viewer, which no
synthesis from fixed nodes can reproduce. `REGIONS` lists all seven region names in the order reports use.

Regions depend on the frame's geometry and its nodes' alone, so a run keeps them in the render cache
beside the frame (`cache_parts`, `to_channels`, `from_channels`): a warm run classifies nothing.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import ndimage

from ibr.camera import Camera
from ibr.jit import jit
from ibr.node import Node
from ibr.tolerances import tol
from ibr.visibility import seen_by

CLASSES = ("background", "unseen", "seen_one", "seen_many")
"""The four exclusive classes, in the order of their codes in `Regions.label` (0..3)."""
SPLIT = ("edges", "interior")
"""The orthogonal split of the frame."""
VIEW_DEPENDENT = "view_dependent"
"""The region of pixels with view-dependent (glossy or specular) shading."""
REGIONS = CLASSES + SPLIT + (VIEW_DEPENDENT,)
"""Every region name."""
EDGE_DEPTH_REL = 0.01
"""A depth discontinuity: the second difference of inverse depth across a pixel exceeds this fraction of
its inverse depth. Inverse planar depth is affine in image coordinates on a plane, so slanted planes
(a floor towards the horizon) give 0 however fast their depth grows; a sphere 10 radii away at 256 px
gives about 2e-4; a jump of 1% between surfaces is an edge."""
EDGE_NORMAL_DEG = 30.0
"""A crease: neighbouring pixels' normals differ by more than this angle (a sphere sampled at 256 px,
10 radii away, turns by 2 degrees per pixel; the scenes' box edges turn by 90)."""
REGIONS_FORMAT = 2
"""Version of the classification: bump it when `classify` or `ibr.visibility.seen_by` changes its answers,
so cached regions stop matching."""
CACHE_CHANNELS = ("label", "edges")
"""The channels of a cached `Regions`: the class code and the edge flag, as float32."""


@dataclass(frozen=True, eq=False)
class Regions:
    """One frame's regions, from its geometry and its nodes' depth maps."""

    label: np.ndarray
    """Class of each pixel, int8 (H, W): the index into `CLASSES`."""
    edges: np.ndarray
    """Pixels within 1 px of a depth, normal or silhouette discontinuity of the truth, bool (H, W)."""
    view_dependent: np.ndarray | None = None
    """Pixels whose first hit has a glossy or specular BSDF, bool (H, W); None where not known (none counted)."""

    def mask(self, name: str) -> np.ndarray:
        """The bool (H, W) mask of region ``name`` (one of `REGIONS`)."""
        if name in CLASSES:
            return self.label == CLASSES.index(name)
        if name == "edges":
            return self.edges
        if name == "interior":
            return ~self.edges
        if name == VIEW_DEPENDENT:
            return np.zeros_like(self.edges) if self.view_dependent is None else self.view_dependent
        raise ValueError(f"unknown region {name!r}; choose one of {', '.join(REGIONS)}")


def _part(a: np.ndarray, axis: int, start: int, trim: int) -> np.ndarray:
    """``a`` along ``axis`` from ``start``, ``trim`` entries shorter than ``a`` (a view)."""
    index = [slice(None)] * a.ndim
    index[axis] = slice(start, a.shape[axis] - trim + start)
    return a[tuple(index)]


def discontinuities(depth: np.ndarray, hit: np.ndarray, normal: np.ndarray, *,
                    depth_rel: float = EDGE_DEPTH_REL, normal_deg: float = EDGE_NORMAL_DEG) -> np.ndarray:
    """Pixels beside a depth jump, a crease or a silhouette (not dilated), bool (H, W).

    Parameters
    ----------
    depth : ndarray, shape (H, W)
        Planar depth along the camera axis; ignored where ``hit`` is False.
    hit : ndarray of bool, shape (H, W)
        Where the pixel-centre ray hits geometry.
    normal : ndarray, shape (H, W, 3)
        Unit normals at the hits (sign ignored: two-sided surfaces flip them).
    depth_rel, normal_deg : float, keyword-only
        Thresholds (`EDGE_DEPTH_REL`, `EDGE_NORMAL_DEG`).
    """
    hit = np.asarray(hit, dtype=bool)
    inv = np.where(hit, 1.0 / np.where(hit, np.asarray(depth, dtype=np.float64), 1.0), 0.0)
    n = np.asarray(normal, dtype=np.float64)
    cos_max = math.cos(math.radians(normal_deg))
    out = np.zeros(hit.shape, dtype=bool)
    for axis in (0, 1):
        # A jump: the second difference across a pixel whose two neighbours along the axis also hit.
        a, b, c = (_part(inv, axis, k, 2) for k in range(3))
        three = _part(hit, axis, 0, 2) & _part(hit, axis, 1, 2) & _part(hit, axis, 2, 2)
        _part(out, axis, 1, 2)[...] |= three & (np.abs(a - 2.0 * b + c) > depth_rel * b)
        # A silhouette or a crease between two neighbours: both pixels.
        h0, h1 = _part(hit, axis, 0, 1), _part(hit, axis, 1, 1)
        cos = np.abs(np.einsum("...i,...i->...", _part(n, axis, 0, 1), _part(n, axis, 1, 1)))
        pair = (h0 != h1) | (h0 & h1 & (cos < cos_max))
        _part(out, axis, 0, 1)[...] |= pair
        _part(out, axis, 1, 1)[...] |= pair
    return out


def classify(depth: np.ndarray, hit: np.ndarray, normal: np.ndarray, *, camera: Camera,
             nodes: Sequence[Node]) -> Regions:
    """The `Regions` of a ground-truth frame seen by ``camera`` with ``nodes`` (see the module docstring).

    Parameters
    ----------
    depth, hit, normal : ndarray
        The frame's planar depth (H, W) along the camera axis, hit mask (H, W) and normals (H, W, 3)
        (`harness.render.mitsuba.Frame`).
    camera : Camera, keyword-only
        The frame's camera (its pixel directions place each hit point).
    nodes : sequence of Node, keyword-only
        The nodes the frame's strategies may draw.
    """
    hit = np.asarray(hit, dtype=bool)
    if hit.shape != (camera.height, camera.width):
        raise ValueError(f"frame arrays {hit.shape} do not match the camera's {camera.height}x{camera.width}; "
                         "pass the camera that rendered the frame")
    points = np.asarray(camera.eye) + np.asarray(depth, dtype=np.float64)[hit][:, None] * camera.pixel_directions()[hit]
    count = np.zeros(len(points), dtype=np.int64)
    for node in nodes:
        count += seen_by(points, node)
    label = np.zeros(hit.shape, dtype=np.int8)
    label[hit] = np.minimum(count, 2) + 1  # unseen 1, seen_one 2, seen_many 3
    edges = ndimage.binary_dilation(discontinuities(depth, hit, normal), structure=np.ones((3, 3), bool))
    return Regions(label=label, edges=edges)


def cache_parts(truth_key: str, node_digests: Sequence[str]) -> dict:
    """Everything a frame's `Regions` depend on, for `harness.render.cache.cache_key`: the truth frame (its render cache
    key), its nodes' contents (`harness.render.cache.node_digest`, in `classify`'s order), and the classification's version and
    thresholds."""
    return {"kind": "regions", "truth": truth_key, "nodes": tuple(node_digests), "regions_format": REGIONS_FORMAT,
            "edges": (EDGE_DEPTH_REL, EDGE_NORMAL_DEG),
            "seen": (tol.seen_rounding_rel, tol.seen_cell_spacings, tol.normal_min)}


def to_channels(regions: Regions) -> dict:
    """The `CACHE_CHANNELS` of ``regions``, float32 (H, W) each, for a cache entry."""
    return {"label": regions.label.astype(np.float32), "edges": regions.edges.astype(np.float32)}


def channels_defect(ch: dict) -> str | None:
    """What makes cached channels no `Regions` (a phrase), or None: a class code outside `CLASSES`, an edge flag
    neither 0 nor 1."""
    label, edges = ch["label"], ch["edges"]
    if not np.isin(label, np.arange(len(CLASSES))).all():
        return f"label holds values outside 0..{len(CLASSES) - 1}"
    if not np.isin(edges, (0.0, 1.0)).all():
        return "edges holds values other than 0 and 1"
    return None


CODES = 4 * len(CLASSES)
"""Pixel codes: class + ``len(CLASSES)`` * edge + ``2 len(CLASSES)`` * view_dependent; every region of
`REGIONS` is a union of codes (`REGION_OF_CODE`)."""


def _code_region_matrix() -> np.ndarray:
    n = len(CLASSES)
    cls, edge, view = (np.arange(CODES) % n, (np.arange(CODES) // n) % 2 == 1, np.arange(CODES) >= 2 * n)
    rows = [cls == k for k in range(n)] + [edge, ~edge, view]
    return np.array(rows, dtype=np.float64)


REGION_OF_CODE = _code_region_matrix()
"""(len(REGIONS), `CODES`): which codes make up each region, in `REGIONS` order; a region's sums are this
times `code_sums`."""


def code_sums(regions: Regions, maps: Sequence[np.ndarray]) -> np.ndarray:
    """Per pixel code (`CODES`), its pixel count and the sum of each of ``maps`` (H, W) over its pixels, float64
    (`CODES`, 1 + len(maps)): one pass over the frame, each sum in pixel order (bit for bit a weighted
    ``numpy.bincount``)."""
    label, edges = regions.label.ravel(), regions.edges.ravel()
    view = regions.mask(VIEW_DEPENDENT).ravel()
    if any(np.size(m) != label.size for m in maps):
        raise ValueError(f"maps of {[np.shape(m) for m in maps]} against regions of {regions.label.shape}")
    values = np.empty((len(maps), label.size))
    for row, m in zip(values, maps):
        row[:] = np.ravel(m)  # float64, as bincount takes its weights
    out = np.zeros((CODES, 1 + len(maps)))
    _code_sums_kernel(label, edges, view, values, len(CLASSES), out)
    return out


@jit
def _code_sums_kernel(label, edges, view, values, classes, out):
    for i in range(label.size):
        c = label[i] + classes * edges[i] + 2 * classes * view[i]
        out[c, 0] += 1.0
        for j in range(values.shape[0]):
            out[c, 1 + j] += values[j, i]


def from_channels(ch: dict) -> Regions:
    """The `Regions` of channels that passed `channels_defect`."""
    return Regions(label=ch["label"].astype(np.int8), edges=ch["edges"] > 0.5)
