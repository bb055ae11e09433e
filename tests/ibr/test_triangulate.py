"""Triangulation of synthetic cube maps whose depth is known in closed form (box room, sphere)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ibr.analytic import OFFCENTRE_SPHERE, inside_sphere_node, offcentre_room_node
from ibr.cubemap import AXIS, face_directions
from ibr.node import Node
from ibr.triangulation import METHODS, reprojection_scale, skirt_samples, triangulate
from ibr.triangulation.samples import _canonical_hits, _skirt
from tests.ibr.synthetic import RED, centred_cube_node, plane_node


def on_sphere(points: np.ndarray) -> np.ndarray:
    """Whether node-relative points lie on OFFCENTRE_SPHERE (float32 vertices: a loose tolerance)."""
    return np.abs(np.linalg.norm(points - np.asarray(OFFCENTRE_SPHERE[0]), axis=-1) - OFFCENTRE_SPHERE[1]) < 1e-4


def ray_mesh_inverse_depth(mesh, face: int, dirs: np.ndarray) -> np.ndarray:
    """1/Z where each ray from the centre (major-axis component 1 on ``face``) first meets the
    face's triangles, brute force (Moller-Trumbore); NaN where it meets none."""
    tri = mesh.triangles[mesh.face_offsets[face]:mesh.face_offsets[face + 1]]
    p = mesh.vertices.astype(np.float64)[tri]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    h = np.cross(dirs[:, None, :], e2[None])
    det = np.einsum("tj,rtj->rt", e1, h)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        sv = -p[None, :, 0]
        u = np.einsum("rtj,rtj->rt", np.broadcast_to(sv, h.shape), h) * inv
        q = np.cross(np.broadcast_to(sv, h.shape), e1[None])
        v = np.einsum("rj,rtj->rt", dirs, q) * inv
        t = np.einsum("tj,rtj->rt", e2, q) * inv
    eps = 1e-9  # samples on shared edges belong to both triangles
    with np.errstate(invalid="ignore"):
        ok = (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (t > 0)
    t = np.where(ok, t, np.inf).min(axis=1)
    return np.where(np.isfinite(t), 1.0 / t, np.nan)


def test_invalid_options_raise():
    node = offcentre_room_node(17)
    with pytest.raises(ValueError, match="topdown, bottomup, grid"):
        triangulate(node, method="delaunay")
    for bad in (0.0, -1.0, float("nan"), float("inf"), "0.5"):
        with pytest.raises(ValueError, match="max_error"):
            triangulate(node, max_error=bad)
    for bad in (0, 1, 2.5, True):
        with pytest.raises(ValueError, match="max_triangles"):
            triangulate(node, max_triangles=bad)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("bound", [0.2, 1.0])
def test_measured_error_within_bound_and_true(method, bound):
    node = offcentre_room_node(33, sphere=OFFCENTRE_SPHERE)
    mesh = triangulate(node, method=method, max_error=bound)
    st = mesh.stats
    assert st.method == method and st.error_unit == "px" and st.uncovered == 0
    assert st.measured_max <= bound * (1 + 1e-9)
    assert 0.0 <= st.measured_mean <= st.measured_max
    # Independent check: cast rays from the centre at random samples against the mesh triangles
    # and compare with the analytic depth the node was built from.
    rng = np.random.default_rng(7)
    dirs_all = face_directions(33)
    scale = reprojection_scale(node)
    worst = 0.0
    for k in range(6):
        idx = rng.choice(33 * 33, size=120, replace=False)
        dirs = dirs_all[k].reshape(-1, 3)[idx]
        got = ray_mesh_inverse_depth(mesh, k, dirs)
        true = 1.0 / node.depth[k].reshape(-1)[idx].astype(np.float64)
        assert not np.isnan(got).any(), "a hit sample's ray misses the mesh"
        worst = max(worst, float(np.max(np.abs(got - true)) * scale))
    # float32 vertices and float32 stored depth: 1e-4 px of slack.
    assert worst <= bound + 1e-4
    assert worst <= st.measured_max + 1e-4


@pytest.mark.parametrize("method", ["topdown", "bottomup", "collapse"])
def test_triangle_count_shrinks_as_bound_loosens(method):
    node = offcentre_room_node(33, sphere=OFFCENTRE_SPHERE)
    counts = [triangulate(node, method=method, max_error=b).num_triangles for b in (0.02, 0.2, 2.0)]
    assert counts[0] >= counts[1] >= counts[2]
    assert counts[2] < counts[0]
    grid = triangulate(node, method="grid").num_triangles
    assert counts[0] < grid


def test_planar_walls_give_two_triangles_per_face():
    node = centred_cube_node(33)
    mesh = triangulate(node, method="bottomup", max_error=0.01)
    assert mesh.num_triangles == 12
    assert mesh.stats.measured_max < 1e-5  # planar walls: only float32 rounding
    assert np.array_equal(np.diff(mesh.face_offsets), np.full(6, 2))


@pytest.mark.parametrize("method", METHODS)
def test_tears_exactly_at_sphere_silhouette(method):
    s = 33
    plain = triangulate(offcentre_room_node(s), method=method, max_error=0.5)
    assert plain.stats.tear_triangles == 0  # creases and grazing walls are not tears
    mesh = triangulate(offcentre_room_node(s, sphere=OFFCENTRE_SPHERE), method=method, max_error=0.5)
    p = mesh.vertices.astype(np.float64)[mesh.triangles]
    sph = on_sphere(p)
    straddles = sph.any(axis=1) & ~sph.all(axis=1)
    assert mesh.stats.tear_triangles == int(mesh.tear.sum()) > 0
    # Every tear joins the sphere to the room, and every triangle that does so is a tear.
    np.testing.assert_array_equal(mesh.tear, straddles)
    # Every analytic silhouette (a sphere sample next to a wall sample) is covered by a tear:
    # in the grid mesh each such neighbour pair is the edge of a tear triangle.
    if method == "grid":
        node = offcentre_room_node(s, sphere=OFFCENTRE_SPHERE)
        pts = (face_directions(s) * node.depth[..., None].astype(np.float64)).astype(np.float32)
        on = on_sphere(pts.astype(np.float64))
        key = lambda a, b: frozenset((a.tobytes(), b.tobytes()))
        silhouette = set()
        for k in range(6):
            for (r0, c0), (r1, c1) in (((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
                                       ((slice(0, -1), slice(None)), (slice(1, None), slice(None)))):
                diff = on[k][r0, c0] != on[k][r1, c1]
                for a, b in zip(pts[k][r0, c0][diff], pts[k][r1, c1][diff]):
                    silhouette.add(key(a, b))
        tear_edges = {key(mesh.vertices[t[a]], mesh.vertices[t[b]])
                      for t in mesh.triangles[mesh.tear] for a, b in ((0, 1), (1, 2), (2, 0))}
        assert len(silhouette) > 40
        assert silhouette <= tear_edges


@pytest.mark.parametrize("method", METHODS)
def test_seams_share_bit_identical_vertices(method):
    mesh = triangulate(offcentre_room_node(33, sphere=OFFCENTRE_SPHERE), method=method, max_error=0.5)
    v = mesh.vertices
    # Shared border samples are one vertex: no two vertices sit at the same position.
    assert np.unique(v, axis=0).shape[0] == v.shape[0]
    dirs = v / np.abs(v).max(axis=1, keepdims=True)
    for a in range(6):
        for b in range(a + 1, 6):
            ax_a, ax_b = np.argmax(np.abs(AXIS[a])), np.argmax(np.abs(AXIS[b]))
            if ax_a == ax_b:
                continue
            on_edge = (np.abs(dirs @ AXIS[a] - 1) < 1e-6) & (np.abs(dirs @ AXIS[b] - 1) < 1e-6)
            used = []
            for k in (a, b):
                t = mesh.triangles[mesh.face_offsets[k]:mesh.face_offsets[k + 1]]
                ids = np.unique(t)
                used.append(set(ids[on_edge[ids]].tolist()))
            # Both faces put the same vertices along their common edge: the same segments.
            assert used[0] == used[1] and len(used[0]) >= 2, (a, b)


def test_quality_is_cosine_to_the_view_ray():
    cube = triangulate(centred_cube_node(33), method="grid")
    c = cube.vertices.astype(np.float64)[cube.triangles].mean(axis=1)
    k = np.repeat(np.arange(6), np.diff(cube.face_offsets))
    # Each wall is perpendicular to its face axis: |N.V| is the cosine between axis and centroid ray.
    expected = np.abs(np.einsum("ij,ij->i", AXIS[k], c)) / np.linalg.norm(c, axis=1)
    np.testing.assert_allclose(cube.quality, expected, atol=1e-5)  # float32 quality
    assert cube.quality.max() > 0.9995  # the triangles at a face centre face the node straight on
    room = triangulate(offcentre_room_node(33), method="bottomup", max_error=0.5)
    p = room.vertices.astype(np.float64)[room.triangles]
    c = p.mean(axis=1)
    # Analytic wall normal: the axis along which the triangle's vertices are constant.
    spread = np.ptp(p, axis=1)
    wall_axis = np.argmin(spread, axis=1)
    flat = spread.min(axis=1) < 1e-6  # cells that straddle a crease are on no single wall
    expected = np.abs(c[np.arange(c.shape[0]), wall_axis]) / np.linalg.norm(c, axis=1)
    assert flat.mean() > 0.5
    np.testing.assert_allclose(room.quality[flat], expected[flat], atol=1e-5)
    assert room.quality.min() < 0.5  # the room is off-centre: some walls are seen obliquely


@pytest.mark.parametrize("method", METHODS)
def test_far_from_origin_keeps_node_relative_vertices(method):
    near = triangulate(offcentre_room_node(17, sphere=OFFCENTRE_SPHERE), method=method)
    far_node = offcentre_room_node(17, center=(1e6, -2e6, 3e6), sphere=OFFCENTRE_SPHERE)
    far = triangulate(far_node, method=method)
    np.testing.assert_array_equal(far.center, far_node.center)
    np.testing.assert_array_equal(far.vertices, near.vertices)
    np.testing.assert_array_equal(far.triangles, near.triangles)
    # Vertices are the analytic hit points relative to the centre, to float32 precision.
    d = face_directions(17)
    pts = (d * far_node.depth[..., None].astype(np.float64)).reshape(-1, 3)
    dist = np.min(np.linalg.norm(far.vertices[:, None, :].astype(np.float64) - pts[None], axis=2), axis=1)
    assert dist.max() < 1e-5


@pytest.mark.parametrize("method", METHODS)
def test_mesh_layout(method):
    node = offcentre_room_node(17, sphere=OFFCENTRE_SPHERE)
    mesh = triangulate(node, method=method)
    assert mesh.vertices.dtype == np.float32 and mesh.colors.dtype == np.float32
    assert mesh.triangles.dtype == np.int32 and mesh.face_offsets.dtype == np.int64
    assert mesh.face_offsets[0] == 0 and mesh.face_offsets[-1] == mesh.num_triangles
    assert np.all(np.diff(mesh.face_offsets) > 0)
    assert mesh.tear.shape == mesh.quality.shape == (mesh.num_triangles,)
    assert np.all((mesh.quality >= 0) & (mesh.quality <= 1))
    # Each vertex's colour is the node's colour at the sample in its direction.
    d = face_directions(17)
    pts = (d * node.depth[..., None].astype(np.float64)).reshape(-1, 3)
    near = np.argmin(np.linalg.norm(mesh.vertices[:, None, :] - pts[None], axis=2), axis=1)
    np.testing.assert_array_equal(mesh.colors, node.color.reshape(-1, 3)[near])
    for k in range(6):
        t = mesh.triangles[mesh.face_offsets[k]:mesh.face_offsets[k + 1]]
        np.testing.assert_allclose(mesh.face_depth_max[k],
                                   (mesh.vertices[np.unique(t)].astype(np.float64) @ AXIS[k]).max())


def test_background_triangles_are_dropped():
    node = offcentre_room_node(17, sphere=OFFCENTRE_SPHERE)
    hit = node.hit.copy()
    hit[0, 5:9, 5:9] = False  # a hole in the +X face
    faces = (True, True, True, True, False, True)  # +Z holds no data
    holed = Node(node.center, node.color, node.depth, hit, node.normal, faces)
    # The hole's outer ring borders hits: it is the skirt, geometry; its inside is pure background.
    hole = face_directions(17)[0, 6:8, 6:8].reshape(-1, 3)
    for method in METHODS:
        mesh = triangulate(holed, method=method)
        assert mesh.face_offsets[5] == mesh.face_offsets[4]  # no triangle for +Z
        assert mesh.face_depth_max[4] == 0.0
        dirs = mesh.vertices / np.abs(mesh.vertices).max(axis=1, keepdims=True)
        assert np.min(np.abs(dirs[:, None, :] - hole[None]).max(axis=2)) > 1e-3, "vertex in the hole"
        assert mesh.stats.uncovered == 0
        assert mesh.stats.measured_max <= 0.5 * (1 + 1e-9)


@pytest.mark.parametrize("method", ["topdown", "bottomup"])
def test_budget_is_met_and_error_reported(method):
    node = offcentre_room_node(33, sphere=OFFCENTRE_SPHERE)
    free = triangulate(node, method=method, max_error=0.05)
    budget = int(free.num_triangles * 0.8)
    capped = triangulate(node, method=method, max_error=0.05, max_triangles=budget)
    assert capped.num_triangles <= budget
    assert capped.stats.measured_max > free.stats.measured_max
    with pytest.raises(ValueError, match="max_triangles=10 "):
        triangulate(node, method=method, max_triangles=10)


def test_collapse_reduces_planar_walls_to_two_triangles_per_face():
    # Only the cube corners must stay: every other vertex of a plane collapses without error.
    mesh = triangulate(centred_cube_node(33), method="collapse", max_error=0.01)
    assert mesh.num_triangles == 12
    assert mesh.stats.measured_max < 1e-5  # planar walls: only float32 rounding
    assert np.array_equal(np.diff(mesh.face_offsets), np.full(6, 2))


@pytest.mark.parametrize("bound", [0.1, 0.5])
def test_collapse_error_within_bound_on_a_smooth_surface(bound):
    node = inside_sphere_node(33)
    mesh = triangulate(node, method="collapse", max_error=bound)
    assert mesh.stats.uncovered == 0 and mesh.stats.measured_max <= bound
    # Every sample's ray against the mesh, compared with the analytic depth the node was built from.
    dirs = face_directions(33)
    scale = reprojection_scale(node)
    for k in range(6):
        got = ray_mesh_inverse_depth(mesh, k, dirs[k].reshape(-1, 3))
        true = 1.0 / node.depth[k].reshape(-1).astype(np.float64)
        assert not np.isnan(got).any(), "a sample's ray misses the mesh"
        # float32 vertices and float32 stored depth: 1e-4 px of slack.
        assert np.max(np.abs(got - true)) * scale <= bound + 1e-4


@pytest.mark.parametrize("node", [inside_sphere_node(65), offcentre_room_node(65)], ids=["sphere", "room"])
def test_collapse_needs_at_most_half_of_topdowns_triangles_at_equal_error(node):
    mesh = triangulate(node, method="collapse", max_error=0.5)
    # topdown at collapse's measured error: the same accuracy.
    top = triangulate(node, method="topdown", max_error=mesh.stats.measured_max)
    assert top.stats.measured_max <= mesh.stats.measured_max
    assert mesh.num_triangles <= 0.5 * top.num_triangles
    assert mesh.num_triangles <= triangulate(node, method="bottomup", max_error=0.5).num_triangles


def _scaled(node: Node, factor: float) -> Node:
    return Node(node.center * factor, node.color, (node.depth.astype(np.float64) * factor).astype(np.float32),
                node.hit, node.normal, node.faces)


def test_collapse_is_scale_invariant():
    node = offcentre_room_node(33, sphere=OFFCENTRE_SPHERE)
    ref = triangulate(node, method="collapse")
    for factor in (2.0 ** -10, 2.0 ** 20):  # exact in float: the same mesh, bit for bit
        got = triangulate(_scaled(node, factor), method="collapse")
        np.testing.assert_array_equal(got.triangles, ref.triangles)
        np.testing.assert_array_equal(got.vertices, (ref.vertices.astype(np.float64) * factor).astype(np.float32))
        assert got.stats.measured_max == pytest.approx(ref.stats.measured_max, rel=1e-9)
    for factor in (1e-3, 1e6):
        # Scaled float32 depths round differently (~3e-7 px of error), which can flip a collapse whose
        # error sits at the bound; the mesh stays within a few triangles and within the bound.
        got = triangulate(_scaled(node, factor), method="collapse")
        assert abs(got.num_triangles - ref.num_triangles) <= 0.03 * ref.num_triangles
        assert got.stats.measured_max <= 0.5 and got.stats.uncovered == 0


def test_collapse_takes_no_budget():
    with pytest.raises(ValueError, match="max_triangles"):
        triangulate(offcentre_room_node(17), method="collapse", max_triangles=1000)


def test_skirt_samples_are_the_skirt_the_triangulation_builds():
    # skirt_samples takes a shortcut (a dilation of the hits, joined over each sample's copies); the
    # triangulation's own skirt (`_skirt`, nearest hit neighbour per copy) is the reference.
    plane = plane_node((0.0, 0.0, 3.0), RED)  # a horizon against the sky on four faces, seams included
    for node in (plane, dataclasses.replace(plane, faces=(True, False, True, True, False, True))):
        present, canon, hit, depth, normal = _canonical_hits(node)
        expected = _skirt(node.size, canon, hit, depth, normal)[0] & present[:, None, None]
        assert expected.any()
        np.testing.assert_array_equal(skirt_samples(node), expected)
