"""``--save-images``: the files of every frame, their numbers against metrics.json; frames.csv; a face's wireframe."""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from PIL import Image

from harness.cli import main
from harness.evaluate.nodes import face_wireframe
from harness.score.metrics import psnr, display_floats
from harness.score.regions import CLASSES, Regions
from harness.render.mitsuba import read_frame
from harness.outputs.images import region_image
from harness.outputs.store import CSV_COLUMNS
from ibr.analytic import OFFCENTRE_SPHERE, offcentre_room_node
from ibr.cubemap import AXIS, direction_to_face
from ibr.exr import read_channels
from ibr.triangulation import triangulate
from tests.harness.cli_helpers import run_cli

STRATEGIES = ("mesh_layering", "weighted_blending")
SMALL = ("--path", "short", "--face-resolution", "32", "--spp", "4", "--workers", "0")
PNG_DB = 0.05
"""How far a PSNR from the 8-bit PNGs may lie from the one scored (rounding to 1/255 adds noise ~1e-6 MSE)."""


def _png(path) -> np.ndarray:
    return np.asarray(Image.open(path), dtype=np.float64) / 255.0


def _rgb(path) -> np.ndarray:
    _, ch = read_channels(path)
    return np.stack([ch["R"], ch["G"], ch["B"]], axis=-1)


@pytest.fixture(scope="module")
def saved(tmp_path_factory, mitsuba_variant, render_cache):
    """A run with --save-images: its output folder and metrics.json."""
    tmp = tmp_path_factory.mktemp("saved")
    out = tmp / "out"
    assert main(["-q", "run", "spheres", "--out", str(out), "--cache-dir", str(render_cache), "--strategies",
                 ",".join(STRATEGIES), "--variant", mitsuba_variant, "--save-images", *SMALL]) == 0
    return out, json.loads((out / "metrics.json").read_text())


def test_every_frame_has_its_files(saved):
    out, doc = saved
    names = {f"{i:04d}" for i in range(doc["frames"])}
    for folder in ("truth", "regions", *STRATEGIES, *(f"{s}/error" for s in STRATEGIES)):
        files = sorted(p.name for p in (out / "images" / folder).iterdir() if p.is_file())
        assert files == sorted(f"{n}{ext}" for n in names for ext in (".exr", ".png")), folder
    assert not list(out.rglob(".*"))  # no temporary file left


def test_saved_images_reproduce_the_reported_psnr(saved):
    out, doc = saved
    for s in STRATEGIES:
        for entry in doc["strategies"][s]["per_frame"]:
            name, reported = f"{entry['frame']:04d}", entry["psnr"]
            truth = read_frame(out / "images" / "truth" / f"{name}.exr")
            # linear EXRs through the scoring's display transform: the same numbers, to rounding
            exr = psnr(display_floats(truth.color), display_floats(_rgb(out / "images" / s / f"{name}.exr")), data_range=1.0)
            assert exr.value == pytest.approx(reported, abs=1e-6)
            png = psnr(_png(out / "images" / "truth" / f"{name}.png"), _png(out / "images" / s / f"{name}.png"),
                       data_range=1.0)
            assert png.value == pytest.approx(reported, abs=PNG_DB)
            _, err = read_channels(out / "images" / s / "error" / f"{name}.exr")
            assert -10 * math.log10(float(np.mean(err["sq_error"], dtype=np.float64))) == pytest.approx(reported, abs=1e-4)
            # the pose metrics.json gives the frame is the camera the truth was rendered with
            for key in ("eye", "forward", "up"):
                np.testing.assert_allclose(getattr(truth.camera, key), entry[key], rtol=1e-12)


def test_region_files_agree(saved):
    out, doc = saved
    _, ch = read_channels(out / "images" / "regions" / "0000.exr")
    label, edges = ch["class"], ch["edges"]
    assert set(np.unique(label)) <= set(range(len(CLASSES))) and set(np.unique(edges)) <= {0.0, 1.0}
    colours = region_image(Regions(label=label.astype(np.int8), edges=edges > 0.5))
    np.testing.assert_allclose(_png(out / "images" / "regions" / "0000.png"), colours, atol=0.5 / 255)
    truth = read_frame(out / "images" / "truth" / "0000.exr")
    assert np.all(label[~truth.hit] == CLASSES.index("background"))  # the truth sees sky there


def test_frames_csv_holds_the_per_frame_numbers(saved):
    out, doc = saved
    with open(out / "frames.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == CSV_COLUMNS
    names = [*STRATEGIES, *doc["reference"]]
    assert len(rows) == doc["frames"] * len(names)
    for row in rows:
        group = doc["strategies"] if row["strategy"] in doc["strategies"] else doc["reference"]
        entry = group[row["strategy"]]["per_frame"][int(row["frame"])]
        for key in ("psnr", "ssim", "flip", "tear_coverage"):
            assert (float(row[key]) if row[key] else None) == entry[key]
        assert [float(row[f"eye_{a}"]) for a in "xyz"] == entry["eye"]


def test_a_run_without_save_images_removes_the_earlier_ones(saved, tmp_path, capsys, mitsuba_variant, render_cache):
    import shutil

    out = tmp_path / "out"
    shutil.copytree(saved[0], out)
    (out / "notes.txt").write_text("mine")
    rc, _, err = run_cli(capsys, "-q", "run", "spheres", "--out", out, "--cache-dir", render_cache,
                         "--strategies", STRATEGIES[0], "--variant", mitsuba_variant, *SMALL)
    assert rc == 0, err
    assert not (out / "images").exists() and (out / "notes.txt").read_text() == "mine"


def test_face_wireframe_lies_on_the_faces_samples():
    size = 32
    node = offcentre_room_node(size, sphere=OFFCENTRE_SPHERE)
    mesh = triangulate(node, method="bottomup", max_error=0.5)
    w = face_wireframe(mesh, size)
    counts = np.diff(mesh.face_offsets)
    assert w is not None and counts[w.face] == counts.max() == len(w.triangles) == len(w.tear)
    # the room has no sky: the face's triangles tile it exactly, (s - 1)^2 square pixels between sample centres
    a, b, c = (w.points[w.triangles[:, k]].astype(np.float64) for k in range(3))
    area = 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1]))
    assert area.sum() == pytest.approx((size - 1) ** 2, rel=1e-4)
    # every vertex is a sample of that face: on the grid, where the cube map's own lookup puts its direction,
    # at the depth the node holds there
    used = np.unique(mesh.triangles[mesh.face_offsets[w.face]:mesh.face_offsets[w.face + 1]])
    np.testing.assert_allclose(w.points, np.round(w.points), atol=1e-3)
    face, row, col = direction_to_face(mesh.vertices[used].astype(np.float64))
    inner = face == w.face  # edge vertices may look up a neighbouring face
    assert inner.mean() > 0.5
    pts = w.points  # point k is vertex used[k]
    np.testing.assert_allclose(pts[inner], np.stack([col, row], axis=1)[inner] * (size - 1), atol=1e-3)
    r, c = np.round(pts[:, 1]).astype(int), np.round(pts[:, 0]).astype(int)
    np.testing.assert_allclose(mesh.vertices[used] @ AXIS[w.face], node.depth[w.face, r, c], rtol=1e-5)


def test_check_saves_images_to_its_out(tmp_path, capsys, mitsuba_variant, render_cache):
    common = ("check", "spheres", "--baseline", tmp_path / "base.json", "--update-baseline", "--cache-dir",
              render_cache, "--strategies", STRATEGIES[0], "--variant", mitsuba_variant, *SMALL)
    rc, _, err = run_cli(capsys, *common, "--out", tmp_path / "imgs")
    assert rc == 2 and "--save-images" in err  # --out alone would write nothing
    rc, _, err = run_cli(capsys, "-q", *common, "--out", tmp_path / "imgs", "--save-images")
    assert rc == 0, err
    assert (tmp_path / "base.json").is_file()
    assert sorted(p.name for p in (tmp_path / "imgs" / "images").iterdir()) == sorted([STRATEGIES[0], "regions", "truth"])
