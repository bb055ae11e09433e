"""What an evaluation run produces: per-frame scores, per-strategy aggregates, figures, provenance.

These types are the contract between `harness.evaluate.run` (which fills them), `harness.outputs.report`
(which draws them) and `harness.outputs.gate` / metrics.json (which store them).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harness.score import metrics
from harness.score.metrics import Value
from harness.score.regions import Regions
from harness.score.stats import Comparison, Estimate
from ibr.camera import Camera

NOT_MEASURED = Value(None, "not measured by this run")
"""What a field holds where the code that filled the record did not measure it (hand-made records)."""


@dataclass(frozen=True)
class RegionScore:
    """One strategy on one frame, over one region of `harness.score.regions.REGIONS`."""

    name: str
    """Region name."""
    pixels: int
    """Pixels of the frame in the region (0: empty, and every score None)."""
    sq_error: float
    """Squared display error summed over the region's pixels and the three channels, for pooling."""
    psnr: Value
    """PSNR over the region (dB)."""
    ssim: Value
    """Mean of the frame's SSIM map over the region (not eroded: edge regions are thinner than the window)."""
    flip: Value
    """Mean of the frame's FLIP map over the region."""


@dataclass(frozen=True)
class PixelError:
    """Squared display errors pooled over a set of pixels of one frame, to pool again across frames."""

    pixels: int
    """Pixels in the set."""
    sq_error: float
    """The strategy's squared error summed over them and the three channels."""
    sq_error_other: float
    """The other image's (the nearest node alone, or the second strategy of a pair), likewise."""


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
    pixels: int = 0
    """Pixels of the frame."""
    sq_error: float = math.nan
    """Squared display error summed over the frame's pixels and channels (pooled PSNR's numerator)."""
    regions: tuple[RegionScore, ...] = ()
    """Scores per region, in `harness.score.regions.REGIONS` order."""
    second_node: PixelError | None = None
    """Over the pixels where a node other than the nearest supplied colour: this strategy's error and
    the nearest node alone's; None where the strategy drew one node."""
    iv_psnr: Value = NOT_MEASURED
    """MPEG's IV-PSNR (dB) of the display images over the whole frame (`harness.score.ivpsnr.iv_psnr`)."""


@dataclass(frozen=True)
class RegionResult:
    """A strategy's scores over one region, over a path."""

    name: str
    """Region name (`harness.score.regions.REGIONS`)."""
    fraction: float
    """Mean share of the frame's pixels in the region."""
    frames: int
    """Frames where the region is not empty."""
    psnr: Estimate
    """Mean over those frames of the per-frame masked PSNR."""
    psnr_pooled: Value
    """PSNR of the squared error pooled over all the region's pixels of all frames."""
    ssim: Estimate
    """Mean over those frames of the SSIM map's mean over the region."""
    flip: Estimate
    """Mean over those frames of the FLIP map's mean over the region."""
    pixels: int
    """Pixels of the region over all frames."""
    mse: float | None
    """Pooled mean squared display error of the region (per channel); None where it is always empty."""


@dataclass(frozen=True)
class BudgetShare:
    """One region's part of a strategy's squared error, and what fixing it would buy."""

    region: str
    """Region name."""
    share: float | None
    """Its share of the squared error over the whole path (None: the strategy made no error)."""
    psnr_if_perfect: Value
    """Whole-path pooled PSNR if this region were synthesized perfectly: its squared error only the truth's
    own noise there (`NoiseFloor.region_variance`; kept if already below)."""
    gain_db: float | None
    """``psnr_if_perfect`` minus the strategy's pooled PSNR."""


@dataclass(frozen=True)
class Budget:
    """Where a strategy's squared error lies, over the four classes and over the edge/interior split."""

    psnr_pooled: Value
    """The strategy's pooled PSNR over the path (what the shares divide)."""
    noise_variance: float | None
    """The truth's own noise variance per value, pooled (`NoiseFloor.variance`); None where none was measured."""
    classes: tuple[BudgetShare, ...]
    """One share per class of `harness.score.regions.CLASSES` (they sum to 1)."""
    split: tuple[BudgetShare, ...]
    """One share per part of `harness.score.regions.SPLIT` (they sum to 1)."""
    view_dependent: BudgetShare | None = None
    """The share of the view-dependent pixels (`harness.score.regions.VIEW_DEPENDENT`), across the classes."""


@dataclass(frozen=True)
class SecondNode:
    """Where the second node helps and where it hurts: the pixels a node other than the nearest coloured."""

    fraction: float
    """Share of all pixels of the path where a node other than the nearest supplied colour."""
    psnr_strategy: Value
    """Pooled PSNR of the strategy over those pixels."""
    psnr_nearest_alone: Value
    """Pooled PSNR of the nearest node alone (gap fill on) over the same pixels."""


@dataclass(frozen=True)
class PixelComparison:
    """Where two strategies' images differ at all, and by how much there (complements a `Comparison`)."""

    a: str
    """First strategy."""
    b: str
    """Second strategy."""
    differing_fraction: float
    """Share of all pixels of the path where the two display images differ (exactly)."""
    psnr_diff_differing: Value
    """Pooled PSNR of a minus that of b, over the differing pixels alone (dB)."""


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
    psnr_pooled: Value = NOT_MEASURED
    """PSNR of the squared error pooled over every pixel of every frame."""
    regions: tuple[RegionResult, ...] = ()
    """Scores per region, in `harness.score.regions.REGIONS` order."""
    budget: Budget | None = None
    """Where the squared error lies; None where the run measured no regions."""
    second_node: SecondNode | None = None
    """Scores where the second node supplied colour; None for a strategy drawing one node."""
    noise_corrected: NoiseCorrected | None = None
    """PSNR against the clean image (the truth less its Monte Carlo noise); None without a noise floor."""
    source_digest: str | None = None
    """sha256 of the code that ran (`ibr.strategies.Strategy.digest`; the reference row's: its strategy's); None
    for a result made without the registry."""
    iv_psnr: Estimate = Estimate(None, None, None, 0)
    """Mean whole-frame IV-PSNR with its 95% interval (as ``psnr``'s); empty (n = 0) where not measured."""


@dataclass(frozen=True)
class NoiseCorrected:
    """A strategy's PSNR against the clean image: its squared error less the truth's own noise variance.

    Scored against one noisy truth, a perfect synthesis still has the truth's noise variance as its MSE;
    subtracting it (per region class, `NoiseFloor.region_variance`, weighted by each frame's own pixels of
    each class) leaves the error of the synthesis itself.
    """

    psnr_pooled: Value
    """PSNR of the corrected squared error pooled over every pixel of every frame; None (with the reason)
    where the corrected error is not above zero."""
    psnr_pooled_at_least: float | None
    """Where ``psnr_pooled`` is None for that reason: the PSNR it is at least (`NoiseFloor.resolvable_psnr`)."""
    psnr: Estimate
    """Mean of the frames' corrected PSNRs with its interval; empty (n = 0) where some frame's corrected
    error is not above zero."""
    psnr_reason: str | None
    """Why ``psnr`` is empty; None where it is not."""


@dataclass(frozen=True)
class NoiseFloor:
    """Ground truth against a second ground-truth render with another seed, over the path's frames."""

    psnr: Estimate
    """PSNR between the two renders. Their squared difference is twice the truth's noise variance, so a
    perfect synthesis, scored against one noisy truth, sits about 3 dB above this (`perfect_psnr`)."""
    ssim: Estimate
    """SSIM between the two renders."""
    flip: Estimate
    """FLIP between the two renders."""
    frames: tuple[int, ...]
    """Frames rendered twice."""
    psnr_pooled: Value = NOT_MEASURED
    """PSNR of the two renders' squared difference pooled over every pixel of those frames."""
    mse_pooled: float | None = None
    """That pooled mean squared difference (per channel)."""
    region_variance: tuple[float | None, ...] = ()
    """The truth's noise variance per value in each region of `harness.score.regions.REGIONS`: half the two
    renders' mean squared difference over the region's pixels of those frames; None where the region is empty
    on all of them."""
    variance_se: float | None = None
    """Standard error of `variance` from its spread over the frames (None with fewer than two)."""

    @property
    def variance(self) -> float | None:
        """The truth's own noise variance per value, pooled: half ``mse_pooled``."""
        return None if self.mse_pooled is None else self.mse_pooled / 2.0

    @property
    def perfect_psnr(self) -> Value:
        """Where a perfect synthesis would sit, scored against this truth: the PSNR of `variance`."""
        if self.variance is None:
            return Value(None, "no noise floor measured")
        return metrics.psnr_of_mse(self.variance, data_range=1.0)

    @property
    def resolvable_psnr(self) -> Value:
        """The PSNR of twice `variance_se`: clean errors below that MSE cannot be told from none at this spp."""
        if self.variance_se is None:
            return Value(None, "fewer than two noise-floor frames")
        return metrics.psnr_of_mse(2.0 * self.variance_se, data_range=1.0)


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
    reason: str = ""
    """Why the frame was pictured: "first", "middle", "last", "worst PSNR", "2nd-worst PSNR" (joined by ", ")."""
    regions: Regions | None = None
    """The frame's region label map and edges (`harness.score.regions`), to draw next to the error maps."""


@dataclass(frozen=True, eq=False)
class FaceWireframe:
    """A node's triangles on one cube face, in that face's pixel coordinates (the report draws it over the face)."""

    face: int
    """Face index, in `ibr.cubemap.FACE_NAMES` order."""
    points: np.ndarray
    """Vertex positions on the face, float32 (V, 2): column and row, 0 at the first sample's centre."""
    triangles: np.ndarray
    """Vertex indices into ``points``, int32 (T, 3)."""
    tear: np.ndarray
    """True for tear triangles (they span a depth discontinuity), bool (T,)."""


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
    faces: tuple[bool, ...] = (True,) * 6
    """Which faces were rendered (`ibr.node.Node.faces`); a skipped one is empty in both images."""
    wireframe: FaceWireframe | None = None
    """The triangles of the face with the most (`harness.evaluate.nodes.face_wireframe`); None without triangles."""


@dataclass(frozen=True)
class Provenance:
    """Where the numbers come from."""

    scene_hash: str
    """Content hash of the scene (XML and referenced files)."""
    variant: str
    """Mitsuba variant."""
    gl_renderer: str
    """OpenGL renderer string."""
    cpu: str
    """CPU model (`harness.machine.cpu_name`)."""
    spp: int
    """Colour samples per pixel of the references."""
    face_resolution: int
    """Cube face size: the largest node's, when each node has its own (``face_resolution = "auto"``)."""
    node_face_resolutions: tuple[int, ...]
    """Each node's face size, as rendered (`harness.render.plan.node_face_sizes`)."""
    resolution: tuple[int, int]
    """Output (width, height)."""
    triangulation: str
    """Triangulation method and bound, e.g. ``bottomup 0.5 px``."""
    supersample: int
    """Synthesis samples per view pixel side (`ibr.options.MergeOptions.supersample`)."""
    package_version: str
    """ibr-harness version."""
    git_commit: str | None
    """Commit of the working tree, if in a git checkout."""
    created: str
    """ISO timestamp."""


@dataclass(frozen=True)
class Diagnostic:
    """One named cause of error, with what to do about it."""

    code: str
    """Stable identifier: ``undersampled_nodes``, ``view_dependent_shading`` or ``noise_bound``."""
    message: str
    """One sentence for a person: what limits the run, by how much, and the fix."""
    value: float | None
    """The measured quantity (magnification, share of pixels, or dB from the bound)."""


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
    reference: tuple[StrategyResult, ...] = ()
    """Reference rows scored like the strategies but not held to baselines: ``nearest_node``, the nearest
    node alone with gap fill."""
    pixel_comparisons: tuple[PixelComparison, ...] = ()
    """Per pair of ``comparisons`` (same order): where the two images differ, and by how much there."""
    cameras: tuple[Camera, ...] = ()
    """The camera of every frame, in frame order: its pose (eye, forward, up) for metrics.json and frames.csv."""
    frame_nodes: tuple[tuple[int, ...], ...] = ()
    """Per frame, the nodes its strategies drew (the nodes its regions are classified with)."""
    magnification: tuple[float, ...] = ()
    """Per frame, how much finer the view samples than the coarsest node face it drew
    (`harness.evaluate.diagnostics.frame_magnification`)."""
    diagnostics: tuple[Diagnostic, ...] = ()
    """The causes of error the scores do not show (`harness.evaluate.diagnostics.diagnose`)."""

    @property
    def eyes(self) -> tuple[tuple[float, float, float], ...]:
        """The camera's eye per frame, for a top view of the path over the nodes' centres (``nodes``)."""
        return tuple(c.eye for c in self.cameras)
