"""The triangulation methods and `triangulate`, which runs one of them on a node (`ibr.triangulation`)."""
from __future__ import annotations

import time

import numpy as np

from ibr.mesh import Mesh
from ibr.node import Node
from ibr.errors import InputError
from ibr.triangulation import DEFAULT_METHOD, METHODS
from ibr.triangulation.collapse import collapse_method
from ibr.triangulation.delaunay import _topdown
from ibr.triangulation.grid import _grid
from ibr.triangulation.quadtree import _bottomup, _bottomup_budget
from ibr.triangulation.samples import _assemble, _samples



def triangulate(node: Node, *, method: str = DEFAULT_METHOD, max_error: float = 0.5,
                max_triangles: int | None = None) -> Mesh:
    """Triangulate a node's six depth maps into one crack-free mesh.

    Parameters
    ----------
    node : the cube map with planar depth.
    method : one of `METHODS`: ``"bottomup"`` (quadtree merge), ``"topdown"`` (the paper's greedy
        Delaunay refinement), ``"grid"`` (every sample a vertex) or ``"collapse"`` (the quadtree
        simplified by greedy edge collapse: fewest triangles; no ``max_triangles``).
    max_error : bound on the reprojection error in face pixels for the reference baseline (see
        `ibr.triangulation`), > 0. ``grid`` ignores it (its error is zero but for seam sharing).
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
        return _assemble(node, sm, collapse_method(sm, max_error), method=method, max_error=max_error, t0=t0)
    if method == "bottomup":
        tris = _bottomup(sm, max_error)
        if max_triangles is not None:
            tris = _bottomup_budget(sm, tris, max_error, max_triangles)
    else:
        tris = _topdown(sm, max_error, max_triangles)
    return _assemble(node, sm, tris, method=method, max_error=max_error, t0=t0)
