"""The ``ibr-harness`` command line.

Each subcommand is one ``cmd_<name>(args) -> int`` function plus one ``_add_<name>(sub)`` parser
block listed in ``SUBCOMMANDS``. Exit statuses (`EXIT_CODES`): 0 ok, 1 a regression or a failed
stress case (comparable, and worse), 2 bad input or environment (one line on stderr: the problem
and its fix), 130 interrupted (Ctrl-C or SIGTERM). Only `ibr.errors.InputError` (`UserError`)
and environment failures (a full disk, a read-only folder, no memory) become exit 2; any other
exception is a bug and keeps its traceback.
"""
from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path


REPO_ROOT = Path(__file__).resolve().parent.parent
PROG = "ibr-harness"
EXIT_CODES = {0: "ok", 1: "a regression or a failed stress case (comparable, and worse)",
              2: "bad input or environment (one line on stderr says what and how to fix it)",
              130: "interrupted (Ctrl-C or SIGTERM); finished outputs and cache entries are whole"}
"""The exit statuses of every subcommand."""


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant (default: llvm_ad_rgb if it works here, else scalar_rgb)")
    p.add_argument("--cache-dir", type=Path, default=None,
                   help="render cache folder (default: $IBR_HARNESS_CACHE or .cache/ibr-harness)")
    p.add_argument("--no-cache", action="store_true", help="render everything, store nothing")


def _cache(args):
    from harness.cache import Cache

    return Cache.default(args.cache_dir, enabled=not args.no_cache)


def _checked_cache(args, out: Path):
    """`check_folder` on ``out`` (``--out``) and the cache folder, before any work; returns the cache."""
    from harness.outputs import check_folder

    check_folder(out, "--out")
    cache = _cache(args)
    if cache.root is not None:
        check_folder(cache.root, "--cache-dir")
    return cache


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

    from harness import preflight
    from harness.outputs import OutputDir
    from harness.render import needed_faces, render_node, render_truth, skipped_names, write_frame
    from harness.spec import load_scene
    from harness.variant import resolve_variant
    from ibr.node import write_node

    spec = load_scene(args.scene)
    paths = [spec.path(args.path)] if args.path else list(spec.paths)
    out = OutputDir(args.out or REPO_ROOT / "reports" / spec.name)
    cache = _cache(args)
    preflight.check(spec, paths, out=out.root, cache_root=cache.root, writes_renders=True)
    variant = resolve_variant(args.variant)
    _validate(spec, paths, variant)  # every input check happens before anything is written
    faces = needed_faces(spec, paths[0], variant=variant) if args.path else [(True,) * 6] * len(spec.nodes)
    for k, f in enumerate(faces):
        if not all(f):
            print(f"node {k}: skipped faces {skipped_names(f)} (not seen by path {paths[0].name!r})")
    total = sum(sum(f) for f in faces) + sum(p.frames for p in paths)
    with tqdm(total=total, desc=f"render {spec.name}", unit="img", disable=None) as bar:
        for k, f in enumerate(faces):
            node = render_node(spec, k, faces=f, variant=variant, cache=cache, progress=bar.update)
            write_node(out.file("nodes", f"{k}.exr"), node)
        for p in paths:
            for i in range(p.frames):
                write_frame(out.file("truth", p.name, f"{i:04d}.exr"),
                            render_truth(spec, p.camera(i), variant=variant, cache=cache))
                bar.update(1)
    stale = out.finish(("nodes", "truth"), ".exr")
    s = cache.stats
    print(f"{spec.name}: {s.misses} rendered, {s.hits} from cache ({variant}); "
          f"{len(faces)} node(s) and {sum(p.frames for p in paths)} truth frame(s) in {out.root}"
          + (f"; removed {len(stale)} file(s) of an earlier run" if stale else ""))
    return 0


def _validate(spec, paths, variant: str) -> None:
    """Node centres and path eyes in free space, before any render."""
    from harness.render import validate_nodes, validate_path

    validate_nodes(spec, variant=variant)
    for path in paths:
        validate_path(spec, path, variant=variant)


def _add_render(sub) -> None:
    p = sub.add_parser("render", help="render a scene's nodes and ground-truth frames")
    p.add_argument("scene", help="built-in scene name or a scene TOML file")
    p.add_argument("--path", default=None, help="only this path's frames (and only the node faces it can see)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: reports/<scene>/)")
    _add_common(p)
    p.set_defaults(func=cmd_render)


# ---- run and check -------------------------------------------------------------------------

def _add_evaluation(p: argparse.ArgumentParser) -> None:
    """The options of an evaluation; their defaults are `harness.evaluate.RunConfig`'s own."""
    from dataclasses import fields

    from harness.evaluate import ERROR_SPACES, RunConfig
    from ibr.triangulate import METHODS

    default = {f.name: f.default for f in fields(RunConfig)}
    p.add_argument("--path", default=None, help="camera path (default: the scene's first)")
    p.add_argument("--strategies", default=None,
                   help="comma-separated strategies (default: all of them)")
    p.add_argument("--method", default=default["method"],
                   help=f"triangulation method: {', '.join(METHODS)} (default %(default)s)")
    p.add_argument("--max-error", type=float, default=default["max_error"],
                   help="triangulation error bound, pixels of --error-space (default %(default)s)")
    p.add_argument("--error-space", choices=ERROR_SPACES, default=default["error_space"],
                   help="where --max-error's pixels are: node (the node centre's face pixels) or path (the "
                        "path's view pixels, turned into a bound per node) (default %(default)s)")
    p.add_argument("--face-resolution", type=int, default=None, help="override the scene's cube face size")
    p.add_argument("--spp", type=int, default=None, help="override the scene's samples per pixel")
    p.add_argument("--workers", type=int, default=default["workers"],
                   help="scoring processes (default %(default)s; 0 scores in-process)")
    p.add_argument("--equivalence-db", type=float, default=default["equivalence_db"],
                   help="paired PSNR differences within this many dB read 'tied in practice' (default %(default)s)")
    _add_common(p)


def _evaluate(args, named, *, out: Path | None = None):
    """Check and evaluate what ``args`` asks for of ``named`` (the loaded ``args.scene``); returns
    (spec, path, result).

    ``out``: the output folder, checked with the cache folder before any work.
    """
    from harness import preflight
    from harness.evaluate import RunConfig, evaluate
    from harness.gate import requested_strategies
    from harness.render import effective_settings
    from harness.spec import with_settings
    from harness.variant import resolve_variant

    spec = with_settings(named, face_resolution=args.face_resolution, spp=args.spp)
    path = spec.path(args.path)
    strategies = requested_strategies(args.strategies)
    config = RunConfig(**({"strategies": strategies} if strategies is not None else {}), method=args.method,
                       max_error=args.max_error, error_space=args.error_space, workers=args.workers,
                       equivalence_db=args.equivalence_db)
    cache = _cache(args)
    preflight.check(spec, [path], out=out, cache_root=cache.root, writes_renders=False)
    variant = resolve_variant(args.variant)
    spec = effective_settings(spec, variant=variant)  # record and compare the samples actually taken
    _validate(spec, [path], variant)
    return spec, path, evaluate(spec, path, config=config, variant=variant, cache=cache)


def _out_dir(args, spec, path) -> Path:
    """``--out``, else ``reports/<scene>/<path>/`` (both names plain: checked by the spec)."""
    return args.out or REPO_ROOT / "reports" / spec.name / path.name


def cmd_run(args) -> int:
    """Score every strategy on a path and write metrics.json, report.html and report.md."""
    from harness.outputs import OutputDir
    from harness.report import write_report
    from harness.spec import load_scene
    from harness.store import to_document, write_json

    named = load_scene(args.scene)
    out = OutputDir(_out_dir(args, named, named.path(args.path)))
    spec, path, result = _evaluate(args, named, out=out.root)
    write_json(out.file("metrics.json"), to_document(result))
    html, _ = write_report(result, out.root)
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
    """Evaluate and compare with a baseline: exit 0 comparable and not worse, 1 comparable and worse
    (with a table of what fell short), 2 (`UserError`) not comparable or bad input (`harness.gate`)."""
    from harness import gate
    from harness.evaluate import RunConfig
    from harness.outputs import check_file
    from harness.render import scene_hash
    from harness.spec import load_scene
    from harness.store import to_document, write_json

    # Every check that needs no rendering comes first: bad input fails before the work, not after.
    tolerances = gate.tolerances_from_args(args)
    if args.update_baseline and (args.json or args.junit):
        from harness.errors import UserError

        raise UserError("--json and --junit write the verdict of a comparison and --update-baseline compares "
                        "nothing; drop one of them")
    for option, target in (("--baseline", args.update_baseline and args.baseline), ("--json", args.json),
                           ("--junit", args.junit)):
        if target:
            check_file(target, option)
    if args.update_baseline:
        named = load_scene(args.scene)
    else:
        baseline = gate.load_baseline(args.baseline)
        named = load_scene(args.scene)
        gate.check_identity(baseline, scene=named.name, path=named.path(args.path).name,
                            scene_hash=scene_hash(named))
        gate.check_strategies(baseline, gate.requested_strategies(args.strategies) or RunConfig.strategies)
    spec, path, result = _evaluate(args, named)
    doc = to_document(result, per_frame=False)
    if args.update_baseline:
        write_json(args.baseline, doc)
        print(f"baseline {args.baseline} written ({len(doc['strategies'])} strategies, {spec.name}/{path.name})")
        return 0
    verdict = gate.Verdict(scene=spec.name, path=path.name, baseline=str(args.baseline), tolerances=tolerances,
                           findings=tuple(gate.compare(baseline, doc, tolerances)))
    print(gate.table(verdict.findings))
    print(verdict.summary())
    gate.write_verdict(verdict, json_path=args.json, junit_path=args.junit)
    return 0 if verdict.passed else 1


def _add_check(sub) -> None:
    from harness.gate import add_tolerance_arguments

    p = sub.add_parser("check", help="gate: compare a run with a committed baseline")
    p.add_argument("scene", help="built-in scene or scene TOML")
    p.add_argument("--baseline", type=Path, required=True, help="baseline JSON (reports/baselines/...)")
    add_tolerance_arguments(p)
    p.add_argument("--update-baseline", action="store_true", help="rewrite the baseline from this run")
    p.add_argument("--json", type=Path, default=None, help="also write the verdict as JSON to this file")
    p.add_argument("--junit", type=Path, default=None, help="also write the verdict as JUnit XML to this file")
    _add_evaluation(p)
    p.set_defaults(func=cmd_check)


# ---- bench --------------------------------------------------------------------------------

def cmd_bench(args) -> int:
    """Time every configuration against its error and write bench.json and bench.html."""
    from harness.bench import run_bench
    from harness.bench_report import write_bench
    from harness.spec import load_scene
    from harness.variant import resolve_variant

    spec = load_scene(args.scene)
    out = args.out or REPO_ROOT / "reports" / spec.name / "bench"
    cache = _checked_cache(args, out)
    result = run_bench(args.scene, quick=args.quick, variant=resolve_variant(args.variant), cache=cache)
    _, html = write_bench(result, out)
    h = result.headline
    fps = ", ".join(f"{s} {v:.1f} (paper {h.paper_fps[s]})" for s, v in h.fps.items())
    print(f"{spec.name} bench: synthesis {h.synthesis_vs_render:.1f}x faster than rendering; fps {fps}; "
          f"run cold {h.cold_run_s:.1f} s, warm {h.warm_run_s:.1f} s; "
          f"{sum(p.pareto for p in result.points)} of {len(result.points)} points on the front; report: {html}")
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
    from ibr.atomic import write_text_atomic

    out = args.out or REPO_ROOT / "reports" / "stress"
    cache = _checked_cache(args, out)
    variant = resolve_variant(args.variant)
    cases = stress.run_all(quick=args.quick, variant=variant, cache=cache)
    doc = stress.document(cases, variant=variant, quick=args.quick)
    write_json(out / "stress.json", doc)
    write_text_atomic(out / "stress.md", stress.markdown(doc))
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
    epilog = "exit status: " + "; ".join(f"{code} {what}" for code, what in EXIT_CODES.items())
    parser = argparse.ArgumentParser(prog=PROG, description="IBR scene synthesis and ground-truth harness",
                                     epilog=epilog)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in SUBCOMMANDS:
        add(sub)
    for p in sub.choices.values():
        p.epilog = epilog
    return parser


def _terminated(signum, frame) -> None:
    raise KeyboardInterrupt  # SIGTERM unwinds like Ctrl-C: temporary files go, workers are shut down


def _one_line(message: str) -> int:
    print(f"{PROG}: error: {' '.join(str(message).split())}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    """Run the command line; returns the exit status (`EXIT_CODES`)."""
    from harness.workers import quiet_openmp

    quiet_openmp()  # before anything loads the OpenMP runtime (FLIP)
    from harness.outputs import ENVIRONMENT_ERRNOS
    from ibr.errors import InputError

    args = build_parser().parse_args(argv)
    previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        return args.func(args)
    except InputError as e:  # UserError included; any other ValueError is a bug and keeps its traceback
        return _one_line(str(e))
    except OSError as e:
        if e.errno not in ENVIRONMENT_ERRNOS:
            raise
        where = f" {e.filename}" if e.filename else ""
        return _one_line(f"cannot write{where}: {e.strerror}; free some space, fix the permissions or pass "
                         f"another --out / --cache-dir")
    except MemoryError:
        return _one_line("out of memory; lower face_resolution or resolution, or close other programs")
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; outputs written so far are complete, the cache keeps finished images",
              file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
