"""``ibr-harness export``: a scene's node faces as a training set and a path's frames as the test split, for
methods that run outside ibr (nerfstudio, COLMAP, or the images alone)."""
from __future__ import annotations

import argparse
from pathlib import Path

from harness.cli import options
from harness.errors import UserError
from harness.outputs.export import DEFAULT_POINTS, FORMATS, SUBFOLDERS, export_dataset
from harness.outputs.folders import OutputDir, default_out
from harness.render import cluster


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="built-in scene name or a scene TOML file")
    p.add_argument("--path", default=None, help="camera path whose frames are the test split (default: the first)")
    # Checked in `run`, not by argparse's choices: a bad value is then one line and exit 2, like all bad input.
    p.add_argument("--format", default="nerfstudio", metavar="FORMAT",
                   help=f"{' | '.join(FORMATS)}: transforms.json, a COLMAP text model (sparse/0, sparse/test), or "
                        "the images, depth and masks alone (default %(default)s)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: ./reports/<scene>/export/ under the current folder)")
    p.add_argument("--with-truth", action="store_true",
                   help="also the test frames' ground-truth images, depth and masks (rendered or from the cache)")
    # An int, range-checked in `run` (one line, exit 2), like --format.
    p.add_argument("--points", type=int, default=DEFAULT_POINTS, metavar="N",
                   help="--format colmap: at most N points in sparse/0/points3D.txt, back-projected from the "
                        "faces' depth on an even pixel grid (0: an empty points3D.txt; default %(default)s)")
    options.add_nodes_auto(p)
    options.add_common(p)
    options.add_scheduler(p)


def run(args: argparse.Namespace) -> int:
    """Export the scene's rendered node faces (those the path can see) and the path's cameras."""
    options.start(args)
    if args.format not in FORMATS:
        raise UserError(f"--format {args.format!r} is not one of {', '.join(FORMATS)}; pass one of them")
    if args.points < 0:
        raise UserError(f"--points {args.points} is negative; pass 0 (an empty points3D.txt) or more")
    spec = options.scene(args)
    path = spec.path(args.path)
    out = OutputDir(args.out or default_out(spec.name, "export")).refuse_links(*SUBFOLDERS)
    spec = options.nodes_as_asked(args, spec, path, out)
    cache = options.cache(args)
    nodes = options.node_renders(args, spec, [path], out, cache, seen_by=path)
    spec, faces, sizes, variant = nodes.spec, nodes.faces, nodes.sizes, nodes.variant
    truth_paths = [path] if args.with_truth else []
    cache = cluster.prefetch_render(args.scheduler, spec, faces, sizes, truth_paths, variant=variant, cache=cache,
                                    quiet=args.quiet, scheduler_timeout=args.scheduler_timeout)
    done = export_dataset(spec, path, faces, sizes, fmt=args.format, with_truth=args.with_truth, variant=variant,
                          cache=cache, out=out, points=args.points, quiet=args.quiet)
    s, points = cache.stats, (f", {done.points} point(s)" if args.format == "colmap" else "")
    print(f"{spec.name}/{path.name}: {done.faces} training face(s), {done.frames} test camera(s)"
          f"{' with truth' if done.truth else ''}{points} as {args.format} in {out.root}; {s.misses} rendered, "
          f"{s.hits} from cache ({variant})"
          + (f"; removed {len(done.removed)} file(s) of an earlier export" if done.removed else ""))
    return 0
