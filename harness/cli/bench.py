"""``ibr-harness bench``: run time against error; bench.json and bench.html."""
from __future__ import annotations

import argparse
from pathlib import Path

from harness.cli import options
from harness.measure.bench import TARGETS, run_bench
from harness.measure.bench_report import write_bench
from harness.outputs.folders import default_out
from harness.render.cluster import exported
from harness.render.variant import resolve_variant
from harness.scene.spec import load_scene


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", nargs="?", default="stonehenge", help="built-in scene or scene TOML (default stonehenge)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: ./reports/<scene>/bench/ under the current folder)")
    p.add_argument("--path", default=None,
                   help="camera path (default: the scene's path named paper, or short with --quick, else its first)")
    p.add_argument("--quick", action="store_true", help="tiny path and sizes: a smoke test, not a measurement")
    options.add_plugins(p)
    options.add_common(p)
    options.add_scheduler(p)


def run(args: argparse.Namespace) -> int:
    """Time every configuration against its error and write bench.json and bench.html."""
    options.start(args)
    spec = load_scene(args.scene)
    out = args.out or default_out(spec.name, "bench")
    cache = options.checked_cache(args, out)
    # The end-to-end runs render there; the sweep times Mitsuba here.
    with exported(args.scheduler, args.scheduler_timeout):
        result = run_bench(args.scene, quick=args.quick, path=args.path, variant=resolve_variant(args.variant),
                           cache=cache)
    _, html = write_bench(result, out)
    h = result.headline
    fps = ", ".join(f"{s} {v:.1f} (paper {h.paper_fps[s]})" for s, v in h.fps.items())
    targets = ", ".join(f"{k} {getattr(h, k):.3g} ({'met' if ok else 'not met'}: {TARGETS[k]:g})"
                        for k, ok in h.targets_met.items())
    print(f"{spec.name} bench: synthesis {h.synthesis_vs_render:.1f}x faster than rendering; fps {fps}; "
          f"run cold {h.cold_run_s:.1f} s, warm {h.warm_run_s:.1f} s; reprojection {h.reprojection_vs_floor:.2f}x "
          f"the floor; scoring {h.scoring_ms_per_frame:.0f} ms per frame; targets: {targets}; "
          f"{sum(p.pareto for p in result.points)} of {len(result.points)} points on the front; report: {html}")
    return 0
