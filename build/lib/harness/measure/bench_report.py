"""bench.html and bench.json of a `harness.measure.bench.BenchResult`: figures, template, atomic writing.

Like `harness.outputs.report` for a run: every figure is drawn with matplotlib (Agg, without pyplot's global
state) and embedded as a base64 PNG data URI, so bench.html needs no other file, network or script.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from harness.measure.bench import TARGETS, BenchPoint, BenchResult, Headline, bench_document
from harness.outputs.html import ENV, figure_uri, num, place_labels
from harness.outputs.folders import check_folder
from harness.outputs.store import write_json
from ibr.atomic import write_text_atomic
from ibr.merge import PAPER_STRATEGIES, STRATEGIES

_MARKERS = {128: "s", 256: "o", 512: "D"}
_PLAIN = FuncFormatter(lambda x, _: f"{x:g}")


def pareto_figure(points: Sequence[BenchPoint]) -> str:
    """ms per frame against mean PSNR, SSIM and FLIP, one point per configuration, fronts joined."""
    fig = Figure(figsize=(15, 5), layout="constrained")
    axes = fig.subplots(1, 3)
    colours = colormaps["tab10"].colors
    fronts = []
    for ax, (metric, flag, label) in zip(axes, (("psnr", "pareto", "mean PSNR (dB) \u2191"),
                                               ("ssim", "pareto_ssim", "mean SSIM \u2191"),
                                               ("flip", "pareto_flip", "mean FLIP \u2193"))):
        for p in points:
            y, on_front = getattr(p, metric), getattr(p, flag)
            if y is None:
                continue
            c = colours[STRATEGIES.index(p.strategy) % 10]
            ax.scatter(p.ms_per_frame, y, marker=_MARKERS.get(p.face_resolution, "^"),
                       s=60 if on_front else 28, facecolors=c if p.nodes == 2 else "none", edgecolors=c,
                       linewidths=1.5 if on_front else 0.8, zorder=3)
            if p.error_space == "path":
                ax.scatter(p.ms_per_frame, y, marker="o", s=170, facecolors="none", edgecolors="k", linewidths=0.8,
                           zorder=3)
        front = sorted(((p.ms_per_frame, getattr(p, metric), p) for p in points if getattr(p, flag)),
                       key=lambda f: f[:2])
        if front:
            ax.step([f[0] for f in front], [f[1] for f in front], where="post", color="0.3", lw=1.2, ls="--",
                    zorder=2)
        ax.set_xscale("log")
        for axis in (ax.xaxis.set_major_formatter, ax.xaxis.set_minor_formatter):
            axis(_PLAIN)
        ax.tick_params(axis="x", which="minor", labelsize=7)
        ax.set_xlabel("ms per synthesized frame (log) \u2190 faster")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
        fronts.append((ax, front))
    handles = [axes[0].scatter([], [], color=colours[i % 10], label=s) for i, s in enumerate(STRATEGIES)]
    handles += [axes[0].scatter([], [], marker=m, color="0.4", label=f"{r} px faces") for r, m in _MARKERS.items()]
    handles.append(axes[0].scatter([], [], facecolors="none", edgecolors="0.4", label="1 node (hollow)"))
    handles.append(axes[0].scatter([], [], marker="o", s=170, facecolors="none", edgecolors="k",
                                   label="bound in view px (ringed)"))
    fig.legend(handles=handles, loc="outside upper center", ncols=5, fontsize=8, frameon=False)
    for ax, front in fronts:  # once every axis is drawn: the labels are placed in the final layout
        if front:
            place_labels(ax, [(x, y) for x, y, _ in front], [f"{p.label}, {p.nodes}n" for *_, p in front], fontsize=7)
    return figure_uri(fig)


def fps_figure(headline: Headline) -> str:
    """Our fps next to the paper's, per paper strategy (log scale)."""
    fig = Figure(figsize=(7, 3.8), layout="constrained")
    ax = fig.subplots()
    x = np.arange(len(PAPER_STRATEGIES))
    ours = [headline.fps[s] for s in PAPER_STRATEGIES]
    paper = [headline.paper_fps[s] for s in PAPER_STRATEGIES]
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


def time_figure(result: BenchResult) -> str:
    """Mitsuba's ms per frame against each strategy's, and the end-to-end run times against targets."""
    fig = Figure(figsize=(11, 3.8), layout="constrained")
    left, right = fig.subplots(1, 2)
    paper = result.paper_points
    names = ["Mitsuba render"] + [p.strategy for p in paper]
    vals = [result.render.ms_per_frame] + [p.ms_per_frame for p in paper]
    left.barh(names, vals, color=["#b33b3b"] + ["#3b6db3"] * (len(names) - 1))
    for y, x in enumerate(vals):
        left.annotate(f"{x:.1f}", (x, y), xytext=(3, 0), textcoords="offset points", va="center", fontsize=8)
    left.set_xlabel("ms per frame (median)")
    left.invert_yaxis()
    left.grid(alpha=0.3, axis="x", which="both")
    runs = {"cold": result.headline.cold_run_s, "warm": result.headline.warm_run_s}
    right.bar(list(runs), list(runs.values()), color="#3b6db3")
    for i, (k, s) in enumerate(runs.items()):
        right.hlines(TARGETS[f"{k}_run_s"], i - 0.4, i + 0.4, color="#b33b3b", ls="--", lw=1.2)
        right.annotate(f"{s:.1f} s", (i, s), ha="center", va="bottom", fontsize=8)
    right.set_ylabel("ibr-harness run, s (red: target)")
    return figure_uri(fig)


_HTML = ENV.get_template("bench.html.j2")


def _headline_rows(h: Headline, *, quick: bool) -> list[tuple[str, str, str, str]]:
    """(measure, ours, target, met) of the headline table; ``quick``: the targets are not measured (tiny sizes)."""
    met = h.targets_met
    at_size = lambda k: "yes" if met[k] else "NO"
    yes = lambda k: "not measured (--quick)" if quick else at_size(k)
    return [
        (f"synthesis vs render ({h.synthesis_vs_render_strategy}, slowest)", f"{h.synthesis_vs_render:.1f}x",
         f">= {TARGETS['synthesis_vs_render']:g}x", yes("synthesis_vs_render")),
        ("warm ibr-harness run", num(h.warm_run_s, 1) + " s", f"<= {TARGETS['warm_run_s']:g} s", yes("warm_run_s")),
        ("cold ibr-harness run", num(h.cold_run_s, 1) + " s", f"<= {TARGETS['cold_run_s']:g} s", yes("cold_run_s")),
        ("reprojection vs the plain draw (one node, 30K triangles, 256\u00b2)", f"{h.reprojection_vs_floor:.2f}x",
         f"<= {TARGETS['reprojection_vs_floor']:g}x", at_size("reprojection_vs_floor")),  # the paper's sizes in either mode
        ("scoring, ms per frame (every strategy and the reference)", num(h.scoring_ms_per_frame, 1), "", ""),
    ] + [(f"fps {s}", f"{h.fps[s]:.1f}", f"paper {h.paper_fps[s]}", "") for s in PAPER_STRATEGIES]


def render_bench_html(result: BenchResult) -> str:
    """The self-contained bench.html of ``result``."""
    h = result.headline
    fps_rows = [(s, h.paper_fps[s], h.fps[s]) for s in PAPER_STRATEGIES]
    return _HTML.render(d=result, headline=_headline_rows(h, quick=result.quick), fps_rows=fps_rows, pareto=pareto_figure(result.points),
                        fps=fps_figure(h), times=time_figure(result))


def write_bench(result: BenchResult, out_dir: Path) -> tuple[Path, Path]:
    """Write ``out_dir/bench.json`` and ``out_dir/bench.html`` (each atomically); returns both paths."""
    out_dir = Path(out_dir)
    check_folder(out_dir, "output folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    html = render_bench_html(result)  # drawn before anything is written: a failure leaves the old files
    write_json(out_dir / "bench.json", bench_document(result))
    write_text_atomic(out_dir / "bench.html", html)
    return out_dir / "bench.json", out_dir / "bench.html"
