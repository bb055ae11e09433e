"""A node's samples as every triangulation method sees them: canonical (shared border) samples,
skirts, discontinuities, the reprojection-error scale, exact rasterization of a triangle's samples and
assembly of per-face triangles into a `Mesh` (`ibr.triangulation`)."""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ibr.cubemap import AXIS, RIGHT, UP
from ibr.mesh import Mesh, MeshStats
from ibr.node import Node
from ibr.tolerances import tol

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


