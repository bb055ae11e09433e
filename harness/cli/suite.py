"""``ibr-harness suite``: every run of a suite TOML, or all of them gated against a folder of baselines."""
from __future__ import annotations

import argparse
from pathlib import Path

from harness import suite
from harness.cli import options
from harness.errors import UserError
from harness.evaluate.config import RunConfig
from harness.outputs.folders import OutputDir, check_folder, default_out
from harness.render.variant import resolve_variant


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("first", metavar="[check] SUITE.toml", help="the suite file (scenes/suite.toml: the built-in "
                   "scenes' short paths); 'check' first gates every run against --baseline")
    p.add_argument("suite_file", nargs="?", default=None, help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: ./reports/suites/<suite>/ under the current folder)")
    p.add_argument("--baseline", type=Path, default=None, help="suite check: folder of <run>.json baselines")
    p.add_argument("--update-baseline", action="store_true", help="suite check: rewrite the baselines from these runs")
    options.add_tolerances(p)
    p.add_argument("--workers", type=int, default=RunConfig.workers,
                   help="scoring processes per run (default %(default)s; 0 scores in-process)")
    options.add_quality(p)
    options.add_common(p)
    options.add_scheduler(p)


def run(args: argparse.Namespace) -> int:
    """``suite SUITE.toml``, or ``suite check SUITE.toml --baseline DIR``: exit 1 if any run regressed, 2 if
    any is not comparable."""
    options.start(args)
    checking = args.first == "check" and args.suite_file is not None
    if args.suite_file is not None and not checking:
        raise UserError(f"suite takes SUITE.toml, or check SUITE.toml; got {args.first!r} {args.suite_file!r}")
    if not checking and (args.baseline is not None or args.update_baseline):
        raise UserError("--baseline and --update-baseline belong to suite check: "
                        "ibr-harness suite check SUITE.toml --baseline DIR")
    if checking and args.baseline is None:
        raise UserError("suite check needs --baseline DIR (the folder of the runs' baselines)")
    gate = suite.Gate(baselines=args.baseline, update=args.update_baseline, tolerances=options.given_tolerances(args),
                      same_platform=args.same_platform) if checking else None
    if checking and args.update_baseline:
        check_folder(args.baseline, "--baseline")
    s = suite.load_suite(args.suite_file if checking else args.first, quality=options.quality(args))
    out = OutputDir(args.out or default_out("suites", s.name)).refuse_links(suite.RUNS)
    cache = options.checked_cache(args, out.root)
    result = suite.run_suite(s, out=out, variant=resolve_variant(args.variant), cache=cache, scheduler=args.scheduler,
                             scheduler_timeout=args.scheduler_timeout, workers=args.workers, check=gate,
                             quiet=args.quiet)
    print(suite.runs_table(result))
    print(suite.suite_summary(result, out))
    return result.exit_status
