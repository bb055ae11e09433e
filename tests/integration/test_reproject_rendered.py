"""Single-node reprojection of a Mitsuba node: a node the harness renders reproduced at its own centre (the
analytic cases are in tests/ibr/test_reproject.py)."""
from __future__ import annotations

import numpy as np
import pytest

from ibr.cubemap import face_camera
from ibr.mesh import Mesh
from ibr.node import Node
from ibr.reproject import GpuNode, render
from ibr.glsl import COVERAGE_BACKGROUND, COVERAGE_NONE, COVERAGE_REAL, COVERAGE_TEAR
from ibr.triangulation import skirt_samples
from tests.images import dump_images


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


def _triangulate(node: Node, method: str) -> Mesh:
    from ibr.triangulation import triangulate

    return triangulate(node, method=method, max_error=0.5)


@pytest.mark.slow
def test_rendered_node_is_reproduced_at_its_centre(gl_ctx, mitsuba_variant):
    """The exactness of an analytic node at its centre (tests/ibr/test_reproject.py) on a Mitsuba node of the
    built-in `spheres` scene (open sky: background)."""
    import dataclasses

    from harness.render.cache import Cache
    from harness.render.mitsuba import render_node
    from harness.scene.spec import load_scene

    spec = load_scene("spheres")
    spec = dataclasses.replace(spec, render=dataclasses.replace(spec.render, face_resolution=32, spp=4))
    node = render_node(spec, 0, variant=mitsuba_variant, cache=Cache(None))
    mesh = _triangulate(node, "grid")
    # Sky samples next to a hit (the skirt) carry the silhouette's colour and are drawn as geometry.
    sky = ~node.hit & ~skirt_samples(node)
    with GpuNode(gl_ctx, mesh, node) as g:
        for k in range(6):
            if not node.hit[k].any():
                continue
            view = render(g, face_camera(node.center, k, node.size), fill_gaps=True)
            drawn = np.isin(view.coverage, (COVERAGE_REAL, COVERAGE_TEAR))
            # From the centre, every pure sky sample is background and nothing is left undrawn.
            assert np.all(view.coverage[sky[k]] == COVERAGE_BACKGROUND)
            assert np.all(view.coverage != COVERAGE_NONE)
            # Border samples are rendered once per face, with different noise and footprint; like
            # the mesh's vertices, reprojection shows the lower-index face's copy there.
            inside = np.zeros((node.size, node.size), bool)
            inside[1:-1, 1:-1] = True
            p = psnr(view.color[drawn & inside], node.color[k][drawn & inside]) if drawn.any() else 0.0
            if p < 60.0 or np.any(drawn & sky[k]):
                dump_images(f"rendered_face{k}", got=view.color, want=node.color[k], drawn=drawn.astype(np.float32))
            assert not np.any(drawn & sky[k]), "drew over the pure background"
            # The skirt closes the band between a silhouette and the sky: every hit pixel is drawn.
            assert np.all(drawn[node.hit[k]]), f"face {k}: {int(np.sum(node.hit[k] & ~drawn))} hit pixels open"
            assert p >= 60.0, f"face {k}: PSNR {p:.1f} dB"
