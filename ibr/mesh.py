"""The triangulated form of a node: what reprojection draws."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MeshStats:
    """How a mesh was made and how far it is from the depth map it approximates."""

    method: str
    """Triangulation method name (``topdown``, ``bottomup``, ``grid``)."""
    max_error: float
    """The requested error bound, in the unit of ``error_unit``."""
    error_unit: str
    """Unit of the bounds and measured errors (``px``: reprojection error in pixels)."""
    measured_max: float
    """Largest measured error over all hit samples, in ``error_unit``."""
    measured_mean: float
    """Mean measured error over all hit samples, in ``error_unit``."""
    triangles: int
    """Number of triangles, tear triangles included."""
    tear_triangles: int
    """Number of triangles that span a depth discontinuity."""
    seconds: float
    """Wall time the triangulation took."""
    uncovered: int = 0
    """Geometry (hit or skirt) samples no kept triangle of their face covers (every triangle around
    them there touches pure background)."""


@dataclass(frozen=True, eq=False)
class Mesh:
    """A node's cube map as triangles; vertices are relative to the node centre (float32-safe)."""

    center: np.ndarray
    """Node centre in world units, float64 (3,); add it to vertices for world positions."""
    vertices: np.ndarray
    """Vertex positions relative to ``center``, float32 (V, 3); their direction is the texture lookup."""
    colors: np.ndarray
    """Vertex colours (the node's sample at each vertex), float32 (V, 3), for tear filling."""
    triangles: np.ndarray
    """Vertex indices, int32 (T, 3), grouped by face (winding free: nothing is back-face culled)."""
    face_offsets: np.ndarray
    """Triangles of face k are ``triangles[face_offsets[k]:face_offsets[k+1]]``, int64 (7,)."""
    tear: np.ndarray
    """True for triangles that span a depth discontinuity (not real geometry), bool (T,)."""
    quality: np.ndarray
    """The paper's static quality |N.V| from the node centre, float32 (T,), in [0, 1]."""
    face_depth_max: np.ndarray
    """Largest planar depth of any vertex of each face (0 for empty faces), float64 (6,), for culling."""
    stats: MeshStats
    """How the mesh was made and its measured error."""
    skirt: np.ndarray | None = None
    """True for triangles with a skirt vertex (`ibr.triangulate.skirt_samples`: a background sample
    next to a silhouette, made geometry), bool (T,); None means none. Such a triangle may reach past
    the silhouette by up to a sample, so merging lets a nearer node's background outrank it."""

    def __post_init__(self) -> None:
        n = int(np.asarray(self.triangles).shape[0])
        skirt = np.zeros(n, dtype=bool) if self.skirt is None else np.asarray(self.skirt, dtype=bool)
        if skirt.shape != (n,):
            raise ValueError(f"mesh skirt must have one flag per triangle ({n}), got shape {skirt.shape}")
        object.__setattr__(self, "skirt", skirt)

    @property
    def num_triangles(self) -> int:
        """Number of triangles, tear triangles included."""
        return int(self.triangles.shape[0])
