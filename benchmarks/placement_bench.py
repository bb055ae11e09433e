"""Node placement against evenly spaced nodes and the scenes' own: quality per node count, placement time,
and smoothness along paths through many nodes.

For each ``--scenes`` entry (scene/path): the placement chain of 1..``--most`` nodes on the full path at
the default cost-model sizes (timed: model and selection); then `harness.evaluate.run` runs at reduced sizes
(the same walk at ``--frames`` frames and ``--resolution`` px, faces ``--face-resolution`` px, ``--spp``)
for (a) the placed nodes, (b) nodes evenly spaced along the path by arc length, (c) the scene's own nodes.
Reported per run: the best scored strategy's mean PSNR, pooled PSNR and mean tear coverage, and the cost
model's predicted tears. Smoothness (``--smooth-nodes`` >= 10, on the first scene, every strategy, all
its frames): frame-to-frame PSNR changes at frames where a view's pair of nodes changes against the
others, and the working set's uploads. Writes JSON and an HTML page with the plots (embedded PNG)::

    .venv/bin/python benchmarks/placement_bench.py [--scenes stonehenge/paper,spheres/default,torus/default] \\
        [--most 8] [--frames 50] [--resolution 128] [--face-resolution 128] [--spp 16] [--smooth-nodes 12] \\
        [--cache-dir DIR] [--out benchmarks/out/placement_bench.json]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from harness.render.cache import Cache
from harness.placement.candidates import arc_positions, build_model
from harness.evaluate.config import RunConfig
from harness.evaluate.run import evaluate
from harness.outputs.html import ENV, figure_uri
from harness.placement.select import Placement, place, predict
from harness.render.mitsuba import render_node, validate_nodes
from harness.scene.spec import PathSpec, SceneSpec, load_scene, with_settings
from harness.render.variant import resolve_variant
from ibr.atomic import write_text_atomic
from ibr.camera import Vec3

METHODS = ("placed", "evenly spaced", "own")
"""The node sets compared: (a), (b), (c)."""
COUNT_STRATEGIES = ("mesh_layering", "positional_weighted")
"""Strategies the count sweep scores (its PSNR is the better one's); smoothness scores them all."""


def evenly_spaced(path: PathSpec, n: int) -> tuple[Vec3, ...]:
    """``n`` centres evenly spaced along the path's eyes by arc length, each in the middle of its share."""
    pos, _ = arc_positions(path, (np.arange(n) + 0.5) / n)
    return tuple(tuple(float(x) for x in p) for p in pos)


@dataclass(frozen=True)
class CountPoint:
    """One evaluation run of one node set."""

    scene: str
    """Scene/path."""
    method: str
    """One of `METHODS`."""
    nodes: int
    """Node count."""
    strategy: str
    """The best strategy of the run (by mean PSNR)."""
    psnr: float
    """Its mean PSNR, dB."""
    psnr_pooled: float
    """Its pooled PSNR, dB."""
    tears: float
    """Its mean tear coverage."""
    predicted_tears: float
    """The cost model's predicted tear coverage for the node set."""
    centers: tuple[tuple[float, float, float], ...]
    """The node centres."""


@dataclass(frozen=True)
class Timing:
    """Placement time of the chain on a scene's full path."""

    scene: str
    """Scene/path."""
    frames: int
    """Frames of the full path."""
    nodes: int
    """Nodes placed."""
    candidates: int
    """Candidates in the model."""
    points: int
    """Frame points in the model."""
    model_s: float
    """Cost model (casts and visibility), seconds."""
    selection_s: float
    """Lazy greedy and refinement, seconds."""
    cpu_s: float
    """CPU time of model and selection (this process), seconds: on a shared machine, the time it needs."""
    evaluations: int
    """Marginal gains lazy greedy computed."""
    plain_evaluations: int
    """What plain greedy would have computed."""


@dataclass(frozen=True)
class Smoothness:
    """Frame-to-frame PSNR changes of one strategy along a path through many nodes."""

    strategy: str
    """Strategy."""
    nodes: int
    """Nodes on the path."""
    method: str
    """How they were placed."""
    switches: int
    """Frames whose pair of nodes differs from the frame before."""
    jump_switch_db: float
    """Mean |PSNR change| from the frame before, at those frames, dB."""
    jump_other_db: float
    """The same at every other frame, dB."""
    jump_switch_max_db: float
    """Largest |PSNR change| at a switch, dB."""
    jump_other_max_db: float
    """Largest elsewhere, dB."""
    uploads: int
    """Node uploads of a `ibr.navigate.WorkingSet` walking the path with this strategy alone (the run's own count
    also holds its per-node measurements)."""


def _run(spec: SceneSpec, path: PathSpec, centers, strategies, *, variant: str, cache: Cache):
    placed = replace(spec, nodes=tuple(tuple(float(x) for x in c) for c in centers))
    validate_nodes(placed, variant=variant)
    config = RunConfig(strategies=tuple(strategies), noise_frames=1, timed_frames=1, workers=0)
    return evaluate(placed, path, config=config, variant=variant, cache=cache, progress=False)


def _point(name: str, method: str, result, predicted: float) -> CountPoint:
    best = max(result.strategies, key=lambda s: s.psnr.mean)
    return CountPoint(scene=name, method=method, nodes=len(result.nodes), strategy=best.name,
                      psnr=best.psnr.mean, psnr_pooled=best.psnr_pooled.value, tears=best.tear_coverage.mean,
                      predicted_tears=predicted, centers=tuple(n.center for n in result.nodes))


def _timed_chain(spec: SceneSpec, path: PathSpec, most: int, variant: str) -> tuple[Placement, Timing]:
    cpu = time.process_time()
    model = build_model(spec, path, variant=variant)
    chain = place(model, most)
    return chain, Timing(scene=f"{spec.name}/{path.name}", frames=path.frames, nodes=most,
                         candidates=len(model.candidates.positions), points=len(model.samples.points),
                         model_s=model.seconds, selection_s=chain.seconds, cpu_s=time.process_time() - cpu,
                         evaluations=chain.evaluations, plain_evaluations=chain.plain_evaluations)


def _eval_path(path: PathSpec, frames: int, size: int) -> PathSpec:
    w, h = path.resolution
    f = size / max(w, h)
    return replace(path, frames=min(frames, path.frames), resolution=(max(1, round(w * f)), max(1, round(h * f))))


def sweep(name: str, args, variant: str, cache: Cache) -> tuple[list[CountPoint], Timing, Placement]:
    """(a), (b) and (c) on one scene/path; the placement chain and its time."""
    scene, path_name = name.split("/")
    spec = load_scene(scene)
    path = spec.path(path_name)
    chain, timing = _timed_chain(spec, path, args.most, variant)
    small = with_settings(spec, face_resolution=args.face_resolution, spp=args.spp)
    walk = _eval_path(path, args.frames, args.resolution)
    points = []
    for n in range(1, args.most + 1):
        for method, centers in (("placed", chain.steps[n - 1].centers), ("evenly spaced", evenly_spaced(path, n))):
            predicted = predict(spec, chain.model, centers, variant=variant).tears
            result = _run(small, walk, centers, COUNT_STRATEGIES, variant=variant, cache=cache)
            points.append(_point(name, method, result, predicted))
            print(f"{name} {method} {n}: {points[-1].psnr:.2f} dB, tears {points[-1].tears:.4f} "
                  f"(predicted {predicted:.4f})", flush=True)
    own = predict(spec, chain.model, spec.nodes, variant=variant).tears
    points.append(_point(name, "own", _run(small, walk, spec.nodes, COUNT_STRATEGIES, variant=variant, cache=cache),
                         own))
    return points, timing, chain


def smoothness(name: str, chain: Placement, args, variant: str, cache: Cache) -> list[Smoothness]:
    """Every strategy along the full walk (at the reduced image sizes) through ``--smooth-nodes`` nodes."""
    scene, path_name = name.split("/")
    spec = load_scene(scene)
    path = spec.path(path_name)
    small = with_settings(spec, face_resolution=args.face_resolution, spp=args.spp)
    walk = _eval_path(path, path.frames, args.smooth_resolution)
    out = []
    for method, centers in (("placed", place(chain.model, args.smooth_nodes).final.centers),):
        result = _run(small, walk, centers, RunConfig().strategies, variant=variant, cache=cache)
        switch = np.array([set(a) != set(b) for a, b in zip(result.frame_nodes, result.frame_nodes[1:])])
        uploads = _walk_uploads(small, walk, centers, variant=variant, cache=cache)
        for s in result.strategies:
            jump = np.abs(np.diff([f.psnr.value for f in s.frames]))
            at, other = jump[switch], jump[~switch]
            stat = lambda a, f: float(f(a)) if a.size else float("nan")
            out.append(Smoothness(strategy=s.name, nodes=len(centers), method=method, switches=int(switch.sum()),
                                  jump_switch_db=stat(at, np.mean), jump_other_db=stat(other, np.mean),
                                  jump_switch_max_db=stat(at, np.max), jump_other_max_db=stat(other, np.max),
                                  uploads=uploads[s.name]))
    return out


def _walk_uploads(spec: SceneSpec, path: PathSpec, centers, *, variant: str, cache: Cache) -> dict[str, int]:
    """Per strategy, the uploads of a fresh `ibr.merge.Synthesizer` (its working set) rendering every frame."""
    from ibr.gl import get_context
    from ibr.merge import Synthesizer
    from ibr.triangulation import triangulate

    placed = replace(spec, nodes=tuple(tuple(float(x) for x in c) for c in centers))
    nodes = [render_node(placed, k, variant=variant, cache=cache) for k in range(len(centers))]
    meshes = [triangulate(n, method=RunConfig.method, max_error=RunConfig.max_error) for n in nodes]
    out = {}
    for strategy in RunConfig().strategies:
        with Synthesizer(get_context(), nodes, meshes) as syn:
            for i in range(path.frames):
                syn.render(path.camera(i), strategy)
            out[strategy] = syn.uploads
    return out


_PAGE = ENV.from_string("""{% extends "page.html" %}
{% block title %}Node placement benchmark{% endblock %}
{% block body %}
<h1>Node placement</h1>
<p>{{ sizes }}</p>
<h2>Quality against node count</h2>
<p>PSNR and pooled PSNR of the better of {{ strategies }}; tear coverage of that strategy. Lines: placed and
evenly spaced nodes; the marker: the scene's own nodes. Dashed: the cost model's predicted tears.</p>
<img src="{{ figure }}" alt="PSNR, pooled PSNR and tear coverage against node count">
<h2>Targets</h2>
<table><tr><th>target</th><th>measured</th><th>met</th></tr>
{% for t in targets %}<tr><td style="text-align:left">{{ t[0] }}</td><td>{{ t[1] }}</td><td>{{ t[2] }}</td></tr>
{% endfor %}</table>
<h2>Placement time (full paths, default cost model)</h2>
<table><tr><th>scene</th><th>frames</th><th>nodes</th><th>candidates</th><th>points</th><th>model s</th>
<th>selection s</th><th>CPU s</th><th>gains (lazy)</th><th>gains (plain greedy)</th></tr>
{% for t in timings %}<tr><td>{{ t.scene }}</td><td>{{ t.frames }}</td><td>{{ t.nodes }}</td><td>{{ t.candidates }}</td>
<td>{{ t.points }}</td><td>{{ num(t.model_s, 1) }}</td><td>{{ num(t.selection_s, 1) }}</td>
<td>{{ num(t.cpu_s, 1) }}</td>
<td>{{ t.evaluations }}</td>
<td>{{ t.plain_evaluations }}</td></tr>{% endfor %}</table>
<h2>Smoothness through many nodes</h2>
<p>|PSNR change| from the frame before, at frames whose pair of nodes changes (switch) and elsewhere.</p>
<table><tr><th>strategy</th><th>nodes</th><th>switches</th><th>mean at switch dB</th><th>mean elsewhere dB</th>
<th>max at switch dB</th><th>max elsewhere dB</th><th>uploads</th></tr>
{% for s in smooth %}<tr><td>{{ s.strategy }}</td><td>{{ s.nodes }}</td><td>{{ s.switches }}</td>
<td>{{ num(s.jump_switch_db, 3) }}</td><td>{{ num(s.jump_other_db, 3) }}</td><td>{{ num(s.jump_switch_max_db, 3) }}</td>
<td>{{ num(s.jump_other_max_db, 3) }}</td><td>{{ s.uploads }}</td></tr>{% endfor %}</table>
<h2>Runs</h2>
<table><tr><th>scene</th><th>method</th><th>nodes</th><th>strategy</th><th>PSNR</th><th>pooled</th><th>tears</th>
<th>predicted tears</th></tr>
{% for p in points %}<tr><td>{{ p.scene }}</td><td>{{ p.method }}</td><td>{{ p.nodes }}</td><td>{{ p.strategy }}</td>
<td>{{ num(p.psnr, 2) }}</td><td>{{ num(p.psnr_pooled, 2) }}</td><td>{{ percent(p.tears, 2) }}</td>
<td>{{ percent(p.predicted_tears, 2) }}</td></tr>{% endfor %}</table>
{% endblock %}
""")


def figure(points: list[CountPoint]) -> str:
    """One row per scene: PSNR, pooled PSNR and tears against node count."""
    scenes = list(dict.fromkeys(p.scene for p in points))
    fig = Figure(figsize=(14, 3.6 * len(scenes)), layout="constrained")
    axes = fig.subplots(len(scenes), 3, squeeze=False)
    colours = {"placed": "#3b6db3", "evenly spaced": "#d0802a", "own": "#222222"}
    for row, scene in zip(axes, scenes):
        for ax, (attr, label) in zip(row, (("psnr", "mean PSNR (dB)"), ("psnr_pooled", "pooled PSNR (dB)"),
                                           ("tears", "tear coverage"))):
            for method in METHODS:
                ps = sorted((p for p in points if p.scene == scene and p.method == method), key=lambda p: p.nodes)
                style = dict(color=colours[method], label=method)
                if method == "own":
                    ax.scatter([p.nodes for p in ps], [getattr(p, attr) for p in ps], s=90, marker="*", **style)
                else:
                    ax.plot([p.nodes for p in ps], [getattr(p, attr) for p in ps], marker="o", **style)
                    if attr == "tears":
                        ax.plot([p.nodes for p in ps], [p.predicted_tears for p in ps], ls="--", lw=0.8,
                                color=colours[method], label=f"{method}, predicted")
            ax.set_title(f"{scene}: {label}", fontsize=10)
            ax.set_xlabel("nodes")
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            ax.grid(alpha=0.3)
        row[2].legend(fontsize=7)
    return figure_uri(fig)


def targets(points: list[CountPoint], timings: list[Timing]) -> list[tuple[str, str, str]]:
    """The issue's targets: (what, measured, met)."""
    def at(scene, method, n):
        return next((p for p in points if p.scene == scene and p.method == method and p.nodes == n), None)

    rows = []
    for scene in dict.fromkeys(p.scene for p in points):
        counts = sorted({p.nodes for p in points if p.scene == scene and p.method == "placed" and p.nodes >= 2})
        lose = [n for n in counts if at(scene, "placed", n).tears >= at(scene, "evenly spaced", n).tears]
        rows.append((f"{scene}: placed beat evenly spaced on tears at every count >= 2",
                     "all" if not lose else f"not at {lose}", "yes" if not lose else "NO"))
    first = points[0].scene
    three, four = at(first, "placed", 3), at(first, "evenly spaced", 4)
    if three and four:
        rows.append((f"{first}: 3 placed reach the PSNR of 4 evenly spaced", f"{three.psnr:.2f} vs {four.psnr:.2f} dB",
                     "yes" if three.psnr >= four.psnr else "NO"))
    for t in timings:
        total = t.model_s + t.selection_s
        rows.append((f"{t.scene}: {t.nodes} nodes for {t.frames} frames under 60 s",
                     f"{total:.1f} s wall, {t.cpu_s:.1f} s CPU", "yes" if total < 60 else "NO"))
    return rows


def main(argv=None) -> int:
    """Run the sweeps and the smoothness check; write the JSON and the HTML page."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", default="stonehenge/paper,spheres/default,torus/default")
    p.add_argument("--most", type=int, default=8)
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--resolution", type=int, default=128)
    p.add_argument("--face-resolution", type=int, default=128)
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--smooth-nodes", type=int, default=12)
    p.add_argument("--smooth-resolution", type=int, default=64)
    p.add_argument("--cache-dir", type=Path, default=None)
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "out" / "placement_bench.json")
    args = p.parse_args(argv)
    variant, cache = resolve_variant(), Cache.default(args.cache_dir)
    points, timings, smooth = [], [], []
    t0 = time.perf_counter()
    for i, name in enumerate(args.scenes.split(",")):
        pts, timing, chain = sweep(name, args, variant, cache)
        points += pts
        timings.append(timing)
        if i == 0 and args.smooth_nodes >= 10:
            smooth = smoothness(name, chain, args, variant, cache)
    sizes = (f"Runs: {args.frames} frames of each path (the same walk), {args.resolution} px on the long side, faces "
             f"{args.face_resolution} px, {args.spp} spp; smoothness: every frame at {args.smooth_resolution} px, "
             f"{args.smooth_nodes} placed nodes. Bench wall time {time.perf_counter() - t0:.0f} s ({variant}).")
    doc = {"sizes": sizes, "variant": variant, "points": [dataclasses.asdict(x) for x in points],
           "timings": [dataclasses.asdict(x) for x in timings], "smoothness": [dataclasses.asdict(x) for x in smooth],
           "targets": targets(points, timings)}
    html = _PAGE.render(sizes=sizes, strategies=" and ".join(COUNT_STRATEGIES), figure=figure(points),
                        targets=doc["targets"], timings=timings, smooth=smooth, points=points)
    write_text_atomic(args.out, json.dumps(doc, indent=1) + "\n")
    write_text_atomic(args.out.with_suffix(".html"), html)
    for row in doc["targets"]:
        print(" | ".join(row))
    print(f"{args.out}, {args.out.with_suffix('.html')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
