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
import subprocess
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context as mp_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

import harness
from harness import metrics
from harness.cache import Cache
from harness.errors import UserError
from harness.metrics import Value
from harness.results import (FrameScore, NodeSummary, NoiseFloor, Provenance, RunResult, StrategyImages,
                             StrategyResult, Strip)
from harness.spec import PathSpec, SceneSpec
from harness.stats import mean_ci, paired
from ibr.cubemap import face_camera
from ibr.merge import SOURCES, STRATEGIES, MergeOptions, Synthesizer
from ibr.node import Node
from ibr.reproject import COVERAGE_REAL, render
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


def _score(truth: np.ndarray, hit: np.ndarray, images: list[np.ndarray], reals: list[np.ndarray],
           want_maps: bool) -> list[tuple]:
    """Scores of each synthesized display image against the truth display image (a worker's job)."""
    out = []
    for img, real in zip(images, reals):
        fl, fmap = metrics.flip(truth, img)
        whole, geometry = metrics.ssim_means(truth, img, data_range=1.0, masks=(None, hit))
        out.append((metrics.psnr(truth, img, data_range=1.0), whole, fl,
                    metrics.psnr(truth, img, data_range=1.0, mask=hit), geometry,
                    Value(float(fmap[hit].mean())) if hit.any() else Value(None, "ground truth sees no geometry"),
                    metrics.tear_coverage(real, hit), fmap.astype(np.float32) if want_maps else None))
    return out


def _pair_metrics(a: np.ndarray, b: np.ndarray) -> tuple[Value, Value, Value]:
    return (metrics.psnr(a, b, data_range=1.0), metrics.ssim(a, b, data_range=1.0), metrics.flip(a, b)[0])


def _git_commit() -> str | None:
    try:
        r = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                           timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() or None if r.returncode == 0 else None


# The unfolded cube (paper Fig. 6): +Y above -Z, then +X +Z -X -Z, then -Y below -Z; every face
# keeps its own orientation, so neighbouring tiles meet along the cube edge they share.
_CROSS = {2: (0, 3), 0: (1, 0), 4: (1, 1), 1: (1, 2), 5: (1, 3), 3: (2, 3)}


def unfold(faces: np.ndarray) -> np.ndarray:
    """Six face images (6, s, s, ...) laid out as a cross (3s, 4s, ...), NaN outside the faces."""
    s = faces.shape[1]
    out = np.full((3 * s, 4 * s) + faces.shape[3:], np.nan, dtype=np.float64)
    for k, (r, c) in _CROSS.items():
        out[r * s:(r + 1) * s, c * s:(c + 1) * s] = faces[k]
    return out


def _node_summary(k: int, node: Node, mesh, syn: Synthesizer) -> NodeSummary:
    """Triangle quality seen from the node centre, face by face (paper Figure 11)."""
    (g,) = syn.working_set.acquire([k])
    quality = np.full((6, node.size, node.size), np.nan)
    for f in range(6):
        if node.faces[f]:
            v = render(g, face_camera(node.center, f, node.size))
            quality[f] = np.where(v.coverage == COVERAGE_REAL, v.quality, np.nan)
    color = np.stack([metrics.to_display(node.color[f]) for f in range(6)])
    st = mesh.stats
    return NodeSummary(k, tuple(float(x) for x in node.center), st.triangles, st.tear_triangles,
                       float(st.measured_max), float(st.seconds), unfold(quality), np.nan_to_num(unfold(color)))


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
    from harness.render import needed_faces, render_node, render_truth, scene_hash
    from ibr.gl import get_context, renderer_name

    quiet = None if progress is None else not progress
    faces = needed_faces(spec, path, variant=variant)
    nodes = [render_node(spec, k, faces=f, variant=variant, cache=cache)
             for k, f in enumerate(tqdm(faces, desc="nodes", unit="node", disable=quiet))]
    meshes = [triangulate(n, method=config.method, max_error=config.max_error) for n in nodes]
    cams = path.cameras()
    n_frames = len(cams)
    strip_frames = sorted({0, n_frames // 2, n_frames - 1})
    ctx = get_context()
    pool = ProcessPoolExecutor(config.workers, mp_context=mp_context("spawn")) if config.workers else None
    pending: deque = deque()
    scored: list[list[tuple]] = []
    timings = np.full((n_frames, len(config.strategies), 2), np.nan)
    single = np.zeros((len(nodes), n_frames), dtype=object)
    render_s: list[float] = []
    kept: dict[int, tuple] = {}

    def collect(block: bool) -> None:
        while pending and (block or pending[0].done() or len(pending) > 2 * max(config.workers, 1)):
            scored.append(pending.popleft().result())

    try:
        with Synthesizer(ctx, nodes, meshes, options=config.options) as syn:
            node_summaries = tuple(_node_summary(k, n, m, syn) for k, (n, m) in enumerate(zip(nodes, meshes)))
            for i, cam in enumerate(tqdm(cams, desc=f"{spec.name}/{path.name}", unit="frame", disable=quiet)):
                truth = render_truth(spec, cam, variant=variant, cache=cache)
                render_s.append(float(truth.meta.get("render_seconds", float("nan"))))
                t_disp = metrics.to_display(truth.color)
                images, reals, views = [], [], []
                for s in config.strategies:
                    v = syn.render(cam, s)
                    images.append(metrics.to_display(v.color))
                    reals.append(~v.tear & ~v.background)
                    views.append(v)
                for k in range(len(nodes)):
                    (g,) = syn.working_set.acquire([k])
                    nv = render(g, cam)
                    single[k, i] = metrics.tear_coverage(nv.coverage == COVERAGE_REAL, truth.hit)
                want = i in strip_frames
                if want:
                    kept[i] = (t_disp, images, views)
                args = (t_disp, truth.hit, images, reals, want)
                if pool is None:
                    scored.append(_score(*args))
                else:
                    pending.append(pool.submit(_score, *args))
                    collect(False)
            collect(True)
            # Timed apart, once the scoring processes are idle, so they do not steal the cores;
            # strategies interleave frame by frame so their ratios hold on a noisy machine.
            stride = -(-n_frames // config.timed_frames)
            for i in tqdm(range(0, n_frames, stride), desc="timing", unit="frame", disable=quiet):
                cam = cams[i]
                for j, s in enumerate(config.strategies):
                    v = syn.render(cam, s)
                    timings[i, j] = v.seconds_synthesis * 1e3, v.seconds_total * 1e3
            uploads = syn.uploads
        # Noise floor: the same frames again with another seed.
        picks = sorted(set(np.linspace(0, n_frames - 1, min(config.noise_frames, n_frames)).round().astype(int)))
        floor = []
        for i in tqdm(picks, desc="noise floor", unit="frame", disable=quiet):
            a = render_truth(spec, cams[i], variant=variant, cache=cache)
            b = render_truth(spec, cams[i], variant=variant, cache=cache, seed=spec.render.seed + 1)
            floor.append(_pair_metrics(metrics.to_display(a.color), metrics.to_display(b.color)))
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)

    results = []
    for j, s in enumerate(config.strategies):
        frames = tuple(FrameScore(*scored[i][j][:7], ms_synthesis=float(timings[i, j, 0]),
                                  ms_total=float(timings[i, j, 1])) for i in range(n_frames))
        col = lambda attr: [getattr(f, attr).value for f in frames]
        results.append(StrategyResult(s, SOURCES[s], frames, mean_ci(col("psnr")), mean_ci(col("ssim")),
                                      mean_ci(col("flip")), mean_ci(col("tear_coverage")),
                                      mean_ci([f.ms_total for f in frames]), mean_ci([f.ms_synthesis for f in frames])))
    comparisons = tuple(paired(a.name, [f.psnr.value for f in a.frames], b.name, [f.psnr.value for f in b.frames])
                        for x, a in enumerate(results) for b in results[x + 1:])
    strips = []
    for i in strip_frames:
        t_disp, images, views = kept[i]
        strips.append(Strip(i, t_disp, tuple(
            StrategyImages(s, images[j], scored[i][j][7], views[j].tear, views[j].contributions, views[j].nodes)
            for j, s in enumerate(config.strategies))))
    r = spec.render
    prov = Provenance(scene_hash(spec), variant, renderer_name(), r.spp, r.face_resolution, path.resolution,
                      f"{config.method} {config.max_error:g} px", harness.__version__, _git_commit(),
                      datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))
    noise = NoiseFloor(*(mean_ci([f[m].value for f in floor]) for m in range(3)), tuple(int(i) for i in picks))
    return RunResult(spec.name, path.name, n_frames, prov, tuple(results), comparisons, noise,
                     tuple(tuple(single[k]) for k in range(len(nodes))), tuple(range(len(nodes))),
                     mean_ci([x * 1e3 for x in render_s]), tuple(strips), node_summaries, uploads)


def with_settings(spec: SceneSpec, *, face_resolution: int | None = None, spp: int | None = None) -> SceneSpec:
    """The spec with its render settings overridden (None keeps the scene's own)."""
    r = spec.render
    for name, v in (("face resolution", face_resolution), ("spp", spp)):
        if v is not None and v < 1:
            raise UserError(f"{name} must be a positive integer, got {v}")
    return dataclasses.replace(spec, render=dataclasses.replace(
        r, face_resolution=face_resolution or r.face_resolution, spp=spp or r.spp))
