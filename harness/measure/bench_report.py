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
from matplotlib.ticker import FuncFormatter, NullFormatter

from harness.measure.bench import TARGETS, BenchPoint, BenchResult, Headline, bench_document
from harness.measure.levers import LEVERS_NOTE, LeverPoint
from harness.measure.scaling import FACTORS, SIZES, ScalingResult, fit_slope, scaling_document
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


def levers_figure(levers: Sequence[LeverPoint]) -> str:
    """Each lever's warm run time and synthesis time per frame against its best pooled PSNR."""
    fig = Figure(figsize=(11, 3.8), layout="constrained")
    axes = fig.subplots(1, 2)
    shown = [p for p in levers if p.best_pooled_psnr is not None]
    for ax, (key, label) in zip(axes, (("warm_run_s", "warm ibr-harness run, s"),
                                       ("ms_synthesis", "synthesis ms per frame (best strategy)"))):
        points = [(getattr(p, key), p.best_pooled_psnr, p.lever) for p in shown if getattr(p, key) is not None]
        ax.scatter([x for x, _, _ in points], [y for _, y, _ in points], color="#3b6db3", zorder=3)
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(_PLAIN)
        ax.xaxis.set_minor_formatter(_PLAIN)
        ax.tick_params(axis="x", which="minor", labelsize=7)
        ax.set_xlabel(f"{label} (log) \u2190 faster")
        ax.set_ylabel("best pooled PSNR (dB) \u2191")
        ax.grid(alpha=0.3, which="both")
        place_labels(ax, [(x, y) for x, y, _ in points], [name for *_, name in points], fontsize=7)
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
                        fps=fps_figure(h), times=time_figure(result),
                        levers=levers_figure(result.levers), levers_note=LEVERS_NOTE)


def write_bench(result: BenchResult, out_dir: Path) -> tuple[Path, Path]:
    """Write ``out_dir/bench.json`` and ``out_dir/bench.html`` (each atomically); returns both paths."""
    out_dir = Path(out_dir)
    check_folder(out_dir, "output folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    html = render_bench_html(result)  # drawn before anything is written: a failure leaves the old files
    write_json(out_dir / "bench.json", bench_document(result))
    write_text_atomic(out_dir / "bench.html", html)
    return out_dir / "bench.json", out_dir / "bench.html"


def _fit_line_points(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The log-log least-squares line through (x, y) over x's range; None where the slope is undefined (as
    `harness.measure.scaling.fit_slope`: any cost not positive), so no line stands for a slope the table lacks."""
    if fit_slope(x, y) is None:
        return None
    slope, icept = np.polyfit(np.log(x), np.log(y), 1)
    xs = np.geomspace(x.min(), x.max(), 32)
    return xs, np.exp(icept + slope * np.log(xs))


def _scaling_series(name: str, f: dict) -> tuple[tuple[str, list, float | None], ...]:
    """(label, costs, slope) of wall and CPU: the total time for frames, the cost per frame otherwise."""
    if name == "frames":
        return (("wall", [p["wall_s"][-1] for p in f["points"]], f["slope"]),
                ("CPU", [p["cpu_s"][-1] for p in f["points"]], f["cpu_slope"]))
    return (("wall", [p["wall_per_frame_s"] for p in f["points"]], f["slope"]),
            ("CPU", [p["cpu_per_frame_s"] for p in f["points"]], f["cpu_slope"]))


def scaling_figure(table: dict) -> str:
    """One log-log panel per factor of a ``scaling`` table: wall (filled) and CPU (hollow) cost against size, each
    with its fitted line and slope in the legend."""
    fig = Figure(figsize=(16, 3.6), layout="constrained")
    axes = fig.subplots(1, len(FACTORS))
    for ax, name in zip(axes, FACTORS):
        f = table["factors"][name]
        x = np.asarray([p["value"] for p in f["points"]], dtype=np.float64)
        ax.set_title(name.replace("_", " "), fontsize=10)
        shown = 0
        for (label, ys, slope), colour, face in zip(_scaling_series(name, f), ("#3b6db3", "#b33b3b"),
                                                    ("#3b6db3", "none")):
            y = np.asarray([np.nan if v is None else v for v in ys], dtype=np.float64)
            ok = y > 0  # a marginal cost lost in the noise has no place on a log axis
            shown += int(ok.sum())
            line = _fit_line_points(x, y)
            legend = f"{label}: slope {num(slope, 2)}"
            ax.scatter(x[ok], y[ok], facecolors=face, edgecolors=colour, zorder=3, label=None if line else legend)
            if line is not None:
                ax.plot(*line, color=colour, lw=1.2, label=legend)
        if not shown:
            ax.text(0.5, 0.5, "no positive cost\n(lost in the timing noise)", ha="center", va="center",
                    transform=ax.transAxes, fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
            continue
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.yaxis.set_major_formatter(_PLAIN)
        ax.yaxis.set_minor_formatter(_PLAIN)
        ax.tick_params(axis="y", which="both", labelsize=7)
        ticks = [f"{round(v ** 0.5)}x{round(v ** 0.5)}" if name == "face_resolution" else p["label"].split(" ")[0]
                 for v, p in zip(x, f["points"])]
        ax.set_xticks(x, ticks, fontsize=7)
        ax.set_xlabel(f"{SIZES[name]} (log)", fontsize=8)
        ax.set_ylabel("total s (log)" if name == "frames" else "s per frame (log)", fontsize=8)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    return figure_uri(fig)


def render_scaling_html(doc: dict) -> str:
    """The self-contained scaling.html of a scaling.json document."""
    return _HTML.render(d=doc, scaling_only=True, scaling=doc["scaling"], scaling_plot=scaling_figure(doc["scaling"]))


def write_scaling(result: ScalingResult, out_dir: Path) -> tuple[Path, Path]:
    """Write ``out_dir/scaling.json`` and ``out_dir/scaling.html`` (each atomically); returns both paths."""
    out_dir = Path(out_dir)
    check_folder(out_dir, "output folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = scaling_document(result)
    html = render_scaling_html(doc)  # drawn before anything is written: a failure leaves the old files
    write_json(out_dir / "scaling.json", doc)
    write_text_atomic(out_dir / "scaling.html", html)
    return out_dir / "scaling.json", out_dir / "scaling.html"
