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


# ---- run and check -------------------------------------------------------------------------

def _add_evaluation(p: argparse.ArgumentParser) -> None:
    p.add_argument("--path", default=None, help="camera path (default: the scene's first)")
    p.add_argument("--strategies", default=None,
                   help="comma-separated strategies (default: all of them)")
    p.add_argument("--method", default="bottomup", help="triangulation method: topdown, bottomup or grid")
    p.add_argument("--max-error", type=float, default=0.5, help="triangulation error bound, pixels (default 0.5)")
    p.add_argument("--face-resolution", type=int, default=None, help="override the scene's cube face size")
    p.add_argument("--spp", type=int, default=None, help="override the scene's samples per pixel")
    p.add_argument("--workers", type=int, default=1, help="scoring processes (default 1; 0 scores in-process)")
    _add_common(p)


def _evaluate(args):
    """Load, validate and evaluate what ``args`` asks for; returns (spec, path, result)."""
    from harness.evaluate import RunConfig, evaluate, with_settings
    from harness.render import validate_nodes
    from harness.spec import load_scene
    from harness.variant import resolve_variant

    spec = with_settings(load_scene(args.scene), face_resolution=args.face_resolution, spp=args.spp)
    path = spec.path(args.path)
    strategies = tuple(s.strip() for s in args.strategies.split(",") if s.strip()) if args.strategies else None
    config = RunConfig(**({"strategies": strategies} if strategies is not None else {}), method=args.method,
                       max_error=args.max_error, workers=args.workers)
    variant = resolve_variant(args.variant)
    validate_nodes(spec, variant=variant)
    return spec, path, evaluate(spec, path, config=config, variant=variant, cache=_cache(args))


def _out_dir(args, spec, path) -> Path:
    out = args.out or REPO_ROOT / "reports" / spec.name / path.name
    if out.exists() and not out.is_dir():
        from harness.errors import UserError

        raise UserError(f"output {out} is a file, not a folder; pass another --out")
    return out


def cmd_run(args) -> int:
    """Score every strategy on a path and write metrics.json, report.html and report.md."""
    from harness.report import write_report
    from harness.spec import load_scene
    from harness.store import to_document, write_json

    named = load_scene(args.scene)
    _out_dir(args, named, named.path(args.path))  # a bad --out fails before the work, not after
    spec, path, result = _evaluate(args)
    out = _out_dir(args, spec, path)
    write_json(out / "metrics.json", to_document(result))
    html, _ = write_report(result, out)
    best = max(result.strategies, key=lambda s: -1e300 if s.psnr.mean is None else s.psnr.mean)
    ci = "" if best.psnr.lo is None else f" [{best.psnr.lo:.2f}, {best.psnr.hi:.2f}]"
    psnr = "undefined" if best.psnr.mean is None else f"{best.psnr.mean:.2f} dB"
    print(f"{spec.name}/{path.name}: best {best.name}, PSNR {psnr}{ci} over {result.frames} frames "
          f"(noise floor {result.noise_floor.psnr.mean or float('nan'):.2f} dB); report: {html}")
    return 0


def _add_run(sub) -> None:
    p = sub.add_parser("run", help="score every strategy against ground truth and write a report")
    p.add_argument("scene", nargs="?", default="stonehenge", help="built-in scene or scene TOML (default stonehenge)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default reports/<scene>/<path>/)")
    _add_evaluation(p)
    p.set_defaults(func=cmd_run)


def cmd_check(args) -> int:
    """Evaluate and compare with a baseline; exit 1 with a table when anything fell short."""
    from harness.gate import Tolerances, compare, table
    from harness.store import read_json, to_document, write_json

    if args.tolerance_db < 0:
        from harness.errors import UserError

        raise UserError(f"--tolerance-db must be >= 0, got {args.tolerance_db}")
    baseline = None if args.update_baseline else read_json(args.baseline)
    spec, path, result = _evaluate(args)
    doc = to_document(result, per_frame=False)
    if args.update_baseline:
        write_json(args.baseline, doc)
        print(f"baseline {args.baseline} written ({len(doc['strategies'])} strategies, {spec.name}/{path.name})")
        return 0
    findings = compare(baseline, doc, Tolerances(psnr_db=args.tolerance_db))
    failed = [f for f in findings if not f.passed]
    print(table(findings))
    print(f"{spec.name}/{path.name}: {len(findings) - len(failed)} of {len(findings)} checks passed "
          f"against {args.baseline}")
    return 1 if failed else 0


def _add_check(sub) -> None:
    p = sub.add_parser("check", help="gate: compare a run with a committed baseline")
    p.add_argument("scene", help="built-in scene or scene TOML")
    p.add_argument("--baseline", type=Path, required=True, help="baseline JSON (reports/baselines/...)")
    p.add_argument("--tolerance-db", type=float, default=0.5, help="allowed PSNR drop in dB (default 0.5)")
    p.add_argument("--update-baseline", action="store_true", help="rewrite the baseline from this run")
    _add_evaluation(p)
    p.set_defaults(func=cmd_check)


# ---- bench --------------------------------------------------------------------------------

def cmd_bench(args) -> int:
    """Time every configuration against its error and write bench.json and bench.html."""
    from harness.bench import run_bench, write_bench
    from harness.spec import load_scene
    from harness.variant import resolve_variant

    spec = load_scene(args.scene)
    out = args.out or REPO_ROOT / "reports" / spec.name / "bench"
    if out.exists() and not out.is_dir():
        from harness.errors import UserError

        raise UserError(f"output {out} is a file, not a folder; pass another --out")
    doc = run_bench(args.scene, quick=args.quick, variant=resolve_variant(args.variant), cache=_cache(args))
    _, html = write_bench(doc, out)
    h = doc["headline"]
    fps = ", ".join(f"{s} {v:.1f} (paper {h['paper_fps'][s]})" for s, v in h["fps"].items())
    print(f"{spec.name} bench: synthesis {h['synthesis_vs_render']:.1f}x faster than rendering; fps {fps}; "
          f"run cold {h['cold_run_s']:.1f} s, warm {h['warm_run_s']:.1f} s; "
          f"{sum(p['pareto'] for p in doc['points'])} of {len(doc['points'])} points on the front; report: {html}")
    return 0


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="run time against error, synthesis against rendering, the paper's fps")
    p.add_argument("scene", nargs="?", default="stonehenge", help="built-in scene or scene TOML (default stonehenge)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default reports/<scene>/bench/)")
    p.add_argument("--quick", action="store_true", help="tiny path and sizes: a smoke test, not a measurement")
    _add_common(p)
    p.set_defaults(func=cmd_bench)


# ---- stress --------------------------------------------------------------------------------

def cmd_stress(args) -> int:
    """Run the numerical stress cases; write stress.json and stress.md; exit 1 if any case fails."""
    from harness import stress
    from harness.store import write_json
    from harness.variant import resolve_variant

    out = args.out or REPO_ROOT / "reports" / "stress"
    if out.exists() and not out.is_dir():
        from harness.errors import UserError

        raise UserError(f"output {out} is a file, not a folder; pass another --out")
    variant = resolve_variant(args.variant)
    cases = stress.run_all(quick=args.quick, variant=variant, cache=_cache(args))
    doc = stress.document(cases, variant=variant, quick=args.quick)
    write_json(out / "stress.json", doc)
    (out / "stress.md").write_text(stress.markdown(doc))
    print(stress.table(cases))
    failed = [c.name for c in cases if not c.passed]
    print(f"{len(cases) - len(failed)} of {len(cases)} stress cases passed"
          + (f"; failed: {', '.join(failed)}" if failed else "") + f"; report: {out / 'stress.md'}")
    return 1 if failed else 0


def _add_stress(sub) -> None:
    p = sub.add_parser("stress", help="numerical stress cases (scale, distance, degenerate input, ...)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default reports/stress/)")
    p.add_argument("--quick", action="store_true", help="the reduced sizes the test suite runs")
    _add_common(p)
    p.set_defaults(func=cmd_stress)


# ---- entry point --------------------------------------------------------------------------

SUBCOMMANDS = (_add_scenes, _add_render, _add_run, _add_check, _add_bench, _add_stress)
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
