"""Sky seen between objects from an eye between two nodes: no node may paint geometry colour there.

Regression (stonehenge short path, 2 nodes): the eye moved off the nearest node reveals a strip of
sky beside each pillar that the nearest node saw pillar in (parallax) and that no triangle of it
covers, since a silhouette against the sky has no tear triangle. That node left the strip empty, so
the farther node's gap fill (a tear between a near and a far pillar, interpolated pillar colour)
won the merge: bright smears in the sky gaps, and every two-node strategy scored 9 dB worse on
background pixels than the nearest node alone. Now the background pass fills such a strip with the
sky on the far side of the silhouette (a gap fill, coverage tear), which outranks farther nodes' fills.
"""
from __future__ import annotations

import numpy as np
import pytest

from ibr.camera import Camera
from ibr.cubemap import face_directions
from ibr.merge import STRATEGIES, Synthesizer
from ibr.node import Node
from ibr.options import MergeOptions
from ibr.reproject import GpuNode, render
from ibr.glsl import COVERAGE_NONE, COVERAGE_TEAR
from ibr.triangulation import triangulate

FACE = 128
VIEW = 64
SKY = np.array([0.2, 0.4, 0.9], np.float32)
# Two rows of pillars (min corner, max corner) in front of the nodes (-Z): the far row shows through
# the near row's gaps, so each node has tears between near and far pillars next to sky.
PILLARS = [((x, -1.0, -4.3), (x + 0.5, 1.0, -3.8)) for x in (-2.6, -1.2, 0.2, 1.6)] + \
          [((x, -0.6, -9.0), (x + 0.8, 0.6, -8.2)) for x in (-3.4, -1.0, 1.4)]
CENTRES = [np.array([-1.5, 0.0, 0.0]), np.array([1.5, 0.0, 0.0])]
EYE = np.array([-1.05, 0.0, 0.0])  # nearest node 0, 0.45 off its centre towards node 1


def _cast(origin: np.ndarray, d: np.ndarray):
    """Exact nearest pillar hit along rays origin + t d (float64): t (inf for sky), hit point, normal."""
    t_best = np.full(d.shape[:-1], np.inf)
    normal = np.zeros(d.shape)
    safe = np.where(d == 0, 1e-300, d)
    for lo, hi in PILLARS:
        t0, t1 = (np.asarray(lo) - origin) / safe, (np.asarray(hi) - origin) / safe
        tn, tf = np.minimum(t0, t1), np.maximum(t0, t1)
        near, far = tn.max(-1), tf.min(-1)
        hit = (near <= far) & (near > 0) & (near < t_best)
        axis = tn.argmax(-1)
        n = -np.sign(np.take_along_axis(d, axis[..., None], -1)) * np.eye(3)[axis]
        t_best = np.where(hit, near, t_best)
        normal = np.where(hit[..., None], n, normal)
    return t_best, origin + d * np.where(np.isfinite(t_best), t_best, 0.0)[..., None], normal


def _colour(p: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Warm stone tones, far from the sky's blue."""
    return 0.55 + 0.25 * np.sin(3.0 * p) * np.array([1.0, 0.6, 0.3]) + 0.1 * np.abs(normal)


def _node(center: np.ndarray) -> Node:
    d = face_directions(FACE)  # major component +-1: the ray parameter is planar depth
    t, p, normal = _cast(center, d)
    hit = np.isfinite(t)
    colour = np.where(hit[..., None], _colour(p, normal), SKY).astype(np.float32)
    return Node(center, colour, t.astype(np.float32), hit, normal.astype(np.float32))


@pytest.fixture(scope="module")
def scene():
    from ibr.gl import get_context

    nodes = [_node(c) for c in CENTRES]
    meshes = [triangulate(n) for n in nodes]
    cam = Camera.look_at(EYE, EYE + np.array([0.0, 0.0, -1.0]), fov=70.0, width=VIEW, height=VIEW)
    t, _, _ = _cast(EYE, cam.pixel_directions())
    sky = ~np.isfinite(t)
    # The documented band: two pixels beside a silhouette, where a farther node's real triangles and
    # skirt (a sample past its silhouette, ~1 px here from the farther node) legitimately reach.
    b = 2
    pad = np.pad(sky, b, constant_values=True)
    open_sky = np.all([pad[b + dy:b + dy + VIEW, b + dx:b + dx + VIEW]
                       for dy in range(-b, b + 1) for dx in range(-b, b + 1)], axis=0)
    return get_context(), nodes, meshes, cam, open_sky


def test_scene_has_revealed_sky(scene):
    """The case exists: open sky the nearest node left empty, and the farther node covers with a gap fill."""
    ctx, nodes, meshes, cam, open_sky = scene
    with GpuNode(ctx, meshes[0], nodes[0]) as g0, GpuNode(ctx, meshes[1], nodes[1]) as g1:
        v0 = render(g0, cam)
        v1 = render(g1, cam, fill_gaps=True)
    revealed = open_sky & (v0.coverage == COVERAGE_NONE)
    assert revealed.sum() >= 20
    assert (revealed & (v1.coverage == COVERAGE_TEAR)).sum() >= 10


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_no_geometry_colour_in_open_sky(scene, strategy):
    """Where exact ray casts see open sky (beyond the band), the merge shows the sky, except where the
    nearest node itself draws a non-sky colour (its own silhouettes, up to a pixel off after
    reprojection, and its own tear triangles' gap fills: the paper's behaviour, not the second node's)."""
    ctx, nodes, meshes, cam, open_sky = scene
    with GpuNode(ctx, meshes[1], nodes[1]) as g1:
        far = render(g1, cam)
    # Not checked (known, open; 18 pixels here): where the farther node's own real triangles land in
    # open sky (real outranks every fill and sky); the regression was its gap fill winning.
    with Synthesizer(ctx, nodes, meshes, options=MergeOptions(nodes_per_view=2)) as syn:
        view = syn.render(cam, strategy)
    assert view.nodes[0] == 0
    err = np.abs(view.color - SKY).max(-1)
    checked = open_sky & (far.coverage != 1)
    assert checked.sum() > 0.8 * open_sky.sum()
    bad = checked & (err > 0.05)
    assert bad.sum() == 0, f"{bad.sum()} of {checked.sum()} open-sky pixels off the sky colour (max {err[checked].max():.3f})"


def test_nearest_alone_fills_revealed_sky(scene):
    """The nearest node alone fills its own revealed sky with the sky (gap fill on), and leaves it open
    with gap fill off (the paper's Fig. 14a)."""
    ctx, nodes, meshes, cam, open_sky = scene
    with GpuNode(ctx, meshes[0], nodes[0]) as g0:
        off = render(g0, cam)
        on = render(g0, cam, fill_gaps=True)
    revealed = open_sky & (off.coverage == COVERAGE_NONE)
    assert np.all(on.coverage[revealed] == COVERAGE_TEAR)
    assert np.abs(on.color[revealed] - SKY).max() < 0.05
    # Never over real geometry: the fill only lands where the node drew nothing.
    assert np.array_equal(on.coverage == 1, off.coverage == 1)
