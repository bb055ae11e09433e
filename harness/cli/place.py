"""``ibr-harness place``: nodes placed for a path, written as a scene TOML."""
from __future__ import annotations

import argparse
from pathlib import Path

from harness import jobs
from harness.cli import options
from harness.errors import UserError
from harness.outputs.folders import check_file
from harness.placement.candidates import build_model
from harness.placement.scene_toml import load_for_placement, write_placed
from harness.placement.select import AUTO_MAX_NODES, MAX_PLACED, Goal, describe_placement, place_for
from harness.render.mitsuba import validate_path
from harness.render.variant import resolve_variant


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="built-in scene or scene TOML (its own [[node]] tables, if any, are replaced)")
    p.add_argument("--path", default=None, help="camera path to place nodes for (default: the scene's first)")
    p.add_argument("--nodes", type=int, default=None, help=f"place exactly this many nodes (1..{MAX_PLACED})")
    p.add_argument("--target-db", type=float, default=None,
                   help="the fewest nodes whose run reaches this pooled PSNR (best strategy), predicted from "
                        "coverage and verified by runs")
    p.add_argument("--max-tears", type=float, default=None,
                   help="the fewest nodes whose predicted tear coverage is at most this fraction (e.g. 0.01)")
    p.add_argument("--max-nodes", type=int, default=AUTO_MAX_NODES,
                   help="most nodes --target-db or --max-tears may place (default %(default)s)")
    p.add_argument("--out", type=Path, required=True,
                   help="the scene TOML to write: the input's, its nodes replaced (its mitsuba path still resolves)")
    p.add_argument("--strategies", default=None, help="strategies --target-db's runs score (default: all)")
    options.add_plugins(p)
    options.add_common(p)


def _show(v) -> None:
    guess = "" if v.predicted_db is None else f" (predicted {v.predicted_db:.2f} dB)"
    print(f"  {v.nodes} node(s): {v.strategy} {v.psnr_db:.2f} dB{guess}")


def run(args: argparse.Namespace) -> int:
    """Place nodes for a path and write the scene with them; exit 1 if a target was not reached."""
    if args.out.suffix != ".toml":  # before any work: the cost model alone takes a while
        raise UserError(f"--out {args.out} must be a .toml file (the placed scene)")
    options.start(args)
    goal = Goal(nodes=args.nodes, target_db=args.target_db, max_tears=args.max_tears, max_nodes=args.max_nodes)
    check_file(args.out, "--out")
    spec = load_for_placement(args.scene)
    path = spec.path(args.path)
    variant = resolve_variant(args.variant)
    validate_path(spec, path, variant=variant)
    model = build_model(spec, path, variant=variant)
    placement = place_for(model, goal)
    selection, met, note = placement.final, True, ""
    if goal.max_tears is not None:
        met = selection.tears <= goal.max_tears
    elif goal.target_db is not None:
        search = jobs.psnr_search(spec, path, placement, goal.target_db, config=options.run_config(args),
                                  variant=variant, cache=options.cache(args), quiet=args.quiet, show=_show)
        selection, met = search.selection, search.met
        db = next(r.psnr_db for r in search.runs if r.nodes == len(selection.centers))
        note = f"\nMeasured by `ibr-harness run`: best strategy pooled PSNR {db:.2f} dB (target {goal.target_db:g} dB)."
    write_placed(spec, selection.centers, args.out, describe_placement(placement, selection, path) + note)
    seconds = model.seconds + placement.seconds
    print(f"{spec.name}/{path.name}: {len(selection.centers)} node(s) placed in {seconds:.1f} s, "
          f"predicted coverage {selection.coverage:.2%} (tears {selection.tears:.2%})"
          + ("" if met else "; the target was NOT reached with the most nodes allowed (raise --max-nodes)")
          + f"; scene: {args.out}")
    return 0 if met else 1
