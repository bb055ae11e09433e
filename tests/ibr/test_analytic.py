"""The exact ray caster (`ibr.analytic`) against truth computed another way: the geometric sphere
formula, brute force over a box's six planes, and the planar-depth convention of `ibr.cubemap`."""
from __future__ import annotations

import numpy as np
import pytest

from ibr.analytic import (CUBIC_HI, CUBIC_LO, OFFCENTRE_HI, OFFCENTRE_LO, Box, Plane, Sphere, cast_node,
                          checker_pattern, cubic_room_node, inside_sphere_node, offcentre_room_node, ray_cast)
from ibr.cubemap import AXIS, face_directions
from ibr.errors import InputError

RTOL = 1e-12


def _directions(n: int, seed: int) -> np.ndarray:
    """Random directions of random lengths (the caster must not assume unit ones)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    return d * rng.uniform(0.2, 5.0, size=(n, 1))


def _sphere_truth(o, d, c, r) -> tuple[np.ndarray, np.ndarray]:
    """Nearest positive hit on a sphere by the geometric construction: the ray's closest approach to
    the centre, then back along the unit direction by the half-chord. t in units of |d|; inf on a miss."""
    length = np.linalg.norm(d, axis=-1)
    u = d / length[:, None]
    tc = (c - o) @ u.T
    miss_sq = (c - o) @ (c - o) - tc ** 2
    half = np.sqrt(np.maximum(r * r - miss_sq, 0.0))
    near, far = tc - half, tc + half
    s = np.where(near > 0, near, far)
    s = np.where((miss_sq < r * r) & (s > 0), s, np.inf)
    return s / length, np.isfinite(s)


def _box_truth(o, d, lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """Nearest positive crossing of a box's six side rectangles, one plane at a time: t and the side
    (cube-face order); inf and -1 on a miss."""
    best_t = np.full(len(d), np.inf)
    best_side = np.full(len(d), -1)
    for k in range(3):
        others = [i for i in range(3) if i != k]
        for side, value in ((2 * k, hi[k]), (2 * k + 1, lo[k])):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (value - o[k]) / d[:, k]
            p = o + np.where(np.isfinite(t), t, 0.0)[:, None] * d
            slack = 1e-9 * (1.0 + np.abs(p[:, others]))
            on = np.all((p[:, others] >= lo[others] - slack) & (p[:, others] <= hi[others] + slack), axis=1)
            better = on & (t > 0) & (t < best_t)
            best_t = np.where(better, t, best_t)
            best_side = np.where(better, side, best_side)
    return best_t, best_side


@pytest.mark.parametrize("origin", [(0.3, -0.2, 0.1), (4.0, 1.0, -3.0), (-0.1, 2.5, 0.7)])
def test_sphere_matches_the_geometric_construction(origin):
    o, c, r = np.asarray(origin), np.array([0.5, 1.0, -0.4]), 1.3
    d = _directions(4000, 1)
    h = ray_cast([Sphere(c, r)], o, d)
    t, hit = _sphere_truth(o, d, c, r)
    np.testing.assert_array_equal(h.hit, hit)
    assert 0 < hit.mean() <= 1
    np.testing.assert_allclose(h.t[hit], t[hit], rtol=RTOL)
    assert np.all(np.isinf(h.t[~hit]))
    np.testing.assert_allclose(np.linalg.norm(h.point[hit] - c, axis=-1), r, rtol=RTOL)
    np.testing.assert_allclose(h.normal[hit], (h.point[hit] - c) / r, rtol=0, atol=1e-12)  # outward, inside too
    np.testing.assert_array_equal(h.normal[~hit], 0.0)
    np.testing.assert_array_equal(h.point[~hit], np.broadcast_to(o, h.point[~hit].shape))
    np.testing.assert_array_equal(h.surface, np.where(hit, 0, -1))


def test_sphere_behind_or_beside_the_origin_is_missed():
    s = Sphere((0.0, 0.0, -5.0), 1.0)
    h = ray_cast([s], (0.0, 0.0, 0.0), [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, -5.0], [0.0, 0.0, -2.0]])
    np.testing.assert_array_equal(h.hit, [False, False, True, True])  # behind, beside, near the rim, head on
    np.testing.assert_allclose(h.t[3], 2.0, rtol=RTOL)  # t counts lengths of the direction (here 2)


@pytest.mark.parametrize("origin", [(0.1, 0.2, -0.3), (2.9, -1.9, 3.9), (-2.0, 1.0, 0.0)])
def test_box_from_inside_is_a_room_whose_walls_face_in(origin):
    lo, hi = np.array([-3.0, -2.0, -4.0]), np.array([3.0, 2.0, 4.0])
    o, d = np.asarray(origin, dtype=np.float64), _directions(4000, 2)
    h = ray_cast([Box(lo, hi)], o, d)
    t, side = _box_truth(o, d, lo, hi)
    assert h.hit.all()
    np.testing.assert_allclose(h.t, t, rtol=RTOL)
    np.testing.assert_array_equal(h.surface, side)
    axis = side // 2
    np.testing.assert_allclose(h.point[np.arange(len(d)), axis], np.where(side % 2, lo[axis], hi[axis]), rtol=RTOL)
    assert np.all(np.einsum("ij,ij->i", h.normal, d) < 0)  # toward the origin: into the room
    np.testing.assert_array_equal(np.abs(h.normal).sum(-1), 1.0)


@pytest.mark.parametrize("origin", [(6.0, 0.5, 0.2), (-4.0, 3.0, -5.0), (0.2, -7.0, 0.1)])
def test_box_from_outside_shows_its_near_sides(origin):
    lo, hi = np.array([-1.0, -0.5, -2.0]), np.array([1.5, 0.5, 1.0])
    o, d = np.asarray(origin, dtype=np.float64), _directions(20000, 3)
    h = ray_cast([Box(lo, hi)], o, d)
    t, side = _box_truth(o, d, lo, hi)
    np.testing.assert_array_equal(h.hit, np.isfinite(t))
    assert 0.001 < h.hit.mean() < 0.5
    np.testing.assert_allclose(h.t[h.hit], t[h.hit], rtol=RTOL)
    np.testing.assert_array_equal(h.surface, side)
    assert np.all(np.einsum("ij,ij->i", h.normal[h.hit], d[h.hit]) < 0)  # toward the origin: out of the box


def test_open_sides_let_rays_through():
    lo, hi = np.array([-3.0, -2.0, -4.0]), np.array([3.0, 2.0, 4.0])
    d = _directions(4000, 4)
    closed = ray_cast([Box(lo, hi)], (0.0, 0.0, 0.0), d)
    open_ = ray_cast([Box(lo, hi, open_sides=(2,))], (0.0, 0.0, 0.0), d)
    np.testing.assert_array_equal(open_.hit, closed.surface != 2)  # out through the ceiling: the sky
    np.testing.assert_array_equal(open_.t[open_.hit], closed.t[open_.hit])
    assert not open_.hit.all()
    # From outside through an open side, the ray meets the inside of the side it leaves by.
    h = ray_cast([Box(lo, hi, open_sides=(0,))], (10.0, 0.0, 0.0), [[-1.0, 0.0, 0.0], [-1.0, 0.0, 0.5]])
    np.testing.assert_allclose(h.t, [13.0, 8.0], rtol=RTOL)
    np.testing.assert_array_equal(h.surface, [1, 4])  # the -X side; the +Z side at z = 4
    np.testing.assert_array_equal(h.normal, [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def test_rectangle_of_a_plane_and_its_side():
    rect = Plane(2, offset=1.0, lo=(-1.0, 0.0), hi=(2.0, 3.0))
    d = _directions(4000, 5)
    for origin in ((0.0, 1.0, 4.0), (0.5, 1.0, -2.0)):
        o = np.asarray(origin)
        h = ray_cast([rect], o, d)
        with np.errstate(divide="ignore"):
            t = (1.0 - o[2]) / d[:, 2]
        p = o + t[:, None] * d
        want = (t > 0) & (p[:, 0] >= -1.0) & (p[:, 0] <= 2.0) & (p[:, 1] >= 0.0) & (p[:, 1] <= 3.0)
        np.testing.assert_array_equal(h.hit, want)
        assert want.any()
        np.testing.assert_allclose(h.t[want], t[want], rtol=RTOL)
        np.testing.assert_array_equal(h.normal[want], np.broadcast_to([0.0, 0.0, np.sign(o[2] - 1.0)], (want.sum(), 3)))
    # A ray in the plane's direction never meets it.
    assert not ray_cast([Plane(0)], (1.0, 0.0, 0.0), [[0.0, 1.0, 0.0]]).hit.any()


def test_nearest_primitive_wins_and_surfaces_are_numbered_in_scene_order():
    scene = [Box((-5.0, -5.0, -5.0), (5.0, 5.0, 5.0)), Sphere((0.0, 0.0, -2.0), 0.5), Plane(1, offset=-1.0)]
    h = ray_cast(scene, (0.0, 0.0, 0.0), [[0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(h.t, [1.5, 5.0, 1.0, 5.0], rtol=RTOL)
    np.testing.assert_array_equal(h.surface, [6, 4, 7, 0])  # sphere, +Z wall, plane, +X wall
    # On a tie the earlier primitive wins.
    twins = [Plane(2, offset=-1.0), Box((-1.0, -1.0, -3.0), (1.0, 1.0, -1.0))]
    np.testing.assert_array_equal(ray_cast(twins, (0.0, 0.0, 0.0), [[0.0, 0.0, -1.0]]).surface, [0])
    np.testing.assert_array_equal(ray_cast(twins[::-1], (0.0, 0.0, 0.0), [[0.0, 0.0, -1.0]]).surface, [4])


def test_node_depth_is_planar_and_places_every_hit_on_the_surface():
    """Hit point = centre + Z * d, d = face_directions with its major component +-1; Z is the distance
    along the face's axis."""
    s, centre = 17, np.array([0.4, -0.3, 0.2])
    sphere = Sphere((1.5, 0.2, -1.0), 0.7)
    lo, hi = np.array([-3.0, -2.0, -4.0]), np.array([3.0, 2.5, 4.0])
    node = cast_node([Box(lo, hi, open_sides=(2,)), sphere], centre, s, shade=checker_pattern,
                     sky=lambda d: np.full(d.shape, 0.25))
    d = face_directions(s)
    np.testing.assert_array_equal(np.abs(d).max(axis=-1), 1.0)
    np.testing.assert_array_equal(np.abs(np.einsum("fijk,fk->fij", d, AXIS)), 1.0)
    hit = node.hit
    assert 0.5 < hit.mean() < 1.0
    p = centre + np.where(hit, node.depth, 0.0)[..., None].astype(np.float64) * d
    np.testing.assert_allclose(np.einsum("fijk,fk->fij", p - centre, AXIS)[hit], node.depth[hit], rtol=1e-7)
    on_sphere = np.abs(np.linalg.norm(p - sphere.center, axis=-1) - sphere.radius) < 1e-5
    inside = (p >= lo - 1e-5) & (p <= hi + 1e-5)
    on_wall = np.all(inside, axis=-1) & np.any((np.abs(p - lo) < 1e-5) | (np.abs(p - hi) < 1e-5), axis=-1)
    assert np.all((on_sphere | on_wall)[hit])
    assert on_sphere[hit].sum() > 10
    # The sky: through the open ceiling, depth inf, normal zero, the sky's colour.
    assert np.all(d[~hit][:, 1] > 0)
    assert np.all(np.isinf(node.depth[~hit])) and np.all(node.normal[~hit] == 0)
    np.testing.assert_array_equal(node.color[~hit], 0.25)
    np.testing.assert_allclose(np.linalg.norm(node.normal[hit], axis=-1), 1.0, rtol=1e-6)


def test_relative_scenes_move_with_the_centre():
    far = np.array([1e6, -2e6, 3e6])
    near = offcentre_room_node(9, sphere=((1.5, 0.3, -1.0), 0.8))
    moved = offcentre_room_node(9, center=far, sphere=((1.5, 0.3, -1.0), 0.8))
    np.testing.assert_array_equal(moved.center, far)
    for name in ("color", "depth", "hit", "normal"):
        np.testing.assert_array_equal(getattr(moved, name), getattr(near, name))
    world = cast_node([Box(OFFCENTRE_LO + far, OFFCENTRE_HI + far)], far, 9)
    np.testing.assert_allclose(world.depth, offcentre_room_node(9, center=far).depth, rtol=1e-9)


def test_reference_scenes():
    # Face centres look down the axes: planar depth is the distance to each wall.
    room = offcentre_room_node(9)
    np.testing.assert_array_equal(room.depth[:, 4, 4], [5.0, 3.0, 2.5, 1.5, 3.0, 4.0])
    assert room.hit.all()
    cubic = cubic_room_node(9, sphere=False)
    np.testing.assert_allclose(cubic.depth[:, 4, 4], [CUBIC_HI[0], -CUBIC_LO[0], CUBIC_HI[1], -CUBIC_LO[1],
                                                      CUBIC_HI[2], -CUBIC_LO[2]], rtol=1e-7)
    assert not np.array_equal(cubic_room_node(9).depth, cubic.depth)
    ball = inside_sphere_node(9)
    p = face_directions(9) * ball.depth[..., None].astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(p - (1.0, 0.5, -0.3), axis=-1), 4.0, rtol=1e-6)


@pytest.mark.parametrize("make", [
    lambda: Sphere((0.0, 0.0, 0.0), 0.0), lambda: Sphere((0.0, np.nan, 0.0), 1.0),
    lambda: Box((0.0, 0.0, 0.0), (1.0, 0.0, 1.0)), lambda: Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), open_sides=(6,)),
    lambda: Plane(3), lambda: Plane(2, lo=(1.0, 0.0), hi=(0.0, 1.0)),
    lambda: ray_cast([], (0.0, 0.0, 0.0), np.zeros((4, 2))), lambda: ray_cast([], (0.0, 0.0), np.zeros((4, 3))),
], ids=["radius", "centre", "flat_box", "side", "axis", "bounds", "directions", "origin"])
def test_bad_input_is_rejected(make):
    with pytest.raises(InputError):
        make()
