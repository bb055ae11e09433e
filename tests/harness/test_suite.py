"""Scene suites: the strict suite format, its runs, and ``suite`` / ``suite check`` end to end."""
from __future__ import annotations

import json
import re
from html import unescape
from pathlib import Path

import numpy as np
import pytest

from harness.errors import UserError
from harness.scene.spec import BUILTIN_SUITE, SCENES_DIR, builtin_names
from harness.score.stats import INCONCLUSIVE, TIED, TOO_CORRELATED
from harness.suite import (RANKINGS_METHOD, Outcome, RunDiff, Suite, SuiteResult, SuiteRun, load_suite, parse_suite,
                           pool_runs)
from ibr.merge import STRATEGIES
from tests.harness.cli_helpers import run_cli


def _parse(text: str, tmp_path: Path):
    f = tmp_path / "s.toml"
    f.write_text(text)
    return load_suite(f)


def test_the_built_in_suite_runs_every_built_in_scene_on_its_short_path():
    suite = load_suite(BUILTIN_SUITE)
    assert sorted(r.scene for r in suite.runs) == builtin_names()
    assert all(r.path == "short" and r.strategies == STRATEGIES and r.nodes is None for r in suite.runs)
    assert [r.name for r in suite.runs] == [f"{r.scene}-short-64px-16spp" for r in suite.runs]
    assert "suite" not in builtin_names()  # it lives in scenes/ but is not a scene


def test_runs_are_scenes_by_paths_by_settings_and_a_run_overrides_the_defaults(tmp_path):
    suite = _parse('[suite]\nface_resolution = [32, 64]\nspp = 4\n\n'
                   '[[run]]\nscenes = ["torus", "spheres"]\npaths = ["short", "default"]\n\n'
                   '[[run]]\nscenes = ["checker"]\nface_resolution = 16\nstrategies = ["soft_z"]\n', tmp_path)
    names = [r.name for r in suite.runs]
    assert names == [f"{s}-{p}-{f}px-4spp" for s in ("torus", "spheres") for p in ("short", "default")
                     for f in (32, 64)] + ["checker-default-16px-4spp"]  # checker's first path
    assert suite.runs[-1].strategies == ("soft_z",) and suite.runs[0].strategies == STRATEGIES


def test_node_layouts_are_runs_of_one_scene(tmp_path):
    suite = _parse('[[run]]\nscenes = ["torus"]\npaths = ["short"]\nspp = 4\n'
                   'nodes = [[[0.0, 1.65, 5.0]], [[0.0, 1.65, 5.0], [-2.2, 1.65, 6.0]]]\n', tmp_path)
    assert [r.name for r in suite.runs] == ["torus-short-128px-4spp-nodes0", "torus-short-128px-4spp-nodes1"]
    assert suite.runs[1].nodes == ((0.0, 1.65, 5.0), (-2.2, 1.65, 6.0))
    with pytest.raises(UserError, match="one scene"):
        _parse('[[run]]\nscenes = ["torus", "spheres"]\nnodes = [[[0.0, 1.0, 0.0]]]\n', tmp_path)


def test_quality_best_gives_auto_faces_placed_nodes_and_supersampling_where_the_file_gives_none(tmp_path):
    from harness.evaluate.config import QUALITIES

    best = QUALITIES["best"]
    text = ('[[run]]\nscenes = ["torus"]\npaths = ["short"]\nspp = 4\n\n'
            '[[run]]\nscenes = ["torus"]\npaths = ["short"]\nspp = 4\nface_resolution = 64\n'
            'nodes = [[[0.0, 1.65, 5.0]]]\n')
    (tmp_path / "s.toml").write_text(text)
    runs = load_suite(tmp_path / "s.toml", quality=best).runs
    assert [r.name for r in runs] == [f"torus-short-auto-4spp-placed-ss{best.supersample}",
                                      f"torus-short-64px-4spp-nodes0-ss{best.supersample}"]
    assert runs[0].placed and runs[0].face_resolution == "auto" and runs[0].nodes is None
    assert not runs[1].placed and runs[1].face_resolution == 64  # what the file gives wins over the preset
    assert {r.supersample for r in runs} == {best.supersample}
    plain = load_suite(tmp_path / "s.toml").runs  # the paper preset: the names and settings of before
    assert [r.name for r in plain] == ["torus-short-128px-4spp", "torus-short-64px-4spp-nodes0"]
    assert not any(r.placed for r in plain) and {r.supersample for r in plain} == {1}


def test_a_scene_file_is_found_next_to_the_suite(tmp_path):
    (tmp_path / "mine.toml").write_text((SCENES_DIR / "torus.toml").read_text().replace(
        'mitsuba = "torus.xml"', f'mitsuba = "{SCENES_DIR / "torus.xml"}"'))
    suite = _parse('[[run]]\nscenes = ["mine.toml"]\npaths = ["short"]\n', tmp_path)
    assert suite.runs[0].name == "mine-short-128px-64spp" and suite.runs[0].scene == str(tmp_path / "mine.toml")


@pytest.mark.parametrize("text, message", [
    ('[[run]]\nscenes = ["torus"]\nspps = 4\n', r"unknown key 'spps' \(did you mean 'spp'\?\)"),
    ('[suite]\nfaces = 4\n[[run]]\nscenes = ["torus"]\n', r"\[suite\]: unknown key 'faces'"),
    ('[runs]\n', r"top level: unknown key 'runs' \(did you mean 'run'\?\)"),
    ('[suite]\nspp = 4\n', r"needs at least one \[\[run\]\]"),
    ('[[run]]\npaths = ["short"]\n', r"needs scenes = "),
    ('[[run]]\nscenes = []\n', r"scenes must not be an empty list"),
    ('[[run]]\nscenes = ["nowhere"]\n', r"run 0: unknown scene 'nowhere'"),
    ('[[run]]\nscenes = ["torus"]\npaths = ["walk"]\n', r"run 0: scene 'torus' has no path 'walk'"),
    ('[[run]]\nscenes = ["torus"]\nface_resolution = "64"\n', r"face_resolution must be an integer"),
    ('[[run]]\nscenes = ["torus"]\nspp = [4, 0]\n', r"spp must be an integer from 1"),
    ('[[run]]\nscenes = ["torus"]\nstrategies = ["soft_z", "best"]\n', r"unknown best"),
    ('[[run]]\nscenes = ["torus"]\nnodes = [[[0.0, 1.0]]]\n', r"layout 0 centre 0 must be 3 finite numbers"),
    ('[[run]]\nscenes = ["torus"]\n\n[[run]]\nscenes = ["torus"]\n', r"run 1 repeats the run 'torus-default"),
    ('[[run]\n', r"malformed TOML"),
])
def test_a_bad_suite_file_names_the_problem(tmp_path, text, message):
    with pytest.raises(UserError, match=message):
        _parse(text, tmp_path)


def test_scene_files_of_one_stem_in_two_folders_are_two_runs_with_their_own_names(tmp_path):
    from tests.harness.scenes import NODES, PATHS, room_xml, write_scene

    for folder in ("a", "b"):
        write_scene(tmp_path / folder, room_xml(), nodes=NODES, paths=PATHS, name="room")
    suite = _parse('[[run]]\nscenes = ["a/room.toml", "b/room.toml"]\n', tmp_path)
    names = [r.name for r in suite.runs]
    # before: refused as "repeats the run", and the two would have shared a folder and a baseline
    assert len(names) == 2 and len(set(names)) == 2 and all(n.startswith("room-short-16px-4spp-") for n in names)
    assert suite.runs[0].scene != suite.runs[1].scene
    # the same file listed twice is still a repeat
    with pytest.raises(UserError, match="repeats the run"):
        _parse('[[run]]\nscenes = ["a/room.toml", "a/room.toml"]\n', tmp_path)


def test_a_missing_suite_file_is_an_input_error(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        load_suite(tmp_path / "none.toml")
    with pytest.raises(UserError, match="must be a table"):
        parse_suite({"suite": 3, "run": [{"scenes": ["torus"]}]}, tmp_path / "x.toml")


def _suite_doc(out: Path) -> dict:
    return json.loads((out / "suite.json").read_text())


def test_suite_check_of_the_built_in_suite_against_baselines_it_made(mitsuba_variant, tmp_path, capsys):
    common = ("--cache-dir", tmp_path / "cache", "--workers", "0", "-q")
    rc, _, err = run_cli(capsys, "suite", "check", BUILTIN_SUITE, "--baseline", tmp_path / "base", "--update-baseline",
                         "--out", tmp_path / "made", *common)
    assert rc == 0, err
    names = [r.name for r in load_suite(BUILTIN_SUITE).runs]
    # the plan, before any work: an empty cache holds none of the images the runs read
    plan = re.search(r"suite suite: (\d+) of (\d+) runs to evaluate, \d+ frames in all, (\d+) of (\d+) images", err)
    assert plan and plan[1] == plan[2] == str(len(names)) and plan[3] == plan[4] and int(plan[4]) > 0
    assert sorted(p.stem for p in (tmp_path / "base").glob("*.json")) == sorted(names)
    rc, out, err = run_cli(capsys, "suite", "check", BUILTIN_SUITE, "--baseline", tmp_path / "base",
                           "--out", tmp_path / "checked", *common)
    assert rc == 0, err
    assert f"0 of {plan[4]} images still to render" in err  # all cached by the first suite
    doc = _suite_doc(tmp_path / "checked")
    assert [r["status"] for r in doc["runs"]] == ["passed"] * len(names) and doc["gated"] and doc["exit_status"] == 0
    assert f"{len(names)} runs ({len(names)} passed)" in out
    # suite.html links each run's name to its report, and the report is there.
    html = (tmp_path / "checked" / "suite.html").read_text()
    links = re.findall(r'<a href="([^"]+)">([^<]+)</a>', html)
    assert [name for _, name in links] == names
    assert all((tmp_path / "checked" / href).is_file() for href, _ in links)
    assert all(set(r["strategies"]) == set(STRATEGIES) and r["strategies"]["mesh_layering"]["psnr"] > 10
               for r in doc["runs"])
    # The rankings pool every pair over the runs: the mean of the runs' own mean differences (metrics.json).
    assert doc["rankings_method"] == RANKINGS_METHOD and RANKINGS_METHOD in unescape(html)
    assert len(doc["rankings"]) == len(STRATEGIES) * (len(STRATEGIES) - 1) // 2 and "strategy pairs ranked" in out
    runs = [json.loads((tmp_path / "checked" / "runs" / n / "metrics.json").read_text())["comparisons"] for n in names]
    for p in doc["rankings"]:
        own = [next(c for c in cs if (c["a"], c["b"]) == (p["a"], p["b"])) for cs in runs]
        assert p["runs"] == p["runs_pooled"] == len(names)
        assert p["psnr_diff"] == pytest.approx(np.mean([c["psnr_diff"] for c in own]))
        assert p["psnr_diff_ci95"][0] <= p["psnr_diff"] <= p["psnr_diff_ci95"][1]
        assert p["runs_a_better"] == sum(c["verdict"] == p["a"] for c in own)
        assert p["runs_a_better"] + p["runs_b_better"] + p["runs_tied"] + p["runs_undecided"] == len(names)


def test_a_regression_is_exit_1_and_a_missing_baseline_is_exit_2_without_evaluating(mitsuba_variant, tmp_path,
                                                                                    capsys):
    suite = tmp_path / "one.toml"
    suite.write_text('[suite]\nface_resolution = 32\nspp = 4\nstrategies = ["mesh_layering", "soft_z"]\n\n'
                     '[[run]]\nscenes = ["torus"]\npaths = ["short"]\n')
    common = ("--cache-dir", tmp_path / "cache", "--workers", "0", "-q", "--out", tmp_path / "out")
    base, run = tmp_path / "base", tmp_path / "out" / "runs" / "torus-short-32px-4spp"
    assert run_cli(capsys, "suite", "check", suite, "--baseline", base, "--update-baseline", *common)[0] == 0
    made = base / "torus-short-32px-4spp.json"
    doc = json.loads(made.read_text())
    doc["strategies"]["soft_z"]["psnr"] += 5.0  # a baseline the run falls short of
    made.write_text(json.dumps(doc))
    rc, out, _ = run_cli(capsys, "suite", "check", suite, "--baseline", base, *common)
    (r,) = _suite_doc(tmp_path / "out")["runs"]
    assert rc == 1 and r["status"] == "regression" and [(f["strategy"], f["metric"]) for f in r["failed"]] == \
        [("soft_z", "psnr")]
    assert "soft_z psnr: worse by" in out and (run / "report.html").is_file()
    made.unlink()
    rc, out, _ = run_cli(capsys, "suite", "check", suite, "--baseline", base, *common)
    (r,) = _suite_doc(tmp_path / "out")["runs"]
    assert rc == 2 and r["status"] == "not comparable" and "does not exist" in r["message"]
    assert r["report"] is None and not run.exists()  # not evaluated, and the earlier run's report is gone


def _outcome(status: str) -> Outcome:
    run = SuiteRun(name=status.replace(" ", "-"), scene="torus", path="short", face_resolution=32, spp=4,
                   strategies=STRATEGIES, nodes=None)
    return Outcome(run=run, status=status, message="", cells=(), noise_floor_psnr=None, report=None)


@pytest.mark.parametrize("statuses, code", [(("passed", "passed"), 0), (("passed", "regression"), 1),
                                            (("regression", "not comparable"), 2), (("done",), 0),
                                            (("baseline written",), 0)])
def test_the_suite_exit_status_is_its_worst_run(statuses, code):
    suite = Suite(source=BUILTIN_SUITE, name="s", runs=())
    result = SuiteResult(suite=suite, variant="v", created="", gated=True, outcomes=tuple(map(_outcome, statuses)))
    assert result.exit_status == code


def test_suite_arguments_are_checked_before_any_work(tmp_path, capsys):
    for argv, message in ((("check", BUILTIN_SUITE), "needs --baseline"),
                          ((BUILTIN_SUITE, "--baseline", tmp_path), "belong to suite check"),
                          ((BUILTIN_SUITE, "--update-baseline"), "belong to suite check"),
                          (("run", BUILTIN_SUITE), "suite takes SUITE.toml, or check SUITE.toml")):
        rc, _, err = run_cli(capsys, "suite", *argv, "--out", tmp_path / "out")
        assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def _runs(means, *, a="mesh_layering", b="soft_z") -> list[tuple[RunDiff, ...]]:
    """One run per mean difference a - b, each inconclusive on its own frames."""
    return [(RunDiff(a=a, b=b, mean=m, outcome=INCONCLUSIVE, winner=None, margin=0.1),) for m in means]


@pytest.mark.parametrize("means, outcome", [
    ((0.8, 1.1, 0.9, 1.3, 1.0), "mesh_layering better"),  # consistently ahead
    ((-0.7, -1.2, -0.9, -1.0, -0.6), "soft_z better"),
    ((1.0, -0.8, 0.5, -1.2, 0.3), INCONCLUSIVE),  # mixed signs
    ((0.01, 0.02, 0.015, 0.012, 0.018), TIED),  # significant, but all within the margin
])
def test_runs_pool_into_a_t_interval_over_the_runs_and_a_verdict(means, outcome):
    from scipy import stats  # here, not at the top: scipy.stats takes a second to import at collection

    (p,) = pool_runs(_runs(means))
    assert (p.a, p.b, p.runs, p.diff.n, p.outcome) == ("mesh_layering", "soft_z", 5, 5, outcome)
    assert p.winner == (outcome.removesuffix(" better") if outcome.endswith("better") else None)
    assert p.diff.mean == pytest.approx(np.mean(means))
    ci = stats.t.interval(0.95, len(means) - 1, loc=np.mean(means), scale=stats.sem(means))
    assert (p.diff.lo, p.diff.hi) == pytest.approx(ci)
    assert (p.a_wins, p.b_wins, p.ties, p.undecided) == (0, 0, 0, 5)


def test_pooling_pairs_by_run_either_way_round_and_tallies_each_run_s_own_call():
    runs = [(RunDiff(a="x", b="y", mean=1.0, outcome="x better", winner="x", margin=0.1),
             RunDiff(a="x", b="z", mean=2.0, outcome="x better", winner="x", margin=0.1)),  # x-z: one run only
            (RunDiff(a="y", b="x", mean=-0.5, outcome=TOO_CORRELATED, winner=None, margin=0.1),),
            (RunDiff(a="x", b="y", mean=0.05, outcome=TIED, winner=None, margin=0.1),),
            (RunDiff(a="y", b="x", mean=0.7, outcome="y better", winner="y", margin=0.1),)]
    (p,) = pool_runs(runs)
    assert (p.a, p.b, p.runs, p.margin) == ("x", "y", 4, 0.1)
    assert p.diff.mean == pytest.approx(np.mean([1.0, 0.5, 0.05, -0.7]))
    assert (p.a_wins, p.b_wins, p.ties, p.undecided) == (1, 1, 1, 1)


def test_a_pair_with_one_defined_run_difference_ranks_nothing_and_margins_must_agree():
    (p,) = pool_runs(_runs((0.9, None)))
    assert (p.runs, p.diff.n, p.diff.lo, p.winner) == (2, 1, None, None)
    assert p.outcome.startswith("inconclusive: 1 run with a defined difference")
    with pytest.raises(ValueError, match="different equivalence margins"):
        pool_runs(_runs((1.0,)) + [(RunDiff(a="mesh_layering", b="soft_z", mean=1.0, outcome=INCONCLUSIVE,
                                            winner=None, margin=0.2),)])
