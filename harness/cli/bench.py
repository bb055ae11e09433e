"""``ibr-harness bench``: run time against error; bench.json and bench.html."""
from __future__ import annotations

import argparse
from pathlib import Path

from harness.cli import options
from harness.measure.bench import TARGETS, run_bench
from harness.measure.bench_report import write_bench, write_scaling
from harness.measure.scaling import run_scaling
from harness.outputs.folders import check_folder, default_out
from harness.outputs.html import num
from harness.render.cluster import exported
from harness.render.variant import resolve_variant
from harness.scene.spec import SceneSpec, load_scene


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", nargs="?", default="stonehenge", help="built-in scene or scene TOML (default stonehenge)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: ./reports/<scene>/bench/ under the current folder)")
    p.add_argument("--path", default=None,
                   help="camera path (default: the scene's path named paper, or short with --quick, else its first)")
    p.add_argument("--quick", action="store_true", help="tiny path and sizes: a smoke test, not a measurement")
    p.add_argument("--scaling", action="store_true",
                   help="only how a warm run's cost grows with frames, view and face resolution, nodes and strategies "
                        "(log-log slopes); writes scaling.json and scaling.html, not bench.json (long; --quick: a "
                        "reduced grid)")
    options.add_quality(p)
    options.add_plugins(p)
    options.add_common(p)
    options.add_scheduler(p)


def run(args: argparse.Namespace) -> int:
    """Time every configuration against its error and write bench.json and bench.html."""
    options.start(args)
    spec = load_scene(args.scene)
    out = args.out or default_out(spec.name, "bench")
    if args.scaling:
        return _run_scaling(args, spec, out)
    cache = options.checked_cache(args, out)
    # The end-to-end runs render there; the sweep times Mitsuba here.
    with exported(args.scheduler, args.scheduler_timeout):
        result = run_bench(args.scene, quick=args.quick, path=args.path, variant=resolve_variant(args.variant),
                           cache=cache, quality=options.quality_name(args))
    _, html = write_bench(result, out)
    h = result.headline
    fps = ", ".join(f"{s} {v:.1f} (paper {h.paper_fps[s]})" for s, v in h.fps.items())
    targets = ", ".join(f"{k} {getattr(h, k):.3g} ({'met' if ok else 'not met'}: {TARGETS[k]:g})"
                        for k, ok in h.targets_met.items())
    levers = ", ".join(f"{p.lever} {num(p.best_pooled_psnr, 2)} dB, warm {p.warm_run_s:.1f} s" for p in result.levers)
    print(f"{spec.name} bench: synthesis {h.synthesis_vs_render:.1f}x faster than rendering; fps {fps}; "
          f"run cold {h.cold_run_s:.1f} s, warm {h.warm_run_s:.1f} s; reprojection {h.reprojection_vs_floor:.2f}x "
          f"the floor; scoring {h.scoring_ms_per_frame:.0f} ms per frame; targets: {targets}; "
          f"{sum(p.pareto for p in result.points)} of {len(result.points)} points on the front; levers: {levers}; "
          f"report: {html}")
    return 0


def _run_scaling(args: argparse.Namespace, spec: SceneSpec, out: Path) -> int:
    """``--scaling``: the cost-against-work grid alone, into scaling.json and scaling.html."""
    check_folder(out, "output folder")  # before minutes of runs, not after
    result = run_scaling(args.scene, quick=args.quick, path=args.path, variant=resolve_variant(args.variant))
    _, html = write_scaling(result, out)
    s = next(f for f in result.factors if f.name == "resolution")
    slopes = ", ".join(f"{f.name} {num(f.slope, 2)}" for f in result.factors)
    per_frame = ", ".join(f"{p.label} {num(p.wall_per_frame_s, 3)} s" for p in s.points)
    print(f"{spec.name} scaling: log-log slopes of warm cost: {slopes}; per frame: {per_frame}; "
          f"{result.elapsed_s:.0f} s; report: {html}")
    return 0
