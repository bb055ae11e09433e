"""Which nodes a view uses and the working set that keeps them uploaded (paper sections 6 and 7); their
per-node weights are the strategy's (`ibr.strategies.Strategy.node_weights`)."""
from __future__ import annotations

from collections import OrderedDict
from typing import Sequence

import moderngl
import numpy as np

from ibr.errors import InputError
from ibr.mesh import Mesh
from ibr.node import Node
from ibr.reproject import GpuNode


def nearest_nodes(centers: np.ndarray, eye, k: int) -> np.ndarray:
    """Indices of the ``k`` node centres nearest ``eye``, nearest first (ties: lower index first)."""
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    if k < 1:
        raise InputError(f"need at least one node per view, got k={k}")
    d = np.linalg.norm(c - np.asarray(eye, dtype=np.float64), axis=1)
    return np.lexsort((np.arange(len(d)), d))[: min(k, len(d))]


class WorkingSet:
    """GL-side meshes and textures of the nodes in use; a node is uploaded only when it enters.

    Parameters
    ----------
    ctx : moderngl.Context
        The context (`ibr.gl.get_context`).
    nodes, meshes : sequences of Node and Mesh
        All nodes of the scene and their triangulations, index-aligned.
    capacity : int
        Most nodes kept uploaded at once; the least recently used one leaves first.
    """

    def __init__(self, ctx: moderngl.Context, nodes: Sequence[Node], meshes: Sequence[Mesh], *,
                 capacity: int = 4) -> None:
        if len(nodes) != len(meshes) or not nodes:
            raise ValueError(f"need one mesh per node and at least one node, got {len(nodes)} nodes "
                             f"and {len(meshes)} meshes")
        if capacity < 1:
            raise ValueError(f"working-set capacity must be >= 1, got {capacity}")
        self.ctx = ctx
        self.nodes, self.meshes = list(nodes), list(meshes)
        self.centers = np.array([n.center for n in nodes])
        self.capacity = int(capacity)
        self.uploads = 0
        """Number of node uploads so far (a path that keeps its nodes uploads each once)."""
        self._live: OrderedDict[int, GpuNode] = OrderedDict()

    def reserve(self, k: int) -> None:
        """Hold at least ``k`` nodes from now on."""
        self.capacity = max(self.capacity, int(k))

    def acquire(self, indices: Sequence[int]) -> list[GpuNode]:
        """The uploaded nodes for ``indices`` (in that order), uploading only the ones missing."""
        indices = [int(i) for i in indices]
        if len(indices) > self.capacity:
            raise ValueError(f"a view asked for {len(indices)} nodes but the working set holds "
                             f"{self.capacity}; raise capacity")
        out = []
        for i in indices:
            g = self._live.pop(i, None)
            if g is None:
                while len(self._live) >= self.capacity:
                    _, old = self._live.popitem(last=False)
                    if int(old.node_id) in indices:  # never evict what this view needs
                        self._live[int(old.node_id)] = old
                        continue
                    old.release()
                g = GpuNode(self.ctx, self.meshes[i], self.nodes[i], node_id=i)
                self.uploads += 1
            self._live[i] = g
            out.append(g)
        return out

    def release(self) -> None:
        """Free every uploaded node."""
        for g in self._live.values():
            g.release()
        self._live.clear()

    def __enter__(self) -> "WorkingSet":
        return self

    def __exit__(self, *exc) -> None:
        self.release()
