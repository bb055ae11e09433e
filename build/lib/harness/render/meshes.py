"""Triangulated nodes kept in the render cache: a warm run reads each node's mesh instead of triangulating it again.

The key covers everything the mesh depends on: the node's every array (`harness.render.cache.node_digest` and its
colour), the method and bound, and the code that makes it (a digest of the ``ibr`` package's sources, and numpy's
version), so an edit to the triangulation never reads a stale mesh. A read is checked as any cache entry is (key,
kind) and then as a mesh (`ibr.mesh.mesh_from_arrays`: types, shapes, indices in range); anything else is a miss
with one warning, and the mesh is made again. The stored ``MeshStats.seconds`` is the time the triangulation took
when it was made, as a cached frame keeps its render time.
"""
from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import numpy as np

import ibr
from harness.render.cache import Cache, cache_key, node_digest
from ibr.mesh import Mesh, mesh_arrays, mesh_from_arrays
from ibr.node import Node
from ibr.triangulation import triangulate

KIND = "mesh"
"""The entries' kind."""


@functools.cache
def sources_digest(root: Path) -> str:
    """sha256 of the Python sources under ``root``, each by its path relative to ``root`` (two modules of the
    same name in different folders are two files) and content, with numpy's version."""
    h = hashlib.sha256(np.__version__.encode())
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def mesh_key(node: Node, *, method: str, max_error: float) -> str:
    """The cache key of ``node``'s mesh by ``method`` at ``max_error``."""
    color = hashlib.sha256(np.ascontiguousarray(node.color, dtype=np.float32).tobytes()).hexdigest()
    return cache_key(kind=KIND, node=node_digest(node), color=color, size=node.size, method=method,
                     max_error=float(max_error), code=sources_digest(Path(ibr.__file__).parent))


def _defect(arrays: dict) -> str | None:
    try:
        mesh_from_arrays(arrays)
    except ValueError as e:
        return f"not a mesh ({e})"
    return None


def cached_triangulate(node: Node, *, method: str, max_error: float, cache: Cache) -> Mesh:
    """`ibr.triangulation.triangulate` (no triangle budget), from ``cache`` when it holds the mesh, else made and
    stored there."""
    key = mesh_key(node, method=method, max_error=max_error)
    arrays = cache.get_arrays(key, kind=KIND, check=_defect)
    if arrays is not None:
        return mesh_from_arrays(arrays)
    mesh = triangulate(node, method=method, max_error=max_error)
    cache.put_arrays(key, KIND, mesh_arrays(mesh))
    return mesh
