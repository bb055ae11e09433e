"""Mitsuba reference renders against analytic geometry: orientation, planar depth, seams, culling."""
from __future__ import annotations

import numpy as np
import pytest

from harness.render.cache import Cache
from harness.errors import UserError
from harness.render.mitsuba import (Frame, needed_faces, read_frame, render_node, render_truth, scene_hash,
                            validate_nodes, write_frame)
from harness.scene.spec import load_scene
from ibr.analytic import cubic_room_node
from ibr.camera import Camera
from ibr.cubemap import AXIS, FACE_NAMES, RIGHT, UP, direction_to_face, face_directions
from ibr.node import read_node, write_node
from ibr.tolerances import tol
from tests.harness.scenes import WALL_RADIANCE, emitter, markers_xml, room_depth, room_xml, write_scene, xml_vec
from tests.images import dump_images

pytestmark = pytest.mark.slow  # every test renders with Mitsuba

CENTER = (0.3, -0.2, 0.5)


@pytest.fixture(scope="module")
def room(tmp_path_factory, mitsuba_variant):
    """The room scene with one node at CENTER, rendered at 32 px, and its spec."""
    spec = load_scene(write_scene(tmp_path_factory.mktemp("room"), room_xml(), nodes=[CENTER],
                                  face_resolution=32))
    return spec, render_node(spec, 0, variant=mitsuba_variant, cache=Cache(None))


def test_room_depth_matches_analytic_planar_depth_on_every_face(room):
    spec, node = room
    z, _ = room_depth(CENTER, face_directions(node.size))
    assert node.hit.all(), "a closed room leaves no background"
    rel = np.abs(node.depth - z) / z
    if rel.max() > tol.depth_rel:
        dump_images("room_depth", rel=rel.reshape(-1, node.size))
    # Corners included: the geometry pass samples the exact edge-to-edge pixel-centre rays.
    np.testing.assert_array_less(rel, tol.depth_rel)
    assert rel[:, [0, 0, -1, -1], [0, -1, 0, -1]].max() < tol.depth_rel


def test_room_colour_and_normals_are_those_of_the_wall_hit(room):
    spec, node = room
    _, wall = room_depth(CENTER, face_directions(node.size))
    # Pixels straddling a wall edge mix two colours under the box filter: compare the rest.
    interior = np.ones_like(wall, bool)
    for ax in (1, 2):
        interior &= np.roll(wall, 1, ax) == wall
        interior &= np.roll(wall, -1, ax) == wall
    np.testing.assert_allclose(node.color[interior], WALL_RADIANCE[wall[interior]], atol=1e-5)
    # Inward-facing walls: each normal is minus the axis of the wall it belongs to.
    np.testing.assert_allclose(node.normal[interior], -AXIS[wall[interior]], atol=1e-5)


def test_neighbouring_faces_agree_on_shared_border_samples(room):
    _, node = room
    s = node.size
    d = face_directions(s)
    pairs = 0
    for k in range(6):
        border = np.zeros((s, s), bool)
        border[[0, -1], :] = border[:, [0, -1]] = True
        for j in range(6):
            a = np.argmax(np.abs(AXIS[j]))
            on_j = np.isclose(d[k, ..., a] * AXIS[j, a], 1.0) & border & (j != k)
            if not on_j.any():
                continue
            dk = d[k][on_j]
            col = np.rint((dk @ RIGHT[j] + 1) / 2 * (s - 1)).astype(int)
            row = np.rint((-(dk @ UP[j]) + 1) / 2 * (s - 1)).astype(int)
            np.testing.assert_allclose(d[j, row, col], dk, atol=1e-12)  # the same ray
            np.testing.assert_allclose(node.depth[j, row, col], node.depth[k][on_j], rtol=1e-6)
            np.testing.assert_array_equal(node.hit[j, row, col], node.hit[k][on_j])
            diff = np.abs(node.color[j, row, col] - node.color[k][on_j]).max(axis=-1)
            # Colour is a box average over each face's own pixel square around the shared sample:
            # equal except where a wall edge crosses one of the two squares.
            assert np.median(diff) < 1e-5 and np.mean(diff > 0.05) < 0.15, (k, j, diff)
            pairs += 1
    assert pairs == 24  # 12 cube edges, seen from both faces


def test_markers_land_at_the_centre_of_the_right_face(tmp_path, mitsuba_variant):
    c = (0.1, 0.2, -0.3)
    spec = load_scene(write_scene(tmp_path, markers_xml(c), nodes=[c], face_resolution=33))
    node = render_node(spec, 0, variant=mitsuba_variant, cache=Cache(None))
    face, fr, fc = direction_to_face(AXIS)
    np.testing.assert_array_equal(face, np.arange(6))
    rows, cols = np.rint(fr * (node.size - 1)).astype(int), np.rint(fc * (node.size - 1)).astype(int)
    got = node.color[face, rows, cols]
    if not np.allclose(got, WALL_RADIANCE, atol=1e-4):
        dump_images("markers", cube=node.color.reshape(-1, node.size, 3))
    np.testing.assert_allclose(got, WALL_RADIANCE, atol=1e-4)
    # Each marker is seen in its own face only, a near-circle around the centre (no flip).
    for k in range(6):
        lit = node.hit[k]
        rr, cc = np.nonzero(lit)
        assert abs(rr.mean() - 16) < 0.5 and abs(cc.mean() - 16) < 0.5, FACE_NAMES[k]
        assert not np.any(np.all(np.isclose(node.color[np.arange(6) != k], WALL_RADIANCE[k], atol=1e-3), -1))
    # Sphere normals at the centre pixel point back at the node centre.
    np.testing.assert_allclose(node.normal[face, rows, cols], -AXIS, atol=1e-4)
    np.testing.assert_allclose(node.depth[face, rows, cols], 2.0 - 0.3, rtol=tol.depth_rel)


def test_node_exr_round_trip_is_exact(room, tmp_path):
    _, node = room
    write_node(tmp_path / "n.exr", node)
    back = read_node(tmp_path / "n.exr")
    for name in ("color", "depth", "hit", "normal", "center"):
        np.testing.assert_array_equal(getattr(back, name), getattr(node, name), err_msg=name)
    assert back.faces == node.faces
    assert back.meta["scene_hash"] == node.meta["scene_hash"] and back.meta["variant"] == node.meta["variant"]


def test_oblique_plane_depth_and_background(tmp_path, mitsuba_variant):
    n = np.array([1.0, 2.0, 3.0]) / np.linalg.norm([1.0, 2.0, 3.0])
    c, h, half = np.array([0.2, -0.1, 0.3]), 2.5, 50.0
    shapes = (f'<shape type="rectangle"><transform name="to_world"><scale value="{half}"/>'
              f'<lookat origin="{xml_vec(c + h * n)}" target="{xml_vec(c)}" up="0, 0, 1"/></transform>'
              f'{emitter((0.5, 0.5, 0.5))}</shape>')
    spec = load_scene(write_scene(tmp_path, shapes, nodes=[tuple(c)], face_resolution=24))
    node = render_node(spec, 0, variant=mitsuba_variant, cache=Cache(None))
    d = face_directions(node.size)
    nd = d @ n
    with np.errstate(divide="ignore"):
        z = np.where(nd > 0, h / nd, np.inf)
    # Where the plane's hit point is well inside the 100 x 100 rectangle, it must be hit at z.
    inside = np.linalg.norm(z[..., None] * d - h * n, axis=-1) < 0.8 * half
    assert inside.sum() > 1000 and (nd <= 0).sum() > 1000
    assert node.hit[inside].all()
    np.testing.assert_allclose(node.depth[inside], z[inside], rtol=tol.depth_rel)
    # Rays pointing away from the plane see nothing: flagged background, +inf, zero normal.
    away = nd < 0
    assert not node.hit[away].any()
    assert np.isposinf(node.depth[away]).all()
    np.testing.assert_array_equal(node.normal[away], 0.0)


def test_truth_frame_orientation_depth_and_round_trip(room, tmp_path, mitsuba_variant):
    spec, _ = room
    cam = Camera((0.5, 0.4, -1.0), (0.3, -0.2, 1.0), (0.0, 1.0, 0.0), 70.0, 40, 30)
    frame = render_truth(spec, cam, variant=mitsuba_variant, cache=Cache(None))
    dirs = cam.pixel_directions()
    t, wall = room_depth(cam.eye, dirs)  # t along dirs, whose forward component is 1: planar depth
    assert frame.hit.all()
    np.testing.assert_allclose(frame.depth, t, rtol=tol.depth_rel)
    # Image right = forward x up: the left and right columns see the walls their rays point at.
    interior = (np.roll(wall, 1, 0) == wall) & (np.roll(wall, -1, 0) == wall) & \
               (np.roll(wall, 1, 1) == wall) & (np.roll(wall, -1, 1) == wall)
    np.testing.assert_allclose(frame.color[interior], WALL_RADIANCE[wall[interior]], atol=1e-5)
    write_frame(tmp_path / "f.exr", frame)
    back = read_frame(tmp_path / "f.exr")
    assert isinstance(back, Frame) and back.camera == cam
    for name in ("color", "depth", "hit", "normal"):
        np.testing.assert_array_equal(getattr(back, name), getattr(frame, name), err_msg=name)
    assert back.meta["spp"] == str(spec.render.spp)


def test_a_node_file_is_not_a_frame_and_read_frame_says_so(tmp_path):
    write_node(tmp_path / "node.exr", cubic_room_node(4))
    with pytest.raises(UserError, match=r"node.exr: not a ground-truth frame \(missing ibr_eye, ibr_forward"):
        read_frame(tmp_path / "node.exr")


def test_needed_faces_is_conservative_and_skips_faces(tmp_path, mitsuba_variant):
    # Two nodes; a path that looks down +Z from near node 0 with a narrow lens.
    nodes = [(0.0, 0.0, 0.0), (0.5, 0.3, 1.0)]
    paths = [{"name": "ahead", "frames": 3, "fov": 40.0, "resolution": [32, 24],
              "keys": [((0.0, 0.0, 0.5), (0.0, 0.1, 3.0)), ((0.3, 0.2, 0.8), (0.5, 0.2, 4.0))]}]
    spec = load_scene(write_scene(tmp_path, room_xml(), nodes=nodes, paths=paths, face_resolution=16))
    need = needed_faces(spec, spec.paths[0], variant=mitsuba_variant)
    assert len(need) == 2 and not all(need[0]), need
    assert not need[0][FACE_NAMES.index("-Z")]
    for k in range(2):
        node = render_node(spec, k, variant=mitsuba_variant, cache=Cache(None))
        pts = node.points() + node.center
        for cam in spec.paths[0].cameras():
            xy, z = cam.project(pts.reshape(-1, 3))
            seen = (z > 0) & (xy[:, 0] >= 0) & (xy[:, 0] <= cam.width) & (xy[:, 1] >= 0) & (xy[:, 1] <= cam.height)
            seen_faces = np.unique(np.nonzero(seen.reshape(6, -1))[0])
            # Conservative: a face with any sample inside the view (occlusion ignored) is kept.
            assert all(need[k][f] for f in seen_faces), (k, need[k], seen_faces)


def test_validation_rejects_bad_node_centres_and_files(tmp_path, mitsuba_variant):
    outside = load_scene(write_scene(tmp_path / "a", room_xml(), nodes=[(0, 0, 0), (0, 0, 9.0)]))
    with pytest.raises(UserError, match="node 1 .* outside the scene bounds"):
        validate_nodes(outside, variant=mitsuba_variant)
    ball = '<shape type="sphere"><float name="radius" value="0.5"/></shape>'
    inside = load_scene(write_scene(tmp_path / "b", room_xml() + ball, nodes=[(0.1, 0, 0)]))
    with pytest.raises(UserError, match="node 0 .* inside an object"):
        render_node(inside, 0, variant=mitsuba_variant, cache=Cache(None))
    mesh = '<shape type="obj"><string name="filename" value="meshes/gone.obj"/></shape>'
    missing = load_scene(write_scene(tmp_path / "c", room_xml() + mesh, nodes=[(0, 0, 0)]))
    with pytest.raises(UserError, match="gone.obj does not exist"):
        scene_hash(missing)
    broken = load_scene(write_scene(tmp_path / "d", room_xml() + '<shape type="nonsense"/>', nodes=[(0, 0, 0)]))
    with pytest.raises(UserError, match="Mitsuba cannot load the scene"):
        render_node(broken, 0, variant=mitsuba_variant, cache=Cache(None))


_LIT_BOXES = ('<shape type="rectangle"><transform name="to_world"><scale value="20"/><rotate x="1" angle="-90"/>'
              '<translate y="-1"/></transform><bsdf type="diffuse"/></shape>'
              '<shape type="cube"><transform name="to_world"><scale value="0.4"/><translate z="2"/></transform>'
              '<bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.3, 0.2"/></bsdf></shape>')


@pytest.mark.parametrize("lights, delta", [
    ('<emitter type="directional"><vector name="direction" x="-0.3" y="-1" z="0.4"/></emitter>'
     '<emitter type="point"><point name="position" value="1, 2, 0"/></emitter>', True),
    ('<shape type="sphere"><point name="center" value="1, 2, 0"/><float name="radius" value="0.5"/>'
     '<emitter type="area"><rgb name="radiance" value="50"/></emitter></shape>', False),
    ('<emitter type="constant"/>', False),
])
def test_direct_drops_bsdf_samples_only_where_they_add_nothing(tmp_path, mitsuba_variant, lights, delta):
    # With delta lights alone a BSDF-sampled ray hits no emitter: the image without those samples must equal
    # Mitsuba's default `direct` bit for bit. An area light or an environment is found by them: kept.
    from harness.render.mitsuba import _integrator, _render, loaded_scene

    spec = load_scene(write_scene(tmp_path, _LIT_BOXES + lights, nodes=[(0.0, 0.0, 0.0)], spp=16))
    loaded = loaded_scene(spec, mitsuba_variant)
    assert loaded.delta_lights_only is delta
    cam = Camera((0.3, 0.5, -1.0), (0.0, 0.0, 2.0), (0.0, 1.0, 0.0), 70.0, 32, 24)
    ours, default, lean = (_render(loaded, [cam], integ, spp=16, seed=5, geometry=False)[0]
                           for integ in (_integrator(spec, loaded), {"type": "direct"},
                                         {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}))
    assert ours.mean() > 0.01  # something is lit
    np.testing.assert_array_equal(ours, default)
    if not delta:  # the samples dropped for delta lights carry light here
        assert not np.array_equal(lean, default)


# ---- the view-dependent shading mask ------------------------------------------------------------

_GLOSSY_CENTRE, _GLOSSY_RADIUS = np.array([0.45, 0.1, 3.0]), 0.6
_SHADING_CAM = Camera((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0), 60.0, 32, 32)


def _shading_scene(folder, glossy_bsdf: str):
    """A diffuse wall (not filling the view: some pixels miss), a diffuse sphere, and a sphere of
    ``glossy_bsdf`` in front of the wall, seen by `_SHADING_CAM`."""
    shapes = (f'<shape type="rectangle"><transform name="to_world"><scale x="2" y="1.2"/><translate z="5"/>'
              f'</transform><bsdf type="diffuse"/></shape>'
              f'<shape type="sphere"><point name="center" value="-0.8, -0.3, 3.5"/><float name="radius" value="0.5"/>'
              f'<bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.6, 0.3"/></bsdf></shape>'
              f'<shape type="sphere"><point name="center" value="{xml_vec(_GLOSSY_CENTRE)}"/>'
              f'<float name="radius" value="{_GLOSSY_RADIUS}"/>{glossy_bsdf}</shape>'
              '<emitter type="constant"/>')
    return load_scene(write_scene(folder, shapes, nodes=[(0.0, 0.0, 1.0)]))


@pytest.mark.parametrize("glossy_bsdf", [
    '<bsdf type="roughconductor"/>',
    '<bsdf type="plastic"/>',
    '<bsdf type="twosided"><bsdf type="roughconductor"/></bsdf>',
    '<bsdf type="dielectric"/>',
])
def test_shading_mask_is_the_glossy_spheres_pixels(tmp_path, mitsuba_variant, glossy_bsdf):
    from harness.render.shading import render_shading

    spec = _shading_scene(tmp_path, glossy_bsdf)
    mask = render_shading(spec, _SHADING_CAM, variant=mitsuba_variant, cache=Cache(tmp_path / "cache"))
    frame = render_truth(spec, _SHADING_CAM, variant=mitsuba_variant, cache=Cache(None))
    # The geometry pass's hit points (planar depth along directions of forward component 1) on the sphere.
    points = np.asarray(_SHADING_CAM.eye) + frame.depth[..., None] * _SHADING_CAM.pixel_directions()
    with np.errstate(invalid="ignore"):  # inf depth at misses
        on_sphere = frame.hit & (np.abs(np.linalg.norm(points - _GLOSSY_CENTRE, axis=-1) - _GLOSSY_RADIUS) < 1e-3)
    assert mask.shape == (32, 32) and mask.dtype == bool
    assert 0.05 < on_sphere.mean() < 0.5 and (~frame.hit).any()  # the sphere, the diffuse rest and misses all show
    # Tolerance: one pixel of the 1024, for a silhouette ray Mitsuba's float32 sensor rounds the other way.
    assert abs(mask.mean() - on_sphere.mean()) <= 1 / mask.size
    assert np.count_nonzero(mask != on_sphere) <= 1


def test_shading_mask_is_empty_for_diffuse_only_scenes(tmp_path, mitsuba_variant):
    from harness.render.shading import render_shading

    # twosided and mask wrap a diffuse BSDF: a mask's pass-through (Mitsuba's Null flag, part of its Delta) is
    # seen through, not shaded, so it does not count.
    for k, bsdf in enumerate(['<bsdf type="diffuse"/>', '<bsdf type="twosided"><bsdf type="diffuse"/></bsdf>',
                              '<bsdf type="mask"><float name="opacity" value="0.5"/><bsdf type="diffuse"/></bsdf>']):
        spec = _shading_scene(tmp_path / str(k), bsdf)
        mask = render_shading(spec, _SHADING_CAM, variant=mitsuba_variant, cache=Cache(None))
        assert mask.shape == (32, 32) and not mask.any(), bsdf


def test_shading_mask_is_its_own_cache_entry_checked_on_read(tmp_path, mitsuba_variant, monkeypatch):
    from dataclasses import replace

    from harness.render import shading
    from harness.render.cache import CacheWarning

    spec = _shading_scene(tmp_path, '<bsdf type="roughconductor"/>')
    cache = Cache(tmp_path / "cache")
    first = shading.render_shading(spec, _SHADING_CAM, variant=mitsuba_variant, cache=cache)
    assert (cache.stats.hits, cache.stats.misses) == (0, 1) and first.any()
    # Another spp and seed share the entry; a hit never loads the scene.
    monkeypatch.setattr(shading, "loaded_scene", lambda *a: pytest.fail("a cache hit loaded the scene"))
    other = replace(spec, render=replace(spec.render, spp=64, seed=7))
    again = shading.render_shading(other, _SHADING_CAM, variant=mitsuba_variant, cache=cache)
    assert (cache.stats.hits, cache.stats.misses) == (1, 1)
    np.testing.assert_array_equal(again, first)
    monkeypatch.undo()
    # A damaged entry (a value neither 0 nor 1) warns, is computed again and overwritten.
    key = shading._shading_key(spec, _SHADING_CAM, variant=mitsuba_variant)
    cache.put(key, {"ibr_kind": "shading"}, {"shading": np.full((32, 32), 0.5, np.float32)})
    with pytest.warns(CacheWarning, match="neither 0 nor 1"):
        fixed = shading.render_shading(spec, _SHADING_CAM, variant=mitsuba_variant, cache=cache)
    np.testing.assert_array_equal(fixed, first)
    # The overwritten entry is a hit again.
    np.testing.assert_array_equal(shading.render_shading(spec, _SHADING_CAM, variant=mitsuba_variant, cache=cache), first)
    assert (cache.stats.hits, cache.stats.misses) == (2, 2)


def test_bounds_include_shapes_mitsuba_merges(tmp_path, mitsuba_variant):
    # Walls that share one BSDF: Mitsuba merges them into one mesh whose bbox() it leaves invalid, so the
    # scene's own bbox() holds only the light. The bounds must still be the room's, and a node in it valid.
    from harness.render.mitsuba import loaded_scene, validate_nodes
    from tests.harness.scenes import ROOM

    walls = room_xml().replace('<rgb name="reflectance" value="0"/>', '<rgb name="reflectance" value="0.7"/>')
    walls = "\n".join(line.split("<emitter")[0] + "</shape>" for line in walls.splitlines())
    light = ('<shape type="sphere"><point name="center" value="0, 1.5, 0"/><float name="radius" value="0.1"/>'
             + emitter((1.0, 1.0, 1.0)) + '</shape>')
    spec = load_scene(write_scene(tmp_path, walls + "\n" + light, nodes=[(0.0, 0.0, 0.0)]))
    loaded = loaded_scene(spec, mitsuba_variant)
    assert len(loaded.scene.shapes()) < 7  # merged (else this test checks nothing)
    np.testing.assert_allclose(loaded.hi, ROOM * 1.001, rtol=1e-6)
    np.testing.assert_allclose(loaded.lo, -ROOM * 1.001, rtol=1e-6)
    validate_nodes(spec, variant=mitsuba_variant)  # the origin is inside the room
