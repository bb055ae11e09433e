"""``ibr-harness export``: the conventions by reprojection against exact ray casts of the emitting box room, both
formats read back from what they wrote (the COLMAP models, depth-derived points included, by pycolmap too);
atomic writes, links and bad input.

Depth agrees with the analytic ray cast to `DEPTH_REL` (relative): a few float32 roundings, far below what a
half-pixel error in the intrinsics moves it by on the walls seen at an angle (each check also shows that the wrong,
integer-centred principal point fails it by more than ten times the tolerance).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pycolmap
import pytest
from PIL import Image

from harness.cli import main
from harness.outputs.export import point_stride, quaternion
from tests.harness.cli_helpers import run_cli
from tests.harness.scenes import NODES, PATHS, room_depth, room_xml, write_scene

DEPTH_REL = 2e-6
"""Largest relative difference between an exported depth and the analytic one."""
FACE = 16
"""Face size of the exported nodes."""
REPROJECTION_PX = 1e-3
"""Largest distance, in pixels, between a COLMAP point's projection (by pycolmap) and its recorded observation."""


@pytest.fixture(scope="module")
def exported(tmp_path_factory, mitsuba_variant):
    """The room scene exported with its truth as nerfstudio and as COLMAP (one render cache)."""
    root = tmp_path_factory.mktemp("export")
    toml = write_scene(root / "scene", room_xml(), nodes=NODES, paths=[PATHS[0]], face_resolution=FACE, spp=1)
    outs = {}
    for fmt in ("nerfstudio", "colmap"):
        outs[fmt] = root / fmt
        rc = main(["export", str(toml), "--path", "short", "--format", fmt, "--out", str(outs[fmt]), "--with-truth",
                   "--cache-dir", str(root / "cache"), "--variant", mitsuba_variant, "-q"])
        assert rc == 0
    return toml, outs


# ---- reading the exports back: one camera per image, rays through every pixel centre (at +0.5) -------------

def _ns_cameras(out):
    doc = json.loads((out / "transforms.json").read_text())
    cams = []
    for f in doc["frames"]:
        c2w = np.asarray(f["transform_matrix"])
        cams.append(dict(name=f["file_path"], depth=out / f["depth_file_path"], mask=out / f["mask_path"],
                         w=f["w"], h=f["h"], fx=f["fl_x"], fy=f["fl_y"], cx=f["cx"], cy=f["cy"],
                         rot=c2w[:3, :3] @ np.diag([1.0, -1.0, -1.0]), eye=c2w[:3, 3]))
    return cams, doc


def _rotation(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _colmap_cameras(out, model, folder):
    """Cameras of a COLMAP text model; ``rot`` is camera-to-world in OpenCV axes, like `_ns_cameras`'."""
    intr = {}
    for line in (out / "sparse" / model / "cameras.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            cid, kind, w, h, fx, fy, cx, cy = line.split()
            assert kind == "PINHOLE"
            intr[cid] = dict(w=int(w), h=int(h), fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy))
    cams = []
    lines = [x for x in (out / "sparse" / model / "images.txt").read_text().splitlines() if not x.startswith("#")]
    for line in lines[::2]:
        _, *pose, cid, name = line.split()
        rot, t = _rotation(np.asarray(pose[:4], float)), np.asarray(pose[4:], float)
        stem = name.rsplit(".", 1)[0]
        cams.append(dict(intr[cid], name=f"{folder}images/{name}", depth=out / f"{folder}depth/{stem}.npy",
                         mask=out / f"{folder}masks/{stem}.png", rot=rot.T, eye=-rot.T @ t))
    return cams


def _rays(cam, shift=0.0):
    """World directions through every pixel centre (OpenCV camera z component 1), (h, w, 3)."""
    j, i = np.meshgrid(np.arange(cam["w"]) + 0.5, np.arange(cam["h"]) + 0.5)
    local = np.stack([(j - cam["cx"] - shift) / cam["fx"], (i - cam["cy"] - shift) / cam["fy"], np.ones_like(j)], -1)
    return local @ cam["rot"].T


def _project(cam, points):
    """Continuous pixel coordinates (centres at +0.5) and camera z of world ``points`` (n, 3)."""
    local = (points - cam["eye"]) @ cam["rot"]
    z = local[:, 2]
    return np.stack([local[:, 0] / z * cam["fx"] + cam["cx"], local[:, 1] / z * cam["fy"] + cam["cy"]], -1), z


def _depth_error(cam, shift=0.0):
    """Largest relative difference, over hit pixels, between the exported depth and the analytic ray cast."""
    depth, hit = np.load(cam["depth"]), np.asarray(Image.open(cam["mask"])) == 255
    truth, _ = room_depth(cam["eye"], _rays(cam, shift))
    return float(np.max(np.abs(depth[hit] - truth[hit]) / truth[hit]))


def _all_cameras(outs):
    ns, _ = _ns_cameras(outs["nerfstudio"])
    colmap = _colmap_cameras(outs["colmap"], "0", "") + _colmap_cameras(outs["colmap"], "test", "test/")
    return {"nerfstudio": ns, "colmap": colmap}


@pytest.mark.parametrize("fmt", ["nerfstudio", "colmap"])
def test_every_exported_depth_pixel_lands_on_the_true_surface(exported, fmt):
    cams = _all_cameras(exported[1])[fmt]
    assert len([c for c in cams if "node" in c["name"]]) > 0 and len([c for c in cams if "test" in c["name"]]) == 3
    for cam in cams:
        assert np.asarray(Image.open(cam["mask"])).any()
        assert _depth_error(cam) < DEPTH_REL, cam["name"]
    # The integer-centred principal point ((s-1)/2, the other convention) is half a pixel off: caught wherever a
    # camera sees a wall at an angle (a wall square to the axis has the same planar depth at every pixel).
    for kind in ("node", "test"):
        assert max(_depth_error(c, shift=-0.5) for c in cams if kind in c["name"]) > 10 * DEPTH_REL, kind


def _face_points(cam):
    depth, hit = np.load(cam["depth"]), np.asarray(Image.open(cam["mask"])) == 255
    return (cam["eye"] + depth[..., None] * _rays(cam))[hit]


def _interpolated_depth(test, xy):
    """The test frame's exported (Mitsuba) depth at continuous pixel ``xy``: 1/z interpolated bilinearly, exact on
    a plane; NaN where the four pixel centres around it do not all see the same wall."""
    depth = np.load(test["depth"])
    _, wall = room_depth(test["eye"], _rays(test))
    x0, y0 = np.floor(xy[:, 0] - 0.5).astype(int), np.floor(xy[:, 1] - 0.5).astype(int)
    ok = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < test["w"]) & (y0 + 1 < test["h"])
    x0, y0, ax, ay = x0[ok], y0[ok], xy[ok, 0] - 0.5 - x0[ok], xy[ok, 1] - 0.5 - y0[ok]
    corners = [(y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)]
    same = np.all([wall[c] == wall[corners[0]] for c in corners], axis=0)
    weights = [(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay]
    inv = sum(w / depth[c] for w, c in zip(weights, corners))
    out = np.full(len(xy), np.nan)
    out[np.flatnonzero(ok)[same]] = 1.0 / inv[same]
    return out


@pytest.mark.parametrize("fmt", ["nerfstudio", "colmap"])
def test_face_points_project_into_the_test_cameras_where_their_truth_says(exported, fmt):
    cams = _all_cameras(exported[1])[fmt]
    faces, tests = [c for c in cams if "node" in c["name"]], [c for c in cams if "test" in c["name"]]
    points = np.concatenate([_face_points(c) for c in faces])
    compared = 0
    for test in tests:
        xy, z = _project(test, points)
        found = _interpolated_depth(test, xy)
        seen = np.isfinite(found) & (z > 0)
        compared += int(seen.sum())
        assert np.max(np.abs(found[seen] - z[seen]) / z[seen]) < DEPTH_REL, test["name"]
        # Half a pixel off (the other pixel-centre convention) in the test camera: caught.
        shifted = _interpolated_depth(test, xy + 0.5)
        both = np.isfinite(shifted) & seen
        assert np.max(np.abs(shifted[both] - z[both]) / z[both]) > 10 * DEPTH_REL, test["name"]
    assert compared > 30  # face points seen by a test camera, away from the walls' edges


def test_conventions_as_written(exported):
    toml, outs = exported
    cams, doc = _ns_cameras(outs["nerfstudio"])
    face = next(c for c in cams if "node" in c["name"])
    assert (face["w"], face["fx"], face["cx"]) == (FACE, (FACE - 1) / 2, FACE / 2)
    test = next(c for c in cams if "test" in c["name"])
    assert test["fx"] == pytest.approx(24 / (2 * math.tan(math.radians(PATHS[0]["fov"]) / 2)))
    assert (test["cx"], test["cy"]) == (12.0, 8.0)
    assert doc["depth_unit_scale_factor"] == 1.0 and doc["ibr_export"]["depth"] == "planar"
    assert set(doc["test_filenames"]) == {c["name"] for c in cams if "test" in c["name"]} == set(doc["val_filenames"])
    assert len(doc["train_filenames"]) + 3 == len(doc["frames"])
    # Faces no frame of the path can see are skipped: fewer than 2 x 6 faces.
    assert len(doc["train_filenames"]) < 12
    depth = np.load(face["depth"])
    assert depth.dtype == np.float32 and depth.shape == (FACE, FACE)
    png = Image.open(outs["nerfstudio"] / face["name"])
    assert png.mode == "RGB" and png.size == (FACE, FACE)
    assert not json.loads((outs["nerfstudio"] / "transforms_test.json").read_text())["frames"][0].get("depth_file_path")
    assert (outs["colmap"] / "sparse" / "0" / "points3D.txt").exists()
    assert not [p for out in outs.values() for p in out.rglob(".*")]  # no temporary file left


# ---- COLMAP's points3D.txt: the faces' depth back-projected, read back by pycolmap -------------------------

def _colmap_points(model):
    """Per point of a COLMAP model read by pycolmap: its position, colour, error, image, 2D observation (x, y),
    the observation's depth in that camera, its projection there and the camera's centre."""
    rec = pycolmap.Reconstruction(str(model))
    rows = []
    for pid, p in rec.points3D.items():
        (el,) = p.track.elements  # one observation: the face it came from
        image = rec.images[el.image_id]
        obs = image.points2D[el.point2D_idx]
        assert obs.point3D_id == pid
        local = image.cam_from_world() * p.xyz
        rows.append(dict(xyz=np.asarray(p.xyz), rgb=np.asarray(p.color), error=p.error, image=image.name,
                         xy=np.asarray(obs.xy), z=local[2], proj=np.asarray(image.camera.img_from_cam(local)),
                         eye=np.asarray(image.projection_center())))
    return rec, rows


def _check_points(out, rows):
    """Each point: on its observation's pixel centre, at that pixel's exported depth and colour, and on the
    room's true surface along that pixel's ray."""
    for r in rows:
        stem = r["image"].rsplit(".", 1)[0]
        col, row = (r["xy"] - 0.5).astype(int)
        assert np.array_equal(r["xy"], [col + 0.5, row + 0.5])  # a pixel centre, at +0.5
        assert np.linalg.norm(r["proj"] - r["xy"]) < REPROJECTION_PX
        depth = float(np.load(out / "depth" / f"{stem}.npy")[row, col])
        assert r["z"] == pytest.approx(depth, rel=1e-9)
        assert np.array_equal(r["rgb"], np.asarray(Image.open(out / "images" / r["image"]))[row, col])
        assert r["error"] == 0
        # Scaled by the ray cast's distance the point's offset from the camera is 1: it lies on the true wall.
        t, _ = room_depth(r["eye"], (r["xyz"] - r["eye"])[None])
        assert abs(t[0] - 1) < DEPTH_REL, r


def test_colmap_points_are_the_faces_depth_read_back_by_pycolmap(exported):
    out = exported[1]["colmap"]
    rec, rows = _colmap_points(out / "sparse" / "0")
    masks = [np.asarray(Image.open(p)) == 255 for p in sorted((out / "masks").glob("*.png"))]
    # The default budget is far above the faces' pixels: every pixel that saw geometry is a point.
    assert len(rows) == rec.num_points3D() == sum(int(m.sum()) for m in masks) > 0
    assert rec.num_images() == len(masks) and all(im.num_points3D > 0 for im in rec.images.values())
    _check_points(out, rows)
    test = pycolmap.Reconstruction(str(out / "sparse" / "test"))
    assert test.num_images() == 3 and test.num_points3D() == 0
    # The point IDs, the tracks and the POINTS2D lines are one numbering: 1..n over the images in order.
    ids = [p.point3D_id for i in sorted(rec.images) for p in rec.images[i].points2D]
    assert ids == list(range(1, len(rows) + 1)) == sorted(rec.points3D)
    # COLMAP's own header lines, with its counts.
    model = out / "sparse" / "0"
    assert (model / "points3D.txt").read_text().splitlines()[2] == \
        f"# Number of points: {len(rows)}, mean track length: 1"
    assert (model / "images.txt").read_text().splitlines()[3] == \
        f"# Number of images: {len(masks)}, mean observations per image: {len(rows) / len(masks):.6g}"


def test_points_are_subsampled_evenly_within_the_budget(exported, tmp_path, capsys, mitsuba_variant):
    toml, outs = exported
    texts, said = [], []
    for name, n in (("a", 300), ("b", 300), ("none", 0), ("few", 3)):
        rc, stdout, err = run_cli(capsys, "export", toml, "--path", "short", "--format", "colmap", "--points", n,
                                  "--out", tmp_path / name, "--cache-dir", outs["colmap"].parent / "cache",
                                  "--variant", mitsuba_variant)
        assert rc == 0 and "0 rendered" in stdout, err
        said.append(stdout)
        texts.append([(tmp_path / name / "sparse" / "0" / f).read_text() for f in ("images.txt", "points3D.txt")])
    assert texts[0] == texts[1]  # deterministic
    rec, rows = _colmap_points(tmp_path / "a" / "sparse" / "0")
    faces = rec.num_images()
    stride = point_stride([FACE] * faces, 300)
    per_face = math.ceil(FACE / stride) ** 2
    assert stride > 1 and faces * per_face <= 300 < faces * math.ceil(FACE / (stride - 1)) ** 2
    # The room is closed: every grid pixel saw a wall, so each face holds the whole grid, centred in the face.
    assert len(rows) == faces * per_face and f", {len(rows)} point(s) as colmap" in said[0]
    assert ", 0 point(s) as colmap" in said[2]
    start = (FACE - 1 - stride * ((FACE - 1) // stride)) // 2
    grid = set((np.arange(start, FACE, stride) + 0.5).tolist())
    assert {x for r in rows for x in r["xy"].tolist()} == grid
    _check_points(tmp_path / "a", rows)
    empty = pycolmap.Reconstruction(str(tmp_path / "none" / "sparse" / "0"))
    assert empty.num_points3D() == 0 and empty.num_images() == faces
    assert texts[2][1].splitlines()[2] == "# Number of points: 0, mean track length: 0"
    # Fewer points than faces: one centre sample a face, evenly spaced faces kept.
    _, few = _colmap_points(tmp_path / "few" / "sparse" / "0")
    assert len(few) == 3 and all(np.array_equal(r["xy"], [FACE / 2 - 0.5] * 2) for r in few)
    _check_points(tmp_path / "few", few)


def test_point_stride_is_the_smallest_within_the_budget():
    rng = np.random.default_rng(2)
    for _ in range(200):
        sizes, budget = rng.integers(1, 300, size=rng.integers(1, 20)).tolist(), int(rng.integers(1, 10 ** 6))
        g = point_stride(sizes, budget)
        assert sum(math.ceil(s / g) ** 2 for s in sizes) <= budget or g >= max(sizes)
        assert g == 1 or sum(math.ceil(s / (g - 1)) ** 2 for s in sizes) > budget
    assert point_stride([16, 16], 0) == 0 and point_stride([], 10) == 0 and point_stride([16], 10 ** 6) == 1
    assert point_stride([16, 9, 16], 2) == 16  # fewer samples than faces: one a face (then thinned)


def test_quaternion_round_trips():
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.normal(size=4)
        q = q / np.linalg.norm(q) * np.sign(q[0])
        assert np.allclose(quaternion(_rotation(q)), q, atol=1e-12)
    for r in (np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])):
        assert np.allclose(_rotation(quaternion(r)), r, atol=1e-12)


def test_images_only_and_a_second_export_replaces_the_first(exported, tmp_path, capsys, mitsuba_variant):
    toml, outs = exported
    out = tmp_path / "out"
    (out / "images").mkdir(parents=True)
    (out / "images" / "stale.png").write_bytes(b"x")
    (out / "notes.txt").write_text("mine")
    rc, stdout, err = run_cli(capsys, "export", toml, "--format", "images", "--out", out, "--cache-dir",
                              outs["nerfstudio"].parent / "cache", "--variant", mitsuba_variant)
    assert rc == 0, err
    assert "removed 1 file(s)" in stdout and "skipped faces" in stdout and "0 rendered" in stdout
    assert not (out / "images" / "stale.png").exists() and (out / "notes.txt").read_text() == "mine"
    assert not (out / "transforms.json").exists() and not (out / "sparse").exists() and not (out / "test").exists()
    assert len(list((out / "depth").glob("*.npy"))) == len(list((out / "images").glob("*.png"))) > 0


def test_a_linked_output_subfolder_is_refused(exported, tmp_path, capsys, mitsuba_variant):
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "depth").symlink_to(tmp_path / "elsewhere")
    rc, _, err = run_cli(capsys, "export", exported[0], "--out", tmp_path / "out", "--variant", mitsuba_variant,
                         "--cache-dir", tmp_path / "cache")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "symbolic link" in err, err
    assert not any((tmp_path / "elsewhere").iterdir())


@pytest.mark.parametrize("bad, says", [(("--format", "ply"), "--format 'ply'"), (("--points", "-1"), "--points -1")])
def test_a_bad_format_or_point_count_is_one_line_and_exit_2(tmp_path, capsys, bad, says):
    rc, _, err = run_cli(capsys, "export", "spheres", *bad, "--out", tmp_path / "out")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and says in err, err
    assert not (tmp_path / "out").exists()


def test_an_interrupted_export_leaves_whole_files_only(exported, tmp_path, capsys, mitsuba_variant, monkeypatch):
    from harness.outputs import export

    calls = []
    real = export.save_png

    def interrupt_at_the_fifth(path, image):
        calls.append(path)
        if len(calls) == 5:
            raise KeyboardInterrupt
        real(path, image)

    monkeypatch.setattr(export, "save_png", interrupt_at_the_fifth)
    out = tmp_path / "out"
    rc, _, _ = run_cli(capsys, "export", exported[0], "--out", out, "--variant", mitsuba_variant,
                       "--cache-dir", exported[1]["nerfstudio"].parent / "cache")
    assert rc == 130
    assert not [p for p in out.rglob(".*")] and not (out / "transforms.json").exists()
    for p in out.rglob("*.png"):
        Image.open(p).load()
