"""What an evaluation run produces: per-frame scores, per-strategy aggregates, figures, provenance.

These types are the contract between `harness.evaluate` (which fills them), `harness.report`
(which draws them) and `harness.gate` / metrics.json (which store them).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.metrics import Value
from harness.stats import Comparison, Estimate


@dataclass(frozen=True)
class FrameScore:
    """One strategy on one frame, against the ground-truth render of that frame."""

    psnr: Value
    """PSNR (dB) of the display images over the whole frame."""
    ssim: Value
    """SSIM over the whole frame."""
    flip: Value
    """Mean LDR-FLIP over the whole frame (lower is better)."""
    psnr_geometry: Value
    """PSNR over the pixels where ground truth sees geometry."""
    ssim_geometry: Value
    """SSIM over the (window-eroded) pixels where ground truth sees geometry."""
    flip_geometry: Value
    """FLIP over the pixels where ground truth sees geometry."""
    tear_coverage: Value
    """Fraction of ground-truth geometry pixels no node covered with real geometry."""
    ms_synthesis: float
    """Synthesis time on the GPU (finished), milliseconds."""
    ms_total: float
    """Synthesis plus readback, milliseconds."""


@dataclass(frozen=True)
class StrategyResult:
    """A strategy's scores over a path."""

    name: str
    """Strategy name (`ibr.merge.STRATEGIES`)."""
    source: str
    """Where the strategy comes from (paper section or later work)."""
    frames: tuple[FrameScore, ...]
    """Per-frame scores, in frame order."""
    psnr: Estimate
    """Mean whole-frame PSNR with its 95% interval."""
    ssim: Estimate
    """Mean whole-frame SSIM with its 95% interval."""
    flip: Estimate
    """Mean whole-frame FLIP with its 95% interval."""
    tear_coverage: Estimate
    """Mean tear coverage with its 95% interval."""
    ms_per_frame: Estimate
    """Mean synthesis-plus-readback time, milliseconds."""
    ms_synthesis: Estimate
    """Mean synthesis-only time, milliseconds."""


@dataclass(frozen=True)
class NoiseFloor:
    """Ground truth against a second ground-truth render with another seed, over the path's frames."""

    psnr: Estimate
    """PSNR between the two renders: no strategy can be measured more precisely."""
    ssim: Estimate
    """SSIM between the two renders."""
    flip: Estimate
    """FLIP between the two renders."""
    frames: tuple[int, ...]
    """Frames rendered twice."""


@dataclass(frozen=True)
class StrategyImages:
    """One strategy's pictures of one frame (display-referred, H x W)."""

    name: str
    """Strategy name."""
    image: np.ndarray
    """The synthesized view, sRGB display values in [0, 1], (H, W, 3)."""
    error: np.ndarray
    """FLIP error map against ground truth, [0, 1], (H, W)."""
    tear: np.ndarray
    """Tear mask (no node covered with real geometry), bool (H, W)."""
    contributions: np.ndarray
    """Weight of each node used, (H, W, n)."""
    nodes: tuple[int, ...]
    """Which nodes ``contributions`` refer to."""


@dataclass(frozen=True)
class Strip:
    """The report's picture strip for one frame."""

    frame: int
    """Frame number."""
    truth: np.ndarray
    """Ground truth, sRGB display values (H, W, 3)."""
    strategies: tuple[StrategyImages, ...]
    """Each strategy's pictures."""


@dataclass(frozen=True)
class NodeSummary:
    """A node's triangulation, for the report (paper Figure 11: triangle quality)."""

    index: int
    """Node index."""
    center: tuple[float, float, float]
    """Node centre."""
    triangles: int
    """Triangle count."""
    tear_triangles: int
    """Tear triangles among them."""
    error_px_max: float
    """Measured max reprojection error (pixels)."""
    seconds: float
    """Triangulation wall time."""
    quality_image: np.ndarray
    """The unfolded cube map coloured by triangle quality |N.V|, (3s, 4s) in [0, 1], NaN where empty."""
    color_image: np.ndarray
    """The unfolded cube map's colour, sRGB display values (3s, 4s, 3)."""


@dataclass(frozen=True)
class Provenance:
    """Where the numbers come from."""

    scene_hash: str
    """Content hash of the scene (XML and referenced files)."""
    variant: str
    """Mitsuba variant."""
    gl_renderer: str
    """OpenGL renderer string."""
    spp: int
    """Colour samples per pixel of the references."""
    face_resolution: int
    """Cube face size."""
    resolution: tuple[int, int]
    """Output (width, height)."""
    triangulation: str
    """Triangulation method and bound, e.g. ``bottomup 0.5 px``."""
    package_version: str
    """ibr-harness version."""
    git_commit: str | None
    """Commit of the working tree, if in a git checkout."""
    created: str
    """ISO timestamp."""


@dataclass(frozen=True)
class RunResult:
    """Everything one `ibr-harness run` measured."""

    scene: str
    """Scene name."""
    path: str
    """Path name."""
    frames: int
    """Number of frames."""
    provenance: Provenance
    """Settings and versions."""
    strategies: tuple[StrategyResult, ...]
    """Per-strategy results, in the order asked for."""
    comparisons: tuple[Comparison, ...]
    """Paired PSNR differences between every two strategies."""
    noise_floor: NoiseFloor
    """Ground-truth noise floor."""
    single_node_tears: tuple[tuple[Value, ...], ...]
    """Per node (outer), per frame (inner): that node's tear coverage alone."""
    single_node_nodes: tuple[int, ...]
    """Which node each entry of ``single_node_tears`` is."""
    render_ms_per_frame: Estimate
    """Mitsuba's time to render one ground-truth frame (colour + geometry), milliseconds."""
    strips: tuple[Strip, ...]
    """Picture strips for chosen frames."""
    nodes: tuple[NodeSummary, ...]
    """Triangulation summaries."""
    uploads: int
    """Node uploads along the path (a path that keeps its nodes uploads each once)."""
