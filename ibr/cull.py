"""The paper's pyramid test (section 5): which cube faces of a node can appear in a view.

A cube splits space into six pyramids joined at the node centre. Every triangle of face k lies in
pyramid k, truncated at the face's largest planar depth, so a face whose truncated pyramid does not
meet the camera's view frustum cannot put a single pixel in the view. The test is a separating-plane
test with the planes of both solids: it may keep a face that is not seen, never the reverse (a
contact of zero area, such as the shared apex when the eye is at the centre, is not a meeting).
"""
from __future__ import annotations

import numpy as np

from ibr.camera import Camera
from ibr.cubemap import AXIS, RIGHT, UP

_SIGNS = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)


def _frustum_planes(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Inward unit normals of the frustum's side planes and its eye plane, and its corner rays."""
    r, u, f = camera.basis()
    tx, ty = camera.tan_half
    rays = f + (_SIGNS[:, :1] * tx) * r + (_SIGNS[:, 1:] * ty) * u  # counter-clockwise corners
    normals = [f]
    for i in range(4):
        n = np.cross(rays[i], rays[(i + 1) % 4])
        normals.append(n if n @ f > 0 else -n)
    normals = np.array(normals)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True), rays


def _pyramid(k: int, depth: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (relative to the centre), inward side normals and the cap normal of pyramid k."""
    corners = AXIS[k] + _SIGNS[:, :1] * RIGHT[k] + _SIGNS[:, 1:] * UP[k]
    points = np.vstack([np.zeros(3), depth * corners])
    normals = []
    for i in range(4):
        n = np.cross(corners[i], corners[(i + 1) % 4])
        normals.append(n if n @ AXIS[k] > 0 else -n)
    normals = np.array(normals)
    return points, normals / np.linalg.norm(normals, axis=1, keepdims=True), -AXIS[k]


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
    eye = np.asarray(camera.eye) - np.asarray(center, dtype=np.float64)  # everything centre-relative
    planes, rays = _frustum_planes(camera)
    forward = camera.basis()[2]
    out = np.zeros(6, dtype=bool)
    for k in range(6):
        d = depth_max[k]
        if not d > 0:
            continue
        if not np.isfinite(d):
            out[k] = True
            continue
        # Weak separation (touching allowed): when the eye sits at the centre the two solids share
        # the apex, a contact of zero area that no triangle can rasterize into.
        margin = 1e-12 * (np.linalg.norm(eye) + d)
        pts, side_n, cap_n = _pyramid(k, d)
        if np.any(np.all((pts - eye) @ planes.T <= margin, axis=0)):
            continue
        # The pyramid ends at this view depth, so the frustum can be truncated there.
        far = max(float(np.max((pts - eye) @ forward)), 0.0)
        fpts = np.vstack([eye, eye + far * rays])
        side_out = np.any(np.all(fpts @ side_n.T <= margin, axis=0))
        cap_out = np.all(fpts @ cap_n + d <= margin)
        out[k] = not (side_out or cap_out)
    return out
