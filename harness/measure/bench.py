"""``ibr-harness bench``: run time against error, synthesis against rendering, the paper's fps table.

One run measures, in one process and interleaved frame by frame (so ratios hold on a noisy
machine):

- every configuration of a sweep (cube face resolution x triangulation method and bound x nodes
  per view x strategy) on a subsample of the path's frames: mean PSNR, SSIM and FLIP against a
  ground truth that Mitsuba renders afresh for each frame, its time timed beside the syntheses;
- on each sweep frame, the paper configuration's images scored as ``ibr-harness run`` scores a frame
  (``scoring_ms_per_frame``), between the syntheses;
- the paper's four strategies over every frame of the path at the paper's sizes, for its fps table;
- one node's reprojection against the plain draw of its triangles (`harness.measure.raster_floor`, the paper's sizes
  in either mode: ``reprojection_vs_floor``);
- then, as subprocesses, ``ibr-harness run`` cold (a fresh empty cache) and warm (the same again) with each
  accuracy lever (`harness.measure.levers`): the full default run and its levers, or in ``--quick`` mode a tiny
  one and ``--quality best``.

`run_bench` returns a `BenchResult` and `bench_document` its bench.json; `harness.measure.bench_report` draws
the figures and writes bench.json and bench.html.
"""
from __future__ import annotations

import contextlib
import dataclasses
import datetime
import math
import os
import platform
import resource
import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from tqdm import tqdm

import harness
from harness.score import metrics
from harness.evaluate.error_bounds import node_error_bounds
from harness.render.cache import Cache
from harness.evaluate.config import DEFAULT_QUALITY
from harness.machine import cpu_name
from harness.measure.levers import (LEVERS, LEVERS_NOTE, SUPERSAMPLE_LEVER, Lever, LeverPoint, measure_levers,
                                    quality_lever)
from harness.measure.raster_floor import FloorTiming, measure_floor
from harness.scene.spec import SceneSpec, load_scene, with_settings
from ibr.merge import PAPER_STRATEGIES, STRATEGIES, Synthesizer
from ibr.options import MergeOptions
from ibr.strategies import PAPER_FPS, registered
from ibr.mesh import Mesh
from ibr.node import Node
from ibr.triangulation import triangulate

TARGETS = {"synthesis_vs_render": 100.0, "warm_run_s": 40.0, "cold_run_s": 120.0, "reprojection_vs_floor": 1.5}
"""Targets on the 2-core reference machine: synthesis >= 100x faster than Mitsuba; the default ``ibr-harness run``
within 40 s warm and 120 s cold (an empty render cache, Dr.Jit's and numba's kernels cached, as ``make demo`` from a fresh
clone); one node's reprojection within 1.5x the plain draw of its triangles (`harness.measure.raster_floor`). The first is a
floor, the others ceilings."""
BENCH_FORMAT = 1


@dataclass(frozen=True)
class Triangulation:
    """How each node is triangulated, at which cube face resolution."""

    face_resolution: int
    """Cube face size the nodes are rendered at."""
    method: str
    """Triangulation method (`ibr.triangulation.METHODS`)."""
    max_error: float
    """Error bound, reprojection pixels of ``error_space``."""
    error_space: str = "node"
    """Where ``max_error``'s pixels are (`harness.evaluate.config.ERROR_SPACES`): the node centre's, or the path's
    views' (turned into a bound per node by `harness.evaluate.error_bounds.node_error_bounds`)."""

    @property
    def label(self) -> str:
        """Short name, e.g. ``256 px bottomup 0.5`` (node space) or ``256 px bottomup 0.5 view`` (path space)."""
        bound = "" if self.method == "grid" else f" {self.max_error:g}"
        return f"{self.face_resolution} px {self.method}{bound}" + (" view" if self.error_space == "path" else "")


@dataclass(frozen=True)
class BenchPlan:
    """What one bench run measures."""

    path: str
    """The path whose frames are synthesized."""
    frame_step: int
    """Every ``frame_step``-th frame of the path enters the sweep (the fps table uses all)."""
    paper: Triangulation
    """The paper's sizes: 256 px faces and the bound that gives ~30K triangles for two nodes."""
    sweep: tuple[Triangulation, ...]
    """Further triangulations and face resolutions of the sweep."""
    spp: int | None
    """Override of the scene's samples per pixel (None: the scene's, at which its noise floor is measured)."""
    run_args: tuple[str, ...]
    """Extra arguments of the end-to-end ``ibr-harness run`` besides ``--path`` (``path``): none, the default run."""
    paper_note: str
    """Why ``paper`` is the triangulation it is."""
    levers: tuple[Lever, ...] = LEVERS
    """The levers table's rows (`harness.measure.levers`), the paper's configuration first."""


def full_plan() -> BenchPlan:
    """The full bench: the ``paper`` path, every 10th frame, 128/256/512 px faces (several minutes)."""
    # topdown 0.005 px comes nearest the paper's ~30K triangles for stonehenge's two nodes (bench.json's
    # paper_triangles counts them).
    paper = Triangulation(256, "topdown", 0.005)
    sweep = (Triangulation(256, "topdown", 0.05), Triangulation(256, "topdown", 0.5),
             Triangulation(256, "bottomup", 0.1), Triangulation(256, "bottomup", 0.5),
             Triangulation(256, "bottomup", 2.0), Triangulation(256, "bottomup", 0.5, "path"),
             Triangulation(256, "bottomup", 1.0, "path"), Triangulation(256, "grid", 0.5),
             Triangulation(128, "bottomup", 0.5), Triangulation(512, "bottomup", 0.5))
    return BenchPlan("paper", 10, paper, sweep, None, (),
                     "the bound that gives ~30K triangles for stonehenge's two nodes (the paper's size)")


def quick_plan() -> BenchPlan:
    """A smoke test (well under a minute): the ``short`` path at tiny sizes; of the levers, the paper's
    configuration and supersampling (the cheapest), the table's smoke test."""
    return BenchPlan("short", 2, Triangulation(64, "bottomup", 0.5),
                     (Triangulation(64, "topdown", 0.5), Triangulation(32, "bottomup", 0.5),
                      Triangulation(64, "bottomup", 0.5, "path")), 4,
                     ("--face-resolution", "32", "--spp", "4", "--workers", "0"),
                     "quick mode: small sizes, not the paper's", (LEVERS[0], SUPERSAMPLE_LEVER))


@dataclass(frozen=True)
class _Config:
    """One point of the sweep."""

    tri: Triangulation
    """Triangulation and face resolution."""
    nodes: int
    """Nodes per view."""
    strategy: str
    """Merge strategy."""


def _configs(plan: BenchPlan) -> list[_Config]:
    """Every registered strategy on the paper's triangulation; the rest of the sweep with the strategies
    marked ``Strategy.bench_sweep`` (the fastest paper strategy and its most elaborate blend)."""
    out = [_Config(plan.paper, 2, s) for s in STRATEGIES]
    out += [_Config(t, 2, s.name) for t in plan.sweep for s in registered() if s.bench_sweep]
    # One node per view: every strategy draws the same single node, so one of them stands for all.
    out += [_Config(t, 1, "mesh_layering") for t in (plan.paper,) + plan.sweep]
    return out


def pareto_front(cost, quality) -> np.ndarray:
    """Which points no other point dominates (cost no higher, quality no lower, one strictly better).

    Parameters
    ----------
    cost, quality : array_like, shape (n,)
        Lower cost is better, higher quality is better; a point with a NaN is never on the front
        and dominates nothing.

    Returns
    -------
    ndarray of bool, shape (n,)
    """
    c, q = np.asarray(cost, dtype=np.float64), np.asarray(quality, dtype=np.float64)
    if c.shape != q.shape or c.ndim != 1:
        raise ValueError(f"cost and quality must be 1-D and of one length, got {c.shape} and {q.shape}")
    ok = np.isfinite(c) & np.isfinite(q)
    front = ok.copy()
    for i in np.flatnonzero(ok):
        better = ok & (c <= c[i]) & (q >= q[i]) & ((c < c[i]) | (q > q[i]))
        front[i] = not better.any()
    return front


def _peak_rss() -> int:
    """Peak resident set size of this process so far, bytes (Linux reports KiB)."""
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def _mean(values) -> float | None:
    x = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(x)) if x else None


# ---- results -------------------------------------------------------------------------------

@dataclass(frozen=True)
class BenchPoint:
    """One configuration of the sweep: its sizes, its mean error and its time."""

    face_resolution: int
    """Cube face size of the nodes."""
    method: str
    """Triangulation method."""
    max_error_px: float | None
    """Error bound of the triangulation, reprojection pixels of ``error_space`` (None for ``grid``)."""
    label: str
    """Short name of the triangulation (`Triangulation.label`)."""
    nodes: int
    """Nodes per view."""
    strategy: str
    """Merge strategy."""
    triangles: int
    """Triangles of all nodes."""
    measured_max_px: float
    """Largest reprojection error the triangulation measured, node-centre pixels (in either space)."""
    psnr: float | None
    """Mean PSNR over the sweep frames, dB (None: undefined on every frame)."""
    ssim: float | None
    """Mean SSIM over the sweep frames."""
    flip: float | None
    """Mean FLIP over the sweep frames (lower is better)."""
    ms_per_frame: float
    """Median ms per frame, synthesis + readback."""
    ms_mean: float
    """Mean ms per frame, synthesis + readback."""
    ms_synthesis_only: float
    """Median ms per frame of the synthesis alone."""
    preprocess_s: float
    """Seconds to triangulate every node."""
    triangle_bytes: int
    """GPU bytes of the meshes: vertex position + colour (24 B), 3 int32 indices (12 B)."""
    texture_bytes: int
    """GPU bytes of the cube maps, RGBA float32 texels."""
    pareto: bool
    """On the front of ms per frame against PSNR."""
    pareto_ssim: bool
    """On the front of ms per frame against SSIM."""
    pareto_flip: bool
    """On the front of ms per frame against FLIP."""
    error_space: str = "node"
    """Where ``max_error_px``'s pixels are: ``node`` (the node centre's) or ``path`` (the path's views')."""


@dataclass(frozen=True)
class Headline:
    """The numbers bench exists for, against `TARGETS` and the paper."""

    synthesis_vs_render: float
    """Mitsuba's median ms per frame over the slowest paper-configuration strategy's."""
    synthesis_vs_render_strategy: str
    """That slowest strategy."""
    render_ms_per_frame: float
    """Mitsuba's median ms per frame."""
    synthesis_ms_per_frame: float
    """The slowest strategy's median ms per frame."""
    fps: dict[str, float]
    """Frames over total time per paper strategy, every frame of the path (as the paper counts)."""
    fps_of_median_frame: dict[str, float]
    """1 / median frame time per paper strategy."""
    paper_fps: dict[str, float]
    """The paper's fps (``Strategy.paper_fps``, `ibr.strategies.PAPER_FPS`)."""
    paper_triangles: int
    """Triangles of the paper configuration's nodes."""
    paper_triangulation: Triangulation
    """The paper configuration's triangulation."""
    warm_run_s: float
    """Wall time of ``ibr-harness run`` with a warm cache, s."""
    cold_run_s: float
    """Wall time of ``ibr-harness run`` with an empty cache, s."""
    reprojection_vs_floor: float
    """One node's reprojection over the plain draw of the same triangles, median times, readback included
    (`harness.measure.raster_floor.measure_floor`: 30K triangles at 256 x 256)."""
    scoring_ms_per_frame: float
    """Median ms to score one frame as ``ibr-harness run`` does (`harness.evaluate.scoring.score_frame`: every strategy
    and the reference; PSNR, SSIM and FLIP, whole and per region), in this process, over the sweep frames."""

    @property
    def targets_met(self) -> dict[str, bool]:
        """Each of `TARGETS`: whether it is met."""
        return {k: bool(getattr(self, k) >= v if k == "synthesis_vs_render" else getattr(self, k) <= v)
                for k, v in TARGETS.items()}


@dataclass(frozen=True)
class Machine:
    """Where the bench ran."""

    cores: int | None
    """CPU cores (`os.cpu_count`)."""
    gl_renderer: str
    """OpenGL renderer string."""
    variant: str
    """Mitsuba variant."""
    cpu: str
    """CPU model name."""
    lp_num_threads: str | None
    """``LP_NUM_THREADS`` (llvmpipe's threads), if set."""
    python: str
    """Python version."""
    load_average_start: float
    """1-minute load average before measuring: other processes, in whose light the timings are read."""
    load_average_end: float
    """1-minute load average after measuring."""


@dataclass(frozen=True)
class Frames:
    """Which frames of the path were measured."""

    path: str
    """Path name."""
    path_frames: int
    """Frames of the path (all of them enter the fps table)."""
    step: int
    """Every ``step``-th frame enters the sweep."""
    sweep_frames: tuple[int, ...]
    """The frames of the sweep."""
    resolution: tuple[int, int]
    """Output width and height."""

    @property
    def note(self) -> str:
        """Which frames the sweep and the fps table use, in words."""
        return f"the sweep scores every {self.step}th frame of the path; the fps table times every frame"


@dataclass(frozen=True)
class RenderTiming:
    """Mitsuba's ground-truth render time per frame."""

    spp: int
    """Colour samples per pixel."""
    integrator: str
    """Mitsuba integrator."""
    ms_per_frame: float
    """Median ms per frame over the sweep frames."""
    ms_per_frame_each: tuple[float, ...]
    """ms of each sweep frame."""

    note: ClassVar[str] = ("Mitsuba's wall time for a frame's colour pass at the scene's spp (where its noise floor "
                           "is measured) and its 1-spp geometry pass, as harness.render.mitsuba.render_truth records it "
                           "(render_seconds) and ibr-harness run reports it; rendered afresh for each sweep frame "
                           "between the syntheses, as the run renders its frames before it synthesizes any")


@dataclass(frozen=True)
class EndToEnd:
    """Wall time of ``ibr-harness run`` as a subprocess."""

    command: str
    """The command line."""
    cold_run_s: float
    """With a fresh empty render cache, s."""
    warm_run_s: float
    """The same again, the cache filled, s."""

    note: ClassVar[str] = "cold: empty render cache in a temporary folder (Dr.Jit's own kernel cache stays warm)"


@dataclass(frozen=True)
class BenchResult:
    """Everything one bench run measured (`bench_document` gives its bench.json)."""

    scene: str
    """Scene name."""
    quick: bool
    """Whether this is `quick_plan`'s smoke test."""
    created: str
    """When it finished, ISO 8601 UTC."""
    package_version: str
    """Version of ``harness``."""
    plan: BenchPlan
    """What was measured."""
    machine: Machine
    """Where."""
    frames: Frames
    """On which frames."""
    render: RenderTiming
    """Mitsuba's time per frame."""
    end_to_end: EndToEnd
    """``ibr-harness run`` cold and warm."""
    floor: FloorTiming
    """One node's reprojection against the plain draw of its triangles (`harness.measure.raster_floor`)."""
    memory_peak_rss_bytes: dict[str, int]
    """Peak RSS of this process after each phase, bytes."""
    headline: Headline
    """The headline numbers."""
    points: tuple[BenchPoint, ...]
    """One per configuration; the paper configuration's strategies first, in `STRATEGIES` order."""
    levers: tuple[LeverPoint, ...]
    """The whole run with each accuracy lever (`harness.measure.levers.LEVERS`), the paper's configuration first."""

    timing_note: ClassVar[str] = (
        "ms_per_frame and render ms are medians over the sweep frames (synthesis + readback), robust to other "
        "processes on a shared machine; fps is frames over total time, as the paper's")

    @property
    def paper_points(self) -> tuple[BenchPoint, ...]:
        """The paper configuration, one point per strategy."""
        return self.points[:len(STRATEGIES)]

    @property
    def synthesis_vs_render(self) -> dict[str, float]:
        """Mitsuba's ms per frame over each paper-configuration strategy's."""
        return {p.strategy: self.render.ms_per_frame / p.ms_per_frame for p in self.paper_points}


def _with_note(x) -> dict:
    """``x``'s fields and its ``note``, which bench.json keeps beside the numbers it explains."""
    return {**dataclasses.asdict(x), "note": x.note}


def bench_document(result: BenchResult) -> dict:
    """The bench.json document of ``result``."""
    h, t = result.headline, result.plan.paper
    headline = dataclasses.asdict(h)
    headline["paper_triangulation"] = {"method": t.method, "max_error_px": t.max_error,
                                       "face_resolution": t.face_resolution, "why": result.plan.paper_note}
    frames = _with_note(result.frames)
    frames["sweep_frames"], frames["resolution"] = list(frames["sweep_frames"]), list(frames["resolution"])
    render = _with_note(result.render)
    render["ms_per_frame_each"] = list(render["ms_per_frame_each"])
    return {
        "format": BENCH_FORMAT, "benchmark": "bench", "quick": result.quick, "scene": result.scene,
        "created": result.created, "package_version": result.package_version,
        "machine": dataclasses.asdict(result.machine), "headline": headline, "targets": TARGETS,
        "targets_met": h.targets_met, "frames": frames, "render": render,
        "synthesis_vs_render": result.synthesis_vs_render, "timing_note": result.timing_note,
        "memory_peak_rss_bytes": result.memory_peak_rss_bytes, "end_to_end": _with_note(result.end_to_end),
        "floor": dataclasses.asdict(result.floor), "points": [_point_document(p) for p in result.points],
        "levers": [_lever_document(p) for p in result.levers], "levers_note": LEVERS_NOTE,
    }


def _lever_document(p: LeverPoint) -> dict:
    """A row of bench.json's levers table (lists, as JSON reads them back)."""
    d = dataclasses.asdict(p)
    d["face_resolutions"] = list(p.face_resolutions)
    return d


def _point_document(p: BenchPoint) -> dict:
    """A point of bench.json: node-space points keep the keys of earlier files; path-space ones add their space."""
    d = dataclasses.asdict(p)
    if p.error_space == "node":
        del d["error_space"]
    return d


# ---- measurement ---------------------------------------------------------------------------

def _end_to_end(plan: BenchPlan, levers: tuple[LeverPoint, ...], quality: str) -> EndToEnd:
    """The wall times of the run of ``quality`` (the headline's, held to the targets): its row of the levers table."""
    row = plan.levers.index(quality_lever(quality))
    return EndToEnd(command=levers[row].command, cold_run_s=levers[row].cold_run_s, warm_run_s=levers[row].warm_run_s)


def _render_nodes(base: SceneSpec, path, tris, *, variant: str, cache: Cache) -> dict[int, list[Node]]:
    """The scene's nodes at every face resolution of ``tris``, through the render cache."""
    from harness.render.mitsuba import needed_faces, render_node

    nodes = {}
    for res in sorted({t.face_resolution for t in tris}):
        spec = with_settings(base, face_resolution=res)
        faces = needed_faces(spec, path, variant=variant)
        nodes[res] = [render_node(spec, k, faces=f, variant=variant, cache=cache) for k, f in enumerate(faces)]
    return nodes


def _triangulate_all(tris, nodes: dict[int, list[Node]], cams) -> tuple[dict[Triangulation, list[Mesh]],
                                                                       dict[Triangulation, float]]:
    """Every node under every triangulation, and the seconds each triangulation took for all nodes (a
    path-space bound's conversion, over every frame of the path ``cams``, included)."""
    meshes, seconds = {}, {}
    for t in tris:
        t0 = time.perf_counter()
        ns = nodes[t.face_resolution]
        # The sweep draws at most two nodes per view, so two bound the frames that draw a node.
        bounds = (node_error_bounds(ns, cams, view_error_px=t.max_error, nodes_per_view=2)
                  if t.error_space == "path" else (t.max_error,) * len(ns))
        meshes[t] = [triangulate(n, method=t.method, max_error=e) for n, e in zip(ns, bounds)]
        seconds[t] = time.perf_counter() - t0
    return meshes, seconds


@contextlib.contextmanager
def _synthesizers(configs: list[_Config], nodes, meshes):
    """One `Synthesizer` per (triangulation, nodes per view) of ``configs``; released on exit."""
    from ibr.gl import get_context

    ctx = get_context()
    syns: dict[tuple[Triangulation, int], Synthesizer] = {}
    try:
        for c in configs:
            if (c.tri, c.nodes) not in syns:
                syns[c.tri, c.nodes] = Synthesizer(ctx, nodes[c.tri.face_resolution], meshes[c.tri],
                                                   options=MergeOptions(nodes_per_view=c.nodes))
        yield syns
    finally:
        for syn in syns.values():
            syn.release()


@dataclass(frozen=True, eq=False)
class _Sweep:
    """What the sweep measured, per sweep frame."""

    ms: np.ndarray
    """(frames, configs, 2): ms total and ms synthesis alone."""
    scores: np.ndarray
    """(frames, configs, 3): PSNR, SSIM, FLIP (NaN where undefined)."""
    render_ms: tuple[float, ...]
    """Mitsuba's ms of each frame."""
    scoring_ms: tuple[float, ...]
    """ms to score each frame as the run does (`_scoring_ms`)."""


def _scoring_ms(truth, camera, views, reference, nodes) -> float:
    """ms of `harness.evaluate.scoring.score_frame` on the frame's strategies' ``views`` and the ``reference`` view (its
    regions classified with ``nodes`` beforehand, untimed)."""
    from harness.evaluate.scoring import frame_nodes, score_frame, score_job
    from harness.score.regions import classify

    used = frame_nodes(views)
    regions = classify(truth.depth, truth.hit, truth.normal, camera=camera, nodes=[nodes[k] for k in used])
    job = score_job(truth, views, reference, regions, want_maps=False)
    t0 = time.perf_counter()
    score_frame(job)
    return (time.perf_counter() - t0) * 1e3


def _sweep(base: SceneSpec, path, cams, picks, configs: list[_Config], syns, nodes, *, variant: str) -> _Sweep:
    """Every configuration on the ``picks`` frames of ``cams``, each frame's truth rendered afresh in between;
    the paper configuration's views scored as the run scores them (``nodes``: its nodes)."""
    from harness.render.mitsuba import render_truth

    # Warm-up, untimed: shader compilation, framebuffers, first uploads, Mitsuba's kernels.
    render_truth(base, cams[0], variant=variant, cache=Cache(None))
    for c in configs:
        syns[c.tri, c.nodes].render(cams[0], c.strategy)
    ms = np.zeros((len(picks), len(configs), 2))
    scores = np.zeros((len(picks), len(configs), 3))
    render_ms, scoring_ms = [], []
    # The run's images: every strategy on the paper configuration (first in `_configs`), and its one-node view.
    run_views = [*range(len(STRATEGIES)), configs.index(_Config(configs[0].tri, 1, "mesh_layering"))]
    for i, f in enumerate(tqdm(picks, desc=f"bench {base.name}/{path.name}", unit="frame", disable=None)):
        truth = render_truth(base, cams[f], variant=variant, cache=Cache(None))
        render_ms.append(truth.meta["render_seconds"] * 1e3)
        t_disp = metrics.display_floats(truth.color)
        views = {}
        for j, c in enumerate(configs):
            v = syns[c.tri, c.nodes].render(cams[f], c.strategy)
            if j in run_views:
                views[j] = v
            ms[i, j] = v.seconds_total * 1e3, v.seconds_synthesis * 1e3
            img = metrics.display_floats(v.color)
            # Scored in-process between syntheses, so no scoring competes with a timed synthesis.
            scores[i, j] = [x.value if x.value is not None else np.nan for x in (
                metrics.psnr(t_disp, img, data_range=1.0), metrics.ssim(t_disp, img, data_range=1.0),
                metrics.flip(t_disp, img)[0])]
        scoring_ms.append(_scoring_ms(truth, cams[f], [views[j] for j in run_views[:-1]], views[run_views[-1]], nodes))
    return _Sweep(ms=ms, scores=scores, render_ms=tuple(render_ms), scoring_ms=tuple(scoring_ms))


def _fps_table(syn: Synthesizer, cams) -> dict[str, list[float]]:
    """Seconds per frame of the paper's four strategies over every frame, interleaved frame by frame."""
    seconds: dict[str, list[float]] = {s: [] for s in PAPER_STRATEGIES}
    for cam in tqdm(cams, desc="fps table", unit="frame", disable=None):
        for s in PAPER_STRATEGIES:
            seconds[s].append(syn.render(cam, s).seconds_total)
    return seconds


def _points(configs: list[_Config], nodes, meshes, tri_s, sweep: _Sweep) -> tuple[BenchPoint, ...]:
    """One `BenchPoint` per configuration, with its Pareto flags."""
    ms_median = np.median(sweep.ms[:, :, 0], axis=0)
    means = [[_mean(sweep.scores[:, j, k]) for k in range(3)] for j in range(len(configs))]
    # One front per error measure; FLIP is an error (lower is better), so its negative is the quality.
    fronts = [pareto_front(ms_median, [np.nan if m[k] is None else sign * m[k] for m in means])
              for k, sign in ((0, 1.0), (1, 1.0), (2, -1.0))]
    points = []
    for j, c in enumerate(configs):
        ns, ms_ = nodes[c.tri.face_resolution], meshes[c.tri]
        points.append(BenchPoint(
            face_resolution=c.tri.face_resolution, method=c.tri.method,
            max_error_px=None if c.tri.method == "grid" else c.tri.max_error, label=c.tri.label, nodes=c.nodes,
            strategy=c.strategy, triangles=int(sum(m.num_triangles for m in ms_)),
            measured_max_px=float(max(m.stats.measured_max for m in ms_)),
            psnr=means[j][0], ssim=means[j][1], flip=means[j][2],
            ms_per_frame=float(ms_median[j]), ms_mean=float(sweep.ms[:, j, 0].mean()),
            ms_synthesis_only=float(np.median(sweep.ms[:, j, 1])), preprocess_s=tri_s[c.tri],
            triangle_bytes=int(sum(24 * len(m.vertices) + 12 * m.num_triangles for m in ms_)),
            texture_bytes=int(sum(16 * int(sum(n.faces)) * n.size ** 2 for n in ns)),
            pareto=bool(fronts[0][j]), pareto_ssim=bool(fronts[1][j]), pareto_flip=bool(fronts[2][j]),
            error_space=c.tri.error_space))
    return tuple(points)


def _headline(plan: BenchPlan, points, sweep: _Sweep, fps_s: dict[str, list[float]], e2e: EndToEnd,
              floor: FloorTiming) -> Headline:
    """The headline: the slowest paper strategy against Mitsuba (a bound every strategy meets), the fps, the
    end-to-end runs, reprojection against its floor and the run's scoring time."""
    render_ms = float(np.median(sweep.render_ms))
    paper_points = {p.strategy: p for p in points[:len(STRATEGIES)]}
    slowest = max(paper_points.values(), key=lambda p: p.ms_per_frame)
    return Headline(
        synthesis_vs_render=render_ms / slowest.ms_per_frame, synthesis_vs_render_strategy=slowest.strategy,
        render_ms_per_frame=render_ms, synthesis_ms_per_frame=slowest.ms_per_frame,
        fps={s: len(t) / sum(t) for s, t in fps_s.items()},
        fps_of_median_frame={s: 1.0 / float(np.median(t)) for s, t in fps_s.items()},
        paper_fps=dict(PAPER_FPS), paper_triangles=paper_points["mesh_layering"].triangles,
        paper_triangulation=plan.paper, warm_run_s=e2e.warm_run_s, cold_run_s=e2e.cold_run_s,
        reprojection_vs_floor=floor.ratio, scoring_ms_per_frame=float(np.median(sweep.scoring_ms)))


def _machine(variant: str, load_start: float) -> Machine:
    """This machine, now (the load average at the end is read here)."""
    from ibr.gl import renderer_name

    return Machine(cores=os.cpu_count(), gl_renderer=renderer_name(), variant=variant, cpu=cpu_name(),
                   lp_num_threads=os.environ.get("LP_NUM_THREADS"), python=platform.python_version(),
                   load_average_start=load_start, load_average_end=os.getloadavg()[0])


def _with_lever(plan: BenchPlan, lever: Lever) -> BenchPlan:
    """``plan`` with ``lever`` among its levers (the headline's run is always a row of the table)."""
    return plan if lever in plan.levers else dataclasses.replace(plan, levers=plan.levers + (lever,))


def on_path(plan: BenchPlan, spec: SceneSpec, path: str | None) -> BenchPlan:
    """``plan`` on the path named ``path`` of ``spec``; None: the plan's own where the scene has a path of
    that name (``paper``, ``short``), else the scene's first."""
    names = [p.name for p in spec.paths]
    name = path if path is not None else plan.path if plan.path in names else names[0]
    spec.path(name)  # UserError naming the scene's paths if it has none of that name
    return dataclasses.replace(plan, path=name)


def run_bench(scene: str = "stonehenge", *, quick: bool = False, path: str | None = None, variant: str,
              cache: Cache, quality: str = DEFAULT_QUALITY) -> BenchResult:
    """Measure everything bench.json holds.

    Parameters
    ----------
    scene : str
        Built-in scene name or scene TOML.
    quick : bool
        `quick_plan` instead of `full_plan`.
    path : str or None
        The camera path (`on_path`; None: ``paper``, or ``short`` with ``quick``, else the scene's first).
    variant : str
        Mitsuba variant (`harness.render.variant.resolve_variant`).
    cache : Cache
        Render cache for the nodes (ground truth is always rendered afresh: its time is measured).
    quality : str
        The preset (`harness.evaluate.config.QUALITIES`) whose levers-table row is the headline's end-to-end run.

    Returns
    -------
    BenchResult
        `bench_document` turns it into bench.json, `harness.measure.bench_report.write_bench` writes it.
    """
    from harness.render.mitsuba import validate_nodes

    load_start = os.getloadavg()[0]  # other processes on the machine: read the timings in its light
    plan = quick_plan() if quick else full_plan()
    base = with_settings(load_scene(scene), spp=plan.spp)
    plan = on_path(plan, base, path)
    path = base.path(plan.path)
    validate_nodes(base, variant=variant)
    cams = path.cameras()
    picks = tuple(range(0, len(cams), plan.frame_step))
    memory = {"start": _peak_rss()}
    tris = (plan.paper,) + plan.sweep
    nodes = _render_nodes(base, path, tris, variant=variant, cache=cache)
    memory["nodes"] = _peak_rss()
    meshes, tri_s = _triangulate_all(tris, nodes, cams)
    memory["triangulation"] = _peak_rss()
    configs = _configs(plan)
    with _synthesizers(configs, nodes, meshes) as syns:
        sweep = _sweep(base, path, cams, picks, configs, syns, nodes[plan.paper.face_resolution], variant=variant)
        memory["sweep"] = _peak_rss()
        fps_s = _fps_table(syns[plan.paper, 2], cams)
        memory["fps_table"] = _peak_rss()
    points = _points(configs, nodes, meshes, tri_s, sweep)
    floor = measure_floor()  # the paper's sizes in either mode: a few seconds
    plan = _with_lever(plan, quality_lever(quality))
    levers = measure_levers(scene, path=plan.path, run_args=plan.run_args, variant=variant, levers=plan.levers)
    e2e = _end_to_end(plan, levers, quality)
    memory["end"] = _peak_rss()
    return BenchResult(
        scene=base.name, quick=quick,
        created=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        package_version=harness.__version__, plan=plan, machine=_machine(variant, load_start),
        frames=Frames(path=path.name, path_frames=len(cams), step=plan.frame_step, sweep_frames=picks,
                      resolution=tuple(path.resolution)),
        render=RenderTiming(spp=base.render.spp, integrator=base.render.integrator,
                            ms_per_frame=float(np.median(sweep.render_ms)), ms_per_frame_each=sweep.render_ms),
        end_to_end=e2e, floor=floor, memory_peak_rss_bytes=memory,
        headline=_headline(plan, points, sweep, fps_s, e2e, floor), points=points, levers=levers)
