"""Anti-aliased synthesis (``MergeOptions.supersample``): K = 1 is the one-sample synthesis, bit for bit; K > 1
is the K x K synthesis box-averaged, masks thresholded, and nears the box-filtered view at silhouettes."""
from __future__ import annotations

import numpy as np
import pytest

import ibr.merge
from ibr.analytic import cast_node
from ibr.camera import Camera
from ibr.errors import InputError
from ibr.merge import MASK_COVERAGE, STRATEGIES, Synthesizer, box_mean
from ibr.options import MergeOptions
from ibr.triangulation import triangulate
from tests.images import dump_images
from tests.ibr.open_room import NODE, SCENE
from tests.ibr.views import assert_views_equal

FACE = 64
WALL, SKY = np.array([0.8, 0.5, 0.2]), np.array([0.1, 0.3, 0.9])
"""Flat colours: every colour error is then at a silhouette against the open ceiling's sky."""
SECOND = (1.1, -0.2, 1.4)
"""A second node, behind and beside the first: the box leaves it tears the first does not fill."""
REFERENCE_K = 16
"""The reference's samples per pixel side: four times the finest supersampling tested."""


def _flat_node(center):
    return cast_node(SCENE, center, FACE, shade=lambda p, n: np.broadcast_to(WALL, p.shape),
                     sky=lambda d: np.broadcast_to(SKY, d.shape))


@pytest.fixture(scope="module")
def room():
    """Two flat-coloured nodes of the open room and their meshes."""
    nodes = [_flat_node(NODE), _flat_node(SECOND)]
    return nodes, [triangulate(n) for n in nodes]


def _camera(eye, target, size: int = 32) -> Camera:
    return Camera.look_at(eye, np.asarray(eye) + np.asarray(target), up=(0, 0, 1), fov=60, width=size, height=size)


UP_AT_THE_CEILING = _camera(NODE, (1.0, 0.7, 0.3))
"""From node 0's centre, up at the open ceiling's edges: the walls' silhouettes against the sky."""
BETWEEN = _camera((0.5, -0.3, 2.2), (-0.4, -0.2, -1.0))
"""Between the nodes, at the box: tears behind it, two nodes contributing."""


def test_k1_is_the_default_synthesis_bit_for_bit(gl_ctx, room, monkeypatch):
    def forbidden(*_):
        raise AssertionError("K = 1 went through the supersampling code")

    monkeypatch.setattr(ibr.merge, "_downsampled", forbidden)
    monkeypatch.setattr(ibr.merge, "box_mean", forbidden)
    nodes, meshes = room
    with Synthesizer(gl_ctx, nodes, meshes) as a, \
            Synthesizer(gl_ctx, nodes, meshes, options=MergeOptions(supersample=1)) as b:
        fa = a.render_frame(BETWEEN, STRATEGIES, nearest="mesh_layering", real=True)
        fb = b.render_frame(BETWEEN, STRATEGIES, nearest="mesh_layering", real=True)
        alone = [b.node_real(i, BETWEEN) for i in range(len(nodes))]
    for s, va, vb in zip(STRATEGIES, fa.views, fb.views):
        assert_views_equal(va, vb, s)
    assert_views_equal(fa.nearest, fb.nearest, "nearest")
    for ma, mb, mc in zip(fa.real, fb.real, alone):
        np.testing.assert_array_equal(ma, mb)
        np.testing.assert_array_equal(ma, mc)


@pytest.mark.parametrize("k", [2, 3])
def test_supersampled_frame_is_the_fine_frame_box_averaged(gl_ctx, room, k):
    """Every per-pixel output: colour and contributions averaged, masks the share of the block thresholded."""
    nodes, meshes = room
    with Synthesizer(gl_ctx, nodes, meshes, options=MergeOptions(supersample=k)) as syn, \
            Synthesizer(gl_ctx, nodes, meshes) as one:
        got = syn.render_frame(BETWEEN, STRATEGIES, nearest="mesh_layering", real=True)
        fine = one.render_frame(BETWEEN.supersampled(k), STRATEGIES, nearest="mesh_layering", real=True)
        alone = syn.render(BETWEEN, "weighted_blending")
        alone_real = [syn.node_real(i, BETWEEN) for i in range(len(nodes))]
    for s, g, f in zip(tuple(STRATEGIES) + ("nearest",), got.views + (got.nearest,), fine.views + (fine.nearest,)):
        assert g.color.shape == (BETWEEN.height, BETWEEN.width, 3) and g.color.dtype == np.float32
        np.testing.assert_array_equal(g.color, box_mean(f.color, k), err_msg=s)
        np.testing.assert_array_equal(g.contributions, box_mean(f.contributions, k), err_msg=s)
        tear = box_mean(f.tear, k) >= MASK_COVERAGE
        np.testing.assert_array_equal(g.tear, tear, err_msg=s)
        np.testing.assert_array_equal(g.background, (box_mean(f.background, k) >= MASK_COVERAGE) & ~tear, err_msg=s)
        assert not np.any(g.tear & g.background), s
    for g, f, a in zip(got.real, fine.real, alone_real):
        assert (g is None) == (f is None)
        if g is not None:
            np.testing.assert_array_equal(g, box_mean(f, k) >= MASK_COVERAGE)
            np.testing.assert_array_equal(g, a)
    assert_views_equal(alone, got.views[STRATEGIES.index("weighted_blending")], "render = render_frame")
    # Not vacuous: some blocks are part tear, and some weights are fractions of a block.
    share = box_mean(fine.views[0].tear, k)
    assert np.any((share > 0) & (share < 1))
    w = got.views[STRATEGIES.index("weighted_blending")].contributions
    assert np.any((w > 0) & (w < 1))


def test_supersampling_nears_the_box_filtered_view_at_silhouettes(gl_ctx, room, request):
    nodes, meshes = room
    cam = UP_AT_THE_CEILING
    with Synthesizer(gl_ctx, nodes[:1], meshes[:1]) as one:
        fine = one.render(cam.supersampled(REFERENCE_K), "mesh_layering")
    reference, sky = box_mean(fine.color, REFERENCE_K), box_mean(fine.background, REFERENCE_K)
    silhouette = (sky > 0) & (sky < 1)
    assert silhouette.sum() >= cam.width  # the ceiling's edges cross the view
    rms, views = {}, {}
    for k in (1, 2, 4):
        with Synthesizer(gl_ctx, nodes[:1], meshes[:1], options=MergeOptions(supersample=k)) as syn:
            views[k] = syn.render(cam, "mesh_layering").color
        rms[k] = float(np.sqrt(np.mean((views[k] - reference)[silhouette] ** 2)))
    # A box-filtered edge's error falls at least as 1 / K (the coverage of a block is known to 1 / K of it), so
    # each doubling of K at least halves it.
    ok = rms[2] < rms[1] / 2 and rms[4] < rms[2] / 2
    if not ok:
        dump_images(request.node.name, reference=reference, k1=views[1], k2=views[2], k4=views[4],
                    silhouette=silhouette.astype(float))
    assert ok, rms


@pytest.mark.parametrize("k", [0, 5, 1.5, True, "2"])
def test_bad_supersample_is_an_input_error(k):
    with pytest.raises(InputError, match="supersample must be one of 1, 2, 3, 4"):
        MergeOptions(supersample=k)


def test_a_target_past_the_gl_limit_is_an_input_error(gl_ctx, room):
    nodes, meshes = room
    most = min(gl_ctx.info["GL_MAX_TEXTURE_SIZE"], gl_ctx.info["GL_MAX_RENDERBUFFER_SIZE"])
    wide = _camera(NODE, (1.0, 0.0, 0.0), size=most // 4 + 1)
    with Synthesizer(gl_ctx, nodes, meshes, options=MergeOptions(supersample=4)) as syn:
        with pytest.raises(InputError, match="lower supersample"):
            syn.render(wide, "mesh_layering")
