"""``ibr-harness render``: a scene's nodes and ground truth, rendered or from the cache, written out."""
from __future__ import annotations

import argparse
from pathlib import Path

from harness import jobs
from harness.cli import options
from harness.outputs.folders import OutputDir, default_out
from harness.render import cluster
from harness.scene.spec import with_settings


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="built-in scene name or a scene TOML file")
    p.add_argument("--path", default=None, help="only this path's frames (and only the node faces it can see)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: ./reports/<scene>/ under the current folder)")
    options.add_nodes_auto(p)
    options.add_quality(p)
    options.add_common(p)
    options.add_scheduler(p)


def run(args: argparse.Namespace) -> int:
    """Render (or take from the cache) the nodes and ground truth of a scene's paths."""
    options.start(args)
    spec = with_settings(options.scene(args), face_resolution=options.quality(args).face_resolution)
    paths = [spec.path(args.path)] if args.path else list(spec.paths)
    out = OutputDir(args.out or default_out(spec.name)).refuse_links("nodes", "truth")
    spec = options.nodes_as_asked(args, spec, spec.path(args.path), out)
    cache = options.cache(args)
    nodes = options.node_renders(args, spec, paths, out, cache, seen_by=paths[0] if args.path else None)
    spec, faces, sizes, variant = nodes.spec, nodes.faces, nodes.sizes, nodes.variant
    cache = cluster.prefetch_render(args.scheduler, spec, faces, sizes, paths, variant=variant, cache=cache, quiet=args.quiet,
                                    scheduler_timeout=args.scheduler_timeout)
    stale = jobs.write_renders(spec, faces, sizes, paths, variant=variant, cache=cache, out=out, quiet=args.quiet)
    s = cache.stats
    print(f"{spec.name}: {s.misses} rendered, {s.hits} from cache ({variant}); "
          f"{len(faces)} node(s) and {sum(p.frames for p in paths)} truth frame(s) in {out.root}"
          + (f"; removed {len(stale)} file(s) of an earlier run" if stale else ""))
    return 0

