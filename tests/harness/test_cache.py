"""The render cache: hits on repeat, misses on any pixel-changing change, temp files never read."""
from __future__ import annotations

import dataclasses
import os
import time

import numpy as np
import pytest

from harness.cache import ENV_VAR, STALE_TEMP_S, Cache, cache_key
from harness.render import render_node, render_truth
from harness.spec import load_scene
from ibr.camera import Camera
from tests.harness.test_render import markers_xml, write_scene

C = (0.1, 0.2, -0.3)


@pytest.fixture()
def spec(tmp_path):
    return load_scene(write_scene(tmp_path / "scene", markers_xml(C), nodes=[C], face_resolution=16, spp=2))


def test_second_render_renders_nothing_and_spp_change_misses(spec, tmp_path, mitsuba_variant):
    cache = Cache(tmp_path / "cache")
    first = render_node(spec, 0, variant=mitsuba_variant, cache=cache)
    assert (cache.stats.hits, cache.stats.misses) == (0, 6)
    again = Cache(tmp_path / "cache")
    second = render_node(spec, 0, variant=mitsuba_variant, cache=again)
    assert (again.stats.hits, again.stats.misses) == (6, 0)
    for name in ("color", "depth", "hit", "normal"):
        np.testing.assert_array_equal(getattr(second, name), getattr(first, name), err_msg=name)
    more = dataclasses.replace(spec, render=dataclasses.replace(spec.render, spp=3))
    changed = Cache(tmp_path / "cache")
    render_node(more, 0, variant=mitsuba_variant, cache=changed)
    assert (changed.stats.hits, changed.stats.misses) == (0, 6)


def test_partial_render_faces_are_reused_by_a_full_render(spec, tmp_path, mitsuba_variant):
    cache = Cache(tmp_path / "cache")
    part = render_node(spec, 0, faces=(True, False, True, False, False, True), variant=mitsuba_variant, cache=cache)
    assert part.faces == (True, False, True, False, False, True) and not part.hit[1].any()
    assert cache.stats.misses == 3
    full_cache = Cache(tmp_path / "cache")
    full = render_node(spec, 0, variant=mitsuba_variant, cache=full_cache)
    assert (full_cache.stats.hits, full_cache.stats.misses) == (3, 3)
    # A face's pixels do not depend on which other faces shared its render call.
    fresh = render_node(spec, 0, variant=mitsuba_variant, cache=Cache(None))
    np.testing.assert_array_equal(full.color, fresh.color)
    np.testing.assert_array_equal(full.depth, fresh.depth)


def test_truth_frames_are_cached_per_camera_and_seed(spec, tmp_path, mitsuba_variant):
    cam = Camera((0.1, 0.2, -0.3), (0.2, 0.1, 1.0), (0, 1, 0), 60.0, 20, 12)
    cache = Cache(tmp_path / "cache")
    a = render_truth(spec, cam, variant=mitsuba_variant, cache=cache)
    b = render_truth(spec, cam, variant=mitsuba_variant, cache=cache)
    render_truth(spec, cam, variant=mitsuba_variant, cache=cache, seed=7)
    moved = dataclasses.replace(cam, eye=(0.1, 0.2, -0.2999999))
    render_truth(spec, moved, variant=mitsuba_variant, cache=cache)
    assert (cache.stats.hits, cache.stats.misses) == (1, 3)
    np.testing.assert_array_equal(a.color, b.color)


def test_temp_files_are_never_read_and_stale_ones_are_swept(spec, tmp_path, mitsuba_variant):
    cache = Cache(tmp_path / "cache")
    node = render_node(spec, 0, faces=(True,) + (False,) * 5, variant=mitsuba_variant, cache=cache)
    (entry,) = cache.entries()
    # What a killed writer leaves: a temporary file next to (or instead of) the entry.
    junk = entry.parent / f".{entry.name}.abc123.tmp.exr"
    junk.write_bytes(b"half an EXR")
    entry.unlink()
    again = Cache(tmp_path / "cache")
    assert junk in again.temp_files()  # fresh temp files may belong to a live writer: kept
    render_node(spec, 0, faces=(True,) + (False,) * 5, variant=mitsuba_variant, cache=again)
    assert again.stats.misses == 1 and entry.is_file()
    old = time.time() - 2 * STALE_TEMP_S
    os.utime(junk, (old, old))
    assert Cache(tmp_path / "cache").temp_files() == []
    # A damaged entry is a miss and is rewritten, never a crash.
    entry.write_bytes(b"garbage")
    third = Cache(tmp_path / "cache")
    back = render_node(spec, 0, faces=(True,) + (False,) * 5, variant=mitsuba_variant, cache=third)
    assert third.stats.misses == 1
    np.testing.assert_array_equal(back.color[0], node.color[0])


def test_cache_key_covers_every_part_and_float_digits():
    base = dict(scene="h", camera=Camera((0, 0, 0), (0, 0, 1), (0, 1, 0), 60.0, 8, 8), spp=4, seed=0)
    k = cache_key(**base)
    assert k == cache_key(**dict(reversed(base.items())))
    for change in (dict(scene="g"), dict(spp=5), dict(seed=1),
                   dict(camera=Camera((0, 0, 1e-15), (0, 0, 1), (0, 1, 0), 60.0, 8, 8)),
                   dict(camera=Camera((0, 0, 0), (0, 0, 1), (0, 1, 0), 60.0, 8, 9))):
        assert cache_key(**{**base, **change}) != k, change


def test_default_folder_honours_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "env"))
    assert Cache.default().root == tmp_path / "env"
    assert Cache.default(tmp_path / "arg").root == tmp_path / "arg"
    assert Cache.default(enabled=False).root is None


def test_scene_hash_follows_referenced_file_contents(tmp_path):
    from harness.render import scene_hash

    mesh = '<shape type="ply"><string name="filename" value="meshes/m.ply"/></shape>'
    spec = load_scene(write_scene(tmp_path, markers_xml(C) + mesh, nodes=[C]))
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "m.ply").write_bytes(b"one")
    first = scene_hash(spec)
    assert scene_hash(spec) == first
    (tmp_path / "meshes" / "m.ply").write_bytes(b"other")
    assert scene_hash(spec) != first
