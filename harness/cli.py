"""The ``ibr-harness`` command line.

Each subcommand is one ``cmd_<name>(args) -> int`` function plus one ``_add_<name>(sub)`` parser
block listed in ``SUBCOMMANDS``; `main` turns every `UserError` (and ``ValueError`` from a bad
file) into one line on stderr with exit status 2.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


REPO_ROOT = Path(__file__).resolve().parent.parent
PROG = "ibr-harness"


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant (default: llvm_ad_rgb if it works here, else scalar_rgb)")
    p.add_argument("--cache-dir", type=Path, default=None,
                   help="render cache folder (default: $IBR_HARNESS_CACHE or .cache/ibr-harness)")
    p.add_argument("--no-cache", action="store_true", help="render everything, store nothing")


def _cache(args):
    from harness.cache import Cache

    return Cache.default(args.cache_dir, enabled=not args.no_cache)


# ---- scenes -------------------------------------------------------------------------------

def cmd_scenes(args) -> int:
    """Describe every built-in scene."""
    from harness.scenes import describe
    from harness.spec import builtin_names, load_scene

    for name in builtin_names():
        print(describe(load_scene(name)))
    return 0


def _add_scenes(sub) -> None:
    p = sub.add_parser("scenes", help="list the built-in scenes")
    _add_common(p)
    p.set_defaults(func=cmd_scenes)


# ---- render -------------------------------------------------------------------------------

def cmd_render(args) -> int:
    """Render (or take from the cache) the nodes and ground truth of a scene's paths."""
    from tqdm import tqdm

    from harness.render import needed_faces, render_node, render_truth, skipped_names, validate_nodes, write_frame
    from harness.spec import load_scene
    from harness.variant import resolve_variant
    from ibr.node import write_node

    spec = load_scene(args.scene)
    paths = [spec.path(args.path)] if args.path else list(spec.paths)
    variant = resolve_variant(args.variant)
    validate_nodes(spec, variant=variant)  # every input check happens before anything is written
    faces = needed_faces(spec, paths[0], variant=variant) if args.path else [(True,) * 6] * len(spec.nodes)
    out = args.out or REPO_ROOT / "reports" / spec.name
    for k, f in enumerate(faces):
        if not all(f):
            print(f"node {k}: skipped faces {skipped_names(f)} (not seen by path {paths[0].name!r})")
    cache = _cache(args)
    total = sum(sum(f) for f in faces) + sum(p.frames for p in paths)
    with tqdm(total=total, desc=f"render {spec.name}", unit="img", disable=None) as bar:
        for k, f in enumerate(faces):
            node = render_node(spec, k, faces=f, variant=variant, cache=cache, progress=bar.update)
            write_node(out / "nodes" / f"{k}.exr", node)
        for p in paths:
            for i, cam in enumerate(p.cameras()):
                write_frame(out / "truth" / p.name / f"{i:04d}.exr",
                            render_truth(spec, cam, variant=variant, cache=cache))
                bar.update(1)
    s = cache.stats
    print(f"{spec.name}: {s.misses} rendered, {s.hits} from cache ({variant}); "
          f"{len(faces)} node(s) and {sum(p.frames for p in paths)} truth frame(s) in {out}")
    return 0


def _add_render(sub) -> None:
    p = sub.add_parser("render", help="render a scene's nodes and ground-truth frames")
    p.add_argument("scene", help="built-in scene name or a scene TOML file")
    p.add_argument("--path", default=None, help="only this path's frames (and only the node faces it can see)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: reports/<scene>/)")
    _add_common(p)
    p.set_defaults(func=cmd_render)


# ---- entry point --------------------------------------------------------------------------

SUBCOMMANDS = (_add_scenes, _add_render)
"""Parser blocks, one per subcommand; add yours here."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(prog=PROG, description="IBR scene synthesis and ground-truth harness")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv=None) -> int:
    """Run the command line; returns the exit status (2 for bad input, 130 on Ctrl-C)."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as e:  # UserError, and ValueError from ibr for a bad file
        print(f"{PROG}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; outputs written so far are complete, the cache keeps finished images",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
