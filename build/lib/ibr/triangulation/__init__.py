"""Image-space triangulation of a node's cube map (paper sections 4.2, 4.4 and 7).

Four methods turn the six depth maps of a `Node` into one `Mesh`:

- ``grid``: every sample is a vertex, two triangles per 2x2 quad (split along the diagonal with
  the smaller depth difference): the quality and cost ceiling.
- ``bottomup`` (paper section 7): a quadtree per face, built from the full sample grid upwards;
  a block is drawn whole when none of its cells holds a discontinuity or background and the two
  triangles through its corners predict every sample inside it within the bound (tested in 1/Z).
  A leaf with extra vertices on its boundary (finer neighbours, seam vertices) is drawn as a fan
  from its centre sample, so there are no T-junctions; leaves whose measured error still exceeds
  the bound are split until none does. Face sizes that are not 2^k + 1 are handled by clipping
  the last block row and column.
- ``topdown`` (paper section 4.2): greedy insertion into an image-space Delaunay triangulation
  (scipy.spatial.Delaunay) per face, seeded with a coarse grid of samples (face corners included) and both sides of every
  discontinuity; each round inserts, per triangle, its worst sample above the bound (hit
  samples under a dropped triangle first) until every sample is within the bound.
- ``collapse``: a true bottom-up simplification (`ibr.triangulation.collapse`): the ``bottomup`` quadtree at
  ``COLLAPSE_BOUND_FRACTION`` of the bound, then greedy half-edge collapses over all six faces as
  one mesh (smallest resulting error first) while every sample of the new triangles stays within
  that bound (exact integer rasterization), triangles at a silhouette within
  ``COLLAPSE_EDGE_FRACTION`` of it; border vertices move along their cube edge only, face corners
  stay, the boundary against the background only grows over geometry samples, tears stay covered,
  nothing flips and no new triangle is thinner than ``COLLAPSE_MIN_ANGLE_DEG``. Jitted with numba
  (compiled once per machine and cached).

With ``max_triangles``, ``topdown`` stops inserting (worst samples first) at the budget and
``bottomup`` raises its bound by bisection until the mesh fits; both report the error reached.

Error unit (``max_error`` and the measured errors in `ibr.mesh.MeshStats`), pixels: a viewer
translated from the node centre by the reference baseline ``b`` parallel to a face's image plane
sees a point at planar depth ``Z`` move by ``f * b / Z`` face pixels, with ``f = (s - 1) / 2``
pixels per unit tangent. A mesh that puts a sample at ``Z_mesh`` instead of ``Z`` therefore
misplaces it by ``f * b * |1/Z_mesh - 1/Z|`` pixels: that is the error. The baseline is
``b = tol.reprojection_baseline_rel * Z_med``, ``Z_med`` the median planar depth of the node's hit
samples, so the unit does not depend on the scene's scale. Because the error is uniform in
inverse depth it samples far surfaces sparsely, as the paper asks. ``Z_mesh`` is where the sample
ray meets the sample's (planar 3D) triangle, i.e. barycentric interpolation of ``1/Z`` over the
triangle in image space (exact: ``1/Z`` is affine in image space over a 3D plane).

Seams and tears:

- Neighbouring faces share their border samples (OpenEXR's edge-to-edge layout): such a sample
  is ONE vertex of the mesh, with the depth, hit flag, normal and colour of the lowest-index face
  that holds data for it. Every method puts the same border samples on both faces of a cube
  edge (``grid``: all; ``bottomup``: the union of both faces' leaf corners on it; ``topdown``: a
  border sample inserted on one face is inserted on every face holding it; ``collapse``: a border
  vertex is one vertex of both faces and moves along the edge on both at once), so both sides of
  an edge have the same segments and no crack opens along a cube edge or at a cube corner.
- Silhouettes against the background: a background sample next to a hit (8-neighbourhood) is a
  skirt sample (`skirt_samples`). Its colour is the silhouette's pixel-area mix, so it becomes
  geometry at the planar depth (and with the normal) of its nearest hit neighbour: triangles
  reach the last background sample that holds any of the surface's colour, and that colour
  moves with the surface. Triangles with a skirt vertex are marked (``Mesh.skirt``).
  A triangle with a pure background vertex (no hit neighbour) is dropped (the background has
  no depth to place it at); reprojection draws the pure background by direction.
- A neighbour pair of geometry samples (hit or skirt, 8-neighbourhood) is a discontinuity when its inverse depths
  differ by more than ``tol.discontinuity_rel`` of the nearer and the tangent planes from the
  node's normals do not explain the jump (see `_discontinuous`: a grazing wall or a crease has
  big jumps that its planes predict; a silhouette does not). A triangle is a tear
  (``Mesh.tear``: gap fill, not geometry) when it covers both samples of such a pair.

Errors are measured at skirt samples as at hits (against their assigned depth), so the
simplifying methods keep them covered. A geometry sample that no kept triangle covers is counted
in ``MeshStats.uncovered`` (per face copy) and left out of the measured error; with the skirt
every hit sample has geometry all round, so only a skirt sample can be (a border sample whose
hit neighbours all lie on the other face).
"""
from ibr.lazy import attach

METHODS = ("topdown", "bottomup", "grid", "collapse")
"""The triangulation methods `triangulate` accepts."""

DEFAULT_METHOD = "bottomup"
"""The method `triangulate` uses unless told (and every command that triangulates)."""

__getattr__, __dir__, _lazy = attach(__name__, {
    "ERROR_UNIT": "samples:ERROR_UNIT", "canonical_index": "samples:canonical_index",
    "reprojection_scale": "samples:reprojection_scale", "skirt_samples": "samples:skirt_samples",
    "triangulate": "methods:triangulate",
})
__all__ = sorted([*_lazy, "DEFAULT_METHOD", "METHODS"])
