"""Scene files: everything Mitsuba loads is hashed, load errors do not echo files, path eyes, precision; inputs
that are not regular files are refused unopened, and mesh face indices are checked before Mitsuba reads them."""
from __future__ import annotations

import os
import shutil
import struct
import warnings
import zlib
from pathlib import Path

import numpy as np
import pytest

from harness.errors import UserError
from harness.render.mitsuba import NEAR_CLIP_REL, scene_hash, validate_path
from harness.scene.files import FLOAT32_SPACING_REL, PrecisionWarning, scene_files
from harness.scene.builtin import _torus_ply
from harness.scene.meshes import check_meshes
from harness.scene.spec import load_scene
from tests.harness.cli_helpers import run_cli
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


# ---- inputs that are not regular files ---------------------------------------------------------

def fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def dev_zero(path: Path) -> Path:
    """``path``, a link to ``/dev/zero``: endless input."""
    path.symlink_to("/dev/zero")
    return path


def load_suite_file(path: Path):
    from harness.suite import load_suite

    return load_suite(path)


def load_placed(path: Path):
    from harness.placement.scene_toml import load_for_placement

    return load_for_placement(path)


@pytest.mark.parametrize("read", [load_scene, load_suite_file, load_placed], ids=["scene", "suite", "place"])
def test_a_fifo_as_a_toml_file_is_refused_before_it_is_opened(tmp_path, no_hang, read):
    path = fifo(tmp_path / "input.toml")
    with pytest.raises(UserError, match=rf"^{path}: (scene|suite) file is a FIFO, not a regular file; pass a regular"):
        read(path)


@pytest.mark.parametrize("case", ["main xml fifo", "include fifo", "mesh device", "mesh directory"])
def test_a_scene_file_that_is_not_regular_is_refused_before_it_is_opened(tmp_path, no_hang, case):
    body = '<include filename="inc.xml"/>' if case == "include fifo" else ply_shape("mesh.ply")
    toml = write_scene(tmp_path, body, nodes=[(0, 0, 0)])
    if case == "main xml fifo":
        (tmp_path / "scene.xml").unlink()
        fifo(tmp_path / "scene.xml")
        with pytest.raises(UserError, match=r"scene.xml: Mitsuba scene is a FIFO, not a regular file"):
            load_scene(toml)
        return
    kind = {"include fifo": "a FIFO", "mesh device": "a character device", "mesh directory": "a directory"}[case]
    {"include fifo": lambda: fifo(tmp_path / "inc.xml"), "mesh device": lambda: dev_zero(tmp_path / "mesh.ply"),
     "mesh directory": lambda: (tmp_path / "mesh.ply").mkdir()}[case]()
    what = "included XML file" if case == "include fifo" else "file the scene names"
    with pytest.raises(UserError, match=rf"(inc.xml|mesh.ply): {what} is {kind}, not a regular file"):
        scene_hash(load_scene(toml))


@pytest.mark.parametrize("make, kind", [(fifo, "a FIFO"), (dev_zero, "a character device")], ids=["fifo", "device"])
def test_check_refuses_a_special_file_as_baseline_in_one_line(tmp_path, capsys, no_hang, make, kind):
    baseline = make(tmp_path / "base.json")
    rc, _, err = run_cli(capsys, "check", "spheres", "--path", "short", "--baseline", baseline,
                         "--cache-dir", tmp_path / "cache")
    assert rc == 2
    assert err.strip().splitlines() == [f"ibr-harness: error: {baseline}: baseline is {kind}, not a regular file; "
                                        "pass a regular file"], err


# ---- face indices --------------------------------------------------------------------------------

PLY_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")
TRIANGLE = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float64)


def ply_mesh(fmt: str, faces, *, counts=None, count="uchar", index="int", name="vertex_indices",
             extra: bool = False) -> bytes:
    """A PLY of `TRIANGLE`'s 3 vertices and ``faces`` (index triples; ``counts`` the list lengths written, 3 by
    default) in ``fmt``; ``extra``: vertex normals, an ``edge`` element before the faces and a face property after
    the list, so the faces lie where only the header's types say."""
    counts = [3] * len(faces) if counts is None else counts
    normals = ("nx", "ny", "nz") if extra else ()
    header = ("ply\n" f"format {fmt} 1.0\n" f"comment made by {__name__}\n" "element vertex 3\n"
              + "".join(f"property float {p}\n" for p in ("x", "y", "z", *normals))
              + ("element edge 1\nproperty int vertex1\nproperty int vertex2\n" if extra else "")
              + f"element face {len(faces)}\nproperty list {count} {index} {name}\n"
              + ("property uchar flags\n" if extra else "") + "end_header\n").encode()
    vertices = np.concatenate([TRIANGLE, np.zeros((3, len(normals)))], axis=1)
    rows = [(c, *f, *((7,) if extra else ())) for c, f in zip(counts, faces)]
    if fmt == "ascii":
        lines = [*(" ".join(map(repr, v.tolist())) for v in vertices), *(["0 1"] if extra else []),
                 *(" ".join(map(str, r)) for r in rows)]
        return header + ("\n".join(lines) + "\n").encode()
    o = ">" if fmt == "binary_big_endian" else "<"
    types = {"uchar": "u1", "ushort": "u2", "int": "i4", "uint": "u4"}
    face = np.dtype([("n", o + types[count]), ("i", o + types[index], 3)] + ([("flags", "u1")] if extra else []))
    edge = np.array([(0, 1)], [("a", o + "i4"), ("b", o + "i4")]).tobytes() if extra else b""
    return (header + vertices.astype(o + "f4").tobytes() + edge
            + np.array([(r[0], r[1:4], *r[4:]) for r in rows], face).tobytes())


def mesh_scene(folder: Path, name: str, data: bytes) -> Path:
    """A scene in ``folder`` whose one shape is the mesh file ``name`` holding ``data``; its XML file."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_bytes(data)
    shape = f'<shape type="{Path(name).suffix[1:]}"><string name="filename" value="{name}"/></shape>'
    return write_scene(folder, shape, nodes=[(0.3, 0.3, 1.0)]).with_suffix(".xml")


@pytest.mark.parametrize("fmt", PLY_FORMATS)
@pytest.mark.parametrize("layout", [{}, {"extra": True, "count": "ushort", "index": "uint", "name": "vertex_index"}],
                         ids=["plain", "extra"])
def test_a_ply_face_index_out_of_range_is_refused(tmp_path, fmt, layout):
    good = mesh_scene(tmp_path, "mesh.ply", ply_mesh(fmt, [[0, 1, 2], [2, 1, 0]], **layout))
    check_meshes(scene_files(good))
    bad = mesh_scene(tmp_path, "bad.ply", ply_mesh(fmt, [[0, 1, 2], [0, 1, 2], [2, 99, 0]], **layout))
    with pytest.raises(UserError, match=rf"^{tmp_path / 'bad.ply'}: face 2 refers to vertex 99 but the mesh has 3 "
                                        "vertices; fix or re-export the mesh$"):
        check_meshes(scene_files(bad))


@pytest.mark.parametrize("fmt", PLY_FORMATS)
def test_a_ply_face_that_is_not_a_triangle_or_is_cut_off_is_refused(tmp_path, fmt):
    quad = mesh_scene(tmp_path, "quad.ply", ply_mesh(fmt, [[0, 1, 2], [0, 1, 2]], counts=[3, 4]))
    with pytest.raises(UserError, match=r"quad.ply: face 1 has 4 vertices; Mitsuba loads triangles only"):
        check_meshes(scene_files(quad))
    whole = ply_mesh(fmt, [[0, 1, 2], [0, 1, 2]])
    cut = mesh_scene(tmp_path, "cut.ply", whole[:-5])
    with pytest.raises(UserError, match=r"cut.ply: not a mesh Mitsuba can read \(the PLY data ends before its 2 faces"):
        check_meshes(scene_files(cut))


def obj_mesh(faces: list[str], *, vt: int = 0, vn: int = 0) -> bytes:
    """An OBJ of `TRIANGLE`'s vertices, ``vt`` texture coordinates and ``vn`` normals, then the ``f`` lines
    ``faces``."""
    lines = [f"v {x} {y} {z}" for x, y, z in TRIANGLE] + ["vt 0 0"] * vt + ["vn 0 0 1"] * vn
    return ("# made by the tests\n" + "\n".join(lines + [f"f {f}" for f in faces]) + "\n").encode()


@pytest.mark.parametrize("face, message", [
    ("1 2 4", "refers to vertex 4 but the mesh has 3 vertices before it"),
    ("1/1 2/1 3/2", "refers to texture coordinate 2 but the mesh has 1 texture coordinate before it"),
    ("1//1 2//1 3//5", "refers to normal 5 but the mesh has 1 normal before it"),
    ("0 1 2", "refers to vertex 0 but the mesh has 3 vertices before it"),
    ("1 2 -1", "uses the relative index -1, which Mitsuba 3.9.1 does not read"),
], ids=["vertex", "uv", "normal", "zero", "relative"])
def test_an_obj_face_index_out_of_range_is_refused(tmp_path, face, message):
    good = mesh_scene(tmp_path, "mesh.obj", obj_mesh(["1/1/1 2/1/1 3/1/1", "1 2 3 1", "3//1 2//1 1//1"], vt=1, vn=1))
    check_meshes(scene_files(good))
    bad = mesh_scene(tmp_path, "bad.obj", obj_mesh(["1 2 3", "3 2 1", face], vt=1, vn=1))
    with pytest.raises(UserError, match=rf"^{tmp_path / 'bad.obj'}: face 2 \(line 9\) {message}"):
        check_meshes(scene_files(bad))


def test_obj_faces_are_checked_against_the_lines_above_them_across_chunks(tmp_path, monkeypatch):
    from harness.scene import meshes

    # Few bytes a chunk: every line boundary, and lines split across chunks, are met.
    monkeypatch.setattr(meshes, "_OBJ_CHUNK", 7)
    rng = np.random.default_rng(3)
    faces = [" ".join(map(str, rng.integers(1, 4, 3))) for _ in range(40)]
    data = obj_mesh(faces) + b"v 1 1 1\nf 1 2 4\n  f 4 3 2\nf 4 5 1 # a comment\n"
    with pytest.raises(UserError, match=r"face 42 \(line 48\) refers to vertex 5 but the mesh has 4 vertices before"):
        check_meshes(scene_files(mesh_scene(tmp_path, "mesh.obj", data)))


def serialized_mesh(shapes: list[list[int]], *, flags: int = 0x1000, version: int = 4) -> bytes:
    """Mitsuba's serialized format: one shape of `TRIANGLE`'s vertices per index list of ``shapes``, each with
    the vertex arrays ``flags`` names (0x1 normals, 0x2 UVs, 0x8 colours, 0x2000 doubles)."""
    out, starts = b"", []
    scalar = "<f8" if flags & 0x2000 else "<f4"
    per_vertex = 3 + 3 * bool(flags & 0x1) + 2 * bool(flags & 0x2) + 3 * bool(flags & 0x8)
    for k, indices in enumerate(shapes):
        body = struct.pack("<I", flags) + (f"shape{k}".encode() + b"\0" if version == 4 else b"")
        body += struct.pack("<QQ", 3, len(indices) // 3)
        vertices = np.zeros((3, per_vertex))
        vertices[:, :3] = TRIANGLE
        body += vertices.astype(scalar).tobytes() + np.asarray(indices, "<u4").tobytes()
        starts.append(len(out))
        out += struct.pack("<HH", 0x041C, version) + zlib.compress(body)
    return out + np.asarray(starts, "<u8" if version == 4 else "<u4").tobytes() + struct.pack("<I", len(shapes))


@pytest.mark.parametrize("flags, version", [(0x1000, 4), (0x1000 | 0x1 | 0x2, 4), (0x2000 | 0x1 | 0x8, 4),
                                            (0x1000, 3)], ids=["plain", "normals-uvs", "double-colours", "v3"])
def test_a_serialized_face_index_out_of_range_is_refused(tmp_path, flags, version):
    good = mesh_scene(tmp_path, "mesh.serialized", serialized_mesh([[0, 1, 2], [2, 1, 0, 0, 1, 2]], flags=flags,
                                                                   version=version))
    check_meshes(scene_files(good))
    bad = mesh_scene(tmp_path, "bad.serialized", serialized_mesh([[0, 1, 2], [0, 1, 2, 0, 3, 1]], flags=flags,
                                                                 version=version))
    with pytest.raises(UserError, match=r"bad.serialized: face 1 of shape 1 refers to vertex 3 but the mesh has 3"):
        check_meshes(scene_files(bad))


@pytest.mark.slow
def test_a_bad_mesh_is_refused_before_mitsuba_reads_it_and_a_good_one_loads(tmp_path):
    # scalar_rgb: the code before the check let Mitsuba load the garbage there (the LLVM variants abort).
    good = load_scene(mesh_scene(tmp_path / "good", "mesh.ply", ply_mesh("binary_little_endian", [[0, 1, 2]]))
                      .with_suffix(".toml"))
    lo, hi = scene_bounds(good, variant="scalar_rgb")
    np.testing.assert_allclose([lo, hi], [[0, 0, 0], [1, 1, 0]])
    bad = load_scene(mesh_scene(tmp_path / "bad", "mesh.ply", ply_mesh("ascii", [[0, 1, 99]])).with_suffix(".toml"))
    with pytest.raises(UserError, match=rf"{tmp_path / 'bad' / 'mesh.ply'}: face 0 refers to vertex 99"):
        scene_bounds(bad, variant="scalar_rgb")


@pytest.mark.slow
def test_mitsuba_refuses_relative_obj_indices_too(tmp_path):
    import mitsuba as mi

    xml = mesh_scene(tmp_path, "mesh.obj", obj_mesh(["-3 -2 -1"]))
    with pytest.raises(UserError, match="uses the relative index -3, which Mitsuba 3.9.1 does not read"):
        check_meshes(scene_files(xml))
    mi.set_variant("scalar_rgb")
    with pytest.raises(RuntimeError, match="invalid vertex"):  # what the check says of it holds
        mi.load_file(str(xml))
