"""Analytic cube maps for the ibr tests: a box room around the node, optionally with a sphere.

Depth, normals and hit masks are exact ray intersections in float64, so ibr is tested against
closed-form truth without any renderer (it consumes maps from any source).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from ibr.cubemap import face_directions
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
