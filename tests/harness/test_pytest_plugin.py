"""The pytest plugin (`harness.pytest_plugin`): ``ibr_check`` in a suite of one's own, run by pytest in a subprocess.

The suite is one generated test file; its checks gate a plugin strategy on ``spheres --path short`` at the command
tests' small settings, with the session's render cache, so after the first render each run only synthesizes.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

from harness import REPO_ROOT

SMALL = ("--face-resolution", "32", "--spp", "4", "--workers", "0")
GLSL = "void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS]) {{ w[{slot}] = 1.0; }}"
PLUGIN = "import ibr\nibr.register_strategy(ibr.Strategy('mine', 'test plugin', {glsl!r}))\n"
SUITE = '''\
import json
from pathlib import Path

import pytest

ARGS = {args!r}
BASELINE = {baseline!r}


def test_holds(ibr_check):
    result = ibr_check("spheres", "short", baseline=BASELINE, args=ARGS, tolerance_db=0.5)
    Path(__file__).with_name("result.json").write_text(json.dumps(
        {{"verdict": result.verdict, "json": result.json_path and str(result.json_path), "summary": result.summary}}))


def test_unknown_tolerance_is_a_type_error(ibr_check):
    with pytest.raises(TypeError, match="tolerance_bogus.*tolerance_db"):
        ibr_check("spheres", "short", baseline=BASELINE, args=ARGS, tolerance_bogus=1.0)


def test_bad_input_fails_with_check_s_one_line(ibr_check, tmp_path):
    with pytest.raises(pytest.fail.Exception, match="ibr-harness: error: .*missing.json does not exist"):
        ibr_check("spheres", "short", baseline=tmp_path / "missing.json", args=ARGS)
'''


def _write_plugin(path, slot: str) -> None:
    path.write_text(PLUGIN.format(glsl=GLSL.format(slot=slot)))


def _pytest(tmp_path, *argv) -> subprocess.CompletedProcess:
    """The generated suite's pytest in a fresh process, the plugin loaded with ``-p`` (not from its entry point)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_ADDOPTS"}
    env.update(PYTHONPATH=str(REPO_ROOT), PYTEST_DISABLE_PLUGIN_AUTOLOAD="1")
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "harness.pytest_plugin", *argv]
    return subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)


def test_ibr_check_gates_writes_and_rewrites_a_baseline(tmp_path, mitsuba_variant, render_cache):
    plugin, baseline = tmp_path / "mine.py", tmp_path / "baselines" / "spheres-short.json"
    _write_plugin(plugin, "0")  # the nearest node's colour
    args = ["--strategies", "mine", "--plugin", str(plugin), "--variant", mitsuba_variant,
            "--cache-dir", str(render_cache), *SMALL]
    (tmp_path / "test_gate.py").write_text(SUITE.format(args=args, baseline=str(baseline)))
    result = lambda: json.loads((tmp_path / "result.json").read_text())

    made = _pytest(tmp_path, "test_gate.py::test_holds", "--ibr-update-baselines")
    assert made.returncode == 0, made.stdout + made.stderr
    written = baseline.read_text()
    assert list(json.loads(written)["strategies"]) == ["mine"]
    assert result()["verdict"] == "updated" and result()["json"] is None

    held = _pytest(tmp_path, "test_gate.py")
    assert held.returncode == 0 and "3 passed" in held.stdout, held.stdout + held.stderr
    assert result()["verdict"] == "pass" and "all checks passed" in result()["summary"]
    assert json.loads(open(result()["json"]).read())["passed"] is True

    _write_plugin(plugin, "n - 1")  # changed on purpose: the farthest drawn node's colour everywhere
    junit = tmp_path / "junit.xml"
    fell = _pytest(tmp_path, "test_gate.py::test_holds", "--ibr-report-dir", "reports", f"--junitxml={junit}")
    assert fell.returncode == 1, fell.stdout + fell.stderr
    assert "a regression against" in fell.stdout and "mine                 psnr" in fell.stdout, fell.stdout
    assert "checks passed against" in fell.stdout
    props = {p.get("name"): p.get("value") for p in ET.parse(junit).iter("property")}
    verdict = props["ibr_check_json"]
    assert verdict.startswith(str(tmp_path / "reports")) and props["ibr_check_baseline"] == str(baseline)
    assert json.loads(open(verdict).read())["passed"] is False

    rewritten = _pytest(tmp_path, "test_gate.py::test_holds", "--ibr-update-baselines")
    assert rewritten.returncode == 0, rewritten.stdout + rewritten.stderr
    old, new = json.loads(written)["strategies"]["mine"], json.loads(baseline.read_text())["strategies"]["mine"]
    assert new["psnr"] < old["psnr"] - 0.5 and result()["verdict"] == "updated"
