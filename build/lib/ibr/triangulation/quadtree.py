"""``bottomup``: a quadtree per face, merged from the full sample grid upwards (`ibr.triangulation`)."""
from __future__ import annotations


import numpy as np

from ibr.errors import InputError
from ibr.triangulation.grid import _cell_triangles
from ibr.triangulation.samples import _Samples, _border_mask, _dropped, _evaluate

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


