"""``--plugin``: a strategy from examples/strategies/ scored by ``ibr-harness run`` like the built-ins."""
from __future__ import annotations

import hashlib
import json

import pytest

from harness import REPO_ROOT
from harness.measure import bench
from ibr import strategies
from tests.harness.cli_helpers import run_cli
from tests.ibr.registry import registry_scope

EXAMPLE = REPO_ROOT / "examples" / "strategies" / "depth_weighted.py"
SMALL = ("--face-resolution", "32", "--spp", "4")
GLSL = "void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS]) { w[0] = %s; }"
"""A merge whose first slot takes the share ``%s`` (a GLSL expression) of every real pixel."""


@pytest.fixture
def scope():
    """The plugins a test loads are gone after it (the registry is the process's)."""
    with registry_scope():
        yield


@pytest.mark.slow
def test_a_plugin_strategy_runs_and_shows_in_metrics_and_report(tmp_path, capsys, mitsuba_variant, scope,
                                                                render_cache):
    out = tmp_path / "out"
    # One scoring worker process: the workers score images, they need no registry.
    rc, _, err = run_cli(capsys, "run", "spheres", "--path", "short", "--out", out, "--cache-dir", render_cache,
                         "--plugin", EXAMPLE, "--strategies", "mesh_layering,depth_weighted",
                         "--variant", mitsuba_variant, "--workers", "1", *SMALL)
    assert rc == 0, err
    doc = json.loads((out / "metrics.json").read_text())
    assert list(doc["strategies"]) == ["mesh_layering", "depth_weighted"]
    ours, layering = doc["strategies"]["depth_weighted"], doc["strategies"]["mesh_layering"]
    assert ours["source"] == strategies.get("depth_weighted").source
    assert ours["source_digest"] == hashlib.sha256(EXAMPLE.read_bytes()).hexdigest()
    layering_digest = strategies.get("mesh_layering").digest
    assert layering["source_digest"] == doc["reference"]["nearest_node"]["source_digest"] == layering_digest
    assert 10.0 < ours["psnr"] < 60.0 and ours["psnr"] != layering["psnr"]
    html = (out / "report.html").read_text()
    assert html.count("depth_weighted") >= 3 and strategies.get("depth_weighted").source in html


@pytest.mark.parametrize("text, message", [
    (None, "is not a Python file"),
    ("import ibr\nibr.register_strategy(ibr.Strategy('depth_weighted', 'x', 'void merge_weights(in Sample s[SLOTS], "
     "in float zmin, inout float w[SLOTS]) { w[0] = nope; }'))\n", "its glsl does not compile"),
    ("import ibr\nibr.register_strategy(ibr.Strategy('soft_z', 'x', 'void merge_weights() {}'))\n",
     "'soft_z' is already registered"),
    ("import sys\nsys.exit(0)\n", "exited while being imported (line 2) (sys.exit(0))"),
    ("raise SystemExit('regression!')\n", "exited while being imported (line 1)"),
])
def test_a_bad_plugin_is_one_line_and_exit_2_before_any_render(tmp_path, capsys, scope, text, message):
    plugin = tmp_path / "mine.py"
    if text is not None:
        plugin.write_text(text)
    for command in ("run", "bench"):
        rc, _, err = run_cli(capsys, command, "spheres", "--plugin", plugin, "--cache-dir", tmp_path / "cache",
                             "--out", tmp_path / "out")
        assert rc == 2 and len(err.strip().splitlines()) == 1 and message in err, err
    assert not (tmp_path / "cache").exists() and not (tmp_path / "out").exists()
    assert "depth_weighted" not in strategies.names()


@pytest.mark.parametrize("text, messages", [
    ("import ibr\n\ndef weights(centers, eye, params):\n    raise RuntimeError('no weights here')\n"
     f"ibr.register_strategy(ibr.Strategy('mine', 'x', {GLSL % '1.0'!r}, weights=weights))\n",
     ("strategy 'mine': its weights() raised RuntimeError: no weights here (", "mine.py, line 4)")),
    ("import sys\nimport ibr\n\ndef nodes(options):\n    sys.exit(3)\n"
     f"ibr.register_strategy(ibr.Strategy('mine', 'x', {GLSL % '1.0'!r}, nodes=nodes))\n",
     ("strategy 'mine': its nodes() exited with sys.exit(3) (", "mine.py, line 5)")),
    (f"import ibr\nibr.register_strategy(ibr.Strategy('mine', 'x', {GLSL % 'uintBitsToFloat(0x7fc00000u)'!r}))\n",
     ("on the load probe: strategy 'mine' merges", "to non-finite colour or weights")),
    ("import ibr\nfrom ibr import strategies\ndel strategies._REGISTRY['soft_z']\n"
     f"ibr.register_strategy(ibr.Strategy('soft_z', 'x', {GLSL % '1.0'!r}))\n",
     ("a strategy named 'soft_z' is already registered: the built-in", "pick another name")),
    ("import ibr\nfrom ibr import strategies\n"
     f"strategies._REGISTRY['soft_z'] = ibr.Strategy('soft_z', 'x', {GLSL % '1.0'!r})\n",
     ("took out or replaced the strategy 'soft_z'", "pick another name")),
])
def test_a_plugin_that_fails_its_probe_or_takes_a_builtins_name_is_exit_2_before_any_render(tmp_path, capsys, scope,
                                                                                           text, messages):
    """A plugin's functions failing, or its merge not finite, showed only after every frame was rendered (a
    traceback, exit 1, or NaN scored as 4 dB); one in a built-in's place was scored and gated as the built-in."""
    plugin = tmp_path / "mine.py"
    plugin.write_text(text)
    for command, *more in (("run", "--out", tmp_path / "out"), ("check", "--baseline", tmp_path / "b.json")):
        rc, _, err = run_cli(capsys, command, "spheres", "--plugin", plugin, "--cache-dir", tmp_path / "cache", *more)
        assert rc == 2 and len(err.strip().splitlines()) == 1 and f"plugin {plugin}" in err, err
        assert all(m in err for m in messages), err
    assert not (tmp_path / "cache").exists() and not (tmp_path / "out").exists()
    assert strategies.registered()[:6] == strategies.BUILTINS and "mine" not in strategies.names()


@pytest.mark.slow
def test_a_plugin_function_failing_mid_run_is_exit_2_naming_it(tmp_path, capsys, mitsuba_variant, scope, render_cache):
    plugin = tmp_path / "late.py"
    plugin.write_text(
        "import numpy as np\nimport ibr\nSEEN = []\n\n"
        "def weights(centers, eye, params):\n"
        "    if len(centers) < 3:  # the spheres have two nodes, the load probe four\n"
        "        SEEN.append(eye)\n"
        "    return np.ones(len(centers))\n\n"
        "def nodes(options):\n"
        "    if SEEN:\n"
        "        raise RuntimeError('late failure')\n"
        "    return 2\n\n"
        f"ibr.register_strategy(ibr.Strategy('late', 'x', {GLSL % '1.0'!r}, weights=weights, nodes=nodes))\n")
    out = tmp_path / "out"
    rc, _, err = run_cli(capsys, "run", "spheres", "--path", "short", "--out", out, "--cache-dir", render_cache,
                         "--plugin", plugin, "--strategies", "mesh_layering,late", "--variant", mitsuba_variant,
                         "--workers", "1", "-q", *SMALL)
    assert rc == 2 and "Traceback" not in err and not (out / "metrics.json").exists(), err
    assert err.strip().splitlines()[-1] == (f"ibr-harness: error: strategy 'late': its nodes() raised RuntimeError: "
                                            f"late failure ({plugin}, line 12); fix that function"), err


def test_the_bench_scores_a_plugin_on_the_paper_configuration(scope):
    strategies.load_plugin(EXAMPLE)
    plan = bench.quick_plan()
    configs = bench._configs(plan)
    paper = [c.strategy for c in configs if c.tri == plan.paper and c.nodes == 2]
    assert paper == list(strategies.names()) and paper[-1] == "depth_weighted"
    swept = {c.strategy for c in configs if c.tri != plan.paper and c.nodes == 2}
    assert swept == {s.name for s in strategies.registered() if s.bench_sweep} == {"mesh_layering", "positional_weighted"}


def test_a_plugin_that_exits_cannot_pass_or_fail_the_gate(tmp_path, capsys, scope):
    """``sys.exit(0)`` in a plugin made ``check`` exit 0 having checked nothing, and ``SystemExit("msg")`` exit 1,
    which reads as a regression: a plugin's exit is bad input."""
    plugin = tmp_path / "quits.py"
    for code in ("0", "'stop'"):
        plugin.write_text(f"import sys\nsys.exit({code})\n")
        rc, _, err = run_cli(capsys, "check", "spheres", "--plugin", plugin, "--baseline", tmp_path / "nowhere.json",
                             "--cache-dir", tmp_path / "cache")
        assert rc == 2 and "exited while being imported" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "cache").exists()
