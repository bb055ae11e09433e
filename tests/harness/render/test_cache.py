"""The render cache: hits on repeat, misses on any pixel-changing change, temp files never read,
every entry checked on read, nothing unusable stored, spp keyed as rendered."""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
import time
import warnings

import numpy as np
import pytest

from harness.render.cache import CACHE_ENV, STALE_TEMP_S, Cache, CacheWarning, cache_key
from harness.errors import UserError
from harness.render.mitsuba import effective_settings, effective_spp, render_node, render_truth
from harness.scene.spec import load_scene
from ibr.camera import Camera
from ibr.node import read_channels, write_exr_atomic
from tests.harness.scenes import markers_xml, write_scene

C = (0.1, 0.2, -0.3)


@pytest.fixture()
def spec(tmp_path):
    return load_scene(write_scene(tmp_path / "scene", markers_xml(C), nodes=[C], face_resolution=16, spp=2))


@pytest.mark.slow
def test_second_render_renders_nothing_and_spp_change_misses(spec, tmp_path, mitsuba_variant):
    cache = Cache(tmp_path / "cache")
    first = render_node(spec, 0, variant=mitsuba_variant, cache=cache)
    assert (cache.stats.hits, cache.stats.misses) == (0, 6)
    again = Cache(tmp_path / "cache")
    second = render_node(spec, 0, variant=mitsuba_variant, cache=again)
    assert (again.stats.hits, again.stats.misses) == (6, 0)
    for name in ("color", "depth", "hit", "normal"):
        np.testing.assert_array_equal(getattr(second, name), getattr(first, name), err_msg=name)
    more = dataclasses.replace(spec, render=dataclasses.replace(spec.render, spp=5))  # renders 16, not 4
    changed = Cache(tmp_path / "cache")
    render_node(more, 0, variant=mitsuba_variant, cache=changed)
    assert (changed.stats.hits, changed.stats.misses) == (0, 6)


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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
    with pytest.warns(CacheWarning, match="not a readable OpenEXR file"):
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
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "env"))
    assert Cache.default().root == tmp_path / "env"
    assert Cache.default(tmp_path / "arg").root == tmp_path / "arg"
    assert Cache.default(enabled=False).root is None


def test_scene_hash_follows_referenced_file_contents(tmp_path):
    from harness.render.mitsuba import scene_hash

    mesh = '<shape type="ply"><string name="filename" value="meshes/m.ply"/></shape>'
    spec = load_scene(write_scene(tmp_path, markers_xml(C) + mesh, nodes=[C]))
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "m.ply").write_bytes(b"one")
    first = scene_hash(spec)
    assert scene_hash(spec) == first
    (tmp_path / "meshes" / "m.ply").write_bytes(b"other")
    assert scene_hash(spec) != first


# ---- every read is checked ----------------------------------------------------------------

TWO_FACES = (True, True) + (False,) * 4
"""+X and -X: the tests damage -X and copy +X over it."""
TRUTH_CAM = Camera((0.1, 0.2, -0.3), (0.2, 0.1, 1.0), (0, 1, 0), 60.0, 20, 12)


def _rewrite(path, header: dict, channels: dict) -> None:
    """Overwrite an entry keeping its own ``ibr_`` header values (as a bug or a stray copy would)."""
    write_exr_atomic(path, {k: v for k, v in header.items() if k.startswith("ibr_")}, channels)


def _edit(path, fn) -> None:
    header, ch = read_channels(path)
    fn(header, ch)
    _rewrite(path, header, ch)


def _cache_warnings(record) -> list[str]:
    return [str(w.message) for w in record if issubclass(w.category, CacheWarning)]


def _set(name, index, value):
    def fn(header, ch):
        ch[name][index] = value
    return fn


def _crop(entry, h, w):
    header, ch = entry
    return header, {k: np.ascontiguousarray(v[:h, :w]) for k, v in ch.items()}


NODE_DAMAGE = {
    # a valid EXR of another face in the slot: its stored key is that face's
    "another face": (lambda faces: shutil.copyfile(faces["+X"], faces["-X"]), "stored under another key"),
    "relabelled face": (lambda faces: _edit(faces["-X"], lambda h, ch: h.update(ibr_face="+X")),
                        "header ibr_face is '\\+X', expected '-X'"),
    "missing channel": (lambda faces: _edit(faces["-X"], lambda h, ch: ch.pop("N.Y")), r"missing channel\(s\) N.Y"),
    "wrong size": (lambda faces: _rewrite(faces["-X"], *_crop(read_channels(faces["-X"]), 8, 8)),
                   "8x8 pixels, expected 16x16"),
    "NaN colour": (lambda faces: _edit(faces["-X"], _set("G", (3, 4), np.nan)), "colour is NaN or inf at 1 of 256"),
    "NaN normal": (lambda faces: _edit(faces["-X"], _set("N.Z", (8, 8), np.nan)), "normal is NaN or inf"),
    "background depth": (lambda faces: _edit(faces["-X"], _set("Z", (0, 0), 5.0)), "not \\+inf where nothing"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(NODE_DAMAGE))
def test_a_node_face_entry_that_fails_its_check_warns_once_and_heals(case, spec, tmp_path, mitsuba_variant):
    damage, message = NODE_DAMAGE[case]
    fresh = render_node(spec, 0, faces=TWO_FACES, variant=mitsuba_variant, cache=Cache(tmp_path / "cache"))
    faces = {read_channels(p)[0]["ibr_face"]: p for p in Cache(tmp_path / "cache").entries()}
    damage(faces)
    cache = Cache(tmp_path / "cache")
    with pytest.warns(CacheWarning) as record:
        node = render_node(spec, 0, faces=TWO_FACES, variant=mitsuba_variant, cache=cache)
    (line,) = _cache_warnings(record)
    assert str(faces["-X"]) in line and re.search(message, line), line
    assert "\n" not in line
    assert (cache.stats.hits, cache.stats.misses) == (1, 1)
    for name in ("color", "depth", "hit", "normal"):
        np.testing.assert_array_equal(getattr(node, name), getattr(fresh, name), err_msg=name)
    # The re-render overwrote the entry: the next read is a silent hit.
    healed = Cache(tmp_path / "cache")
    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)
        render_node(spec, 0, faces=TWO_FACES, variant=mitsuba_variant, cache=healed)
    assert (healed.stats.hits, healed.stats.misses) == (2, 0)


def _inf_where_hit(header, ch):
    ch["Z"][ch["hit"] == 1] = np.inf


TRUTH_DAMAGE = {
    "NaN colour": (lambda entry, other: _edit(entry, _set("R", (3, 3), np.nan)), "colour is NaN or inf at 1 of 240"),
    "infinite depth where hit": (lambda entry, other: _edit(entry, _inf_where_hit), "NaN, inf or <= 0 where hit"),
    "hit not 0 or 1": (lambda entry, other: _edit(entry, _set("hit", (5, 5), 0.5)), "hit is neither 0 nor 1"),
    "wrong size": (lambda entry, other: _rewrite(entry, *_crop(read_channels(entry), 6, 10)),
                   "10x6 pixels, expected 20x12"),
    # another frame's entry (same size, other seed) in this one's slot
    "another frame": (lambda entry, other: shutil.copyfile(other, entry), "stored under another key"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(TRUTH_DAMAGE))
def test_a_truth_entry_that_fails_its_check_warns_once_and_heals(case, spec, tmp_path, mitsuba_variant):
    damage, message = TRUTH_DAMAGE[case]
    fresh = render_truth(spec, TRUTH_CAM, variant=mitsuba_variant, cache=Cache(tmp_path / "cache"))
    (entry,) = Cache(tmp_path / "cache").entries()
    other = Cache(tmp_path / "other")
    render_truth(spec, TRUTH_CAM, variant=mitsuba_variant, cache=other, seed=5)
    damage(entry, other.entries()[0])
    cache = Cache(tmp_path / "cache")
    with pytest.warns(CacheWarning) as record:
        frame = render_truth(spec, TRUTH_CAM, variant=mitsuba_variant, cache=cache)
    (line,) = _cache_warnings(record)
    assert str(entry) in line and re.search(message, line), line
    assert (cache.stats.hits, cache.stats.misses) == (0, 1)
    np.testing.assert_array_equal(frame.color, fresh.color)
    again = Cache(tmp_path / "cache")
    render_truth(spec, TRUTH_CAM, variant=mitsuba_variant, cache=again)
    assert (again.stats.hits, again.stats.misses) == (1, 0)


# ---- nothing unusable is stored -----------------------------------------------------------

_DIFFUSE = '<bsdf type="diffuse"><rgb name="reflectance" value="0.5"/></bsdf>'
NAN_LIGHTS = {
    "directional irradiance": '<emitter type="directional"><vector name="direction" x="0" y="0" z="1"/>'
                              '<float name="irradiance" value="nan"/></emitter>',
    "area radiance": '<shape type="sphere"><point name="center" value="5, 5, 5"/><float name="radius" value="0.5"/>'
                     '<emitter type="area"><rgb name="radiance" value="nan, nan, nan"/></emitter></shape>',
}


@pytest.mark.slow
@pytest.mark.parametrize("light", list(NAN_LIGHTS))
def test_a_render_with_a_nan_light_raises_and_stores_nothing(light, tmp_path, mitsuba_variant):
    # A diffuse ball in front of the node, its lit side towards it (the light travels +Z); a second
    # one behind and aside, out of the first one's light, gives the scene bounds around the node.
    balls = "".join(f'<shape type="sphere"><point name="center" value="{c}"/>'
                    f'<float name="radius" value="0.3"/>{_DIFFUSE}</shape>' for c in ("0.1, 0.2, 0.9", "1.5, 0.2, -1.5"))
    spec = load_scene(write_scene(tmp_path / "scene", balls + NAN_LIGHTS[light], nodes=[C], face_resolution=16))
    cache = Cache(tmp_path / "cache")
    with pytest.raises(UserError, match=r"node 0 face [+-][XYZ] unusable \(colour is NaN or inf.*emitters and materials"):
        render_node(spec, 0, variant=mitsuba_variant, cache=cache)
    cam = Camera(C, (0.0, 0.0, 1.0), (0, 1, 0), 60.0, 20, 12)
    with pytest.raises(UserError, match=r"truth frame .* unusable \(colour is NaN or inf.*emitters and materials"):
        render_truth(spec, cam, variant=mitsuba_variant, cache=cache)
    assert cache.entries() == [] and cache.temp_files() == []


@pytest.mark.slow
def test_a_negative_light_is_non_physical_and_refused(tmp_path, mitsuba_variant):
    # Mitsuba renders negative radiance as it is; the display would clip it to black and score "identical images"
    light = ('<shape type="sphere"><point name="center" value="0.1, 0.2, 2.5"/><float name="radius" value="0.5"/>'
             '<emitter type="area"><rgb name="radiance" value="-1, 0.5, 0.5"/></emitter></shape>')
    ball = f'<shape type="sphere"><point name="center" value="1.5, 0.2, -1.5"/><float name="radius" value="0.3"/>{_DIFFUSE}</shape>'
    spec = load_scene(write_scene(tmp_path / "scene", ball + light, nodes=[C], face_resolution=16))
    cache = Cache(tmp_path / "cache")
    cam = Camera(C, (0.0, 0.0, 1.0), (0, 1, 0), 60.0, 20, 12)
    with pytest.raises(UserError, match=r"truth frame .* unusable \(colour is negative at .*negative values"):
        render_truth(spec, cam, variant=mitsuba_variant, cache=cache)
    assert cache.entries() == []


# ---- spp as rendered ----------------------------------------------------------------------

@pytest.mark.slow
def test_effective_spp_is_what_the_sampler_takes(mitsuba_variant):
    got = {n: effective_spp(n, variant=mitsuba_variant) for n in (1, 4, 5, 16, 17, 32, 64, 65)}
    assert got == {1: 4, 4: 4, 5: 16, 16: 16, 17: 64, 32: 64, 64: 64, 65: 256}


@pytest.mark.slow
def test_spp_32_and_64_share_one_entry_and_record_64(spec, tmp_path, mitsuba_variant):
    at = lambda n: dataclasses.replace(spec, render=dataclasses.replace(spec.render, spp=n))
    assert effective_settings(at(32), variant=mitsuba_variant).render.spp == 64
    # The premise: asking for 32 renders exactly what asking for 64 does.
    a = render_truth(at(32), TRUTH_CAM, variant=mitsuba_variant, cache=Cache(None))
    b = render_truth(at(64), TRUTH_CAM, variant=mitsuba_variant, cache=Cache(None))
    np.testing.assert_array_equal(a.color, b.color)
    cache = Cache(tmp_path / "cache")
    render_truth(at(32), TRUTH_CAM, variant=mitsuba_variant, cache=cache)
    cached = render_truth(at(64), TRUTH_CAM, variant=mitsuba_variant, cache=cache)
    assert (cache.stats.hits, cache.stats.misses) == (1, 1) and len(cache.entries()) == 1
    assert a.meta["spp"] == cached.meta["spp"] == 64
    node = render_node(at(32), 0, faces=TWO_FACES, variant=mitsuba_variant, cache=cache)
    assert node.meta["spp"] == 64
