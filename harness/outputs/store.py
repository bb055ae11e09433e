"""metrics.json: a run's numbers as JSON (non-finite values become null with a reason), baselines, frames.csv.

A baseline is the same document without per-frame data; `harness.outputs.gate` compares runs with it.

Per strategy (``strategies.<name>``), and likewise for the reference rows (``reference.<name>``,
e.g. ``nearest_node``: the nearest node alone with gap fill, which the gate never checks):

- ``source`` (a citation) and ``source_digest``: sha256 of the code that ran (`ibr.strategies.Strategy.digest`:
  a plugin's file, a built-in's GLSL and functions; the reference row's, its strategy's);
- ``psnr`` (mean of per-frame PSNRs, with ``psnr_ci95`` and ``psnr_n_eff``, the effective number of
  independent frames the interval rests on: `harness.score.stats.mean_ci`), ``psnr_pooled`` (PSNR of the
  MSE pooled over every pixel of every frame), ``iv_psnr`` (mean of per-frame IV-PSNRs,
  `harness.score.ivpsnr.iv_psnr`, with its interval as ``psnr``'s), ``ssim``, ``flip``, ``tear_coverage``, times;
- ``noise_corrected``: ``psnr_pooled``, ``psnr`` and ``psnr_ci95`` against the clean image (the squared
  error less the truth's own noise variance, `harness.evaluate.results.NoiseCorrected`); where the
  corrected error is not above zero the value is null with its ``_reason`` (and ``psnr_pooled_at_least``);
- ``regions.<region>`` for each of `harness.score.regions.REGIONS`: ``fraction`` (mean share of the pixels),
  ``frames`` (where the region is not empty), ``psnr`` (mean of per-frame masked PSNRs), ``psnr_pooled``,
  ``ssim`` and ``flip`` (means of the frame's SSIM and FLIP maps over the region, averaged over frames);
- ``budget``: ``psnr_pooled``, ``noise_variance`` and, under ``classes`` (the four exclusive classes) and
  ``split`` (edges and interior), per region its ``share`` of the squared error, ``psnr_if_perfect``
  (the pooled PSNR if that region were synthesized perfectly: its error only the truth's noise there) and
  ``gain_db``;
- ``second_node``: over the pixels where a node other than the nearest supplied colour, ``fraction`` of
  all pixels, ``psnr_strategy`` and ``psnr_nearest_alone`` (pooled); null with ``second_node_reason``
  for a strategy that draws one node.
- ``per_frame`` (metrics.json only, not in baselines): per frame its index ``frame``, the camera pose
  ``eye``, ``forward``, ``up``, the frame's scores and times. frames.csv (`frames_csv`) holds the same
  rows flat, one per frame and strategy.

``diagnostics`` lists the causes of error the scores do not show (`harness.evaluate.diagnostics`), each
``{code, message, value}``; frames.csv's ``magnification`` column is each frame's
(`harness.evaluate.diagnostics.frame_magnification`).

Each comparison adds ``differing_fraction`` (share of pixels where the two images differ at all) and
``psnr_diff_differing`` (pooled PSNR of a minus b over those pixels). Every undefined number is null
with a ``<key>_reason``, never NaN.
"""
from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

from harness.errors import UserError
from harness.score.metrics import Value
from harness.outputs.folders import COMMITTED_BASELINES
from harness.evaluate.results import (Budget, BudgetShare, FrameScore, NoiseCorrected, RegionResult, RunResult,
                                      SecondNode, StrategyResult)
from harness.score.regions import REGIONS
from harness.score.stats import Estimate
from ibr.camera import Camera
from ibr.atomic import write_text_atomic
from ibr.files import TEXT_LIMIT, read_text

FORMAT = 1
_FRAME_FIELDS = ("psnr", "iv_psnr", "ssim", "flip", "tear_coverage", "psnr_geometry", "ssim_geometry", "flip_geometry")
POSE = ("eye", "forward", "up")
"""The camera fields each frame's entry carries (3 numbers each; forward and up as the path gives them)."""
CSV_COLUMNS = ("frame", "strategy", *_FRAME_FIELDS, "ms_synthesis", "ms_total", "magnification",
               *(f"{v}_{axis}" for v in POSE for axis in "xyz"))
"""The columns of frames.csv: one row per frame and strategy (the reference rows included); an undefined
number is an empty cell (metrics.json gives its reason)."""


def _num(x) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _put_value(d: dict, key: str, v: Value) -> None:
    d[key] = _num(v.value)
    if d[key] is None:
        d[f"{key}_reason"] = v.reason or "not finite"


def _put_estimate(d: dict, key: str, e: Estimate, *, ci: bool = True) -> None:
    d[key] = _num(e.mean)
    if d[key] is None:
        d[f"{key}_reason"] = "undefined on every frame"
    if ci:
        d[f"{key}_ci95"] = [_num(e.lo), _num(e.hi)]
        d[f"{key}_n_eff"] = _num(e.n_eff)


def _pose(camera: Camera | None) -> dict:
    """A frame's camera pose (`POSE`), or nothing where the run recorded no cameras."""
    return {} if camera is None else {k: list(getattr(camera, k)) for k in POSE}


def _frame_doc(i: int, f: FrameScore, camera: Camera | None) -> dict:
    """Frame ``i``'s entry of a strategy's ``per_frame`` list: its index, camera pose and scores."""
    d: dict = {"frame": i, **_pose(camera)}
    for key in _FRAME_FIELDS:
        _put_value(d, key, getattr(f, key))
    d["ms_synthesis"], d["ms_total"] = _num(f.ms_synthesis), _num(f.ms_total)
    if d["ms_total"] is None:
        d["ms_reason"] = "not in the timed subset of frames"
    return d


def _region_doc(r: RegionResult) -> dict:
    """One region's entry of a strategy's ``regions``."""
    d: dict = {"fraction": _num(r.fraction), "frames": r.frames}
    for key in ("psnr", "ssim", "flip"):
        _put_estimate(d, key, getattr(r, key), ci=False)
        if d[key] is None:
            d[f"{key}_reason"] = "region empty on every frame" if r.frames == 0 else "undefined on every frame"
    _put_value(d, "psnr_pooled", r.psnr_pooled)
    return d


def _share_doc(b: BudgetShare) -> dict:
    """One region's entry of a budget."""
    d: dict = {"share": _num(b.share)}
    if d["share"] is None:
        d["share_reason"] = "the strategy made no error"
    _put_value(d, "psnr_if_perfect", b.psnr_if_perfect)
    d["gain_db"] = _num(b.gain_db)
    return d


def _budget_doc(b: Budget) -> dict:
    """A strategy's ``budget``."""
    d: dict = {}
    _put_value(d, "psnr_pooled", b.psnr_pooled)
    d["noise_variance"] = _num(b.noise_variance)
    d["classes"] = {x.region: _share_doc(x) for x in b.classes}
    d["split"] = {x.region: _share_doc(x) for x in b.split}
    d["view_dependent"] = None if b.view_dependent is None else _share_doc(b.view_dependent)
    return d


def _noise_corrected_doc(n: NoiseCorrected | None) -> dict | None:
    """A strategy's ``noise_corrected``: PSNRs against the clean image, or bounds with their reasons."""
    if n is None:
        return None
    d: dict = {}
    _put_value(d, "psnr_pooled", n.psnr_pooled)
    if n.psnr_pooled_at_least is not None:
        d["psnr_pooled_at_least"] = _num(n.psnr_pooled_at_least)
    _put_estimate(d, "psnr", n.psnr)
    if n.psnr_reason is not None:
        d["psnr_reason"] = n.psnr_reason
    return d


def _second_node_doc(d: dict, s: SecondNode | None) -> None:
    """A strategy's ``second_node`` into ``d``."""
    if s is None:
        d["second_node"], d["second_node_reason"] = None, "the strategy draws one node"
        return
    d["second_node"] = {"fraction": _num(s.fraction)}
    _put_value(d["second_node"], "psnr_strategy", s.psnr_strategy)
    _put_value(d["second_node"], "psnr_nearest_alone", s.psnr_nearest_alone)


def _strategy_doc(s: StrategyResult, render_ms: float | None, cameras: tuple[Camera, ...], *, per_frame: bool) -> dict:
    """A strategy's entry of ``strategies`` (``render_ms``: Mitsuba's mean time per frame, for the ratio;
    ``cameras``: each frame's, or none)."""
    d: dict = {"source": s.source}
    d["source_digest"] = s.source_digest
    for key in ("psnr", "iv_psnr", "ssim", "flip", "tear_coverage"):
        _put_estimate(d, key, getattr(s, key))
    _put_estimate(d, "ms_per_frame", s.ms_per_frame, ci=False)
    _put_estimate(d, "ms_synthesis", s.ms_synthesis, ci=False)
    ms = s.ms_per_frame.mean
    d["fps"] = _num(1e3 / ms) if ms else None
    d["render_over_synthesis"] = _num(render_ms / ms) if ms and render_ms is not None else None
    _put_value(d, "psnr_pooled", s.psnr_pooled)
    d["noise_corrected"] = _noise_corrected_doc(s.noise_corrected)
    d["regions"] = {r.name: _region_doc(r) for r in s.regions}
    d["budget"] = None if s.budget is None else _budget_doc(s.budget)
    _second_node_doc(d, s.second_node)
    if per_frame:
        d["per_frame"] = [_frame_doc(i, f, cameras[i] if cameras else None) for i, f in enumerate(s.frames)]
    return d


def _comparison_docs(result: RunResult) -> list[dict]:
    """``comparisons``: each paired PSNR comparison with where its two images differ."""
    docs = []
    pixels = {(p.a, p.b): p for p in result.pixel_comparisons}
    for c in result.comparisons:
        d = {"a": c.a, "b": c.b, "psnr_diff": _num(c.diff.mean), "psnr_diff_ci95": [_num(c.diff.lo), _num(c.diff.hi)],
             "psnr_diff_n_eff": _num(c.diff.n_eff), "verdict": c.verdict, "outcome": c.outcome,
             "equivalence_db": c.margin}
        p = pixels.get((c.a, c.b))
        if p is not None:
            d["differing_fraction"] = _num(p.differing_fraction)
            _put_value(d, "psnr_diff_differing", p.psnr_diff_differing)
        docs.append(d)
    return docs


def to_document(result: RunResult, *, per_frame: bool = True) -> dict:
    """The metrics.json document of ``result`` (``per_frame=False``: a baseline)."""
    p = result.provenance
    doc = {"format": FORMAT, "scene": result.scene, "path": result.path, "variant": p.variant,
           "gl_renderer": p.gl_renderer, "cpu": p.cpu, "resolution": list(p.resolution), "frames": result.frames,
           "spp": p.spp, "face_resolution": p.face_resolution,
           "node_face_resolutions": list(p.node_face_resolutions), "triangulation": p.triangulation,
           "supersample": p.supersample, "scene_hash": p.scene_hash, "package_version": p.package_version,
           "git_commit": p.git_commit,
           "created": p.created, "uploads": result.uploads}
    nf: dict = {}
    for key in ("psnr", "ssim", "flip"):
        _put_estimate(nf, key, getattr(result.noise_floor, key), ci=False)
    _put_value(nf, "psnr_pooled", result.noise_floor.psnr_pooled)
    nf["mse_pooled"] = _num(result.noise_floor.mse_pooled)
    nf["variance"] = _num(result.noise_floor.variance)
    nf["variance_se"] = _num(result.noise_floor.variance_se)
    nf["region_variance"] = {name: _num(v) for name, v in zip(REGIONS, result.noise_floor.region_variance)}
    _put_value(nf, "perfect_psnr", result.noise_floor.perfect_psnr)
    _put_value(nf, "resolvable_psnr", result.noise_floor.resolvable_psnr)
    nf["frames"] = list(result.noise_floor.frames)
    doc["noise_floor"] = nf
    render_ms = result.render_ms_per_frame.mean
    doc["render_ms_per_frame"] = _num(render_ms)
    cams = result.cameras
    doc["strategies"] = {s.name: _strategy_doc(s, render_ms, cams, per_frame=per_frame) for s in result.strategies}
    doc["reference"] = {s.name: _strategy_doc(s, render_ms, cams, per_frame=per_frame) for s in result.reference}
    doc["comparisons"] = _comparison_docs(result)
    doc["diagnostics"] = [{"code": d.code, "message": d.message, "value": _num(d.value)} for d in result.diagnostics]
    doc["single_node_tear_coverage"] = {
        str(k): [_num(v.value) for v in vals] for k, vals in zip(result.single_node_nodes, result.single_node_tears)}
    if per_frame:
        doc["path_eyes"] = [list(e) for e in result.eyes]
    return doc


def frames_csv(result: RunResult) -> str:
    """frames.csv (`CSV_COLUMNS`): every strategy's, then the reference's, scores frame by frame with the pose."""
    buf = io.StringIO()
    out = csv.writer(buf, lineterminator="\n")
    out.writerow(CSV_COLUMNS)
    cell = lambda x: "" if x is None or not math.isfinite(x) else repr(float(x))
    for s in result.strategies + result.reference:
        for i, f in enumerate(s.frames):
            pose = [cell(x) for k in POSE for x in getattr(result.cameras[i], k)] if result.cameras else [""] * 9
            mag = cell(result.magnification[i]) if result.magnification else ""
            out.writerow([i, s.name, *(cell(getattr(f, k).value) for k in _FRAME_FIELDS), cell(f.ms_synthesis),
                          cell(f.ms_total), mag, *pose])
    return buf.getvalue()


def write_json(path: Path, doc: dict) -> None:
    """Write ``doc`` atomically as strict JSON (NaN and inf are refused, never written)."""
    write_text_atomic(path, json.dumps(doc, indent=1, allow_nan=False) + "\n")


def read_json(path: Path, what: str = "baseline") -> dict:
    """A metrics or baseline document; UserError naming the file when unreadable or not a regular file of at most
    `ibr.files.TEXT_LIMIT` bytes."""
    path = Path(path)
    try:
        doc = json.loads(read_text(path, what=what, limit=TEXT_LIMIT, error=UserError))
    except FileNotFoundError:
        committed = COMMITTED_BASELINES / path.name
        hint = f" (the committed baseline of that name is {committed})" if committed.is_file() else ""
        raise UserError(f"{what} {path} does not exist{hint}; pass its path, or create it with "
                        "--update-baseline") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:  # nesting too deep
        raise UserError(f"{what} {path} is not readable JSON ({e}); fix it or rewrite it with --update-baseline") \
            from None
    if not isinstance(doc, dict) or not isinstance(doc.get("strategies"), dict):
        raise UserError(f"{what} {path} has no 'strategies' table; rewrite it with --update-baseline")
    return doc
