"""Image-space greedy edge collapse of a node's mesh under the reprojection-error bound
(`ibr.triangulation`'s ``collapse`` method).

The six faces form one mesh over canonical samples (a shared border sample is one vertex), so a
collapse along a cube edge moves both faces' triangles at once and the two sides of an edge keep
the same segments. A half-edge collapse ``u -> v`` replaces ``u`` by its neighbour ``v`` in every
triangle around ``u``; it is taken greedily, smallest resulting error first, and only when:

- the topology stays a manifold (the link condition) and ``u`` is not a cube corner (a face corner);
- ``u`` on a cube edge moves along that edge only; ``u`` on the boundary of the geometry (next to
  background) moves along that boundary only, and only where the boundary is straight or concave
  there, so no covered geometry sample is uncovered; the grown region may cover no background
  sample and no other vertex;
- no new triangle flips or degenerates, or is thinner (smallest angle) than both ``min_angle_deg``
  and the thinnest triangle it replaces;
- every sample of every new triangle is within the bound (exact integer rasterization, the
  interpolation of `ibr.triangulation.samples._raster`; a tighter bound, ``edge_frac`` of it, for a triangle
  with a corner at an end of a discontinuous pair), every pair across a row or column that a
  replaced triangle covered is still covered by one triangle (tears stay tears), and a triangle
  covers an end of a discontinuous pair only if one of its corners is such an end.

The seed is any crack-free mesh without background vertices (`ibr.triangulation` uses its bottom-up
quadtree). Priorities start as a cheap lower bound (the error at ``u`` alone) and a vertex whose
star changed is queued again at its last exact error; a popped vertex is rasterized for its two
best targets (lazy greedy), so only collapses near the front of the queue are rasterized; a star
inside one plane of 1/Z (within float rounding) is bounded without rasterizing. Errors are in
pixels (`ibr.triangulation`'s unit) and compared after rounding to ``_KEY_QUANTUM``, so ties are
broken by vertex index rather than by the last bits that a scene's scale changes.
"""
from __future__ import annotations

import numpy as np

from ibr.jit import jit
from ibr.triangulation.quadtree import _bottomup
from ibr.triangulation.samples import _Samples, _dropped, _integer_directions

_KEY_QUANTUM = 1e-4
"""Priorities (px) are rounded to this before comparing: a tie is broken by vertex index, not by
the last bits of float arithmetic that a scene's scale changes (float32 depths of a scaled scene move
the errors far less than this)."""


@jit
def _loc(vfaces, vlocal, v, f):
    for i in range(3):
        if vfaces[v, i] == f:
            return vlocal[v, i]
    return -1


@jit
def _area2(r0, c0, r1, c1, r2, c2):
    return (r1 - r0) * (c2 - c0) - (c1 - c0) * (r2 - r0)


@jit
def _min_sin(r0, c0, r1, c1, r2, c2):
    """Sine of the smallest angle of a triangle (integer image coordinates)."""
    a2 = abs(_area2(r0, c0, r1, c1, r2, c2))
    l0 = np.hypot(r1 - r2, c1 - c2)
    l1 = np.hypot(r0 - r2, c0 - c2)
    l2 = np.hypot(r0 - r1, c0 - c1)
    # The smallest angle is opposite the shortest edge: sin = 2A / (product of the other two).
    if l0 <= l1 and l0 <= l2:
        return a2 / (l1 * l2)
    if l1 <= l2:
        return a2 / (l0 * l2)
    return a2 / (l0 * l1)


@jit
def _inside(r0, c0, r1, c1, r2, c2, r, c):
    """Whether sample (r, c) lies in the closed triangle (exact integer edge functions)."""
    area = _area2(r0, c0, r1, c1, r2, c2)
    if area == 0:
        return False
    l1 = (r - r0) * (c2 - c0) - (c - c0) * (r2 - r0)
    l2 = (r1 - r0) * (c - c0) - (c1 - c0) * (r - r0)
    l0 = area - l1 - l2
    if area > 0:
        return l0 >= 0 and l1 >= 0 and l2 >= 0
    return l0 <= 0 and l1 <= 0 and l2 <= 0


@jit
def _tri_coords(tris, tface, vfaces, vlocal, s, t, out):
    """Face-local (row, col) of triangle t's corners into out (3, 2); False if a corner has no copy."""
    f = tface[t]
    for i in range(3):
        p = _loc(vfaces, vlocal, tris[t, i], f)
        if p < 0:
            return False
        out[i, 0] = p // s
        out[i, 1] = p % s
    return True


@jit
def _span(r, r0, c0, r1, c1, r2, c2, area):
    """Columns (lo, hi) of row r inside the closed triangle (exact integer bounds; lo > hi: none).

    Each edge function is a*c + b in the row; keep the columns where all three have the triangle's
    sign, so a scan costs the triangle's area, not its bounding box."""
    sg = 1 if area > 0 else -1
    lo = min(c0, c1, c2)
    hi = max(c0, c1, c2)
    for ed in range(3):
        if ed == 0:  # l1 = (r - r0)(c2 - c0) - (c - c0)(r2 - r0)
            a, b = -(r2 - r0), (r - r0) * (c2 - c0) + c0 * (r2 - r0)
        elif ed == 1:  # l2 = (r1 - r0)(c - c0) - (c1 - c0)(r - r0)
            a, b = r1 - r0, -(r1 - r0) * c0 - (c1 - c0) * (r - r0)
        else:  # l0 = area - l1 - l2
            a = (r2 - r0) - (r1 - r0)
            b = area - ((r - r0) * (c2 - c0) + c0 * (r2 - r0)) + (r1 - r0) * c0 + (c1 - c0) * (r - r0)
        a *= sg
        b *= sg
        if a == 0:
            if b < 0:
                hi = lo - 1
        elif a > 0:  # c >= -b / a
            lo = max(lo, -(b // a))
        else:  # c <= b / -a
            hi = min(hi, b // (-a))
    return lo, hi


@jit
def _raster_check(s, n, f, rc, ids, skip, wv, ws, geo, cv, alive_v, bound, banded):
    """Largest error (px) over the samples of one triangle on face f with corners rc (3, 2) and
    vertex ids ``ids``; inf when it covers a background sample (``geo`` 0), a live vertex other than
    its own corners (and ``skip``, the vertex being removed), an end of a discontinuous pair
    (``geo`` 2) without being ``banded`` (a corner of its own is one), or exceeds ``bound``."""
    r0, c0, r1, c1, r2, c2 = rc[0, 0], rc[0, 1], rc[1, 0], rc[1, 1], rc[2, 0], rc[2, 1]
    area = _area2(r0, c0, r1, c1, r2, c2)
    base = f * n
    w0 = wv[base + r0 * s + c0]
    w1 = wv[base + r1 * s + c1]
    w2 = wv[base + r2 * s + c2]
    worst = 0.0
    for r in range(min(r0, r1, r2), max(r0, r1, r2) + 1):
        lo, hi = _span(r, r0, c0, r1, c1, r2, c2, area)
        for c in range(lo, hi + 1):
            l1 = (r - r0) * (c2 - c0) - (c - c0) * (r2 - r0)
            l2 = (r1 - r0) * (c - c0) - (c1 - c0) * (r - r0)
            l0 = area - l1 - l2
            p = base + r * s + c
            g = geo[p]
            if g == 0 or (g == 2 and not banded):
                return np.inf
            x = cv[p]
            if x >= 0 and alive_v[x] and x != skip and x != ids[0] and x != ids[1] and x != ids[2]:
                return np.inf
            if ws[p] > 0.0:
                e = abs((l0 * w0 + l1 * w1 + l2 * w2) / area - ws[p])
                if e > bound:
                    return np.inf
                if e > worst:
                    worst = e
    return worst


@jit
def _tear_pairs(s, n, f, rc, breaks, out, m, nj):
    """Append to out (k, 3: face, p, q) the discontinuous pairs the triangle covers, of the first
    ``nj`` neighbour directions (right, down, then the diagonals); returns the count."""
    r0, c0, r1, c1, r2, c2 = rc[0, 0], rc[0, 1], rc[1, 0], rc[1, 1], rc[2, 0], rc[2, 1]
    steps_r = (0, 1, 1, 1)
    steps_c = (1, 0, 1, -1)
    area = _area2(r0, c0, r1, c1, r2, c2)
    if area == 0:
        return m
    for r in range(min(r0, r1, r2), max(r0, r1, r2) + 1):
        lo, hi = _span(r, r0, c0, r1, c1, r2, c2, area)
        for c in range(lo, hi + 1):
            p = r * s + c
            for j in range(nj):
                if not breaks[(f * 4 + j) * n + p]:
                    continue
                rq, cq = r + steps_r[j], c + steps_c[j]
                if _inside(r0, c0, r1, c1, r2, c2, rq, cq):
                    if m < out.shape[0]:
                        out[m, 0] = f
                        out[m, 1] = p
                        out[m, 2] = rq * s + cq
                    m += 1
    return m


@jit
def _star(head, nxt, u, out):
    """Triangles around u into out; returns their count."""
    m = 0
    c = head[u]
    while c >= 0:
        if m == out.shape[0]:
            return m + 1  # more than the buffers hold: the caller leaves u alone
        out[m] = c // 3
        m += 1
        c = nxt[c]
    return m


@jit
def _neighbours(tris, star, m, u, nb, occ, mark, cnt, stamp):
    """Distinct neighbours of u over its star (nb) and how many star triangles hold each (occ);
    ``mark[x] == stamp[0]`` afterwards says x is one (vertex-sized scratch arrays: linear time)."""
    stamp[0] += 1
    st = stamp[0]
    k = 0
    for i in range(m):
        t = star[i]
        for j in range(3):
            x = tris[t, j]
            if x == u:
                continue
            if mark[x] != st:
                mark[x] = st
                cnt[x] = 0
                nb[k] = x
                k += 1
            cnt[x] += 1
    for q in range(k):
        occ[q] = cnt[nb[q]]
    return k


@jit
def _boundary_move_ok(u, m, k, s, tris, tface, tsign, vfaces, vlocal, vedge, bufs):
    """For u on the geometry's boundary (its ``m`` star triangles and ``k`` neighbours in ``bufs``): whether the
    boundary is straight or concave at u, so collapsing along it uncovers nothing, and u is not also on a cube
    edge that the boundary leaves."""
    star, nb, occ = bufs[0], bufs[1], bufs[2]
    a = -1
    b = -1
    # Orient the two boundary edges: a -> u -> b in their triangles' order.
    for i in range(m):
        t = star[i]
        for j in range(3):
            if tris[t, j] != u:
                continue
            nx, pv = tris[t, (j + 1) % 3], tris[t, (j + 2) % 3]
            for q in range(k):
                if occ[q] == 1 and nb[q] == nx:
                    b = nx
                if occ[q] == 1 and nb[q] == pv:
                    a = pv
    if a < 0 or b < 0:
        return False
    if vedge[u] >= 0 and (vedge[a] != vedge[u] or vedge[b] != vedge[u]):
        return False  # a cube-edge vertex that also borders the background stays
    # Face of the boundary triangles: u is not on a cube edge, or the edge is the mesh boundary.
    f = tface[star[0]]
    pa, pu, pb = _loc(vfaces, vlocal, a, f), _loc(vfaces, vlocal, u, f), _loc(vfaces, vlocal, b, f)
    if pa < 0 or pu < 0 or pb < 0:
        return False
    turn = _area2(pa // s, pa % s, pu // s, pu % s, pb // s, pb % s)
    if turn * tsign[star[0]] > 0:
        return False  # convex there: the collapse would uncover u
    return True


@jit
def _topology(u, v, s, tris, tface, tsign, head, nxt, vfaces, vlocal, vedge, bufs):
    """Whether collapsing u onto v keeps the mesh a manifold that covers what it covered: u's star (left in
    ``bufs``' star) and how many boundary edges u has (0 or 2); star size -1 if the collapse is not allowed."""
    star, nb, occ, nb2, occ2, star2, rc, pairs, mark, mark2, cnt, stamp = bufs
    m = _star(head, nxt, u, star)
    if m > star.shape[0] // 2:
        return -1, 0
    k = _neighbours(tris, star, m, u, nb, occ, mark, cnt, stamp)
    st_u = stamp[0]
    nbound = 0
    iv = -1
    for q in range(k):
        if occ[q] == 1:
            nbound += 1
        elif occ[q] != 2:
            return -1, 0
        if nb[q] == v:
            iv = q
    if iv < 0:
        return -1, 0
    if nbound != 0 and nbound != 2:
        return -1, 0
    if nbound == 2:
        if occ[iv] != 1:
            return -1, 0  # a boundary vertex moves along its boundary only
        if not _boundary_move_ok(u, m, k, s, tris, tface, tsign, vfaces, vlocal, vedge, bufs):
            return -1, 0
    # Link condition: u and v share exactly the neighbours of the triangles on edge uv.
    m2 = _star(head, nxt, v, star2)
    if m2 > star2.shape[0] // 2:
        return -1, 0
    k2 = _neighbours(tris, star2, m2, v, nb2, occ2, mark2, cnt, stamp)
    common = 0
    for q2 in range(k2):
        if mark[nb2[q2]] == st_u:
            common += 1
    if common != occ[iv]:
        return -1, 0
    return m, nbound


@jit
def _lower_bound(u, v, m, s, n, tris, tface, tsign, vfaces, vlocal, vbreak, wv, ws, min_sin, bufs):
    """The error at u's sample after collapsing u onto v (a lower bound of the exact one), with the cheap
    checks on the new triangles of u's star (``m`` of them in ``bufs``: orientation, slivers, u still
    covered); inf if they fail."""
    star, rc = bufs[0], bufs[6]
    old_min = 1.0
    new_min = 1.0
    lower = 0.0
    found = False
    for i in range(m):
        t = star[i]
        if not _tri_coords(tris, tface, vfaces, vlocal, s, t, rc):
            return np.inf
        old_min = min(old_min, _min_sin(rc[0, 0], rc[0, 1], rc[1, 0], rc[1, 1], rc[2, 0], rc[2, 1]))
        if tris[t, 0] == v or tris[t, 1] == v or tris[t, 2] == v:
            continue
        f = tface[t]
        ju = 0
        for j in range(3):
            if tris[t, j] == u:
                ju = j
        pv = _loc(vfaces, vlocal, v, f)
        if pv < 0:
            return np.inf
        ru, cu = rc[ju, 0], rc[ju, 1]
        rc[ju, 0], rc[ju, 1] = pv // s, pv % s
        area = _area2(rc[0, 0], rc[0, 1], rc[1, 0], rc[1, 1], rc[2, 0], rc[2, 1])
        if area == 0 or (area > 0) != (tsign[t] > 0):
            return np.inf
        band = True
        for j in range(3):
            band = band and vbreak[v if tris[t, j] == u else tris[t, j]]
        if not band:  # a tear band between two silhouette chains is thin by nature
            new_min = min(new_min, _min_sin(rc[0, 0], rc[0, 1], rc[1, 0], rc[1, 1], rc[2, 0], rc[2, 1]))
        if _inside(rc[0, 0], rc[0, 1], rc[1, 0], rc[1, 1], rc[2, 0], rc[2, 1], ru, cu):
            found = True
            p = f * n + ru * s + cu
            if ws[p] > 0.0:
                r0, c0, r1, c1, r2, c2 = rc[0, 0], rc[0, 1], rc[1, 0], rc[1, 1], rc[2, 0], rc[2, 1]
                l1 = (ru - r0) * (c2 - c0) - (cu - c0) * (r2 - r0)
                l2 = (r1 - r0) * (cu - c0) - (c1 - c0) * (ru - r0)
                l0 = area - l1 - l2
                base = f * n
                w = (l0 * wv[base + r0 * s + c0] + l1 * wv[base + r1 * s + c1]
                     + l2 * wv[base + r2 * s + c2]) / area
                lower = max(lower, abs(w - ws[p]))
    if not found:
        return np.inf  # u's sample would be left uncovered
    if new_min < min(min_sin, old_min):
        return np.inf
    return lower


@jit
def _plane_bound(m, s, n, tris, tface, ttear, terr, vfaces, vlocal, wv, bufs):
    """An upper bound of the collapse's error without rasterizing, for a star inside a plane of 1/Z (a wall, the
    ground; on each face its own affine function of the image coordinates): every vertex of the star within
    ``dev`` of the plane through the first star triangle on its face bounds the new error by the old one plus
    2 dev (both interpolants stay within dev of the plane); inf for a star with a tear."""
    star, rc = bufs[0], bufs[6]
    dev = 0.0
    old = 0.0
    for i in range(m):
        t = star[i]
        if ttear[t]:
            return np.inf
        old = max(old, terr[t])
        f = tface[t]
        t0 = t
        for i0 in range(i):
            if tface[star[i0]] == f:
                t0 = star[i0]
                break
        _tri_coords(tris, tface, vfaces, vlocal, s, t0, rc)
        r0, c0, r1, c1, r2, c2 = rc[0, 0], rc[0, 1], rc[1, 0], rc[1, 1], rc[2, 0], rc[2, 1]
        area = _area2(r0, c0, r1, c1, r2, c2)
        base = f * n
        w0, w1, w2 = wv[base + r0 * s + c0], wv[base + r1 * s + c1], wv[base + r2 * s + c2]
        for j in range(3):
            p = _loc(vfaces, vlocal, tris[t, j], f)
            r, c = p // s, p % s
            l1 = (r - r0) * (c2 - c0) - (c - c0) * (r2 - r0)
            l2 = (r1 - r0) * (c - c0) - (c1 - c0) * (r - r0)
            dev = max(dev, abs(((area - l1 - l2) * w0 + l1 * w1 + l2 * w2) / area - wv[base + p]))
    return old + 2.0 * dev


@jit
def _exact_error(u, v, m, s, n, tris, tface, ttear, vfaces, vlocal, vbreak, wv, ws, geo, cv, alive_v, breaks,
                 bound, edge_frac, bufs):
    """The largest error over every sample of the new triangles of u's star (exact rasterization), inf if one
    exceeds its bound or a discontinuous pair a replaced tear covered is no longer covered by one triangle."""
    star, rc, pairs = bufs[0], bufs[6], bufs[7]
    worst = 0.0
    ids = np.empty(3, np.int64)
    npairs = 0
    for i in range(m):
        t = star[i]
        if ttear[t]:
            _tri_coords(tris, tface, vfaces, vlocal, s, t, rc)
            # Pairs across a row or column stay covered by one triangle; a diagonal pair may not (the grid
            # itself covers only one diagonal of a cell), so chains of tears can be collapsed along.
            npairs = _tear_pairs(s, n, tface[t], rc, breaks, pairs, npairs, 2)
    if npairs > pairs.shape[0]:
        return np.inf
    covered = np.zeros(npairs, np.bool_)
    for i in range(m):
        t = star[i]
        if tris[t, 0] == v or tris[t, 1] == v or tris[t, 2] == v:
            continue
        f = tface[t]
        _tri_coords(tris, tface, vfaces, vlocal, s, t, rc)
        for j in range(3):
            ids[j] = tris[t, j]
            if ids[j] == u:
                ids[j] = v
                pv = _loc(vfaces, vlocal, v, f)
                rc[j, 0], rc[j, 1] = pv // s, pv % s
        banded = vbreak[ids[0]] or vbreak[ids[1]] or vbreak[ids[2]]
        e = _raster_check(s, n, f, rc, ids, u, wv, ws, geo, cv, alive_v, bound * edge_frac if banded else bound,
                          banded)
        if e == np.inf:
            return np.inf
        worst = max(worst, e)
        r0, c0, r1, c1, r2, c2 = rc[0, 0], rc[0, 1], rc[1, 0], rc[1, 1], rc[2, 0], rc[2, 1]
        for q in range(npairs):
            if (not covered[q] and pairs[q, 0] == f
                    and _inside(r0, c0, r1, c1, r2, c2, pairs[q, 1] // s, pairs[q, 1] % s)
                    and _inside(r0, c0, r1, c1, r2, c2, pairs[q, 2] // s, pairs[q, 2] % s)):
                covered[q] = True
    for q in range(npairs):
        if not covered[q]:
            return np.inf
    return worst


@jit
def _evaluate(u, v, exact, s, n, tris, tface, tsign, ttear, terr, head, nxt, alive_v, vfaces, vlocal,
              vedge, vcorner, vbreak, wv, ws, geo, cv, breaks, bound, edge_frac, min_sin, bufs):
    """Error (px) of collapsing u onto v: the error at u alone (``exact`` False, with the cheap
    checks) or the largest over every sample of the new triangles (with all checks); inf if the
    collapse is not allowed."""
    if vcorner[u]:
        return np.inf
    if vedge[u] >= 0 and vedge[v] != vedge[u]:
        return np.inf
    m, nbound = _topology(u, v, s, tris, tface, tsign, head, nxt, vfaces, vlocal, vedge, bufs)
    if m < 0:
        return np.inf
    lower = _lower_bound(u, v, m, s, n, tris, tface, tsign, vfaces, vlocal, vbreak, wv, ws, min_sin, bufs)
    if lower > bound:
        return np.inf
    if not exact:
        return lower
    if nbound == 0:
        plane = _plane_bound(m, s, n, tris, tface, ttear, terr, vfaces, vlocal, wv, bufs)
        if plane <= bound:
            return plane
    return _exact_error(u, v, m, s, n, tris, tface, ttear, vfaces, vlocal, vbreak, wv, ws, geo, cv, alive_v, breaks,
                        bound, edge_frac, bufs)


@jit
def _unlink(head, nxt, x, corner):
    c = head[x]
    prev = -1
    while c >= 0:
        if c == corner:
            if prev < 0:
                head[x] = nxt[c]
            else:
                nxt[prev] = nxt[c]
            return
        prev = c
        c = nxt[c]


@jit
def _key(err):
    return np.floor(err / _KEY_QUANTUM)


@jit
def _swap(hk, hu, hv, hver, a, b):
    """Exchange heap entries ``a`` and ``b`` of the parallel arrays."""
    hk[a], hk[b] = hk[b], hk[a]
    hu[a], hu[b] = hu[b], hu[a]
    hv[a], hv[b] = hv[b], hv[a]
    hver[a], hver[b] = hver[b], hver[a]


@jit
def _push(hk, hu, hv, hver, size, key, u, target, ver):
    """Binary min-heap on (key, u) in parallel arrays; returns the new size."""
    i = size
    hk[i], hu[i], hv[i], hver[i] = key, u, target, ver
    while i > 0:
        p = (i - 1) // 2
        if hk[p] < hk[i] or (hk[p] == hk[i] and hu[p] <= hu[i]):
            break
        _swap(hk, hu, hv, hver, p, i)
        i = p
    return size + 1


@jit
def _compact(hk, hu, hv, hver, size, alive_v, version):
    """Drop stale entries (their vertex removed or its star changed since); a sorted array is a heap."""
    keep = np.zeros(size, np.bool_)
    for i in range(size):
        keep[i] = alive_v[hu[i]] and hver[i] == version[hu[i]]
    idx = np.flatnonzero(keep)
    by_u = idx[np.argsort(hu[idx], kind="mergesort")]
    idx = by_u[np.argsort(hk[by_u], kind="mergesort")]
    k2, u2, v2, ver2 = hk[idx].copy(), hu[idx].copy(), hv[idx].copy(), hver[idx].copy()
    m = idx.size
    hk[:m], hu[:m], hv[:m], hver[:m] = k2, u2, v2, ver2
    return m


@jit
def _push_live(hk, hu, hv, hver, size, key, u, target, ver, alive_v, version):
    if size == hk.shape[0]:
        size = _compact(hk, hu, hv, hver, size, alive_v, version)
    return _push(hk, hu, hv, hver, size, key, u, target, ver)


@jit
def _pop(hk, hu, hv, hver, size):
    size -= 1
    hk[0], hu[0], hv[0], hver[0] = hk[size], hu[size], hv[size], hver[size]
    i = 0
    while True:
        lc = 2 * i + 1
        if lc >= size:
            break
        j = lc
        rc = lc + 1
        if rc < size and (hk[rc] < hk[lc] or (hk[rc] == hk[lc] and hu[rc] < hu[lc])):
            j = rc
        if hk[i] < hk[j] or (hk[i] == hk[j] and hu[i] <= hu[j]):
            break
        _swap(hk, hu, hv, hver, i, j)
        i = j
    return size


@jit
def _incidence(tris, V):
    """Each vertex's triangle corners as linked lists (``head`` per vertex, ``nxt`` per corner 3 t + j), and
    which vertices the triangles use."""
    T = tris.shape[0]
    head = np.full(V, -1, np.int64)
    nxt = np.full(3 * T, -1, np.int64)
    alive_v = np.zeros(V, np.bool_)
    for t in range(T):
        for j in range(3):
            x = tris[t, j]
            nxt[3 * t + j] = head[x]
            head[x] = 3 * t + j
            alive_v[x] = True
    return head, nxt, alive_v


@jit
def _triangle_state(s, tris, tface, vfaces, vlocal, vbreak, wv, ws, geo, cv, alive_v, rc):
    """Per seed triangle: ``ttear``, whether it has a corner at an end of a discontinuous pair, which every
    tear has (a superset of the tears: whose covered pairs a collapse must keep covered); ``terr``, an upper
    bound of its error (px), for stars inside a plane."""
    T = tris.shape[0]
    ttear = np.zeros(T, np.bool_)
    terr = np.zeros(T, np.float64)
    own = np.empty(3, np.int64)
    for t in range(T):
        if _tri_coords(tris, tface, vfaces, vlocal, s, t, rc):
            own[:] = tris[t]
            ttear[t] = vbreak[own[0]] or vbreak[own[1]] or vbreak[own[2]]
            terr[t] = _raster_check(s, s * s, tface[t], rc, own, -1, wv, ws, geo, cv, alive_v, np.inf, True)
    return ttear, terr


@jit
def _choose(u, s, tris, tface, tsign, ttear, terr, head, nxt, alive_v, vfaces, vlocal, vedge, vcorner, vbreak,
            wv, ws, geo, cv, breaks, bound, edge_frac, min_sin, bufs, lbs):
    """The best collapse of u: lower bounds for every neighbour, then the exact error of the two most promising
    (a vertex whose best two fail is blocked until its star changes); (error, target), target -1 if none."""
    n = s * s
    star, nb, occ, mark, cnt, stamp = bufs[0], bufs[1], bufs[2], bufs[8], bufs[10], bufs[11]
    m = _star(head, nxt, u, star)
    k = _neighbours(tris, star, m, u, nb, occ, mark, cnt, stamp)
    cand = nb[:k].copy()
    for q in range(k):
        lbs[q] = _evaluate(u, cand[q], False, s, n, tris, tface, tsign, ttear, terr, head, nxt, alive_v,
                           vfaces, vlocal, vedge, vcorner, vbreak, wv, ws, geo, cv, breaks, bound, edge_frac, min_sin,
                           bufs)
    order = np.argsort(lbs[:k])
    best = np.inf
    target = -1
    tried = 0
    for q in order:
        if lbs[q] == np.inf or _key(lbs[q]) >= _key(best) or tried == 2:
            break
        tried += 1
        e = _evaluate(u, cand[q], True, s, n, tris, tface, tsign, ttear, terr, head, nxt, alive_v, vfaces,
                      vlocal, vedge, vcorner, vbreak, wv, ws, geo, cv, breaks, bound, edge_frac, min_sin, bufs)
        if e < best:
            best = e
            target = cand[q]
    return best, target


@jit
def _perform(u, v, errv, tris, head, nxt, alive_t, alive_v, ttear, terr, vbreak, star, todo):
    """Collapse u onto v: drop the triangles on edge uv, move u's other corners to v (their error bound
    ``errv``); returns how many vertices (in ``todo``) had their star changed."""
    m = _star(head, nxt, u, star)
    nt = 0
    for i in range(m):
        t = star[i]
        has_v = tris[t, 0] == v or tris[t, 1] == v or tris[t, 2] == v
        for j in range(3):
            x = tris[t, j]
            if x != u:
                todo[nt] = x
                nt += 1
        if has_v:
            for j in range(3):
                _unlink(head, nxt, tris[t, j], 3 * t + j)
            alive_t[t] = False
            continue
        for j in range(3):
            if tris[t, j] == u:
                _unlink(head, nxt, u, 3 * t + j)
                tris[t, j] = v
                nxt[3 * t + j] = head[v]
                head[v] = 3 * t + j
        ttear[t] = vbreak[tris[t, 0]] or vbreak[tris[t, 1]] or vbreak[tris[t, 2]]
        terr[t] = errv  # the largest over the new triangles: an upper bound of this one's
    alive_v[u] = False
    head[u] = -1
    return nt


@jit
def _requeue(todo, nt, version, vcorner, prev, hk, hu, hv, hver, hsize, alive_v):
    """Give every vertex whose star changed (``todo``, once each) a new version and queue it at its last
    error; returns the heap's size."""
    for i in range(nt):
        w = todo[i]
        if version[w] < 0 or vcorner[w]:
            continue
        version[w] = -version[w] - 1  # mark seen (negative) for this round
    for i in range(nt):
        w = todo[i]
        if version[w] >= 0 or vcorner[w]:
            continue
        version[w] = -version[w]  # seen: -(old+1) -> old + 1
        # Queued at its last error, evaluated only when popped: a vertex whose star changes
        # again before then costs nothing more.
        hsize = _push_live(hk, hu, hv, hver, hsize, _key(prev[w]), w, -1, version[w], alive_v, version)
    return hsize


@jit
def _seed_queue(s, tris, tface, tsign, ttear, terr, head, nxt, alive_v, vfaces, vlocal, vedge, vcorner, vbreak,
                wv, ws, geo, cv, breaks, bound, edge_frac, min_sin, cap, bufs, prev, version, hk, hu, hv, hver):
    """Queue every vertex that has an allowed collapse at its best lower bound (``prev``); returns the heap's
    size."""
    n = s * s
    star, nb, occ, mark, cnt, stamp = bufs[0], bufs[1], bufs[2], bufs[8], bufs[10], bufs[11]
    hsize = 0
    for u in range(vfaces.shape[0]):
        if not alive_v[u] or vcorner[u]:
            continue
        m = _star(head, nxt, u, star)
        if m >= cap // 2:
            continue
        k = _neighbours(tris, star, m, u, nb, occ, mark, cnt, stamp)
        best = np.inf
        for q in range(k):
            e = _evaluate(u, nb[q], False, s, n, tris, tface, tsign, ttear, terr, head, nxt, alive_v, vfaces,
                          vlocal, vedge, vcorner, vbreak, wv, ws, geo, cv, breaks, bound, edge_frac, min_sin, bufs)
            best = min(best, e)
        if best < np.inf:
            prev[u] = best
            hsize = _push_live(hk, hu, hv, hver, hsize, _key(best), u, -1, 0, alive_v, version)
    return hsize


@jit
def _collapse_all(s, tris, tface, tsign, vfaces, vlocal, vedge, vcorner, vbreak, wv, ws, geo, cv, breaks,
                  bound, edge_frac, min_sin, cap):
    """Greedy collapses until none is allowed; returns which triangles remain (tris is updated)."""
    n = s * s
    V = vfaces.shape[0]
    head, nxt, alive_v = _incidence(tris, V)
    alive_t = np.ones(tris.shape[0], np.bool_)
    rc = np.empty((3, 2), np.int64)
    ttear, terr = _triangle_state(s, tris, tface, vfaces, vlocal, vbreak, wv, ws, geo, cv, alive_v, rc)
    bufs = (np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64),
            np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64), rc,
            np.empty((4 * cap, 3), np.int64),
            np.zeros(V, np.int64), np.zeros(V, np.int64), np.zeros(V, np.int64), np.zeros(1, np.int64))
    star = bufs[0]
    version = np.zeros(V, np.int64)
    hk = np.empty(8 * V + 16, np.float64)
    hu = np.empty(8 * V + 16, np.int64)
    hv = np.empty(8 * V + 16, np.int64)
    hver = np.empty(8 * V + 16, np.int64)
    lbs = np.empty(cap, np.float64)
    # Each vertex's error at its last exact evaluation (the bound if it was blocked): a changed star
    # is queued no earlier than that, so a vertex is rasterized again only when it is near the front.
    prev = np.zeros(V, np.float64)
    todo = np.empty(cap + 1, np.int64)
    hsize = _seed_queue(s, tris, tface, tsign, ttear, terr, head, nxt, alive_v, vfaces, vlocal, vedge, vcorner,
                        vbreak, wv, ws, geo, cv, breaks, bound, edge_frac, min_sin, cap, bufs, prev, version,
                        hk, hu, hv, hver)
    while hsize > 0:
        u, target, ver, key0 = hu[0], hv[0], hver[0], hk[0]
        hsize = _pop(hk, hu, hv, hver, hsize)
        if not alive_v[u] or ver != version[u]:
            continue
        m = _star(head, nxt, u, star)
        if m >= cap // 2:
            continue
        if target >= 0:
            # Made exact earlier with u's star unchanged; v's neighbours may have changed since.
            if _evaluate(u, target, False, s, n, tris, tface, tsign, ttear, terr, head, nxt, alive_v, vfaces,
                         vlocal, vedge, vcorner, vbreak, wv, ws, geo, cv, breaks, bound, edge_frac, min_sin, bufs) == np.inf:
                target = -1
        errv = (key0 + 1.0) * _KEY_QUANTUM  # an exact entry's key: an upper bound of its error
        if target < 0:
            best, target = _choose(u, s, tris, tface, tsign, ttear, terr, head, nxt, alive_v, vfaces, vlocal, vedge,
                                   vcorner, vbreak, wv, ws, geo, cv, breaks, bound, edge_frac, min_sin, bufs, lbs)
            prev[u] = min(best, bound)
            if target < 0:
                continue  # blocked until its star changes
            errv = best
            if hsize > 0 and _key(best) > hk[0]:
                hsize = _push_live(hk, hu, hv, hver, hsize, _key(best), u, target, version[u], alive_v, version)
                continue
        nt = _perform(u, target, errv, tris, head, nxt, alive_t, alive_v, ttear, terr, vbreak, star, todo)
        hsize = _requeue(todo, nt, version, vcorner, prev, hk, hu, hv, hver, hsize, alive_v)
    return alive_t


def collapse(*, size: int, canon: np.ndarray, present: np.ndarray, seed: list[np.ndarray],
             inv_px: np.ndarray, stored_px: np.ndarray, geometry: np.ndarray, breaks: np.ndarray,
             corner_code: np.ndarray, bound_px: float, edge_frac: float, min_angle_deg: float) -> list[np.ndarray]:
    """Simplify per-face seed triangles by greedy half-edge collapse.

    Parameters
    ----------
    size : face size s.
    canon : canonical global index of each sample, int64 (6, s, s) (`ibr.triangulation.samples._Samples`).
    present : which faces hold data, bool (6,).
    seed : per face, (T, 3) face-local sample indices of a crack-free mesh with no background vertex.
    inv_px, stored_px : canonical and stored inverse depth times the error scale (px), float64 (6, s, s).
    geometry : geometry (hit or skirt) samples, bool (6, s, s).
    breaks : discontinuous neighbour pairs, bool (6, 4, s*s).
    corner_code : per sample, -1 off the cube's edges, -2 at a cube corner, else an id of its cube
        edge, int64 (6, s, s).
    bound_px : error bound, px; ``edge_frac`` times it for a triangle with a corner at an end of a
        discontinuous pair (next to a silhouette). min_angle_deg : smallest angle a new triangle may have (unless the
        triangles it replaces were thinner).

    Returns
    -------
    Per face, (T, 3) face-local sample indices, the same orientation as the seed.
    """
    s, n = size, size * size
    glob = [canon.reshape(-1)[k * n + np.asarray(t, np.int64).reshape(-1, 3)] for k, t in enumerate(seed)]
    tface = np.concatenate([np.full(g.shape[0], k, np.int64) for k, g in enumerate(glob)])
    allg = np.concatenate(glob) if glob else np.zeros((0, 3), np.int64)
    if allg.shape[0] == 0:
        return [np.zeros((0, 3), np.int64) for _ in range(6)]
    used, tris = np.unique(allg, return_inverse=True)
    tris = tris.reshape(-1, 3).astype(np.int64)
    V = used.size
    # Every copy (face, local index) of each used canonical sample, on faces holding data.
    flat_canon = canon.reshape(-1)
    copies = np.flatnonzero(np.isin(flat_canon, used) & np.repeat(present, n))
    vid = np.searchsorted(used, flat_canon[copies])
    order = np.lexsort((copies, vid))
    vid, copies = vid[order], copies[order]
    slot = np.arange(vid.size) - np.searchsorted(vid, vid)
    vfaces = np.full((V, 3), -1, np.int64)
    vlocal = np.full((V, 3), -1, np.int64)
    vfaces[vid, slot], vlocal[vid, slot] = np.divmod(copies, n)
    cv = np.full(6 * n, -1, np.int64)
    cv[copies] = vid
    code = corner_code.reshape(-1)[used]
    vedge = np.where(code >= 0, code, -1).astype(np.int64)
    vcorner = code == -2
    # Orientation of each seed triangle in its face's image coordinates (the new ones keep it).
    rc = np.stack(np.divmod(np.concatenate([np.asarray(t, np.int64).reshape(-1, 3) for t in seed]), s), -1)
    tsign = np.sign((rc[:, 1, 0] - rc[:, 0, 0]) * (rc[:, 2, 1] - rc[:, 0, 1])
                    - (rc[:, 1, 1] - rc[:, 0, 1]) * (rc[:, 2, 0] - rc[:, 0, 0])).astype(np.int64)
    valence = np.bincount(tris.reshape(-1), minlength=V).max()
    cap = int(max(64, 4 * valence))
    # Ends of discontinuous pairs: the triangles between two such chains may be thin.
    pair_end = np.zeros(6 * n, bool)
    flat_breaks = np.asarray(breaks, bool).reshape(6, 4, n)
    for k in range(6):
        for j, step in enumerate((1, s, s + 1, s - 1)):
            p = np.flatnonzero(flat_breaks[k, j])
            pair_end[flat_canon[k * n + p]] = True
            pair_end[flat_canon[k * n + p + step]] = True
    vbreak = pair_end[used]
    alive = _collapse_all(s, tris, tface, tsign, vfaces, vlocal, vedge, vcorner, vbreak,
                          np.ascontiguousarray(inv_px, np.float64).reshape(-1),
                          np.ascontiguousarray(stored_px, np.float64).reshape(-1),
                          np.where(np.asarray(geometry, bool).reshape(-1), 1 + pair_end[flat_canon], 0).astype(np.int8),
                          cv, np.ascontiguousarray(breaks, np.bool_).reshape(-1),
                          float(bound_px), float(edge_frac), float(np.sin(np.radians(min_angle_deg))), cap)
    out = []
    for k in range(6):
        sel = np.flatnonzero(alive & (tface == k))
        t = tris[sel]
        # Each corner's copy on face k (a sample has one copy per face).
        out.append(np.where(vfaces[t] == k, vlocal[t], -1).max(axis=2))
    return out


# ---------------------------------------------------------------------------------------------
# the method


COLLAPSE_BOUND_FRACTION = 0.8
"""``collapse`` keeps its own bound at this fraction of ``max_error`` (seed and collapses): spending
the whole budget everywhere costs image quality for few triangles."""

COLLAPSE_EDGE_FRACTION = 0.02
"""...and at this fraction of that for triangles with a corner at an end of a discontinuous pair (the
surface at a silhouette, and the tears): the image is sensitive to depth there. On spheres/short at
max_error 0.5, larger fractions save triangles but lose PSNR, and this one stays close to bottomup's
PSNR with fewer triangles than topdown (``ibr-harness run spheres --path short --method collapse``
scores it; `benchmarks/triangulate_bench.py` counts triangles per method)."""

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


def collapse_method(sm: _Samples, max_error: float) -> list[np.ndarray]:
    """The bottom-up quadtree at the collapse bound, simplified by greedy edge collapse
    (`collapse`)."""
    bound = COLLAPSE_BOUND_FRACTION * max_error
    seed = [t[~_dropped(sm, k, t)] for k, t in enumerate(_bottomup(sm, bound))]
    return collapse(size=sm.size, canon=sm.canon, present=sm.present, seed=seed, inv_px=sm.inv * sm.scale,
                    stored_px=sm.inv_stored * sm.scale, geometry=sm.geometry, breaks=sm.breaks,
                    corner_code=_cube_edge_code(sm.size), bound_px=bound,
                    edge_frac=COLLAPSE_EDGE_FRACTION, min_angle_deg=COLLAPSE_MIN_ANGLE_DEG)


