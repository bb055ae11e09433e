"""OpenEXR's cube-map layout: face order, orientation and edge-to-edge sampling; the unfolded cross.

Faces are stacked +X, -X, +Y, -Y, +Z, -Z. In a face of size s, column c and row r (row 0 at
the top) look along the direction below, with u = 2c/(s-1) - 1 and v = 2r/(s-1) - 1:
+X (1, -v, u), -X (-1, -v, -u), +Y (u, 1, -v), -Y (u, -1, v), +Z (-u, -v, 1), -Z (u, -v, -1).
The first and last samples lie on the cube's edges, so neighbouring faces share border samples.
Depth ``Z`` is planar: the hit point is ``centre + Z * direction`` with the direction's
major-axis component equal to +-1, i.e. Z is the distance along the face's axis.
"""
from __future__ import annotations

import math

import numpy as np

from ibr.camera import Camera

FACE_NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
AXIS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)
"""Each face's viewing axis (the direction of its centre pixel)."""
UP = np.array([[0, 1, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1], [0, 1, 0], [0, 1, 0]], dtype=np.float64)
"""Each face's image-up vector (row 0 is on this side)."""
RIGHT = np.cross(AXIS, UP)
"""Each face's image-right vector (columns increase along it): axis x up."""


def face_fov(size: int) -> float:
    """Horizontal fov (degrees) of a perspective camera whose pixel centres span the face edge to edge."""
    if size < 2:
        # A 1-pixel face has its single sample at the centre; any fov samples the same ray.
        return 90.0
    return math.degrees(2.0 * math.atan(size / (size - 1.0)))


def face_uv(size: int) -> np.ndarray:
    """Sample coordinates u (== v) of a face: 2c/(s-1) - 1, in [-1, 1]."""
    if size < 2:
        return np.zeros(1)
    return 2.0 * np.arange(size) / (size - 1.0) - 1.0


def face_directions(size: int) -> np.ndarray:
    """Directions of every sample, shape (6, s, s, 3), float64, major-axis component +-1."""
    u = face_uv(size)
    uu, vv = np.meshgrid(u, u)  # uu varies along columns, vv along rows
    d = AXIS[:, None, None, :] + uu[None, :, :, None] * RIGHT[:, None, None, :] \
        - vv[None, :, :, None] * UP[:, None, None, :]
    return d


def direction_to_face(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Face index and (row, col) for each direction (..., 3), as fractions in [0, 1] of the way
    from the first to the last sample: multiply by (s - 1) for sample indices."""
    d = np.asarray(directions, dtype=np.float64)
    a = np.argmax(np.abs(d), axis=-1)
    comp = np.take_along_axis(d, a[..., None], axis=-1)[..., 0]
    face = 2 * a + (comp < 0)
    m = np.abs(comp)
    u = np.einsum("...i,...i->...", d, RIGHT[face]) / m
    v = -np.einsum("...i,...i->...", d, UP[face]) / m
    return face, (v + 1.0) / 2.0, (u + 1.0) / 2.0


def face_camera(center, face: int, size: int) -> Camera:
    """The perspective camera that renders face ``face`` of a cube map of ``size`` at ``center``."""
    c = np.asarray(center, dtype=np.float64)
    return Camera(tuple(c), tuple(AXIS[face]), tuple(UP[face]), face_fov(size), size, size)


# The unfolded cube (paper Fig. 6): +Y above -Z, then +X +Z -X -Z, then -Y below -Z; every face
# keeps its own orientation, so neighbouring tiles meet along the cube edge they share.
_CROSS = {2: (0, 3), 0: (1, 0), 4: (1, 1), 1: (1, 2), 5: (1, 3), 3: (2, 3)}


def unfold(faces: np.ndarray) -> np.ndarray:
    """Six face images (6, s, s, ...) laid out as a cross (3s, 4s, ...), NaN outside the faces."""
    s = faces.shape[1]
    out = np.full((3 * s, 4 * s) + faces.shape[3:], np.nan, dtype=np.float64)
    for k, (r, c) in _CROSS.items():
        out[r * s:(r + 1) * s, c * s:(c + 1) * s] = faces[k]
    return out
