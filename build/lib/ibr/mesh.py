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
    """True for triangles with a skirt vertex (`ibr.triangulation.skirt_samples`: a background sample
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


_ARRAYS = {"center": ("f8", (3,)), "vertices": ("f4", (None, 3)), "colors": ("f4", (None, 3)),
           "triangles": ("i4", (None, 3)), "face_offsets": ("i8", (7,)), "tear": ("b1", (None,)),
           "quality": ("f4", (None,)), "face_depth_max": ("f8", (6,)), "skirt": ("b1", (None,))}
"""Each array field of a `Mesh`: dtype and shape (None: the vertex or triangle count), as `mesh_arrays` keeps it."""
_STATS_TEXT = ("method", "error_unit")
_STATS_INT = ("triangles", "tear_triangles", "uncovered")
_STATS_FLOAT = ("max_error", "measured_max", "measured_mean", "seconds")


def mesh_arrays(mesh: Mesh) -> dict[str, np.ndarray]:
    """``mesh`` as named arrays (`mesh_from_arrays` makes it again), e.g. for ``numpy.savez``."""
    out = {name: np.ascontiguousarray(getattr(mesh, name), dtype=dtype) for name, (dtype, _) in _ARRAYS.items()}
    s = mesh.stats
    out.update({f"stats_{k}": np.array(str(getattr(s, k))) for k in _STATS_TEXT})
    out.update({f"stats_{k}": np.array(int(getattr(s, k)), dtype=np.int64) for k in _STATS_INT})
    out.update({f"stats_{k}": np.array(float(getattr(s, k)), dtype=np.float64) for k in _STATS_FLOAT})
    return out


def mesh_from_arrays(arrays) -> Mesh:
    """The `Mesh` of `mesh_arrays`' output, checked: ValueError naming the first array that is missing, of another
    type or shape, or inconsistent (a vertex index out of range, face offsets that do not split the triangles)."""
    got = {}
    for name, (dtype, shape) in _ARRAYS.items():
        if name not in arrays:
            raise ValueError(f"no array {name!r}")
        a = np.asarray(arrays[name])
        if a.dtype != np.dtype(dtype) or a.ndim != len(shape) or any(n is not None and n != m
                                                                   for n, m in zip(shape, a.shape)):
            raise ValueError(f"array {name!r} is {a.dtype}{list(a.shape)}, expected {np.dtype(dtype)}{list(shape)}")
        got[name] = a
    t, v = len(got["triangles"]), len(got["vertices"])
    if len(got["colors"]) != v or any(len(got[k]) != t for k in ("tear", "quality", "skirt")):
        raise ValueError("per-vertex or per-triangle arrays disagree in length")
    if t and (got["triangles"].min() < 0 or got["triangles"].max() >= v):
        raise ValueError(f"a triangle names a vertex outside 0..{v - 1}")
    off = got["face_offsets"]
    if off[0] != 0 or off[-1] != t or np.any(np.diff(off) < 0):
        raise ValueError("face offsets do not split the triangles into six runs")
    try:
        stats = MeshStats(**{k: str(arrays[f"stats_{k}"][()]) for k in _STATS_TEXT},
                          **{k: int(arrays[f"stats_{k}"][()]) for k in _STATS_INT},
                          **{k: float(arrays[f"stats_{k}"][()]) for k in _STATS_FLOAT})
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"stats unreadable ({e})") from None
    return Mesh(stats=stats, **got)
