"""``ibr-harness score``: a folder of a method's images scored like a strategy; the round trip through
``run --save-images``; bad folders refused before any work."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from PIL import Image

from tests.harness.cli_helpers import run_cli

SMALL = ("--face-resolution", "32", "--spp", "4", "--workers", "0")
STRATEGIES = ("--strategies", "mesh_layering,soft_z")
METRICS = ("psnr", "psnr_pooled", "iv_psnr", "ssim", "flip")


@pytest.fixture(scope="module")
def saved(tmp_path_factory, render_cache, mitsuba_variant):
    """``run spheres --path short --save-images``: its folder and metrics.json."""
    from harness.cli import main  # capsys is per test: the module's one run calls main itself

    out = tmp_path_factory.mktemp("saved") / "run"
    rc = main(["run", "spheres", "--path", "short", "--out", str(out), "--cache-dir", str(render_cache),
               "--variant", mitsuba_variant, "-q", "--save-images", *STRATEGIES, *SMALL])
    assert rc == 0
    return out, json.loads((out / "metrics.json").read_text())


def _score(capsys, tmp_path, variant, cache, *extra):
    out = tmp_path / "score"
    rc, stdout, err = run_cli(capsys, "score", "spheres", "--path", "short", "--out", out, "--cache-dir", cache,
                              "--variant", variant, *STRATEGIES, *SMALL, *extra)
    return rc, stdout, err, out


@pytest.mark.slow
def test_saved_frames_score_as_the_run_that_saved_them(saved, tmp_path, capsys, mitsuba_variant, render_cache):
    run_out, before = saved
    images = run_out / "images"
    rc, stdout, err, out = _score(capsys, tmp_path, mitsuba_variant, render_cache,
                                  "--images", images / "soft_z", "--name", "sz_exr", "--image-type", "exr",
                                  "--with-strategies")
    assert rc == 0, err
    after = json.loads((out / "metrics.json").read_text())
    assert list(after["strategies"]) == ["mesh_layering", "soft_z", "sz_exr"]
    ours, theirs = before["strategies"]["soft_z"], after["strategies"]["sz_exr"]
    # EXR holds the synthesis's own linear float32 colour: every score is the run's, bit for bit
    assert {k: theirs[k] for k in METRICS} == {k: ours[k] for k in METRICS}
    assert theirs["regions"] == ours["regions"] and theirs["psnr_ci95"] == ours["psnr_ci95"]
    assert theirs["tear_coverage"] is None  # an imported image carries no tear mask
    assert {(c["a"], c["b"]) for c in after["comparisons"]} >= {("soft_z", "sz_exr"), ("mesh_layering", "sz_exr")}
    assert "sz_exr" in (out / "report.html").read_text() and "sz_exr" in (out / "frames.csv").read_text()

    shutil.rmtree(out)
    rc, _, err, out = _score(capsys, tmp_path, mitsuba_variant, render_cache,
                             "--images", images / "soft_z", "--name", "sz_png", "--image-type", "png")
    assert rc == 0, err
    png = json.loads((out / "metrics.json").read_text())
    assert list(png["strategies"]) == ["sz_png"]  # without --with-strategies only the method is shown
    # PNG is the same display image rounded to 8 bits: half a level of error at most per value
    assert abs(png["strategies"]["sz_png"]["psnr"] - ours["psnr"]) < 0.003


def _png(path, shape, channels=3):
    a = np.zeros(shape + ((channels,) if channels > 1 else ()), np.uint8)
    Image.fromarray(a).save(path)


@pytest.mark.parametrize("make, message", [
    (lambda d: [_png(d / f"{i:04d}.png", (64, 64)) for i in range(3)], "no image of frame(s) 3"),
    (lambda d: [_png(d / f"{i:04d}.png", (64, 64)) for i in range(5)], "images of frame(s) 4 past the path's end"),
    (lambda d: [_png(d / f"{i:04d}.png", (64, 48)) for i in range(4)], "render the method at the path's resolution"),
    (lambda d: [_png(d / f"{i:04d}.png", (64, 64), 1) for i in range(4)], "one-channel PNG"),
    (lambda d: [(d / f"{i:04d}.png").write_bytes(b"not a png") for i in range(4)], "not a readable PNG"),
    (lambda d: (d / "frames.txt").write_text("a.png\nb.png\n"), "lists 2 images and the path has 4 frames"),
    (lambda d: (d / "frames.txt").write_text("../x.png\n" * 4), "not a .png or .exr file name in that folder"),
])
def test_a_bad_folder_is_one_line_and_exit_2_with_nothing_written(tmp_path, capsys, make, message, mitsuba_variant,
                                                                  render_cache):
    folder = tmp_path / "method"
    folder.mkdir()
    make(folder)
    out = tmp_path / "score"
    rc, _, err = run_cli(capsys, "score", "spheres", "--path", "short", "--images", folder, "--name", "m",
                         "--out", out, "--cache-dir", render_cache, "--variant", mitsuba_variant, *STRATEGIES, *SMALL)
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not (out / "metrics.json").exists()


@pytest.mark.parametrize("argv, message", [
    (("--images", "a", "--images", "b", "--name", "m"), "2 --images and 1 --name"),
    (("--images", "a", "--name", "soft_z"), "built-in strategy's or the reference's name"),
    (("--images", "a", "--name", "m", "--images", "b", "--name", "m"), "given twice"),
    (("--images", "{tmp}/nowhere", "--name", "m"), "is not a folder"),
    (("--images", "{tmp}", "--name", "a b"), "must be a plain name"),
])
def test_bad_options_are_refused_before_any_work(tmp_path, capsys, argv, message):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    rc, _, err = run_cli(capsys, "score", "spheres", "--path", "short", *argv, "--out", tmp_path / "o",
                         "--no-cache", *SMALL)
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err
