"""The gate's per-frame statistics, warn levels and frames store, on small documents and arrays (no render)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from harness.errors import UserError
from harness.outputs import gate, gate_frames
from tests.harness.outputs.baselines import doc


def framed(psnr_a, flip_a=None, **changes) -> dict:
    """`doc` with per-frame numbers; strategy a's per-frame PSNR (and FLIP) given, its means their means."""
    d = doc(**changes)
    flip_a = flip_a or [0.05] * 4
    d["strategies"]["a"].update(psnr=float(np.mean(psnr_a)), flip=float(np.mean(flip_a)))
    d[gate.PER_FRAME_KEY] = {
        "a": {"psnr": list(psnr_a), "ssim": [0.9] * 4, "flip": list(flip_a), "tear_coverage": [0.01] * 4},
        "b": {"psnr": [28.0] * 4, "ssim": [0.8] * 4, "flip": [0.07] * 4, "tear_coverage": [0.02] * 4}}
    return d


def test_per_frame_numbers_add_p95_and_worst_frame_checks():
    findings = gate.compare(framed([30.0] * 4), framed([30.0] * 4))
    assert len(findings) == 12 and all(f.passed and not f.warned for f in findings)
    assert {f.metric for f in findings} == {"psnr", "ssim", "flip", "tear_coverage", "flip_p95", "psnr_worst"}


def test_a_drop_past_the_tolerance_fails_only_where_its_paired_interval_excludes_zero():
    base = framed([30.0, 31.0, 29.0, 30.0])
    steady = framed([29.0, 30.1, 27.9, 29.0])  # every frame ~1 dB lower
    failed = {f.metric for f in gate.compare(base, steady) if not f.passed}
    assert failed == {"psnr", "psnr_worst"}
    noisy = framed([33.0, 28.0, 32.0, 26.0])  # mean 0.25 dB up and down, spread wide
    base2 = framed([30.0, 31.0, 29.0, 29.0])
    psnr = next(f for f in gate.compare(base2, noisy, gate.Tolerances(psnr_db=0.1)) if f.metric == "psnr_worst")
    assert psnr.passed and "includes zero" in psnr.note and psnr.interval[0] < 0 < psnr.interval[1]
    assert psnr.frame == 1  # frames 1 and 3 both dropped 3 dB: the first


def test_warn_levels_warn_between_warn_and_fail_and_pass():
    base, run = framed([30.0, 31.0, 29.0, 30.0]), framed([29.7, 30.7, 28.7, 29.7])  # 0.3 dB lower everywhere
    levels = gate.resolve_levels({}, {}, {})
    v = gate.verdict(gate.parse_baseline(base, "b"), run, levels, same_platform=False)
    assert v.passed and [(f.metric, f.warned) for f in v.warned] == [("psnr", True)]
    assert "warning: worse by 0.3" in gate.findings_table(v.findings) and "(1 with a warning)" in v.summary()
    d = gate.verdict_document(v)
    assert d["warned"] == 1 and d["levels"]["warn"]["psnr_db"] == 0.25
    assert "warning:" in gate.junit_xml(v)


def test_levels_come_from_the_command_line_then_the_baseline_then_the_defaults():
    file = {"fail": {"psnr_db": 2.0, "flip_p95": 0.05}, "warn": {"psnr_db": 1.5}}
    levels = gate.resolve_levels(file, {"flip_p95": 0.02}, {})
    assert (levels.fail_of("psnr_db"), levels.warn_of("psnr_db")) == (2.0, 1.5)
    assert (levels.fail_of("flip_p95"), levels.warn_of("flip_p95")) == (0.02, 0.01)
    assert levels.fail_of("ssim") == gate.Tolerances().ssim
    with pytest.raises(UserError, match="--warn-db 3 is above --tolerance-db 2"):
        gate.resolve_levels(file, {}, {"psnr_db": 3.0})
    with pytest.raises(UserError, match="--warn-flip must be a finite number"):
        gate.resolve_levels({}, {}, {"flip": float("nan")})


@pytest.mark.parametrize("edit, words", [
    (lambda d: d[gate.PER_FRAME_KEY]["a"].update(psnr=[1.0]), "'per_frame.a.psnr' must be a list of 4"),
    (lambda d: d[gate.PER_FRAME_KEY].pop("b"), "every strategy's per-frame numbers"),
    (lambda d: d.update(tolerances={"fail": {"nope": 1.0}}), "'tolerances.fail' must be a table"),
    (lambda d: d.update(tolerances={"warn": {"flip": -1}}), "'tolerances.warn.flip' must be a finite number"),
    (lambda d: d.update(frames_store={"sha256": "xyz"}), "'frames_store' must be a table"),
])
def test_malformed_per_frame_numbers_levels_and_store_reference_are_named(edit, words):
    d = framed([30.0] * 4)
    edit(d)
    with pytest.raises(UserError, match="rewrite it with --update-baseline|--update-baseline") as e:
        gate.parse_baseline(d, "b.json")
    assert words in str(e.value) and len(str(e.value).splitlines()) == 1


def test_a_baseline_whose_means_were_edited_is_held_to_the_means_alone():
    base = framed([30.0] * 4)
    base["strategies"]["a"]["psnr"] += 2.0  # its per-frame numbers no longer average to it
    failed = [f for f in gate.compare(base, framed([30.0] * 4)) if not f.passed]
    assert [(f.metric, f.interval) for f in failed] == [("psnr", None)]


def test_an_update_keeps_the_baselines_own_levels_and_gives_other_platforms_their_per_frame_numbers():
    old = {**framed([30.0] * 4), "tolerances": {"fail": {"psnr_db": 1.0}}}
    new, _ = gate.updated_document(old, framed([29.0] * 4))
    assert new["tolerances"] == {"fail": {"psnr_db": 1.0}}
    other, _ = gate.updated_document(old, framed([29.0] * 4, gl_renderer="softpipe"))
    assert other["platforms"][0][gate.PER_FRAME_KEY]["a"]["psnr"] == [29.0] * 4
    assert not gate.rewrites_top_level(old, framed([29.0] * 4, gl_renderer="softpipe"))


def test_kept_frames_are_all_of_a_short_path_else_an_even_subset_and_the_worst():
    assert gate_frames.kept_frames(10) == tuple(range(10))
    kept = gate_frames.kept_frames(300, worst=[151, 7])
    assert kept[0] == 0 and kept[-1] == 299 and 151 in kept and 7 in kept and len(kept) == 66


def _store(k=2, n=3, s=("a", "b"), h=4, w=5) -> gate_frames.FrameStore:
    rng = np.random.default_rng(0)
    return gate_frames.FrameStore(strategies=s, frames=np.arange(k, dtype=np.int64),
                                  images=rng.integers(0, 255, (k, len(s), h, w, 3), dtype=np.uint8),
                                  truth=rng.integers(0, 255, (k, h, w, 3), dtype=np.uint8),
                                  digests=rng.integers(0, 255, (n, len(s), 32), dtype=np.uint8), platform="here")


def test_a_store_reads_back_as_written_and_is_checked_against_its_baseline(tmp_path):
    path = tmp_path / "b.frames.npz"
    store = _store()
    ref = gate_frames.write_store(path, store)
    assert gate_frames.store_path(tmp_path / "b.json") == path and ref["file"] == path.name
    read = gate_frames.read_store(path, sha256=ref["sha256"], strategies=["a", "b"], frames=3, resolution=(5, 4))
    assert np.array_equal(read.images, store.images) and read.platform == "here" and read.strategies == ("a", "b")
    for kwargs, words in (({"frames": 4}, "'digests' is uint8"), ({"resolution": (4, 4)}, "'images' is uint8"),
                          ({"strategies": ["a", "c"]}, "its strategies are not the baseline's")):
        args = {"sha256": ref["sha256"], "strategies": ["a", "b"], "frames": 3, "resolution": (5, 4), **kwargs}
        with pytest.raises(UserError, match=words):
            gate_frames.read_store(path, **args)


def test_a_corrupt_or_stale_store_is_one_line_naming_the_fix(tmp_path):
    path = tmp_path / "b.frames.npz"
    ref = gate_frames.write_store(path, _store())
    args = {"strategies": ["a", "b"], "frames": 3, "resolution": (5, 4)}
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(UserError, match="sha256 differs.*--update-baseline"):
        gate_frames.read_store(path, sha256=ref["sha256"], **args)
    path.write_bytes(b"not a zip")
    import hashlib

    with pytest.raises(UserError, match="is not a frames store.*--update-baseline"):
        gate_frames.read_store(path, sha256=hashlib.sha256(b"not a zip").hexdigest(), **args)
    path.unlink()
    with pytest.raises(UserError, match="does not exist"):
        gate_frames.read_store(path, sha256=ref["sha256"], **args)


def test_the_verdict_json_keeps_its_finding_keys_and_adds_the_drift():
    v = gate.verdict(gate.parse_baseline(doc(), "b"), doc(), gate.Tolerances(), same_platform=False)
    d = gate.verdict_document(v)
    assert set(d["findings"][0]) == {"strategy", "metric", "baseline", "current", "passed", "note"}
    json.dumps(d)
