"""The strategy registry: records, views, plugins, and a plugin's view against its GLSL done in numpy."""
from __future__ import annotations

import dataclasses
import hashlib
import re
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import ibr
from ibr import merge, merge_shader, options, strategies
from ibr.probe import probe
from ibr.analytic import Box, Sphere, cast_node, smooth_pattern
from ibr.camera import Camera
from ibr.errors import InputError
from ibr.glsl import COVERAGE_REAL
from ibr.strategies import ContractWarning, Strategy
from ibr.tolerances import tol
from ibr.triangulation import triangulate
from tests.ibr.registry import registry_scope, unregister
from tests.ibr.synthetic import GREEN, RED, plane_node

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "strategies" / "depth_weighted.py"
BUILTINS = ("mesh_layering", "binary_merge", "weighted_blending", "positional_weighted", "soft_z", "smooth_knn")
ROOM_LO, ROOM_HI = np.array([-3.0, -2.0, -4.0]), np.array([3.0, 2.5, 4.0])
SPHERE = (np.array([0.4, -0.5, 0.3]), 0.7)
CENTRES = (np.array([-1.2, 0.0, -1.5]), np.array([1.3, 0.2, -1.0]))
"""Two nodes in a closed room with a sphere that each sees from its own side (no sky, no skirts)."""

PASS_GLSL = "void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS]) { w[0] = 1.0; }"
SHARES_GLSL = "void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS]) { w[0] = %s; }"
"""A merge whose first slot takes the share ``%s`` (a GLSL expression) of every real pixel."""
NAN = "uintBitsToFloat(0x7fc00000u)"
"""GLSL's quiet NaN, by its bits (a division by zero a compiler may fold to anything)."""


@pytest.fixture
def scope():
    """Whatever a test registers is gone after it."""
    with registry_scope():
        yield


@pytest.fixture(scope="module")
def room():
    nodes = [cast_node((Box(ROOM_LO - c, ROOM_HI - c), Sphere(SPHERE[0] - c, SPHERE[1])), c, 24, shade=smooth_pattern,
                       relative=True) for c in CENTRES]
    return nodes, [triangulate(n, method="bottomup", max_error=0.5) for n in nodes]


def test_builtins_register_in_order_and_the_views_read_the_registry_live(scope):
    assert strategies.names()[:6] == BUILTINS
    assert merge.STRATEGIES is strategies.STRATEGIES and tuple(merge.STRATEGIES) == strategies.names()
    assert merge.PAPER_STRATEGIES == BUILTINS[:4]
    assert dict(strategies.PAPER_FPS) == {s.name: s.paper_fps for s in strategies.registered()[:4]}
    assert [s.name for s in strategies.registered() if s.bench_sweep] == ["mesh_layering", "positional_weighted"]
    assert [s.name for s in strategies.registered() if s.layered] == ["mesh_layering"]
    n = len(strategies.names())
    ibr.register_strategy(Strategy("mine", "a test", PASS_GLSL, paper_fps=1.0))
    assert merge.STRATEGIES[-1] == "mine" and len(merge.STRATEGIES) == n + 1
    assert merge.PAPER_STRATEGIES[-1] == "mine" and merge.SOURCES["mine"] == "a test"
    assert ibr.get_strategy("mine").paper_fps == 1.0
    unregister("mine")
    assert "mine" not in merge.STRATEGIES and "mine" not in merge.SOURCES


@pytest.mark.parametrize("change, message", [
    (dict(name="mesh_layering"), "already registered"),
    (dict(name="Depth Weighted"), "not a plain name"),
    (dict(source=" "), "has no source"),
    (dict(glsl="void merge(in Sample s[SLOTS]) {}"), "must define void merge_weights"),
    (dict(paper_fps=-1.0), "paper_fps must be a positive number"),
    (dict(weights=np.ones(2)), "weights must be a function"),
    (dict(layered="yes"), "layered must be True or False"),
])
def test_a_clashing_or_invalid_strategy_is_refused_with_the_fix(scope, change, message):
    before = strategies.names()
    with pytest.raises(InputError, match=message):
        ibr.register_strategy(Strategy(**{"name": "fine", "source": "a test", "glsl": PASS_GLSL, **change}))
    assert strategies.names() == before
    with pytest.raises(InputError, match="unknown strategy 'nope'; choose one of mesh_layering"):
        strategies.get("nope")


def test_glsl_that_does_not_compile_reports_its_own_line_and_the_fix(gl_ctx, scope):
    bad = Strategy("broken", "a test", "// one line of comment\n"
                   "void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS]) { w[0] = nope; }")
    ibr.register_strategy(bad)  # registering checks the record; the GLSL compiles on first use
    with pytest.raises(InputError, match=r"'broken': its glsl does not compile \(.*:2\(\d+\): error: `nope' "
                                         r"undeclared\); fix merge_weights \(the log's lines 1 to 2 are its glsl's"):
        merge_shader.check_glsl(bad, gl_ctx)
    nodes = [plane_node((0.0, 0.0, 3.0), RED)]
    with ibr.Synthesizer(gl_ctx, nodes, [triangulate(nodes[0], method="grid")]) as syn:
        cam = Camera((0.0, 0.0, 2.0), (0.0, 0.3, -1.0), (0.0, 1.0, 0.0), 60.0, 16, 16)
        with pytest.raises(InputError, match="does not compile"):
            syn.render(cam, "broken")
        assert syn.render(cam, "mesh_layering").color.shape == (16, 16, 3)  # the synthesizer goes on


def test_a_strategy_asking_for_impossible_nodes_or_weights_is_an_input_error(gl_ctx, scope):
    nodes = [plane_node((0.0, 0.0, 3.0), RED), plane_node((2.0, 0.0, 3.0), GREEN)]
    ibr.register_strategy(Strategy("no_nodes", "a test", PASS_GLSL, nodes=lambda options: 0))
    ibr.register_strategy(Strategy("negative", "a test", PASS_GLSL, weights=lambda c, e, p: -np.ones(len(c))))
    cam = Camera((1.0, 0.0, 2.0), (0.0, 0.3, -1.0), (0.0, 1.0, 0.0), 60.0, 16, 16)
    with pytest.raises(InputError, match="'no_nodes' asks for 0 nodes per view"):
        ibr.Synthesizer(gl_ctx, nodes, [triangulate(n, method="grid") for n in nodes])
    unregister("no_nodes")
    with ibr.Synthesizer(gl_ctx, nodes, [triangulate(n, method="grid") for n in nodes]) as syn:
        with pytest.raises(InputError, match="'negative': weights\\(\\) must return 2 finite weights >= 0"):
            syn.render(cam, "negative")


def _weights_fail(centers, eye, params):
    raise RuntimeError("no weights here")


def _nodes_exit(options):
    sys.exit(3)


def test_a_plugin_function_that_fails_is_an_input_error_naming_its_line_and_ibrs_own_stay_bugs(gl_ctx, scope):
    nodes = [plane_node((0.0, 0.0, 3.0), RED)]
    cam = Camera((0.0, 0.0, 2.0), (0.0, 0.3, -1.0), (0.0, 1.0, 0.0), 60.0, 16, 16)
    ibr.register_strategy(Strategy("fails", "a test", PASS_GLSL, weights=_weights_fail))
    line = _weights_fail.__code__.co_firstlineno + 1
    with ibr.Synthesizer(gl_ctx, nodes, [triangulate(nodes[0], method="grid")]) as syn:
        with pytest.raises(InputError, match=rf"'fails': its weights\(\) raised RuntimeError: no weights here "
                                             rf"\({re.escape(__file__)}, line {line}\); fix that function"):
            syn.render(cam, "fails")
        ibr.register_strategy(Strategy("exits", "a test", PASS_GLSL, nodes=_nodes_exit))
        line = _nodes_exit.__code__.co_firstlineno + 1
        with pytest.raises(InputError, match=rf"'exits': its nodes\(\) exited with sys.exit\(3\) "
                                             rf"\({re.escape(__file__)}, line {line}\)"):
            syn.render(cam, "exits")
    # A failure inside ibr's own function is a bug: it keeps its type and traceback.
    own = Strategy("own", "a test", PASS_GLSL, weights=strategies.inverse_distance_weights)
    with pytest.raises(ValueError, match="zero-size array") as caught:
        own.node_weights(np.zeros((0, 3)), np.zeros(3), options.WeightParams())
    assert not isinstance(caught.value, InputError)


def test_every_view_of_a_plugin_strategy_is_held_to_the_glsl_contract(gl_ctx, scope):
    nodes = [plane_node((0.0, 0.0, 3.0), RED), plane_node((2.0, 0.0, 3.0), GREEN)]
    cam = Camera((1.0, 0.0, 2.0), (0.0, 0.3, -1.0), (0.0, 1.0, 0.0), 60.0, 16, 16)
    for name, share in (("nan", NAN), ("negative", "s[0].real ? -0.5 : 0.0"), ("huge", "1e30"), ("fine", "1.0")):
        ibr.register_strategy(Strategy(name, "a test", SHARES_GLSL % share))
    with ibr.Synthesizer(gl_ctx, nodes, [triangulate(n, method="grid") for n in nodes]) as syn:
        with pytest.raises(InputError, match=r"'nan' merges \d+ of 256 pixels in a view of nodes \(0, 1\) to "
                                             r"non-finite colour or weights; merge_weights must set finite"):
            syn.render(cam, "nan")
        with pytest.warns(ContractWarning, match="'negative' merges views to negative shares and shares summing to "
                                                 "less than 1, outside the GLSL contract"):
            syn.render(cam, "negative")
        with pytest.warns(ContractWarning, match="'huge' merges views to shares summing to more than 1,"):
            assert syn.render(cam, "huge").contributions.max() == pytest.approx(1e30)
        with warnings.catch_warnings():
            warnings.simplefilter("error", ContractWarning)
            for name in ("fine", *BUILTINS):
                syn.render(cam, name)


# ---- a plugin's view is what its GLSL says -----------------------------------------------------

def _example_weights(q, stretch, wt, depth, candidate, close, zmin):
    """examples/strategies/depth_weighted.py's merge_weights, per pixel and slot, in numpy (float64)."""
    return np.where(candidate, q * wt * (zmin / depth) ** 32.0, 0.0)


def _stretch_weights(q, stretch, wt, depth, candidate, close, zmin):
    """The stretch strategy's merge_weights in numpy: the close samples by how little they are magnified."""
    return np.where(close, stretch, 0.0)


STRETCH_GLSL = """
void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS]) {
    for (int i = 0; i < n; ++i) w[i] = s[i].close ? s[i].stretch : 0.0;
    normalize_weights(w, s);
}
"""


def _numpy_merge(alone, node_w, weights_of, depth_tol):
    """The merge shader's frame over real geometry, with a strategy's weights: colour and contributions."""
    real = np.stack([a.coverage == COVERAGE_REAL for a in alone], -1)  # a closed room: no sky, no skirt
    depth, q, stretch = (np.stack([getattr(a, f) for a in alone], -1).astype(np.float64)
                         for f in ("depth", "quality", "stretch"))
    pref = real & (node_w > 0)
    candidate = real & (~pref.any(-1, keepdims=True) | (node_w > 0))
    zmin = np.where(candidate, depth, np.inf).min(-1, keepdims=True)
    close = candidate & (depth <= zmin * (1.0 + depth_tol))
    w = weights_of(q, stretch, np.broadcast_to(node_w, q.shape), depth, candidate, close, zmin)
    s = w.sum(-1, keepdims=True)
    even = close / close.sum(-1, keepdims=True).clip(1)
    w = np.where(s > tol.weight_eps, w / np.where(s > 0, s, 1.0), even)
    colour = np.einsum("hwk,khwc->hwc", w, np.stack([a.color for a in alone]).astype(np.float64))
    return real.any(-1), colour, w, candidate.all(-1) & (zmin[..., 0] < depth.max(-1) / 1.001)


@pytest.mark.parametrize("plugin", ["example", "stretch"])
def test_a_plugin_view_is_what_its_glsl_says(gl_ctx, scope, room, plugin):
    nodes, meshes = room
    if plugin == "example":
        (name,) = ibr.load_plugin(EXAMPLE)
        weights_of = _example_weights
    else:
        name = ibr.register_strategy(Strategy("stretch", "a test", STRETCH_GLSL)).name
        weights_of = _stretch_weights
    record = strategies.get(name)
    eye = 0.4 * CENTRES[0] + 0.6 * CENTRES[1] + np.array([0.0, 0.3, 0.5])
    cam = Camera(tuple(eye), (0.3, -0.5, 1.0), (0.0, 1.0, 0.0), 80.0, 64, 56)
    with ibr.Synthesizer(gl_ctx, nodes, meshes) as syn:
        view = syn.render(cam, name)
        alone = [syn.render_node(k, cam) for k in view.nodes]
    node_w = record.node_weights(np.array([nodes[k].center for k in view.nodes]), eye, options.WeightParams())
    real, colour, w, deeper = _numpy_merge(alone, node_w, weights_of, options.MergeOptions().depth_tol)
    assert real.mean() > 0.95 and deeper.mean() > 0.05  # both nodes real, at different depths, on many pixels
    assert ((w > 0.05) & (w < 0.95)).any(-1).mean() > 0.2  # a blend, not one node's image
    np.testing.assert_allclose(view.contributions[real], w[real], atol=2e-5)
    np.testing.assert_allclose(view.color[real], colour[real], atol=2e-5)


def test_load_plugin_refuses_bad_files_and_leaves_the_registry_as_it_was(gl_ctx, tmp_path, scope):
    files = {
        "syntax.py": "import ibr\ndef broken(:\n",
        "raises.py": "import ibr\n\nraise RuntimeError('no GPU here')\n",
        "exits.py": "import sys\nsys.exit(0)\n",
        "says.py": "import ibr\nraise SystemExit('done')\n",
        "empty.py": "import ibr\n",
        "clash.py": ("import ibr\nG = " + repr(PASS_GLSL) + "\nibr.register_strategy(ibr.Strategy('first_ok', 'x', G))\n"
                     "ibr.register_strategy(ibr.Strategy('mesh_layering', 'x', G))\n"),
        "reserved.py": "import ibr\nibr.register_strategy(ibr.Strategy('nearest_node', 'x', " + repr(PASS_GLSL) + "))\n",
        "weights.py": ("import ibr\n\ndef weights(centers, eye, params):\n    raise RuntimeError('no weights here')\n"
                       "ibr.register_strategy(ibr.Strategy('fails', 'x', " + repr(PASS_GLSL) + ", weights=weights))\n"),
        "nan.py": "import ibr\nibr.register_strategy(ibr.Strategy('nan', 'x', " + repr(SHARES_GLSL % NAN) + "))\n",
        "takes.py": ("import ibr\nfrom ibr import strategies\ndel strategies._REGISTRY['soft_z']\n"
                     "ibr.register_strategy(ibr.Strategy('soft_z', 'x', " + repr(PASS_GLSL) + "))\n"),
        "drops.py": ("import ibr\nfrom ibr import strategies\ndel strategies._REGISTRY['soft_z']\n"
                     "ibr.register_strategy(ibr.Strategy('fine', 'x', " + repr(PASS_GLSL) + "))\n"),
        "swaps.py": ("import ibr\nfrom ibr import strategies\n"
                     "strategies._REGISTRY['soft_z'] = ibr.Strategy('soft_z', 'x', " + repr(PASS_GLSL) + ")\n"),
    }
    for f, text in files.items():
        (tmp_path / f).write_text(text)
    (tmp_path / "notes.txt").write_text("x")
    before = strategies.names()
    for path, message in ((tmp_path / "missing.py", "is not a Python file"), (tmp_path / "notes.txt", "is not a Python"),
                          (tmp_path / "syntax.py", r"failed to import \(line 2\): SyntaxError"),
                          (tmp_path / "raises.py", r"failed to import \(line 3\): RuntimeError: no GPU here"),
                          (tmp_path / "exits.py", r"exited while being imported \(line 2\) \(sys.exit\(0\)\)"),
                          (tmp_path / "says.py", r"exited while being imported \(line 2\) \(sys.exit\('done'\)\)"),
                          (tmp_path / "empty.py", "registered no strategy; call ibr.register_strategy"),
                          (tmp_path / "clash.py", "clash.py: a strategy named 'mesh_layering' is already registered"),
                          (tmp_path / "reserved.py", "'nearest_node' is taken by a row of the harness's own"),
                          (tmp_path / "weights.py", r"weights.py, on the load probe: strategy 'fails': "
                                                    r"its weights\(\) raised RuntimeError: no weights here "
                                                    r"\(.*weights.py, line 4\)"),
                          (tmp_path / "nan.py", r"nan.py, on the load probe: strategy 'nan' merges \d+ of \d+ pixels .* to "
                                                r"non-finite colour or weights"),
                          (tmp_path / "takes.py", "takes.py: a strategy named 'soft_z' is already registered: the "
                                                  "built-in .* cannot be replaced or unregistered; pick another name"),
                          (tmp_path / "drops.py", "drops.py took out or replaced the strategy 'soft_z'"),
                          (tmp_path / "swaps.py", "swaps.py took out or replaced the strategy 'soft_z'")):
        with pytest.raises(InputError, match=message):
            ibr.load_plugin(path, reserved=("nearest_node",), probe=probe)
        assert strategies.names() == before and strategies.registered()[:6] == strategies.BUILTINS, path.name


@pytest.mark.parametrize("share, fault", [("s[0].real ? -0.5 : 0.0", "negative shares"),
                                          ("1e30", "shares summing to more than 1")])
def test_a_plugin_whose_merge_breaks_the_contract_loads_with_a_warning(gl_ctx, tmp_path, scope, share, fault):
    plugin = tmp_path / "odd.py"
    plugin.write_text(f"import ibr\nibr.register_strategy(ibr.Strategy('odd', 'x', {SHARES_GLSL % share!r}))\n")
    with pytest.warns(ContractWarning, match=f"'odd' merges views to {fault}"):
        assert ibr.load_plugin(plugin, probe=probe) == ("odd",)


def test_a_strategys_digest_is_its_plugin_files_or_its_codes(gl_ctx, tmp_path, scope):
    plugin = tmp_path / "depth_weighted.py"
    digests = []
    for power in ("32.0", "16.0"):
        plugin.write_text(EXAMPLE.read_text().replace("DEPTH_POWER = 32.0", f"DEPTH_POWER = {power}"))
        with registry_scope():
            ibr.load_plugin(plugin)
            digests.append(strategies.get("depth_weighted").digest)
        assert digests[-1] == hashlib.sha256(plugin.read_bytes()).hexdigest()
    assert digests[0] != digests[1]
    builtins = [s.digest for s in strategies.BUILTINS]
    assert len(set(builtins)) == 6 and all(re.fullmatch("[0-9a-f]{64}", d) for d in builtins)
    assert builtins == [dataclasses.replace(s, digest="").digest for s in strategies.BUILTINS]  # reproducible
    mine = ibr.register_strategy(Strategy("mine", "a test", PASS_GLSL, weights=_weights_fail))
    assert mine.digest != Strategy("mine", "a test", PASS_GLSL).digest


def test_registry_scope_removes_only_what_was_registered_inside(scope):
    with registry_scope():
        ibr.register_strategy(dataclasses.replace(strategies.get("mesh_layering"), name="layering_copy"))
        assert "layering_copy" in strategies.names()
    assert strategies.names()[:6] == BUILTINS and "layering_copy" not in strategies.names()
