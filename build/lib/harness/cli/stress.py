"""``ibr-harness stress``: the numerical stress cases; stress.json and stress.md."""
from __future__ import annotations

import argparse
from pathlib import Path

from harness.cli import options
from harness.measure import stress
from harness.outputs.folders import default_out
from harness.outputs.store import write_json
from harness.render.variant import resolve_variant
from ibr.atomic import write_text_atomic
from ibr.triangulation import DEFAULT_METHOD, METHODS


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: ./reports/stress/ under the current folder)")
    p.add_argument("--quick", action="store_true", help="the reduced sizes the test suite runs")
    p.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD,
                   help="triangulation of every node the cases build (default %(default)s)")
    options.add_common(p)


def run(args: argparse.Namespace) -> int:
    """Run the cases; exit 1 if any fails."""
    options.start(args)
    out = args.out or default_out("stress")
    cache = options.checked_cache(args, out)
    variant = resolve_variant(args.variant)
    cases = stress.run_all(quick=args.quick, variant=variant, cache=cache, method=args.method)
    doc = stress.stress_document(cases, variant=variant, quick=args.quick, method=args.method)
    write_json(out / "stress.json", doc)
    write_text_atomic(out / "stress.md", stress.markdown(doc))
    print(stress.cases_table(cases))
    failed = [c.name for c in cases if not c.passed]
    print(f"{len(cases) - len(failed)} of {len(cases)} stress cases passed"
          + (f"; failed: {', '.join(failed)}" if failed else "") + f"; report: {out / 'stress.md'}")
    return 1 if failed else 0
