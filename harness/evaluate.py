"""Score every strategy against ground truth along a path: the harness's main job.

The chain, once per run: render or take from the cache the nodes (only the faces the path can
see) and the ground-truth frames; triangulate each node once; synthesize every frame with every
strategy on the GPU; score each synthesis against its frame on display-referred images (in
worker processes, while the GPU goes on); render a second ground truth with another seed on a
subset of frames for the noise floor; aggregate with confidence intervals.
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
from pathlib import Path

import numpy as np
from tqdm import tqdm

import harness
from harness import metrics
from harness.cache import Cache
from harness.errors import UserError
from harness.metrics import Value
from harness.render import Frame, needed_faces, render_node, render_truth, scene_hash
from harness.results import (FrameScore, NodeSummary, NoiseFloor, Provenance, RunResult, StrategyImages,
                             StrategyResult, Strip)
from harness.spec import PathSpec, SceneSpec
from harness.stats import Comparison, Estimate, mean_ci, paired
from harness.workers import tied_pool
from ibr.camera import Camera
from ibr.cubemap import face_camera, unfold
from ibr.gl import get_context, renderer_name
from ibr.merge import SOURCES, STRATEGIES, MergeOptions, Synthesizer, View
from ibr.mesh import Mesh
from ibr.node import Node
from ibr.reproject import COVERAGE_REAL
from ibr.triangulate import METHODS, triangulate

REPO_ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class RunConfig:
    """What a run measures and how."""

    strategies: tuple[str, ...] = STRATEGIES
    """Strategies to score, in report order."""
    method: str = "bottomup"
    """Triangulation method (`ibr.triangulate.METHODS`)."""
    max_error: float = 0.5
    """Triangulation error bound, reprojection pixels."""
    options: MergeOptions = MergeOptions()
    """Merge parameters."""
    noise_frames: int = 12
    """Frames rendered a second time (another seed) for the noise floor."""
    workers: int = 1
    """Processes scoring frames while the GPU synthesizes the next ones (0: score in-process). One
    is fastest on 2 cores, where llvmpipe and FLIP each use both: warm stonehenge/paper took 121 s
    with 1, 132 s with 2."""
    timed_frames: int = 50
    """Frames (evenly spaced) timed again on an idle machine; the others' times are NaN."""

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
        if self.noise_frames < 1 or self.workers < 0 or self.timed_frames < 1:
            raise UserError("noise_frames and timed_frames must be >= 1 and workers >= 0")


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

    def bar(self, items, desc: str, unit: str) -> tqdm:
        """``items`` with this run's progress bar."""
        return tqdm(items, desc=desc, unit=unit, disable=self.quiet)

    def truth(self, camera: Camera, seed: int | None = None) -> Frame:
        """The ground-truth frame of ``camera`` (``seed`` None: the scene's own)."""
        return render_truth(self.spec, camera, variant=self.variant, cache=self.cache, seed=seed)


@dataclass(frozen=True)
class ScoreJob:
    """One frame's display images, sent to a scoring worker."""

    truth: np.ndarray
    """Ground truth, sRGB display values (H, W, 3)."""
    hit: np.ndarray
    """Where ground truth sees geometry, bool (H, W)."""
    images: tuple[np.ndarray, ...]
    """Each strategy's synthesis, sRGB display values (H, W, 3), in strategy order."""
    reals: tuple[np.ndarray, ...]
    """Each strategy's real-geometry mask (neither tear nor background), bool (H, W)."""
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
class FrameSynthesis:
    """One frame synthesized by every strategy and by each node alone."""

    job: ScoreJob
    """Its display images, to score."""
    views: tuple[View, ...]
    """Each strategy's merged view, in strategy order."""
    single_node_tears: tuple[Value, ...]
    """Each node's tear coverage when it alone draws the frame, in node order."""
    render_ms: float
    """Mitsuba's time to render the frame's ground truth, milliseconds (NaN if not recorded)."""


@dataclass(frozen=True)
class Synthesis:
    """The synthesize-and-score phase over a whole path."""

    scored: tuple[tuple[Scored, ...], ...]
    """Per frame (outer), per strategy (inner)."""
    single_node_tears: tuple[tuple[Value, ...], ...]
    """Per node (outer), per frame (inner): that node's tear coverage alone."""
    render_ms: tuple[float, ...]
    """Mitsuba's time per ground-truth frame, milliseconds, in frame order."""
    strips: tuple[Strip, ...]
    """Picture strips for the first, middle and last frames."""


def _score_image(truth: np.ndarray, hit: np.ndarray, image: np.ndarray, real: np.ndarray,
                 want_map: bool) -> Scored:
    """One synthesized display image against the truth display image."""
    fl, fmap = metrics.flip(truth, image)
    whole, geometry = metrics.ssim_means(truth, image, data_range=1.0, masks=(None, hit))
    flip_geometry = Value(float(fmap[hit].mean())) if hit.any() else Value(None, "ground truth sees no geometry")
    score = FrameScore(psnr=metrics.psnr(truth, image, data_range=1.0), ssim=whole, flip=fl,
                       psnr_geometry=metrics.psnr(truth, image, data_range=1.0, mask=hit), ssim_geometry=geometry,
                       flip_geometry=flip_geometry, tear_coverage=metrics.tear_coverage(real, hit),
                       ms_synthesis=math.nan, ms_total=math.nan)
    return Scored(score=score, error=fmap.astype(np.float32) if want_map else None)


def _score(job: ScoreJob) -> tuple[Scored, ...]:
    """Each strategy's scores on one frame, in strategy order (a worker's job)."""
    return tuple(_score_image(job.truth, job.hit, image, real, job.want_maps)
                 for image, real in zip(job.images, job.reals))


class _Scorer:
    """Scores frames in submission order: in-process, or in tied worker processes while the GPU goes on."""

    def __init__(self, workers: int) -> None:
        self._workers = workers
        self._pool = tied_pool(workers) if workers else None
        self._pending: deque[Future] = deque()
        self._scored: list[tuple[Scored, ...]] = []

    def __enter__(self) -> "_Scorer":
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)

    def submit(self, job: ScoreJob) -> None:
        """Score ``job`` now, or queue it for the workers."""
        if self._pool is None:
            self._scored.append(_score(job))
            return
        self._pending.append(self._pool.submit(_score, job))
        self._collect(block=False)

    def finish(self) -> tuple[tuple[Scored, ...], ...]:
        """Every submitted frame's scores, in frame order, once all are done."""
        self._collect(block=True)
        return tuple(self._scored)

    def _collect(self, *, block: bool) -> None:
        # The GPU may run at most two frames per worker ahead, so queued images do not pile up in memory.
        while self._pending and (block or self._pending[0].done() or len(self._pending) > 2 * self._workers):
            self._scored.append(self._pending.popleft().result())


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
                       seconds=float(st.seconds), quality_image=unfold(quality),
                       color_image=np.nan_to_num(unfold(color)))


def _nodes_and_meshes(run: _Run) -> tuple[list[Node], list[Mesh]]:
    """Each node rendered (only the faces the path can see) or taken from the cache, triangulated once."""
    faces = needed_faces(run.spec, run.path, variant=run.variant)
    nodes = [render_node(run.spec, k, faces=f, variant=run.variant, cache=run.cache)
             for k, f in enumerate(run.bar(faces, "nodes", "node"))]
    return nodes, [triangulate(n, method=run.config.method, max_error=run.config.max_error) for n in nodes]


def _synthesize_frame(run: _Run, syn: Synthesizer, camera: Camera, n_nodes: int, want_maps: bool) -> FrameSynthesis:
    """``camera``'s ground truth, its synthesis by every strategy, and each node's tears alone."""
    truth = run.truth(camera)
    views = tuple(syn.render(camera, s) for s in run.config.strategies)
    singles = tuple(metrics.tear_coverage(syn.render_node(k, camera).coverage == COVERAGE_REAL, truth.hit)
                    for k in range(n_nodes))
    job = ScoreJob(truth=metrics.to_display(truth.color), hit=truth.hit,
                   images=tuple(metrics.to_display(v.color) for v in views),
                   reals=tuple(~v.tear & ~v.background for v in views), want_maps=want_maps)
    return FrameSynthesis(job=job, views=views, single_node_tears=singles,
                          render_ms=float(truth.meta.get("render_seconds", float("nan"))) * 1e3)


def _strip(frame: int, synthesis: FrameSynthesis, scored: tuple[Scored, ...], strategies: tuple[str, ...]) -> Strip:
    """The picture strip of ``frame``."""
    images = zip(strategies, synthesis.job.images, scored, synthesis.views)
    return Strip(frame=frame, truth=synthesis.job.truth, strategies=tuple(
        StrategyImages(name=s, image=image, error=sc.error, tear=v.tear, contributions=v.contributions, nodes=v.nodes)
        for s, image, sc, v in images))


def _synthesize_and_score(run: _Run, syn: Synthesizer, cams: list[Camera], n_nodes: int) -> Synthesis:
    """Every frame synthesized on the GPU and scored against its ground truth, in frame order."""
    strip_frames = sorted({0, len(cams) // 2, len(cams) - 1})
    kept: dict[int, FrameSynthesis] = {}
    singles, render_ms = [], []
    with _Scorer(run.config.workers) as scorer:
        for i, cam in enumerate(run.bar(cams, f"{run.spec.name}/{run.path.name}", "frame")):
            frame = _synthesize_frame(run, syn, cam, n_nodes, want_maps=i in strip_frames)
            scorer.submit(frame.job)
            singles.append(frame.single_node_tears)
            render_ms.append(frame.render_ms)
            if i in strip_frames:
                kept[i] = frame
        scored = scorer.finish()
    return Synthesis(scored=scored, single_node_tears=tuple(zip(*singles)), render_ms=tuple(render_ms),
                     strips=tuple(_strip(i, kept[i], scored[i], run.config.strategies) for i in strip_frames))


def _time_frames(run: _Run, syn: Synthesizer, cams: list[Camera]) -> np.ndarray:
    """Synthesis and total milliseconds, (frames, strategies, 2): NaN off the evenly spaced timed frames."""
    # Timed apart, once the scoring processes are done, so they do not steal the cores;
    # strategies interleave frame by frame so their ratios hold on a noisy machine.
    strategies = run.config.strategies
    ms = np.full((len(cams), len(strategies), 2), np.nan)
    stride = -(-len(cams) // run.config.timed_frames)
    for i in run.bar(range(0, len(cams), stride), "timing", "frame"):
        for j, s in enumerate(strategies):
            v = syn.render(cams[i], s)
            ms[i, j] = v.seconds_synthesis * 1e3, v.seconds_total * 1e3
    return ms


def _noise_floor(run: _Run, cams: list[Camera]) -> NoiseFloor:
    """Ground truth against a second render with another seed, on evenly spaced frames."""
    n = len(cams)
    picks = sorted(set(np.linspace(0, n - 1, min(run.config.noise_frames, n)).round().astype(int)))
    psnr, ssim, flip = [], [], []
    for i in run.bar(picks, "noise floor", "frame"):
        a = metrics.to_display(run.truth(cams[i]).color)
        b = metrics.to_display(run.truth(cams[i], seed=run.spec.render.seed + 1).color)
        psnr.append(metrics.psnr(a, b, data_range=1.0).value)
        ssim.append(metrics.ssim(a, b, data_range=1.0).value)
        flip.append(metrics.flip(a, b)[0].value)
    return NoiseFloor(psnr=mean_ci(psnr), ssim=mean_ci(ssim), flip=mean_ci(flip), frames=tuple(int(i) for i in picks))


def _strategy_result(name: str, frames: tuple[FrameScore, ...]) -> StrategyResult:
    """``name``'s frames and their means with 95% intervals."""
    def ci(attr: str) -> Estimate:
        return mean_ci([getattr(f, attr).value for f in frames])

    return StrategyResult(name=name, source=SOURCES[name], frames=frames, psnr=ci("psnr"), ssim=ci("ssim"),
                          flip=ci("flip"), tear_coverage=ci("tear_coverage"),
                          ms_per_frame=mean_ci([f.ms_total for f in frames]),
                          ms_synthesis=mean_ci([f.ms_synthesis for f in frames]))


def _strategy_results(strategies: tuple[str, ...], scored: tuple[tuple[Scored, ...], ...],
                      ms: np.ndarray) -> tuple[StrategyResult, ...]:
    """Each strategy's result from the per-frame scores and the timings of `_time_frames`."""
    results = []
    for j, s in enumerate(strategies):
        frames = tuple(dataclasses.replace(frame[j].score, ms_synthesis=float(t[j, 0]), ms_total=float(t[j, 1]))
                       for frame, t in zip(scored, ms))
        results.append(_strategy_result(s, frames))
    return tuple(results)


def _comparisons(results: tuple[StrategyResult, ...]) -> tuple[Comparison, ...]:
    """Paired PSNR differences between every two strategies, in report order."""
    def psnr(r: StrategyResult) -> list:
        return [f.psnr.value for f in r.frames]

    return tuple(paired(a.name, psnr(a), b.name, psnr(b)) for a, b in itertools.combinations(results, 2))


def _provenance(run: _Run) -> Provenance:
    """Settings and versions of ``run``, stamped now."""
    r, c = run.spec.render, run.config
    return Provenance(scene_hash=scene_hash(run.spec), variant=run.variant, gl_renderer=renderer_name(), spp=r.spp,
                      face_resolution=r.face_resolution, resolution=run.path.resolution,
                      triangulation=f"{c.method} {c.max_error:g} px", package_version=harness.__version__,
                      git_commit=_git_commit(),
                      created=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))


def evaluate(spec: SceneSpec, path: PathSpec, *, config: RunConfig = RunConfig(), variant: str,
             cache: Cache, progress: bool | None = None) -> RunResult:
    """Render, synthesize and score ``path`` of ``spec`` with every strategy of ``config``.

    Parameters
    ----------
    spec, path : SceneSpec, PathSpec
        The scene and one of its paths.
    config : RunConfig
        Strategies, triangulation and merge settings.
    variant : str
        Mitsuba variant (`harness.variant.resolve_variant`).
    cache : Cache
        Render cache.
    progress : bool or None
        Progress bars (None: only on a terminal).
    """
    run = _Run(spec=spec, path=path, config=config, variant=variant, cache=cache,
               quiet=None if progress is None else not progress)
    nodes, meshes = _nodes_and_meshes(run)
    cams = path.cameras()
    with Synthesizer(get_context(), nodes, meshes, options=config.options) as syn:
        summaries = tuple(_node_summary(k, n, m, syn) for k, (n, m) in enumerate(zip(nodes, meshes)))
        synthesis = _synthesize_and_score(run, syn, cams, len(nodes))
        ms = _time_frames(run, syn, cams)
        uploads = syn.uploads
    noise = _noise_floor(run, cams)
    results = _strategy_results(config.strategies, synthesis.scored, ms)
    return RunResult(scene=spec.name, path=path.name, frames=len(cams), provenance=_provenance(run),
                     strategies=results, comparisons=_comparisons(results), noise_floor=noise,
                     single_node_tears=synthesis.single_node_tears, single_node_nodes=tuple(range(len(nodes))),
                     render_ms_per_frame=mean_ci(list(synthesis.render_ms)), strips=synthesis.strips,
                     nodes=summaries, uploads=uploads)
