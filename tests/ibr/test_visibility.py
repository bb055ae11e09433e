"""`ibr.visibility.seen_by` against exact ray casts in an analytic room with a box occluder and an open ceiling.

The scene is closed-form (slab intersections in float64), so "seen" is checked against exact
visibility: a point is visible from a node centre when the segment between them does not pass
through the box (the room is convex and the node inside, so walls never occlude one another).
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from ibr.camera import Camera
from ibr.errors import InputError
from ibr.visibility import seen_by, seen_margin
from tests.ibr.open_room import NODE, band, box_node, exactly_visible, truth_points

@pytest.mark.parametrize("forward", [(1, 0.2, 0), (-1, -0.3, 0.2), (0.3, 0.1, -1), (0.2, 0.9, 0.3), (0.1, -1, 0.4)])
def test_at_the_node_centre_every_geometry_pixel_is_seen(forward):
    node = box_node(24)
    # Not the node's own sampling: another fov and resolution, so truth rays fall between its samples.
    cam = Camera(NODE, forward, (0, 0, 1) if abs(forward[1]) > 0.8 else (0, 1, 0), 75.0, 41, 29)
    _, hit, _, _, points = truth_points(cam)
    assert hit.any()
    seen = seen_by(points, node)
    np.testing.assert_array_equal(seen[hit], True)


def test_occluded_points_are_unseen_except_within_one_node_sample_of_a_silhouette():
    s = 48
    node = box_node(s)
    cam = Camera.look_at((1.9, -0.1, 2.9), (-0.8, -0.6, -4.0), fov=70.0, width=96, height=64)
    _, hit, _, _, points = truth_points(cam)
    visible = exactly_visible(NODE, points) & hit
    seen = seen_by(points, node) & hit
    # One node sample spans at most 2 / (s - 1) rad, a truth pixel 70 / 96 deg, seen from similar distances.
    sample_px = (2 / (s - 1)) / np.radians(70.0 / 96)
    width = int(np.ceil(sample_px)) + 1
    away = hit & ~band(visible | ~hit, width)
    occluded = hit & ~visible
    assert occluded[away].sum() > 300, "the view must look at the box's shadow"
    np.testing.assert_array_equal(seen[away], visible[away])
    # The unseen area matches the exact shadow up to one node sample along its outline, where a sample
    # cell straddles the box's silhouette and its wall corner's plane reaches the wall just behind it.
    outline = np.count_nonzero(band(visible, 0) & occluded)
    assert abs(np.count_nonzero(hit & ~seen) - occluded.sum()) <= outline * sample_px


def test_the_margin_is_the_stated_tolerance_along_the_ray():
    node = box_node(32)
    cam = Camera.look_at(NODE, (0.0, -0.5, -4.0), fov=40.0, width=16, height=16)
    _, _, _, surface, points = truth_points(cam)
    # The box's front face, away from its outline (2 px here exceed one node sample, 3.7 deg): no other
    # surface lies in those sample cells to meet a point moved off the face.
    front = ndimage.binary_erosion(surface == 10, structure=np.ones((3, 3), bool), iterations=2)
    assert front.sum() > 20
    c = np.asarray(NODE)
    m = seen_margin(32)
    for scale, expected in ((1 + 0.5 * m, True), (1 - 0.5 * m, True), (1 + 2 * m, False), (1 - 2 * m, False)):
        moved = c + (points[front] - c) * scale
        np.testing.assert_array_equal(seen_by(moved, node), expected, err_msg=f"scale {scale}")


def test_faces_the_node_did_not_render_see_nothing():
    full = box_node(16)
    skipped = box_node(16, faces=(True, False, True, True, True, True))  # data kept, face -X flagged absent
    cam = Camera(NODE, (-1, 0, 0), (0, 1, 0), 60.0, 12, 12)
    _, hit, _, _, points = truth_points(cam)
    assert seen_by(points[hit], full).all()
    assert not seen_by(points[hit], skipped).any()


def test_centre_sky_and_bad_points():
    node = box_node(16)
    pts = np.array([NODE, [np.nan, 0, 0], [0.0, 50.0, 0.0]])  # the centre, NaN, beyond the open ceiling
    np.testing.assert_array_equal(seen_by(pts, node), [False, False, False])
    with pytest.raises(InputError, match="shape"):
        seen_by(np.zeros((4, 2)), node)
