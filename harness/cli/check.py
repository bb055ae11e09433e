"""``ibr-harness check``: evaluate and compare with a baseline (`harness.outputs.gate`), frame by frame where the
baseline keeps its frames (`harness.outputs.gate_frames`), with a diff report on a warning or failure
(`harness.outputs.check_report`)."""
from __future__ import annotations

import argparse
import shlex
from dataclasses import replace
from pathlib import Path

from harness.cli import PROG, options
from harness.errors import UserError
from harness.evaluate.config import RunConfig
from harness.outputs import gate, gate_frames, images
from harness.outputs.check_report import write_check_report
from harness.outputs.folders import OutputDir, check_file, default_out
from harness.outputs.store import to_document
from harness.render.mitsuba import scene_hash
from harness.scene.spec import load_scene

REPORT = "check.html"
"""The diff report ``--out`` receives on a warning or failure."""
NOT_IN_UPDATE = ("baseline", "update_baseline", "json", "junit", "out", "save_images", "same_platform", "verbose",
                 "quiet", "scheduler_timeout")
"""Options the command that updates the baseline leaves out: it names ``--baseline`` itself, and
``--scheduler-timeout`` holds its resolved default once `options.start` ran."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="built-in scene or scene TOML")
    p.add_argument("--baseline", type=Path, required=True, help="baseline JSON (reports/baselines/...)")
    options.add_tolerances(p)
    for name, f in gate.LEVEL_FIELDS.items():
        if name in gate.FrameTolerances.__dataclass_fields__:
            p.add_argument(f.metadata["option"], dest=f"tolerance_{name}", type=float, default=None, metavar="X",
                           help=f"{f.metadata['help']} (default: the baseline's, else {f.default:g})")
    for name, f in gate.LEVEL_FIELDS.items():
        p.add_argument(gate.warn_option(name), dest=f"warn_{name}", type=float, default=None, metavar="X",
                       help=f"warn (exit 0) past this {f.metadata['help'].removeprefix('allowed ')} (default: the "
                            f"baseline's, else {gate.WARN_SHARE:g} x the tolerance)")
    p.add_argument("--update-baseline", action="store_true",
                   help="rewrite the baseline, and the frames beside it (<baseline>.frames.npz), from this run")
    p.add_argument("--json", type=Path, default=None, help="also write the verdict as JSON to this file")
    p.add_argument("--junit", type=Path, default=None, help="also write the verdict as JUnit XML to this file")
    p.add_argument("--out", type=Path, default=None,
                   help=f"where {REPORT} (on a warning or failure: the frames that moved most, the checks) and "
                        "--save-images go (default: ./reports/<scene>/<path>/check/ under the current folder)")
    options.add_evaluation(p)


def _check_options(args: argparse.Namespace) -> None:
    """Every check of the options that needs no rendering: bad input fails before the work, not after."""
    if args.update_baseline and (args.json or args.junit):
        raise UserError("--json and --junit write the verdict of a comparison and --update-baseline compares "
                        "nothing; drop one of them")
    if args.update_baseline and args.out is not None and not args.save_images:
        raise UserError(f"--update-baseline compares nothing, so it writes no {REPORT}, and --out would hold only "
                        "the images of --save-images; add --save-images or drop --out")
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


def _levels(args: argparse.Namespace, baseline: gate.Baseline) -> gate.Levels:
    """The thresholds: each given option, else the baseline file's, else the default."""
    fail = {n: v for n in gate.LEVEL_FIELDS if (v := getattr(args, f"tolerance_{n}")) is not None}
    warn = {n: v for n in gate.LEVEL_FIELDS if (v := getattr(args, f"warn_{n}")) is not None}
    return gate.resolve_levels(baseline.levels, fail, warn)


def update_command(args: argparse.Namespace) -> str:
    """The ``ibr-harness check`` command line that rewrites this check's baseline: its evaluation options as
    parsed (given ones and those ``--quality`` filled in), with ``--update-baseline``."""
    p = argparse.ArgumentParser(add_help=False)
    add_arguments(p)
    words = [PROG, "check", str(args.scene)]
    for a in p._actions:
        v = getattr(args, a.dest, None)
        if not a.option_strings or a.dest in NOT_IN_UPDATE or a.dest.startswith(("tolerance_", "warn_")):
            continue
        if v is None or v is False or v == [] or v == a.default:
            continue
        if v is True:
            words.append(a.option_strings[0])
            continue
        for x in v if isinstance(v, list) else [v]:
            words += [a.option_strings[0], str(x)]
    return shlex.join([*words, "--baseline", str(args.baseline), "--update-baseline"])


def run(args: argparse.Namespace) -> int:
    """Exit 0 comparable and not worse (warnings said), 1 comparable and worse (with a table of what fell short and,
    with ``--out``, check.html), 2 (`UserError`) not comparable or bad input."""
    options.start(args)
    options.tolerances(args)  # each given --tolerance-* checked before any work
    _check_options(args)
    named = load_scene(args.scene)
    baseline = store = levels = None
    no_store = ""
    if not args.update_baseline:
        baseline = gate.load_baseline(args.baseline)
        gate.check_identity(baseline, scene=named.name, path=named.path(args.path).name, scene_hash=scene_hash(named))
        gate.check_strategies(baseline, options.requested_strategies(args.strategies) or RunConfig.strategies)
        levels = _levels(args, baseline)
        store, no_store = gate.baseline_store(args.baseline, baseline)
    out = None
    if args.save_images or args.out is not None:
        out = OutputDir(args.out or default_out(named.name, named.path(args.path).name, "check")).refuse_links(
            images.FOLDER)
    strategies = options.run_config(args).strategies
    collector = gate_frames.collector_for(strategies, named.path(args.path).frames, store, update=args.update_baseline)
    prepared, result = options.evaluate_as_asked(args, named, out, writers=() if collector is None else (collector,))
    doc = {**to_document(result, per_frame=False), gate.PER_FRAME_KEY: gate.per_frame_document(result)}
    if args.update_baseline:
        return _update(args, doc, collector, result, prepared)
    verdict = gate.verdict(baseline, doc, levels, same_platform=args.same_platform)
    drift = None if store is None else gate_frames.compare_frames(store, collector)
    frames = drift.document() if drift is not None else {"available": False, "line": no_store}
    verdict = _with_frames(verdict, frames)
    print(verdict.platform.line())
    print(frames["line"])
    if out is not None and (verdict.failed or verdict.warned):
        page = write_check_report(out.file(REPORT), verdict, drift, update_command(args))
        print(f"diff report: {page}")
    print(gate.findings_table(verdict.findings))
    print(verdict.summary())
    gate.write_verdict(verdict, json_path=args.json, junit_path=args.junit)
    return 0 if verdict.passed else 1


def _with_frames(v: gate.Verdict, frames: dict) -> gate.Verdict:
    return replace(v, frames=frames)


def _update(args: argparse.Namespace, doc: dict, collector, result, prepared) -> int:
    """``--update-baseline``: the baseline JSON and, where its top level is rewritten, its frames store."""
    done, wrote = gate.update_with_frames(args.baseline, doc, collector, result)
    kept = f"; frames in {wrote}" if wrote else "; frames store left as it is (it is the primary platform's)"
    print(f"baseline {args.baseline} written ({len(doc['strategies'])} strategies, {prepared.spec.name}/"
          f"{prepared.path.name}; {done}{kept})")
    return 0
