"""The pyramid test against brute force: points sampled in each truncated pyramid."""
import numpy as np
import pytest

from ibr.camera import Camera
from ibr.cubemap import AXIS, RIGHT, UP
from ibr.cull import visible_faces


def _pyramid_samples(rng, k, depth, n=4000):
    uv = rng.uniform(-1, 1, size=(n, 2))
    # Include the pyramid's boundary (cube edges) where the brute force is most likely to disagree.
    uv[: n // 4, 0] = rng.choice([-1.0, 1.0], size=n // 4)
    z = depth * rng.uniform(0, 1, size=(n, 1)) ** (1 / 3)
    return z * (AXIS[k] + uv[:, :1] * RIGHT[k] + uv[:, 1:] * UP[k])


def _seen(camera, pts):
    px, z = camera.project(pts)
    ok = (z > 1e-9) & (px[:, 0] >= 0) & (px[:, 0] <= camera.width) & (px[:, 1] >= 0) & (px[:, 1] <= camera.height)
    return bool(ok.any())


def test_never_culls_a_face_with_visible_points():
    rng = np.random.default_rng(7)
    culled = 0
    for _ in range(150):
        center = rng.normal(size=3) * 3
        depth = rng.uniform(0.5, 5.0, size=6)
        eye = center + rng.normal(size=3) * rng.choice([0.0, 0.3, 3.0])
        cam = Camera(tuple(eye), tuple(rng.normal(size=3)), (0.0, 1.0, 0.0), float(rng.uniform(10, 170)), 64, 48)
        vis = visible_faces(center, depth, cam)
        for k in range(6):
            pts = center + _pyramid_samples(rng, k, depth[k])
            if _seen(cam, pts):
                assert vis[k], f"face {k} culled although sampled points of it are in view"
        culled += int((~vis).sum())
    # A test that never culls would pass the loop above trivially.
    assert culled > 150


def test_eye_at_centre_keeps_only_the_faces_looked_at():
    cam = Camera((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0), 60.0, 64, 64)
    np.testing.assert_array_equal(visible_faces((0, 0, 0), np.ones(6), cam), [0, 0, 0, 0, 1, 0])
    corner = Camera((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (0.0, 1.0, 0.0), 30.0, 64, 64)
    np.testing.assert_array_equal(visible_faces((0, 0, 0), np.ones(6), corner), [1, 0, 1, 0, 1, 0])


def test_empty_faces_are_never_drawn_and_bad_input_is_rejected():
    cam = Camera((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0), 120.0, 8, 8)
    assert not visible_faces((0, 0, 0), [1, 1, 1, 1, 0, 1], cam)[4]
    with pytest.raises(ValueError, match="6 numbers"):
        visible_faces((0, 0, 0), [1, 1], cam)
