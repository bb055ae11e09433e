"""The probe: tiny synthetic views a plugin's strategy renders when it loads (`ibr.strategies.load_plugin`).

A run calls a strategy's ``nodes`` and ``weights`` and runs its GLSL only once its ground truth is rendered, so a
plugin that fails there would fail late, after the costly work. The probe calls them all first, on the real GL
context, and holds its merged views to the GLSL contract (`ibr.strategies.check_merge`, which `ibr.merge`'s
synthesizer applies to every view of a plugin's strategy).

The scene is the near-cubic room of `ibr.analytic` with its sphere, seen by `MAX_NODES` nodes cast analytically
at a small face size (no renderer); the views look at the sphere from among the nodes (slots of real geometry at
several depths) and from one node's centre (where node weights give that node all), once with the default
options and once with every slot drawn (``nodes_per_view`` = `MAX_NODES`).
"""
from __future__ import annotations

from functools import lru_cache

import moderngl
import numpy as np

from ibr.analytic import CUBIC_HI, CUBIC_LO, CUBIC_SPHERE_C, CUBIC_SPHERE_R, Box, Sphere, cast_node, smooth_pattern
from ibr.camera import Camera
from ibr.gl import get_context
from ibr.merge import Synthesizer
from ibr.mesh import Mesh
from ibr.node import Node
from ibr.options import MAX_NODES, MergeOptions
from ibr.strategies import Strategy
from ibr.triangulation import triangulate

CENTRES = np.array([(-1.0, 0.0, -0.8), (0.8, 0.3, -1.1), (-0.6, 0.4, 0.3), (0.9, -0.2, 0.2)])
"""The probe's node centres, one per slot (`MAX_NODES`), around the sphere, in the frame of `CUBIC_LO` and
`CUBIC_SPHERE_C` (where the room's own node lies at the origin)."""
FACE_SIZE = 12
"""Samples per cube-face side of the probe's nodes: enough for a sphere with a silhouette, cheap to draw."""
VIEW_SIZE = (24, 16)
"""Width and height of the probe's views."""
OPTIONS = (MergeOptions(), MergeOptions(nodes_per_view=MAX_NODES))
"""The options the probe draws with: the defaults (what a run uses unless told), and every slot."""


@lru_cache(maxsize=1)
def probe_scene() -> tuple[tuple[Node, ...], tuple[Mesh, ...]]:
    """The probe's nodes and their meshes (made once per process)."""
    nodes = tuple(cast_node((Box(CUBIC_LO - c, CUBIC_HI - c), Sphere(CUBIC_SPHERE_C - c, CUBIC_SPHERE_R)), c,
                            FACE_SIZE, shade=smooth_pattern, relative=True) for c in CENTRES)
    return nodes, tuple(triangulate(n, method="grid") for n in nodes)


def probe(strategy: Strategy, ctx: moderngl.Context | None = None) -> None:
    """Render the probe's views with ``strategy``, a registered one.

    ``ctx``: the GL context (default `ibr.gl.get_context`). Raises `InputError` where its ``nodes`` or ``weights``
    fail or its merge is not finite; warns (`ibr.strategies.ContractWarning`) where its merge breaks the GLSL
    contract otherwise.
    """
    nodes, meshes = probe_scene()
    ctx = ctx or get_context()
    cameras = [Camera(tuple(eye), tuple(CUBIC_SPHERE_C - eye), (0.0, 1.0, 0.0), 90.0, *VIEW_SIZE)
               for eye in (CENTRES.mean(axis=0), CENTRES[0])]
    for options in OPTIONS:
        with Synthesizer(ctx, nodes, meshes, options=options) as syn:
            for camera in cameras:
                syn.render(camera, strategy.name)  # the synthesizer holds each view to the contract
