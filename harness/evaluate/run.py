"""Score every strategy against ground truth along a path: the harness's main job.

The chain, once per run: render or take from the cache the nodes (only the faces the path can see);
triangulate each node once (or take its mesh from the cache); render every ground-truth frame the
cache lacks, the noise floor's second-seed frames beside theirs, in one pass before anything else
works (so each frame's render time is Mitsuba's alone, as the bench measures it); synthesize every
frame with every strategy, and with the nearest node alone (the reference row), on the GPU; take
each frame's regions from the cache or classify them from geometry once (`harness.score.regions`: what the
frame's nodes saw, and its edges); score each synthesis against its frame on display-referred
images, whole and per region, from one SSIM and one FLIP map per image (in worker processes, while
the GPU goes on); compare the noise floor's two seeds; aggregate with confidence intervals, pooled
PSNRs and each strategy's error budget over the regions.
"""
from __future__ import annotations

import dataclasses
import datetime
import itertools
import math
import subprocess
from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

import harness
from harness import REPO_ROOT
from harness.score import metrics
from harness.evaluate.error_bounds import node_error_bounds
from harness.render.cache import Cache, Expect, cache_key, node_digest
from harness.errors import UserError
from harness.evaluate.handoff import Handoff, SharedArrays
from harness.outputs.images import ImageWriter, face_wireframe
from harness.render.meshes import cached_triangulate
from harness.score.metrics import Value
from harness.score.regions import (CACHE_CHANNELS, CLASSES, CODES, REGIONS, SPLIT, Regions, cache_parts, channels_defect,
                             classify, code_sums, from_channels, to_channels)
from harness.render.mitsuba import Frame, needed_faces, render_node, render_truth, scene_hash, truth_slot
from harness.evaluate.results import (Budget, BudgetShare, FrameScore, NodeSummary, NoiseFloor, PixelComparison, PixelError,
                             Provenance, RegionResult, RegionScore, RunResult, SecondNode, StrategyImages,
                             StrategyResult, Strip)
from harness.scene.spec import PathSpec, SceneSpec
from harness.score.stats import EQUIVALENCE_DB, UNBOUNDED, Comparison, Estimate, mean_ci, paired
from harness.processes import tied_pool
from ibr.camera import Camera
from ibr.cubemap import face_camera, unfold
from ibr.display import display_values_reusing
from ibr.gl import get_context, renderer_name
from ibr.merge import SOURCES, STRATEGIES, FrameViews, MergeOptions, Synthesizer, View
from ibr.mesh import Mesh
from ibr.node import Node
from ibr.reproject import COVERAGE_REAL
from ibr.strategies import get as get_strategy
from ibr.triangulation import DEFAULT_METHOD, METHODS

REFERENCE = "nearest_node"
"""Name of the reference row: the nearest node alone, with gap fill (`RunResult.reference`)."""
REFERENCE_SOURCE = "reference: the nearest node alone, gap fill on"
"""Its ``source``."""
REFERENCE_STRATEGY = "mesh_layering"
"""The strategy the reference runs with one node per view: its own real geometry, else its gap fill or sky."""
WORST_REASONS = ("worst PSNR", "2nd-worst PSNR")
"""Labels of the frames pictured for the lowest mean PSNR across strategies (besides the first, middle and
last), worst first: one frame per label."""


ERROR_SPACES = ("node", "path")
"""Where `RunConfig.max_error`'s pixels are: the node centre's face pixels, or the path's view pixels."""


METRIC_BOUNDS = {"psnr": UNBOUNDED, "ssim": (-1.0, 1.0), "flip": (0.0, 1.0), "tear_coverage": (0.0, 1.0),
                 "ms": (0.0, math.inf)}
"""Each metric's range: its confidence intervals stay inside it (`harness.score.stats.mean_ci`)."""


@dataclass(frozen=True)
class RunConfig:
    """What a run measures and how."""

    strategies: tuple[str, ...] = STRATEGIES
    """Strategies to score, in report order."""
    method: str = DEFAULT_METHOD
    """Triangulation method (`ibr.triangulation.METHODS`)."""
    max_error: float = 0.5
    """Triangulation error bound, reprojection pixels (of the space ``error_space`` names)."""
    error_space: str = "node"
    """Where ``max_error``'s pixels are (`ERROR_SPACES`): ``node``, the node centre's face pixels (as
    `ibr.triangulation.triangulate` takes it); ``path``, the path's view pixels, turned into each node's own
    bound by `harness.evaluate.error_bounds.node_error_bounds` over the frames that draw it."""
    options: MergeOptions = MergeOptions()
    """Merge parameters."""
    noise_frames: int = 12
    """Frames rendered a second time (another seed) for the noise floor."""
    workers: int = 2
    """Processes scoring frames while the GPU synthesizes the next ones (0: score in-process). Each scores on
    one thread (`harness.processes.OMP_ENV`), so on 2 cores two keep both busy while the synthesis waits for
    them: warm stonehenge/paper took 210 and 229 s with 2 against 218 and 296 s with 1, runs interleaved on the
    shared machine at load 4.5 to 8."""
    timed_frames: int = 25
    """Frames (evenly spaced) timed again on an idle machine; the others' times are NaN. Each costs every
    strategy's whole frame once more (about 0.16 s for stonehenge's six and the reference); 25 give a frame
    time's mean to a few percent on a quiet machine."""
    equivalence_db: float = EQUIVALENCE_DB
    """Practical-equivalence margin of paired PSNR verdicts, dB: smaller differences are ties."""

    def __post_init__(self) -> None:
        bad = [s for s in self.strategies if s not in STRATEGIES]
        if bad or not self.strategies:
            raise UserError(f"unknown strategy {', '.join(bad) or '(none given)'}; choose from {', '.join(STRATEGIES)}")
        if len(set(self.strategies)) != len(self.strategies):
            raise UserError("a strategy is listed twice; list each once")
        if self.method not in METHODS:
            raise UserError(f"unknown triangulation method {self.method!r}; choose one of {', '.join(METHODS)}")
        if not self.max_error > 0:
            raise UserError(f"max_error must be > 0 pixels, got {self.max_error}")
        if self.error_space not in ERROR_SPACES:
            raise UserError(f"unknown error space {self.error_space!r}; choose one of {', '.join(ERROR_SPACES)}")
        if self.noise_frames < 1 or self.workers < 0 or self.timed_frames < 1:
            raise UserError("noise_frames and timed_frames must be >= 1 and workers >= 0")
        if not (math.isfinite(self.equivalence_db) and self.equivalence_db >= 0):
            raise UserError(f"the equivalence margin must be a finite number of dB >= 0 (e.g. 0.1), "
                            f"got {self.equivalence_db}")


@dataclass(frozen=True)
class _Run:
    """What one `evaluate` call works on, handed to each of its phases."""

    spec: SceneSpec
    """The scene."""
    path: PathSpec
    """The path through it."""
    config: RunConfig
    """Strategies, triangulation and merge settings."""
    variant: str
    """Mitsuba variant."""
    cache: Cache
    """Render cache."""
    quiet: bool | None
    """tqdm's ``disable``: None hides the progress bars only off a terminal."""
    images: ImageWriter | None = None
    """Writes every frame's images as it is synthesized (``--save-images``); None writes none."""

    def bar(self, items, desc: str, unit: str) -> tqdm:
        """``items`` with this run's progress bar."""
        return tqdm(items, desc=desc, unit=unit, disable=self.quiet)

    def truth(self, camera: Camera, seed: int | None = None) -> Frame:
        """The ground-truth frame of ``camera`` (``seed`` None: the scene's own)."""
        return render_truth(self.spec, camera, variant=self.variant, cache=self.cache, seed=seed)


@dataclass(frozen=True)
class ScoreJob:
    """One frame's display images and regions, sent to a scoring worker."""

    truth: np.ndarray
    """Ground truth, sRGB display values (H, W, 3)."""
    hit: np.ndarray
    """Where ground truth sees geometry, bool (H, W)."""
    images: tuple[np.ndarray, ...]
    """Each strategy's synthesis, sRGB display values (H, W, 3), in strategy order, then the reference's."""
    reals: tuple[np.ndarray, ...]
    """Each image's real-geometry mask (neither tear nor background), bool (H, W), in the same order."""
    second: tuple[np.ndarray | None, ...]
    """Per strategy, where a node other than the nearest supplied colour, bool (H, W); None: one node."""
    regions: Regions
    """The frame's regions (from geometry: the same for every strategy)."""
    want_maps: bool
    """Whether to keep the FLIP error maps (only the picture strips' frames need them)."""


@dataclass(frozen=True)
class Scored:
    """One strategy on one frame: its scores, and its FLIP error map where a picture strip needs it."""

    score: FrameScore
    """The scores against ground truth; the times are NaN until `_time_frames` measures them."""
    error: np.ndarray | None
    """FLIP error map, float32 (H, W); None unless the job wanted maps."""


@dataclass(frozen=True)
class FrameScores:
    """Every image of one frame scored: the strategies, the reference, and each pair of strategies."""

    strategies: tuple[Scored, ...]
    """Each strategy's scores, in strategy order."""
    reference: Scored
    """The nearest node alone's."""
    pairs: tuple[PixelError, ...]
    """Per pair of strategies (`itertools.combinations` order): the pixels where they differ, with each's error."""


@dataclass(frozen=True)
class FrameSynthesis:
    """One frame synthesized by every strategy, by the nearest node alone, and by each node alone."""

    job: ScoreJob
    """Its display images and regions, to score."""
    views: tuple[View, ...]
    """Each strategy's merged view, in strategy order."""
    nodes: tuple[int, ...]
    """The nodes its strategies drew (its regions' nodes)."""
    single_node_tears: tuple[Value, ...]
    """Each node's tear coverage when it alone draws the frame, in node order."""
    render_ms: float
    """Mitsuba's time to render the frame's ground truth, milliseconds (NaN if not recorded)."""
    truth: Frame
    """The ground-truth render (linear colour, geometry, camera), for `harness.outputs.images.ImageWriter`."""


@dataclass(frozen=True)
class Synthesis:
    """The synthesize-and-score phase over a whole path."""

    scored: tuple[FrameScores, ...]
    """Per frame, in frame order."""
    single_node_tears: tuple[tuple[Value, ...], ...]
    """Per node (outer), per frame (inner): that node's tear coverage alone."""
    render_ms: tuple[float, ...]
    """Mitsuba's time per ground-truth frame, milliseconds, in frame order."""
    frame_nodes: tuple[tuple[int, ...], ...]
    """Per frame, the nodes its strategies drew."""
    strips: dict[int, Strip]
    """Picture strips of the first, middle and last frames, by frame."""


_REGION_OF_CODE = np.array([[c % len(CLASSES) == k for c in range(CODES)] for k in range(len(CLASSES))]
                           + [[c >= len(CLASSES) for c in range(CODES)], [c < len(CLASSES) for c in range(CODES)]],
                           dtype=np.float64)
"""(len(REGIONS), codes): which codes make up each region, in `REGIONS` order."""


def _region_scores(sq: np.ndarray, smap: np.ndarray | None, fmap: np.ndarray, regions: Regions) -> tuple[RegionScore, ...]:
    """Each region's pixels, pooled squared error, PSNR and SSIM and FLIP map means, from the frame's maps."""
    sums = code_sums(regions, (sq, fmap, sq if smap is None else smap))
    out = []
    for name, (n, se, fl, ss) in zip(REGIONS, _REGION_OF_CODE @ sums):
        if n == 0:
            empty = Value(None, "region empty in this frame")
            out.append(RegionScore(name=name, pixels=0, sq_error=0.0, psnr=empty, ssim=empty, flip=empty))
            continue
        ssim = Value(None, f"image smaller than the {metrics.SSIM_WIN}-pixel SSIM window") if smap is None \
            else Value(float(ss / n))
        out.append(RegionScore(name=name, pixels=int(n), sq_error=float(se),
                               psnr=metrics.psnr_of_mse(float(se) / (3 * n), data_range=1.0), ssim=ssim,
                               flip=Value(float(fl / n))))
    return tuple(out)


REUSE_MAPS = True
"""Whether `score_frame` reuses SSIM and FLIP maps across a frame's images (`metrics.score_maps_reusing`); the
results equal full scoring to rounding, and tests switch it off to check that."""


def _score_image(job: ScoreJob, real: np.ndarray, sq: np.ndarray, maps: metrics.Maps, interior: np.ndarray) -> Scored:
    """One synthesized display image against the truth display image (``sq``: its squared error per pixel;
    ``maps``: its SSIM and FLIP maps, from `metrics.score_maps_reusing`; ``interior``: the truth's geometry
    mask eroded by the SSIM window, `metrics.ssim_interior`)."""
    hit = job.hit
    fl, fmap, smap = maps.flip_mean, maps.flip, maps.ssim
    n_hit = int(np.count_nonzero(hit))
    flip_geometry = Value(float(fmap[hit].mean())) if n_hit else Value(None, "ground truth sees no geometry")
    total = float(sq.sum())
    # PSNRs from the squared errors already summed per pixel: metrics.psnr's, pooled over the three channels.
    score = FrameScore(psnr=_pooled(total, sq.size, "empty mask"), ssim=maps.ssim_mean, flip=fl,
                       psnr_geometry=_pooled(float(sq[hit].sum()), n_hit, "empty mask"),
                       ssim_geometry=metrics.ssim_over(maps.ssim_mean, smap, interior),
                       flip_geometry=flip_geometry, tear_coverage=metrics.tear_coverage(real, hit),
                       ms_synthesis=math.nan, ms_total=math.nan, pixels=int(hit.size), sq_error=total,
                       regions=_region_scores(sq, smap, fmap, job.regions))
    return Scored(score=score, error=fmap.astype(np.float32) if job.want_maps else None)


def _pixel_error(mask: np.ndarray, sq: np.ndarray, sq_other: np.ndarray) -> PixelError:
    """Both images' squared errors summed over ``mask``."""
    idx = np.flatnonzero(mask)  # gathered once for both sums: the values (and sums) of boolean indexing
    return PixelError(pixels=int(idx.size), sq_error=float(sq.reshape(-1)[idx].sum()),
                      sq_error_other=float(sq_other.reshape(-1)[idx].sum()))


def score_frame(job: ScoreJob) -> FrameScores:
    """Every image of one frame scored (a worker's job; the bench times it as ``scoring_ms_per_frame``)."""
    errors: dict[int, np.ndarray] = {}  # images that are one array (identical views) share their errors
    for image in job.images:
        if id(image) not in errors:
            d = job.truth - image
            d *= d
            errors[id(image)] = metrics.channel_sum(d)
    sq = [errors[id(image)] for image in job.images]
    diffs = metrics.PairDiffs(job.images)  # the reuse plan's comparisons serve the pairs' too
    maps = metrics.score_maps_reusing(job.truth, job.images, data_range=1.0, reuse=REUSE_MAPS, diffs=diffs)
    interior = metrics.ssim_interior(job.hit)
    scored = [_score_image(job, real, e, m, interior) for real, e, m in zip(job.reals, sq, maps)]
    n = len(job.second)
    strategies = tuple(dataclasses.replace(sc, score=dataclasses.replace(
        sc.score, second_node=None if m is None else _pixel_error(m, sq[j], sq[n])))
        for j, (sc, m) in enumerate(zip(scored[:n], job.second)))
    pairs = tuple(_pixel_error(diffs(i, j), sq[i], sq[j]) for i, j in itertools.combinations(range(n), 2))
    return FrameScores(strategies=strategies, reference=scored[n], pairs=pairs)


def _warm_up() -> None:
    """A scoring worker's first job: import the scorer and load its compiled loops (`harness.score.filters`), so the
    processes start while the run still reads its nodes on one core, not once the GPU waits for them."""
    rng = np.random.default_rng(0)
    truth = rng.random((metrics.SSIM_WIN + 1, metrics.SSIM_WIN + 2, 3))
    metrics.score_maps_reusing(truth, [truth, 0.5 * truth], data_range=1.0)


def _score_handed(job: ScoreJob, arrays: SharedArrays) -> FrameScores:
    """`score_frame` in a worker, of a job whose truth and images came through shared memory (`_stripped`)."""
    truth, *images = arrays.arrays()
    return score_frame(dataclasses.replace(job, truth=truth, images=tuple(images)))


def _stripped(job: ScoreJob) -> ScoreJob:
    """``job`` without its truth and images: they travel in shared memory (`harness.evaluate.handoff`), the rest pickled."""
    return dataclasses.replace(job, truth=np.empty((0, 0, 3)), images=())


class _Scorer:
    """Scores frames in submission order: in-process, or in tied worker processes while the GPU goes on (started,
    and warmed up, when made: make it before the run's first phase)."""

    def __init__(self, workers: int) -> None:
        self._workers = workers
        self._pool = tied_pool(workers) if workers else None
        # One job per worker spawns every process now (a spawn pool starts one per job waiting).
        self._warming = [self._pool.submit(_warm_up) for _ in range(workers)] if workers else []
        # A block per job in flight: `_collect` lets at most 2 per worker wait, and one more is being queued.
        self._handoff = Handoff(2 * workers + 1) if workers else None
        self._pending: deque[tuple[Future, int]] = deque()
        self._scored: list[FrameScores] = []

    def __enter__(self) -> "_Scorer":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is not None and self._pool is not None:  # failed or interrupted: nothing more to score
            self._pool.kill()
        self.close()

    def close(self) -> None:
        """End the worker processes and free the shared blocks (idempotent); what was scored stays in `finish`'s
        result."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._handoff.close()

    def submit(self, job: ScoreJob) -> None:
        """Score ``job`` now, or queue it for the workers."""
        if self._pool is None:
            self._scored.append(score_frame(job))
            return
        slot, arrays = self._handoff.put((job.truth, *job.images))
        self._pending.append((self._pool.submit(_score_handed, _stripped(job), arrays), slot))
        self._collect(block=False)

    def finish(self) -> tuple[FrameScores, ...]:
        """Every submitted frame's scores, in frame order, once all are done."""
        self._collect(block=True)
        for f in self._warming:
            f.result()  # a worker that could not even warm up raises here, with its traceback
        return tuple(self._scored)

    def _collect(self, *, block: bool) -> None:
        # The GPU may run at most two frames per worker ahead, so queued images do not pile up in memory.
        while self._pending and (block or self._pending[0][0].done() or len(self._pending) > 2 * self._workers):
            future, slot = self._pending.popleft()
            self._scored.append(future.result())
            self._handoff.release(slot)


def _git_commit() -> str | None:
    """The checkout's HEAD commit; None outside a git checkout."""
    try:
        r = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                           timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() or None if r.returncode == 0 else None


def _node_summary(k: int, node: Node, mesh: Mesh, syn: Synthesizer) -> NodeSummary:
    """Triangle quality seen from the node centre, face by face (paper Figure 11)."""
    quality = np.full((6, node.size, node.size), np.nan)
    for f in range(6):
        if node.faces[f]:
            v = syn.render_node(k, face_camera(node.center, f, node.size))
            quality[f] = np.where(v.coverage == COVERAGE_REAL, v.quality, np.nan)
    color = np.stack([metrics.to_display(node.color[f]) for f in range(6)])
    st = mesh.stats
    return NodeSummary(index=k, center=tuple(float(x) for x in node.center), triangles=st.triangles,
                       tear_triangles=st.tear_triangles, error_px_max=float(st.measured_max),
                       faces=tuple(bool(f) for f in node.faces), wireframe=face_wireframe(mesh, node.size),
                       seconds=float(st.seconds), quality_image=unfold(quality),
                       color_image=np.nan_to_num(unfold(color)))


def _nodes_and_meshes(run: _Run) -> tuple[list[Node], list[Mesh]]:
    """Each node rendered (only the faces the path can see) or taken from the cache, triangulated once."""
    faces = needed_faces(run.spec, run.path, variant=run.variant)
    nodes = [render_node(run.spec, k, faces=f, variant=run.variant, cache=run.cache)
             for k, f in enumerate(run.bar(faces, "nodes", "node"))]
    c = run.config
    if c.error_space == "node":
        bounds = (c.max_error,) * len(nodes)
    else:  # every node a view may draw: as many as the run's strategies draw (smooth_knn: k - 1)
        per_view = max([c.options.nodes_per_view] + [get_strategy(s).node_count(c.options) for s in c.strategies])
        bounds = node_error_bounds(nodes, run.path.cameras(), view_error_px=c.max_error, nodes_per_view=per_view)
    return nodes, [cached_triangulate(n, method=c.method, max_error=e, cache=run.cache) for n, e in zip(nodes, bounds)]


@dataclass(frozen=True, eq=False)
class _Gpu:
    """What synthesizes a run's frames: the nodes, the strategies' synthesizer and the reference's."""

    nodes: tuple[Node, ...]
    """Every node of the scene (their depth maps classify each frame's regions)."""
    syn: Synthesizer
    """Synthesizes the strategies (``RunConfig.options``)."""
    reference: Synthesizer
    """Times the reference alone (`_time_frames`): the same options with one node per view. The scoring phase
    takes the reference's views from ``syn``'s rasterization (`Synthesizer.render_frame`), which equal its."""
    digests: tuple[str, ...]
    """Each node's content digest (`harness.render.cache.node_digest`), which keys its frames' cached regions."""


def _second(view: View) -> np.ndarray | None:
    """Where a node other than the nearest supplied colour to ``view``; None if it drew one node."""
    return np.any(view.contributions[..., 1:] > 0, axis=-1) if len(view.nodes) > 1 else None


def _frame_regions(run: _Run, gpu: _Gpu, camera: Camera, truth: Frame, used: tuple[int, ...]) -> Regions:
    """The frame's regions with the nodes ``used``: from the render cache, else classified and stored there."""
    key = cache_key(**cache_parts(truth_slot(run.spec, camera, variant=run.variant).key,
                                  [gpu.digests[k] for k in used]))
    expect = Expect("regions", (camera.height, camera.width), channels=CACHE_CHANNELS, check=channels_defect)
    entry = run.cache.get(key, expect=expect)
    if entry is not None:
        return from_channels(entry[1])
    regions = classify(truth.depth, truth.hit, truth.normal, camera=camera, nodes=[gpu.nodes[k] for k in used])
    run.cache.put(key, expect.header(), to_channels(regions))
    return regions


def _single_node_tears(gpu: _Gpu, camera: Camera, truth: Frame, frame: FrameViews) -> tuple[Value, ...]:
    """Each node's tear coverage when it alone draws the frame (`Synthesizer.render_node`, no gap fill): from
    the frame's own rasterization where it drew the node (`FrameViews.real`: the same pixels exactly), else
    drawn alone."""
    def real(k: int) -> np.ndarray:
        mask = frame.real[k]
        return gpu.syn.render_node(k, camera).coverage == COVERAGE_REAL if mask is None else mask

    return tuple(metrics.tear_coverage(real(k), truth.hit) for k in range(len(gpu.nodes)))


def _display_images(views) -> tuple[np.ndarray, ...]:
    """Each view's display image (`metrics.to_display`), converted only where its colour differs from the first
    view's (`ibr.display.display_values_reusing`); a view of identical colour shares the first's array, which the
    scorer then scores once."""
    first = metrics.to_display(views[0].color)
    return (first,) + tuple(display_values_reusing(v.color, views[0].color, first) for v in views[1:])


def frame_nodes(views) -> tuple[int, ...]:
    """The nodes some view of a frame drew, ascending: those its regions are classified with."""
    return tuple(sorted(set().union(*(v.nodes for v in views))))


def score_job(truth: Frame, views, reference: View, regions: Regions, *, want_maps: bool) -> ScoreJob:
    """The `ScoreJob` of a frame: its truth, each strategy's view (in strategy order), the reference's view and
    the frame's regions (`harness.score.regions.classify` with `frame_nodes`)."""
    views = tuple(views)
    return ScoreJob(truth=metrics.to_display(truth.color), hit=truth.hit, images=_display_images(views + (reference,)),
                    reals=tuple(~v.tear & ~v.background for v in views + (reference,)),
                    second=tuple(_second(v) for v in views), regions=regions, want_maps=want_maps)


def _synthesize_frame(run: _Run, gpu: _Gpu, camera: Camera, want_maps: bool) -> FrameSynthesis:
    """``camera``'s ground truth and regions, its synthesis by every strategy and the reference, and each
    node's tears alone."""
    truth = run.truth(camera)
    # Every node rasterized once for all strategies and the reference (their views equal
    # `Synthesizer.render`'s, and the reference synthesizer's); the timing phase (`_time_frames`) renders
    # each alone, as the paper's frame rates count.
    frame = gpu.syn.render_frame(camera, run.config.strategies, nearest=REFERENCE_STRATEGY, real=True)
    views = frame.views
    used = frame_nodes(views)
    job = score_job(truth, views, frame.nearest, _frame_regions(run, gpu, camera, truth, used), want_maps=want_maps)
    return FrameSynthesis(job=job, views=views, nodes=used,
                          single_node_tears=_single_node_tears(gpu, camera, truth, frame),
                          render_ms=float(truth.meta.get("render_seconds", float("nan"))) * 1e3, truth=truth)


def _strip(frame: int, synthesis: FrameSynthesis, scored: FrameScores, strategies: tuple[str, ...],
           reason: str) -> Strip:
    """The picture strip of ``frame``, pictured for ``reason``."""
    images = zip(strategies, synthesis.job.images, scored.strategies, synthesis.views)
    return Strip(frame=frame, truth=synthesis.job.truth, reason=reason, regions=synthesis.job.regions,
                 strategies=tuple(StrategyImages(name=s, image=image, error=sc.error, tear=v.tear,
                                                 contributions=v.contributions, nodes=v.nodes)
                                  for s, image, sc, v in images))


def _add_reason(reasons: dict[int, str], frame: int, why: str) -> None:
    reasons[frame] = f"{reasons[frame]}, {why}" if frame in reasons else why


def _fixed_strip_frames(n: int) -> dict[int, str]:
    """The first, middle and last frames of ``n``, each with why it is pictured."""
    reasons: dict[int, str] = {}
    for i, why in ((0, "first"), (n // 2, "middle"), (n - 1, "last")):
        _add_reason(reasons, i, why)
    return reasons


def _worst_frames(scored: tuple[FrameScores, ...]) -> list[int]:
    """The ``len(WORST_REASONS)`` frames of lowest mean PSNR across strategies, worst first (undefined PSNRs skipped)."""
    means = {i: np.mean(v) for i, f in enumerate(scored)
             if (v := [sc.score.psnr.value for sc in f.strategies if sc.score.psnr.value is not None])}
    return sorted(means, key=lambda i: (means[i], i))[:len(WORST_REASONS)]


def _synthesize_and_score(run: _Run, gpu: _Gpu, cams: list[Camera], scorer: _Scorer) -> Synthesis:
    """Every frame synthesized on the GPU and scored against its ground truth (by ``scorer``), in frame order."""
    reasons = _fixed_strip_frames(len(cams))
    kept: dict[int, FrameSynthesis] = {}
    singles, render_ms, used = [], [], []
    for i, cam in enumerate(run.bar(cams, f"{run.spec.name}/{run.path.name}", "frame")):
        frame = _synthesize_frame(run, gpu, cam, want_maps=i in reasons)
        scorer.submit(frame.job)
        if run.images is not None:  # --save-images (harness.outputs.images)
            run.images.write(i, frame)
        singles.append(frame.single_node_tears)
        render_ms.append(frame.render_ms)
        used.append(frame.nodes)
        if i in reasons:
            kept[i] = frame
    scored = scorer.finish()
    return Synthesis(scored=scored, single_node_tears=tuple(zip(*singles)), render_ms=tuple(render_ms),
                     frame_nodes=tuple(used),
                     strips={i: _strip(i, kept[i], scored[i], run.config.strategies, why) for i, why in reasons.items()})


def _strips(run: _Run, gpu: _Gpu, cams: list[Camera], synthesis: Synthesis) -> tuple[Strip, ...]:
    """The first, middle and last frames' strips and the worst frames', in frame order.

    The worst are known only once every frame is scored, so they are synthesized (deterministically)
    and scored again here, rather than keeping every frame's images in memory until then.
    """
    strips = dict(synthesis.strips)
    for i, why in zip(_worst_frames(synthesis.scored), WORST_REASONS):
        if i in strips:
            strips[i] = dataclasses.replace(strips[i], reason=f"{strips[i].reason}, {why}")
            continue
        frame = _synthesize_frame(run, gpu, cams[i], want_maps=True)
        strips[i] = _strip(i, frame, score_frame(frame.job), run.config.strategies, why)
    return tuple(strips[i] for i in sorted(strips))


def _time_frames(run: _Run, gpu: _Gpu, cams: list[Camera]) -> np.ndarray:
    """Synthesis and total milliseconds, (frames, strategies + reference, 2): NaN off the evenly spaced
    timed frames."""
    # Timed apart, once the scoring processes are done, so they do not steal the cores;
    # strategies interleave frame by frame so their ratios hold on a noisy machine. Each strategy is
    # rendered alone (`render`: its own rasterization, not the scoring phase's shared one), so its
    # time is a whole frame's, as the paper's frame rates are.
    renders = [(gpu.syn, s) for s in run.config.strategies] + [(gpu.reference, REFERENCE_STRATEGY)]
    ms = np.full((len(cams), len(renders), 2), np.nan)
    stride = -(-len(cams) // run.config.timed_frames)
    for i in run.bar(range(0, len(cams), stride), "timing", "frame"):
        for j, (syn, s) in enumerate(renders):
            v = syn.render(cams[i], s)
            ms[i, j] = v.seconds_synthesis * 1e3, v.seconds_total * 1e3
    return ms


def noise_frame_indices(frames: int, count: int) -> list[int]:
    """The frames of ``frames`` that the noise floor renders a second time: ``count`` evenly spaced ones
    (fewer where they round to the same frame)."""
    return sorted(set(np.linspace(0, frames - 1, min(count, frames)).round().astype(int).tolist()))


def _render_truths(run: _Run, cams: list[Camera]) -> None:
    """Every ground-truth frame the run reads and the cache lacks, the noise floor's second seeds beside their
    frames, rendered into the cache before anything else of the run works.

    One pass of Mitsuba over the path, with no synthesis or scoring beside it: each frame's render time
    (`harness.render.mitsuba.render_truth`'s ``render_seconds``) is then Mitsuba's alone, as the bench measures it.
    Without a cache folder nothing is kept, and each frame is rendered where it is read.
    """
    if run.cache.root is None:
        return
    noise = set(noise_frame_indices(len(cams), run.config.noise_frames))
    seeds = [(cam, seed) for i, cam in enumerate(cams)
             for seed in ((None, run.spec.render.seed + 1) if i in noise else (None,))]
    # Presence only: reading each entry here would read every entry twice; `render_truth` checks it when read.
    missing = [(cam, seed) for cam, seed in seeds
               if not run.cache.holds(truth_slot(run.spec, cam, variant=run.variant, seed=seed).key)]
    for cam, seed in run.bar(missing, "truth frames", "frame"):
        run.truth(cam, seed)


def _noise_floor(run: _Run, cams: list[Camera]) -> NoiseFloor:
    """Ground truth against a second render with another seed, on evenly spaced frames."""
    picks = noise_frame_indices(len(cams), run.config.noise_frames)
    psnr, ssim, flip = [], [], []
    sq_error, values = 0.0, 0
    for i in run.bar(picks, "noise floor", "frame"):
        a = metrics.to_display(run.truth(cams[i]).color)
        b = metrics.to_display(run.truth(cams[i], seed=run.spec.render.seed + 1).color)
        psnr.append(metrics.psnr(a, b, data_range=1.0).value)
        ssim.append(metrics.ssim(a, b, data_range=1.0).value)
        flip.append(metrics.flip(a, b)[0].value)
        sq_error, values = sq_error + float(np.sum((a - b) ** 2, dtype=np.float64)), values + a.size
    mse = sq_error / values
    return NoiseFloor(psnr=mean_ci(psnr), ssim=mean_ci(ssim, bounds=METRIC_BOUNDS["ssim"]),
                      flip=mean_ci(flip, bounds=METRIC_BOUNDS["flip"]), frames=tuple(int(i) for i in picks),
                      psnr_pooled=metrics.psnr_of_mse(mse, data_range=1.0), mse_pooled=mse)


def _pooled(sq_error: float, pixels: int, empty: str) -> Value:
    """PSNR of a squared error summed over ``pixels`` pixels of three channels; None with ``empty`` if none."""
    return metrics.psnr_of_mse(sq_error / (3 * pixels), data_range=1.0) if pixels else Value(None, empty)


def _region_result(k: int, frames: tuple[FrameScore, ...]) -> RegionResult:
    """Region ``REGIONS[k]`` of a strategy over the path."""
    rs = [f.regions[k] for f in frames]
    n, se = sum(r.pixels for r in rs), sum(r.sq_error for r in rs)
    ci = lambda attr: mean_ci([getattr(r, attr).value for r in rs], bounds=METRIC_BOUNDS[attr])
    return RegionResult(name=REGIONS[k], fraction=float(np.mean([r.pixels / f.pixels for r, f in zip(rs, frames)])),
                        frames=sum(r.pixels > 0 for r in rs), psnr=ci("psnr"),
                        psnr_pooled=_pooled(se, n, "region empty on every frame"), ssim=ci("ssim"), flip=ci("flip"),
                        pixels=n, mse=se / (3 * n) if n else None)


def _budget(frames: tuple[FrameScore, ...], regions: tuple[RegionResult, ...], noise_mse: float | None) -> Budget:
    """Each region's share of the squared error and the pooled PSNR with that region at the noise floor."""
    total, values = sum(f.sq_error for f in frames), 3 * sum(f.pixels for f in frames)
    pooled = metrics.psnr_of_mse(total / values, data_range=1.0)

    def share(r: RegionResult) -> BudgetShare:
        se = 0.0 if r.mse is None else r.mse * 3 * r.pixels
        if r.mse is None or noise_mse is None:
            fixed = Value(None, "region empty on every frame" if r.mse is None else "no noise floor measured")
        else:  # a region already below the floor keeps its own error
            fixed = metrics.psnr_of_mse((total - se + min(r.mse, noise_mse) * 3 * r.pixels) / values, data_range=1.0)
        gain = fixed.value - pooled.value if fixed.value is not None and pooled.value is not None else None
        return BudgetShare(region=r.name, share=se / total if total > 0 else None, psnr_if_at_floor=fixed,
                           gain_db=gain)

    by_name = {r.name: r for r in regions}
    return Budget(psnr_pooled=pooled, noise_mse=noise_mse, classes=tuple(share(by_name[c]) for c in CLASSES),
                  split=tuple(share(by_name[c]) for c in SPLIT))


def _second_node(frames: tuple[FrameScore, ...]) -> SecondNode | None:
    """Pooled PSNR with the strategy and with the nearest node alone where a second node coloured."""
    errs = [f.second_node for f in frames if f.second_node is not None]
    if not errs:
        return None
    n = sum(e.pixels for e in errs)
    why = "no node other than the nearest supplied colour on any frame"
    return SecondNode(fraction=n / sum(f.pixels for f in frames),
                      psnr_strategy=_pooled(sum(e.sq_error for e in errs), n, why),
                      psnr_nearest_alone=_pooled(sum(e.sq_error_other for e in errs), n, why))


def _strategy_result(name: str, source: str, frames: tuple[FrameScore, ...], noise_mse: float | None) -> StrategyResult:
    """``name``'s frames, their means with 95% intervals, and its pooled, per-region and budget scores."""
    def ci(attr: str) -> Estimate:
        return mean_ci([getattr(f, attr).value for f in frames], bounds=METRIC_BOUNDS[attr])

    regions = tuple(_region_result(k, frames) for k in range(len(REGIONS)))
    return StrategyResult(name=name, source=source, frames=frames, psnr=ci("psnr"), ssim=ci("ssim"),
                          flip=ci("flip"), tear_coverage=ci("tear_coverage"),
                          ms_per_frame=mean_ci([f.ms_total for f in frames], bounds=METRIC_BOUNDS["ms"]),
                          ms_synthesis=mean_ci([f.ms_synthesis for f in frames], bounds=METRIC_BOUNDS["ms"]),
                          psnr_pooled=_pooled(sum(f.sq_error for f in frames), sum(f.pixels for f in frames),
                                              "no frames"),
                          regions=regions, budget=_budget(frames, regions, noise_mse), second_node=_second_node(frames))


def _strategy_results(strategies: tuple[str, ...], scored: tuple[FrameScores, ...], ms: np.ndarray,
                      noise_mse: float | None) -> tuple[StrategyResult, ...]:
    """Each strategy's result, then the reference's, from the per-frame scores and `_time_frames`'s times."""
    def timed(j: int) -> tuple[FrameScore, ...]:
        return tuple(dataclasses.replace((f.strategies[j] if j < len(strategies) else f.reference).score,
                                         ms_synthesis=float(t[j, 0]), ms_total=float(t[j, 1]))
                     for f, t in zip(scored, ms))

    rows = [(s, SOURCES[s]) for s in strategies] + [(REFERENCE, REFERENCE_SOURCE)]
    return tuple(_strategy_result(name, source, timed(j), noise_mse) for j, (name, source) in enumerate(rows))


def _comparisons(results: tuple[StrategyResult, ...], *, margin: float) -> tuple[Comparison, ...]:
    """Paired PSNR differences between every two strategies, in report order (ties within ``margin`` dB)."""
    def psnr(r: StrategyResult) -> list:
        return [f.psnr.value for f in r.frames]

    return tuple(paired(a.name, psnr(a), b.name, psnr(b), margin=margin) for a, b in itertools.combinations(results, 2))


def _pixel_comparisons(strategies: tuple[str, ...], scored: tuple[FrameScores, ...]) -> tuple[PixelComparison, ...]:
    """For every two strategies (`_comparisons` order): where their images differ, and the PSNR difference there."""
    total = sum(f.reference.score.pixels for f in scored)
    out = []
    for k, (a, b) in enumerate(itertools.combinations(strategies, 2)):
        n = sum(f.pairs[k].pixels for f in scored)
        why = "the two images are identical on every pixel"
        pa = _pooled(sum(f.pairs[k].sq_error for f in scored), n, why)
        pb = _pooled(sum(f.pairs[k].sq_error_other for f in scored), n, why)
        diff = Value(pa.value - pb.value) if pa.value is not None and pb.value is not None \
            else Value(None, pa.reason or pb.reason)
        out.append(PixelComparison(a=a, b=b, differing_fraction=n / total, psnr_diff_differing=diff))
    return tuple(out)


def _provenance(run: _Run) -> Provenance:
    """Settings and versions of ``run``, stamped now."""
    r, c = run.spec.render, run.config
    return Provenance(scene_hash=scene_hash(run.spec), variant=run.variant, gl_renderer=renderer_name(), spp=r.spp,
                      face_resolution=r.face_resolution, resolution=run.path.resolution,
                      triangulation=triangulation_label(c.method, c.max_error, c.error_space), package_version=harness.__version__,
                      git_commit=_git_commit(),
                      created=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))


def triangulation_label(method: str, max_error: float, error_space: str) -> str:
    """Provenance's ``triangulation``: e.g. ``bottomup 0.5 px`` (node space, as baselines have it) or
    ``bottomup 0.5 view px`` (path space)."""
    return f"{method} {max_error:g} {'px' if error_space == 'node' else 'view px'}"


def evaluate(spec: SceneSpec, path: PathSpec, *, config: RunConfig = RunConfig(), variant: str,
             cache: Cache, progress: bool | None = None, images: ImageWriter | None = None) -> RunResult:
    """Render, synthesize and score ``path`` of ``spec`` with every strategy of ``config``.

    Parameters
    ----------
    spec, path : SceneSpec, PathSpec
        The scene and one of its paths.
    config : RunConfig
        Strategies, triangulation and merge settings.
    variant : str
        Mitsuba variant (`harness.render.variant.resolve_variant`).
    cache : Cache
        Render cache.
    progress : bool or None
        Progress bars (None: only on a terminal).
    images : ImageWriter or None
        Writes every frame's truth, syntheses, error and region maps (`harness.outputs.images`); None: no files.
    """
    run = _Run(spec=spec, path=path, config=config, variant=variant, cache=cache,
               quiet=None if progress is None else not progress, images=images)
    with _Scorer(config.workers) as scorer:
        nodes, meshes = _nodes_and_meshes(run)
        cams = path.cameras()
        ctx = get_context()
        with Synthesizer(ctx, nodes, meshes, options=config.options) as syn, \
                Synthesizer(ctx, nodes, meshes, options=dataclasses.replace(config.options, nodes_per_view=1),
                            working_set=syn.working_set) as ref:
            gpu = _Gpu(nodes=tuple(nodes), syn=syn, reference=ref, digests=tuple(node_digest(n) for n in nodes))
            summaries = tuple(_node_summary(k, n, m, syn) for k, (n, m) in enumerate(zip(nodes, meshes)))
            _render_truths(run, cams)
            synthesis = _synthesize_and_score(run, gpu, cams, scorer)
            scorer.close()  # the timing pass wants the cores to itself
            strips = _strips(run, gpu, cams, synthesis)
            ms = _time_frames(run, gpu, cams)
            uploads = syn.uploads
    noise = _noise_floor(run, cams)
    *results, reference = _strategy_results(config.strategies, synthesis.scored, ms, noise.mse_pooled)
    results = tuple(results)
    return RunResult(scene=spec.name, path=path.name, frames=len(cams), provenance=_provenance(run),
                     strategies=results, comparisons=_comparisons(results, margin=config.equivalence_db), noise_floor=noise,
                     single_node_tears=synthesis.single_node_tears, single_node_nodes=tuple(range(len(nodes))),
                     render_ms_per_frame=mean_ci(list(synthesis.render_ms), bounds=METRIC_BOUNDS["ms"]), strips=strips,
                     nodes=summaries, uploads=uploads, reference=(reference,),
                     pixel_comparisons=_pixel_comparisons(config.strategies, synthesis.scored),
                     cameras=tuple(cams), frame_nodes=synthesis.frame_nodes)
