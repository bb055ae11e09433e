"""Merging nodes into one view (paper section 6), on analytic nodes (on Mitsuba-rendered ones:
tests/integration/test_merge_rendered.py)."""
from __future__ import annotations

import numpy as np
import pytest

from ibr.camera import Camera
from ibr.merge import PAPER_STRATEGIES, STRATEGIES, Synthesizer
from ibr.mesh import Mesh, MeshStats
from ibr.node import Node
from ibr.options import MergeOptions, WeightParams
from ibr.reproject import GpuNode, render
from ibr.glsl import COVERAGE_REAL
from ibr.strategies import get as get_strategy
from ibr.triangulation import triangulate
from tests.ibr.synthetic import GREEN, PLANE_FACE, RED, plane_node

VIEW = 64  # output size of the synthesized views


def _real(view) -> np.ndarray:
    """Pixels where the view shows real geometry (neither a tear nor the background)."""
    return ~view.tear & ~view.background


# ---- analytic nodes ---------------------------------------------------------------------------

S = PLANE_FACE  # face size of the analytic nodes


@pytest.fixture(scope="module")
def plane_pair():
    """Node 0 sees the plane head-on from above, node 1 at a grazing angle from the side."""
    nodes = [plane_node((0.0, 0.0, 3.0), RED), plane_node((4.0, 0.0, 0.8), GREEN)]
    return nodes, [triangulate(n, method="grid") for n in nodes]


def test_binary_merge_picks_the_higher_quality_node(gl_ctx, plane_pair):
    nodes, meshes = plane_pair
    cam = Camera((1.5, 0.0, 2.2), (-1.5, 0.0, -2.2), (0.0, 1.0, 0.0), 50.0, VIEW, VIEW)
    alone = []
    for k in range(2):
        with GpuNode(gl_ctx, meshes[k], nodes[k], node_id=k) as g:
            alone.append(render(g, cam))
    both = (alone[0].coverage == COVERAGE_REAL) & (alone[1].coverage == COVERAGE_REAL)
    assert both.mean() > 0.5
    qa, qb = alone[0].quality[both], alone[1].quality[both]
    assert qa.min() > 0.7 and qb.max() < 0.35  # head-on versus grazing, as set up
    with Synthesizer(gl_ctx, nodes, meshes) as synth:
        binary = synth.render(cam, "binary_merge")
        assert binary.nodes == (0, 1)  # node 0 is the nearer
        # Flat textures sampled with linear filtering: a few float32 ulps.
        np.testing.assert_allclose(binary.color[both], np.broadcast_to(RED, (int(both.sum()), 3)), atol=1e-6)

        blend = synth.render(cam, "weighted_blending")
        share = qa / (qa + qb)
        # The merge shader and render() evaluate the same quality; both in float32.
        np.testing.assert_allclose(blend.contributions[both][:, 0], share, atol=1e-5)
        np.testing.assert_allclose(blend.color[both], share[:, None] * RED + (1 - share[:, None]) * GREEN, atol=1e-5)

        pos = synth.render(cam, "positional_weighted")
        t = get_strategy("positional_weighted").node_weights(np.array([n.center for n in nodes]), cam.eye,
                                                             WeightParams())
        np.testing.assert_allclose(t.sum(), 1.0)
        assert 0.5 < t[0] < 1.0  # nearer node 0 gets the larger t
        expect = t[0] * qa / (t[0] * qa + t[1] * qb)
        np.testing.assert_allclose(pos.contributions[both][:, 0], expect, atol=1e-5)
        assert np.all(pos.contributions[both][:, 0] > share)  # t moves the blend towards node 0


def _edge_on_mesh(node: Node, quad: np.ndarray) -> Mesh:
    """Two triangles of the plane z = 0 through the node centre: quality |N.V| = 0 everywhere."""
    verts = (quad - node.center).astype(np.float32)
    tris = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    offsets = np.array([0, 2, 2, 2, 2, 2, 2])  # all in the +X face's pyramid
    depth_max = np.zeros(6)
    depth_max[0] = float(verts[:, 0].max())
    return Mesh(center=node.center, vertices=verts, colors=node.color[0, :4, 0], triangles=tris,
                face_offsets=offsets, tear=np.zeros(2, bool), quality=np.zeros(2, np.float32),
                face_depth_max=depth_max,
                stats=MeshStats("hand", 0.0, "px", 0.0, 0.0, 2, 0, 0.0))


def test_zero_quality_everywhere_gives_defined_output(gl_ctx):
    def flat(center, rgb):
        ones = np.ones((6, S, S), np.float32)
        return Node(np.asarray(center, float), np.broadcast_to(rgb, (6, S, S, 3)).copy(), ones, ones > 0,
                    np.zeros((6, S, S, 3), np.float32))

    nodes = [flat((-1.0, 0.0, 0.0), RED), flat((0.0, 0.2, 0.0), GREEN)]
    quad = np.array([[1.0, -0.5, 0.0], [2.0, -0.5, 0.0], [2.0, 0.5, 0.0], [1.0, 0.5, 0.0]])
    meshes = [_edge_on_mesh(n, quad) for n in nodes]
    cam = Camera((1.5, 0.0, 2.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0), 50.0, VIEW, VIEW)
    with Synthesizer(gl_ctx, nodes, meshes) as synth:
        for strategy in STRATEGIES:
            v = synth.render(cam, strategy)
            on = _real(v)
            assert on.mean() > 0.2, strategy
            assert np.all(np.isfinite(v.color)) and np.all(np.isfinite(v.contributions)), strategy
            np.testing.assert_allclose(v.contributions[on].sum(-1), 1.0, atol=1e-5, err_msg=strategy)
            # A convex mix of the two flat colours, whatever the split.
            lo, hi = np.minimum(RED, GREEN), np.maximum(RED, GREEN)
            assert np.all((v.color[on] >= lo - 1e-6) & (v.color[on] <= hi + 1e-6)), strategy
            if strategy in ("weighted_blending", "positional_weighted", "smooth_knn"):
                # Their weights are multiples of q = 0: the even average of the close samples.
                np.testing.assert_allclose(v.contributions[on], 0.5, atol=1e-6, err_msg=strategy)


def test_options_are_validated():
    with pytest.raises(ValueError, match="nodes_per_view"):
        MergeOptions(nodes_per_view=0)
    with pytest.raises(ValueError, match="depth_tol"):
        MergeOptions(depth_tol=1.5)
    assert set(PAPER_STRATEGIES) <= set(STRATEGIES)
