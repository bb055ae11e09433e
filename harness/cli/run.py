"""``ibr-harness run``: score every strategy on a path; metrics.json, frames.csv, report.html and report.md."""
from __future__ import annotations

import argparse
from pathlib import Path

from harness import jobs
from harness.cli import options
from harness.outputs import images
from harness.outputs.folders import OutputDir, default_out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", nargs="?", default="stonehenge", help="built-in scene or scene TOML (default stonehenge)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: ./reports/<scene>/<path>/ under the current folder)")
    options.add_nodes_auto(p)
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
    best = max(result.strategies, key=lambda s: -1e300 if s.psnr.mean is None else s.psnr.mean)
    ci = "" if best.psnr.lo is None else f" [{best.psnr.lo:.2f}, {best.psnr.hi:.2f}]"
    psnr = "undefined" if best.psnr.mean is None else f"{best.psnr.mean:.2f} dB"
    print(f"{prepared.spec.name}/{prepared.path.name}: best {best.name}, PSNR {psnr}{ci} over {result.frames} frames "
          f"(noise floor {result.noise_floor.psnr.mean or float('nan'):.2f} dB); report: {html}")
    return 0
