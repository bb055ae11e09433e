"""Scene specs are strict: every bad input is a `UserError` naming the problem, at load time and cheaply."""
from __future__ import annotations

import copy
import time

import pytest

from harness.scene import spec as spec_mod
from harness.cli import main
from harness.errors import UserError
from harness.scene.spec import (MAX_FRAMES, MAX_RESOLUTION, MAX_SEED, PathSpec, RenderSettings, builtin_names,
                          load_scene, parse_scene, plain_name)

BASE = {
    "scene": {"mitsuba": "s.xml"},
    "render": {"face_resolution": 8, "spp": 1},
    "node": [{"center": [0, 0, 0]}],
    "path": [{"name": "main", "frames": 2, "fov": 60.0, "resolution": [8, 6],
              "keys": [{"eye": [0, 0, 0], "look_at": [0, 0, 1]}, {"eye": [0.1, 0, 0], "look_at": [1, 0, 1]}]}],
}


@pytest.fixture()
def source(tmp_path):
    """Where the spec claims to come from: a folder with the tiny Mitsuba file it names."""
    (tmp_path / "s.xml").write_text('<scene version="3.0.0"/>\n')
    return tmp_path / "s.toml"


def edited(edit) -> dict:
    data = copy.deepcopy(BASE)
    edit(data)
    return data


def path0(**kv):
    return lambda d: d["path"][0].update(kv)


def key0(**kv):
    return lambda d: d["path"][0]["keys"][0].update(kv)


def keys(*pairs, ups=None):
    ks = [{"eye": list(e), "look_at": list(t)} for e, t in pairs]
    for k, u in zip(ks, ups or []):
        k["up"] = list(u)
    return path0(keys=ks)


OPPOSITE = ((0, 0, 0), (0, 0, 1)), ((0, 0, 0), (0, 0, -1))

BAD = {
    # 1. unknown keys, each named with the nearest valid key
    "top-level table": (lambda d: d.update(rendr={}), "unknown key 'rendr' (did you mean 'render'?)"),
    "scene key": (lambda d: d["scene"].update(mitsuba_file="s.xml"), "'mitsuba_file' (did you mean 'mitsuba'?)"),
    "render key": (lambda d: d["render"].update(sp=4), "[render]: unknown key 'sp' (did you mean 'spp'?)"),
    "node key": (lambda d: d["node"][0].update(centre=[0, 0, 0]), "'centre' (did you mean 'center'?)"),
    "path key": (path0(framez=3), "path 0: unknown key 'framez' (did you mean 'frames'?)"),
    "key key": (key0(upp=[0, 1, 0]), "key 0: unknown key 'upp' (did you mean 'up'?)"),
    # 2. types
    "fov bool": (path0(fov=True), "fov must be a number"),
    "fov string": (path0(fov="60"), "fov must be a number"),
    "eye bool": (key0(eye=[True, 0, 0]), "key 0 eye must be 3 finite numbers"),
    "eye strings": (key0(eye=["0", "0", "0"]), "key 0 eye must be 3 finite numbers"),
    "look_at huge int": (key0(look_at=[0, 0, 10**400]), "key 0 look_at must be 3 finite numbers"),
    "up bool": (key0(up=[False, True, False]), "key 0 up must be 3 finite numbers"),
    "center string": (lambda d: d["node"][0].update(center=["1", 0, 0]), "node 0 center must be 3 finite"),
    "resolution float": (path0(resolution=[8.0, 6]), "resolution width must be an integer"),
    "resolution bool": (path0(resolution=[8, True]), "resolution height must be an integer"),
    "resolution zero": (path0(resolution=[0, 6]), "resolution width must be an integer from 1"),
    "resolution three": (path0(resolution=[8, 6, 1]), "resolution must be [width, height]"),
    "frames bool": (path0(frames=True), "frames must be an integer"),
    "path not tables": (lambda d: d.update(path=5), "path must be an array of tables"),
    "keys not tables": (path0(keys=5), "keys must be an array of tables"),
    "key not a table": (path0(keys=[[0, 0, 0]]), "keys must be an array of tables"),
    "node not tables": (lambda d: d.update(node=5), "node must be an array of tables"),
    "node single table": (lambda d: d.update(node={"center": [0, 0, 0]}), "not [node]"),
    "scene not a table": (lambda d: d.update(scene=5), "[scene] must be a table"),
    "render not a table": (lambda d: d.update(render=5), "[render] must be a table"),
    "mitsuba not a string": (lambda d: d["scene"].update(mitsuba=1), 'needs mitsuba = "file.xml"'),
    "mitsuba NUL": (lambda d: d["scene"].update(mitsuba="s\0.xml"), 'needs mitsuba = "file.xml"'),
    "integrator not a string": (lambda d: d["render"].update(integrator=["direct"]), "one of the strings"),
    "spp float": (lambda d: d["render"].update(spp=2.5), "render.spp must be an integer"),
    # 3. seeds
    "seed float": (lambda d: d["render"].update(seed=1.7), "render.seed must be an integer from 0 to"),
    "seed bool": (lambda d: d["render"].update(seed=True), "render.seed must be an integer"),
    "seed negative": (lambda d: d["render"].update(seed=-1), "render.seed must be an integer from 0 to"),
    "seed 2**32-1": (lambda d: d["render"].update(seed=2**32 - 1), f"to {MAX_SEED} (Mitsuba seeds are 32-bit"),
    "seed array": (lambda d: d["render"].update(seed=[1]), "render.seed must be an integer"),
    # 4. plain path names
    "name empty": (path0(name=""), "name '' is empty"),
    "name slash": (path0(name="a/b"), "contains a path separator"),
    "name backslash": (path0(name="a\\b"), "contains a path separator"),
    "name dot": (path0(name="."), "starts with '.'"),
    "name dotdot": (path0(name=".."), "starts with '.'"),
    "name hidden": (path0(name=".walk"), "starts with '.'"),
    "name absolute": (path0(name="/tmp/x"), "contains a path separator"),
    "name drive": (path0(name="C:walk"), "is an absolute path or a drive"),
    "name NUL": (path0(name="a\0b"), "contains a control character"),
    "name newline": (path0(name="a\nb"), "contains a control character"),
    "name DEL": (path0(name="a\x7fb"), "contains a control character"),
    "name not a string": (path0(name=3), "name must be a string"),
    "names differ in case": (lambda d: d["path"].append(dict(d["path"][0], name="MAIN")), "would share a folder"),
    # 5. sizes and turns
    "frames over max": (path0(frames=MAX_FRAMES + 1), f"frames must be an integer from 1 to {MAX_FRAMES}"),
    "resolution over max": (path0(resolution=[MAX_RESOLUTION + 1, 6]), f"from 1 to {MAX_RESOLUTION}"),
    "face resolution over max": (lambda d: d["render"].update(face_resolution=MAX_RESOLUTION + 1),
                                 f"render.face_resolution must be an integer from 1 to {MAX_RESOLUTION}"),
    "max_depth infinite": (lambda d: d["render"].update(max_depth=-1), "render.max_depth must be an integer from 1"),
    "max_depth huge": (lambda d: d["render"].update(max_depth=10**6), "render.max_depth must be an integer from 1"),
    "opposite views": (keys(*OPPOSITE), "keys 0 and 1 have opposite view directions"),
    "opposite views, one frame": (lambda d: (keys(*OPPOSITE)(d), path0(frames=1)(d)), "opposite view directions"),
    # With 2 frames of 4 keys only the first and last pairs are ever interpolated.
    "opposite views, unsampled pair": (
        lambda d: (keys(((0, 0, 0), (1, 0, 0)), *OPPOSITE, ((0, 0, 0), (1, 0, 0)))(d), path0(frames=2)(d)),
        "keys 1 and 2 have opposite view directions"),
    "opposite ups": (keys(((0, 0, 0), (0, 0, 1)), ((0, 0, 0), (1, 0, 0)), ups=[(0, 1, 0), (0, -1, 0)]),
                     "keys 0 and 1 have opposite up directions"),
    "look_at is eye": (key0(look_at=[0, 0, 0]), "key 0: look_at is the eye (0.0, 0.0, 0.0)"),
    "view too short": (key0(look_at=[0, 0, 1e-13]), "gives no camera: camera forward must be a finite non-zero"),
    "view overflows": (key0(eye=[-1e308, 0, 0], look_at=[1e308, 0, 0]), "gives no camera"),
    "up along view": (key0(up=[0, 0, 1]), "is parallel to forward"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_spec_raises_user_error_naming_the_problem(case, source):
    edit, fragment = BAD[case]
    with pytest.raises(UserError) as e:
        parse_scene(edited(edit), source)
    assert fragment in str(e.value)
    assert str(source) in str(e.value)


def test_good_spec_takes_render_defaults_from_the_dataclass(source):
    spec = parse_scene(edited(lambda d: d.pop("render")), source)
    assert spec.render == RenderSettings()
    full = {f: getattr(RenderSettings(), f) for f in spec_mod.RENDER_KEYS}
    assert parse_scene(edited(lambda d: d.update(render=full)), source).render == RenderSettings()
    bounds = {"seed": MAX_SEED, "face_resolution": MAX_RESOLUTION, "integrator": "path", "max_depth": 1}
    assert parse_scene(edited(lambda d: d.update(render=bounds)), source).render == RenderSettings(**bounds)
    spec = parse_scene(edited(lambda d: d["path"][0].update(name="walk.v2", fov=45)), source)
    (p,) = spec.paths
    assert (p.name, p.fov, p.resolution, p.keys[0].up) == ("walk.v2", 45.0, (8, 6), (0.0, 1.0, 0.0))
    assert spec.nodes == ((0.0, 0.0, 0.0),) and spec.name == "s"


@pytest.mark.parametrize("name", ["my-scene_2", "walk.v2", "a b", "x"])
def test_plain_name_keeps_ordinary_names(name):
    assert plain_name(name, "path name") == name


@pytest.mark.parametrize("stem", ["..", ".hidden", "bad\x01name"])
def test_scene_file_stem_must_be_a_plain_name(stem, tmp_path):
    (tmp_path / "s.xml").write_text('<scene version="3.0.0"/>\n')
    toml = tmp_path / f"{stem}.toml"
    toml.write_text('[scene]\nmitsuba = "s.xml"\n[[node]]\ncenter = [0, 0, 0]\n'
                    '[[path]]\nname = "p"\nkeys = [{eye = [0, 0, 0], look_at = [0, 0, 1]}]\n')
    with pytest.raises(UserError, match="scene name .* rename it"):
        load_scene(toml)


def test_fov_true_in_toml_fails_and_the_cli_says_so_in_one_line(source, capsys):
    source.write_text('[scene]\nmitsuba = "s.xml"\n[[node]]\ncenter = [0, 0, 0]\n'
                      '[[path]]\nname = "p"\nfov = true\nkeys = [{eye = [0, 0, 0], look_at = [0, 0, 1]}]\n')
    with pytest.raises(UserError, match="fov must be a number"):
        load_scene(source)
    assert main(["render", str(source), "--out", str(source.parent / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ibr-harness: error: ") and "fov" in err[0]


def test_loading_a_long_path_builds_no_camera(source, monkeypatch):
    def no_cameras(self, frame):
        raise AssertionError("parse_scene built a camera")

    data = edited(lambda d: d["path"].append(dict(d["path"][0], name="long", frames=MAX_FRAMES)))
    monkeypatch.setattr(PathSpec, "camera", no_cameras)
    t = time.perf_counter()
    spec = parse_scene(data, source)
    assert time.perf_counter() - t < 0.5
    assert spec.path("long").frames == MAX_FRAMES


def test_cameras_and_camera_still_agree(source):
    three = [{"eye": [0, 0, 0], "look_at": [0, 0, 1]}, {"eye": [1, 0, 0], "look_at": [2, 0, 1]},
             {"eye": [1, 0, 1], "look_at": [2, 0, 0], "up": [0.1, 1, 0]}]
    p = parse_scene(edited(path0(frames=7, keys=three)), source).path("main")
    cams = p.cameras()
    assert len(cams) == 7 and cams == [p.camera(i) for i in range(7)]
    assert cams[0].eye == (0.0, 0.0, 0.0) and cams[-1].eye == (1.0, 0.0, 1.0)
    with pytest.raises(UserError, match="frames 0..6"):
        p.camera(7)


def test_every_builtin_scene_loads():
    for name in builtin_names():
        assert load_scene(name).name == name


def test_up_turning_into_the_view_between_keys_is_a_user_error_at_that_frame(source):
    # View turns +Z -> +Y while up turns +Y -> +Z: halfway both are (0, 1, 1) / sqrt(2).
    turn = keys(((0, 0, 0), (0, 0, 1)), ((0, 0, 0), (0, 1, 0)), ups=[(0, 1, 0), (0, 0, 1)])
    p = parse_scene(edited(lambda d: (turn(d), path0(frames=3)(d))), source).path("main")
    p.camera(0), p.camera(2)
    with pytest.raises(UserError, match="path 'main' frame 1: camera up .* parallel .* add a key between keys 0 and 1"):
        p.camera(1)


Z_UP_SENSOR = ('<scene version="3.0.0"><sensor type="perspective"><transform name="to_world">'
               '<lookat origin="4, -4, 2" target="0, 0, 0" up="0, 0, 1"/></transform></sensor></scene>\n')
HORIZONTAL = path0(keys=[{"eye": [0, 0, 0], "look_at": [1, 0, 0]}, {"eye": [0.1, 0, 0], "look_at": [1, 1, 0]}])
"""Keys looking along the ground of a Z-up scene."""


def test_keys_without_up_take_the_scene_sensors_up(source):
    import numpy as np

    (source.parent / "s.xml").write_text(Z_UP_SENSOR)
    spec = parse_scene(edited(HORIZONTAL), source)
    assert spec.up == (0.0, 0.0, 1.0) and all(k.up == (0.0, 0.0, 1.0) for k in spec.paths[0].keys)
    # the frames are upright in a Z-up scene: the camera's up lies in the plane of +Z and its view
    right, up, forward = spec.paths[0].cameras()[0].basis()
    assert up[2] > 0.99 and abs(right[2]) < 1e-12
    # before: +Y whatever the scene, so these frames were rolled by 90 degrees
    assert np.dot(up, (0.0, 1.0, 0.0)) < 0.1


def test_a_sensor_matrix_gives_its_second_column_and_scene_up_overrides_it(source):
    matrix = "1 0 0 0  0 0 -1 0  0 1 0 0  0 0 0 1"  # local +Y onto world +Z
    (source.parent / "s.xml").write_text(f'<scene version="3.0.0"><sensor type="perspective"><transform '
                                         f'name="to_world"><matrix value="{matrix}"/></transform></sensor></scene>\n')
    assert parse_scene(edited(HORIZONTAL), source).up == (0.0, 0.0, 1.0)
    given = edited(lambda d: d["scene"].update(up=[0, 2, 0]))
    assert parse_scene(given, source).up == (0.0, 1.0, 0.0)  # [scene] up wins, made unit length
    with pytest.raises(UserError, match=r"\[scene\] up must not be zero"):
        parse_scene(edited(lambda d: d["scene"].update(up=[0, 0, 0])), source)
    # no sensor at all (the built-ins): +Y as before
    (source.parent / "s.xml").write_text('<scene version="3.0.0"/>\n')
    assert parse_scene(copy.deepcopy(BASE), source).up == (0.0, 1.0, 0.0)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", spec_mod.UpAxisWarning)  # their paths are upright
        assert all(load_scene(n).up == (0.0, 1.0, 0.0) for n in builtin_names())


def test_a_key_up_far_from_the_scenes_is_warned_about(source):
    (source.parent / "s.xml").write_text(Z_UP_SENSOR)
    rolled = edited(lambda d: (HORIZONTAL(d), d["path"][0]["keys"][0].update(up=[0, 1, 0])))
    with pytest.warns(spec_mod.UpAxisWarning, match=r"key 0's up \(0.0, 1.0, 0.0\) rolls its camera 90 degrees from the scene's up"):
        parse_scene(rolled, source)
