"""Silhouettes against the sky, at a node centre: the synthesis reproduces the node's own image.

The nodes are ray-cast in numpy like a renderer makes them: geometry (depth, hit, normal) at each
pixel centre, colour box-filtered over the pixel's area, so the sky samples along a silhouette
carry some of the surface's colour. Every value is exact (no noise): the ground truth's noise
floor is float32 rounding, and the tolerance below is set just above it.
"""
from __future__ import annotations


import numpy as np
import pytest

from ibr.cubemap import AXIS, RIGHT, UP, face_camera, face_directions
from ibr.merge import Synthesizer
from ibr.node import Node
from ibr.options import MergeOptions
from ibr.reproject import GpuNode, render
from ibr.glsl import COVERAGE_NONE
from ibr.triangulation import METHODS, skirt_samples, triangulate
from tests.images import dump_images

SIZE = 32
SUPER = 4
"""Colour sub-samples per pixel side (the box filter's resolution)."""
ATOL = 1e-5
"""Largest per-pixel colour error at a node centre: the ground truth is exact, and the view reads
texel centres, so only float32 rounding of the lookup coordinate remains (measured < 1e-6)."""
SPHERES = ((np.array([0.3, -0.2, 3.0]), 0.9), (np.array([2.6, 0.5, 2.4]), 0.8), (np.array([-2.0, -1.2, 0.3]), 0.7))
"""Spheres in front of +Z, across the +X/+Z cube edge, and in -X: (centre, radius), world units."""
BOX = (np.array([-0.8, 1.3, 2.0]), np.array([0.4, 2.0, 3.2]))
"""A box across the +Y/+Z edge, behind and above the first sphere (geometry-geometry silhouettes)."""
CENTRES = (np.zeros(3), np.array([0.35, 0.1, -0.2]))


def _cast(origin: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit parameter along rays ``origin + t d`` (inf where none) and its normal."""
    t = np.full(d.shape[:-1], np.inf)
    normal = np.zeros(d.shape)
    for c, r in SPHERES:
        oc = origin - c
        a = np.einsum("...i,...i", d, d)
        b = np.einsum("...i,i", d, oc)
        disc = b * b - a * (oc @ oc - r * r)
        ts = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
        on = (disc > 0) & (ts > 0) & (ts < t)
        t = np.where(on, ts, t)
        normal = np.where(on[..., None], (origin + d * ts[..., None] - c) / r, normal)
    lo, hi = BOX
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - origin) / d, (hi - origin) / d
    near = np.nanmax(np.minimum(t0, t1), axis=-1)
    far = np.nanmin(np.maximum(t0, t1), axis=-1)
    on = (near <= far) & (near > 0) & (near < t)
    t = np.where(on, near, t)
    axis = np.nanargmax(np.minimum(t0, t1), axis=-1)
    box_n = -np.sign(np.take_along_axis(d, axis[..., None], -1)) * np.eye(3)[axis]
    normal = np.where(on[..., None], box_n, normal)
    return t, normal


def _shade(p: np.ndarray, normal: np.ndarray, hit: np.ndarray, sky: np.ndarray) -> np.ndarray:
    """Diffuse, smoothly textured surfaces; ``sky`` (3,) where nothing is hit."""
    albedo = 0.5 + 0.4 * np.sin(np.stack([3.1 * p[..., 0] + 1.3 * p[..., 2], 2.7 * p[..., 1] - 0.9 * p[..., 0],
                                          2.1 * p[..., 2] + 1.9 * p[..., 1] + 0.5], -1))
    light = 0.3 + 0.7 * np.clip(normal @ np.array([0.48, 0.6, -0.64]), 0.0, None)[..., None]
    return np.where(hit[..., None], albedo * light, sky)


def _directions(s: int, offsets: np.ndarray) -> np.ndarray:
    """Directions (6, s, s, n, 3) of each sample shifted by ``offsets`` (n,) x (n,) in pixels."""
    u = 2.0 * (np.arange(s)[:, None] + offsets[None, :]) / (s - 1.0) - 1.0  # (s, n)
    n = offsets.size
    uu = np.broadcast_to(u[None, :, None, :], (s, s, n, n)).reshape(s, s, n * n)
    vv = np.broadcast_to(u[:, None, :, None], (s, s, n, n)).reshape(s, s, n * n)
    return (AXIS[:, None, None, None, :] + uu[None, ..., None] * RIGHT[:, None, None, None, :]
            - vv[None, ..., None] * UP[:, None, None, None, :])


def sky_node(center, *, s: int = SIZE, sky=(0.0, 0.0, 0.0), faces=(True,) * 6) -> Node:
    """The scene's cube map at ``center``: geometry at pixel centres, colour box-filtered."""
    center = np.asarray(center, dtype=np.float64)
    sky = np.asarray(sky, dtype=np.float64)
    d = _directions(s, np.zeros(1))[:, :, :, 0]
    t, normal = _cast(center, d)
    hit = np.isfinite(t)
    sub = _directions(s, (np.arange(SUPER) + 0.5) / SUPER - 0.5)
    ts, ns = _cast(center, sub)
    hs = np.isfinite(ts)
    p = center + sub * np.where(hs, ts, 0.0)[..., None]
    color = _shade(p, ns, hs, sky).mean(axis=-2)
    present = np.asarray(faces, dtype=bool)[:, None, None]
    return Node(center, np.where(present[..., None], color, 0.0).astype(np.float32),
                np.where(hit, t, np.inf).astype(np.float32), hit & present,
                np.where(hit[..., None], normal, 0.0).astype(np.float32), faces=tuple(faces))


def own_image(node: Node, k: int) -> np.ndarray:
    """Face ``k`` as the node shows it from its centre: its own samples, but on a cube edge the copy
    of the lowest-index face holding data (the copies of a shared sample differ by pixel footprint)."""
    s = node.size
    d = face_directions(s)[k]
    m = np.abs(d).max(axis=-1)
    out = np.array(node.color[k])
    done = np.zeros((s, s), dtype=bool)
    for f in np.flatnonzero(node.faces):
        on = ~done & np.isclose(d @ AXIS[f], m, rtol=0.0, atol=1e-12)
        if f == k or not on.any():
            done |= on
            continue
        col = np.rint(((d[on] @ RIGHT[f]) / m[on] + 1.0) * 0.5 * (s - 1)).astype(int)
        row = np.rint((-(d[on] @ UP[f]) / m[on] + 1.0) * 0.5 * (s - 1)).astype(int)
        out[on] = node.color[f, row, col]
        done |= on
    return out


@pytest.fixture(scope="module", params=[(0.0, 0.0, 0.0), (0.25, 0.45, 0.8)], ids=["black_sky", "blue_sky"])
def pair(request):
    nodes = [sky_node(c, sky=request.param) for c in CENTRES]
    return nodes, {m: [triangulate(n, method=m, max_error=0.5) for n in nodes] for m in METHODS}, request.param


def test_scene_has_mixed_sky_samples(pair):
    """The premise: some sky samples carry silhouette colour, and the skirt holds every one."""
    nodes, _, sky = pair
    node = nodes[0]
    mixed = ~node.hit & (np.abs(node.color - np.asarray(sky, np.float32)).max(axis=-1) > 0)
    assert mixed.sum() > 50
    assert np.all(skirt_samples(node)[mixed])


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("strategy", ["mesh_layering", "positional_weighted"])
def test_node_centre_reproduces_the_face_on_every_pixel(gl_ctx, pair, method, strategy):
    nodes, meshes, _ = pair
    with Synthesizer(gl_ctx, nodes, meshes[method], options=MergeOptions(nodes_per_view=2)) as synth:
        for k in range(6):
            cam = face_camera(nodes[0].center, k, SIZE)
            view = synth.render(cam, strategy)
            want = own_image(nodes[0], k)
            err = np.abs(view.color - want).max(axis=-1)
            if err.max() > ATOL or view.tear.any():
                dump_images(f"silhouette_{method}_{strategy}_face{k}", got=view.color, want=want,
                            err=err.astype(np.float32), tear=view.tear.astype(np.float32))
            assert view.nodes[0] == 0
            assert not view.tear.any(), f"face {k}: {int(view.tear.sum())} tear pixels at the node centre"
            # Tear coverage as the harness counts it: every pixel where the node saw geometry is
            # real geometry, none is claimed by the sky pass.
            lost = nodes[0].hit[k] & (view.tear | view.background)
            assert not lost.any(), f"face {k}: {int(lost.sum())} hit pixels not drawn as real geometry"
            assert err.max() <= ATOL, f"face {k}: {int((err > ATOL).sum())} pixels off, worst {err.max():.3g}"


def test_skipped_face_does_not_blacken_its_neighbours_edges(gl_ctx):
    """Skip +X (face 0): the +Z, +Y, -Y and -Z faces' borders on that edge come from themselves."""
    faces = (False, True, True, True, True, True)
    node = sky_node(CENTRES[0], sky=(0.25, 0.45, 0.8), faces=faces)
    mesh = triangulate(node, method="grid")
    with GpuNode(gl_ctx, mesh, node) as g:
        for k in (2, 3, 4, 5):
            view = render(g, face_camera(node.center, k, SIZE), fill_gaps=True)
            want = own_image(node, k)
            err = np.abs(view.color - want).max(axis=-1)
            if err.max() > ATOL:
                dump_images(f"skipped_face_{k}", got=view.color, want=want, err=err.astype(np.float32))
            assert np.all(view.coverage != COVERAGE_NONE), f"face {k}: {int((view.coverage == 0).sum())} pixels undrawn"
            assert err.max() <= ATOL, f"face {k}: {int((err > ATOL).sum())} pixels off, worst {err.max():.3g}"
