"""``ibr-harness check``: evaluate and compare with a baseline (`harness.outputs.gate`)."""
from __future__ import annotations

import argparse
from pathlib import Path

from harness.cli import options
from harness.errors import UserError
from harness.evaluate.config import RunConfig
from harness.outputs import gate, images
from harness.outputs.folders import OutputDir, check_file, default_out
from harness.outputs.store import to_document
from harness.render.mitsuba import scene_hash
from harness.scene.spec import load_scene


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="built-in scene or scene TOML")
    p.add_argument("--baseline", type=Path, required=True, help="baseline JSON (reports/baselines/...)")
    options.add_tolerances(p)
    p.add_argument("--update-baseline", action="store_true", help="rewrite the baseline from this run")
    p.add_argument("--json", type=Path, default=None, help="also write the verdict as JSON to this file")
    p.add_argument("--junit", type=Path, default=None, help="also write the verdict as JUnit XML to this file")
    p.add_argument("--out", type=Path, default=None,
                   help="where --save-images writes (default: ./reports/<scene>/<path>/check/ under the current folder)")
    options.add_evaluation(p)


def _check_options(args: argparse.Namespace) -> None:
    """Every check of the options that needs no rendering: bad input fails before the work, not after."""
    if args.update_baseline and (args.json or args.junit):
        raise UserError("--json and --junit write the verdict of a comparison and --update-baseline compares "
                        "nothing; drop one of them")
    if args.out is not None and not args.save_images:
        raise UserError("check writes to --out only the images of --save-images; add --save-images or drop --out")
    for option, target in (("--baseline", args.update_baseline and args.baseline), ("--json", args.json),
                           ("--junit", args.junit)):
        if target:
            check_file(target, option)
    named = [(option, Path(path).resolve()) for option, path in (("--baseline", args.baseline), ("--json", args.json),
                                                                 ("--junit", args.junit)) if path is not None]
    for k, (option, path) in enumerate(named):
        for other, other_path in named[:k]:
            if path == other_path:
                raise UserError(f"{other} and {option} name the same file {path}; one would overwrite the other: "
                                f"pass another {option}")


def run(args: argparse.Namespace) -> int:
    """Exit 0 comparable and not worse, 1 comparable and worse (with a table of what fell short), 2
    (`UserError`) not comparable or bad input."""
    options.start(args)
    tolerances = options.tolerances(args)
    _check_options(args)
    named = load_scene(args.scene)
    if not args.update_baseline:
        baseline = gate.load_baseline(args.baseline)
        gate.check_identity(baseline, scene=named.name, path=named.path(args.path).name, scene_hash=scene_hash(named))
        gate.check_strategies(baseline, options.requested_strategies(args.strategies) or RunConfig.strategies)
    out = None
    if args.save_images:
        out = OutputDir(args.out or default_out(named.name, named.path(args.path).name, "check")).refuse_links(
            images.FOLDER)
    prepared, result = options.evaluate_as_asked(args, named, out)
    spec, path = prepared.spec, prepared.path
    doc = to_document(result, per_frame=False)
    if args.update_baseline:
        done = gate.update_baseline(args.baseline, doc)
        print(f"baseline {args.baseline} written ({len(doc['strategies'])} strategies, {spec.name}/{path.name}; "
              f"{done})")
        return 0
    verdict = gate.verdict(baseline, doc, tolerances, same_platform=args.same_platform)
    print(verdict.platform.line())
    print(gate.findings_table(verdict.findings))
    print(verdict.summary())
    gate.write_verdict(verdict, json_path=args.json, junit_path=args.junit)
    return 0 if verdict.passed else 1
