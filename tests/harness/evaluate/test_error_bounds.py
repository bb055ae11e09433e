"""`harness.evaluate.error_bounds`: node bounds from a bound in view pixels, against independent geometry."""
from __future__ import annotations

import math

import numpy as np
import pytest

from harness.evaluate.error_bounds import node_error_bounds, view_gain
from harness.errors import UserError
from harness.evaluate.config import RunConfig, triangulation_label
from ibr.analytic import inside_sphere_node
from ibr.camera import Camera
from ibr.cubemap import face_directions
from ibr.errors import InputError
from ibr.triangulation import reprojection_scale, triangulate
from tests.ibr.synthetic import centred_cube_node


def _mesh_depth(mesh, d: np.ndarray) -> np.ndarray:
    """Ray parameter along each direction ``d`` (n, 3) from the node centre to the nearest non-tear triangle
    (Moller-Trumbore, brute force); inf where none."""
    v = mesh.vertices.astype(np.float64)[mesh.triangles[~mesh.tear]]
    a, e1, e2 = v[:, 0], v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
    out = np.full(len(d), np.inf)
    for i in range(0, len(d), 256):
        r = d[i:i + 256, None, :]
        p = np.cross(r, e2)
        det = np.einsum("ntk,tk->nt", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = -a
            uu = np.einsum("tk,ntk->nt", s, p) / det
            qv = np.cross(s, e1)
            vv = np.einsum("ntk,tk->nt", r, qv) / det
            t = np.einsum("tk,tk->t", e2, qv) / det
        ok = (uu >= -1e-9) & (vv >= -1e-9) & (uu + vv <= 1 + 1e-9) & (t > 0)
        out[i:i + 256] = np.where(ok, t, np.inf).min(axis=1)
    return out


def test_a_wall_seen_straight_on_has_the_stereo_disparity_as_its_gain():
    # Every wall of the cube room is 2 from the node centre; an eye moved by t parallel to the -z wall and
    # looking at it straight on sees a depth error delta shift every point by F t delta pixels.
    node, t = centred_cube_node(33), 0.3
    cam = Camera((t, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0), 60.0, 200, 150)
    focal = cam.width / (2 * math.tan(math.radians(30.0)))
    assert view_gain(node, cam) == pytest.approx(focal * t, rel=1e-9)
    bound, = node_error_bounds([node], [cam], view_error_px=0.5, floor_px=1e-6, ceiling_px=1e6)
    assert bound == pytest.approx(0.5 * reprojection_scale(node) / (focal * t), rel=1e-9)


def test_the_gain_is_the_projected_shift_of_a_perturbed_depth():
    node = inside_sphere_node(17)
    cam = Camera.look_at((0.4, -0.2, 0.3), (-1.0, 0.5, -2.0), fov=70.0, width=90, height=60)
    d = face_directions(node.size)[node.hit]
    z = node.depth[node.hit].astype(np.float64)
    delta = 1e-7
    before, depth = cam.project(node.center + d * z[:, None])
    after, _ = cam.project(node.center + d / (1 / z + delta)[:, None])
    inside = (depth > 0) & np.all((before >= 0) & (before <= [cam.width, cam.height]), axis=1)
    shift = np.linalg.norm(after - before, axis=1)[inside] / delta
    assert view_gain(node, cam) == pytest.approx(shift.max(), rel=1e-4)


def test_the_derived_bound_keeps_every_visible_sample_within_the_view_bound():
    node = inside_sphere_node(33)
    cams = [Camera.look_at(eye, (0.0, 0.0, -3.0), fov=60.0, width=160, height=120)
            for eye in ((0.5, 0.0, 0.0), (0.0, 0.7, 0.2))]
    eps = 0.5
    bound, = node_error_bounds([node], cams, view_error_px=eps)
    assert bound < 0.5  # these views are further out than the node unit's baseline
    mesh = triangulate(node, method="bottomup", max_error=bound)
    d = face_directions(node.size)[node.hit]
    z = node.depth[node.hit].astype(np.float64)
    z_mesh = _mesh_depth(mesh, d)
    drawn = np.isfinite(z_mesh)
    assert drawn.mean() > 0.99
    worst = 0.0
    for cam in cams:
        true, depth = cam.project(node.center + d[drawn] * z[drawn, None])
        meshed, _ = cam.project(node.center + d[drawn] * z_mesh[drawn, None])
        inside = (depth > 0) & np.all((true >= 0) & (true <= [cam.width, cam.height]), axis=1)
        worst = max(worst, float(np.linalg.norm(meshed - true, axis=1)[inside].max()))
    assert 0 < worst <= eps * 1.01  # first order in the depth error: a hair of slack


def test_bounds_are_clamped_and_nodes_no_view_draws_get_the_ceiling():
    near, far = centred_cube_node(17), centred_cube_node(17)
    far = type(far)(np.array([50.0, 0.0, 0.0]), far.color, far.depth, far.hit, far.normal)
    at_centre = Camera((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0), 60.0, 64, 64)
    off = Camera((1.9, 0.0, 1.9), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0), 60.0, 4096, 4096)
    assert node_error_bounds([near, far], [at_centre], view_error_px=1.0, nodes_per_view=1) == (2.0, 2.0)
    low, _ = node_error_bounds([near, far], [off], view_error_px=1e-3, nodes_per_view=1, floor_px=0.02)
    assert low == 0.02
    with pytest.raises(InputError, match="view_error_px"):
        node_error_bounds([near], [off], view_error_px=0.0)
    with pytest.raises(InputError, match="floor_px"):
        node_error_bounds([near], [off], view_error_px=1.0, floor_px=3.0, ceiling_px=2.0)


def test_run_config_names_the_error_spaces_and_provenance_says_which():
    assert RunConfig().error_space == "node"
    with pytest.raises(UserError, match="node, path"):
        RunConfig(error_space="view")
    assert triangulation_label("bottomup", 0.5, "node") == "bottomup 0.5 px"  # the committed baselines' string
    assert triangulation_label("bottomup", 0.5, "path") == "bottomup 0.5 view px"
