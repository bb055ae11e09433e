"""Analytic cube maps for the ibr tests and benchmarks: box rooms, spheres, a plane under a sky.

Depth, normals and hit masks are exact ray intersections in float64, so ibr is tested against
closed-form truth without any renderer (it consumes maps from any source).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from ibr.cubemap import AXIS, face_directions
from ibr.node import Node


def checker_pattern(p: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Half-unit checks tinted by the surface normal."""
    check = (np.floor(p * 2.0).sum(axis=-1) % 2)[..., None]
    return 0.2 + 0.6 * check * np.array([1.0, 0.8, 0.6]) + 0.1 * np.abs(normal)


def smooth_pattern(p: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """A smooth procedural texture the samples resolve (no edges inside a face)."""
    return 0.5 + 0.4 * np.sin(np.stack([2.1 * p[..., 0] + 1.3 * p[..., 2], 1.7 * p[..., 1] - 0.9 * p[..., 0],
                                        1.1 * p[..., 2] + 1.9 * p[..., 1] + 0.5], -1))


def room_node(size: int, *, lo, hi, center=(0.0, 0.0, 0.0), sphere: tuple | None = None,
              pattern: Callable[[np.ndarray, np.ndarray], np.ndarray] = checker_pattern) -> Node:
    """A node inside the box [lo, hi] (relative to its centre), with an optional sphere (centre, radius)."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    d = face_directions(size)  # major-axis component +-1: the ray parameter is planar depth
    safe = np.where(d == 0, 1.0, d)
    t_wall = np.where(d > 0, hi / safe, np.where(d < 0, lo / safe, np.inf))
    axis = np.argmin(t_wall, axis=-1)
    t = np.take_along_axis(t_wall, axis[..., None], axis=-1)[..., 0]
    normal = -np.sign(np.take_along_axis(d, axis[..., None], -1)) * np.eye(3)[axis]
    if sphere is not None:
        sc, rad = np.asarray(sphere[0], dtype=np.float64), float(sphere[1])
        a = np.einsum("...i,...i", d, d)
        b = np.einsum("...i,i", d, sc)
        disc = b * b - a * (sc @ sc - rad * rad)
        ts = (b - np.sqrt(np.maximum(disc, 0))) / a
        on = (disc > 0) & (ts > 0) & (ts < t)
        t = np.where(on, ts, t)
        normal = np.where(on[..., None], (d * t[..., None] - sc) / rad, normal)
    p = d * t[..., None]
    return Node(np.asarray(center, dtype=np.float64), pattern(p, normal).astype(np.float32), t.astype(np.float32),
                np.ones(t.shape, dtype=bool), normal.astype(np.float32))


# ---- the triangulation tests' scene: an off-centre box room, a sphere, the inside of a sphere ----

OFFCENTRE_LO = np.array([-3.0, -1.5, -4.0])
OFFCENTRE_HI = np.array([5.0, 2.5, 3.0])
"""The box room's corners relative to the node centre (off-centre, so most walls are tilted)."""
OFFCENTRE_SPHERE = ((1.5, 0.3, -1.0), 0.8)
"""A sphere inside the off-centre room (centre offset, radius), seen by the +X and -Z faces."""


def offcentre_room_node(size: int, *, center=(0.0, 0.0, 0.0), sphere: tuple | None = None) -> Node:
    """The off-centre box room, optionally with a sphere (centre offset, radius), checker-textured."""
    return room_node(size, lo=OFFCENTRE_LO, hi=OFFCENTRE_HI, center=center, sphere=sphere)


def inside_sphere_node(size: int, *, offset=(1.0, 0.5, -0.3), radius: float = 4.0) -> Node:
    """A node inside a sphere, off its centre: a smooth curved surface everywhere, no creases."""
    d = face_directions(size)
    c = np.asarray(offset, dtype=np.float64)
    a = np.einsum("...i,...i", d, d)
    b = -2.0 * (d @ c)
    t = (-b + np.sqrt(b * b - 4 * a * (c @ c - radius * radius))) / (2 * a)
    normal = (d * t[..., None] - c) / radius
    color = 0.5 + 0.4 * np.sin(3.0 * d * t[..., None])
    return Node(np.zeros(3), color, t, np.ones(t.shape, dtype=bool), normal)


def centred_cube_node(size: int) -> Node:
    """A node at the centre of a cube room: every face sees one wall straight on."""
    d = face_directions(size)
    t = np.full(d.shape[:3], 2.0)  # planar depth to each wall is the half-size
    normal = -np.broadcast_to(AXIS[:, None, None, :], d.shape)
    return Node(np.zeros(3), np.full(d.shape, 0.5), t, np.ones(t.shape, dtype=bool), normal)


# ---- the reprojection tests' scene: a near-cubic room with a sphere, smoothly textured ----------

# The centre is off the room's middle on purpose. A near-cube keeps walls from being seen at
# grazing angles, where neighbouring samples jump in depth enough for the triangulator to call
# them tears (s = 32: ~6% per step at a box edge).
CUBIC_LO, CUBIC_HI = np.array([-2.2, -2.3, -2.6]), np.array([2.8, 2.7, 2.4])
"""The near-cubic room's corners relative to the node centre."""
CUBIC_SPHERE_C, CUBIC_SPHERE_R = np.array([0.9, -0.3, 1.0]), 0.45
"""The sphere in the near-cubic room: centre (relative to the node centre) and radius."""


def cubic_room_node(s: int, center=(0.0, 0.0, 0.0), *, sphere: bool = True) -> Node:
    """The near-cubic room with (by default) its sphere, smoothly textured."""
    return room_node(s, lo=CUBIC_LO, hi=CUBIC_HI, center=center,
                     sphere=(CUBIC_SPHERE_C, CUBIC_SPHERE_R) if sphere else None, pattern=smooth_pattern)


# ---- the merge and navigation tests' scene: the plane z = 0 under an empty sky -------------------

PLANE_FACE = 32
"""Face size of the plane nodes."""
RED, GREEN = np.array([0.8, 0.1, 0.1], np.float32), np.array([0.1, 0.7, 0.2], np.float32)
"""Flat colours that tell two plane nodes apart."""


def plane_node(center, rgb) -> Node:
    """A node of the plane z = 0 (normal +z) in one flat colour, ray-cast exactly; sky elsewhere."""
    c = np.asarray(center, dtype=np.float64)
    d = face_directions(PLANE_FACE)  # major component +-1, so the ray parameter is the planar depth
    with np.errstate(divide="ignore"):
        t = np.where(d[..., 2] < 0, -c[2] / d[..., 2], np.inf)
    hit = np.isfinite(t)
    normal = np.where(hit[..., None], np.array([0.0, 0.0, 1.0], np.float32), 0.0)
    color = np.broadcast_to(rgb, (6, PLANE_FACE, PLANE_FACE, 3)).copy()
    return Node(c, color, t.astype(np.float32), hit, normal.astype(np.float32))
