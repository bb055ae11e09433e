"""Single-node reprojection against Mitsuba's ground truth of the same view (real renders)."""
import dataclasses

import numpy as np
import pytest
from scipy import ndimage

from harness.render.cache import Cache
from harness.score.metrics import psnr, ssim, display_floats
from harness.render.mitsuba import render_node, render_truth
from harness.scene.spec import load_scene
from ibr.cubemap import direction_to_face
from ibr.reproject import GpuNode, render
from ibr.glsl import COVERAGE_REAL
from ibr.triangulation import triangulate
from tests.images import dump_images

pytestmark = pytest.mark.slow  # every test renders nodes and truth frames with Mitsuba


def _small(name, face, spp, view):
    spec = load_scene(name)
    spec = dataclasses.replace(spec, render=dataclasses.replace(spec.render, face_resolution=face, spp=spp))
    return spec, dataclasses.replace(spec.path(None), resolution=(view, view))


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return Cache(tmp_path_factory.mktemp("truth-cache"))


def _single_view(gl_ctx, node, camera, **tri):
    mesh = triangulate(node, **tri)
    with GpuNode(gl_ctx, mesh, node) as g:
        return render(g, camera), mesh


@pytest.mark.parametrize("scene, gain_db", [
    ("spheres", 0.5),
    # Stonehenge is boxes: every bound gives planes that are exact, so the PSNR may only stay level.
    ("stonehenge", None),
])
def test_psnr_rises_as_the_error_bound_tightens(gl_ctx, mitsuba_variant, cache, scene, gain_db):
    spec, path = _small(scene, 96, 16, 96)
    node = render_node(spec, 0, variant=mitsuba_variant, cache=cache)
    cam = path.camera(3)
    truth = render_truth(spec, cam, variant=mitsuba_variant, cache=cache)
    t = display_floats(truth.color)
    scores = []
    for bound in (1.0, 0.25, 0.05):
        view, mesh = _single_view(gl_ctx, node, cam, method="topdown", max_error=bound)
        # Judge the geometry both see, so that a bound's effect is not hidden by tears.
        both = (view.coverage == COVERAGE_REAL) & truth.hit
        scores.append((bound, mesh.num_triangles, psnr(t, display_floats(view.color), data_range=1.0, mask=both).value))
    p = [x[2] for x in scores]
    # Each tighter bound does at least as well (0.15 dB slack: Monte Carlo noise of a 16 spp truth).
    assert all(b >= a - 0.15 for a, b in zip(p, p[1:])), scores
    if gain_db is not None:
        assert p[-1] > p[0] + gain_db, scores


def _hidden_from_node(node, truth):
    """Truth pixels whose surface point the node cannot see: its own sample in that direction is nearer."""
    cam = truth.camera
    depth = np.where(truth.hit, truth.depth, 1.0).astype(np.float64)  # background is masked out below
    pts = np.asarray(cam.eye) + depth[..., None] * cam.pixel_directions()
    rel = pts - node.center
    face, r, c = direction_to_face(rel)
    s = node.size
    ri, ci = np.rint(r * (s - 1)).astype(int), np.rint(c * (s - 1)).astype(int)
    from ibr.cubemap import AXIS

    z_point = np.einsum("...i,...i->...", rel, AXIS[face])
    z_node = node.depth[face, ri.clip(0, s - 1), ci.clip(0, s - 1)]
    return truth.hit & (z_node < z_point * (1 - 0.03))


@pytest.mark.parametrize("scene", ["spheres", "stonehenge"])
def test_tears_are_where_the_truth_was_hidden_from_the_node(gl_ctx, mitsuba_variant, cache, scene):
    spec, path = _small(scene, 96, 4, 96)
    node = render_node(spec, 0, variant=mitsuba_variant, cache=cache)
    cam = path.camera(path.frames - 1)
    truth = render_truth(spec, cam, variant=mitsuba_variant, cache=cache)
    view, _ = _single_view(gl_ctx, node, cam, method="bottomup", max_error=0.5)
    tear = truth.hit & (view.coverage != COVERAGE_REAL)
    hidden = _hidden_from_node(node, truth)
    assert hidden.sum() > 50, "the view must disocclude something for this test to mean anything"
    # Tears are hidden points or within two pixels of them (a silhouette is sampled once per texel).
    # The converse need not hold: a hidden point may be covered by farther geometry the node saw.
    precision = np.mean(ndimage.binary_dilation(hidden, iterations=2)[tear])
    # And a hidden point is far more likely to be a tear than a visible one.
    lift = np.mean(tear[hidden]) / max(np.mean(tear[truth.hit & ~hidden]), 1e-9)
    if precision < 0.8 or lift < 10:
        dump_images(f"tears_vs_visibility_{scene}", tear=tear.astype(float), hidden=hidden.astype(float),
                    view=view.color)
    assert precision >= 0.8 and lift >= 10, (precision, lift)


def test_checkerboard_seen_obliquely_matches_ground_truth(gl_ctx, mitsuba_variant, cache):
    """Paper Figure 10: without projective texturing the checks of a plane seen obliquely bend."""
    spec, path = _small("checker", 128, 16, 128)
    node = render_node(spec, 0, variant=mitsuba_variant, cache=cache)
    cam = path.camera(path.frames - 1)
    truth = render_truth(spec, cam, variant=mitsuba_variant, cache=cache)
    # The plane is planar: a coarse bound gives a few big triangles, the case double perspective breaks.
    view, mesh = _single_view(gl_ctx, node, cam, method="bottomup", max_error=2.0)
    both = (view.coverage == COVERAGE_REAL) & truth.hit
    t, v = display_floats(truth.color), display_floats(view.color)
    p = psnr(t, v, data_range=1.0, mask=both).value
    s = ssim(t, v, data_range=1.0, mask=both).value
    if p < 23 or s < 0.92:
        dump_images("checker_vs_truth", truth=t, view=v)
    assert both.mean() > 0.3
    # The remaining error is resampling of sharp check edges (measured 24.6 dB, SSIM 0.95); double
    # perspective bends the checks and drops far below (tests/ibr/test_reproject.py: 14.6 dB).
    assert p >= 23 and s >= 0.92, (p, s, mesh.num_triangles)
