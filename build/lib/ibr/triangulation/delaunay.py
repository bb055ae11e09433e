"""``topdown``: the paper's greedy insertion into an image-space Delaunay triangulation
(`ibr.triangulation`)."""
from __future__ import annotations


import numpy as np

from ibr.errors import InputError
from ibr.triangulation.samples import _Samples, _border_mask, _dropped, _evaluate, _pair_steps, _pair_valid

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


