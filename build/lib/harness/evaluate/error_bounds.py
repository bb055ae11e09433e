"""Triangulation bounds stated for the views a path takes, in view pixels.

`ibr.triangulation.triangulate` bounds a mesh's error in *node* pixels: the shift ``f * b * |1/Z_mesh - 1/Z|``
that a viewer translated by the reference baseline ``b`` sees on a face of ``f = (s - 1) / 2`` pixels per
unit tangent (``f * b`` is `ibr.triangulation.reprojection_scale`). So a node bound of ``e`` px allows an
inverse-depth error ``delta <= e / (f * b)`` at every sample. Along a path, the eye sits anywhere from the
node centre to past ``b``, and its pixels are not the face's, so ``e`` says little about what it sees.

`node_error_bounds` turns a bound ``eps`` in *view* pixels into each node's ``e``. A sample of direction
``d`` (major component +-1) and planar depth ``Z`` lies at ``P = C + Z d``; an inverse-depth error
``delta`` moves it along its own ray by ``dP = -Z^2 d delta`` (to first order). A view at eye ``E`` with
rotation ``R`` and focal length ``F = W / (2 tan(fov / 2))`` pixels sees ``q = R (P - E) = (x, y, z)`` at
``F (x, y) / z``, so the image shift per unit ``delta`` (the *gain*) is, with ``w = R d``::

    G = F Z^2 |(w_x z - x w_z, w_y z - y w_z)| / z^2.

(A wall facing the node, seen straight on from an eye moved by ``t`` parallel to it, has ``G = F t`` at
every point: the stereo disparity.) The worst case over the samples in a view's frustum and over the
frames that draw the node gives ``G_max``, and ``e = eps * f * b / G_max`` keeps every such shift within
``eps`` view pixels. Samples another surface hides from the eye still count (the depth map cannot tell),
which errs on the tight side. The frames that draw node ``k`` are those for which it is among the
``nodes_per_view`` nearest (`ibr.navigate.nearest_nodes`, as the synthesis picks them).

``e`` is clamped to ``[floor_px, ceiling_px]``: a view almost at the node centre sees no depth error
(``G -> 0``), yet silhouettes and shading still want a finite bound; and a sample almost at the eye
(``z -> 0``) would ask for an unbounded number of triangles.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ibr.camera import Camera
from ibr.cubemap import face_directions
from ibr.errors import InputError
from ibr.navigate import nearest_nodes
from ibr.node import Node
from ibr.triangulation import reprojection_scale

FLOOR_PX = 0.01
"""Smallest node-pixel bound `node_error_bounds` returns (a sample almost at the eye)."""
CEILING_PX = 2.0
"""Largest node-pixel bound it returns (views almost at the node centre; the bench's coarsest node bound)."""


@dataclass(frozen=True, eq=False)
class _Samples:
    """A node's hit samples on faces with data, as the gain needs them."""

    points: np.ndarray
    """Hit points relative to the node centre, ``Z d``, float64 (n, 3)."""
    directions: np.ndarray
    """Sample directions ``d`` (major component +-1), float64 (n, 3)."""
    depth_sq: np.ndarray
    """Planar depth squared ``Z^2``, float64 (n,)."""


def _samples(node: Node) -> _Samples:
    hit = node.hit & np.asarray(node.faces, dtype=bool)[:, None, None]
    d, depth = face_directions(node.size)[hit], node.depth[hit].astype(np.float64)
    return _Samples(points=d * depth[:, None], directions=d, depth_sq=depth ** 2)


def _gain(center: np.ndarray, samples: _Samples, camera: Camera) -> float:
    """`view_gain` of the node at ``center`` with hit ``samples``."""
    rot = np.stack(camera.basis())
    q = samples.points @ rot.T + rot @ (center - np.asarray(camera.eye))
    tx, ty = camera.tan_half
    z = q[:, 2]
    seen = (z > 0) & (np.abs(q[:, 0]) <= tx * z) & (np.abs(q[:, 1]) <= ty * z)
    if not seen.any():
        return 0.0
    q, z = q[seen], z[seen]
    w = samples.directions[seen] @ rot.T
    shift = np.hypot(w[:, 0] * z - q[:, 0] * w[:, 2], w[:, 1] * z - q[:, 1] * w[:, 2])
    focal = camera.width / (2.0 * tx)
    return float(focal * np.max(samples.depth_sq[seen] * shift / z ** 2))


def view_gain(node: Node, camera: Camera) -> float:
    """Largest view-pixel shift per unit of inverse-depth error over the node's hit samples in view.

    Parameters
    ----------
    node : Node
        The node whose depth map places the samples.
    camera : Camera
        The view.

    Returns
    -------
    float
        ``G_max`` of the module docstring, pixels per unit of ``1/Z``; 0 if no hit sample is in the
        view's frustum.
    """
    return _gain(np.asarray(node.center, dtype=np.float64), _samples(node), camera)


def node_error_bounds(nodes: Sequence[Node], cameras: Sequence[Camera], *, view_error_px: float,
                      nodes_per_view: int = 2, floor_px: float = FLOOR_PX,
                      ceiling_px: float = CEILING_PX) -> tuple[float, ...]:
    """Each node's triangulation bound, in node-centre pixels, that keeps its error within ``view_error_px``
    view pixels in every frame that draws it (see the module docstring).

    Parameters
    ----------
    nodes : sequence of Node
        Every node the path may draw, in the synthesizer's order.
    cameras : sequence of Camera
        The path's views.
    view_error_px : float
        The bound in view pixels, > 0.
    nodes_per_view : int
        How many of the nearest nodes a view draws (the largest any strategy of the run uses).
    floor_px, ceiling_px : float
        The range the node bounds are clamped to, 0 < floor_px <= ceiling_px.

    Returns
    -------
    tuple of float
        One ``max_error`` for `ibr.triangulation.triangulate` per node; ``ceiling_px`` for a node no view draws.
    """
    if not (np.isfinite(view_error_px) and view_error_px > 0):
        raise InputError(f"view_error_px must be a finite number of pixels > 0, got {view_error_px}")
    if not 0 < floor_px <= ceiling_px:
        raise InputError(f"need 0 < floor_px <= ceiling_px, got {floor_px} and {ceiling_px}")
    centers = np.array([n.center for n in nodes], dtype=np.float64).reshape(-1, 3)
    gain = np.zeros(len(nodes))
    samples: dict[int, _Samples] = {}  # built once, for the nodes some view draws
    for cam in cameras:
        for k in nearest_nodes(centers, cam.eye, nodes_per_view):
            if k not in samples:
                samples[k] = _samples(nodes[k])
            gain[k] = max(gain[k], _gain(centers[k], samples[k], cam))
    return tuple(float(ceiling_px) if g == 0 else
                 float(np.clip(view_error_px * reprojection_scale(n) / g, floor_px, ceiling_px))
                 for n, g in zip(nodes, gain))
