"""``grid``: every sample a vertex, two triangles per cell (`ibr.triangulation`)."""
from __future__ import annotations


import numpy as np

from ibr.triangulation.samples import _Samples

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


