"""An analytic room with an open ceiling (the sky) and a floating box (`ibr.analytic`): exact ray casts
for the visibility and region tests."""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from ibr.analytic import Box, cast_node, ray_cast
from ibr.camera import Camera
from ibr.node import Node

ROOM = (np.array([-3.0, -2.0, -4.0]), np.array([3.0, 2.0, 4.0]))
"""The room's corners; its +Y wall (the ceiling) is open: rays leaving through it see the sky."""
BOX = (np.array([-0.5, -1.2, -0.6]), np.array([0.5, 0.2, 0.4]))
"""A floating box occluder (no contact with the floor)."""
NODE = (0.1, -0.4, 2.6)
"""A node in front of the box."""
SCENE = (Box(*ROOM, open_sides=(2,)), Box(*BOX))
"""The room, then the box: surfaces 0..5 are the walls and 6..11 the box's sides, each in cube-face order."""


def box_node(size: int, center=NODE, *, faces=(True,) * 6) -> Node:
    """The analytic node at ``center``: exact planar depth, hits and normals."""
    return cast_node(SCENE, center, size, faces=faces)


def truth_points(camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Planar depth, hit, normal and surface id of the frame of ``camera``, and its hit points (H, W, 3)."""
    h = ray_cast(SCENE, camera.eye, camera.pixel_directions())
    return h.t, h.hit, h.normal, h.surface, h.point


def exactly_visible(center, points) -> np.ndarray:
    """Whether the segment from ``center`` to each point misses the box's interior (exact visibility)."""
    c = np.asarray(center, dtype=np.float64)
    h = ray_cast(SCENE[1:], c, points - c)
    # A point on the box's near side meets it at t = 1; one behind it or on its far side, earlier.
    return ~(h.hit & (h.t < 1.0 - 1e-9))


def band(changes: np.ndarray, width: int) -> np.ndarray:
    """Pixels within ``width`` px of a pixel where ``changes`` differs from a 4-neighbour."""
    edge = np.zeros(changes.shape, bool)
    edge[:, 1:] |= changes[:, 1:] != changes[:, :-1]
    edge[:, :-1] |= changes[:, 1:] != changes[:, :-1]
    edge[1:] |= changes[1:] != changes[:-1]
    edge[:-1] |= changes[1:] != changes[:-1]
    return ndimage.binary_dilation(edge, structure=np.ones((3, 3), bool), iterations=width) if width else edge
