"""Scene files: everything Mitsuba loads is hashed, load errors do not echo files, path eyes, precision."""
from __future__ import annotations

import os
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from harness.errors import UserError
from harness.render.mitsuba import NEAR_CLIP_REL, scene_hash, validate_path
from harness.scene.files import FLOAT32_SPACING_REL, PrecisionWarning
from harness.scene.builtin import _torus_ply
from harness.scene.spec import load_scene
from tests.harness.scenes import referenced_files, room_xml, scene_bounds, write_scene

SECRET = "SECRET-CONTENT-1234"


def ply(major: float) -> bytes:
    """A tiny torus (major radius ``major``, minor 0.2); the same size for every ``major``."""
    return _torus_ply(major, 0.2, n_major=8, n_minor=4)


def rewrite(path: Path, data: bytes, *, mtime_step_ns: int = 10 ** 9) -> None:
    """Write ``data`` and move the mtime by ``mtime_step_ns`` (0: keep it), as a later edit would."""
    old = path.stat().st_mtime_ns
    path.write_bytes(data)
    os.utime(path, ns=(old, old + mtime_step_ns))


def scene_xml(body: str) -> str:
    return f'<scene version="3.0.0">\n{body}\n</scene>\n'


def ply_shape(name: str) -> str:
    return f'<shape type="ply"><string name="filename" value="{name}"/></shape>'


@pytest.mark.slow
def test_hash_follows_a_mesh_named_in_an_included_file(tmp_path, mitsuba_variant):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "inc.xml").write_text(scene_xml(ply_shape("mesh.ply")))
    (tmp_path / "mesh.ply").write_bytes(ply(1.0))
    spec = load_scene(write_scene(tmp_path, room_xml() + '<include filename="sub/inc.xml"/>', nodes=[(0, 0, 2.5)]))
    assert referenced_files(spec.mitsuba) == [tmp_path / "sub" / "inc.xml", tmp_path / "mesh.ply"]
    scene_bounds(spec, variant=mitsuba_variant)  # Mitsuba finds the mesh where the hash looked
    first = scene_hash(spec)
    assert scene_hash(spec) == first
    rewrite(tmp_path / "mesh.ply", ply(1.5))
    assert scene_hash(spec) != first


def test_a_file_rewritten_with_the_same_mtime_and_size_keeps_its_memo(tmp_path):
    (tmp_path / "mesh.ply").write_bytes(ply(1.0))
    spec = load_scene(write_scene(tmp_path, ply_shape("mesh.ply"), nodes=[(0, 0, 0)]))
    first = scene_hash(spec)
    rewrite(tmp_path / "mesh.ply", ply(1.5), mtime_step_ns=0)
    assert scene_hash(spec) == first  # not re-read: large meshes cost nothing per cache key


def test_a_scene_is_walked_again_only_when_one_of_its_files_changes(tmp_path, monkeypatch):
    from harness.scene import files as scenefile

    (tmp_path / "inc.xml").write_text(scene_xml(ply_shape("a.ply")))
    for name in ("a.ply", "b.ply"):
        (tmp_path / name).write_bytes(ply(1.0))
    spec = load_scene(write_scene(tmp_path, '<include filename="inc.xml"/>', nodes=[(0, 0, 0)]))
    parsed = []
    parse = scenefile.ET.parse
    monkeypatch.setattr(scenefile.ET, "parse", lambda path: parsed.append(Path(path).name) or parse(path))
    first = scene_hash(spec)
    assert scene_hash(spec) == first and sorted(parsed) == ["inc.xml", "scene.xml"]  # once, for both hashes
    rewrite(tmp_path / "inc.xml", scene_xml(ply_shape("b.ply")).encode())
    assert referenced_files(spec.mitsuba) == [tmp_path / "inc.xml", tmp_path / "b.ply"]  # walked again
    assert len(parsed) == 4 and scene_hash(spec) != first
    (tmp_path / "b.ply").unlink()
    with pytest.raises(UserError, match="b.ply does not exist"):  # a file gone: walked again, and reported
        scene_hash(spec)


def test_hash_is_the_same_for_a_copied_scene_folder(tmp_path):
    (tmp_path / "a" / "sub").mkdir(parents=True)
    (tmp_path / "a" / "sub" / "inc.xml").write_text(scene_xml(ply_shape("mesh.ply")))
    (tmp_path / "a" / "mesh.ply").write_bytes(ply(1.0))
    write_scene(tmp_path / "a", '<include filename="sub/inc.xml"/>', nodes=[(0, 0, 0)])
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    b = load_scene(tmp_path / "b" / "scene.toml")
    assert scene_hash(load_scene(tmp_path / "a" / "scene.toml")) == scene_hash(b)


@pytest.mark.slow
def test_files_are_found_where_mitsuba_finds_them(tmp_path, mitsuba_variant):
    import mitsuba as mi

    # A plugin's file is looked up next to the main scene file, not next to the include naming it.
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "inc.xml").write_text(scene_xml(ply_shape("mesh.ply")))
    (tmp_path / "sub" / "mesh.ply").write_bytes(ply(1.0))
    xml = write_scene(tmp_path, '<include filename="sub/inc.xml"/>', nodes=[(0, 0, 0)]).with_suffix(".xml")
    with pytest.raises(UserError, match=r"mesh.ply does not exist \(named in .*inc.xml"):
        scene_hash(load_scene(xml.with_suffix(".toml")))
    mi.set_variant(mitsuba_variant)
    with pytest.raises(RuntimeError, match="mesh.ply"):
        mi.load_file(str(xml))
    # A nested include is looked up next to the including file first.
    (tmp_path / "sub" / "outer.xml").write_text(scene_xml('<include filename="inner.xml"/>'))
    sphere = '<shape type="sphere"><float name="radius" value="{}"/></shape>'
    (tmp_path / "sub" / "inner.xml").write_text(scene_xml(sphere.format(0.7)))
    (tmp_path / "inner.xml").write_text(scene_xml(sphere.format(3.0)))  # a decoy in the main folder
    spec = load_scene(write_scene(tmp_path, '<include filename="sub/outer.xml"/>', nodes=[(0, 0, 0)], name="nest"))
    lo, _ = scene_bounds(spec, variant=mitsuba_variant)
    np.testing.assert_allclose(lo, -0.7, rtol=1e-5)
    first = scene_hash(spec)
    rewrite(tmp_path / "inner.xml", scene_xml(sphere.format(3.5)).encode())
    assert scene_hash(spec) == first
    rewrite(tmp_path / "sub" / "inner.xml", scene_xml(sphere.format(0.8)).encode())
    assert scene_hash(spec) != first


@pytest.mark.slow
def test_path_folders_and_spectrum_files_are_hashed(tmp_path, mitsuba_variant):
    (tmp_path / "res").mkdir()
    (tmp_path / "res" / "r.ply").write_bytes(ply(1.0))
    (tmp_path / "refl.spd").write_text("400 0.5\n500 0.5\n600 0.5\n")
    body = ('<path value="res"/><shape type="ply"><string name="filename" value="r.ply"/>'
            '<bsdf type="diffuse"><spectrum name="reflectance" filename="refl.spd"/></bsdf></shape>')
    spec = load_scene(write_scene(tmp_path, body, nodes=[(0, 0, 0)]))
    _, hi = scene_bounds(spec, variant=mitsuba_variant)
    np.testing.assert_allclose(hi, [1.2, 1.2, 0.2], rtol=1e-5)
    first = scene_hash(spec)
    rewrite(tmp_path / "refl.spd", b"400 0.6\n500 0.6\n600 0.6\n")
    second = scene_hash(spec)
    rewrite(tmp_path / "res" / "r.ply", ply(1.5))
    assert len({first, second, scene_hash(spec)}) == 3


@pytest.mark.slow
def test_default_parameters_name_files(tmp_path, mitsuba_variant):
    (tmp_path / "mesh.ply").write_bytes(ply(1.0))
    # The longer parameter name wins where one is a prefix of the other, as in Mitsuba.
    body = ('<default name="mesh" value="nope.ply"/><default name="meshfile" value="mesh.ply"/>'
            + ply_shape("$meshfile"))
    spec = load_scene(write_scene(tmp_path, body, nodes=[(0, 0, 0)]))
    _, hi = scene_bounds(spec, variant=mitsuba_variant)
    np.testing.assert_allclose(hi, [1.2, 1.2, 0.2], rtol=1e-5)
    first = scene_hash(spec)
    rewrite(tmp_path / "mesh.ply", ply(1.5))
    assert scene_hash(spec) != first
    undefined = load_scene(write_scene(tmp_path, ply_shape("$gone"), nodes=[(0, 0, 0)], name="undefined"))
    with pytest.raises(UserError, match=r'undefined parameter \$gone; declare it with <default name="gone"'):
        scene_hash(undefined)


def test_missing_include_and_include_cycle_are_user_errors(tmp_path):
    missing = load_scene(write_scene(tmp_path, '<include filename="sub/none.xml"/>', nodes=[(0, 0, 0)]))
    with pytest.raises(UserError, match="included file sub/none.xml does not exist"):
        scene_hash(missing)
    (tmp_path / "a.xml").write_text(scene_xml('<include filename="cycle.xml"/>'))
    cycle = load_scene(write_scene(tmp_path, '<include filename="a.xml"/>', nodes=[(0, 0, 0)], name="cycle"))
    with pytest.raises(UserError, match="include cycle cycle.xml -> a.xml -> cycle.xml"):
        scene_hash(cycle)


@pytest.mark.slow
@pytest.mark.parametrize("body", [ply_shape("secret.txt"), '<include filename="secret.txt"/>',
                                  '<shape type="sphere"><bsdf type="diffuse">'
                                  '<spectrum name="reflectance" filename="secret.txt"/></bsdf></shape>'],
                         ids=["ply", "include", "spectrum"])
def test_load_errors_do_not_echo_referenced_files(tmp_path, mitsuba_variant, body):
    (tmp_path / "secret.txt").write_text(f"{SECRET} more\n{SECRET}\n")
    spec = load_scene(write_scene(tmp_path, room_xml() + body, nodes=[(0, 0, 0)]))
    with pytest.raises(UserError) as err:
        scene_bounds(spec, variant=mitsuba_variant)
    msg = str(err.value)
    assert SECRET not in msg and "\n" not in msg and len(msg) < 400, msg
    assert str(spec.mitsuba) in msg or "secret.txt" in msg, msg


@pytest.mark.slow
def test_validate_path_finds_eyes_inside_objects(tmp_path, mitsuba_variant):
    box = '<shape type="cube"><transform name="to_world"><scale value="0.5"/></transform></shape>'
    look = lambda e: (e, (e[0], e[1], e[2] + 1.0))
    paths = [{"name": "through", "frames": 5, "fov": 60.0, "resolution": [16, 16],
              "keys": [look((-2.0, 0.0, 0.0)), look((2.0, 0.0, 0.0))]},
             {"name": "beside", "frames": 5, "fov": 60.0, "resolution": [16, 16],
              "keys": [look((-2.0, 0.0, -2.0)), look((2.0, 0.0, -2.0))]},
             {"name": "outside", "frames": 3, "fov": 60.0, "resolution": [16, 16],  # beyond the bounding box
              "keys": [look((0.0, 0.0, -9.0)), look((1.0, 0.0, -8.0))]},
             {"name": "long", "frames": 20001, "fov": 60.0, "resolution": [16, 16],
              "keys": [look((-2.0, 0.0, 0.0)), look((2.0, 0.0, 0.0))]}]
    spec = load_scene(write_scene(tmp_path, room_xml() + box, nodes=[(0, 0, -2)], paths=paths))
    with pytest.raises(UserError, match=r"path 'through' frame 2 eye \(0.0, 0.0, 0.0\) is inside an object "
                                        r"\(14 of 14 rays .* move keys 0 and 1"):
        validate_path(spec, spec.path("through"), variant=mitsuba_variant)
    validate_path(spec, spec.path("beside"), variant=mitsuba_variant)
    validate_path(spec, spec.path("outside"), variant=mitsuba_variant)
    with pytest.raises(UserError, match="path 'long' frame .* inside an object"):
        validate_path(spec, spec.path("long"), variant=mitsuba_variant)


@pytest.mark.slow
def test_precision_warning_for_a_scene_far_from_the_origin(tmp_path, mitsuba_variant):
    far = ('<shape type="cube"><transform name="to_world"><translate x="1e7"/></transform></shape>'
           '<shape type="sphere"><transform name="to_world"><translate x="1e7" y="3"/></transform></shape>')
    spec = load_scene(write_scene(tmp_path / "far", far, nodes=[(1e7, 2, 0)]))
    with pytest.warns(PrecisionWarning, match="from the origin .* move the scene near the origin"):
        scene_bounds(spec, variant=mitsuba_variant)
    # A scene of its own (the comment makes its hash new), so it is loaded here, not found loaded.
    room = load_scene(write_scene(tmp_path / "room", room_xml() + "<!-- precision -->", nodes=[(0, 0, 0)]))
    with warnings.catch_warnings():
        warnings.simplefilter("error", PrecisionWarning)
        scene_bounds(room, variant=mitsuba_variant)


def test_precision_threshold_is_the_near_clip_fraction():
    # A float32 spacing above the near clip breaks the geometry pass: the two must move together.
    assert FLOAT32_SPACING_REL == NEAR_CLIP_REL
