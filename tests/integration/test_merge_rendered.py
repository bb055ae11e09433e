"""Merging nodes into one view (paper section 6) on real Mitsuba nodes of the built-in scenes: ibr's
synthesis on nodes the harness renders (the analytic cases are in tests/ibr/test_merge.py)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ibr.camera import Camera
from ibr.merge import STRATEGIES, Synthesizer
from ibr.options import MergeOptions
from ibr.reproject import GpuNode, render
from ibr.glsl import COVERAGE_REAL
from ibr.triangulation import triangulate
from tests.images import dump_images

FACE = 40  # face size of the rendered nodes: small, yet the spheres span many samples
VIEW = 64  # output size of the synthesized views


def _small(name: str):
    from harness.scene.spec import load_scene

    spec = load_scene(name)
    return dataclasses.replace(spec, render=dataclasses.replace(spec.render, face_resolution=FACE, spp=4))


def _resized(cam: Camera) -> Camera:
    return dataclasses.replace(cam, width=VIEW, height=VIEW)


def _rendered(name: str, variant: str):
    """A built-in scene's nodes at test size, rendered once per module, and their meshes."""
    from harness.render.cache import Cache
    from harness.render.mitsuba import render_node

    spec = _small(name)
    nodes = [render_node(spec, k, variant=variant, cache=Cache(None)) for k in range(len(spec.nodes))]
    return spec, nodes, [triangulate(n, method="bottomup", max_error=0.5) for n in nodes]


@pytest.fixture(scope="module")
def spheres(mitsuba_variant):
    """The spheres scene's top and side nodes (paper Figure 3)."""
    return _rendered("spheres", mitsuba_variant)


@pytest.fixture(scope="module")
def torus(mitsuba_variant):
    return _rendered("torus", mitsuba_variant)


def _real(view) -> np.ndarray:
    """Pixels where the view shows real geometry (neither a tear nor the background)."""
    return ~view.tear & ~view.background


@pytest.mark.slow
def test_node_centre_is_that_nodes_own_image(gl_ctx, spheres):
    spec, nodes, meshes = spheres
    with Synthesizer(gl_ctx, nodes, meshes) as synth:
        for k in range(len(nodes)):
            cam = Camera(tuple(nodes[k].center), (-0.3, -1.0, -0.5) if k == 0 else (-0.1, -0.2, -1.0),
                         (0.0, 1.0, 0.0) if k else (0.0, 0.0, -1.0), 70.0, VIEW, VIEW)
            with GpuNode(gl_ctx, meshes[k], nodes[k], node_id=k) as g:
                alone = render(g, cam, fill_gaps=True)
            real = alone.coverage == COVERAGE_REAL
            assert real.mean() > 0.3  # the test looks at the spheres, not at the sky
            view = synth.render(cam, "positional_weighted")
            assert view.nodes[0] == k
            if not np.array_equal(view.color[real], alone.color[real]):
                dump_images(f"merge_centre_{k}", view=view.color, alone=alone.color,
                            diff=np.abs(view.color - alone.color).sum(-1))
            np.testing.assert_array_equal(view.color[real], alone.color[real])
            np.testing.assert_array_equal(view.contributions[real][:, 0], 1.0)  # t = 1: this node alone
            for strategy in STRATEGIES:
                v = synth.render(cam, strategy)
                assert not v.tear.any(), f"{strategy}: {int(v.tear.sum())} tear pixels at node {k}'s centre"


def _coverage(view, truth_hit: np.ndarray) -> float:
    return float(_real(view)[truth_hit].mean())


@pytest.mark.slow
def test_two_nodes_cover_what_each_misses(gl_ctx, mitsuba_variant, spheres):
    from harness.render.cache import Cache
    from harness.render.mitsuba import render_truth

    spec, nodes, meshes = spheres
    path = spec.path("default")
    one = MergeOptions(nodes_per_view=1)
    singles = [Synthesizer(gl_ctx, [n], [m], options=one) for n, m in zip(nodes, meshes)]
    try:
        with Synthesizer(gl_ctx, nodes, meshes) as both:
            gains = []
            for frame in (0, path.frames // 2, path.frames - 1):
                cam = _resized(path.camera(frame))
                hit = render_truth(spec, cam, variant=mitsuba_variant, cache=Cache(None)).hit
                single = [_coverage(s.render(cam, "mesh_layering"), hit) for s in singles]
                single_real = [_real(s.render(cam, "mesh_layering")) for s in singles]
                for strategy in STRATEGIES:
                    view = both.render(cam, strategy)
                    real = _real(view)
                    # Pixel by pixel: whatever one node covers, the pair covers.
                    assert np.all(real[single_real[0] | single_real[1]]), (strategy, frame)
                    assert _coverage(view, hit) >= max(single), (strategy, frame)
                gains.append(_coverage(both.render(cam, "binary_merge"), hit) - max(single))
            # Midway between the top and the side node each sees what the other misses (Figure 3).
            assert gains[1] > 0.01, gains
    finally:
        for s in singles:
            s.release()


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["spheres", "torus"])
def test_blends_are_finite_everywhere(gl_ctx, request, scene):
    spec, nodes, meshes = request.getfixturevalue(scene)
    path = spec.path("default")
    with Synthesizer(gl_ctx, nodes, meshes) as synth:
        frames = sorted({0, path.frames // 3, path.frames // 2, path.frames - 1})
        cams = [_resized(path.camera(f)) for f in frames]
        a, b = nodes[0].center, nodes[1].center
        # Exactly midway between the nodes (t = 1/2, a distance tie in the node order).
        cams.append(Camera(tuple((a + b) / 2), tuple(b - a + (0.0, -1.0, 0.0)), (0.0, 1.0, 0.0), 60.0, VIEW, VIEW))
        for cam in cams:
            for strategy in STRATEGIES:
                v = synth.render(cam, strategy)
                assert np.all(np.isfinite(v.color)), strategy
                assert np.all(np.isfinite(v.contributions)), strategy
                sums = v.contributions.sum(-1)
                # float32 weights normalised in the shader: a few ulps off 1.
                assert np.all((np.abs(sums - 1) < 1e-5) | (sums == 0)), strategy
                assert np.all(v.contributions >= 0), strategy


# ---- layering's restriction of the secondary node ---------------------------------------------

@pytest.mark.slow
def test_restricting_the_secondary_node_changes_nothing(gl_ctx, spheres, torus):
    for spec, nodes, meshes in (spheres, torus):
        path = spec.path("default")
        with Synthesizer(gl_ctx, nodes, meshes, options=MergeOptions(restrict_secondary=True)) as on, \
                Synthesizer(gl_ctx, nodes, meshes, options=MergeOptions(restrict_secondary=False)) as off:
            for frame in sorted({0, path.frames // 4, path.frames // 2, path.frames - 1}):
                cam = _resized(path.camera(frame))
                a, b = on.render(cam, "mesh_layering"), off.render(cam, "mesh_layering")
                if not np.array_equal(a.color, b.color):
                    dump_images(f"merge_restrict_{spec.name}_{frame}", on=a.color, off=b.color,
                                diff=np.abs(a.color - b.color).sum(-1))
                np.testing.assert_array_equal(a.color, b.color)
                np.testing.assert_array_equal(a.tear, b.tear)
                np.testing.assert_array_equal(a.background, b.background)
                np.testing.assert_array_equal(a.contributions, b.contributions)
                assert b.nodes_skipped == 0


@pytest.mark.slow
def test_a_first_node_without_gaps_skips_the_second(gl_ctx, spheres):
    spec, nodes, meshes = spheres
    # From the top node's centre its own image has no gap: the side node has nothing to add.
    cam = Camera(tuple(nodes[0].center), (0.0, -1.0, -0.2), (0.0, 0.0, -1.0), 60.0, VIEW, VIEW)
    with Synthesizer(gl_ctx, nodes, meshes) as synth:
        v = synth.render(cam, "mesh_layering")
        assert v.nodes == (0, 1) and v.nodes_skipped == 1
        assert not v.tear.any()
        np.testing.assert_array_equal(v.contributions[..., 1], 0.0)
        # A frame between the nodes has gaps in the first node, so the second is drawn.
        mid = synth.render(_resized(spec.path("default").camera(spec.path("default").frames // 2)),
                           "mesh_layering")
        assert mid.nodes_skipped == 0 and mid.contributions[..., 1].any()
