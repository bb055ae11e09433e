"""``check`` frame by frame on a tiny real run: the baseline's frames store, "identical" on the same platform and
code, a strategy changed on purpose failing with check.html, another llvmpipe vector width drifting, exit 0."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from harness import REPO_ROOT
from tests.harness.cli_helpers import run_cli
from tests.ibr.registry import registry_scope

SMALL = ("--face-resolution", "16", "--spp", "4", "--workers", "0")
PLUGIN = ("import ibr\nibr.register_strategy(ibr.Strategy('mine', 'test plugin', "
          "'void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS]) {{ w[{slot}] = 1.0; }}'))\n")
"""A strategy whose whole weight goes to one slot: slot 0 (the nearest node) or ``n - 1`` (the farthest drawn)."""


def _common(tmp_path, variant, cache, *strategies) -> tuple:
    return ("spheres", "--path", "short", "--variant", variant, "--cache-dir", cache, "--baseline",
            tmp_path / "b.json", "--strategies", ",".join(strategies), *SMALL)


@pytest.mark.slow
def test_same_platform_same_code_finds_every_frame_identical(tmp_path, capsys, mitsuba_variant, render_cache):
    common = _common(tmp_path, mitsuba_variant, render_cache, "mesh_layering", "positional_weighted")
    rc, out, err = run_cli(capsys, "check", *common, "--update-baseline")
    assert rc == 0 and "frames in" in out, err
    doc = json.loads((tmp_path / "b.json").read_text())
    assert doc["frames_store"]["file"] == "b.frames.npz" and (tmp_path / "b.frames.npz").is_file()
    assert len(doc["per_frame"]["mesh_layering"]["psnr"]) == doc["frames"]
    rc, out, err = run_cli(capsys, "check", *common, "--json", tmp_path / "v.json", "--out", tmp_path / "o")
    assert rc == 0, out + err
    assert "frames: identical: all 4 frames of 2 strategies bit-identical" in out
    d = json.loads((tmp_path / "v.json").read_text())
    assert d["frames"]["identical"] is True and d["warned"] == 0
    assert all(f["identical"] for f in d["frames"]["per_frame"])
    assert not (tmp_path / "o" / "check.html").exists()  # nothing warned or failed


@pytest.mark.slow
def test_a_strategy_changed_on_purpose_fails_and_check_html_shows_where_it_moved(tmp_path, capsys, mitsuba_variant,
                                                                                render_cache):
    plugin = tmp_path / "mine.py"
    plugin.write_text(PLUGIN.format(slot="0"))
    common = (*_common(tmp_path, mitsuba_variant, render_cache, "mine"), "--plugin", plugin)
    with registry_scope():  # each command registers the plugin's strategy anew, as its own process would
        rc, _, err = run_cli(capsys, "check", *common, "--update-baseline")
    assert rc == 0, err
    plugin.write_text(PLUGIN.format(slot="n - 1"))
    with registry_scope():
        rc, out, err = run_cli(capsys, "check", *common, "--out", tmp_path / "o", "--junit", tmp_path / "v.xml")
    assert rc == 1, out + err
    assert "drift from the baseline's synthesis" in out and "moved most: frames" in out
    assert "psnr_worst" in out and "flip_p95" in out
    html = (tmp_path / "o" / "check.html").read_text()
    assert "The frames that moved most" in html and html.count("data:image/png") >= 5
    assert 'type="radio"' in html and "<script" not in html and "http" not in html.replace("http-equiv", "")
    assert "--update-baseline" in html and f"--plugin {plugin}" in html
    assert "fail" in html and "psnr" in html


@pytest.mark.slow
def test_a_baseline_without_frames_checks_as_before_and_says_drift_is_unavailable(tmp_path, capsys,
                                                                                  mitsuba_variant, render_cache):
    common = _common(tmp_path, mitsuba_variant, render_cache, "mesh_layering")
    assert run_cli(capsys, "check", *common, "--update-baseline")[0] == 0
    doc = json.loads((tmp_path / "b.json").read_text())
    for key in ("frames_store", "per_frame"):
        del doc[key]
    (tmp_path / "b.json").write_text(json.dumps(doc))
    rc, out, err = run_cli(capsys, "check", *common)
    assert rc == 0, out + err
    assert "per-frame drift unavailable" in out and "--update-baseline" in out
    assert out.splitlines()[-1].endswith("4 of 4 checks passed against " + str(tmp_path / "b.json"))


@pytest.mark.slow
def test_a_corrupt_frames_store_is_one_line_naming_the_fix(tmp_path, capsys, mitsuba_variant, render_cache):
    common = _common(tmp_path, mitsuba_variant, render_cache, "mesh_layering")
    assert run_cli(capsys, "check", *common, "--update-baseline")[0] == 0
    store = tmp_path / "b.frames.npz"
    store.write_bytes(store.read_bytes()[:100])
    rc, _, err = run_cli(capsys, "check", *common)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "--update-baseline" in err and str(store) in err, err


def _check_in_process(tmp_path, cache, variant, *extra, env_var=None) -> subprocess.CompletedProcess:
    """``check`` in a fresh process (GL reads its environment when its context is made), ``env_var`` set."""
    env = {k: v for k, v in os.environ.items() if k != "LP_NATIVE_VECTOR_WIDTH"}
    env["PYTHONPATH"] = str(REPO_ROOT)
    if env_var is not None:
        env.update([env_var.split("=", 1)])
    cmd = [sys.executable, "-m", "harness.cli", "check",
           *map(str, _common(tmp_path, variant, cache, "mesh_layering", "positional_weighted")), *extra]
    return subprocess.run(cmd, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_another_llvmpipe_vector_width_passes_and_states_the_platform_and_the_drift(tmp_path, mitsuba_variant,
                                                                                     render_cache):
    made = _check_in_process(tmp_path, render_cache, mitsuba_variant, "--update-baseline")
    assert made.returncode == 0, made.stderr
    renderer = json.loads((tmp_path / "b.json").read_text())["gl_renderer"]
    # LP_NATIVE_VECTOR_WIDTH is llvmpipe's, the default renderer of every machine make setup prepares.
    assert "llvmpipe" in renderer, renderer
    there = _check_in_process(tmp_path, render_cache, mitsuba_variant, "--json", str(tmp_path / "v.json"),
                              env_var="LP_NATIVE_VECTOR_WIDTH=128")
    assert there.returncode == 0, there.stdout + there.stderr
    lines = there.stdout.splitlines()
    platform = next(s for s in lines if s.startswith("baseline made on"))
    assert "128 bits" in platform and "gl_renderer differs" in platform
    frames = next(s for s in lines if s.startswith("frames: "))
    assert "identical" in frames or "drift from the baseline's synthesis" in frames
    d = json.loads((tmp_path / "v.json").read_text())
    assert d["frames"]["available"] and len(d["frames"]["per_frame"]) == 4 * 2
    assert d["platform"]["differ"] == ["gl_renderer"]
