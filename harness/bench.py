"""``ibr-harness bench``: run time against error, synthesis against rendering, the paper's fps table.

One run measures, in one process and interleaved frame by frame (so ratios hold on a noisy
machine):

- every configuration of a sweep (cube face resolution x triangulation method and bound x nodes
  per view x strategy) on a subsample of the path's frames: mean PSNR, SSIM and FLIP against a
  ground truth that Mitsuba renders afresh for each frame, its time timed beside the syntheses;
- the paper's four strategies over every frame of the path at the paper's sizes, for its fps table;
- then, as subprocesses, ``ibr-harness run`` cold (a fresh empty cache) and warm (the same again).

`run_bench` returns the bench.json document; `write_bench` writes it and a self-contained
bench.html (every figure a base64 PNG data URI).
"""
from __future__ import annotations

import datetime
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import jinja2
import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter
from tqdm import tqdm

import harness
from harness import metrics
from harness.cache import Cache
from harness.errors import UserError
from harness.evaluate import with_settings
from harness.report import PAPER_FPS, figure_uri
from harness.spec import load_scene
from harness.store import write_json
from ibr.atomic import write_text_atomic
from ibr.merge import PAPER_STRATEGIES, STRATEGIES, MergeOptions, Synthesizer
from ibr.triangulate import triangulate

TARGETS = {"synthesis_vs_render": 100.0, "warm_run_s": 60.0, "cold_run_s": 900.0}
"""Targets on the 2-core reference machine: synthesis >= 100x faster than Mitsuba; warm and cold
``ibr-harness run`` on the default scene under 60 s and 15 min."""
SWEEP_STRATEGIES = ("mesh_layering", "positional_weighted")
"""Strategies every configuration of the sweep is scored with (the fastest paper strategy and its
most elaborate blend); the paper configuration is scored with all of them."""
BENCH_FORMAT = 1


@dataclass(frozen=True)
class Triangulation:
    """How each node is triangulated, at which cube face resolution."""

    face_resolution: int
    """Cube face size the nodes are rendered at."""
    method: str
    """Triangulation method (`ibr.triangulate.METHODS`)."""
    max_error: float
    """Error bound, reprojection pixels."""

    @property
    def label(self) -> str:
        """Short name, e.g. ``256 px bottomup 0.5``."""
        return f"{self.face_resolution} px {self.method}" + ("" if self.method == "grid" else f" {self.max_error:g}")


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
    """Extra arguments of the end-to-end ``ibr-harness run`` (none: the default run)."""
    paper_note: str
    """Why ``paper`` is the triangulation it is."""


def full_plan() -> BenchPlan:
    """The full bench: the ``paper`` path, every 10th frame, 128/256/512 px faces (several minutes)."""
    # topdown 0.005 px gives 12.1K + 15.8K = 27.9K triangles for stonehenge's two nodes (the paper: ~30K).
    paper = Triangulation(256, "topdown", 0.005)
    sweep = (Triangulation(256, "topdown", 0.05), Triangulation(256, "topdown", 0.5),
             Triangulation(256, "bottomup", 0.1), Triangulation(256, "bottomup", 0.5),
             Triangulation(256, "bottomup", 2.0), Triangulation(256, "grid", 0.5),
             Triangulation(128, "bottomup", 0.5), Triangulation(512, "bottomup", 0.5))
    return BenchPlan("paper", 10, paper, sweep, None, (),
                     "the bound that gives ~30K triangles for stonehenge's two nodes (the paper's size)")


def quick_plan() -> BenchPlan:
    """A smoke test (well under a minute): the ``short`` path at tiny sizes."""
    return BenchPlan("short", 2, Triangulation(64, "bottomup", 0.5),
                     (Triangulation(64, "topdown", 0.5), Triangulation(32, "bottomup", 0.5)), 4,
                     ("--path", "short", "--face-resolution", "32", "--spp", "4", "--workers", "0"),
                     "quick mode: small sizes, not the paper's")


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
    out = [_Config(plan.paper, 2, s) for s in STRATEGIES]
    out += [_Config(t, 2, s) for t in plan.sweep for s in SWEEP_STRATEGIES]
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


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _mean(values) -> float | None:
    x = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(x)) if x else None


def _end_to_end(scene: str, plan: BenchPlan, variant: str) -> dict:
    """Wall time of ``ibr-harness run`` as a subprocess, cold (fresh empty cache) then warm."""
    with tempfile.TemporaryDirectory(prefix="ibr-bench-") as tmp:
        argv = [sys.executable, "-m", "harness.cli", "run", scene, "--cache-dir", str(Path(tmp) / "cache"),
                "--out", str(Path(tmp) / "out"), "--variant", variant, *plan.run_args]
        times = {}
        for label in ("cold", "warm"):
            t0 = time.perf_counter()
            r = subprocess.run(argv, capture_output=True, text=True)
            times[label] = time.perf_counter() - t0
            if r.returncode != 0:
                tail = (r.stderr.strip().splitlines() or ["(no output)"])[-1]
                raise UserError(f"the end-to-end run failed ({label}, exit {r.returncode}): {tail}")
    return {"command": " ".join(["ibr-harness", *argv[3:]]), "cold_run_s": times["cold"], "warm_run_s": times["warm"],
            "note": "cold: empty render cache in a temporary folder (Dr.Jit's own kernel cache stays warm)"}


def run_bench(scene: str = "stonehenge", *, quick: bool = False, variant: str, cache: Cache) -> dict:
    """Measure everything bench.json holds; returns the document.

    Parameters
    ----------
    scene : str
        Built-in scene name or scene TOML.
    quick : bool
        `quick_plan` instead of `full_plan`.
    variant : str
        Mitsuba variant (`harness.variant.resolve_variant`).
    cache : Cache
        Render cache for the nodes (ground truth is always rendered afresh: its time is measured).
    """
    from harness.render import needed_faces, render_node, render_truth, validate_nodes
    from ibr.gl import get_context, renderer_name

    load_start = os.getloadavg()[0]  # other processes on the machine: read the timings in its light
    plan = quick_plan() if quick else full_plan()
    base = with_settings(load_scene(scene), spp=plan.spp)
    path = base.path(plan.path)
    validate_nodes(base, variant=variant)
    cams = path.cameras()
    picks = list(range(0, len(cams), plan.frame_step))
    ctx = get_context()
    memory = {"start": _peak_rss()}

    tris = (plan.paper,) + plan.sweep
    nodes, meshes, tri_s = {}, {}, {}
    for res in sorted({t.face_resolution for t in tris}):
        spec = with_settings(base, face_resolution=res)
        faces = needed_faces(spec, path, variant=variant)
        nodes[res] = [render_node(spec, k, faces=f, variant=variant, cache=cache) for k, f in enumerate(faces)]
    memory["nodes"] = _peak_rss()
    for t in tris:
        t0 = time.perf_counter()
        meshes[t] = [triangulate(n, method=t.method, max_error=t.max_error) for n in nodes[t.face_resolution]]
        tri_s[t] = time.perf_counter() - t0
    memory["triangulation"] = _peak_rss()

    configs = _configs(plan)
    syns: dict[tuple[Triangulation, int], Synthesizer] = {}
    try:
        for c in configs:
            if (c.tri, c.nodes) not in syns:
                syns[c.tri, c.nodes] = Synthesizer(ctx, nodes[c.tri.face_resolution], meshes[c.tri],
                                                   options=MergeOptions(nodes_per_view=c.nodes))
        # Warm-up, untimed: shader compilation, framebuffers, first uploads, Mitsuba's kernels.
        render_truth(base, cams[0], variant=variant, cache=Cache(None))
        for c in configs:
            syns[c.tri, c.nodes].render(cams[0], c.strategy)
        ms = np.zeros((len(picks), len(configs), 2))
        scores = np.zeros((len(picks), len(configs), 3))
        render_ms = []
        for i, f in enumerate(tqdm(picks, desc=f"bench {base.name}/{path.name}", unit="frame", disable=None)):
            t0 = time.perf_counter()
            truth = render_truth(base, cams[f], variant=variant, cache=Cache(None))
            render_ms.append((time.perf_counter() - t0) * 1e3)
            t_disp = metrics.to_display(truth.color)
            for j, c in enumerate(configs):
                v = syns[c.tri, c.nodes].render(cams[f], c.strategy)
                ms[i, j] = v.seconds_total * 1e3, v.seconds_synthesis * 1e3
                img = metrics.to_display(v.color)
                # Scored in-process between syntheses, so no scoring competes with a timed synthesis.
                scores[i, j] = [x.value if x.value is not None else np.nan for x in (
                    metrics.psnr(t_disp, img, data_range=1.0), metrics.ssim(t_disp, img, data_range=1.0),
                    metrics.flip(t_disp, img)[0])]
        memory["sweep"] = _peak_rss()
        # The paper's table: its four strategies over every frame, interleaved frame by frame.
        paper_syn = syns[plan.paper, 2]
        fps_s: dict[str, list[float]] = {s: [] for s in PAPER_STRATEGIES}
        for cam in tqdm(cams, desc="fps table", unit="frame", disable=None):
            for s in PAPER_STRATEGIES:
                fps_s[s].append(paper_syn.render(cam, s).seconds_total)
        memory["fps_table"] = _peak_rss()
    finally:
        for syn in syns.values():
            syn.release()

    points = []
    for j, c in enumerate(configs):
        ns, ms_ = nodes[c.tri.face_resolution], meshes[c.tri]
        points.append({
            "face_resolution": c.tri.face_resolution, "method": c.tri.method,
            "max_error_px": None if c.tri.method == "grid" else c.tri.max_error,
            "label": c.tri.label, "nodes": c.nodes, "strategy": c.strategy,
            "triangles": int(sum(m.num_triangles for m in ms_)),
            "measured_max_px": float(max(m.stats.measured_max for m in ms_)),
            "psnr": _mean(scores[:, j, 0]), "ssim": _mean(scores[:, j, 1]), "flip": _mean(scores[:, j, 2]),
            "ms_per_frame": float(np.median(ms[:, j, 0])), "ms_mean": float(ms[:, j, 0].mean()),
            "ms_synthesis_only": float(np.median(ms[:, j, 1])),
            "preprocess_s": tri_s[c.tri],
            # What the GPU holds: vertex position + colour (24 B), 3 int32 indices (12 B), RGBA f32 texels.
            "triangle_bytes": int(sum(24 * len(m.vertices) + 12 * m.num_triangles for m in ms_)),
            "texture_bytes": int(sum(16 * int(sum(n.faces)) * n.size ** 2 for n in ns)),
        })
    # One front per error measure; FLIP is an error (lower is better), so its negative is the quality.
    for key, metric, sign in (("pareto", "psnr", 1.0), ("pareto_ssim", "ssim", 1.0), ("pareto_flip", "flip", -1.0)):
        flags = pareto_front([p["ms_per_frame"] for p in points],
                             [np.nan if p[metric] is None else sign * p[metric] for p in points])
        for p, fl in zip(points, flags):
            p[key] = bool(fl)

    paper_points = {p["strategy"]: p for p in points[:len(STRATEGIES)]}
    render_median = float(np.median(render_ms))
    slowest = max(paper_points.values(), key=lambda p: p["ms_per_frame"])
    fps = {s: len(t) / sum(t) for s, t in fps_s.items()}
    headline = {
        "synthesis_vs_render": render_median / slowest["ms_per_frame"],
        "synthesis_vs_render_strategy": slowest["strategy"],
        "render_ms_per_frame": render_median, "synthesis_ms_per_frame": slowest["ms_per_frame"],
        "fps": fps, "fps_of_median_frame": {s: 1.0 / float(np.median(t)) for s, t in fps_s.items()},
        "paper_fps": dict(PAPER_FPS),
        "paper_triangles": paper_points["mesh_layering"]["triangles"],
        "paper_triangulation": {"method": plan.paper.method, "max_error_px": plan.paper.max_error,
                                "face_resolution": plan.paper.face_resolution,
                                "why": plan.paper_note},
    }
    e2e = _end_to_end(scene, plan, variant)
    headline["warm_run_s"], headline["cold_run_s"] = e2e["warm_run_s"], e2e["cold_run_s"]
    met = {k: bool(headline[k] >= v if k == "synthesis_vs_render" else headline[k] <= v) for k, v in TARGETS.items()}
    memory["end"] = _peak_rss()
    return {
        "format": BENCH_FORMAT, "benchmark": "bench", "quick": quick, "scene": base.name,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "package_version": harness.__version__,
        "machine": {"cores": os.cpu_count(), "gl_renderer": renderer_name(), "variant": variant, "cpu": _cpu_name(),
                    "lp_num_threads": os.environ.get("LP_NUM_THREADS"), "python": platform.python_version(),
                    "load_average_start": load_start, "load_average_end": os.getloadavg()[0]},
        "headline": headline, "targets": TARGETS, "targets_met": met,
        "frames": {"path": path.name, "path_frames": len(cams), "step": plan.frame_step, "sweep_frames": picks,
                   "resolution": list(path.resolution),
                   "note": f"the sweep scores every {plan.frame_step}th frame of the path; the fps table "
                           "times every frame"},
        "render": {"spp": base.render.spp, "integrator": base.render.integrator,
                   "ms_per_frame": render_median, "ms_per_frame_each": render_ms,
                   "note": "Mitsuba colour at the scene's spp (where its noise floor is measured) plus the "
                           "1-spp geometry pass, rendered afresh for each sweep frame between the syntheses"},
        "synthesis_vs_render": {s: render_median / p["ms_per_frame"] for s, p in paper_points.items()},
        "timing_note": "ms_per_frame and render ms are medians over the sweep frames (synthesis + readback), "
                       "robust to other processes on a shared machine; fps is frames over total time, as the paper's",
        "memory_peak_rss_bytes": memory,
        "end_to_end": e2e,
        "points": points,
    }


# ---- figures and HTML ---------------------------------------------------------------------

_MARKERS = {128: "s", 256: "o", 512: "D"}
_PLAIN = FuncFormatter(lambda x, _: f"{x:g}")


def pareto_figure(points: list[dict]) -> str:
    """ms per frame against mean PSNR, SSIM and FLIP, one point per configuration, fronts joined."""
    fig = Figure(figsize=(15, 5), layout="constrained")
    axes = fig.subplots(1, 3)
    colours = colormaps["tab10"].colors
    for ax, (metric, flag, label) in zip(axes, (("psnr", "pareto", "mean PSNR (dB) \u2191"),
                                               ("ssim", "pareto_ssim", "mean SSIM \u2191"),
                                               ("flip", "pareto_flip", "mean FLIP \u2193"))):
        for p in points:
            if p[metric] is None:
                continue
            c = colours[STRATEGIES.index(p["strategy"]) % 10]
            ax.scatter(p["ms_per_frame"], p[metric], marker=_MARKERS.get(p["face_resolution"], "^"),
                       s=60 if p[flag] else 28, facecolors=c if p["nodes"] == 2 else "none", edgecolors=c,
                       linewidths=1.5 if p[flag] else 0.8, zorder=3)
        front = sorted((p["ms_per_frame"], p[metric], p) for p in points if p[flag])
        if front:
            ax.step([f[0] for f in front], [f[1] for f in front], where="post", color="0.3", lw=1.2, ls="--",
                    zorder=2)
            for x, y, p in front:
                ax.annotate(f"{p['label']}, {p['nodes']}n", (x, y), textcoords="offset points", xytext=(5, 3),
                            fontsize=7)
        ax.set_xscale("log")
        for axis in (ax.xaxis.set_major_formatter, ax.xaxis.set_minor_formatter):
            axis(_PLAIN)
        ax.tick_params(axis="x", which="minor", labelsize=7)
        ax.set_xlabel("ms per synthesized frame (log) \u2190 faster")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
    handles = [axes[0].scatter([], [], color=colours[i % 10], label=s) for i, s in enumerate(STRATEGIES)]
    handles += [axes[0].scatter([], [], marker=m, color="0.4", label=f"{r} px faces") for r, m in _MARKERS.items()]
    handles.append(axes[0].scatter([], [], facecolors="none", edgecolors="0.4", label="1 node (hollow)"))
    fig.legend(handles=handles, loc="outside upper center", ncols=5, fontsize=8, frameon=False)
    return figure_uri(fig)


def fps_figure(headline: dict) -> str:
    """Our fps next to the paper's, per paper strategy (log scale)."""
    fig = Figure(figsize=(7, 3.8), layout="constrained")
    ax = fig.subplots()
    x = np.arange(len(PAPER_STRATEGIES))
    ours = [headline["fps"][s] for s in PAPER_STRATEGIES]
    paper = [headline["paper_fps"][s] for s in PAPER_STRATEGIES]
    ax.bar(x - 0.2, paper, 0.4, label="paper (SGI Infinite Reality, 1997)", color="0.6")
    ax.bar(x + 0.2, ours, 0.4, label="ours (this machine)", color="#3b6db3")
    for xi, y in zip(x + 0.2, ours):
        ax.annotate(f"{y:.1f}", (xi, y), ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, PAPER_STRATEGIES, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("frames per second (log)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y", which="both")
    return figure_uri(fig)


def time_figure(doc: dict) -> str:
    """Mitsuba's ms per frame against each strategy's, and the end-to-end run times against targets."""
    fig = Figure(figsize=(11, 3.8), layout="constrained")
    left, right = fig.subplots(1, 2)
    names = ["Mitsuba render"] + list(doc["synthesis_vs_render"])
    pts = {p["strategy"]: p["ms_per_frame"] for p in doc["points"][:len(STRATEGIES)]}
    vals = [doc["render"]["ms_per_frame"]] + [pts[s] for s in names[1:]]
    left.barh(names, vals, color=["#b33b3b"] + ["#3b6db3"] * (len(names) - 1))
    for y, x in enumerate(vals):
        left.annotate(f"{x:.1f}", (x, y), xytext=(3, 0), textcoords="offset points", va="center", fontsize=8)
    left.set_xlabel("ms per frame (median)")
    left.invert_yaxis()
    left.grid(alpha=0.3, axis="x", which="both")
    h = doc["headline"]
    right.bar(["cold", "warm"], [h["cold_run_s"], h["warm_run_s"]], color="#3b6db3")
    for i, k in enumerate(("cold_run_s", "warm_run_s")):
        right.hlines(TARGETS[k], i - 0.4, i + 0.4, color="#b33b3b", ls="--", lw=1.2)
        right.annotate(f"{h[k]:.1f} s", (i, h[k]), ha="center", va="bottom", fontsize=8)
    right.set_ylabel("ibr-harness run, s (red: target)")
    return figure_uri(fig)


_ENV = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
_HTML = _ENV.from_string("""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{{ d.scene }} — ibr-harness bench</title>
<style>
body { font: 15px/1.5 system-ui, "DejaVu Sans", sans-serif; color: #222; margin: 0 auto; max-width: 1320px;
       padding: 1.2em 1.6em 4em; }
h2 { font-size: 1.25em; margin-top: 2em; border-bottom: 2px solid #e4e4e0; }
table { border-collapse: collapse; font-variant-numeric: tabular-nums; }
th, td { padding: 0.25em 0.6em; border-bottom: 1px solid #e4e4e0; text-align: right; }
th { background: #f1f1ee; } td.l { text-align: left; font-family: monospace; }
tr.front td { background: #eef3fa; font-weight: 600; }
img { max-width: 100%; }
</style>
</head>
<body>
<h1>{{ d.scene }}: run time against error{% if d.quick %} (quick){% endif %}</h1>
<p>{{ d.machine.cpu }}, {{ d.machine.cores }} cores; OpenGL {{ d.machine.gl_renderer }}; Mitsuba
{{ d.machine.variant }}; load average {{ num(d.machine.load_average_start, 1) }} at the start,
{{ num(d.machine.load_average_end, 1) }} at the end; {{ d.created }}. {{ d.timing_note }}. {{ d.frames.note }} ({{ d.frames.sweep_frames|length }} of
{{ d.frames.path_frames }} frames of path <code>{{ d.frames.path }}</code>, {{ d.frames.resolution|join("x") }}).</p>
<h2>Headline</h2>
<table>
<tr><th class="l">measure</th><th>ours</th><th>target</th><th>met</th></tr>
{% for name, value, target, met in headline %}
<tr><td class="l">{{ name }}</td><td>{{ value }}</td><td>{{ target }}</td><td>{{ met }}</td></tr>
{% endfor %}
</table>
<h2>Run time against error</h2>
<p>One point per configuration; the Pareto front (nothing both faster and better) is joined and, in the
table, highlighted (PSNR front).</p>
<img src="{{ pareto }}" alt="Pareto plot">
<table>
<tr><th class="l">triangulation</th><th>nodes</th><th class="l">strategy</th><th>triangles</th><th>PSNR</th>
<th>SSIM</th><th>FLIP</th><th>ms / frame (median)</th><th>preprocess s</th><th>triangle MB</th><th>texture MB</th></tr>
{% for p in d.points %}
<tr{% if p.pareto %} class="front"{% endif %}><td class="l">{{ p.label }}</td><td>{{ p.nodes }}</td>
<td class="l">{{ p.strategy }}</td><td>{{ p.triangles }}</td><td>{{ num(p.psnr, 2) }}</td><td>{{ num(p.ssim, 4) }}</td>
<td>{{ num(p.flip, 4) }}</td><td>{{ num(p.ms_per_frame, 2) }}</td><td>{{ num(p.preprocess_s, 2) }}</td>
<td>{{ num(p.triangle_bytes / 1e6, 2) }}</td><td>{{ num(p.texture_bytes / 1e6, 1) }}</td></tr>
{% endfor %}
</table>
<h2>The paper's table</h2>
<p>{{ d.headline.paper_triangles }} triangles ({{ d.headline.paper_triangulation.method }}
{{ d.headline.paper_triangulation.max_error_px }} px, {{ d.headline.paper_triangulation.face_resolution }} px
faces), every frame of the path.</p>
<img src="{{ fps }}" alt="fps against the paper">
<table><tr><th class="l">strategy</th><th>paper fps</th><th>our fps</th><th>ours / paper</th></tr>
{% for s, paper, ours in fps_rows %}
<tr><td class="l">{{ s }}</td><td>{{ num(paper, 2) }}</td><td>{{ num(ours, 1) }}</td><td>{{ num(ours / paper, 1) }}</td></tr>
{% endfor %}
</table>
<h2>Synthesis against rendering; end to end</h2>
<p>Mitsuba at {{ d.render.spp }} spp: {{ num(d.render.ms_per_frame, 1) }} ms per frame. {{ d.render.note }}.
End to end: <code>{{ d.end_to_end.command }}</code>; {{ d.end_to_end.note }}.</p>
<img src="{{ times }}" alt="render and run times">
<p>Peak RSS (MB) after each phase:
{% for k, v in d.memory_peak_rss_bytes.items() %}{{ k }} {{ num(v / 1e6, 0) }}{% if not loop.last %}, {% endif %}{% endfor %}.</p>
</body>
</html>
""")


def _num(x, digits: int) -> str:
    return "\u2014" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def render_bench_html(doc: dict) -> str:
    """The self-contained bench.html of a bench.json document."""
    h, met = doc["headline"], doc["targets_met"]
    yes = lambda k: "yes" if met[k] else "NO"
    headline = [
        (f"synthesis vs render ({h['synthesis_vs_render_strategy']}, slowest)", f"{h['synthesis_vs_render']:.1f}x",
         f">= {TARGETS['synthesis_vs_render']:g}x", yes("synthesis_vs_render")),
        ("warm ibr-harness run", _num(h["warm_run_s"], 1) + " s", f"< {TARGETS['warm_run_s']:g} s", yes("warm_run_s")),
        ("cold ibr-harness run", _num(h["cold_run_s"], 1) + " s", f"< {TARGETS['cold_run_s']:g} s", yes("cold_run_s")),
    ] + [(f"fps {s}", f"{h['fps'][s]:.1f}", f"paper {h['paper_fps'][s]}", "") for s in PAPER_STRATEGIES]
    fps_rows = [(s, h["paper_fps"][s], h["fps"][s]) for s in PAPER_STRATEGIES]
    return _HTML.render(d=doc, headline=headline, fps_rows=fps_rows, num=_num, pareto=pareto_figure(doc["points"]),
                        fps=fps_figure(h), times=time_figure(doc))


def write_bench(doc: dict, out_dir: Path) -> tuple[Path, Path]:
    """Write ``out_dir/bench.json`` and ``out_dir/bench.html`` (each atomically); returns both paths."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"output {out_dir} is a file, not a folder; pass another --out")
    out_dir.mkdir(parents=True, exist_ok=True)
    html = render_bench_html(doc)  # drawn before anything is written: a failure leaves the old files
    write_json(out_dir / "bench.json", doc)
    write_text_atomic(out_dir / "bench.html", html)
    return out_dir / "bench.json", out_dir / "bench.html"
