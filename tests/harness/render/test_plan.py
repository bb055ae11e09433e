"""The render plan's per-node face sizes: ``face_resolution = "auto"`` against a brute-force count of the views
each node serves."""
from __future__ import annotations

import numpy as np
import pytest

from harness.errors import UserError
from harness.render.plan import matching_face_size, node_face_sizes
from harness.scene.spec import load_scene, with_settings


def _served_sizes(spec, path, nodes_per_view: int, cap: int) -> list[int]:
    """Per node, the largest matching size over the frames whose ``nodes_per_view`` nearest nodes include it
    (plain argsort of the distances: independent of ``ibr.navigate``), or 0 where no frame draws it."""
    centres = np.asarray(spec.nodes, dtype=np.float64)
    need = [0] * len(centres)
    for cam in path.cameras():
        nearest = np.argsort(np.linalg.norm(centres - np.asarray(cam.eye), axis=1), kind="stable")[:nodes_per_view]
        for k in nearest:
            need[k] = max(need[k], min(matching_face_size(cam), cap))
    return need


def test_auto_sizes_each_node_for_the_finest_view_it_serves():
    spec = with_settings(load_scene("spheres"), face_resolution="auto")
    path = spec.path("short")
    sizes = node_face_sizes(spec, [path], nodes_per_view=2)
    want = _served_sizes(spec, path, 2, spec.render.max_face_resolution)
    assert list(sizes) == [s or min(x for x in want if x) for s in want]
    assert all(s & (s - 1) == 0 for s in sizes)  # powers of two
    # the cap holds, and a fixed size is every node's
    capped = node_face_sizes(with_settings(spec, max_face_resolution=64), [path], nodes_per_view=2)
    assert max(capped) <= 64
    fixed = node_face_sizes(with_settings(spec, face_resolution=48), [path], nodes_per_view=2)
    assert fixed == (48,) * len(spec.nodes)


def test_a_node_no_frame_draws_takes_the_smallest_size_a_drawn_node_got():
    base = load_scene("spheres")
    far = (tuple(np.asarray(base.nodes[0]) + 1e3),)  # never among the nearest
    spec = with_settings(base, face_resolution="auto")
    from dataclasses import replace

    spec = replace(spec, nodes=spec.nodes + far)
    sizes = node_face_sizes(spec, [spec.path("short")], nodes_per_view=1)
    served = _served_sizes(spec, spec.path("short"), 1, spec.render.max_face_resolution)
    assert served[-1] == 0 and sizes[-1] == min(s for s in served if s)


@pytest.mark.parametrize("settings, message", [
    ({"face_resolution": "autox"}, 'must be an integer from 1 to .* or "auto"'),
    ({"face_resolution": 0}, 'must be an integer from 1 to .* or "auto"'),
    ({"max_face_resolution": 1}, "max-face-resolution must be an integer from 2"),
])
def test_bad_face_sizes_are_one_line_errors(settings, message):
    with pytest.raises(UserError, match=message):
        with_settings(load_scene("spheres"), **settings)
