"""``ibr-harness run``: score every strategy on a path; metrics.json, frames.csv, report.html and report.md."""
from __future__ import annotations

import argparse
from pathlib import Path

from harness import jobs
from harness.cli import options
from harness.outputs import images
from harness.outputs.folders import OutputDir, default_out
from harness.outputs import report  # its lazy face: the tables load when a run is summed up


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", nargs="?", default="stonehenge", help="built-in scene or scene TOML (default stonehenge)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: ./reports/<scene>/<path>/ under the current folder)")
    options.add_nodes_auto(p)
    options.add_quality(p)
    options.add_evaluation(p)


def run(args: argparse.Namespace) -> int:
    """Score every strategy on a path and write its files."""
    options.start(args)
    named = options.scene(args)
    # --out, else ./reports/<scene>/<path>/ under the current folder (both names plain: checked by the spec)
    out = OutputDir(args.out or default_out(named.name, named.path(args.path).name)).refuse_links(images.FOLDER)
    named = options.nodes_as_asked(args, named, named.path(args.path), out)
    prepared, result = options.evaluate_as_asked(args, named, out)
    html = jobs.write_run(out, result)
    print(f"{prepared.spec.name}/{prepared.path.name}: {summary_line(result)}; report: {html}")
    return 0


def summary_line(result) -> str:
    """The run in a line: the best strategy (`_best_text`) and the noise floor (`_floor_text`)."""
    return f"{_best_text(result)}; {_floor_text(result)}"


def _best_text(result) -> str:
    """The best strategy by mean PSNR, its interval and the effective frames it rests on."""
    best = report.best_strategy(result)
    if best is None:
        return f"best {result.strategies[0].name}, PSNR undefined over {result.frames} frames"
    e = best.psnr
    ci = "" if e.lo is None else f" [{e.lo:.2f}, {e.hi:.2f}]"
    eff = "" if e.n_eff is None else f", {e.n_eff:.1f} effective"
    return f"best {best.name}, PSNR {e.mean:.2f} dB{ci} over {result.frames} frames{eff}"


def _floor_text(result) -> str:
    """The noise floor and where a perfect synthesis would sit, or why there is none."""
    floor, perfect = result.noise_floor.psnr_pooled, result.noise_floor.perfect_psnr
    if floor.value is None:
        return f"noise floor undefined ({floor.reason})"
    text = f"noise floor {floor.value:.2f} dB pooled"
    return text if perfect.value is None else f"{text}, a perfect synthesis {perfect.value:.2f} dB"
