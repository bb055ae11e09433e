"""An analytic room with an open ceiling (the sky) and a floating box: exact ray casts for the
visibility and region tests."""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from ibr.camera import Camera
from ibr.cubemap import face_directions
from ibr.node import Node

ROOM = (np.array([-3.0, -2.0, -4.0]), np.array([3.0, 2.0, 4.0]))
"""The room's corners; its +Y wall (the ceiling) is open: rays leaving through it see the sky."""
BOX = (np.array([-0.5, -1.2, -0.6]), np.array([0.5, 0.2, 0.4]))
"""A floating box occluder (no contact with the floor)."""
NODE = (0.1, -0.4, 2.6)
"""A node in front of the box."""


def _slabs(origin, dirs, lo, hi):
    """Entry and exit ray parameters of the box [lo, hi], and the entry axis."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - origin) / dirs, (hi - origin) / dirs
    near, far = np.minimum(t1, t2), np.maximum(t1, t2)
    return near.max(axis=-1), far.min(axis=-1), near.argmax(axis=-1)


def cast(origin, dirs, *, box=True) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact ray parameter (inf for sky), hit, normal and surface id (walls 0..5 in cube-face order,
    box faces 6 + 2 * axis + side) of rays from ``origin`` along ``dirs`` (..., 3)."""
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_wall = np.where(d > 0, (ROOM[1] - o) / d, np.where(d < 0, (ROOM[0] - o) / d, np.inf))
    axis = t_wall.argmin(axis=-1)
    t = t_wall.min(axis=-1)
    comp = np.take_along_axis(d, axis[..., None], -1)[..., 0]
    surface = 2 * axis + (comp < 0)
    normal = -np.sign(comp)[..., None] * np.eye(3)[axis]
    if box:
        t_in, t_out, b_axis = _slabs(o, d, *BOX)
        on = (t_in > 0) & (t_in <= t_out) & (t_in < t)
        b_comp = np.take_along_axis(d, b_axis[..., None], -1)[..., 0]
        t = np.where(on, t_in, t)
        surface = np.where(on, 6 + 2 * b_axis + (b_comp > 0), surface)
        normal = np.where(on[..., None], -np.sign(b_comp)[..., None] * np.eye(3)[b_axis], normal)
    hit = surface != 2  # through the open ceiling: the sky
    return np.where(hit, t, np.inf), hit, np.where(hit[..., None], normal, 0.0), np.where(hit, surface, -1)


def box_node(size: int, center=NODE, *, faces=(True,) * 6) -> Node:
    """The analytic node at ``center``: exact planar depth, hits and normals."""
    t, hit, normal, _ = cast(center, face_directions(size))
    return Node(np.asarray(center, dtype=np.float64), np.zeros(t.shape + (3,), np.float32), t.astype(np.float32),
                hit, normal.astype(np.float32), faces)


def truth_points(camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Planar depth, hit, normal and surface id of the frame of ``camera``, and its hit points (H, W, 3)."""
    t, hit, normal, surface = cast(camera.eye, camera.pixel_directions())
    points = np.asarray(camera.eye) + np.where(hit, t, 0.0)[..., None] * camera.pixel_directions()
    return t, hit, normal, surface, points


def exactly_visible(center, points) -> np.ndarray:
    """Whether the segment from ``center`` to each point misses the box's interior (exact visibility)."""
    c = np.asarray(center, dtype=np.float64)
    t_in, t_out, _ = _slabs(c, points - c, *BOX)
    # A point on the box's near side meets it at t_in = 1; one behind it or on its far side, earlier.
    return ~((t_in < 1.0 - 1e-9) & (t_out > 1e-9) & (t_in <= t_out))


def band(changes: np.ndarray, width: int) -> np.ndarray:
    """Pixels within ``width`` px of a pixel where ``changes`` differs from a 4-neighbour."""
    edge = np.zeros(changes.shape, bool)
    edge[:, 1:] |= changes[:, 1:] != changes[:, :-1]
    edge[:, :-1] |= changes[:, 1:] != changes[:, :-1]
    edge[1:] |= changes[1:] != changes[:-1]
    edge[:-1] |= changes[1:] != changes[:-1]
    return ndimage.binary_dilation(edge, structure=np.ones((3, 3), bool), iterations=width) if width else edge
