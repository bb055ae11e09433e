"""``ibr-harness export``: the conventions by reprojection against exact ray casts of the emitting box room, both
formats read back from what they wrote; atomic writes, links and bad input.

Depth agrees with the analytic ray cast to `DEPTH_REL` (relative): a few float32 roundings, far below what a
half-pixel error in the intrinsics moves it by on the walls seen at an angle (each check also shows that the wrong,
integer-centred principal point fails it by more than ten times the tolerance).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image

from harness.cli import main
from harness.outputs.export import quaternion
from tests.harness.cli_helpers import run_cli
from tests.harness.scenes import NODES, PATHS, room_depth, room_xml, write_scene

DEPTH_REL = 2e-6
"""Largest relative difference between an exported depth and the analytic one."""
FACE = 16
"""Face size of the exported nodes."""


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


def test_a_bad_format_is_one_line_and_exit_2(tmp_path, capsys):
    rc, _, err = run_cli(capsys, "export", "spheres", "--format", "ply", "--out", tmp_path / "out")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "--format 'ply'" in err, err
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
