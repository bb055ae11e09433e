"""`ibr.visibility.seen_by` against exact ray casts in analytic rooms with occluders and an open ceiling.

The scenes are closed-form (float64 intersections), so "seen" is checked against exact visibility:
a point is visible from a node centre when the segment between them passes through nothing. In the
room with one box (`tests.ibr.open_room`) only the box can occlude (the room is convex and the node
inside); in the cluttered room every primitive is cast.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from ibr.analytic import Box, Sphere, cast_node, ray_cast
from ibr.camera import Camera
from ibr.errors import InputError
from ibr.visibility import seen_by, seen_margin
from tests.ibr.open_room import NODE, band, box_node, exactly_visible, truth_points

CLUTTER = (Box((-4.0, -2.0, -5.0), (4.0, 3.0, 5.0), open_sides=(2,)),
           Sphere((-1.3, 0.5, 0.3), 0.45), Box((-0.2, -1.0, -0.2), (0.5, -0.2, 0.4)), Sphere((1.2, 0.9, -0.6), 0.4),
           Box((-2.2, -1.4, -1.6), (-1.5, -0.6, -1.0)), Sphere((0.4, 0.2, -2.0), 0.55),
           Box((1.6, -1.6, -1.2), (2.4, -0.3, -0.5)), Sphere((-0.5, 1.6, -1.4), 0.35),
           Box((-1.0, -0.1, -3.2), (-0.3, 0.7, -2.6)))
"""A room open to the sky (its +Y side) with spheres and boxes floating at several depths in front of its far walls."""
CLUTTER_NODES = ((-0.4, 0.0, 3.0), (0.6, 0.1, 3.2))
"""Two nodes near the room's +Z wall, looking past the occluders."""
CLUTTER_EYE, CLUTTER_TARGET = np.array([0.9, 0.6, 2.6]), (0.0, -0.2, -3.0)
"""A truth camera beside and above both nodes: it sees behind the occluders, partly where neither node does."""


def _exactly_seen(scene, center, points: np.ndarray) -> np.ndarray:
    """Whether the segment from ``center`` to each point meets nothing of ``scene`` before the point."""
    c = np.asarray(center, dtype=np.float64)
    # t is in units of |P - c|: P's own surface is met at t = 1 up to float64 rounding, far below 1e-9, and an
    # occluder in front at t < 1 by far more.
    return ray_cast(scene, c, points - c).t >= 1.0 - 1e-9


def _class_fractions(counts: np.ndarray, pixels: int) -> np.ndarray:
    """Fractions of a frame's ``pixels`` whose hit point 0, 1 and 2 or more nodes see, from per-point counts."""
    c = np.minimum(counts, 2)
    return np.array([np.count_nonzero(c == k) for k in range(3)]) / pixels


@pytest.mark.parametrize("size", [16, 32, 64, 256])
def test_seen_counts_match_exact_visibility_at_every_face_size(size):
    nodes = [cast_node(CLUTTER, c, size) for c in CLUTTER_NODES]
    rng = np.random.default_rng(3)
    # The camera and two others near it, so the agreement is not one view's coincidence.
    for eye in [CLUTTER_EYE] + [CLUTTER_EYE + rng.normal(scale=0.1, size=3) for _ in range(2)]:
        cam = Camera.look_at(eye, CLUTTER_TARGET, fov=70.0, width=160, height=120)
        h = ray_cast(CLUTTER, cam.eye, cam.pixel_directions())
        points = h.point[h.hit]
        exact = _class_fractions(sum(_exactly_seen(CLUTTER, c, points).astype(int) for c in CLUTTER_NODES), h.hit.size)
        got = _class_fractions(sum(seen_by(points, n).astype(int) for n in nodes), h.hit.size)
        assert (exact > 0.02).all(), "the view must hold points no node, one node and both nodes see"
        # 30% relative, for classes of at least 0.1% of the frame: a node's samples place an occluder's outline
        # only to within half a cell either way, and those errors cancel over the frame's many outlines on
        # average, not one by one (at 16 px faces a cell spans 7.6 degrees). Extending the far surface across
        # the whole cell errs by more, at 64 px faces too: the disocclusions here are about a cell wide there.
        for k, name in enumerate(("unseen", "seen_one", "seen_many")):
            if exact[k] >= 1e-3:
                assert abs(got[k] - exact[k]) <= 0.3 * exact[k], (
                    f"{name} at {size} px, eye {np.round(eye, 2).tolist()}: {got[k]:.4f} of the frame, exactly "
                    f"{exact[k]:.4f}")


@pytest.mark.parametrize("forward", [(1, 0.2, 0), (-1, -0.3, 0.2), (0.3, 0.1, -1), (0.2, 0.9, 0.3), (0.1, -1, 0.4)])
def test_at_the_node_centre_every_geometry_pixel_is_seen_but_beside_silhouettes(forward):
    node = box_node(24)
    # Not the node's own sampling: another fov and resolution, so truth rays fall between its samples.
    cam = Camera(NODE, forward, (0, 0, 1) if abs(forward[1]) > 0.8 else (0, 1, 0), 75.0, 41, 29)
    _, hit, _, surface, points = truth_points(cam)
    assert hit.any()
    seen = seen_by(points, node)
    # Except the walls within one node sample of the box's outline: there a node cell straddles it, and its
    # nearest-sample split may give a wall point beside the outline to the box (see `ibr.visibility`). The box
    # itself, in front of everything, is seen up to its outline.
    box = surface >= 6
    outline = band(box, int(np.ceil((2 / (24 - 1)) / np.radians(75.0 / 41))))
    np.testing.assert_array_equal(seen[hit & (box | ~outline)], True)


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
