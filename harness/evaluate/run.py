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
import math
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

import harness
from harness.evaluate.aggregate import comparisons, pixel_comparisons, strategy_results
from harness.evaluate.config import (METRIC_BOUNDS, REFERENCE_STRATEGY, FrameWriter, RunConfig, time_estimate,
                                     triangulation_label)
from harness.evaluate.diagnostics import diagnose, frame_magnification
from harness.evaluate.error_bounds import node_error_bounds
from harness.evaluate.methods import MethodImages, read_display
from harness.evaluate.nodes import node_summary
from harness.evaluate.results import NoiseFloor, Provenance, RunResult, StrategyImages, Strip
from harness.evaluate.scoring import FrameSynthesis, Scorer, ScoredFrame, frame_nodes, score_frame, score_job
from harness.machine import cpu_name, git_commit
from harness.processes import safe_points
from harness.render.cache import Cache, Expect, cache_key, node_digest
from harness.render.meshes import cached_triangulate
from harness.render.mitsuba import Frame, render_node, render_truth, scene_hash, truth_slot
from harness.render.plan import RenderPlan, run_plan
from harness.render.shading import render_shading
from harness.scene.spec import PathSpec, SceneSpec
from harness.score import metrics
from harness.score.metrics import Value
from harness.score.regions import (CACHE_CHANNELS, CLASSES, REGIONS, Regions, cache_parts, channels_defect,
                                   classify, from_channels, to_channels)
from harness.score.stats import mean_ci
from ibr.camera import Camera
from ibr.gl import get_context, renderer_name
from ibr.merge import FrameViews, Synthesizer
from ibr.mesh import Mesh
from ibr.node import Node

WORST_REASONS = ("worst PSNR", "2nd-worst PSNR")
"""Labels of the frames pictured for the lowest mean PSNR across strategies (besides the first, middle and
last), worst first: one frame per label."""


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
    plan: RenderPlan
    """Every render the run needs (`harness.render.plan.run_plan`)."""
    quiet: bool | None
    """tqdm's ``disable``: None hides the progress bars only off a terminal."""
    images: FrameWriter | None = None
    """Writes every frame's images as it is synthesized (``--save-images``); None writes none."""
    methods: tuple[MethodImages, ...] = ()
    """Imported methods' images of the path (``ibr-harness score``), scored beside the strategies."""

    @property
    def names(self) -> tuple[str, ...]:
        """The strategies', then the imported methods', names: the scored images of a frame but the reference."""
        return tuple(self.config.strategies) + tuple(m.name for m in self.methods)

    def bar(self, items, desc: str, unit: str):
        """``items`` with this run's progress bar, each a safe point for a pending interrupt."""
        return safe_points(tqdm(items, desc=desc, unit=unit, disable=self.quiet))

    def truth(self, camera: Camera, seed: int | None = None) -> Frame:
        """The ground-truth frame of ``camera`` (``seed`` None: the scene's own)."""
        return render_truth(self.spec, camera, variant=self.variant, cache=self.cache, seed=seed)


@dataclass(frozen=True)
class Synthesis:
    """The synthesize-and-score phase over a whole path."""

    scored: tuple[ScoredFrame, ...]
    """Per frame, in frame order."""
    single_node_tears: tuple[tuple[Value, ...], ...]
    """Per node (outer), per frame (inner): that node's tear coverage alone."""
    render_ms: tuple[float, ...]
    """Mitsuba's time per ground-truth frame, milliseconds, in frame order."""
    frame_nodes: tuple[tuple[int, ...], ...]
    """Per frame, the nodes its strategies drew."""
    strips: dict[int, Strip]
    """Picture strips of the first, middle and last frames, by frame."""
    noise_regions: dict[int, Regions]
    """The regions of the noise floor's frames (`RenderPlan.noise_frames`), by frame: where its noise lies."""


def _nodes_and_meshes(run: _Run) -> tuple[list[Node], list[Mesh]]:
    """Each node rendered (only the faces the path can see) or taken from the cache, triangulated once."""
    nodes = [render_node(run.spec, k, faces=f, size=s, variant=run.variant, cache=run.cache)
             for k, (f, s) in enumerate(run.bar(list(zip(run.plan.faces, run.plan.face_sizes)), "nodes", "node"))]
    c = run.config
    if c.error_space == "node":
        bounds = (c.max_error,) * len(nodes)
    else:  # every node a view may draw: as many as the run's strategies draw (smooth_knn: k - 1)
        bounds = node_error_bounds(nodes, run.path.cameras(), view_error_px=c.max_error, nodes_per_view=c.nodes_drawn)
    return nodes, [cached_triangulate(n, method=c.method, max_error=e, cache=run.cache) for n, e in zip(nodes, bounds)]


@dataclass(frozen=True, eq=False)
class _NodeSynthesis:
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


def _frame_regions(run: _Run, gpu: _NodeSynthesis, camera: Camera, truth: Frame, used: tuple[int, ...]) -> Regions:
    """The frame's regions with the nodes ``used`` (from the render cache, else classified and stored there), and
    its view-dependent pixels (`harness.render.shading.render_shading`, cached on its own)."""
    key = cache_key(**cache_parts(truth_slot(run.spec, camera, variant=run.variant).key,
                                  [gpu.digests[k] for k in used]))
    expect = Expect("regions", (camera.height, camera.width), channels=CACHE_CHANNELS, check=channels_defect)
    entry = run.cache.get(key, expect=expect)
    if entry is not None:
        regions = from_channels(entry[1])
    else:
        regions = classify(truth.depth, truth.hit, truth.normal, camera=camera, nodes=[gpu.nodes[k] for k in used])
        run.cache.put(key, expect.header(), to_channels(regions))
    shading = render_shading(run.spec, camera, variant=run.variant, cache=run.cache)
    return dataclasses.replace(regions, view_dependent=shading & truth.hit)


def _single_node_tears(gpu: _NodeSynthesis, camera: Camera, truth: Frame, frame: FrameViews) -> tuple[Value, ...]:
    """Each node's tear coverage when it alone draws the frame (`Synthesizer.render_node`, no gap fill): from
    the frame's own rasterization where it drew the node (`FrameViews.real`: the same pixels exactly), else
    drawn alone (`Synthesizer.node_real`)."""
    def real(k: int) -> np.ndarray:
        mask = frame.real[k]
        return gpu.syn.node_real(k, camera) if mask is None else mask

    return tuple(metrics.tear_coverage(real(k), truth.hit) for k in range(len(gpu.nodes)))


def _synthesize_frame(run: _Run, gpu: _NodeSynthesis, index: int, camera: Camera, want_maps: bool) -> FrameSynthesis:
    """Frame ``index``'s (``camera``'s) ground truth and regions, its synthesis by every strategy and the reference,
    each imported method's image of it, and each node's tears alone."""
    truth = run.truth(camera)
    # Every node rasterized once for all strategies and the reference (their views equal
    # `Synthesizer.render`'s, and the reference synthesizer's); the timing phase (`_time_frames`) renders
    # each alone, as the paper's frame rates count.
    frame = gpu.syn.render_frame(camera, run.config.strategies, nearest=REFERENCE_STRATEGY, real=True)
    views = frame.views
    used = frame_nodes(views)
    imported = tuple(read_display(m, index, shape=(camera.height, camera.width)) for m in run.methods)
    job = score_job(truth, views, frame.nearest, _frame_regions(run, gpu, camera, truth, used), want_maps=want_maps,
                    imported=imported)
    return FrameSynthesis(job=job, views=views, nodes=used,
                          single_node_tears=_single_node_tears(gpu, camera, truth, frame),
                          render_ms=float(truth.meta.get("render_seconds", float("nan"))) * 1e3, truth=truth)


def _strip(frame: int, synthesis: FrameSynthesis, scored: ScoredFrame, names: tuple[str, ...],
           reason: str) -> Strip:
    """The picture strip of ``frame``, pictured for ``reason`` (``names``: the strategies', then the imported
    methods', which have no tears or node contributions to show)."""
    h, w = synthesis.job.hit.shape
    pictures = []
    for k, (s, image, sc) in enumerate(zip(names, synthesis.job.images, scored.strategies)):
        v = synthesis.views[k] if k < len(synthesis.views) else None
        pictures.append(StrategyImages(
            name=s, image=image, error=sc.error, tear=np.zeros((h, w), bool) if v is None else v.tear,
            contributions=np.zeros((h, w, 0), np.float32) if v is None else v.contributions,
            nodes=() if v is None else v.nodes))
    return Strip(frame=frame, truth=synthesis.job.truth, reason=reason, regions=synthesis.job.regions,
                 strategies=tuple(pictures))


def _add_reason(reasons: dict[int, str], frame: int, why: str) -> None:
    reasons[frame] = f"{reasons[frame]}, {why}" if frame in reasons else why


def _fixed_strip_frames(n: int) -> dict[int, str]:
    """The first, middle and last frames of ``n``, each with why it is pictured."""
    reasons: dict[int, str] = {}
    for i, why in ((0, "first"), (n // 2, "middle"), (n - 1, "last")):
        _add_reason(reasons, i, why)
    return reasons


def _worst_frames(scored: tuple[ScoredFrame, ...]) -> list[int]:
    """The ``len(WORST_REASONS)`` frames of lowest mean PSNR across strategies, worst first (undefined PSNRs skipped)."""
    means = {i: np.mean(v) for i, f in enumerate(scored)
             if (v := [sc.score.psnr.value for sc in f.strategies if sc.score.psnr.value is not None])}
    return sorted(means, key=lambda i: (means[i], i))[:len(WORST_REASONS)]


def _synthesize_and_score(run: _Run, gpu: _NodeSynthesis, cams: list[Camera], scorer: Scorer) -> Synthesis:
    """Every frame synthesized on the GPU and scored against its ground truth (by ``scorer``), in frame order."""
    reasons = _fixed_strip_frames(len(cams))
    kept: dict[int, FrameSynthesis] = {}
    noise_regions: dict[int, Regions] = {}
    singles, render_ms, used = [], [], []
    for i, cam in enumerate(run.bar(cams, f"{run.spec.name}/{run.path.name}", "frame")):
        frame = _synthesize_frame(run, gpu, i, cam, want_maps=i in reasons)
        scorer.submit(frame.job)
        if run.images is not None:  # --save-images (harness.outputs.images)
            run.images.write(i, frame)
        singles.append(frame.single_node_tears)
        render_ms.append(frame.render_ms)
        used.append(frame.nodes)
        if i in reasons:
            kept[i] = frame
        if i in run.plan.noise_frames:
            noise_regions[i] = frame.job.regions
    scored = scorer.finish()
    return Synthesis(scored=scored, single_node_tears=tuple(zip(*singles)), render_ms=tuple(render_ms),
                     frame_nodes=tuple(used), noise_regions=noise_regions,
                     strips={i: _strip(i, kept[i], scored[i], run.names, why) for i, why in reasons.items()})


def _strips(run: _Run, gpu: _NodeSynthesis, cams: list[Camera], synthesis: Synthesis) -> tuple[Strip, ...]:
    """The first, middle and last frames' strips and the worst frames', in frame order.

    The worst are known only once every frame is scored, so they are synthesized (deterministically)
    and scored again here, rather than keeping every frame's images in memory until then.
    """
    strips = dict(synthesis.strips)
    for i, why in zip(_worst_frames(synthesis.scored), WORST_REASONS):
        if i in strips:
            strips[i] = dataclasses.replace(strips[i], reason=f"{strips[i].reason}, {why}")
            continue
        frame = _synthesize_frame(run, gpu, i, cams[i], want_maps=True)
        strips[i] = _strip(i, frame, score_frame(frame.job), run.names, why)
    return tuple(strips[i] for i in sorted(strips))


def _time_frames(run: _Run, gpu: _NodeSynthesis, cams: list[Camera]) -> np.ndarray:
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


def _render_truths(run: _Run) -> None:
    """Every ground-truth frame the run reads and the cache lacks, the noise floor's second seeds beside their
    frames, rendered into the cache before anything else of the run works.

    One pass of Mitsuba over the path, with no synthesis or scoring beside it: each frame's render time
    (`harness.render.mitsuba.render_truth`'s ``render_seconds``) is then Mitsuba's alone, as the bench measures it.
    Without a cache folder nothing is kept, and each frame is rendered where it is read.
    """
    if run.cache.root is None:
        return
    seeds = run.plan.truth_renders()
    # Presence only: reading each entry here would read every entry twice; `render_truth` checks it when read.
    missing = [(cam, seed) for cam, seed in seeds
               if not run.cache.holds(truth_slot(run.spec, cam, variant=run.variant, seed=seed).key)]
    for cam, seed in run.bar(missing, "truth frames", "frame"):
        run.truth(cam, seed)


def _noise_floor(run: _Run, cams: list[Camera], regions: dict[int, Regions]) -> NoiseFloor:
    """Ground truth against a second render with another seed, on evenly spaced frames, and the truth's
    noise variance per region of those frames (``regions``)."""
    picks = run.plan.noise_frames
    psnr, ssim, flip, per_frame = [], [], [], []
    sq_error = np.zeros(len(REGIONS))
    values = np.zeros(len(REGIONS), dtype=np.int64)
    for i in run.bar(picks, "noise floor", "frame"):
        a = metrics.display_floats(run.truth(cams[i]).color)
        b = metrics.display_floats(run.truth(cams[i], seed=run.plan.noise_seed).color)
        psnr.append(metrics.psnr(a, b, data_range=1.0).value)
        ssim.append(metrics.ssim(a, b, data_range=1.0).value)
        flip.append(metrics.flip(a, b)[0].value)
        sq = np.sum((a - b) ** 2, axis=-1, dtype=np.float64)
        per_frame.append(float(sq.mean()) / 6.0)  # half the per-value mean squared difference
        for k, name in enumerate(REGIONS):
            m = regions[i].mask(name)
            sq_error[k] += float(sq[m].sum())
            values[k] += 3 * int(m.sum())
    mse = float(np.sum(sq_error[:len(CLASSES)]) / np.sum(values[:len(CLASSES)]))
    spread = np.std(per_frame, ddof=1) / math.sqrt(len(per_frame)) if len(per_frame) > 1 else None
    return NoiseFloor(psnr=mean_ci(psnr), ssim=mean_ci(ssim, bounds=METRIC_BOUNDS["ssim"]),
                      flip=mean_ci(flip, bounds=METRIC_BOUNDS["flip"]), frames=tuple(int(i) for i in picks),
                      psnr_pooled=metrics.psnr_of_mse(mse, data_range=1.0), mse_pooled=mse,
                      region_variance=tuple(float(e / v / 2.0) if v else None for e, v in zip(sq_error, values)),
                      variance_se=None if spread is None else float(spread))


def _provenance(run: _Run) -> Provenance:
    """Settings and versions of ``run``, stamped now."""
    r, c = run.spec.render, run.config
    return Provenance(scene_hash=scene_hash(run.spec), variant=run.variant, gl_renderer=renderer_name(),
                      cpu=cpu_name(), spp=r.spp, face_resolution=max(run.plan.face_sizes),
                      node_face_resolutions=run.plan.face_sizes,
                      resolution=run.path.resolution,
                      triangulation=triangulation_label(c.method, c.max_error, c.error_space),
                      supersample=c.options.supersample, package_version=harness.__version__, git_commit=git_commit(),
                      created=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))


@dataclass(frozen=True)
class _Phases:
    """What the phases of `evaluate` measured, for `_result` to assemble."""

    synthesis: Synthesis
    """The synthesize-and-score phase."""
    strips: tuple[Strip, ...]
    """The picture strips, every scored image's."""
    ms: np.ndarray
    """The timing phase's milliseconds (`_time_frames`)."""
    noise: NoiseFloor
    """The truth's noise floor."""
    nodes: tuple
    """Each node's summary for the report (`harness.evaluate.nodes.node_summary`)."""
    uploads: int
    """Node uploads along the path (`ibr.merge.Synthesizer.uploads`)."""
    node_sizes: tuple[int, ...]
    """Each node's face size."""


def _result(run: _Run, p: _Phases, shown: tuple[str, ...]) -> RunResult:
    """The run's result from its phases, holding the strategies and methods named in ``shown``, and its diagnostics."""
    synthesis = p.synthesis
    *results, reference = strategy_results(run.config.strategies, synthesis.scored, p.ms, p.noise, methods=run.methods)
    results = tuple(r for r in results if r.name in shown)
    cams = run.plan.cameras
    result = RunResult(
        scene=run.spec.name, path=run.path.name, frames=len(cams), provenance=_provenance(run), strategies=results,
        comparisons=comparisons(results, margin=run.config.equivalence_db), noise_floor=p.noise,
        single_node_tears=synthesis.single_node_tears, single_node_nodes=tuple(range(len(p.node_sizes))),
        render_ms_per_frame=time_estimate(list(synthesis.render_ms)),
        strips=tuple(dataclasses.replace(st, strategies=tuple(i for i in st.strategies if i.name in shown))
                     for st in p.strips),
        nodes=p.nodes, uploads=p.uploads, reference=(reference,),
        pixel_comparisons=tuple(c for c in pixel_comparisons(run.names, synthesis.scored)
                                if c.a in shown and c.b in shown),
        cameras=tuple(cams), frame_nodes=synthesis.frame_nodes,
        magnification=tuple(frame_magnification(c, min(p.node_sizes[k] for k in used) if used else
                                                min(run.plan.face_sizes))
                            for c, used in zip(cams, synthesis.frame_nodes)))
    return dataclasses.replace(result, diagnostics=diagnose(result))


def evaluate(spec: SceneSpec, path: PathSpec, *, config: RunConfig = RunConfig(), variant: str,
             cache: Cache, progress: bool | None = None, images: FrameWriter | None = None,
             methods: tuple[MethodImages, ...] = (), show_strategies: bool = True) -> RunResult:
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
    images : FrameWriter or None
        Writes every frame's truth, syntheses, error and region maps (`harness.outputs.images`); None: no files.
    methods : tuple of MethodImages
        Imported methods' images of the path (`harness.evaluate.methods.find_images`), each scored beside the
        strategies as one of them (no tears, no timings).
    show_strategies : bool
        Whether the results hold the strategies (False: only ``methods``, which need at least one). They are
        synthesized either way: a frame's regions are classified with the nodes they draw, so a method's scores do
        not depend on this.
    """
    run = _Run(spec=spec, path=path, config=config, variant=variant, cache=cache,
               plan=run_plan(spec, path, noise_frames=config.noise_frames, nodes_per_view=config.nodes_drawn,
                             variant=variant, supersample=config.options.supersample),
               quiet=None if progress is None else not progress, images=images, methods=methods)
    with Scorer(config.workers) as scorer:
        nodes, meshes = _nodes_and_meshes(run)
        cams = list(run.plan.cameras)
        ctx = get_context()
        with Synthesizer(ctx, nodes, meshes, options=config.options) as syn, \
                Synthesizer(ctx, nodes, meshes, options=dataclasses.replace(config.options, nodes_per_view=1),
                            working_set=syn.working_set) as ref:
            gpu = _NodeSynthesis(nodes=tuple(nodes), syn=syn, reference=ref,
                                 digests=tuple(node_digest(n) for n in nodes))
            summaries = tuple(node_summary(k, n, m, syn) for k, (n, m) in enumerate(zip(nodes, meshes)))
            _render_truths(run)
            synthesis = _synthesize_and_score(run, gpu, cams, scorer)
            scorer.close()  # the timing pass wants the cores to itself
            strips = _strips(run, gpu, cams, synthesis)
            ms = _time_frames(run, gpu, cams)
            uploads = syn.uploads
    noise = _noise_floor(run, cams, synthesis.noise_regions)
    shown = run.names if show_strategies else tuple(m.name for m in methods)
    return _result(run, _Phases(synthesis=synthesis, strips=strips, ms=ms, noise=noise, nodes=summaries,
                                 uploads=uploads, node_sizes=tuple(n.size for n in nodes)), shown)
