"""metrics.json: a run's numbers as JSON (non-finite values become null with a reason), and baselines.

A baseline is the same document without per-frame data; `harness.gate` compares runs with it.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from harness.errors import UserError
from harness.metrics import Value
from harness.results import FrameScore, RunResult, StrategyResult
from harness.stats import Estimate
from ibr.atomic import write_text_atomic

FORMAT = 1
_FRAME_FIELDS = ("psnr", "ssim", "flip", "tear_coverage", "psnr_geometry", "ssim_geometry", "flip_geometry")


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


def _frame_doc(f: FrameScore) -> dict:
    """One frame's entry of a strategy's ``per_frame`` list."""
    d: dict = {}
    for key in _FRAME_FIELDS:
        _put_value(d, key, getattr(f, key))
    d["ms_synthesis"], d["ms_total"] = _num(f.ms_synthesis), _num(f.ms_total)
    if d["ms_total"] is None:
        d["ms_reason"] = "not in the timed subset of frames"
    return d


def _strategy_doc(s: StrategyResult, render_ms: float | None, *, per_frame: bool) -> dict:
    """A strategy's entry of ``strategies`` (``render_ms``: Mitsuba's mean time per frame, for the ratio)."""
    d: dict = {"source": s.source}
    for key in ("psnr", "ssim", "flip", "tear_coverage"):
        _put_estimate(d, key, getattr(s, key))
    _put_estimate(d, "ms_per_frame", s.ms_per_frame, ci=False)
    _put_estimate(d, "ms_synthesis", s.ms_synthesis, ci=False)
    ms = s.ms_per_frame.mean
    d["fps"] = _num(1e3 / ms) if ms else None
    d["render_over_synthesis"] = _num(render_ms / ms) if ms and render_ms is not None else None
    if per_frame:
        d["per_frame"] = [_frame_doc(f) for f in s.frames]
    return d


def to_document(result: RunResult, *, per_frame: bool = True) -> dict:
    """The metrics.json document of ``result`` (``per_frame=False``: a baseline)."""
    p = result.provenance
    doc = {"format": FORMAT, "scene": result.scene, "path": result.path, "variant": p.variant,
           "gl_renderer": p.gl_renderer, "resolution": list(p.resolution), "frames": result.frames,
           "spp": p.spp, "face_resolution": p.face_resolution, "triangulation": p.triangulation,
           "scene_hash": p.scene_hash, "package_version": p.package_version, "git_commit": p.git_commit,
           "created": p.created, "uploads": result.uploads}
    nf: dict = {}
    for key in ("psnr", "ssim", "flip"):
        _put_estimate(nf, key, getattr(result.noise_floor, key), ci=False)
    nf["frames"] = list(result.noise_floor.frames)
    doc["noise_floor"] = nf
    render_ms = result.render_ms_per_frame.mean
    doc["render_ms_per_frame"] = _num(render_ms)
    doc["strategies"] = {s.name: _strategy_doc(s, render_ms, per_frame=per_frame) for s in result.strategies}
    doc["comparisons"] = [{"a": c.a, "b": c.b, "psnr_diff": _num(c.diff.mean),
                           "psnr_diff_ci95": [_num(c.diff.lo), _num(c.diff.hi)], "verdict": c.verdict}
                          for c in result.comparisons]
    doc["single_node_tear_coverage"] = {
        str(k): [_num(v.value) for v in vals] for k, vals in zip(result.single_node_nodes, result.single_node_tears)}
    return doc


def write_json(path: Path, doc: dict) -> None:
    """Write ``doc`` atomically as strict JSON (NaN and inf are refused, never written)."""
    write_text_atomic(path, json.dumps(doc, indent=1, allow_nan=False) + "\n")


def read_json(path: Path, what: str = "baseline") -> dict:
    """A metrics or baseline document; UserError naming the file when unreadable."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{what} {path} does not exist; create it with --update-baseline") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:  # nesting too deep
        raise UserError(f"{what} {path} is not readable JSON ({e}); fix it or rewrite it with --update-baseline") \
            from None
    if not isinstance(doc, dict) or not isinstance(doc.get("strategies"), dict):
        raise UserError(f"{what} {path} has no 'strategies' table; rewrite it with --update-baseline")
    return doc
