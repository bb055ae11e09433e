"""``ibr-harness score``: a view-synthesis method's own images of a path, scored against the same truth as the
strategies (every metric, the regions, the budget, dependence-aware intervals, paired comparisons); the same
metrics.json, frames.csv and report as ``run``."""
from __future__ import annotations

import argparse
from pathlib import Path

from harness import jobs
from harness.cli import options
from harness.cli.run import summary_line
from harness.errors import UserError
from harness.evaluate.config import REFERENCE
from harness.evaluate.methods import LIST_FILE, MethodImages, find_images
from harness.outputs import images
from harness.outputs.folders import OutputDir, default_out
from harness.scene.spec import load_scene
from ibr.strategies import STRATEGIES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="built-in scene or scene TOML whose path the images show")
    p.add_argument("--images", action="append", type=Path, default=[], required=True, metavar="DIR",
                   help="a method's images, one per frame of --path: PNG (sRGB) or EXR (linear), named by frame "
                        f"index (0000.png) or listed in frame order in DIR/{LIST_FILE}; repeatable, one --name each")
    p.add_argument("--name", action="append", default=[], metavar="METHOD",
                   help="the method's name in the outputs, one per --images in the same order")
    p.add_argument("--image-type", default=None, metavar="png|exr",
                   help="read only the folders' files of this kind (where a folder holds both, as --save-images "
                        "writes them)")
    p.add_argument("--with-strategies", action="store_true",
                   help="also show the built-in strategies (--strategies) on the same frames, and compare with them")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: ./reports/<scene>/<path>/score/ under the current folder)")
    options.add_evaluation(p)


def _pairs(args: argparse.Namespace) -> list[tuple[Path, str]]:
    """(folder, name) of each method, checked: one name per folder, names distinct and not a strategy's."""
    if len(args.name) != len(args.images):
        raise UserError(f"{len(args.images)} --images and {len(args.name)} --name: give each --images DIR its "
                        "--name METHOD, in the same order")
    taken = set(STRATEGIES) | {REFERENCE}
    for k, name in enumerate(args.name):
        if name in taken:
            raise UserError(f"--name {name!r} is a built-in strategy's or the reference's name; name the method "
                            "otherwise")
        if name in args.name[:k]:
            raise UserError(f"--name {name!r} is given twice; give each method its own name")
    return list(zip(args.images, args.name))


def run(args: argparse.Namespace) -> int:
    """Score each method's images (and, with --with-strategies, the strategies) and write the run's files."""
    options.start(args)
    pairs = _pairs(args)
    named = load_scene(args.scene)
    path = named.path(args.path)
    out = OutputDir(args.out or default_out(named.name, path.name, "score")).refuse_links(images.FOLDER)

    def methods(prepared: jobs.PreparedRun) -> tuple[MethodImages, ...]:
        return tuple(find_images(folder, name, frames=prepared.path.frames, kind=args.image_type) for folder, name in pairs)

    prepared, result = options.evaluate_as_asked(args, named, out, methods=methods,
                                                 show_strategies=args.with_strategies)
    html = jobs.write_run(out, result)
    print(f"{prepared.spec.name}/{prepared.path.name}: {summary_line(result)}; report: {html}")
    return 0
