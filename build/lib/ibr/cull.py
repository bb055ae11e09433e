"""The paper's pyramid test (section 5): which cube faces of a node can appear in a view.

A cube splits space into six pyramids joined at the node centre. Every triangle of face k lies in
pyramid k, truncated at the face's largest planar depth, so a face whose truncated pyramid does not
meet the camera's view frustum cannot put a single pixel in the view. The test is a separating-plane
test with the planes of both solids: it may keep a face that is not seen, never the reverse (a
contact of zero area, such as the shared apex when the eye is at the centre, is not a meeting).
"""
from __future__ import annotations

import math

import numpy as np

from ibr.camera import Camera
from ibr.cubemap import AXIS, RIGHT, UP
from ibr.tolerances import tol

_SIGNS = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)


def _pyramids() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit-depth corners (6, 4, 3), inward unit side normals (6, 4, 3) and cap normals (6, 3) of the
    six pyramids; the pyramid of depth d is the centre (apex) and d times these corners."""
    corners = AXIS[:, None] + _SIGNS[None, :, :1] * RIGHT[:, None] + _SIGNS[None, :, 1:] * UP[:, None]
    normals = np.cross(corners, np.roll(corners, -1, axis=1))
    normals *= np.sign(np.einsum("kji,ki->kj", normals, AXIS))[..., None]
    return corners, normals / np.linalg.norm(normals, axis=-1, keepdims=True), -AXIS.astype(np.float64)


_CORNERS, _SIDE_N, _CAP_N = _pyramids()
_SIDE_N_T = np.ascontiguousarray(_SIDE_N.transpose(0, 2, 1))


def _frustum(camera: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inward unit normals of the frustum's eye plane and side planes (5, 3), its corner rays (4, 3)
    and its forward axis (3,)."""
    r, u, f = camera.basis()
    tx, ty = camera.tan_half
    rays = f + (_SIGNS[:, :1] * tx) * r + (_SIGNS[:, 1:] * ty) * u  # counter-clockwise corners
    # The left side plane holds the rays f - tx r + s u, so r + tx f is its inward normal; and so on.
    planes = np.array([f, r + tx * f, u + ty * f, tx * f - r, ty * f - u])
    return planes / np.linalg.norm(planes, axis=1, keepdims=True), rays, f


def visible_faces(center, face_depth_max, camera: Camera) -> np.ndarray:
    """Faces of the node at ``center`` that can contribute pixels to ``camera``'s image.

    Parameters
    ----------
    center : array_like, shape (3,)
        Node centre in world units.
    face_depth_max : array_like, shape (6,)
        Largest planar depth of each face's geometry; 0 (or less) for a face with none.
    camera : Camera
        The view.

    Returns
    -------
    numpy.ndarray of bool, shape (6,)
        False only for faces that certainly cannot be seen.
    """
    depth_max = np.asarray(face_depth_max, dtype=np.float64)
    if depth_max.shape != (6,) or np.isnan(depth_max).any():
        raise ValueError(f"face_depth_max must be 6 numbers (0 for empty faces), got {face_depth_max!r}")
    eye = np.asarray(camera.eye, dtype=np.float64) - np.asarray(center, dtype=np.float64)  # centre-relative
    planes, rays, forward = _frustum(camera)
    present = depth_max > 0
    infinite = np.isinf(depth_max)
    d = np.where(present & ~infinite, depth_max, 1.0)  # stand-ins: those faces are decided at the end
    # Weak separation (touching allowed): when the eye sits at the centre the two solids share
    # the apex, a contact of zero area that no triangle can rasterize into.
    margin = (tol.cull_margin_rel * (math.sqrt(eye @ eye) + d))[:, None]          # (6, 1)
    corners = d[:, None, None] * _CORNERS - eye                                  # (6, 4, 3), eye-relative
    # A frustum plane with the whole pyramid (apex and corners) on its outer side separates them.
    sep = np.any((planes @ -eye <= margin) & np.all(corners @ planes.T <= margin[:, :, None], axis=1), axis=1)
    # The pyramid ends at this view depth, so the frustum can be truncated there.
    far = np.maximum(np.maximum((corners @ forward).max(axis=1), -eye @ forward), 0.0)  # (6,)
    fpts = np.concatenate([np.broadcast_to(eye, (6, 1, 3)), eye + far[:, None, None] * rays], axis=1)
    side_out = np.any(np.all(fpts @ _SIDE_N_T <= margin[:, :, None], axis=1), axis=1)
    cap_out = np.all((fpts @ _CAP_N[:, :, None])[..., 0] + d[:, None] <= margin, axis=1)
    return present & (infinite | ~(sep | side_out | cap_out))
