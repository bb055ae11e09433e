"""Nodes of different face sizes in one synthesis (``face_resolution = "auto"`` renders each node at its own)."""
from __future__ import annotations

import numpy as np
import pytest

from ibr.analytic import Box, Sphere, cast_node, ray_cast, smooth_pattern
from ibr.camera import Camera
from ibr.merge import Synthesizer
from ibr.triangulation import triangulate

LO, HI = np.array([-3.0, -2.0, -4.0]), np.array([3.0, 2.5, 4.0])
SCENE = (Box(LO, HI), Sphere((0.4, -0.5, 0.3), 0.7))
CENTRES = ((-1.2, 0.0, -1.5), (1.3, 0.2, -1.0))


def _error(gl_ctx, sizes: tuple[int, int], camera: Camera, strategy: str) -> float:
    """Mean absolute colour error of ``strategy``'s view against the exact image, over the view's real pixels."""
    nodes = [cast_node(SCENE, c, s, shade=smooth_pattern) for c, s in zip(CENTRES, sizes)]
    meshes = [triangulate(n, method="bottomup", max_error=0.5) for n in nodes]
    with Synthesizer(gl_ctx, nodes, meshes) as syn:
        view = syn.render(camera, strategy)
    hits = ray_cast(SCENE, camera.eye, camera.pixel_directions())
    truth = smooth_pattern(hits.point, hits.normal)
    real = ~view.tear & ~view.background
    assert real.mean() > 0.99 and set(view.nodes) == {0, 1}
    return float(np.abs(view.color - truth)[real].mean())


@pytest.mark.parametrize("strategy", ["mesh_layering", "weighted_blending"])
def test_nodes_of_different_sizes_synthesize_between_the_two_uniform_sizes(gl_ctx, strategy):
    camera = Camera.look_at((0.0, 0.1, -1.2), (0.4, -0.5, 0.3), fov=60.0, width=48, height=48)
    coarse, mixed, fine = (_error(gl_ctx, s, camera, strategy) for s in ((32, 32), (32, 64), (64, 64)))
    assert mixed < 0.02
    assert fine < mixed <= coarse * 1.1
