"""Image-space triangulation of a node's cube map (paper sections 4.2, 4.4 and 7).

Four methods turn the six depth maps of a `Node` into one `Mesh`:

- ``grid``: every sample is a vertex, two triangles per 2x2 quad (split along the diagonal with
  the smaller depth difference): the quality and cost ceiling.
- ``bottomup`` (paper section 7): a quadtree per face, built from the full sample grid upwards;
  a block is drawn whole when none of its cells holds a discontinuity or background and the two
  triangles through its corners predict every sample inside it within the bound (tested in 1/Z).
  A leaf with extra vertices on its boundary (finer neighbours, seam vertices) is drawn as a fan
  from its centre sample, so there are no T-junctions; leaves whose measured error still exceeds
  the bound are split until none does. Face sizes that are not 2^k + 1 are handled by clipping
  the last block row and column.
- ``topdown`` (paper section 4.2): greedy insertion into an image-space Delaunay triangulation
  (scipy.spatial.Delaunay) per face, seeded with a coarse grid of samples (face corners included) and both sides of every
  discontinuity; each round inserts, per triangle, its worst sample above the bound (hit
  samples under a dropped triangle first) until every sample is within the bound.
- ``collapse``: a true bottom-up simplification (`ibr.simplify`): the ``bottomup`` quadtree at
  ``COLLAPSE_BOUND_FRACTION`` of the bound, then greedy half-edge collapses over all six faces as
  one mesh (smallest resulting error first) while every sample of the new triangles stays within
  that bound (exact integer rasterization), triangles at a silhouette within
  ``COLLAPSE_EDGE_FRACTION`` of it; border vertices move along their cube edge only, face corners
  stay, the boundary against the background only grows over geometry samples, tears stay covered,
  nothing flips and no new triangle is thinner than ``COLLAPSE_MIN_ANGLE_DEG``. Jitted with numba
  (compiled once per machine and cached).

With ``max_triangles``, ``topdown`` stops inserting (worst samples first) at the budget and
``bottomup`` raises its bound by bisection until the mesh fits; both report the error reached.

Error unit (``max_error`` and the measured errors in `ibr.mesh.MeshStats`), pixels: a viewer
translated from the node centre by the reference baseline ``b`` parallel to a face's image plane
sees a point at planar depth ``Z`` move by ``f * b / Z`` face pixels, with ``f = (s - 1) / 2``
pixels per unit tangent. A mesh that puts a sample at ``Z_mesh`` instead of ``Z`` therefore
misplaces it by ``f * b * |1/Z_mesh - 1/Z|`` pixels: that is the error. The baseline is
``b = tol.reprojection_baseline_rel * Z_med``, ``Z_med`` the median planar depth of the node's hit
samples, so the unit does not depend on the scene's scale. Because the error is uniform in
inverse depth it samples far surfaces sparsely, as the paper asks. ``Z_mesh`` is where the sample
ray meets the sample's (planar 3D) triangle, i.e. barycentric interpolation of ``1/Z`` over the
triangle in image space (exact: ``1/Z`` is affine in image space over a 3D plane).

Seams and tears:

- Neighbouring faces share their border samples (OpenEXR's edge-to-edge layout): such a sample
  is ONE vertex of the mesh, with the depth, hit flag, normal and colour of the lowest-index face
  that holds data for it. Every method puts the same border samples on both faces of a cube
  edge (``grid``: all; ``bottomup``: the union of both faces' leaf corners on it; ``topdown``: a
  border sample inserted on one face is inserted on every face holding it; ``collapse``: a border
  vertex is one vertex of both faces and moves along the edge on both at once), so both sides of
  an edge have the same segments and no crack opens along a cube edge or at a cube corner.
- Silhouettes against the background: a background sample next to a hit (8-neighbourhood) is a
  skirt sample (`skirt_samples`). Its colour is the silhouette's pixel-area mix, so it becomes
  geometry at the planar depth (and with the normal) of its nearest hit neighbour: triangles
  reach the last background sample that holds any of the surface's colour, and that colour
  moves with the surface. Triangles with a skirt vertex are marked (``Mesh.skirt``).
  A triangle with a pure background vertex (no hit neighbour) is dropped (the background has
  no depth to place it at); reprojection draws the pure background by direction.
- A neighbour pair of geometry samples (hit or skirt, 8-neighbourhood) is a discontinuity when its inverse depths
  differ by more than ``tol.discontinuity_rel`` of the nearer and the tangent planes from the
  node's normals do not explain the jump (see `_discontinuous`: a grazing wall or a crease has
  big jumps that its planes predict; a silhouette does not). A triangle is a tear
  (``Mesh.tear``: gap fill, not geometry) when it covers both samples of such a pair.

Errors are measured at skirt samples as at hits (against their assigned depth), so the
simplifying methods keep them covered. A geometry sample that no kept triangle covers is counted
in ``MeshStats.uncovered`` (per face copy) and left out of the measured error; with the skirt
every hit sample has geometry all round, so only a skirt sample can be (a border sample whose
hit neighbours all lie on the other face).
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ibr.cubemap import AXIS, RIGHT, UP
from ibr.mesh import Mesh, MeshStats
from ibr.node import Node
from ibr.errors import InputError
from ibr.tol import tol

METHODS = ("topdown", "bottomup", "grid", "collapse")
"""The triangulation methods `triangulate` accepts."""

DEFAULT_METHOD = "bottomup"
"""The method `triangulate` uses unless told (and every command that triangulates)."""

ERROR_UNIT = "px"
"""Unit of ``max_error`` and of the measured errors: reprojection error in face pixels."""


@dataclass(frozen=True, eq=False)
class _Samples:
    """A node's samples with shared border samples made canonical (one face's value for all)."""

    size: int
    """Face size s."""
    present: np.ndarray
    """Which faces hold data, bool (6,)."""
    canon: np.ndarray
    """Global index (face*s*s + r*s + c) of the canonical copy of each sample, int64 (6, s, s)."""
    depth: np.ndarray
    """Canonical planar depth, float64 (6, s, s); inf for background."""
    geometry: np.ndarray
    """Canonical geometry flag: a hit or a skirt sample (False on absent faces), bool (6, s, s)."""
    skirt: np.ndarray
    """Canonical skirt flag (see `skirt_samples`), bool (6, s, s)."""
    inv: np.ndarray
    """Canonical inverse depth 1/Z, float64 (6, s, s); 0 for background."""
    inv_stored: np.ndarray
    """Each face's own stored inverse depth (what the error is measured against; a skirt sample's is
    its canonical one), float64 (6, s, s); 0 for background."""
    normal: np.ndarray
    """Canonical unit normal, float64 (6, s, s, 3)."""
    directions: np.ndarray
    """Sample directions (major-axis component +-1), float64 (6, s, s, 3), bit-equal on shared borders."""
    scale: float
    """Pixels of reprojection error per unit of inverse depth: f * b."""
    breaks: np.ndarray
    """Discontinuous neighbour pairs, bool (6, 4, s*s): [k, j, p] for samples p and p + `_pair_steps`[j]."""


def _border_mask(s: int) -> np.ndarray:
    """The samples on a face's border, bool (s, s)."""
    border = np.zeros((s, s), dtype=bool)
    border[[0, -1], :] = True
    border[:, [0, -1]] = True
    return border


def _integer_directions(s: int) -> np.ndarray:
    """(s-1) times each sample's direction, as exact integers, int64 (6, s, s, 3)."""
    i = 2 * np.arange(s, dtype=np.int64) - (s - 1)
    cc, rr = np.meshgrid(i, i)
    ax, rt, up = (a.astype(np.int64) for a in (AXIS, RIGHT, UP))
    return (ax[:, None, None, :] * (s - 1) + cc[None, :, :, None] * rt[:, None, None, :]
            - rr[None, :, :, None] * up[:, None, None, :])


def canonical_index(s: int, present: np.ndarray) -> np.ndarray:
    """For every sample, the global index of the copy that speaks for its direction, int64 (6, s, s), read-only.

    Border samples lie on two (edges) or three (cube corners) faces; the copy on the
    lowest-index face that holds data wins, so every face sees the same vertex.
    """
    return _canonical_index_of(int(s), tuple(bool(p) for p in present))


@functools.lru_cache(maxsize=8)
def _canonical_index_of(s: int, present: tuple[bool, ...]) -> np.ndarray:
    # Kept per face size and set of faces: triangulation and every upload of a node ask for it.
    n = s * s
    canon = np.arange(6 * n, dtype=np.int64).reshape(6, s, s)
    border = _border_mask(s)
    d = _integer_directions(s)
    # Present faces first, then by face index: np.unique's first occurrence is the canonical copy.
    order = sorted(range(6), key=lambda k: (not present[k], k))
    idx = np.concatenate([k * n + np.flatnonzero(border) for k in order])
    keys = d.reshape(-1, 3)[idx]
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    canon.reshape(-1)[idx] = idx[first][inverse.reshape(-1)]
    canon.setflags(write=False)
    return canon


def _skirt(s: int, canon: np.ndarray, hit: np.ndarray, depth: np.ndarray,
           normal: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Skirt flag, planar depth and normal of every sample, canonical, from the canonical hits.

    A background sample with a hit among its 8 face neighbours (on any face holding a copy of it)
    takes the planar depth and normal of its nearest such neighbour: its colour is the silhouette's
    pixel-area mix, and as geometry it moves with the surface it mixes in.
    """
    pad_z = np.pad(np.where(hit, depth, np.inf), ((0, 0), (1, 1), (1, 1)), constant_values=np.inf)
    pad_n = np.pad(normal, ((0, 0), (1, 1), (1, 1), (0, 0)))
    z = np.full(depth.shape, np.inf)
    n = np.zeros(normal.shape)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            zi = pad_z[:, 1 + dr:1 + dr + s, 1 + dc:1 + dc + s]
            nearer = zi < z
            z = np.where(nearer, zi, z)
            n = np.where(nearer[..., None], pad_n[:, 1 + dr:1 + dr + s, 1 + dc:1 + dc + s], n)
    z = np.where(hit, np.inf, z).reshape(-1)
    # The copies of a border sample see different neighbours: the nearest over all copies wins.
    g = canon.reshape(-1)
    order = np.lexsort((z, g))
    groups, first = np.unique(g[order], return_index=True)
    best = order[first]
    z_canon = np.full(z.size, np.inf)
    n_canon = np.zeros((z.size, 3))
    z_canon[groups], n_canon[groups] = z[best], n.reshape(-1, 3)[best]
    z_canon, n_canon = z_canon[g].reshape(depth.shape), n_canon[g].reshape(normal.shape)
    return np.isfinite(z_canon) & ~hit, z_canon, n_canon


def _canonical_hit(node: Node) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Present faces, canonical index, each sample's own hit flag (on faces holding data) and its canonical one."""
    present = np.asarray(node.faces, dtype=bool)
    canon = canonical_index(node.size, present)
    hit_own = node.hit & present[:, None, None]
    return present, canon, hit_own, hit_own.reshape(-1)[canon] & present[:, None, None]


def _canonical_hits(node: Node) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Present faces, canonical index, and canonical hit flag, planar depth and normal of a node."""
    present, canon, hit_own, hit = _canonical_hit(node)
    depth = np.where(hit_own, node.depth.astype(np.float64), np.inf).reshape(-1)[canon]
    normal = node.normal.astype(np.float64).reshape(-1, 3)[canon]
    return present, canon, hit, depth, normal


def skirt_samples(node: Node) -> np.ndarray:
    """The node's skirt: background samples next to a hit, which triangulation makes geometry.

    Colour is filtered over each pixel's area while hits are tested at its centre, so the
    background samples along a silhouette carry some of the surface's colour. As geometry (at the
    planar depth of their nearest hit neighbour) they close the band between the last hit and the
    background and keep that colour on the silhouette; only the remaining (pure) background is
    reprojected by direction. Canonical on shared border samples; bool (6, s, s).
    """
    # `_skirt`'s flag without its depths and normals: a background sample one of whose copies has a hit
    # among its 8 face neighbours (a sample's copies share its canonical hit flag).
    present, canon, _, hit = _canonical_hit(node)
    canon = canon.reshape(-1)
    near_hit = ndimage.binary_dilation(hit, structure=np.ones((1, 3, 3), dtype=bool)).reshape(-1)
    any_copy = np.zeros(canon.size, dtype=bool)
    any_copy[canon[near_hit]] = True
    return any_copy[canon].reshape(hit.shape) & ~hit & present[:, None, None]


def _samples(node: Node) -> _Samples:
    s = node.size
    present, canon, hit, depth, normal = _canonical_hits(node)
    skirt, z_skirt, n_skirt = _skirt(s, canon, hit, depth, normal)
    skirt &= present[:, None, None]
    geometry = hit | skirt
    depth = np.where(skirt, z_skirt, depth)
    normal = np.where(skirt[..., None], n_skirt, normal)
    inv = np.where(geometry, 1.0 / np.where(geometry, depth, 1.0), 0.0)
    hit_own = node.hit & present[:, None, None]
    inv_own = 1.0 / np.where(hit_own, node.depth.astype(np.float64), 1.0)
    inv_stored = np.where(hit_own, inv_own, np.where(skirt, inv, 0.0))
    directions = _integer_directions(s).astype(np.float64) / (s - 1)
    sm = _Samples(s, present, canon, depth, geometry, skirt, inv, inv_stored, normal, directions,
                  reprojection_scale(node), np.zeros((6, 4, s * s), dtype=bool))
    for k in range(6):
        h = geometry[k].reshape(-1)
        for j, (step, ok) in enumerate(zip(_pair_steps(s), _pair_valid(s))):
            p = np.flatnonzero(ok & h & np.roll(h, -step))
            sm.breaks[k, j, p] = _discontinuous(sm, k, p, p + step)
    return sm


def _pair_steps(s: int) -> tuple[int, int, int, int]:
    """Flat-index steps to a sample's right, lower, lower-right and lower-left neighbours."""
    return (1, s, s + 1, s - 1)


def _pair_valid(s: int) -> tuple[np.ndarray, ...]:
    """For each of `_pair_steps`, which flat sample indices have that neighbour, bool (s*s,) each."""
    rr, cc = np.divmod(np.arange(s * s), s)
    return (cc < s - 1, rr < s - 1, (rr < s - 1) & (cc < s - 1), (rr < s - 1) & (cc > 0))


def reprojection_scale(node: Node) -> float:
    """Pixels of reprojection error per unit of inverse depth, ``f * b`` (see the module docstring).

    ``max_error / reprojection_scale(node)`` is the bound in inverse depth ``1/Z``.
    """
    hit = node.hit & np.asarray(node.faces, dtype=bool)[:, None, None]
    z_med = float(np.median(node.depth[hit].astype(np.float64))) if hit.any() else 1.0
    return (node.size - 1) / 2.0 * tol.reprojection_baseline_rel * z_med


# ---------------------------------------------------------------------------------------------
# Evaluation: where every sample ray meets the mesh.

def _raster(s: int, rc: np.ndarray, inv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (triangle, sample) pair of one face where the sample lies in the image-space triangle,
    with the barycentric interpolation of 1/Z there.

    Parameters
    ----------
    s : face size.
    rc : (T, 3, 2) integer (row, col) of each triangle's vertices.
    inv : (T, 3) inverse depth at the vertices.

    Returns
    -------
    Triangle index, flat sample index (r*s + c) and interpolated inverse depth, each (M,).
    A sample on an edge or vertex belongs to every triangle that touches it.
    """
    tris, flats, ws = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)], [np.zeros(0)]
    rc = rc.astype(np.int64)
    lo = rc.min(axis=1) if rc.shape[0] else np.zeros((0, 2), np.int64)
    ext = (rc.max(axis=1) - lo).max(axis=1) + 1 if rc.shape[0] else np.zeros(0, np.int64)
    bucket = np.ceil(np.log2(np.maximum(ext, 1))).astype(np.int64)
    # Triangles are grouped by bounding-box size so each group is one dense (n, B, B) test.
    for b in np.unique(bucket):
        sel = np.flatnonzero(bucket == b)
        side = 1 << int(b)
        off = np.arange(side)
        chunk = max(1, (1 << 21) // (side * side))
        for start in range(0, sel.size, chunk):
            t = sel[start:start + chunk]
            p = rc[t]
            r = lo[t, 0][:, None, None] + off[None, :, None]
            c = lo[t, 1][:, None, None] + off[None, None, :]
            r0, c0 = p[:, 0, 0][:, None, None], p[:, 0, 1][:, None, None]
            r1, c1 = p[:, 1, 0][:, None, None], p[:, 1, 1][:, None, None]
            r2, c2 = p[:, 2, 0][:, None, None], p[:, 2, 1][:, None, None]
            # Exact integer edge functions: a sample on an edge is inside both triangles.
            area = (r1 - r0) * (c2 - c0) - (c1 - c0) * (r2 - r0)
            l1 = (r - r0) * (c2 - c0) - (c - c0) * (r2 - r0)
            l2 = (r1 - r0) * (c - c0) - (c1 - c0) * (r - r0)
            l0 = area - l1 - l2
            sgn = np.sign(area)
            inside = (l0 * sgn >= 0) & (l1 * sgn >= 0) & (l2 * sgn >= 0) & (area != 0) \
                & (r < s) & (c < s)
            k, ii, jj = np.nonzero(inside)
            tk = t[k]
            a = area[k, 0, 0].astype(np.float64)
            ws.append((l0[k, ii, jj] * inv[tk, 0] + l1[k, ii, jj] * inv[tk, 1]
                       + l2[k, ii, jj] * inv[tk, 2]) / a)
            flats.append(r[k, ii, 0] * s + c[k, 0, jj])
            tris.append(tk)
    return np.concatenate(tris), np.concatenate(flats), np.concatenate(ws)


# ---------------------------------------------------------------------------------------------
# Assembly: per-face triangles of sample indices -> Mesh.

def _discontinuous(sm: _Samples, face: int, ia: np.ndarray, ib: np.ndarray) -> np.ndarray:
    """Whether the hit samples ia, ib (face-local flat indices) lie on different surfaces.

    A pair is continuous when its inverse depths differ by at most ``tol.discontinuity_rel``
    (relative to the nearer), or when the tangent planes at the two samples (from the node's
    normals) explain the jump: one plane predicts the other sample, or the two planes cross
    between the two rays (a crease, or a smooth convex or concave surface). A grazing plane has
    large jumps between neighbours but predicts them exactly; at a silhouette the background's
    plane passes behind the near sample and the near surface's plane in front of the far one.
    """
    d = sm.directions[face].reshape(-1, 3)
    n = sm.normal[face].reshape(-1, 3)
    w = sm.inv[face].reshape(-1)
    wa, wb = w[ia], w[ib]
    hi = np.maximum(np.maximum(wa, wb), np.finfo(np.float64).tiny)
    jump = np.abs(wa - wb) / hi > tol.discontinuity_rel
    da, db, na, nb = d[ia], d[ib], n[ia], n[ib]
    with np.errstate(divide="ignore", invalid="ignore"):
        # Plane through sample a with normal n_a: 1/Z along direction d is w_a (n_a.d) / (n_a.d_a).
        pb = wa * np.einsum("ij,ij->i", na, db) / np.einsum("ij,ij->i", na, da)
        pa = wb * np.einsum("ij,ij->i", nb, da) / np.einsum("ij,ij->i", nb, db)
        ea, eb = wa - pa, pb - wb
        valid = np.isfinite(pa) & np.isfinite(pb) & (pa > 0) & (pb > 0)
        explained = valid & ((np.minimum(np.abs(ea), np.abs(eb)) <= tol.depth_rel * hi) | (ea * eb < 0))
    return jump & ~explained


def _dropped(sm: _Samples, face: int, tri: np.ndarray) -> np.ndarray:
    """Triangles (T, 3) of face-local sample indices with a (pure) background vertex."""
    return ~sm.geometry[face].reshape(-1)[tri].all(axis=1)


@dataclass(frozen=True, eq=False)
class _FaceEval:
    """Where the samples of one face meet its (kept) triangles."""

    err: np.ndarray
    """Error in px at each sample, float64 (s, s); NaN for background and uncovered samples."""
    owner: np.ndarray
    """A triangle covering each sample, int64 (s, s); -1 where none."""
    tear: np.ndarray
    """Triangles that cover both samples of a discontinuous neighbour pair, bool (T,)."""


def _evaluate(sm: _Samples, face: int, tri: np.ndarray) -> _FaceEval:
    """Error, owners and tear flags of face ``face``'s triangles (T, 3) (none touching background)."""
    s = sm.size
    r, c = np.divmod(tri, s)
    tid, flat, w = _raster(s, np.stack([r, c], axis=-1), sm.inv[face].reshape(-1)[tri])
    mesh_w = np.full(s * s, np.nan)
    owner = np.full(s * s, -1, dtype=np.int64)
    mesh_w[flat] = w
    owner[flat] = tid
    hit_own = sm.inv_stored[face] > 0
    err = np.where(hit_own, np.abs(mesh_w.reshape(s, s) - sm.inv_stored[face]) * sm.scale, np.nan)
    # A triangle is a tear when it covers both ends of a discontinuous neighbour pair.
    key = np.sort(tid * (s * s) + flat)
    tear = np.zeros(tri.shape[0], dtype=bool)
    for j, step in enumerate(_pair_steps(s) if key.size else ()):
        m = sm.breaks[face, j][flat]
        want = tid[m] * (s * s) + flat[m] + step
        pos = np.minimum(np.searchsorted(key, want), key.size - 1)
        tear[tid[m][key[pos] == want]] = True
    return _FaceEval(err, owner.reshape(s, s), tear)


def _assemble(node: Node, sm: _Samples, face_tris: list[np.ndarray], *, method: str,
              max_error: float, t0: float) -> Mesh:
    """Drop background triangles, flag tears, share border vertices, measure, build the Mesh."""
    s, n = sm.size, sm.size * sm.size
    kept, tears, errs, uncovered = [], [], [], 0
    for k in range(6):
        tri = np.asarray(face_tris[k], dtype=np.int64).reshape(-1, 3)
        tri = tri[~_dropped(sm, k, tri)]
        ev = _evaluate(sm, k, tri)
        kept.append(k * n + tri)
        tears.append(ev.tear)
        hit_own = sm.inv_stored[k] > 0
        uncovered += int((hit_own & np.isnan(ev.err)).sum())
        errs.append(ev.err[hit_own & ~np.isnan(ev.err)])
    glob = np.concatenate(kept) if kept else np.zeros((0, 3), dtype=np.int64)
    glob = sm.canon.reshape(-1)[glob]
    used, tri_idx = np.unique(glob, return_inverse=True)
    tri_idx = tri_idx.reshape(-1, 3).astype(np.int32)
    face_of, local = np.divmod(used, n)
    rr, cc = np.divmod(local, s)
    d = sm.directions[face_of, rr, cc]
    verts64 = d * sm.depth.reshape(-1)[used][:, None]
    vertices = verts64.astype(np.float32)
    colors = node.color.reshape(-1, 3)[used].astype(np.float32)
    skirt = sm.skirt.reshape(-1)[used][tri_idx].any(axis=1)
    counts = np.array([t.shape[0] for t in kept], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    tear = np.concatenate(tears) if tears else np.zeros(0, dtype=bool)

    p = verts64[tri_idx]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    centroid = p.mean(axis=1)
    nn = np.linalg.norm(normal, axis=1)
    cn = np.linalg.norm(centroid, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = np.abs(np.einsum("ij,ij->i", normal, centroid)) / (nn * cn)
    quality = np.clip(np.nan_to_num(q, nan=0.0), 0.0, 1.0).astype(np.float32)

    depth_max = np.zeros(6)
    for k in range(6):
        t = tri_idx[offsets[k]:offsets[k + 1]]
        if t.size:
            depth_max[k] = float((verts64[np.unique(t)] @ AXIS[k]).max())
    allerr = np.concatenate(errs) if errs else np.zeros(0)
    stats = MeshStats(method=method, max_error=float(max_error), error_unit=ERROR_UNIT,
                      measured_max=float(allerr.max()) if allerr.size else 0.0,
                      measured_mean=float(allerr.mean()) if allerr.size else 0.0,
                      triangles=int(tri_idx.shape[0]), tear_triangles=int(tear.sum()),
                      seconds=time.perf_counter() - t0, uncovered=uncovered)
    return Mesh(center=node.center.copy(), vertices=vertices, colors=colors, triangles=tri_idx,
                face_offsets=offsets, tear=tear, quality=quality, face_depth_max=depth_max,
                stats=stats, skirt=skirt)


# ---------------------------------------------------------------------------------------------
# grid

def _cell_triangles(sm: _Samples, face: int, r0: np.ndarray, c0: np.ndarray) -> np.ndarray:
    """Two triangles for each unit cell with top-left sample (r0, c0), split along the diagonal
    with the smaller depth difference (background counts as infinitely far)."""
    s = sm.size
    a = r0 * s + c0
    b, c, d = a + 1, a + s, a + s + 1
    z = sm.depth[face].reshape(-1)
    with np.errstate(invalid="ignore"):
        dad = np.nan_to_num(np.abs(z[a] - z[d]), nan=np.inf)
        dbc = np.nan_to_num(np.abs(z[b] - z[c]), nan=np.inf)
    main = (dad <= dbc)[:, None]
    t1 = np.where(main, np.stack([a, b, d], axis=1), np.stack([a, b, c], axis=1))
    t2 = np.where(main, np.stack([a, d, c], axis=1), np.stack([b, d, c], axis=1))
    return np.concatenate([t1, t2])


def _grid(sm: _Samples) -> list[np.ndarray]:
    s = sm.size
    rr, cc = np.meshgrid(np.arange(s - 1), np.arange(s - 1), indexing="ij")
    r0, c0 = rr.reshape(-1), cc.reshape(-1)
    return [_cell_triangles(sm, k, r0, c0) if sm.present[k] else np.zeros((0, 3), np.int64)
            for k in range(6)]


# ---------------------------------------------------------------------------------------------
# bottomup

def _block_fit_error(inv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Largest |1/Z - interpolant| over (n, hr+1, hc+1) blocks for the two diagonal splits of
    their corners, and which split is better (True: the top-left to bottom-right diagonal)."""
    x = np.linspace(0.0, 1.0, inv.shape[2])[None, None, :]
    y = np.linspace(0.0, 1.0, inv.shape[1])[None, :, None]
    w00, w01 = inv[:, :1, :1], inv[:, :1, -1:]
    w10, w11 = inv[:, -1:, :1], inv[:, -1:, -1:]
    main = np.where(x >= y, w00 + x * (w01 - w00) + y * (w11 - w01),
                    w00 + y * (w10 - w00) + x * (w11 - w10))
    anti = np.where(x + y <= 1.0, w00 + x * (w01 - w00) + y * (w10 - w00),
                    w11 + (1.0 - x) * (w10 - w11) + (1.0 - y) * (w01 - w11))
    e_main = np.abs(main - inv).reshape(inv.shape[0], -1).max(axis=1)
    e_anti = np.abs(anti - inv).reshape(inv.shape[0], -1).max(axis=1)
    return np.minimum(e_main, e_anti), e_main <= e_anti


def _boundary_offsets(hr: int, hc: int) -> np.ndarray:
    """(row, col) offsets of the boundary samples of an hr x hc-cell block, one cyclic walk,
    int64 (2(hr+hc), 2)."""
    a, b = np.arange(hc), np.arange(hr)
    top = np.stack([np.zeros_like(a), a], axis=1)
    right = np.stack([b, np.full_like(b, hc)], axis=1)
    bottom = np.stack([np.full_like(a, hr), hc - a], axis=1)
    left = np.stack([hr - b, np.zeros_like(b)], axis=1)
    return np.concatenate([top, right, bottom, left])


class _FaceQuadtree:
    """Bottom-up quadtree of one face: which blocks a plane through their corners predicts.

    Level-k blocks are 2^k cells on a side on a grid anchored at sample (0, 0); the last block
    row and column are clipped to the face (so any face size works); a leaf clipped to one cell
    across is drawn as its unit cells (a fan needs an interior centre), but may still merge upward.
    """

    def __init__(self, sm: _Samples, face: int, bound_inv: float):
        s = sm.size
        self.sm, self.face, self.s = sm, face, s
        self.levels = max(1, int(np.ceil(np.log2(max(s - 1, 1)))))
        cells = 1 << self.levels
        inv = sm.inv[face]
        brk = sm.breaks[face]
        rr, cc = np.meshgrid(np.arange(s - 1), np.arange(s - 1), indexing="ij")
        a = (rr * s + cc).reshape(-1)
        hit = sm.geometry[face].reshape(-1)
        good = hit[a] & hit[a + 1] & hit[a + s] & hit[a + s + 1] & ~(
            brk[0, a] | brk[0, a + s] | brk[1, a] | brk[1, a + 1] | brk[2, a] | brk[3, a + 1])
        # ok[k][i, j]: the block may be drawn as one piece, or is empty (outside the face).
        ok0 = np.ones((cells, cells), dtype=bool)
        ok0[:s - 1, :s - 1] = good.reshape(s - 1, s - 1)
        self.ok = [ok0]
        self.diag = [np.zeros_like(ok0)]
        for k in range(1, self.levels + 1):
            prev = self.ok[-1]
            cand = prev[0::2, 0::2] & prev[1::2, 0::2] & prev[0::2, 1::2] & prev[1::2, 1::2]
            hr, hc = self.extent(k)
            ok = cand & ((hr <= 0) | (hc <= 0))
            diag = np.zeros_like(cand)
            test = cand & (hr >= 1) & (hc >= 1)
            # Blocks with equal clipped extents are tested together (interior, last row, last column).
            for er, ec in {(int(x), int(y)) for x, y in zip(hr[test], hc[test])}:
                bi, bj = np.nonzero(test & (hr == er) & (hc == ec))
                rows = (bi << k)[:, None, None] + np.arange(er + 1)[None, :, None]
                cols = (bj << k)[:, None, None] + np.arange(ec + 1)[None, None, :]
                err, main = _block_fit_error(inv[rows, cols])
                ok[bi, bj] = err <= bound_inv
                diag[bi, bj] = main
            self.ok.append(ok)
            self.diag.append(diag)

    def extent(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Cells (rows, cols) of each level-k block inside the face, int64 (n, n) each; <= 0: empty."""
        n = (1 << self.levels) >> k
        start = np.arange(n) << k
        span = np.minimum(1 << k, self.s - 1 - start)
        return np.broadcast_to(span[:, None], (n, n)), np.broadcast_to(span[None, :], (n, n))

    def split(self, level: int, bi: np.ndarray, bj: np.ndarray) -> None:
        """Forbid these blocks (their children become leaves)."""
        self.ok[level][bi, bj] = False

    def leaves(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per level, (i, j) of the leaf blocks: drawable non-empty blocks whose parent is not drawable."""
        out = []
        for k in range(self.levels + 1):
            parent = (np.kron(self.ok[k + 1], np.ones((2, 2), dtype=bool)) if k < self.levels
                      else np.zeros_like(self.ok[k]))
            hr, hc = self.extent(k)
            filled = (hr > 0) & (hc > 0)
            leaf = filled & ~parent & (self.ok[k] | (k == 0))
            thin = leaf & ((hr < 2) | (hc < 2)) & (k > 0)
            out.append(np.nonzero(leaf & ~thin))
            for bi, bj in zip(*np.nonzero(thin)):
                er, ec = int(hr[bi, bj]), int(hc[bi, bj])
                ci, cj = np.meshgrid((bi << k) + np.arange(er), (bj << k) + np.arange(ec), indexing="ij")
                out[0] = (np.r_[out[0][0], ci.reshape(-1)], np.r_[out[0][1], cj.reshape(-1)])
        return out

    def corners(self) -> np.ndarray:
        """The samples that are corners of a leaf, bool (s, s)."""
        vert = np.zeros((self.s, self.s), dtype=bool)
        for k, (bi, bj) in enumerate(self.leaves()):
            hr, hc = (e[bi, bj] for e in self.extent(k))
            for dr in (0, 1):
                for dc in (0, 1):
                    vert[(bi << k) + dr * hr, (bj << k) + dc * hc] = True
        return vert

    def triangles(self, vert: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Face-local triangles (T, 3) and the (level, i, j) leaf each came from, (T, 3).

        ``vert`` (s, s) marks every vertex: the leaf corners (`corners`) and any border samples
        the neighbouring faces need; a leaf fans over every marked sample on its boundary.
        """
        s = self.s
        leaves = self.leaves()
        tris, owner = [], []
        for k, (bi, bj) in enumerate(leaves):
            if bi.size == 0:
                continue
            r0, c0 = bi << k, bj << k
            if k == 0:
                t = _cell_triangles(self.sm, self.face, r0, c0)
                tris.append(t)
                owner.append(np.stack([np.zeros(t.shape[0], np.int64), np.tile(bi, 2), np.tile(bj, 2)], 1))
                continue
            hr_all, hc_all = (e[bi, bj] for e in self.extent(k))
            for er, ec in {(int(x), int(y)) for x, y in zip(hr_all, hc_all)}:
                g = np.flatnonzero((hr_all == er) & (hc_all == ec))
                tris_g, owner_g = self._block_triangles(k, bi[g], bj[g], r0[g], c0[g], er, ec, vert)
                tris += tris_g
                owner += owner_g
        if not tris:
            return np.zeros((0, 3), np.int64), np.zeros((0, 3), np.int64)
        return np.concatenate(tris).astype(np.int64), np.concatenate(owner).astype(np.int64)

    def _block_triangles(self, k, bi, bj, r0, c0, hr, hc, vert):
        """Triangles of same-sized level-k leaves: two if no extra vertex lies on the block's
        boundary, else a fan from the block centre over every boundary vertex (no T-junction)."""
        s = self.s
        tris, owner = [], []
        bnd = _boundary_offsets(hr, hc)
        marked = vert[r0[:, None] + bnd[None, :, 0], c0[:, None] + bnd[None, :, 1]]
        simple = marked.sum(axis=1) == 4
        si = np.flatnonzero(simple)
        if si.size:
            a = r0[si] * s + c0[si]
            b, c, d = a + hc, a + hr * s, a + hr * s + hc
            main = self.diag[k][bi[si], bj[si]][:, None]
            t1 = np.where(main, np.stack([a, b, d], 1), np.stack([a, b, c], 1))
            t2 = np.where(main, np.stack([a, d, c], 1), np.stack([b, d, c], 1))
            tris.append(np.concatenate([t1, t2]))
            ids = np.stack([np.full(si.size, k), bi[si], bj[si]], 1)
            owner.append(np.concatenate([ids, ids]))
        fi = np.flatnonzero(~simple)
        if fi.size:
            rows, cols = np.nonzero(marked[fi])
            last = np.r_[rows[1:] != rows[:-1], True]
            first_pos = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
            nxt = np.roll(cols, -1)
            nxt[last] = cols[first_pos]
            blk = fi[rows]
            ctr = (r0[blk] + hr // 2) * s + c0[blk] + hc // 2
            p = (r0[blk] + bnd[cols, 0]) * s + c0[blk] + bnd[cols, 1]
            q = (r0[blk] + bnd[nxt, 0]) * s + c0[blk] + bnd[nxt, 1]
            tris.append(np.stack([ctr, p, q], 1))
            owner.append(np.stack([np.full(blk.size, k), bi[blk], bj[blk]], 1))
        return tris, owner


def _bottomup(sm: _Samples, max_error: float) -> list[np.ndarray]:
    """Quadtrees of all faces, split until the measured error of every block meets the bound.

    Each face's border vertices are the union of both faces' leaf corners along that cube edge,
    so the two sides of an edge use the same vertices (no crack) without keeping every sample.
    """
    s, n = sm.size, sm.size * sm.size
    faces = [k for k in range(6) if sm.present[k]]
    trees = {k: _FaceQuadtree(sm, k, max_error / sm.scale) for k in faces}
    border = _border_mask(s)
    tris = [np.zeros((0, 3), np.int64) for _ in range(6)]
    while True:
        corners = {k: trees[k].corners() for k in faces}
        shared = np.zeros(6 * n, dtype=bool)
        for k in faces:
            shared[sm.canon[k][corners[k] & border]] = True
        split = False
        for k in faces:
            vert = corners[k] | (border & shared[sm.canon[k]])
            tri, owner = trees[k].triangles(vert)
            tris[k] = tri
            kept = np.flatnonzero(~_dropped(sm, k, tri))
            ev = _evaluate(sm, k, tri[kept])
            # A fan interpolates differently from the two-triangle fit that admitted its block.
            bad = np.nan_to_num(ev.err, nan=0.0) > max_error
            if not bad.any():
                continue
            blocks = owner[kept[ev.owner[bad]]]
            blocks = np.unique(blocks[blocks[:, 0] > 0], axis=0)
            for lvl in np.unique(blocks[:, 0]):
                sel = blocks[blocks[:, 0] == lvl]
                trees[k].split(int(lvl), sel[:, 1], sel[:, 2])
                split = True
        if not split:
            return tris


def _kept_count(sm: _Samples, tris: list[np.ndarray]) -> int:
    return sum(int((~_dropped(sm, k, t)).sum()) for k, t in enumerate(tris))


def _bottomup_budget(sm: _Samples, tris: list[np.ndarray], max_error: float,
                     max_triangles: int) -> list[np.ndarray]:
    """Coarsen a bottom-up mesh to at most ``max_triangles`` by raising its bound (bisection)."""
    if _kept_count(sm, tris) <= max_triangles:
        return tris
    # With this bound every block without a discontinuity passes: the coarsest quadtree.
    hi = 2.0 * sm.scale * float(sm.inv.max())
    coarsest = _bottomup(sm, hi)
    floor = _kept_count(sm, coarsest)
    if floor > max_triangles:
        raise InputError(f"max_triangles={max_triangles} is below the {floor} triangles the node's "
                         "silhouettes and seams need with method='bottomup'; allow at least that many")
    lo, best = max_error, coarsest
    for _ in range(12):
        mid = float(np.sqrt(lo * hi))
        cand = _bottomup(sm, mid)
        if _kept_count(sm, cand) <= max_triangles:
            hi, best = mid, cand
        else:
            lo = mid
    return best


# ---------------------------------------------------------------------------------------------
# topdown

def _seed_samples(sm: _Samples, face: int) -> np.ndarray:
    """Starting vertices of one face: a coarse grid of samples that includes the face corners,
    and both sides of every discontinuity (depth jumps and hit/background boundaries), as a
    bool (s, s) mask."""
    s = sm.size
    seed = np.zeros((s, s), dtype=bool)
    g = max(2, (s - 1) // 2)
    grid = np.r_[np.arange(0, s, g), s - 1]
    seed[np.ix_(grid, grid)] = True
    flat = seed.reshape(-1)
    geo = sm.geometry[face].reshape(-1)
    for j, (step, ok) in enumerate(zip(_pair_steps(s), _pair_valid(s))):
        p = np.flatnonzero(sm.breaks[face, j] | (ok & (geo != np.roll(geo, -step))))
        flat[p] = True
        flat[p + step] = True
    return seed


def _delaunay(s: int, vertex: np.ndarray):
    """Image-space Delaunay triangulation of the marked samples: (scipy Delaunay, flat vertex ids)."""
    from scipy.spatial import Delaunay

    ids = np.flatnonzero(vertex)
    rc = np.stack(np.divmod(ids, s), axis=1).astype(np.float64)
    return Delaunay(rc), ids


def _worst_per_triangle(sm: _Samples, k: int, vertex: np.ndarray, max_error: float,
                        all_rc: np.ndarray) -> tuple[tuple | None, int]:
    """Face ``k``'s worst sample above ``max_error`` in each triangle of its Delaunay mesh over
    ``vertex`` as (errors, faces, samples), or None; and the number of triangles kept."""
    dt, ids = _delaunay(sm.size, vertex)
    tri = ids[dt.simplices]
    kept = ~_dropped(sm, k, tri)
    ev = _evaluate(sm, k, tri[kept])
    hit_own = sm.inv_stored[k].reshape(-1) > 0
    # Hit samples under a dropped triangle have no surface yet: they come first.
    err = np.where(hit_own, np.nan_to_num(ev.err.reshape(-1), nan=np.inf), 0.0)
    err[vertex] = 0.0
    bad = np.flatnonzero(err > max_error)
    if bad.size == 0:
        return None, int(kept.sum())
    simplex = dt.find_simplex(all_rc[bad])
    order = np.argsort(-err[bad], kind="stable")
    _, first = np.unique(simplex[order], return_index=True)
    pick = bad[order[first]]
    return (err[pick], np.full(pick.size, k), pick), int(kept.sum())


def _topdown(sm: _Samples, max_error: float, max_triangles: int | None) -> list[np.ndarray]:
    s = sm.size
    faces = [k for k in range(6) if sm.present[k]]
    vertex = np.zeros((6, s * s), dtype=bool)
    for k in faces:
        vertex[k] = _seed_samples(sm, k).reshape(-1)
    # A border sample is a vertex on every face that holds it, or the seam would crack.
    border = np.flatnonzero(np.broadcast_to(_border_mask(s), (6, s, s)))
    border_canon = sm.canon.reshape(-1)[border]

    def share(vertex: np.ndarray) -> None:
        flat = vertex.reshape(-1)
        on = np.unique(border_canon[flat[border]])
        flat[border[np.isin(border_canon, on)]] = True

    share(vertex)
    all_rc = np.stack(np.divmod(np.arange(s * s), s), axis=1).astype(np.float64)
    while True:
        cands, total = [], 0
        for k in faces:
            worst, kept = _worst_per_triangle(sm, k, vertex[k], max_error, all_rc)
            total += kept
            if worst is not None:
                cands.append(worst)
        if not cands:
            break
        e = np.concatenate([c[0] for c in cands])
        f = np.concatenate([c[1] for c in cands])
        p = np.concatenate([c[2] for c in cands])
        if max_triangles is not None:
            if total > max_triangles:
                raise InputError(f"max_triangles={max_triangles} is below the {total} triangles the "
                                 "node's borders and silhouettes need; allow at least that many")
            # Each sample inserted inside a triangle adds two triangles.
            room = (max_triangles - total) // 2
            if room <= 0:
                break
            best = np.argsort(-e, kind="stable")[:room]
            f, p = f[best], p[best]
        vertex[f, p] = True
        share(vertex)
    out = []
    for k in range(6):
        if not sm.present[k]:
            out.append(np.zeros((0, 3), np.int64))
            continue
        dt, ids = _delaunay(s, vertex[k])
        out.append(ids[dt.simplices].astype(np.int64))
    return out


# ---------------------------------------------------------------------------------------------
# collapse

COLLAPSE_BOUND_FRACTION = 0.8
"""``collapse`` keeps its own bound at this fraction of ``max_error`` (seed and collapses): spending
the whole budget everywhere costs image quality for few triangles."""

COLLAPSE_EDGE_FRACTION = 0.02
"""...and at this fraction of that for triangles with a corner at an end of a discontinuous pair (the
surface at a silhouette, and the tears): the image is sensitive to depth there. On spheres/short at
max_error 0.5 (best strategy; bottomup 29.34 dB): 0.02 gives 29.2 dB with 2223 triangles on node 0,
0.1 28.9 dB with 1743, 1 27.4 dB with 1297 (topdown: 28.30 dB, 2634)."""

COLLAPSE_MIN_ANGLE_DEG = 12
"""``collapse`` makes no triangle thinner than this (unless the ones it replaces were): long
slivers interpolate colour and depth along their length and reproject badly."""


def _cube_edge_code(s: int) -> np.ndarray:
    """Per sample: -1 off the cube's edges, -2 at a cube corner, else an id of its cube edge (the
    same on every face holding it), int64 (6, s, s)."""
    d = _integer_directions(s)
    on = np.abs(d) == s - 1
    code = (on * (1 + (d > 0)) * np.array([1, 3, 9])).sum(axis=-1)
    count = on.sum(axis=-1)
    return np.where(count == 3, -2, np.where(count == 2, code, -1)).astype(np.int64)


def _collapse(sm: _Samples, max_error: float) -> list[np.ndarray]:
    """The bottom-up quadtree at the collapse bound, simplified by greedy edge collapse
    (`ibr.simplify.collapse`)."""
    from ibr.simplify import collapse

    bound = COLLAPSE_BOUND_FRACTION * max_error
    seed = [t[~_dropped(sm, k, t)] for k, t in enumerate(_bottomup(sm, bound))]
    return collapse(size=sm.size, canon=sm.canon, present=sm.present, seed=seed, inv_px=sm.inv * sm.scale,
                    stored_px=sm.inv_stored * sm.scale, geometry=sm.geometry, breaks=sm.breaks,
                    corner_code=_cube_edge_code(sm.size), bound_px=bound,
                    edge_frac=COLLAPSE_EDGE_FRACTION, min_angle_deg=COLLAPSE_MIN_ANGLE_DEG)


# ---------------------------------------------------------------------------------------------

def triangulate(node: Node, *, method: str = DEFAULT_METHOD, max_error: float = 0.5,
                max_triangles: int | None = None) -> Mesh:
    """Triangulate a node's six depth maps into one crack-free mesh.

    Parameters
    ----------
    node : the cube map with planar depth.
    method : one of `METHODS`: ``"bottomup"`` (quadtree merge), ``"topdown"`` (the paper's greedy
        Delaunay refinement), ``"grid"`` (every sample a vertex) or ``"collapse"`` (the quadtree
        simplified by greedy edge collapse: fewest triangles; no ``max_triangles``).
    max_error : bound on the reprojection error in face pixels for the reference baseline (see the
        module docstring), > 0. ``grid`` ignores it (its error is zero but for seam sharing).
    max_triangles : optional triangle budget (tears included). ``topdown`` stops refining and
        ``bottomup`` coarsens to meet it; the error it achieved is in ``mesh.stats``. InputError if
        the node's borders and silhouettes alone need more.

    Returns
    -------
    Mesh with vertices relative to the node centre and its measured error in ``mesh.stats``.
    """
    if method not in METHODS:
        raise InputError(f"unknown triangulation method {method!r}; use one of {', '.join(METHODS)}")
    if not (isinstance(max_error, (int, float)) and np.isfinite(max_error) and max_error > 0):
        raise InputError(f"max_error must be a finite number of pixels > 0 (e.g. 0.5), got {max_error!r}")
    if max_triangles is not None and (isinstance(max_triangles, bool) or not isinstance(max_triangles, int)
                                      or max_triangles < 2):
        raise InputError(f"max_triangles must be None or an integer >= 2, got {max_triangles!r}")
    if node.size < 2:
        raise InputError(f"cannot triangulate a node with {node.size}-pixel faces; render at least 2x2 per face")
    t0 = time.perf_counter()
    sm = _samples(node)
    if method == "grid":
        mesh = _assemble(node, sm, _grid(sm), method=method, max_error=max_error, t0=t0)
        if max_triangles is not None and mesh.num_triangles > max_triangles:
            raise InputError(f"max_triangles={max_triangles} is below the {mesh.num_triangles} triangles "
                             "of this grid mesh; use method='bottomup' or 'topdown' for a budget")
        return mesh
    if method == "collapse":
        if max_triangles is not None:
            raise InputError("method='collapse' takes no max_triangles; use 'bottomup' or 'topdown' for a budget")
        return _assemble(node, sm, _collapse(sm, max_error), method=method, max_error=max_error, t0=t0)
    if method == "bottomup":
        tris = _bottomup(sm, max_error)
        if max_triangles is not None:
            tris = _bottomup_budget(sm, tris, max_error, max_triangles)
    else:
        tris = _topdown(sm, max_error, max_triangles)
    return _assemble(node, sm, tris, method=method, max_error=max_error, t0=t0)
