"""The ibr tests' own analytic nodes (the shared reference scenes are in `ibr.analytic`): a cube room
seen from its centre, and the plane z = 0 under an empty sky."""
from __future__ import annotations

import numpy as np

from ibr.analytic import Plane, cast_node
from ibr.cubemap import AXIS, face_directions
from ibr.node import Node


def centred_cube_node(size: int) -> Node:
    """A node at the centre of a cube room: every face sees one wall straight on."""
    # Built by hand, not cast: on the seams a cast would give the sample the wall of the lower axis,
    # and these tests want each face's samples on that face's own wall.
    d = face_directions(size)
    t = np.full(d.shape[:3], 2.0)  # planar depth to each wall is the half-size
    normal = -np.broadcast_to(AXIS[:, None, None, :], d.shape)
    return Node(np.zeros(3), np.full(d.shape, 0.5), t, np.ones(t.shape, dtype=bool), normal)


# ---- the merge and navigation tests' scene: the plane z = 0 under an empty sky -------------------

PLANE_FACE = 32
"""Face size of the plane nodes."""
RED, GREEN = np.array([0.8, 0.1, 0.1], np.float32), np.array([0.1, 0.7, 0.2], np.float32)
"""Flat colours that tell two plane nodes apart."""


def plane_node(center, rgb) -> Node:
    """A node above the plane z = 0 (normal +z) in one flat colour, ray-cast exactly; sky (of that colour too)
    elsewhere."""
    return cast_node([Plane(2)], center, PLANE_FACE, shade=lambda p, n: rgb, sky=lambda d: rgb)
