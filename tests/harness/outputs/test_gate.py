"""The regression gate: exit 0 comparable and not worse, 1 only comparable and worse, 2 anything else.

Most tests call `harness.outputs.gate` on small documents; the ``check`` tests at the end run a tiny real
scene (16 px faces, 4 spp, two strategies) through `harness.cli.main`.
"""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import fields
from pathlib import Path

import pytest

from harness import REPO_ROOT
from harness.outputs import gate
from harness.cli import build_parser, main, options, parse_args
from harness.cli import check as check_command
from harness.errors import UserError
from harness.outputs.folders import check_file
from tests.harness.cli_helpers import run_cli
from tests.harness.outputs.baselines import doc

REPO = REPO_ROOT
COMMITTED = sorted((REPO / "reports" / "baselines").glob("*.json"))


def written(tmp_path, text: str) -> Path:
    p = tmp_path / "baseline.json"
    p.write_text(text)
    return p


# ---- loading and validating a baseline ------------------------------------------------------

@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.name)
def test_committed_baselines_load(path):
    b = gate.load_baseline(path)
    assert b.scene and b.path and len(b.scene_hash) == 64 and set(b.settings) == set(gate.SETTINGS)
    assert b.strategies and all(isinstance(m.value, float) for s in b.strategies.values() for m in s.values())
    assert b.platform.gl_renderer and b.platform.cpu and b.platforms == ()  # one platform's numbers
    assert b.frames_store is not None  # and its frames, for per-frame drift


def test_null_metric_with_a_reason_is_legitimate_and_not_checked():
    base = doc()
    base["strategies"]["a"].update(psnr=None, psnr_reason="identical images (PSNR is +inf)")
    b = gate.parse_baseline(base, "b.json")
    assert b.strategies["a"]["psnr"] == gate.BaselineMetric(value=None, reason="identical images (PSNR is +inf)")
    current = doc()
    current["strategies"]["a"]["psnr"] = 5.0  # far worse, but the baseline has nothing to hold it to
    assert all(f.passed for f in gate.compare(b, current))
    assert ("a", "psnr") not in [(f.strategy, f.metric) for f in gate.compare(b, current)]


def test_metric_undefined_in_the_run_fails():
    current = doc()
    current["strategies"]["b"].update(ssim=None, ssim_reason="undefined on every frame")
    bad = [f for f in gate.compare(doc(), current) if not f.passed]
    assert [(f.strategy, f.metric, f.current, f.note) for f in bad] == [("b", "ssim", None, "undefined on every frame")]


@pytest.mark.parametrize("text, key", [
    ('"strategies": {"a": {"psnr": "abc", "ssim": 0.9, "flip": 0.1, "tear_coverage": 0}}', "strategies.a.psnr"),
    ('"strategies": {"a": {"psnr": NaN, "ssim": 0.9, "flip": 0.1, "tear_coverage": 0}}', "strategies.a.psnr"),
    ('"strategies": {"a": {"psnr": 30, "ssim": Infinity, "flip": 0.1, "tear_coverage": 0}}', "strategies.a.ssim"),
    ('"strategies": {"a": {"psnr": 30, "ssim": 0.9, "flip": -Infinity, "tear_coverage": 0}}', "strategies.a.flip"),
    ('"strategies": {"a": {"psnr": 30, "ssim": 0.9, "flip": 0.1, "tear_coverage": true}}',
     "strategies.a.tear_coverage"),
    ('"strategies": {"a": {"psnr": 1e999, "ssim": 0.9, "flip": 0.1, "tear_coverage": 0}}', "strategies.a.psnr"),
    ('"strategies": {"a": {"psnr": 30, "ssim": 0.9, "flip": 0.1}}', "strategies.a.tear_coverage"),
    ('"strategies": {"a": {"psnr": null, "psnr_reason": 3, "ssim": 0.9, "flip": 0.1, "tear_coverage": 0}}',
     "strategies.a.psnr_reason"),
    ('"strategies": {"a": "good"}', "strategies.a"),
    ('"strategies": {"a": 3}', "strategies.a"),
])
def test_malformed_metrics_name_the_key_and_the_file(tmp_path, text, key):
    top = json.dumps({k: v for k, v in doc().items() if k != "strategies"})[:-1]
    p = written(tmp_path, top + ", " + text + "}")
    with pytest.raises(UserError) as e:
        gate.load_baseline(p)
    assert f"'{key}'" in str(e.value) and str(p) in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("key", ["format", "scene", "path", "scene_hash",
                                 *(k for k in gate.SETTINGS if k not in gate.ADDED_SETTINGS),
                                 *(k for k in gate.PLATFORM if k not in gate.ADDED_PLATFORM)])
def test_missing_top_level_key_is_named(tmp_path, key):
    d = doc()
    del d[key]
    p = written(tmp_path, json.dumps(d))
    with pytest.raises(UserError, match=f"has no '{key}'") as e:
        gate.load_baseline(p)
    assert str(p) in str(e.value)


@pytest.mark.parametrize("key, value", [("format", 2), ("format", True), ("scene", ""), ("scene_hash", 7),
                                        ("resolution", [64]), ("resolution", [64, "64"]), ("spp", 0),
                                        ("frames", 4.0), ("face_resolution", True), ("supersample", 0)])
def test_bad_top_level_value_is_named(key, value):
    with pytest.raises(UserError, match=f"'{key}' must be"):
        gate.parse_baseline(doc(**{key: value}), "b.json")


@pytest.mark.parametrize("strategies", [{}, {"a": {"psnr": None, "ssim": None, "flip": None, "tear_coverage": None}}])
def test_empty_baseline_is_bad_input_not_a_vacuous_pass(strategies):
    with pytest.raises(UserError, match="rewrite it with --update-baseline"):
        gate.compare(doc(strategies=strategies), doc())


def test_baseline_without_strategies_table_is_bad_input(tmp_path):
    with pytest.raises(UserError, match="no 'strategies' table"):
        gate.load_baseline(written(tmp_path, '{"strategies": []}'))


# ---- comparability --------------------------------------------------------------------------

def test_a_baseline_older_than_supersample_was_made_at_one_sample_per_pixel():
    """The committed baselines have no "supersample": they stay comparable with K = 1 runs, and only those."""
    old = doc()
    assert "supersample" not in old and gate.parse_baseline(old, "b.json").settings["supersample"] == 1
    assert all(f.passed for f in gate.compare(old, doc(supersample=1)))
    with pytest.raises(UserError, match=r"supersample 1 \(this run 2, set by --supersample\)"):
        gate.compare(old, doc(supersample=2))
    with pytest.raises(UserError, match=r"supersample 2 \(this run 1, set by --supersample\)"):
        gate.compare(doc(supersample=2), doc())


@pytest.mark.parametrize("key, value", [("scene", "checker"), ("path", "long"), ("scene_hash", "cd" * 32)])
def test_baseline_of_another_scene_is_bad_input(key, value):
    with pytest.raises(UserError) as e:
        gate.compare(doc(**{key: value}), doc())
    message = str(e.value)
    shown = (lambda v: repr(v[:12] + "...")) if key == "scene_hash" else repr
    assert f"{key} {shown(value)} (this run {shown(doc()[key])})" in message and "--update-baseline" in message
    assert message.count("(this run") == 1  # names only what differs


@pytest.mark.parametrize("key, value", [("resolution", [32, 64]), ("spp", 64), ("face_resolution", 32),
                                        ("frames", 6), ("triangulation", "topdown 0.5 px")])
def test_other_settings_are_not_comparable_not_a_regression(key, value):
    with pytest.raises(UserError, match="not comparable") as e:
        gate.compare(doc(**{key: value}), doc())
    shown = tuple(value) if isinstance(value, list) else value
    current = tuple(doc()[key]) if isinstance(doc()[key], list) else doc()[key]
    assert f"{key} {shown!r} (this run {current!r}, " in str(e.value)


def test_every_differing_setting_is_listed():
    with pytest.raises(UserError) as e:
        gate.compare(doc(spp=64, frames=6), doc())
    assert "spp 64 (this run 4, set by --spp)" in str(e.value) and "frames 6 (this run 4, " in str(e.value)


def test_baseline_strategy_left_out_of_the_run_is_bad_input():
    current = doc()
    del current["strategies"]["b"]
    with pytest.raises(UserError, match="leaves out: b; include them in --strategies"):
        gate.compare(doc(), current)
    with pytest.raises(UserError, match="leaves out: b"):
        gate.check_strategies(gate.parse_baseline(doc(), "b.json"), options.requested_strategies("a, "))


def test_strategies_beyond_the_baseline_are_not_checked():
    current = doc()
    current["strategies"]["c"] = {"psnr": 1.0, "ssim": 0.0, "flip": 1.0, "tear_coverage": 1.0}
    assert {f.strategy for f in gate.compare(doc(), current)} == {"a", "b"}


# ---- comparable runs: the findings -----------------------------------------------------------

def test_worse_beyond_tolerance_fails_and_improvement_passes():
    worse = doc()
    worse["strategies"]["a"]["psnr"] -= 0.6
    worse["strategies"]["b"]["tear_coverage"] += 0.001  # within 0.002
    failed = [(f.strategy, f.metric) for f in gate.compare(doc(), worse) if not f.passed]
    assert failed == [("a", "psnr")]
    better = doc()
    better["strategies"]["a"].update(psnr=40.0, flip=0.0)
    assert all(f.passed for f in gate.compare(doc(), better))
    assert len(gate.compare(doc(), better)) == 8


@pytest.mark.parametrize("field_name, metric, delta", [("ssim", "ssim", -0.01), ("flip", "flip", 0.01),
                                                       ("tear_coverage", "tear_coverage", 0.003)])
def test_each_tolerance_applies_to_its_metric(field_name, metric, delta):
    worse = doc()
    worse["strategies"]["a"][metric] += delta
    assert not all(f.passed for f in gate.compare(doc(), worse))
    assert all(f.passed for f in gate.compare(doc(), worse, gate.Tolerances(**{field_name: 0.02})))


def test_table_is_unchanged():
    worse = doc()
    worse["strategies"]["a"]["psnr"] = 29.0
    assert gate.findings_table(gate.compare(doc(), worse)).splitlines() == [
        "strategy             metric              baseline      current  note",
        "a                    psnr                 30.0000      29.0000  worse by 1 (tolerance 0.5)"]
    assert gate.findings_table(gate.compare(doc(), doc())) == "all checks passed"


# ---- tolerances ---------------------------------------------------------------------------------

@pytest.mark.parametrize("field_name", [f.name for f in fields(gate.Tolerances)])
@pytest.mark.parametrize("value", [float("nan"), float("inf"), -0.1])
def test_bad_tolerance_is_bad_input(field_name, value):
    with pytest.raises(UserError, match="must be a finite number >= 0"):
        gate.Tolerances(**{field_name: value})


def test_tolerance_options_take_defaults_and_help_from_the_dataclass():
    args = parse_args(["check", "spheres", "--baseline", "b.json", "--tolerance-ssim", "0.1"])
    t = options.tolerances(args)
    assert t == gate.Tolerances(ssim=0.1)
    check = build_parser(check_command)._subparsers._group_actions[0].choices["check"]
    for f in fields(gate.Tolerances):
        action = next(a for a in check._actions if f.metadata["option"] in a.option_strings)
        assert action.default is None and f"(default: the baseline's, else {f.default:g})" in action.help
    assert {f.metadata["option"] for f in fields(gate.Tolerances)} == {
        "--tolerance-db", "--tolerance-ssim", "--tolerance-flip", "--tolerance-tears"}


# ---- output targets and verdict files --------------------------------------------------------

def test_file_target_must_be_a_file_in_a_writable_folder(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(UserError, match="is a folder"):
        check_file(tmp_path, "--baseline")
    with pytest.raises(UserError, match="is a file, not a folder"):
        check_file(tmp_path / "afile" / "sub" / "b.json", "--json")
    with pytest.raises(UserError, match="not writable"):
        check_file(Path("/sys/ibr-harness/b.json"), "--json")  # sysfs takes no new file, root's included
    check_file(tmp_path / "new" / "b.json", "--junit")  # missing folders are created by the write
    assert not (tmp_path / "new").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def verdict(current: dict, scene: str = "spheres") -> gate.Verdict:
    return gate.verdict(gate.parse_baseline(doc(scene=scene), "b.json"), dict(current, scene=scene),
                        gate.Tolerances(), same_platform=False)


OTHER = "softpipe"
"""Another platform's GL renderer."""


def entry(gl_renderer: str = OTHER, psnr: float = 25.0, **platform) -> dict:
    """A ``platforms`` entry whose strategy a has this PSNR (b as the primary's)."""
    strategies = doc()["strategies"]
    strategies["a"]["psnr"] = psnr
    return {"variant": "scalar_rgb", "gl_renderer": gl_renderer, **platform, "strategies": strategies}


def test_another_platform_is_compared_with_tolerances_and_said():
    base = gate.parse_baseline(doc(gl_renderer=OTHER), "b.json")
    assert all(f.passed for f in gate.compare(base, doc()))
    worse = doc()
    worse["strategies"]["a"]["psnr"] -= 0.6
    assert [(f.strategy, f.metric) for f in gate.compare(base, worse) if not f.passed] == [("a", "psnr")]
    match = gate.match_platform(base, doc())
    assert (match.matched, match.primary) == (False, True)
    assert match.line().startswith(f"baseline made on {OTHER} / scalar_rgb; this run llvmpipe (LLVM 15.0.6, 256 "
                                   "bits) / scalar_rgb: numbers compared with tolerances (gl_renderer differ")


def test_same_platform_refuses_another_platform_naming_each_field():
    with pytest.raises(UserError) as e:
        gate.compare(doc(gl_renderer=OTHER, variant="llvm_ad_rgb"), doc(), same_platform=True)
    message = str(e.value)
    assert "--same-platform refuses it" in message and "\n" not in message
    assert "variant 'llvm_ad_rgb' (this run 'scalar_rgb', set by --variant)" in message
    assert f"gl_renderer '{OTHER}' (this run 'llvmpipe (LLVM 15.0.6, 256 bits)', this machine's OpenGL driver)" \
        in message
    assert all(f.passed for f in gate.compare(doc(), doc(cpu="Some CPU"), same_platform=True))


def test_a_cpu_recorded_on_one_side_only_is_not_known_to_differ():
    assert gate.match_platform(gate.parse_baseline(doc(), "b.json"), doc(cpu="Some CPU")).matched
    with pytest.raises(UserError, match="cpu 'One CPU' \\(this run 'Another CPU', this machine's CPU\\)"):
        gate.compare(doc(cpu="One CPU"), doc(cpu="Another CPU"), same_platform=True)


def test_a_run_is_held_to_its_own_platforms_entry():
    base = gate.parse_baseline(doc(platforms=[entry(psnr=25.0)]), "b.json")
    assert base.platforms[0].platform == gate.Platform(variant="scalar_rgb", gl_renderer=OTHER, cpu=None)
    there = doc(gl_renderer=OTHER)
    there["strategies"]["a"]["psnr"] = 25.0  # far below the primary's 30, as good as its own platform's
    assert all(f.passed for f in gate.compare(base, there, same_platform=True))
    match = gate.match_platform(base, there)
    assert (match.matched, match.primary) == (True, False) and "its entry for this platform" in match.line()
    third = dict(there, gl_renderer="a third renderer")  # no entry of its own: held to the primary's 30
    assert [(f.strategy, f.metric) for f in gate.compare(base, third) if not f.passed] == [("a", "psnr")]


def test_check_strategies_needs_those_of_every_platform():
    extra = entry()
    extra["strategies"]["c"] = dict(extra["strategies"]["a"])
    with pytest.raises(UserError, match="leaves out: c"):
        gate.check_strategies(gate.parse_baseline(doc(platforms=[extra]), "b.json"), ["a", "b"])


@pytest.mark.parametrize("platforms, words", [
    ("softpipe", "'platforms' must be a list"),
    ([3], "'platforms[0]' must be a table with a 'strategies' table"),
    ([{"variant": "scalar_rgb", "strategies": {}}], "'platforms[0].gl_renderer' must be a non-empty string"),
    ([{**entry(), "cpu": ""}], "'platforms[0].cpu' must be a non-empty string"),
    ([{**entry(), "strategies": {}}], "has no strategies in 'platforms[0].strategies'"),
    ([entry(), {**entry(), "strategies": {"a": {"psnr": "abc"}}}], "'platforms[1].strategies.a.psnr'"),
])
def test_malformed_platforms_are_named(platforms, words):
    with pytest.raises(UserError, match="b.json") as e:
        gate.parse_baseline(doc(platforms=platforms), "b.json")
    assert words in str(e.value)


def test_update_on_the_primary_platform_rewrites_the_top_level_and_keeps_the_others():
    old = doc(platforms=[entry()])
    new = doc(created="now")
    new["strategies"]["b"]["psnr"] = 29.0
    written_doc, done = gate.updated_document(old, new)
    assert written_doc == {**new, "platforms": [entry()]} and "1 other platforms' entries kept" in done
    assert gate.updated_document(None, new) == (new, "made on llvmpipe (LLVM 15.0.6, 256 bits) / scalar_rgb")


def test_update_on_another_platform_adds_then_replaces_its_entry_and_keeps_the_top_level():
    old = doc()
    there = doc(gl_renderer=OTHER, cpu="Some CPU")
    added, done = gate.updated_document(old, there)
    assert {k: v for k, v in added.items() if k != "platforms"} == old and "added" in done
    assert added["platforms"] == [{"variant": "scalar_rgb", "gl_renderer": OTHER, "cpu": "Some CPU",
                                   "strategies": there["strategies"]}]
    there["strategies"]["a"]["psnr"] = 20.0
    replaced, done = gate.updated_document(added, there)
    assert len(replaced["platforms"]) == 1 and replaced["platforms"][0]["strategies"]["a"]["psnr"] == 20.0
    assert "replaced" in done and gate.parse_baseline(replaced, "b.json").platforms[0].platform.cpu == "Some CPU"


@pytest.mark.parametrize("old", [doc(spp=64, platforms=[entry()]), {"strategies": {}}, doc(scene="checker")])
def test_update_over_a_baseline_of_something_else_replaces_it_whole(old):
    assert gate.updated_document(old, doc(gl_renderer=OTHER))[0] == doc(gl_renderer=OTHER)


def test_verdict_files(tmp_path):
    worse = doc(gl_renderer=OTHER)
    worse["strategies"]["b"].update(psnr=20.0, flip=None, flip_reason='no <pixels> & "none"')
    v = verdict(worse, scene='odd <&"\x01> name')
    gate.write_verdict(v, json_path=tmp_path / "v.json", junit_path=tmp_path / "v.xml")
    d = json.loads((tmp_path / "v.json").read_text())
    assert d["passed"] is False and d["counts"] == {"checks": 8, "passed": 6, "failed": 2}
    assert d["tolerances"] == {"psnr_db": 0.5, "ssim": 0.005, "flip": 0.005, "tear_coverage": 0.002}
    assert d["findings"][4] == {"strategy": "b", "metric": "psnr", "baseline": 28.0, "current": 20.0,
                                "passed": False, "note": "worse by 8 (tolerance 0.5)"}
    assert d["platform"] == {"baseline": {"variant": "scalar_rgb", "gl_renderer": "llvmpipe (LLVM 15.0.6, 256 bits)",
                                          "cpu": None},
                             "run": {"variant": "scalar_rgb", "gl_renderer": OTHER, "cpu": None},
                             "matched": False, "primary": True, "differ": ["gl_renderer"]}
    suite = ET.parse(tmp_path / "v.xml").getroot().find("testsuite")
    assert suite.get("name") == 'ibr-harness check odd <&"?> name/short'
    assert (suite.get("tests"), suite.get("failures")) == ("8", "2")
    props = {p.get("name"): p.get("value") for p in suite.iter("property")}
    assert (props["baseline_platform"], props["run_platform"], props["platform_matched"]) == (
        "llvmpipe (LLVM 15.0.6, 256 bits) / scalar_rgb", f"{OTHER} / scalar_rgb", "false")
    failures = [(c.get("classname"), c.get("name"), c.find("failure").get("message"))
                for c in suite.iter("testcase") if c.find("failure") is not None]
    assert failures == [("b", "psnr", "worse by 8 (tolerance 0.5)"), ("b", "flip", 'no <pixels> & "none"')]
    assert not list(tmp_path.glob(".*"))


# ---- through the command line, on a tiny real scene --------------------------------------------

TINY = ("spheres", "--path", "short", "--face-resolution", "16", "--spp", "4", "--workers", "0",
        "--strategies", "mesh_layering,positional_weighted")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, mitsuba_variant):
    """(baseline file, cache folder, common arguments) of a tiny run written with --update-baseline."""
    root = tmp_path_factory.mktemp("gate")
    common = (*TINY, "--variant", mitsuba_variant, "--cache-dir", root / "cache")
    assert main([str(a) for a in ("check", *common, "--baseline", root / "b.json", "--update-baseline")]) == 0
    return root / "b.json", common


def edited(tmp_path, baseline: Path, edit) -> Path:
    d = json.loads(baseline.read_text())
    edit(d)
    p = tmp_path / "edited.json"
    p.write_text(json.dumps(d))
    return p


def assert_exit_2(rc, err, *words):
    assert rc == 2 and len(err.strip().splitlines()) == 1 and err.startswith("ibr-harness: error: "), err
    assert all(w in err for w in words), err


@pytest.mark.slow
def test_check_passes_and_writes_verdict_files(tiny, tmp_path, capsys):
    baseline, common = tiny
    rc, out, err = run_cli(capsys, "check", *common, "--baseline", baseline, "--json", tmp_path / "v.json",
                           "--junit", tmp_path / "v.xml")
    assert rc == 0, err
    assert out.splitlines()[-2:] == ["all checks passed", f"spheres/short: 12 of 12 checks passed against {baseline}"]
    assert json.loads((tmp_path / "v.json").read_text())["passed"] is True
    suite = ET.parse(tmp_path / "v.xml").getroot().find("testsuite")
    assert suite.get("name") == "ibr-harness check spheres/short"
    assert (suite.get("tests"), suite.get("failures")) == ("12", "0")
    assert {c.get("classname") for c in suite.iter("testcase")} == {"mesh_layering", "positional_weighted"}


@pytest.mark.slow
def test_check_regression_is_exit_1_with_failures_in_both_files(tiny, tmp_path, capsys):
    baseline, common = tiny
    better = edited(tmp_path, baseline, lambda d: d["strategies"]["positional_weighted"].update(
        psnr=d["strategies"]["positional_weighted"]["psnr"] + 10.0))
    rc, out, err = run_cli(capsys, "check", *common, "--baseline", better, "--json", tmp_path / "v.json",
                           "--junit", tmp_path / "v.xml")
    assert rc == 1, err
    assert "positional_weighted" in out and "worse by" in out and out.splitlines()[-1].endswith(
        f"11 of 12 checks passed against {better}")
    d = json.loads((tmp_path / "v.json").read_text())
    assert d["passed"] is False and d["counts"]["failed"] == 1
    assert [(f["strategy"], f["metric"]) for f in d["findings"] if not f["passed"]] == [("positional_weighted", "psnr")]
    suite = ET.parse(tmp_path / "v.xml").getroot().find("testsuite")
    assert (suite.get("tests"), suite.get("failures")) == ("12", "1")
    failed = [c for c in suite.iter("testcase") if c.find("failure") is not None]
    assert [(c.get("classname"), c.get("name")) for c in failed] == [("positional_weighted", "psnr")]


@pytest.mark.slow
def test_check_settings_mismatch_is_exit_2(tiny, capsys):
    baseline, common = tiny
    rc, _, err = run_cli(capsys, "check", *common, "--spp", "16", "--baseline", baseline)  # ldsampler keeps 16
    assert_exit_2(rc, err, "not comparable", "spp 4 (this run 16, set by --spp)")


def no_renders(cache: Path) -> bool:
    return not cache.exists() or not any(cache.rglob("*.exr"))


@pytest.mark.slow
def test_check_against_another_scenes_baseline_is_exit_2_before_any_render(tmp_path, capsys, mitsuba_variant):
    """A committed baseline of checker, with the run's settings otherwise."""
    other = REPO / "reports" / "baselines" / "checker-short.json"
    rc, _, err = run_cli(capsys, "check", *TINY, "--variant", mitsuba_variant, "--baseline", other,
                         "--cache-dir", tmp_path / "cache")
    assert_exit_2(rc, err, "another scene", "scene 'checker' (this run 'spheres')", "scene_hash", "--update-baseline")
    assert no_renders(tmp_path / "cache")


@pytest.mark.slow
@pytest.mark.parametrize("extra, edit, words", [
    (("--strategies", "mesh_layering"), None, ("leaves out: positional_weighted", "--strategies")),
    ((), lambda d: d["strategies"]["mesh_layering"].update(psnr="abc"), ("'strategies.mesh_layering.psnr'",)),
    ((), lambda d: d.update(strategies={}), ("has no strategies",)),
    ((), lambda d: d.pop("scene_hash"), ("has no 'scene_hash'",)),
    (("--tolerance-db", "nan"), None, ("--tolerance-db must be a finite number >= 0, got nan",)),
    (("--tolerance-tears", "-1"), None, ("--tolerance-tears must be",)),
    (("--json", "{tmp}"), None, ("--json", "is a folder")),
    (("--junit", "{tmp}/afile/v.xml"), None, ("--junit", "is a file, not a folder")),
    (("--update-baseline", "--json", "{tmp}/v.json"), None, ("drop one of them",)),
])
def test_check_bad_input_is_exit_2_before_any_render(tiny, tmp_path, capsys, extra, edit, words):
    baseline, common = tiny
    (tmp_path / "afile").write_text("x")
    if edit is not None:
        baseline = edited(tmp_path, baseline, edit)
    common = (*common[:-1], tmp_path / "cache")  # a fresh cache: nothing may be rendered
    rc, _, err = run_cli(capsys, "check", *common, "--baseline", baseline,
                         *(a.format(tmp=tmp_path) for a in extra))
    assert_exit_2(rc, err, *words)
    assert no_renders(tmp_path / "cache")


@pytest.mark.slow
@pytest.mark.parametrize("target", ["{tmp}", "{tmp}/afile/b.json"])
def test_update_baseline_to_an_unwritable_target_fails_before_any_render(tiny, tmp_path, capsys, target):
    _, common = tiny
    (tmp_path / "afile").write_text("x")
    common = (*common[:-1], tmp_path / "cache")
    rc, _, err = run_cli(capsys, "check", *common, "--baseline", target.format(tmp=tmp_path), "--update-baseline")
    assert_exit_2(rc, err, "--baseline")
    assert no_renders(tmp_path / "cache")
