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


PROG = "ibr-harness"
EXIT_CODES = {0: "ok", 1: "a regression or a failed stress case (comparable, and worse)",
              2: "bad input or environment (one line on stderr says what and how to fix it)",
              130: "interrupted (Ctrl-C or SIGTERM); finished outputs and cache entries are whole"}
"""The exit statuses of every subcommand."""


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant (default: cuda_ad_rgb where a GPU renders it, else llvm_ad_rgb if it works "
                        "here, else scalar_rgb)")
    p.add_argument("--cache-dir", type=Path, default=None,
                   help="render cache folder (default: $IBR_HARNESS_CACHE, else $XDG_CACHE_HOME/ibr-harness, "
                        "else ~/.cache/ibr-harness)")
    p.add_argument("--no-cache", action="store_true", help="render everything, store nothing")


def _add_scheduler(p: argparse.ArgumentParser) -> None:
    """``--scheduler``: where the command's renders run (`harness.render.cluster`)."""
    from harness.render.cluster import add_argument

    add_argument(p)


def _add_plugins(p: argparse.ArgumentParser) -> None:
    """``--plugin FILE.py`` (repeatable): strategies of one's own (`ibr.strategies.load_plugin`)."""
    p.add_argument("--plugin", action="append", type=Path, default=[], metavar="FILE.py",
                   help="a Python file that registers merge strategies (ibr.register_strategy); they join "
                        "--strategies and the report like the built-ins (repeatable; examples/strategies/)")


def _load_plugins(args) -> None:
    """Import every ``--plugin`` file, so its strategies are registered before any option is checked."""
    if getattr(args, "plugin", None):
        from harness.evaluate.run import REFERENCE
        from ibr.strategies import load_plugin

        for path in args.plugin:
            load_plugin(path, reserved=(REFERENCE,))


def _cache(args):
    from harness.render.cache import Cache

    return Cache.default(args.cache_dir, enabled=not args.no_cache)


def _checked_cache(args, out: Path):
    """`check_folder` on ``out`` (``--out``) and the cache folder, before any work; returns the cache."""
    from harness.outputs.folders import check_folder

    check_folder(out, "--out")
    cache = _cache(args)
    if cache.root is not None:
        check_folder(cache.root, "--cache-dir")
    return cache


# ---- scenes -------------------------------------------------------------------------------

def cmd_scenes(args) -> int:
    """Describe every built-in scene."""
    from harness.scene.builtin import describe
    from harness.scene.spec import builtin_names, load_scene

    for name in builtin_names():
        print(describe(load_scene(name)))
    return 0


def _add_scenes(sub) -> None:
    p = sub.add_parser("scenes", help="list the built-in scenes")
    p.set_defaults(func=cmd_scenes)


# ---- render -------------------------------------------------------------------------------

def cmd_render(args) -> int:
    """Render (or take from the cache) the nodes and ground truth of a scene's paths."""
    from tqdm import tqdm

    from harness.render import cluster
    from harness.outputs import preflight
    from harness.outputs.folders import OutputDir, default_out
    from harness.render.mitsuba import needed_faces, render_node, render_truth, skipped_names, write_frame
    from harness.render.variant import resolve_variant
    from ibr.node import write_node

    spec = _scene(args)
    paths = [spec.path(args.path)] if args.path else list(spec.paths)
    out = OutputDir(args.out or default_out(spec.name))
    spec = _auto_nodes(args, spec, spec.path(args.path), out)
    cache = _cache(args)
    preflight.check(spec, paths, out=out.root, cache_root=cache.root, writes_renders=True)
    variant = resolve_variant(args.variant)
    _validate(spec, paths, variant)  # every input check happens before anything is written
    faces = needed_faces(spec, paths[0], variant=variant) if args.path else [(True,) * 6] * len(spec.nodes)
    for k, f in enumerate(faces):
        if not all(f):
            print(f"node {k}: skipped faces {skipped_names(f)} (not seen by path {paths[0].name!r})")
    cache = cluster.prefetch_render(args.scheduler, spec, faces, paths, variant=variant, cache=cache, quiet=args.quiet)
    total = sum(sum(f) for f in faces) + sum(p.frames for p in paths)
    with tqdm(total=total, desc=f"render {spec.name}", unit="img", disable=True if args.quiet else None) as bar:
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
    from harness.render.mitsuba import validate_nodes, validate_path

    validate_nodes(spec, variant=variant)
    for path in paths:
        validate_path(spec, path, variant=variant)


def _add_render(sub) -> None:
    p = sub.add_parser("render", help="render a scene's nodes and ground-truth frames")
    p.add_argument("scene", help="built-in scene name or a scene TOML file")
    p.add_argument("--path", default=None, help="only this path's frames (and only the node faces it can see)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: ./reports/<scene>/ under the current folder)")
    _add_nodes_auto(p)
    _add_common(p)
    _add_scheduler(p)
    p.set_defaults(func=cmd_render)


def _add_nodes_auto(p: argparse.ArgumentParser) -> None:
    from harness.placement.select import AUTO_MAX_NODES, AUTO_MAX_TEARS

    p.add_argument("--nodes", choices=("auto",), default=None,
                   help=f"auto: place the nodes for --path (default the first path) instead of the scene's own: the "
                        f"fewest predicted to keep tears under {100 * AUTO_MAX_TEARS:g}%%, at most {AUTO_MAX_NODES} (as "
                        f"`place --max-tears {AUTO_MAX_TEARS:g} --max-nodes {AUTO_MAX_NODES}`); writes placed.toml to the "
                        "output folder")


def _scene(args):
    """The scene ``args.scene``; with ``--nodes auto`` it may have no nodes of its own."""
    from harness.placement.scene_toml import load_for_placement
    from harness.scene.spec import load_scene

    return load_for_placement(args.scene) if args.nodes == "auto" else load_scene(args.scene)


def _auto_nodes(args, spec, path, out):
    """``spec`` itself, or with ``--nodes auto`` with nodes placed for ``path`` (placed.toml written to ``out``)."""
    if args.nodes != "auto":
        return spec
    from dataclasses import replace

    from harness.placement.scene_toml import write_placed
    from harness.placement.select import auto_place, describe
    from harness.render.mitsuba import validate_path
    from harness.render.variant import resolve_variant

    out.check()
    variant = resolve_variant(args.variant)
    validate_path(spec, path, variant=variant)
    placement = auto_place(spec, path, variant=variant)
    selection, target = placement.final, out.file("placed.toml")
    write_placed(spec, selection.centers, target, describe(placement, selection, path))
    print(f"placed {len(selection.centers)} node(s) for path {path.name!r}: predicted tears "
          f"{selection.tears:.2%}; scene with these nodes: {target}")
    return replace(spec, nodes=selection.centers)


# ---- run and check -------------------------------------------------------------------------

def _add_evaluation(p: argparse.ArgumentParser) -> None:
    """The options of an evaluation; their defaults are `harness.evaluate.run.RunConfig`'s own."""
    from dataclasses import fields

    from harness.evaluate.run import ERROR_SPACES, RunConfig
    from ibr.triangulation import METHODS

    default = {f.name: f.default for f in fields(RunConfig)}
    p.add_argument("--path", default=None, help="camera path (default: the scene's first)")
    p.add_argument("--strategies", default=None,
                   help=f"comma-separated strategies, of {', '.join(default['strategies'])} (default: all of them)")
    p.add_argument("--method", default=default["method"],
                   help=f"triangulation method: {', '.join(METHODS)} (default %(default)s, a quadtree; the paper's "
                        "is topdown, adaptive Delaunay; collapse: edge collapse, the fewest triangles)")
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
    p.add_argument("--save-images", action="store_true",
                   help="also write every frame's truth, syntheses, error and region maps (PNG and EXR) under "
                        "<out>/images/")
    _add_plugins(p)
    _add_common(p)
    _add_scheduler(p)


def _evaluate(args, named, *, out=None):
    """Check and evaluate what ``args`` asks for of ``named`` (the loaded ``args.scene``); returns
    (spec, path, result).

    ``out``: the output folder (`harness.outputs.folders.OutputDir`), checked with the cache folder before any
    work; with ``--save-images`` the frames' images go there, and an earlier run's are removed.
    """
    from harness.render import cluster
    from harness.outputs import images
    from harness.outputs import preflight
    from harness.evaluate.run import RunConfig, evaluate
    from harness.outputs.gate import requested_strategies
    from harness.render.mitsuba import effective_settings
    from harness.scene.spec import with_settings
    from harness.render.variant import resolve_variant

    spec = with_settings(named, face_resolution=args.face_resolution, spp=args.spp)
    path = spec.path(args.path)
    strategies = requested_strategies(args.strategies)
    config = RunConfig(**({"strategies": strategies} if strategies is not None else {}), method=args.method,
                       max_error=args.max_error, error_space=args.error_space, workers=args.workers,
                       equivalence_db=args.equivalence_db)
    writer = images.ImageWriter(out, config.strategies) if args.save_images else None
    cache = _cache(args)
    preflight.check(spec, [path], out=None if out is None else out.root, cache_root=cache.root, writes_renders=False)
    variant = resolve_variant(args.variant)
    spec = effective_settings(spec, variant=variant)  # record and compare the samples actually taken
    _validate(spec, [path], variant)
    cache = cluster.prefetch_run(args.scheduler, spec, path, noise_frames=config.noise_frames, variant=variant,
                                 cache=cache, quiet=args.quiet)
    result = evaluate(spec, path, config=config, variant=variant, cache=cache, progress=False if args.quiet else None,
                      images=writer)
    if out is not None:
        for suffix in images.SUFFIXES:
            out.finish((images.FOLDER,), suffix)
    return spec, path, result


def _out_dir(args, spec, path) -> Path:
    """``--out``, else ``./reports/<scene>/<path>/`` under the current folder (both names plain: checked by the spec)."""
    from harness.outputs.folders import default_out

    return args.out or default_out(spec.name, path.name)


def cmd_run(args) -> int:
    """Score every strategy on a path and write metrics.json, frames.csv, report.html and report.md."""
    from harness.outputs.folders import OutputDir
    from harness.outputs.report import write_report
    from harness.outputs.store import frames_csv, to_document, write_json
    from ibr.atomic import write_text_atomic

    named = _scene(args)
    out = OutputDir(_out_dir(args, named, named.path(args.path)))
    named = _auto_nodes(args, named, named.path(args.path), out)
    spec, path, result = _evaluate(args, named, out=out)
    write_json(out.file("metrics.json"), to_document(result))
    write_text_atomic(out.file("frames.csv"), frames_csv(result))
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
    p.add_argument("--out", type=Path, default=None, help="output folder (default: ./reports/<scene>/<path>/ under the current folder)")
    _add_nodes_auto(p)
    _add_evaluation(p)
    p.set_defaults(func=cmd_run)


def cmd_check(args) -> int:
    """Evaluate and compare with a baseline: exit 0 comparable and not worse, 1 comparable and worse
    (with a table of what fell short), 2 (`UserError`) not comparable or bad input (`harness.outputs.gate`)."""
    from harness.outputs import gate
    from harness.evaluate.run import RunConfig
    from harness.outputs.folders import check_file
    from harness.render.mitsuba import scene_hash
    from harness.scene.spec import load_scene
    from harness.outputs.store import to_document, write_json

    # Every check that needs no rendering comes first: bad input fails before the work, not after.
    tolerances = gate.tolerances_from_args(args)
    if args.update_baseline and (args.json or args.junit):
        from harness.errors import UserError

        raise UserError("--json and --junit write the verdict of a comparison and --update-baseline compares "
                        "nothing; drop one of them")
    if args.out is not None and not args.save_images:
        from harness.errors import UserError

        raise UserError("check writes to --out only the images of --save-images; add --save-images or drop --out")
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
    out = None
    if args.save_images:
        from harness.outputs.folders import OutputDir, default_out

        out = OutputDir(args.out or default_out(named.name, named.path(args.path).name, "check"))
    spec, path, result = _evaluate(args, named, out=out)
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
    p = sub.add_parser("check", help="gate: compare a run with a committed baseline")
    from harness.outputs.gate import add_tolerance_arguments  # after add_parser: `_Outline` stops there

    p.add_argument("scene", help="built-in scene or scene TOML")
    p.add_argument("--baseline", type=Path, required=True, help="baseline JSON (reports/baselines/...)")
    add_tolerance_arguments(p)
    p.add_argument("--update-baseline", action="store_true", help="rewrite the baseline from this run")
    p.add_argument("--json", type=Path, default=None, help="also write the verdict as JSON to this file")
    p.add_argument("--junit", type=Path, default=None, help="also write the verdict as JUnit XML to this file")
    p.add_argument("--out", type=Path, default=None,
                   help="where --save-images writes (default: ./reports/<scene>/<path>/check/ under the current folder)")
    _add_evaluation(p)
    p.set_defaults(func=cmd_check)


# ---- bench --------------------------------------------------------------------------------

def cmd_bench(args) -> int:
    """Time every configuration against its error and write bench.json and bench.html."""
    from harness.measure.bench import TARGETS, run_bench
    from harness.measure.bench_report import write_bench
    from harness.render.cluster import exported
    from harness.outputs.folders import default_out
    from harness.scene.spec import load_scene
    from harness.render.variant import resolve_variant

    spec = load_scene(args.scene)
    out = args.out or default_out(spec.name, "bench")
    cache = _checked_cache(args, out)
    with exported(args.scheduler):  # the end-to-end runs render there; the sweep times Mitsuba here
        result = run_bench(args.scene, quick=args.quick, path=args.path, variant=resolve_variant(args.variant),
                           cache=cache)
    _, html = write_bench(result, out)
    h = result.headline
    fps = ", ".join(f"{s} {v:.1f} (paper {h.paper_fps[s]})" for s, v in h.fps.items())
    met = h.targets_met
    targets = ", ".join(f"{k} {getattr(h, k):.3g} ({'met' if ok else 'not met'}: {TARGETS[k]:g})"
                        for k, ok in met.items())
    print(f"{spec.name} bench: synthesis {h.synthesis_vs_render:.1f}x faster than rendering; fps {fps}; "
          f"run cold {h.cold_run_s:.1f} s, warm {h.warm_run_s:.1f} s; reprojection {h.reprojection_vs_floor:.2f}x "
          f"the floor; scoring {h.scoring_ms_per_frame:.0f} ms per frame; targets: {targets}; "
          f"{sum(p.pareto for p in result.points)} of {len(result.points)} points on the front; report: {html}")
    return 0


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="run time against error, synthesis against rendering, the paper's fps")
    p.add_argument("scene", nargs="?", default="stonehenge", help="built-in scene or scene TOML (default stonehenge)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: ./reports/<scene>/bench/ under the current folder)")
    p.add_argument("--path", default=None,
                   help="camera path (default: the scene's path named paper, or short with --quick, else its first)")
    p.add_argument("--quick", action="store_true", help="tiny path and sizes: a smoke test, not a measurement")
    _add_plugins(p)
    _add_common(p)
    _add_scheduler(p)
    p.set_defaults(func=cmd_bench)


# ---- stress --------------------------------------------------------------------------------

def cmd_stress(args) -> int:
    """Run the numerical stress cases; write stress.json and stress.md; exit 1 if any case fails."""
    from harness.measure import stress
    from harness.outputs.folders import default_out
    from harness.outputs.store import write_json
    from harness.render.variant import resolve_variant
    from ibr.atomic import write_text_atomic

    out = args.out or default_out("stress")
    cache = _checked_cache(args, out)
    variant = resolve_variant(args.variant)
    cases = stress.run_all(quick=args.quick, variant=variant, cache=cache, method=args.method)
    doc = stress.document(cases, variant=variant, quick=args.quick, method=args.method)
    write_json(out / "stress.json", doc)
    write_text_atomic(out / "stress.md", stress.markdown(doc))
    print(stress.table(cases))
    failed = [c.name for c in cases if not c.passed]
    print(f"{len(cases) - len(failed)} of {len(cases)} stress cases passed"
          + (f"; failed: {', '.join(failed)}" if failed else "") + f"; report: {out / 'stress.md'}")
    return 1 if failed else 0


def _add_stress(sub) -> None:
    p = sub.add_parser("stress", help="numerical stress cases (scale, distance, degenerate input, ...)")
    from ibr.triangulation import DEFAULT_METHOD, METHODS  # after add_parser: `_Outline` stops there

    p.add_argument("--out", type=Path, default=None, help="output folder (default: ./reports/stress/ under the current folder)")
    p.add_argument("--quick", action="store_true", help="the reduced sizes the test suite runs")
    p.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD,
                   help="triangulation of every node the cases build (default %(default)s)")
    _add_common(p)
    p.set_defaults(func=cmd_stress)


# ---- place ---------------------------------------------------------------------------------

def cmd_place(args) -> int:
    """Place nodes for a path and write the scene with them; exit 1 if a target was not reached."""
    from harness.placement.candidates import build_model
    from harness.outputs.folders import check_file
    from harness.placement.scene_toml import load_for_placement, write_placed
    from harness.placement.select import Goal, describe, place_for
    from harness.render.mitsuba import validate_path
    from harness.render.variant import resolve_variant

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
        search = _psnr_search(args, spec, path, placement, goal.target_db, variant)
        selection, met = search.selection, search.met
        db = next(r.psnr_db for r in search.runs if r.nodes == len(selection.centers))
        note = f"\nMeasured by `ibr-harness run`: best strategy pooled PSNR {db:.2f} dB (target {goal.target_db:g} dB)."
    write_placed(spec, selection.centers, args.out, describe(placement, selection, path) + note)
    seconds = model.seconds + placement.seconds
    print(f"{spec.name}/{path.name}: {len(selection.centers)} node(s) placed in {seconds:.1f} s, "
          f"predicted coverage {selection.coverage:.2%} (tears {selection.tears:.2%})"
          + ("" if met else "; the target was NOT reached with the most nodes allowed (raise --max-nodes)")
          + f"; scene: {args.out}")
    return 0 if met else 1


def _psnr_search(args, spec, path, placement, target_db: float, variant: str):
    """`harness.placement.select.place_for_psnr` with `harness.evaluate.run.evaluate` runs, one line per run."""
    from dataclasses import replace

    from harness.evaluate.run import RunConfig, evaluate
    from harness.outputs.gate import requested_strategies
    from harness.placement.select import place_for_psnr
    from harness.render.mitsuba import effective_settings

    strategies = requested_strategies(args.strategies)
    config = RunConfig(**({"strategies": strategies} if strategies is not None else {}))
    cache = _cache(args)
    spec = effective_settings(spec, variant=variant)

    def run(selection):
        return evaluate(replace(spec, nodes=selection.centers), path, config=config, variant=variant, cache=cache,
                        progress=False if args.quiet else None)

    def show(v):
        guess = "" if v.predicted_db is None else f" (predicted {v.predicted_db:.2f} dB)"
        print(f"  {v.nodes} node(s): {v.strategy} {v.psnr_db:.2f} dB{guess}")

    return place_for_psnr(placement, target_db, run, progress=show)


def _add_place(sub) -> None:
    p = sub.add_parser("place", help="place nodes where a path needs them; write the scene TOML with them")
    from harness.placement.select import AUTO_MAX_NODES, MAX_PLACED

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
    _add_plugins(p)
    _add_common(p)
    p.set_defaults(func=cmd_place)


# ---- suite ---------------------------------------------------------------------------------

def cmd_suite(args) -> int:
    """Run every run of a suite TOML (``suite SUITE.toml``), or gate them all against a folder of baselines
    (``suite check SUITE.toml --baseline DIR``): exit 1 if any regressed, 2 if any is not comparable."""
    from harness import suite
    from harness.errors import UserError
    from harness.outputs.gate import tolerances_from_args
    from harness.outputs.folders import OutputDir, check_folder, default_out
    from harness.render.variant import resolve_variant

    checking = args.first == "check" and args.suite_file is not None
    if args.suite_file is not None and not checking:
        raise UserError(f"suite takes SUITE.toml, or check SUITE.toml; got {args.first!r} {args.suite_file!r}")
    if not checking and (args.baseline is not None or args.update_baseline):
        raise UserError("--baseline and --update-baseline belong to suite check: "
                        "ibr-harness suite check SUITE.toml --baseline DIR")
    if checking and args.baseline is None:
        raise UserError("suite check needs --baseline DIR (the folder of the runs' baselines)")
    gate = suite.Gate(baselines=args.baseline, update=args.update_baseline,
                      tolerances=tolerances_from_args(args)) if checking else None
    if checking and args.update_baseline:
        check_folder(args.baseline, "--baseline")
    s = suite.load_suite(args.suite_file if checking else args.first)
    out = OutputDir(args.out or default_out("suites", s.name))
    cache = _checked_cache(args, out.root)
    result = suite.run_suite(s, out=out, variant=resolve_variant(args.variant), cache=cache, scheduler=args.scheduler,
                             workers=args.workers, check=gate, quiet=args.quiet)
    print(suite.table(result))
    print(suite.summary(result, out))
    return result.exit_status


def _add_suite(sub) -> None:
    p = sub.add_parser("suite", help="run a suite of scenes x paths x settings (or gate them all: suite check)")
    from harness.evaluate.run import RunConfig
    from harness.outputs.gate import add_tolerance_arguments

    p.add_argument("first", metavar="[check] SUITE.toml", help="the suite file (scenes/suite.toml: the built-in "
                   "scenes' short paths); 'check' first gates every run against --baseline")
    p.add_argument("suite_file", nargs="?", default=None, help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: ./reports/suites/<suite>/ under the current folder)")
    p.add_argument("--baseline", type=Path, default=None, help="suite check: folder of <run>.json baselines")
    p.add_argument("--update-baseline", action="store_true", help="suite check: rewrite the baselines from these runs")
    add_tolerance_arguments(p)
    p.add_argument("--workers", type=int, default=RunConfig.workers,
                   help="scoring processes per run (default %(default)s; 0 scores in-process)")
    _add_common(p)
    _add_scheduler(p)
    p.set_defaults(func=cmd_suite)


# ---- entry point --------------------------------------------------------------------------

SUBCOMMANDS = (_add_scenes, _add_render, _add_run, _add_check, _add_bench, _add_stress, _add_place,
               _add_suite)
"""Parser blocks, one per subcommand; add yours here."""


class _Outlined(Exception):
    """Raised by `_Outline` once a parser block has named its subcommand."""


class _Outline:
    """Stands in for the subparsers action of a subcommand that is not run: it registers the subcommand's
    name and help, then stops its parser block before the options, whose defaults may come from modules
    that take seconds to import (`harness.evaluate.run`); so ``ibr-harness --help`` is quick."""

    def __init__(self, sub) -> None:
        self._sub = sub

    def add_parser(self, name: str, **kwargs):
        self._sub.add_parser(name, **kwargs)
        raise _Outlined


def _add_verbosity(p: argparse.ArgumentParser, *, default) -> None:
    """``-q`` and ``-v``, on the main parser and (``default`` SUPPRESS: not overriding it) on each subcommand."""
    group = p.add_mutually_exclusive_group()
    group.add_argument("-q", "--quiet", action="store_true", default=default,
                       help="no progress bars and no Mitsuba warnings: results and errors only")
    group.add_argument("-v", "--verbose", action="count", default=default,
                       help="Mitsuba's warnings too (-vv: its info messages)")


def build_parser(commands=None) -> argparse.ArgumentParser:
    """The argument parser; ``commands``: the subcommands given their options (None: every one), the others
    only named, with their help."""
    import harness

    epilog = "exit status: " + "; ".join(f"{code} {what}" for code, what in EXIT_CODES.items())
    parser = argparse.ArgumentParser(prog=PROG, description="IBR scene synthesis and ground-truth harness",
                                     epilog=epilog)
    parser.add_argument("--version", action="version", version=f"%(prog)s {harness.__version__}")
    _add_verbosity(parser, default=None)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in SUBCOMMANDS:
        try:
            add(sub if commands is None or add.__name__.removeprefix("_add_") in commands else _Outline(sub))
        except _Outlined:
            pass
    for p in sub.choices.values():
        p.epilog = epilog
        _add_verbosity(p, default=argparse.SUPPRESS)
    return parser


def parse_args(argv) -> argparse.Namespace:
    """``argv`` parsed, with only the subcommand it names given its options (`build_parser`)."""
    names = {add.__name__.removeprefix("_add_") for add in SUBCOMMANDS}
    # The first argument that names a subcommand is the subcommand, as long as the main parser's own
    # options (-q, -v, --version) take no value.
    command = next((a for a in argv if a in names), None)
    args = build_parser(() if command is None else (command,)).parse_args(argv)
    args.quiet, args.verbose = bool(args.quiet), args.verbose or 0
    return args


MITSUBA_LOG = ("Error", "Warn", "Info", "Debug")
"""Mitsuba's log level by ``-v`` count: errors only by default (its warnings, such as the sampler rounding
spp up, would interleave with the progress bars), warnings with -v, and so on."""


def _mitsuba_log(args: argparse.Namespace) -> None:
    import mitsuba as mi

    mi.set_log_level(getattr(mi.LogLevel, MITSUBA_LOG[min(args.verbose, len(MITSUBA_LOG) - 1)]))


def _terminated(signum, frame) -> None:
    raise KeyboardInterrupt  # SIGTERM unwinds like Ctrl-C: temporary files go, workers are shut down


def _one_line(message: str) -> int:
    print(f"{PROG}: error: {' '.join(str(message).split())}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    """Run the command line; returns the exit status (`EXIT_CODES`)."""
    from harness.processes import keep_freed_memory, quiet_openmp

    quiet_openmp()  # before anything loads the OpenMP runtime (FLIP)
    keep_freed_memory()
    args = parse_args(sys.argv[1:] if argv is None else list(argv))
    if getattr(args, "variant", "") is None:  # a command that picks the Mitsuba variant itself
        from harness.render.variant import start_probes
        start_probes()
    from harness.outputs.folders import ENVIRONMENT_ERRNOS
    from ibr.errors import InputError

    _mitsuba_log(args)
    previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        _load_plugins(args)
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
