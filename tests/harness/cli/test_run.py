"""The ``run`` and ``check`` subcommands: outputs, the committed baselines gate, bad input, Ctrl-C."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from harness import REPO_ROOT
from tests.harness.cli_helpers import run_cli

REPO = REPO_ROOT
SMALL = ("--face-resolution", "32", "--spp", "4", "--workers", "0")


@pytest.mark.slow
def test_run_writes_metrics_and_reports(tmp_path, capsys, mitsuba_variant, render_cache):
    out = tmp_path / "out"
    rc, stdout, err = run_cli(capsys, "run", "spheres", "--path", "short", "--out", out, "--cache-dir",
                              render_cache, "--strategies", "mesh_layering,positional_weighted",
                              "--variant", mitsuba_variant, *SMALL)
    assert rc == 0, err
    doc = json.loads((out / "metrics.json").read_text())
    assert list(doc["strategies"]) == ["mesh_layering", "positional_weighted"]
    assert doc["variant"] == mitsuba_variant and doc["frames"] == 4
    assert (out / "report.html").stat().st_size > 10_000 and "report.html" in (out / "report.md").read_text()
    # the summary line: interval, effective frames, the floor and where a perfect synthesis sits
    assert "effective" in stdout and "noise floor" in stdout and "a perfect synthesis" in stdout
    # The one-line summary: best strategy, its PSNR and interval, where the report is.
    line = stdout.strip().splitlines()[-1]
    assert "best" in line and "dB" in line and str(out / "report.html") in line
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


@pytest.mark.slow
def test_supersampled_run_records_k_and_is_not_comparable_with_a_one_sample_baseline(tmp_path, capsys,
                                                                                      mitsuba_variant, render_cache):
    out = tmp_path / "out"
    common = ("spheres", "--path", "short", "--cache-dir", render_cache, "--strategies", "mesh_layering",
              "--variant", mitsuba_variant, "--supersample", "2", *SMALL)
    rc, _, err = run_cli(capsys, "run", *common, "--out", out)
    assert rc == 0, err
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["supersample"] == 2
    # A baseline from before the option (no "supersample" key) was made at one sample per pixel.
    del doc["supersample"]
    (tmp_path / "base.json").write_text(json.dumps(doc))
    rc, _, err = run_cli(capsys, "check", *common, "--baseline", tmp_path / "base.json")
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "supersample 1 (this run 2, set by --supersample)" in err


@pytest.mark.parametrize("argv, message", [
    (("run", "spheres", "--strategies", "mesh_layering,nope"), "unknown strategy"),
    (("run", "spheres", "--path", "nowhere"), "has no path"),
    (("run", "spheres", "--max-error", "-1"), "max_error"),
    (("run", "spheres", "--supersample", "5"), "--supersample must be one of 1, 2, 3, 4, got '5'"),
    (("run", "spheres", "--supersample", "1.5"), "--supersample must be one of 1, 2, 3, 4, got '1.5'"),
    (("run", "nosuchscene"), "unknown scene"),
    (("check", "spheres", "--baseline", "{tmp}/missing.json"), "does not exist"),
    (("check", "spheres", "--baseline", "{tmp}/bad.json"), "not readable JSON"),
    (("run", "spheres", "--out", "{tmp}/afile"), "is a file"),
    (("run", "spheres", "--workers", "100000"), "more scoring processes than this machine can run"),
    (("check", "spheres", "--baseline", "{tmp}/base.json", "--json", "{tmp}/base.json"),
     "--baseline and --json name the same file"),
    (("check", "spheres", "--baseline", "{tmp}/base.json", "--json", "{tmp}/v.json", "--junit", "{tmp}/./v.json"),
     "--json and --junit name the same file"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    (tmp_path / "bad.json").write_text("[1, 2")
    (tmp_path / "afile").write_text("x")
    (tmp_path / "base.json").write_text("{}")
    rc, _, err = run_cli(capsys, *(a.format(tmp=tmp_path) for a in argv), "--cache-dir", tmp_path / "cache")
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and message in err, err
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").rglob("*.exr"))
    assert (tmp_path / "base.json").read_text() == "{}"  # an input is never written


@pytest.mark.slow
def test_committed_baseline_gate_passes(tmp_path, capsys, mitsuba_variant):
    """The CI gate: a change that degrades image quality on this path fails the test suite."""
    baseline = REPO / "reports" / "baselines" / "stonehenge-short.json"
    rc, out, err = run_cli(capsys, "check", "stonehenge", "--path", "short", "--baseline", baseline,
                           "--cache-dir", tmp_path / "cache", "--variant", mitsuba_variant)
    assert rc == 0, out + err


@pytest.mark.slow
def test_gate_fails_against_a_baseline_better_than_the_run(tmp_path, capsys, mitsuba_variant):
    base = json.loads((REPO / "reports" / "baselines" / "stonehenge-short.json").read_text())
    base["strategies"]["binary_merge"]["psnr"] += 2.0
    (tmp_path / "better.json").write_text(json.dumps(base))
    rc, out, _ = run_cli(capsys, "check", "stonehenge", "--path", "short", "--baseline", tmp_path / "better.json",
                         "--cache-dir", tmp_path / "cache", "--variant", mitsuba_variant)
    assert rc == 1 and "binary_merge" in out and "psnr" in out


@pytest.mark.slow
def test_ctrl_c_leaves_no_half_written_report(tmp_path, mitsuba_variant):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "harness.cli", "run", "spheres", "--out", str(out), "--cache-dir",
           str(tmp_path / "cache"), "--variant", mitsuba_variant, "--face-resolution", "32", "--spp", "4"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not any((tmp_path / "cache").rglob("*.exr")):
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=60)
    assert proc.returncode == 130
    for name in ("metrics.json", "report.html", "report.md"):
        p = out / name
        if p.exists():  # finished before the signal: then it must be whole
            assert p.stat().st_size > 0 and (name != "metrics.json" or json.loads(p.read_text()))
    leftovers = list(out.rglob(".*")) if out.exists() else []
    assert not leftovers, f"temporary files left behind: {leftovers}"


@pytest.mark.slow
def test_run_started_elsewhere_writes_under_that_folder(tmp_path, mitsuba_variant):
    """Without --out and --cache-dir: the report under ./reports/<scene>/<path>, renders in the user's cache."""
    env = {k: v for k, v in os.environ.items() if k != "IBR_HARNESS_CACHE"}
    env.update(XDG_CACHE_HOME=str(tmp_path / "xdg"), PYTHONPATH=str(REPO))
    work = tmp_path / "work"
    work.mkdir()
    proc = subprocess.run([sys.executable, "-m", "harness.cli", "-q", "run", "spheres", "--path", "short",
                           "--strategies", "mesh_layering", "--variant", mitsuba_variant, *SMALL],
                          cwd=work, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    out = work / "reports" / "spheres" / "short"
    assert sorted(p.name for p in out.iterdir()) == ["frames.csv", "metrics.json", "report.html", "report.md"]
    assert str(out / "report.html") in proc.stdout
    assert any((tmp_path / "xdg" / "ibr-harness").rglob("*.exr"))  # the renders went to $XDG_CACHE_HOME
    assert [p.name for p in work.iterdir()] == ["reports"]


def test_summary_says_why_the_noise_floor_is_undefined():
    from types import SimpleNamespace

    from harness.cli.run import _floor_text
    from harness.evaluate.results import NoiseFloor
    from harness.score.metrics import Value
    from harness.score.stats import mean_ci

    # a noise floor whose two renders came out identical (a noise-free scene): no number, the reason instead
    floor = NoiseFloor(psnr=mean_ci([]), ssim=mean_ci([]), flip=mean_ci([]), frames=(0,),
                       psnr_pooled=Value(None, "identical images (PSNR is +inf)"), mse_pooled=0.0)
    text = _floor_text(SimpleNamespace(noise_floor=floor))
    assert text == "noise floor undefined (identical images (PSNR is +inf))" and "nan" not in text


@pytest.mark.slow
def test_auto_face_resolution_renders_each_node_as_fine_as_its_views(tmp_path, capsys, mitsuba_variant, render_cache):
    out = tmp_path / "out"
    rc, _, err = run_cli(capsys, "run", "spheres", "--path", "short", "--out", out, "--cache-dir", render_cache,
                         "--strategies", "mesh_layering", "--variant", mitsuba_variant, "--face-resolution", "auto",
                         "--spp", "4", "--workers", "0")
    assert rc == 0, err
    doc = json.loads((out / "metrics.json").read_text())
    sizes = doc["node_face_resolutions"]
    assert doc["face_resolution"] == max(sizes) and all(s & (s - 1) == 0 for s in sizes)
    # the views no longer sample finer than the faces that serve them
    assert "undersampled_nodes" not in {d["code"] for d in doc["diagnostics"]}
    rows = (out / "frames.csv").read_text().splitlines()
    col = rows[0].split(",").index("magnification")
    assert max(float(r.split(",")[col]) for r in rows[1:]) <= 1.0


def _check(tmp_path, cache, variant, *extra, env_var: str | None = None) -> subprocess.CompletedProcess:
    """``check spheres --path short`` with SMALL in a fresh process (GL reads its environment at context creation),
    with ``env_var`` (NAME=VALUE) set or ``LP_NATIVE_VECTOR_WIDTH`` unset."""
    env = {k: v for k, v in os.environ.items() if k != "LP_NATIVE_VECTOR_WIDTH"}
    env["PYTHONPATH"] = str(REPO)
    if env_var is not None:
        env.update([env_var.split("=", 1)])
    cmd = [sys.executable, "-m", "harness.cli", "check", "spheres", "--path", "short", "--strategies",
           "mesh_layering", "--variant", variant, "--cache-dir", str(cache), "--baseline", str(tmp_path / "b.json"),
           *SMALL, *extra]
    return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_check_on_another_platform_compares_with_tolerances(tmp_path, mitsuba_variant, render_cache):
    """Mesa's softpipe (on every machine with llvmpipe) is another GL renderer, as another machine's driver would be."""
    other = "GALLIUM_DRIVER=softpipe"
    made = _check(tmp_path, render_cache, mitsuba_variant, "--update-baseline")
    assert made.returncode == 0, made.stderr
    primary = json.loads((tmp_path / "b.json").read_text())
    assert primary["gl_renderer"] != "softpipe"  # the baseline's own driver: llvmpipe here, a GPU's elsewhere
    there = _check(tmp_path, render_cache, mitsuba_variant, env_var=other)
    assert there.returncode == 0, there.stdout + there.stderr
    line = next(s for s in there.stdout.splitlines() if s.startswith("baseline made on"))
    assert primary["gl_renderer"] in line and "this run softpipe" in line and "compared with tolerances" in line
    refused = _check(tmp_path, render_cache, mitsuba_variant, "--same-platform", env_var=other)
    assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1, refused.stderr
    assert f"gl_renderer {primary['gl_renderer']!r}" in refused.stderr and "--same-platform" in refused.stderr
    added = _check(tmp_path, render_cache, mitsuba_variant, "--update-baseline", env_var=other)
    assert added.returncode == 0 and "added" in added.stdout, added.stdout + added.stderr
    both = json.loads((tmp_path / "b.json").read_text())
    assert {k: v for k, v in both.items() if k != "platforms"} == primary
    assert [p["gl_renderer"] for p in both["platforms"]] == ["softpipe"]
    own = _check(tmp_path, render_cache, mitsuba_variant, "--same-platform", env_var=other)
    assert own.returncode == 0 and "its entry for this platform" in own.stdout, own.stdout + own.stderr


@pytest.mark.slow
def test_quality_best_places_nodes_sized_for_their_views_and_an_option_beside_it_wins(tmp_path, capsys,
                                                                                      mitsuba_variant, render_cache):
    from harness.evaluate.config import RunConfig
    from harness.placement.scene_toml import load_for_placement
    from harness.render.plan import node_face_sizes
    from harness.scene.spec import with_settings

    out = tmp_path / "out"
    rc, stdout, err = run_cli(capsys, "run", "spheres", "--path", "short", "--out", out, "--cache-dir", render_cache,
                              "--strategies", "mesh_layering", "--variant", mitsuba_variant, "--quality", "best",
                              "--spp", "4", "--workers", "0", "--supersample", "1")
    assert rc == 0, err
    doc = json.loads((out / "metrics.json").read_text())
    placed = with_settings(load_for_placement(out / "placed.toml"), face_resolution="auto")
    # placement and auto faces compose: the placed nodes, each sized for the views that draw it among them
    assert "placed" in stdout and len(doc["node_face_resolutions"]) == len(placed.nodes)
    expected = node_face_sizes(placed, [placed.path("short")],
                               nodes_per_view=RunConfig(strategies=("mesh_layering",)).nodes_drawn)
    assert tuple(doc["node_face_resolutions"]) == expected
    assert doc["supersample"] == 1  # given beside the preset, --supersample wins over its 2


def test_quality_is_checked_before_any_work(capsys):
    rc, _, err = run_cli(capsys, "run", "spheres", "--quality", "fastest")
    assert rc == 2 and "--quality must be one of paper, best" in err and len(err.strip().splitlines()) == 1
