"""Whether a node's depth map sees a point: geometry only, from any renderer's cube maps.

The test (`seen_by`). A point P is seen by a node when the node's depth map places a surface at P
in the direction from the node centre c to P. The direction falls in one sample cell of one cube face:
the 2 x 2 samples around it, on the face that `ibr.cubemap.direction_to_face` picks (faces share their
border samples, so the cell never leaves the face). Each of those samples that hit geometry on a
rendered face (``node.faces``) defines the surface's tangent plane at its hit point X_k, with the
node's normal n_k there. The plane meets the ray c -> P at planar depth

    z_k* = z_k (n_k . d_k) / (n_k . d_P),

(d_k, d_P the sample's and P's directions with major component +-1, z_k the sample's planar depth).
P is seen when some corner's depth or its plane's passes through P: ``|z_P - z_k| <= margin * z_P`` or
``|z_P - z_k*| <= margin * z_P`` (the first, cheap, decides most points; the planes are computed only
for the rest).

The tolerance. Extrapolating along the tangent plane is exact for planar surfaces at any slant
(a point between samples on a slanted floor, or beyond the last sample before a silhouette, counts),
so the margin only has to cover what the plane misses: rounding of stored and rendered depth
(`tol.seen_rounding_rel`), and curvature and shading normals across the cell (`tol.seen_cell_spacings`
sample spacings, relative: the node's angular sample spacing is 2 / (s - 1) at a face's centre and less
towards its edges). For s = 256 the margin is 1.1%, for s = 32 9%. Occlusion differs by far more than
that except within one sample cell of a silhouette, where the node's sampling cannot tell either way.
Samples that missed, or lie on faces the node did not render, see nothing.
"""
from __future__ import annotations

import numpy as np

from ibr.cubemap import AXIS, RIGHT, UP, direction_to_face
from ibr.errors import InputError
from ibr.node import Node
from ibr.tol import tol

_CORNERS = np.array([[0, 0], [0, 1], [1, 0], [1, 1]])
"""Row and column offsets of a sample cell's four corners."""


def seen_margin(size: int) -> float:
    """Relative depth margin of `seen_by` for faces of ``size`` samples (see the module docstring)."""
    return tol.seen_rounding_rel + tol.seen_cell_spacings * 2.0 / max(size - 1, 1)


def _cell(node: Node, face: np.ndarray, row: np.ndarray, col: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flat sample indices into (6, s, s) arrays (N, 4), and whether each is usable (a hit on a rendered
    face), of the 2 x 2 samples around fractional positions ``row``, ``col`` of ``face``."""
    s = node.size
    top = np.clip(np.floor(row * (s - 1)).astype(np.intp), 0, max(s - 2, 0))
    left = np.clip(np.floor(col * (s - 1)).astype(np.intp), 0, max(s - 2, 0))
    rows = np.minimum(top[:, None] + _CORNERS[:, 0], s - 1)
    cols = np.minimum(left[:, None] + _CORNERS[:, 1], s - 1)
    index = (face[:, None] * s + rows) * s + cols
    return index, node.hit.ravel()[index] & np.asarray(node.faces)[face][:, None]


def _plane_depth(node: Node, index: np.ndarray, d_point: np.ndarray) -> np.ndarray:
    """Planar depth (N, 4) at which each sample's tangent plane meets the ray along ``d_point`` (N, 3)."""
    s = node.size
    face, rest = np.divmod(index, s * s)
    rows, cols = np.divmod(rest, s)
    z = node.depth.ravel()[index].astype(np.float64)
    n = node.normal.reshape(-1, 3)[index].astype(np.float64)
    u = 2.0 * cols / max(s - 1, 1) - 1.0
    v = 2.0 * rows / max(s - 1, 1) - 1.0
    d_k = AXIS[face] + u[..., None] * RIGHT[face] - v[..., None] * UP[face]
    along_k = np.einsum("nki,nki->nk", n, d_k)
    along_p = np.einsum("nki,ni->nk", n, d_point)
    with np.errstate(divide="ignore", invalid="ignore"):
        z_plane = z * along_k / along_p
    return np.where(np.einsum("nki,nki->nk", n, n) < tol.normal_min**2, z, z_plane)


def seen_by(points: np.ndarray, node: Node) -> np.ndarray:
    """Which ``points`` the depth map of ``node`` sees (the test and tolerance: module docstring).

    Parameters
    ----------
    points : ndarray, shape (..., 3)
        World-space points on surfaces (e.g. a ground-truth frame's hit points).
    node : Node
        The node; its planar depth, hit mask, normals and rendered faces are used.

    Returns
    -------
    ndarray of bool, shape (...)
        True where a sample cell of the node places a surface at the point; False for the node
        centre itself and for non-finite points.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise InputError(f"points must have shape (..., 3), got {p.shape}; stack x, y, z in the last axis")
    flat = p.reshape(-1, 3) - node.center
    ok = np.all(np.isfinite(flat), axis=1) & np.any(flat != 0, axis=1)
    safe = np.where(ok[:, None], flat, 1.0)  # placeholders keep the arithmetic below finite
    z_point = np.max(np.abs(safe), axis=1)  # planar depth along the major axis: the face `direction_to_face` picks
    index, usable = _cell(node, *direction_to_face(safe))
    usable &= ok[:, None]
    margin = seen_margin(node.size) * z_point[:, None]
    # A sample at the point's depth already decides; only the rest need their tangent planes (the cost).
    with np.errstate(invalid="ignore"):
        seen = np.any(usable & (np.abs(z_point[:, None] - node.depth.ravel()[index]) <= margin), axis=1)
        rest = ~seen & usable.any(axis=1)
        z_plane = _plane_depth(node, index[rest], safe[rest] / z_point[rest, None])
        seen[rest] = np.any(usable[rest] & (np.abs(z_point[rest, None] - z_plane) <= margin[rest]), axis=1)
    return seen.reshape(p.shape[:-1])
