"""Whether a node's depth map sees a point: geometry only, from any renderer's cube maps.

The test (`seen_by`). A point P is seen by a node when the node's depth map places a surface at P
in the direction from the node centre c to P, and no nearer surface of the map covers P there. The
direction falls in one sample cell of one cube face: the 2 x 2 samples around it, on the face that
`ibr.cubemap.direction_to_face` picks (faces share their border samples, so the cell never leaves the
face). Each of those samples that hit geometry on a rendered face (``node.faces``) defines the surface's
tangent plane at its hit point X_k, with the node's normal n_k there. The plane meets the ray c -> P at
planar depth

    z_k* = z_k (n_k . d_k) / (n_k . d_P),

(d_k, d_P the sample's and P's directions with major component +-1, z_k the sample's planar depth).
Corner k vouches for P when its depth or its plane's passes through P: ``|z_P - z_k| <= margin * z_P``
or ``|z_P - z_k*| <= margin * z_P``. P is seen when some corner vouches and no corner blocks it.

The silhouette. A surface is never carried across a depth discontinuity of the map to a point behind a
nearer surface: corner j blocks corner k when j is nearer to P's direction (in the face's sample grid)
and lies on a surface in front of k's across a discontinuity, the pair `ibr.triangulation` tears (their
inverse depths differ by more than `tol.discontinuity_rel` relative, and their tangent planes do not
explain the jump: neither predicts the other sample within `tol.depth_rel`, nor do they cross between
the two rays as at a crease or on a smooth curved surface), with k's plane passing behind j. So in a
cell that straddles an occluder's outline the far surface is seen only on its side of the cell's
nearest-sample split: the node's own sampling (each direction takes its nearest sample) is the
visibility proxy, and the outline lies mid-cell, the best the samples can place it. The near surface's
plane still reaches past its last sample, since nothing of the map lies in front of it, and so does a
surface next to the sky; samples on one plane at any slant predict one another and never block.

The tolerance. Extrapolating along the tangent plane is exact for planar surfaces at any slant
(a point between samples on a slanted floor, or beyond the last sample before a silhouette, counts),
so the margin only has to cover what the plane misses: rounding of stored and rendered depth
(`tol.seen_rounding_rel`), and curvature and shading normals across the cell (`tol.seen_cell_spacings`
sample spacings, relative: the node's angular sample spacing is 2 / (s - 1) at a face's centre and less
towards its edges). For s = 256 the margin is 1.1%, for s = 32 9%. Occlusion differs by far more than
that except within one sample cell of a silhouette, where the node's sampling cannot tell either way:
the mid-cell outline is off by up to half a cell each way, and where a view's disocclusions are a good
fraction of a cell wide or more, these errors cancel over the outlines (where each outline falls in its
cells varies), so the counts of points seen match exact visibility. Extending the far surface across
the whole cell instead counted every hidden point of the cell as seen. A view much nearer to a node
than that (at its centre, say) sees hidden points of few of those cells, and the split then counts the
far surface's points within half a cell of an outline unseen although the node sees them.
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
def _direction(f, r, c, s1, axis, right, up):
    """Direction of face ``f``'s sample at row ``r``, column ``c``, major component +-1."""
    uk = 2.0 * c / max(s1, 1) - 1.0
    vk = 2.0 * r / max(s1, 1) - 1.0
    return (axis[f, 0] + uk * right[f, 0] - vk * up[f, 0], axis[f, 1] + uk * right[f, 1] - vk * up[f, 1],
            axis[f, 2] + uk * right[f, 2] - vk * up[f, 2])


@jit
def _along(normal, idx, d):
    """Sample ``idx``'s normal dotted with direction ``d``, float64."""
    return np.float64(normal[idx, 0]) * d[0] + np.float64(normal[idx, 1]) * d[1] + np.float64(normal[idx, 2]) * d[2]


@jit
def _has_normal(normal, idx, normal_min_sq):
    """Whether sample ``idx`` has a normal (`tol.normal_min`: a renderer may write none)."""
    n0, n1, n2 = np.float64(normal[idx, 0]), np.float64(normal[idx, 1]), np.float64(normal[idx, 2])
    return n0 * n0 + n1 * n1 + n2 * n2 >= normal_min_sq


@jit
def _plane_inv(normal, idx, w, d_own, d, normal_min_sq):
    """Inverse planar depth along ``d`` of the tangent plane of sample ``idx`` (inverse depth ``w`` along
    ``d_own``): ``w`` itself without a normal, 0 (at infinity) for a plane that holds its own ray."""
    if not _has_normal(normal, idx, normal_min_sq):
        return w
    along_own = _along(normal, idx, d_own)
    return 0.0 if along_own == 0.0 else w * _along(normal, idx, d) / along_own


@jit
def _on_surface(depth, normal, f, r, c, size, d_p, zp, margin, normal_min_sq, axis, right, up):
    """Whether the sample at row ``r``, column ``c`` of face ``f`` places a surface at planar depth ``zp`` along
    ``d_p``: its own depth, or its tangent plane's there, within ``margin``."""
    idx = (f * size + r) * size + c
    zk = np.float64(depth[idx])
    if abs(zp - zk) <= margin:
        return True
    if not _has_normal(normal, idx, normal_min_sq):
        return False
    along_p = _along(normal, idx, d_p)
    if along_p == 0.0:  # the ray runs along the plane
        return False
    return abs(zp - zk * _along(normal, idx, _direction(f, r, c, size - 1, axis, right, up)) / along_p) <= margin


@jit
def _in_front(depth, normal, f, rj, cj, rk, ck, size, normal_min_sq, jump_rel, same_rel, axis, right, up):
    """Whether the sample at (``rj``, ``cj``) of face ``f`` lies on a surface in front of the one at (``rk``,
    ``ck``) across a depth discontinuity: the pair `ibr.triangulation` tears (a jump that their tangent planes
    do not explain: neither predicts the other sample, nor do they cross between the two rays), with k's
    plane passing behind j."""
    ij, ik = (f * size + rj) * size + cj, (f * size + rk) * size + ck
    zj, zk = np.float64(depth[ij]), np.float64(depth[ik])
    # |1/zj - 1/zk| <= r max(1/zj, 1/zk), the triangulation's continuity, is |zj - zk| <= r max(zj, zk).
    if abs(zj - zk) <= jump_rel * max(zj, zk):
        return False
    wj, wk = 1.0 / zj, 1.0 / zk
    hi = max(wj, wk)
    dj, dk = _direction(f, rj, cj, size - 1, axis, right, up), _direction(f, rk, ck, size - 1, axis, right, up)
    pk = _plane_inv(normal, ik, wk, dk, dj, normal_min_sq)  # k's plane along j's ray
    pj = _plane_inv(normal, ij, wj, dj, dk, normal_min_sq)
    ej, ek = wj - pk, pj - wk
    if pk > 0 and pj > 0 and (min(abs(ej), abs(ek)) <= same_rel * hi or ej * ek < 0):
        return False
    return ej > 0


@jit
def _cell_sees(depth, hit, normal, f, top, left, fu, fv, d_p, zp, margin, size, normal_min_sq, jump_rel, same_rel,
               axis, right, up):
    """Whether some corner of face ``f``'s cell (``top``, ``left``) places a surface at the point (planar depth
    ``zp`` along ``d_p``, cell fractions ``fu``, ``fv``) with no corner nearer to the point in front of it
    across a depth discontinuity (the rule: module docstring)."""
    s1 = size - 1
    for k in range(4):
        rk, ck = min(top + k // 2, s1), min(left + k % 2, s1)
        if not hit[(f * size + rk) * size + ck] or not _on_surface(depth, normal, f, rk, ck, size, d_p, zp, margin,
                                                                    normal_min_sq, axis, right, up):
            continue
        near_k = (fu - k % 2) ** 2 + (fv - k // 2) ** 2
        blocked = False
        for j in range(4):
            rj, cj = min(top + j // 2, s1), min(left + j % 2, s1)
            if (j != k and (fu - j % 2) ** 2 + (fv - j // 2) ** 2 < near_k and hit[(f * size + rj) * size + cj]
                    and _in_front(depth, normal, f, rj, cj, rk, ck, size, normal_min_sq, jump_rel, same_rel, axis,
                                  right, up)):
                blocked = True
                break
        if not blocked:
            return True
    return False


@jit
def _seen_kernel(flat, depth, hit, normal, rendered, size, margin_rel, normal_min_sq, jump_rel, same_rel, axis, right,
                 up, seen):
    # Per point: its face and cell (`ibr.cubemap.direction_to_face`'s face choice and fractions), then the
    # cell's nearest corner, which no corner can block and which decides most points; the full rule for the rest.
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
        if not rendered[f]:
            continue
        zp = abs(comp)  # planar depth along the major axis
        gu = ((x * right[f, 0] + y * right[f, 1] + z * right[f, 2]) / zp + 1.0) / 2.0 * s1
        gv = (-(x * up[f, 0] + y * up[f, 1] + z * up[f, 2]) / zp + 1.0) / 2.0 * s1
        top = min(max(int(np.floor(gv)), 0), last)
        left = min(max(int(np.floor(gu)), 0), last)
        fu, fv = gu - left, gv - top
        d_p = (x / zp, y / zp, z / zp)
        r, c = min(top + (1 if fv >= 0.5 else 0), s1), min(left + (1 if fu >= 0.5 else 0), s1)
        if hit[(f * size + r) * size + c] and _on_surface(depth, normal, f, r, c, size, d_p, zp, margin_rel * zp,
                                                          normal_min_sq, axis, right, up):
            seen[i] = True
        else:
            seen[i] = _cell_sees(depth, hit, normal, f, top, left, fu, fv, d_p, zp, margin_rel * zp, size,
                                 normal_min_sq, jump_rel, same_rel, axis, right, up)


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
        True where a sample cell of the node places a surface at the point and no nearer surface of
        the cell covers it; False for the node centre itself and for non-finite points.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise InputError(f"points must have shape (..., 3), got {p.shape}; stack x, y, z in the last axis")
    flat = np.ascontiguousarray(p.reshape(-1, 3) - node.center)
    seen = np.empty(flat.shape[0], bool)
    _seen_kernel(flat, np.ascontiguousarray(node.depth).ravel(), np.ascontiguousarray(node.hit).ravel(),
                 np.ascontiguousarray(node.normal).reshape(-1, 3), np.asarray(node.faces, bool), node.size,
                 seen_margin(node.size), tol.normal_min**2, tol.discontinuity_rel, tol.depth_rel, AXIS, RIGHT, UP,
                 seen)
    return seen.reshape(p.shape[:-1])
