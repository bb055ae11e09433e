"""``examples/external/splat.py``: an outside method run on an ``ibr-harness export`` in a subprocess, as a user
would run one, and its images compared with the exported truth of the test split.

The scene is the command-line tests' emitting room (`tests.harness.scenes`) with two boxes in front of the
path, so the test frames see occluders with parallax and disocclusions; its colours are exact at any spp, so
the comparison measures the method, not Monte Carlo noise. A third node sits at the first frame's eye: that
frame is a node centre, where splatting only resamples the node's faces.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from harness.cli import main
from tests.harness.scenes import NODES, PATHS, box_xml, room_xml, write_scene

BOXES = [((-0.3, -0.3, 1.8), (0.2, 0.2, 2.2), (0.9, 0.6, 0.1)), ((0.4, -0.5, 2.6), (0.9, 0.0, 3.0), (0.2, 0.2, 0.6))]
"""Emitting boxes (lo, hi, colour) in the short path's view, at two depths: occluders, parallax, disocclusions."""
REPO_ROOT = Path(__file__).resolve().parents[2]
SPLAT = REPO_ROOT / "examples" / "external" / "splat.py"
FACE = 128
"""Face size: a face pixel (focal 63.5) spans about one test pixel (48 x 32 at 40 degrees: focal 65.9), as in
the built-in scenes, so the splats are neither much magnified nor minified."""
PSNR_FLOOR = 24.0
"""Least PSNR (dB) of every frame against its truth: measured 29.5, 30.3 and 27.7 dB (Mitsuba llvm_ad_rgb,
spp 4), the losses at the boxes' silhouettes and disocclusions. The 3.7 dB margin absorbs another variant's or
platform's antialiasing; a method that reprojects nothing right (a wrong pose convention: the boxes land
elsewhere or not at all) falls far below it. It is no sub-pixel check: half a pixel off costs only 2 dB here
(`tests/harness/outputs/test_export.py` checks the conventions exactly)."""
CENTRE_PSNR_FLOOR = 26.0
"""Least PSNR (dB) of the frame at a node centre, measured 29.5 dB: no parallax, only the resampling of the
node's faces remains (their Mitsuba pixel filter against the frame's, the box filter of the supersampled
z-buffer at the silhouettes)."""


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) / 255 - b.astype(np.float64) / 255) ** 2))
    return 10 * np.log10(1 / mse) if mse > 0 else float("inf")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, mitsuba_variant):
    """The room with `BOXES`, three nodes (one at the short path's first eye), exported with its truth."""
    root = tmp_path_factory.mktemp("external")
    path = dict(PATHS[0], resolution=[48, 32])
    nodes = [*NODES, path["keys"][0][0]]
    shapes = "\n".join([room_xml(), *(box_xml(lo, hi, radiance=c) for lo, hi, c in BOXES)])
    toml = write_scene(root / "scene", shapes, nodes=nodes, paths=[path], face_resolution=FACE, spp=4)
    out = root / "data"
    rc = main(["export", str(toml), "--path", "short", "--format", "nerfstudio", "--out", str(out),
               "--with-truth", "--cache-dir", str(root / "cache"), "--variant", mitsuba_variant, "-q"])
    assert rc == 0
    return out


def _splat(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SPLAT), *map(str, args)], capture_output=True, text=True,
                          timeout=120, cwd=REPO_ROOT)


def test_splat_renders_every_test_frame_close_to_the_truth(dataset, tmp_path):
    proc = _splat(dataset, "--out", tmp_path / "splat")
    assert proc.returncode == 0, proc.stderr
    frames = json.loads((dataset / "transforms_test.json").read_text())["frames"]
    names = sorted(p.name for p in (tmp_path / "splat").iterdir())
    # The export names its test frames by a 4-digit index (test/images/0000.png); the method follows it.
    assert names == [Path(f["file_path"]).name for f in frames] == ["0000.png", "0001.png", "0002.png"]
    doc = json.loads((dataset / "transforms.json").read_text())
    centres = [np.asarray(f["transform_matrix"])[:3, 3] for f in doc["frames"] if f["file_path"].startswith("images")]
    at_centre = 0
    for f in frames:
        mine = np.asarray(Image.open(tmp_path / "splat" / Path(f["file_path"]).name).convert("RGB"))
        truth = np.asarray(Image.open(dataset / f["file_path"]).convert("RGB"))
        assert mine.shape == truth.shape == (f["h"], f["w"], 3)
        psnr = _psnr(mine, truth)
        assert psnr > PSNR_FLOOR, (f["file_path"], psnr)
        eye = np.asarray(f["transform_matrix"])[:3, 3]
        if any(np.allclose(eye, c, atol=1e-9) for c in centres):
            at_centre += 1
            assert psnr > CENTRE_PSNR_FLOOR, (f["file_path"], psnr)
    assert at_centre == 1  # the scene puts a node on the first frame's eye


def test_exr_output_is_linear(dataset, tmp_path):
    import OpenEXR

    png, exr = _splat(dataset, "--out", tmp_path / "png"), _splat(dataset, "--out", tmp_path / "exr", "--format", "exr")
    assert png.returncode == exr.returncode == 0, png.stderr + exr.stderr
    with OpenEXR.File(str(tmp_path / "exr" / "0000.exr"), separate_channels=True) as f:
        linear = np.stack([f.channels()[c].pixels for c in "RGB"], -1).astype(np.float64)
    srgb = np.asarray(Image.open(tmp_path / "png" / "0000.png").convert("RGB")) / 255.0
    encoded = np.where(linear <= 0.0031308, linear * 12.92, 1.055 * np.clip(linear, 0, 1) ** (1 / 2.4) - 0.055)
    assert np.max(np.abs(encoded - srgb)) <= 0.5 / 255 + 1e-6
    assert not [p for p in tmp_path.rglob(".*")]  # no temporary file left


@pytest.mark.parametrize("damage", ["missing", "garbage", "no_frames", "missing_image"])
def test_a_missing_or_malformed_dataset_is_one_line_and_exit_2(dataset, tmp_path, damage):
    bad = tmp_path / "bad"
    if damage != "missing":
        bad.mkdir()
        doc = json.loads((dataset / "transforms.json").read_text())
        text = {"garbage": "{not json", "no_frames": json.dumps({"frames": "x"}),
                "missing_image": json.dumps(doc)}[damage]
        (bad / "transforms.json").write_text(text)
    proc = _splat(bad, "--out", tmp_path / "out")
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "splat.py: error:" in proc.stderr, proc.stderr
