"""`Synthesizer.render_many`: every node rasterized once per frame for all strategies, each
strategy's view exactly what `Synthesizer.render` gives it alone (and so the run's metrics:
tests/integration/test_run_shared_raster.py)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ibr.analytic import Box, Sphere, cast_node, smooth_pattern
from ibr.camera import Camera
from ibr.errors import InputError
from ibr.merge import STRATEGIES, Synthesizer
from ibr.options import MergeOptions
from ibr.triangulation import triangulate
from tests.ibr.synthetic import GREEN, RED, plane_node
from tests.ibr.views import assert_views_equal

ROOM_LO, ROOM_HI = np.array([-3.0, -2.0, -4.0]), np.array([3.0, 2.5, 4.0])
"""A closed box room (world coordinates) ..."""
SPHERE = (np.array([0.4, -0.5, 0.3]), 0.7)
"""... with a sphere in it, which the nodes see from different sides (occlusion, tears)."""
ROOM_CENTRES = ((-1.2, 0.0, -1.5), (1.3, 0.2, -1.0), (0.0, 0.6, 2.0), (-1.5, -0.3, 1.8))

OPTIONS = {
    "default": MergeOptions(),
    "one_node": MergeOptions(nodes_per_view=1),
    "three_nodes": MergeOptions(nodes_per_view=3),
    "no_gap_fill": MergeOptions(fill_gaps=False),
    "knn_4": MergeOptions(knn_k=4),
    "unrestricted": MergeOptions(restrict_secondary=False),
}
"""Option sets: with one and three nodes per view (and knn_k = 4) smooth_knn draws another node set
than the others; the rest share one."""


def _room():
    nodes = [cast_node((Box(ROOM_LO - c, ROOM_HI - c), Sphere(SPHERE[0] - c, SPHERE[1])), c, 24, shade=smooth_pattern,
                       relative=True) for c in map(np.asarray, ROOM_CENTRES)]
    return nodes, [triangulate(n, method="bottomup", max_error=0.5) for n in nodes]


def _planes():
    """The plane z = 0 under the sky, from three nodes (background pixels, gaps at the horizon)."""
    nodes = [plane_node((0.0, 0.0, 3.0), RED), plane_node((4.0, 0.0, 0.8), GREEN),
             plane_node((-2.0, 3.0, 1.5), np.array([0.2, 0.3, 0.9], np.float32))]
    return nodes, [triangulate(n, method="grid") for n in nodes]


SCENES = {"room": _room, "planes": _planes}


@pytest.fixture(scope="module", params=sorted(SCENES))
def scene(request):
    return request.param, SCENES[request.param]()


def _cameras(nodes, size=(48, 40)) -> list[tuple[str, Camera]]:
    """At each of two node centres, between them, beyond the first, and off towards a third node."""
    c = [np.asarray(n.center, dtype=np.float64) for n in nodes]
    look = np.array([0.3, -0.4, 1.0]) if len(nodes) > 3 else np.array([0.05, 0.1, -1.0])
    out = []
    for name, eye, fwd in (("at node 0", c[0], look), ("at node 1", c[1], -look),
                           ("between", 0.5 * (c[0] + c[1]), np.array([-0.2, -0.3, -1.0])),
                           ("beyond", c[0] + 0.6 * (c[0] - c[1]), np.array([0.5, 0.1, 1.0])),
                           ("towards node 2", 0.3 * c[0] + 0.7 * c[2], np.array([1.0, -0.2, 0.1]))):
        up = (0.0, 1.0, 0.0) if abs(fwd[1]) < 0.9 * np.linalg.norm(fwd) else (1.0, 0.0, 0.0)
        out.append((name, Camera(tuple(map(float, eye)), tuple(map(float, fwd)), up, 70.0, *size)))
    return out


@pytest.mark.parametrize("option", sorted(OPTIONS))
def test_every_strategy_equals_its_own_render(gl_ctx, scene, option):
    name, (nodes, meshes) = scene
    skip_differs = 0
    with Synthesizer(gl_ctx, nodes, meshes, options=OPTIONS[option]) as syn:
        for where, cam in _cameras(nodes):
            many = syn.render_many(cam, STRATEGIES)
            assert len(many) == len(STRATEGIES)
            alone = [syn.render(cam, s) for s in STRATEGIES]
            for s, a, b in zip(STRATEGIES, many, alone):
                assert_views_equal(a, b, f"{name}, {option}, {where}, {s}")
                assert a.seconds_total >= a.seconds_synthesis > 0
            # A node one strategy skips and another, drawing the same nodes, draws.
            same = [v for v in many if v.nodes == many[0].nodes]
            skip_differs += len({v.nodes_skipped for v in same}) > 1
    if OPTIONS[option].restrict_secondary and OPTIONS[option].nodes_per_view > 1:
        assert skip_differs, "no frame where the strategies of one rasterization skip different nodes"


@pytest.mark.parametrize("option", sorted(OPTIONS))
def test_the_nearest_node_and_real_geometry_come_from_the_same_rasterization(gl_ctx, scene, option):
    """`render_frame`'s nearest-node view equals a one-node synthesizer's render, and each drawn node's real
    geometry equals `render_node`'s, pixel for pixel (each slot is drawn under its node's own planes)."""
    from ibr.glsl import COVERAGE_REAL

    name, (nodes, meshes) = scene
    options = OPTIONS[option]
    with Synthesizer(gl_ctx, nodes, meshes, options=options) as syn, \
            Synthesizer(gl_ctx, nodes, meshes, options=dataclasses.replace(options, nodes_per_view=1)) as one:
        for where, cam in _cameras(nodes):
            frame = syn.render_frame(cam, STRATEGIES, nearest="mesh_layering", real=True)
            for s, v in zip(STRATEGIES, frame.views):
                assert_views_equal(v, syn.render(cam, s), f"{name}, {option}, {where}, {s}")
            assert_views_equal(frame.nearest, one.render(cam, "mesh_layering"), f"{name}, {option}, {where}")
            # A view that skipped no node drew all of its nodes: their real geometry was read.
            drawn = {k for v in frame.views if not v.nodes_skipped for k in v.nodes} | {frame.nearest.nodes[0]}
            assert all(frame.real[k] is not None for k in drawn), where
            for k, mask in enumerate(frame.real):
                if mask is not None:
                    np.testing.assert_array_equal(mask, syn.render_node(k, cam).coverage == COVERAGE_REAL,
                                                  err_msg=f"{name}, {option}, {where}, node {k}")
            bare = syn.render_frame(cam, (), nearest="mesh_layering", real=True)
            assert bare.views == () and sum(m is not None for m in bare.real) == 1
            assert_views_equal(bare.nearest, frame.nearest, f"{where}: nearest without strategies")


def test_order_repeats_and_subsets(gl_ctx):
    """Views come back in the order asked; a strategy asked twice, or alone, or among others, is the same."""
    nodes, meshes = _room()
    with Synthesizer(gl_ctx, nodes, meshes, options=MergeOptions(nodes_per_view=3)) as syn:
        _, cam = _cameras(nodes)[0]
        ref = {s: syn.render(cam, s) for s in STRATEGIES}
        asked = ("smooth_knn", "mesh_layering", "smooth_knn", "soft_z", "positional_weighted")
        for s, v in zip(asked, syn.render_many(cam, asked)):
            assert_views_equal(v, ref[s], s)
        assert syn.render_many(cam, ()) == ()
        with pytest.raises(InputError, match="unknown strategy"):
            syn.render_many(cam, ("mesh_layering", "nope"))


def test_a_synthesizer_on_another_ones_working_set_draws_the_same_views_from_its_uploads(gl_ctx):
    nodes, meshes = _room()
    one = MergeOptions(nodes_per_view=1)
    cams = [cam for _, cam in _cameras(nodes)]
    with Synthesizer(gl_ctx, nodes, meshes, options=one) as alone:
        expected = [alone.render(cam, "mesh_layering") for cam in cams]
    with Synthesizer(gl_ctx, nodes, meshes) as owner:
        owner.working_set.reserve(len(nodes))  # none leaves: every node the borrower draws is already up
        for cam in cams:
            owner.render_many(cam, STRATEGIES)
        uploads = owner.uploads
        with Synthesizer(gl_ctx, nodes, meshes, options=one, working_set=owner.working_set) as borrower:
            for cam, want in zip(cams, expected):
                assert_views_equal(borrower.render(cam, "mesh_layering"), want, "mesh_layering")
        assert owner.uploads == uploads  # every node it drew was already up
        owner.render_many(cams[0], STRATEGIES)  # the borrower's release left the owner's uploads alone
        with pytest.raises(ValueError, match="own nodes and meshes"):
            Synthesizer(gl_ctx, nodes[:2], meshes[:2], working_set=owner.working_set)


def test_shared_draw_time_is_split(gl_ctx):
    """The strategies' times add up to about the call's wall time (each holds a share of the draw)."""
    import time

    nodes, meshes = _room()
    with Synthesizer(gl_ctx, nodes, meshes) as syn:
        _, cam = _cameras(nodes)[2]
        syn.render_many(cam, STRATEGIES)  # warm-up: shader compilation, uploads
        t0 = time.perf_counter()
        views = syn.render_many(cam, STRATEGIES)
        wall = time.perf_counter() - t0
    total = sum(v.seconds_total for v in views)
    assert 0 < total <= wall
