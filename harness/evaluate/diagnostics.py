"""Causes of error a user cannot see in the scores, named: `diagnose` lists them for a run.

- ``undersampled_nodes``: the views sample finer than the node faces that serve them, so every node is
  magnified and blurs every edge, however well the nodes are merged (`frame_magnification`);
- ``view_dependent_shading``: glossy or specular surfaces in the truth, whose shading moves with the eye and
  which no synthesis from fixed nodes reproduces (`harness.score.regions.VIEW_DEPENDENT`);
- ``noise_bound``: the best strategy is within `NOISE_BOUND_DB` of where a perfect synthesis would sit
  against the truth's own Monte Carlo noise (`harness.evaluate.results.NoiseFloor.perfect_psnr`).
"""
from __future__ import annotations

import math

from harness.evaluate.results import Diagnostic, RunResult, StrategyResult
from harness.render.plan import matching_face_size
from harness.score.regions import VIEW_DEPENDENT
from ibr.camera import Camera

MAGNIFICATION_WARN = 1.25
"""`frame_magnification` above which ``undersampled_nodes`` is reported."""
VIEW_DEPENDENT_MIN = 0.001
"""Share of the path's pixels with view-dependent shading from which ``view_dependent_shading`` is reported."""
NOISE_BOUND_DB = 1.0
"""How close (dB, pooled) the best strategy may come to a perfect synthesis's PSNR before ``noise_bound``."""


def frame_magnification(camera: Camera, face_size: int) -> float:
    """How much finer ``camera`` samples than a cube face of ``face_size`` samples, at their centres.

    The view's pixels per radian at the image centre, ``width / (2 tan(fov / 2))``, over the face's,
    ``(face_size - 1) / 2`` (a face's samples span tangents -1 .. 1 edge to edge). Above 1 every node
    is magnified onto the view.
    """
    view = camera.width / (2.0 * math.tan(math.radians(camera.fov) / 2.0))
    return view / ((face_size - 1) / 2.0)


def _undersampled(result: RunResult) -> Diagnostic | None:
    if not result.magnification or max(result.magnification) <= MAGNIFICATION_WARN:
        return None
    worst = max(range(len(result.magnification)), key=lambda i: result.magnification[i])
    m, size = result.magnification[worst], result.provenance.face_resolution
    fix = matching_face_size(result.cameras[worst]) if result.cameras else None
    advice = f'; render {fix} px faces (face_resolution = {fix}, or "auto") to match' if fix else ""
    return Diagnostic(code="undersampled_nodes", value=m, message=(
        f"the views sample {m:.2f}x finer than the {size} px node faces that serve them (view pixels per radian "
        f"at the image centre over the face's): every node is magnified and blurs edges{advice}"))


def _view_dependent(result: RunResult) -> Diagnostic | None:
    first = result.strategies[0] if result.strategies else None
    share = next((r.fraction for r in first.regions if r.name == VIEW_DEPENDENT), 0.0) if first else 0.0
    if share < VIEW_DEPENDENT_MIN:
        return None
    return Diagnostic(code="view_dependent_shading", value=share, message=(
        f"{100 * share:.1f} % of the truth's pixels show glossy or specular surfaces, whose shading moves with the "
        "viewer: no synthesis from fixed nodes reproduces it (the region view_dependent shows its share of the error)"))


def _best_pooled(result: RunResult) -> StrategyResult | None:
    ranked = [s for s in result.strategies if s.psnr_pooled.value is not None]
    return max(ranked, key=lambda s: s.psnr_pooled.value) if ranked else None


def _noise_bound(result: RunResult) -> Diagnostic | None:
    best, perfect = _best_pooled(result), result.noise_floor.perfect_psnr.value
    if best is None or perfect is None:
        return None
    gap = perfect - best.psnr_pooled.value
    if gap > NOISE_BOUND_DB:
        return None
    return Diagnostic(code="noise_bound", value=gap, message=(
        f"the best strategy, {best.name} ({best.psnr_pooled.value:.2f} dB pooled), is within {NOISE_BOUND_DB:g} dB "
        f"of where a perfect synthesis would sit against this noisy truth ({perfect:.2f} dB): the truth's Monte "
        "Carlo noise limits what can be measured; raise spp"))


def diagnose(result: RunResult) -> tuple[Diagnostic, ...]:
    """Every diagnostic that applies to ``result``, in the module docstring's order."""
    found = (_undersampled(result), _view_dependent(result), _noise_bound(result))
    return tuple(d for d in found if d is not None)
