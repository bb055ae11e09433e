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

from ibr.cubemap import AXIS, RIGHT, UP
from ibr.errors import InputError
from ibr.jit import jit
from ibr.node import Node
from ibr.tolerances import tol

def seen_margin(size: int) -> float:
    """Relative depth margin of `seen_by` for faces of ``size`` samples (see the module docstring)."""
    return tol.seen_rounding_rel + tol.seen_cell_spacings * 2.0 / max(size - 1, 1)


@jit
def _seen_kernel(flat, depth, hit, normal, rendered, size, margin_rel, normal_min_sq, axis, right, up, seen):
    # Per point, in a fixed order of float64 operations (another order changes answers in the last bit): its
    # face and cell (`ibr.cubemap.direction_to_face`'s face choice and fractions), a corner at its depth, else
    # the corners' tangent planes.
    s1 = size - 1
    last = max(size - 2, 0)
    for i in range(flat.shape[0]):
        x, y, z = flat[i, 0], flat[i, 1], flat[i, 2]
        seen[i] = False
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)) or (x == 0 and y == 0 and z == 0):
            continue
        a = 0
        if abs(y) > abs(x):
            a = 1
        if abs(z) > abs(flat[i, a]):
            a = 2
        comp = flat[i, a]
        f = 2 * a + (1 if comp < 0 else 0)
        zp = abs(comp)  # planar depth along the major axis
        u = (x * right[f, 0] + y * right[f, 1] + z * right[f, 2]) / zp
        v = -(x * up[f, 0] + y * up[f, 1] + z * up[f, 2]) / zp
        top = min(max(int(np.floor((v + 1.0) / 2.0 * s1)), 0), last)
        left = min(max(int(np.floor((u + 1.0) / 2.0 * s1)), 0), last)
        margin = margin_rel * zp
        if not rendered[f]:
            continue
        any_hit = False
        for k in range(4):
            idx = (f * size + min(top + k // 2, s1)) * size + min(left + k % 2, s1)
            if hit[idx]:
                any_hit = True
                if abs(zp - depth[idx]) <= margin:
                    seen[i] = True
                    break
        if seen[i] or not any_hit:
            continue
        # Only the points no corner's depth decides need the tangent planes (the cost).
        dp0, dp1, dp2 = x / zp, y / zp, z / zp
        for k in range(4):
            r, c = min(top + k // 2, s1), min(left + k % 2, s1)
            idx = (f * size + r) * size + c
            if not hit[idx]:
                continue
            zk = np.float64(depth[idx])
            n0, n1, n2 = np.float64(normal[idx, 0]), np.float64(normal[idx, 1]), np.float64(normal[idx, 2])
            uk = 2.0 * c / max(s1, 1) - 1.0
            vk = 2.0 * r / max(s1, 1) - 1.0
            d0 = axis[f, 0] + uk * right[f, 0] - vk * up[f, 0]
            d1 = axis[f, 1] + uk * right[f, 1] - vk * up[f, 1]
            d2 = axis[f, 2] + uk * right[f, 2] - vk * up[f, 2]
            along_k = n0 * d0 + n1 * d1 + n2 * d2
            along_p = n0 * dp0 + n1 * dp1 + n2 * dp2
            zk_plane = zk if n0 * n0 + n1 * n1 + n2 * n2 < normal_min_sq else zk * along_k / along_p
            if abs(zp - zk_plane) <= margin:
                seen[i] = True
                break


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
    flat = np.ascontiguousarray(p.reshape(-1, 3) - node.center)
    seen = np.empty(flat.shape[0], bool)
    _seen_kernel(flat, np.ascontiguousarray(node.depth).ravel(), np.ascontiguousarray(node.hit).ravel(),
                 np.ascontiguousarray(node.normal).reshape(-1, 3), np.asarray(node.faces, bool), node.size,
                 seen_margin(node.size), tol.normal_min**2, AXIS, RIGHT, UP, seen)
    return seen.reshape(p.shape[:-1])
