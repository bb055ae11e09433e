"""`harness.measure.raster_floor`: the reprojection-against-floor measurement, its analytic node and its floor draw."""
from __future__ import annotations

import math

import numpy as np
import pytest

from harness.errors import UserError
from harness.measure.raster_floor import FloorDraw, measure_floor, path_cameras, room_mesh, room_node
from ibr.cubemap import face_directions
from ibr.gl import renderer_name
from ibr.reproject import GpuNode, render
from ibr.glsl import COVERAGE_NONE


def test_measurement_is_consistent(gl_ctx):
    r = measure_floor(triangles=3000, size=48, repeats=4, texture_face=32)
    assert r.reprojection_ms > 0 and r.floor_ms > 0
    assert math.isclose(r.ratio, r.reprojection_ms / r.floor_ms, rel_tol=1e-12)
    assert abs(r.triangles - 3000) <= 0.1 * 3000  # 12 (s - 1)^2 for the nearest face size s
    assert (r.size, r.repeats) == (48, 4)
    assert r.renderer == renderer_name()


def test_room_node_lies_on_the_room_and_the_sphere():
    node = room_node(24)
    p = face_directions(24) * node.depth[..., None]
    lo, hi = np.array([-2.2, -2.3, -2.6]), np.array([2.8, 2.7, 2.4])
    on_wall = np.min(np.minimum(np.abs(p - lo), np.abs(p - hi)), axis=-1) < 1e-5
    on_sphere = np.abs(np.linalg.norm(p - np.array([0.9, -0.3, 1.0]), axis=-1) - 0.45) < 1e-5
    assert np.all(on_wall | on_sphere)
    assert 0 < on_sphere.mean() < 0.1  # the sphere is there, and small
    assert np.all(np.all((p >= lo - 1e-5) & (p <= hi + 1e-5), axis=-1))  # nothing outside the room
    np.testing.assert_allclose(np.linalg.norm(node.normal, axis=-1), 1.0, atol=1e-5)


def test_floor_covers_what_the_reprojection_covers(gl_ctx):
    """The floor draws every triangle the node's view does: inside the closed room both cover the
    whole image (the reprojection with its gaps filled)."""
    size = 40
    mesh = room_mesh(1200)
    with GpuNode(gl_ctx, mesh, room_node(32)) as g, FloorDraw(g, size) as floor:
        for cam in path_cameras(4, size, 0.7):
            drawn = floor(cam)[..., 3] > 0
            view = render(g, cam, fill_gaps=True)
            assert drawn.all()
            assert np.all(view.coverage != COVERAGE_NONE)


@pytest.mark.parametrize("kwargs, match", [({"triangles": 5}, "triangles"), ({"size": 0}, "size"),
                                           ({"repeats": 2.5}, "repeats"), ({"texture_face": True}, "texture_face")])
def test_bad_numbers_are_refused(kwargs, match):
    with pytest.raises(UserError, match=match):
        measure_floor(**kwargs)
