"""Node placement with real Mitsuba casts at tiny sizes: free space, the greedy guarantee, a wall the path
walks around, the placed scene file, and the command line."""
from __future__ import annotations

import itertools
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from harness.placement.candidates import PlacementSettings, arc_positions, build_model
from harness.placement.scene_toml import load_for_placement, mitsuba_reference
from harness.placement.select import Goal, place
from harness.scene.spec import load_scene
from tests.harness.cli_helpers import run_cli
from tests.harness.scenes import (AROUND_PATH, BEHIND, BESIDE_BOXES, NODES, PATHS, ROOM, WALL_BOX,
                                  around_wall_scene, beside_boxes_scene, room_xml, write_scene)

SMALL = PlacementSettings(face_size=16, frame_size=16, stations=8)
"""Cost-model sizes for the tests: a few thousand rays per candidate."""


@pytest.fixture(autouse=True)
def _small_cost_model(monkeypatch):
    """``place`` and ``run --nodes auto`` build their cost model at `SMALL` sizes here too: at the default sizes
    (96 px faces, 24 stations) each model costs about 5 s of casts, and what the command-line tests check (the
    options, the scene file written, the runs that verify a target) does not depend on the model's sizes.
    A test that calls `build_model` itself passes its settings, which this leaves as they are."""
    import functools

    from harness.cli import place as place_command
    from harness.placement import candidates

    small = functools.partial(candidates.build_model, settings=SMALL)
    monkeypatch.setattr(place_command, "build_model", small)
    monkeypatch.setattr(candidates, "build_model", small)


def _box_distance(p: np.ndarray, lo, hi) -> np.ndarray:
    """Signed distance of points (n, 3) to the box [lo, hi]: negative inside."""
    lo, hi = np.asarray(lo), np.asarray(hi)
    q = np.abs(p - (lo + hi) / 2) - (hi - lo) / 2
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def _room_distance(p: np.ndarray) -> np.ndarray:
    """Distance of points inside the room to its nearest wall."""
    return np.min(np.concatenate([ROOM - p, p + ROOM], axis=1), axis=1)


def _blocked(a: np.ndarray, b: np.ndarray, lo, hi) -> bool:
    """Whether the segment a -> b crosses the box [lo, hi] (slab test)."""
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (np.asarray(lo) - a) / d, (np.asarray(hi) - a) / d
    near, far = np.nanmax(np.minimum(t1, t2)), np.nanmin(np.maximum(t1, t2))
    return bool(near <= far and far > 0 and near < 1)


@pytest.fixture(scope="module")
def beside(tmp_path_factory, mitsuba_variant):
    """The boxes-beside-a-walk scene and its cost model."""
    spec = load_scene(beside_boxes_scene(tmp_path_factory.mktemp("beside")))
    return spec, build_model(spec, spec.path("walk"), variant=mitsuba_variant, settings=SMALL)


def test_candidates_and_nodes_are_in_free_space_at_a_margin(beside):
    _, model = beside
    c = model.candidates
    assert c.dropped[1] > 0, "some offsets must fall inside the boxes, or the test shows nothing"
    margin = SMALL.clearance * c.scale
    # analytic: outside every box and the room's walls by at least the margin (less a cube-map sample's slack)
    slack = c.scale * 2.0 / (SMALL.face_size - 1)
    clear = np.min([_box_distance(c.positions, lo, hi) for lo, hi in BESIDE_BOXES], axis=0)
    assert np.all(clear > margin - slack) and np.all(_room_distance(c.positions) > margin - slack)
    chosen = np.array(place(model, 6).final.centers)
    assert np.min([_box_distance(chosen, lo, hi) for lo, hi in BESIDE_BOXES]) > 0


def test_more_nodes_never_predict_less_and_greedy_keeps_its_guarantee(beside):
    _, model = beside
    chain = place(model, 6)
    objective = [s.objective for s in chain.steps]
    assert all(b >= a for a, b in zip(objective, objective[1:])), objective
    # each count placed on its own is the chain's prefix: the same prediction
    for n in (1, 3, 6):
        assert place(model, n).final.objective == pytest.approx(objective[n - 1], abs=1e-12)
    # brute force over every pair: greedy with ties and refinement stays within (1 - 1/e) minus the slack
    w, pw = model.weight, model.point_weight
    best = max(float(pw @ np.maximum(w[a], w[b])) for a, b in itertools.combinations(range(len(w)), 2))
    from harness.placement.select import TIE_SLACK

    assert objective[1] >= (1 - 1 / math.e) * best - 2 * TIE_SLACK
    assert objective[1] <= best + 1e-9
    # the first step: the best single candidate, less the slack refinement may spend on the worst frames
    assert objective[0] >= float(np.max(w @ pw)) - TIE_SLACK


def test_placed_nodes_see_behind_the_wall_the_path_walks_around(tmp_path, mitsuba_variant):
    spec = load_scene(around_wall_scene(tmp_path))
    model = build_model(spec, spec.path("around"), variant=mitsuba_variant, settings=SMALL)
    chosen = place(model, 3).final
    centres = np.array(chosen.centers)
    target = (np.array(BEHIND[0]) + np.array(BEHIND[1])) / 2
    sees = [not _blocked(c, target, *WALL_BOX) for c in centres]
    behind = centres[:, 2] < WALL_BOX[0][2]
    assert any(sees) and behind.any(), centres
    # the frames behind the wall (the last third) are covered: a node there draws them
    last = model.samples.frames >= 2 * AROUND_PATH["frames"] // 3
    assert np.min(np.array(chosen.frame_coverage)[last]) > 0.9
    # one node in front of the wall, where the path starts, leaves those frames largely unseen
    from harness.placement.select import predict

    front = predict(spec, model, [AROUND_PATH["keys"][0][0]], variant=mitsuba_variant)
    assert np.mean(np.array(front.frame_coverage)[last]) < np.mean(np.array(chosen.frame_coverage)[last]) - 0.1


def test_arc_positions_split_the_walk_by_arc_length():
    from harness.scene.spec import Key, PathSpec

    keys = (Key((0.0, 0.0, 0.0), (0.0, 0.0, -1.0)), Key((4.0, 0.0, 0.0), (4.0, 0.0, -1.0)))
    path = PathSpec("p", 5, 60.0, (8, 8), keys)
    pos, _ = arc_positions(path, np.array([0.25, 0.75]))
    np.testing.assert_allclose(pos, [(1.0, 0.0, 0.0), (3.0, 0.0, 0.0)])


def test_mitsuba_reference_is_relative_within_a_tree_else_absolute():
    assert mitsuba_reference(Path("/a/b/x.xml"), Path("/a/c")) == "../b/x.xml"
    assert mitsuba_reference(Path("/a/b/x.xml"), Path("/a/b")) == "x.xml"
    assert mitsuba_reference(Path("/a/b/x.xml"), Path("/c/d")) == "/a/b/x.xml"


@pytest.mark.parametrize("kwargs, message", [
    ({"nodes": 2, "target_db": 20.0}, "exactly one"),
    ({}, "exactly one"),
    ({"nodes": 0}, "from 1 to"),
    ({"max_tears": 1.5}, "fraction"),
])
def test_goal_rejects_bad_requests(kwargs, message):
    from harness.errors import UserError

    with pytest.raises(UserError, match=message):
        Goal(**kwargs)


def _room(tmp_path: Path) -> Path:
    return write_scene(tmp_path / "scene", room_xml(), nodes=NODES, paths=PATHS, face_resolution=16, spp=4)


@pytest.mark.parametrize("argv, message", [
    (("--nodes", "2", "--target-db", "20"), "exactly one of"),
    (("--nodes", "0"), "--nodes must be an integer from 1"),
    (("--nodes", "99"), "--nodes must be an integer from 1"),
    (("--nodes", "2", "--path", "nowhere"), "has no path"),
    (("--max-tears", "2"), "--max-tears must be a fraction"),
    (("--nodes", "2", "--out", "{tmp}/placed.txt"), "must be a .toml file"),
])
def test_place_bad_options_exit_2_with_one_line(tmp_path, capsys, argv, message):
    toml = _room(tmp_path)
    args = [a.format(tmp=tmp_path) for a in argv]
    out = [] if "--out" in args else ["--out", tmp_path / "placed.toml"]
    rc, _, err = run_cli(capsys, "place", toml, *args, *out)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and message in err, err
    assert not (tmp_path / "placed.toml").exists()


def _without_nodes(text: str) -> list[str]:
    """The lines of a scene TOML outside its [[node]] tables and comments."""
    lines, skip = [], False
    for line in text.splitlines():
        if line.strip().startswith("["):
            skip = line.strip() == "[[node]]"
        if not skip and not line.lstrip().startswith("#"):
            lines.append(line)
    return [line for line in lines if line.strip()]


@pytest.mark.slow
def test_place_writes_a_scene_that_run_accepts(tmp_path, capsys, mitsuba_variant):
    toml = _room(tmp_path)
    elsewhere = tmp_path / "elsewhere" / "placed.toml"
    rc, out, err = run_cli(capsys, "place", toml, "--path", "short", "--nodes", "3", "--out", elsewhere,
                           "--variant", mitsuba_variant)
    assert rc == 0, err
    assert "3 node(s) placed" in out and str(elsewhere) in out
    placed = load_scene(elsewhere)
    assert len(placed.nodes) == 3 and placed.mitsuba == load_scene(toml).mitsuba
    text, original = elsewhere.read_text(), toml.read_text()
    assert "predicted coverage" in text
    # identical except the nodes and the mitsuba path, which now reaches the XML from the new folder
    assert tomllib.loads(text)["scene"]["mitsuba"] == "../scene/scene.xml"
    assert [l for l in _without_nodes(text) if "mitsuba" not in l] == \
        [l for l in _without_nodes(original) if "mitsuba" not in l]
    beside = tmp_path / "scene" / "placed.toml"
    assert run_cli(capsys, "place", toml, "--path", "short", "--nodes", "3", "--out", beside,
                   "--variant", mitsuba_variant)[0] == 0
    assert _without_nodes(beside.read_text()) == _without_nodes(original)
    report = tmp_path / "report"
    rc, _, err = run_cli(capsys, "run", elsewhere, "--path", "short", "--out", report, "--strategies", "mesh_layering",
                         "--workers", "0", "--cache-dir", tmp_path / "cache", "--variant", mitsuba_variant)
    assert rc == 0, err
    doc = json.loads((report / "metrics.json").read_text())
    assert doc["frames"] == 3


@pytest.mark.slow
def test_run_nodes_auto_places_first_and_keeps_the_scene(tmp_path, capsys, mitsuba_variant):
    toml = _room(tmp_path)
    report = tmp_path / "report"
    rc, out, err = run_cli(capsys, "run", toml, "--nodes", "auto", "--path", "short", "--out", report,
                           "--strategies", "mesh_layering", "--workers", "0", "--cache-dir", tmp_path / "cache",
                           "--variant", mitsuba_variant)
    assert rc == 0, err
    placed = load_scene(report / "placed.toml")
    assert "placed" in out and 1 <= len(placed.nodes) <= 8
    assert placed.mitsuba == load_scene(toml).mitsuba  # the XML still found from the report folder
    assert (report / "metrics.json").is_file()


@pytest.mark.slow
def test_target_db_verifies_by_runs_and_exit_1_when_unreachable(tmp_path, capsys, mitsuba_variant, monkeypatch):
    import dataclasses

    from harness.cli import options

    # place has no --workers: its verifying runs score in this process here, as every other command-line test's
    # runs do (--workers 0), instead of spawning scoring processes that import everything again for each run
    made = options.run_config
    monkeypatch.setattr(options, "run_config", lambda args: dataclasses.replace(made(args), workers=0))
    toml = around_wall_scene(tmp_path / "scene")  # disocclusions: errors the room alone would not have
    common = ("--path", "around", "--strategies", "mesh_layering", "--cache-dir", tmp_path / "cache",
              "--variant", mitsuba_variant)
    rc, out, err = run_cli(capsys, "place", toml, "--target-db", "5", "--out", tmp_path / "easy.toml", *common)
    assert rc == 0, err
    # the first run (2 nodes) reaches 5 dB; the model then asks whether 1 node does too
    runs = [l for l in out.splitlines() if "node(s):" in l]
    assert runs[0].strip().startswith("2 node(s)") and len(runs) <= 2
    assert "Measured by `ibr-harness run`" in (tmp_path / "easy.toml").read_text()
    rc, out, _ = run_cli(capsys, "place", toml, "--target-db", "200", "--max-nodes", "2", "--out",
                         tmp_path / "hard.toml", *common)
    assert rc == 1 and "NOT reached" in out
    assert len(load_scene(tmp_path / "hard.toml").nodes) == 2


def test_a_scene_without_nodes_can_be_placed_for(tmp_path):
    toml = _room(tmp_path)
    text = toml.read_text().split("[[node]]")[0] + "[[path]]" + toml.read_text().split("[[path]]", 1)[1]
    bare = tmp_path / "scene" / "bare.toml"
    bare.write_text(text)
    spec = load_for_placement(bare)
    assert spec.nodes == () and spec.path("short").frames == 3


def test_drawn_nodes_follow_the_runs_nearest_node_rule():
    from harness.placement.select import drawn_nodes
    from ibr.navigate import nearest_nodes

    rng = np.random.default_rng(3)
    centers = np.round(rng.uniform(-2, 2, (9, 3)), 1)  # rounded: equal distances (ties) occur
    centers[4] = centers[1]
    eyes = np.concatenate([np.round(rng.uniform(-2, 2, (200, 3)), 1), centers[:3]])
    order, near = drawn_nodes(eyes, centers, 3)
    for eye, got, d in zip(eyes, order, near):
        np.testing.assert_array_equal(got, nearest_nodes(centers, eye, 3))
        assert d == pytest.approx(np.linalg.norm(centers[got[0]] - eye))
