"""Merge-strategy speed on the paper's walk: Stonehenge, two 256 px nodes, ~30K triangles, 256x256 out.

For every frame of the ``stonehenge`` ``paper`` path (250 frames between the two nodes) each
strategy synthesizes the view, the strategies interleaved frame by frame so that load from other
processes hits them alike and the ratios to ``mesh_layering`` hold on a noisy machine. Reports
frames per second with readback and without (``View.seconds_total`` / ``seconds_synthesis``),
side by side with the paper's SGI numbers (section 7), each strategy's cost relative to
``mesh_layering``, node uploads along the path, and what restricting the secondary node saves.
Writes benchmarks/out/merge_bench.json and prints a table.

    .venv/bin/python benchmarks/merge_bench.py [--frames 250] [--max-triangles 15000]

``--shared`` measures instead what rasterizing each node once per frame for every strategy saves
(`Synthesizer.render_many`, the scoring phase of a run) against rendering each strategy alone
(`Synthesizer.render`, one rasterization per strategy): the synthesis time of a frame for all six
strategies, both ways interleaved frame by frame, median over frames and repeats, on
``--scene``/``--path`` (default stonehenge/short: 256 px faces, 64x64 frames) with the run's default
triangulation (bottomup, 0.5 px), nodes through the harness's cache (``--cache``). It also checks
that both ways give the same images. Writes benchmarks/out/merge_shared_bench.json.

    .venv/bin/python benchmarks/merge_bench.py --shared [--cache /tmp/basecache] [--repeats 20]

The nodes come from reports/stonehenge/nodes/ (``ibr-harness render stonehenge --path paper``);
when missing they are rendered through the harness's cache.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("LP_NUM_THREADS", str(os.cpu_count() or 2))

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ibr.gl import get_context, renderer_name  # noqa: E402
from ibr.merge import PAPER_STRATEGIES, STRATEGIES, Synthesizer  # noqa: E402
from ibr.node import read_node  # noqa: E402
from ibr.options import MergeOptions  # noqa: E402
from ibr.strategies import PAPER_FPS  # noqa: E402
from ibr.triangulation import triangulate  # noqa: E402

UNRESTRICTED = "mesh_layering (restrict_secondary=False)"
TARGET_FPS, TARGET_RATIO = 60.0, 1.5


def load_nodes(node_dir: Path, *, scene: str):
    """The scene's nodes from ``node_dir``, else rendered (only the faces the paper path sees)."""
    from harness.scene.spec import load_scene

    spec = load_scene(scene)
    files = [node_dir / f"{k}.exr" for k in range(len(spec.nodes))]
    if all(f.exists() for f in files):
        return spec, [read_node(f) for f in files]
    from harness.render.cache import Cache
    from harness.render.mitsuba import needed_faces, render_node
    from harness.render.variant import resolve_variant

    variant = resolve_variant()
    faces = needed_faces(spec, spec.path("paper"), variant=variant)
    return spec, [render_node(spec, k, faces=f, variant=variant, cache=Cache.default()) for k, f in enumerate(faces)]


def measure(runs, cams) -> tuple[dict, dict, dict, dict]:
    """Per run name: frame times with readback, frame times without, nodes skipped, triangles drawn.

    The runs, (name, synthesizer, strategy), are interleaved frame by frame.
    """
    for cam in cams[:5]:  # warm-up: shader compilation, framebuffer allocation, first uploads
        for _, synth, strategy in runs:
            synth.render(cam, strategy)
    total = {name: [] for name, _, _ in runs}
    synth_only = {name: [] for name, _, _ in runs}
    skipped = {name: 0 for name, _, _ in runs}
    tris = {name: 0 for name, _, _ in runs}
    for cam in cams:
        for name, synth, strategy in runs:
            v = synth.render(cam, strategy)
            total[name].append(v.seconds_total)
            synth_only[name].append(v.seconds_synthesis)
            skipped[name] += v.nodes_skipped
            tris[name] += v.triangles_drawn
    return total, synth_only, skipped, tris


def strategy_rows(total: dict, synth_only: dict, skipped: dict, tris: dict, n: int) -> dict:
    """The table row of each run from `measure`'s numbers over ``n`` frames, with the paper's."""
    base = np.asarray(total["mesh_layering"])
    rows = {}
    for name in total:
        t, s = np.asarray(total[name]), np.asarray(synth_only[name])
        rows[name] = {
            "fps": n / float(t.sum()),
            "fps_synthesis_only": n / float(s.sum()),
            "ms_median": 1e3 * float(np.median(t)),
            "ms_p95": 1e3 * float(np.percentile(t, 95)),
            "ratio_to_mesh_layering": float(t.sum() / base.sum()),
            "ratio_to_mesh_layering_median_per_frame": float(np.median(t / base)),
            "paper_fps": PAPER_FPS.get(name),
            "paper_ratio_to_mesh_layering": (PAPER_FPS["mesh_layering"] / PAPER_FPS[name]
                                             if name in PAPER_FPS else None),
            "nodes_skipped": skipped[name],
            "triangles_per_frame": tris[name] / n,
        }
    return rows


def run(frames: int | None, node_dir: Path, method: str, max_error: float, max_triangles: int | None) -> dict:
    spec, nodes = load_nodes(node_dir, scene="stonehenge")
    t0 = time.perf_counter()
    meshes = [triangulate(n, method=method, max_error=max_error, max_triangles=max_triangles) for n in nodes]
    tri_seconds = time.perf_counter() - t0
    cams = spec.path("paper").cameras()
    if frames is not None:
        cams = cams[:frames]
    ctx = get_context()
    main = Synthesizer(ctx, nodes, meshes, options=MergeOptions(restrict_secondary=True))
    full = Synthesizer(ctx, nodes, meshes, options=MergeOptions(restrict_secondary=False))
    runs = [(s, main, s) for s in STRATEGIES] + [(UNRESTRICTED, full, "mesh_layering")]
    total, synth_only, skipped, tris = measure(runs, cams)
    uploads = main.uploads
    main.release()
    full.release()

    n = len(cams)
    rows = strategy_rows(total, synth_only, skipped, tris, n)
    return {
        "benchmark": "merge",
        "scene": "stonehenge",
        "path": "paper",
        "frames": n,
        "output": [cams[0].width, cams[0].height],
        "face_size": nodes[0].size,
        "faces_per_node": [int(sum(nd.faces)) for nd in nodes],
        "triangulation": {"method": method, "max_error_px": max_error, "max_triangles_per_node": max_triangles,
                          "triangles": [m.num_triangles for m in meshes],
                          "triangles_total": sum(m.num_triangles for m in meshes),
                          "tear_triangles": [m.stats.tear_triangles for m in meshes],
                          "measured_max_px": [m.stats.measured_max for m in meshes],
                          "seconds": tri_seconds},
        "node_uploads": uploads,
        "strategies": rows,
        "restrict_secondary": {
            "ms_saved_per_frame": 1e3 * (sum(total[UNRESTRICTED]) - sum(total["mesh_layering"])) / n,
            "speedup": rows[UNRESTRICTED]["ratio_to_mesh_layering"],
            "nodes_skipped": skipped["mesh_layering"],
        },
        "targets": {"fps": TARGET_FPS, "ratio_to_mesh_layering": TARGET_RATIO,
                    "met": bool(all(rows[s]["fps"] >= TARGET_FPS for s in PAPER_STRATEGIES)
                                and all(rows[s]["ratio_to_mesh_layering"] <= TARGET_RATIO for s in PAPER_STRATEGIES))},
        "renderer": renderer_name(),
        # On a shared machine fps scale with what else runs (the ratios hold better).
        "load_average_1min": os.getloadavg()[0],
        "lp_num_threads": os.environ.get("LP_NUM_THREADS"),
        "cpu_count": os.cpu_count(),
    }


def measure_shared(scene: str, path: str, cache_dir: Path | None, repeats: int) -> dict:
    """Synthesis time per frame for every strategy: shared rasterization against one per strategy."""
    from harness.render.cache import Cache
    from harness.render.mitsuba import needed_faces, render_node
    from harness.scene.spec import load_scene
    from harness.render.variant import resolve_variant

    spec = load_scene(scene)
    p = spec.path(path)
    variant = resolve_variant()
    cache = Cache(cache_dir) if cache_dir is not None else Cache.default()
    faces = needed_faces(spec, p, variant=variant)
    nodes = [render_node(spec, k, faces=f, variant=variant, cache=cache) for k, f in enumerate(faces)]
    meshes = [triangulate(n, method="bottomup", max_error=0.5) for n in nodes]
    cams = p.cameras()
    ctx = get_context()
    wall = {"per_strategy": [], "shared": []}
    synth = {"per_strategy": [], "shared": []}
    with Synthesizer(ctx, nodes, meshes) as syn:
        for cam in cams:  # warm-up, and the two ways give the same images
            many = syn.render_many(cam, STRATEGIES)
            for s, v in zip(STRATEGIES, many):
                a = syn.render(cam, s)
                if not (np.array_equal(a.color, v.color) and np.array_equal(a.contributions, v.contributions)
                        and np.array_equal(a.tear, v.tear) and np.array_equal(a.background, v.background)):
                    raise AssertionError(f"{s}: render_many differs from render")
        for _ in range(repeats):
            for cam in cams:
                t0 = time.perf_counter()
                views = [syn.render(cam, s) for s in STRATEGIES]
                t1 = time.perf_counter()
                shared = syn.render_many(cam, STRATEGIES)
                t2 = time.perf_counter()
                wall["per_strategy"].append(t1 - t0)
                wall["shared"].append(t2 - t1)
                synth["per_strategy"].append(sum(v.seconds_synthesis for v in views))
                synth["shared"].append(sum(v.seconds_synthesis for v in shared))
    med = {k: {w: 1e3 * float(np.median(v[w])) for w in v} for k, v in (("wall_ms", wall), ("synthesis_ms", synth))}
    return {
        "benchmark": "merge_shared_rasterization",
        "scene": scene, "path": path, "frames": len(cams), "repeats": repeats,
        "output": [cams[0].width, cams[0].height], "face_size": nodes[0].size,
        "triangles": [m.num_triangles for m in meshes], "strategies": list(STRATEGIES),
        "median_per_frame": med,
        "ratio_shared_to_per_strategy": {k: med[k]["shared"] / med[k]["per_strategy"] for k in med},
        "ratio_median_per_frame": float(np.median(np.asarray(wall["shared"]) / np.asarray(wall["per_strategy"]))),
        "renderer": renderer_name(),
        "load_average_1min": os.getloadavg()[0],
        "lp_num_threads": os.environ.get("LP_NUM_THREADS"),
        "cpu_count": os.cpu_count(),
    }


def main_shared(args) -> int:
    res = measure_shared(args.scene, args.path, args.cache, args.repeats)
    out = args.out if args.out != DEFAULT_OUT else DEFAULT_OUT.with_name("merge_shared_bench.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    m = res["median_per_frame"]
    print(f"{res['scene']}/{res['path']}: {res['frames']} frames x {res['repeats']}, {res['output'][0]}x{res['output'][1]}, "
          f"{res['face_size']} px faces, triangles {res['triangles']}, {res['renderer']}, load {res['load_average_1min']:.1f}")
    print(f"all {len(res['strategies'])} strategies, ms per frame (median): "
          f"per strategy {m['wall_ms']['per_strategy']:.2f} wall / {m['synthesis_ms']['per_strategy']:.2f} synthesis; "
          f"shared {m['wall_ms']['shared']:.2f} wall / {m['synthesis_ms']['shared']:.2f} synthesis")
    r = res["ratio_shared_to_per_strategy"]
    print(f"shared / per strategy: {r['wall_ms']:.3f} wall, {r['synthesis_ms']:.3f} synthesis, "
          f"{res['ratio_median_per_frame']:.3f} median of per-frame ratios")
    print(f"wrote {out}")
    return 0


DEFAULT_OUT = ROOT / "benchmarks" / "out" / "merge_bench.json"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=None, help="first N frames of the path (default all 250)")
    ap.add_argument("--nodes", type=Path, default=ROOT / "reports" / "stonehenge" / "nodes")
    ap.add_argument("--method", default="topdown", help="triangulation method (topdown, bottomup)")
    ap.add_argument("--max-error", type=float, default=0.005,
                    help="triangulation error bound, px (topdown 0.005 with the budget: ~27K triangles)")
    ap.add_argument("--max-triangles", type=int, default=15000,
                    help="triangle budget per node, 0 for none (2 nodes x 15000 ~ the paper's 30K)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--shared", action="store_true",
                    help="measure shared rasterization (render_many) against one per strategy instead")
    ap.add_argument("--scene", default="stonehenge", help="--shared: the scene (default stonehenge)")
    ap.add_argument("--path", default="short", help="--shared: the path (default short)")
    ap.add_argument("--cache", type=Path, default=None, help="--shared: cache folder (default the harness's)")
    ap.add_argument("--repeats", type=int, default=20, help="--shared: passes over the path's frames")
    args = ap.parse_args()
    if args.shared:
        return main_shared(args)
    res = run(args.frames, args.nodes, args.method, args.max_error, args.max_triangles or None)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    tr = res["triangulation"]
    print(f"stonehenge/paper: {res['frames']} frames, {res['output'][0]}x{res['output'][1]}, "
          f"{tr['triangles_total']} triangles ({tr['method']}, max_error {tr['max_error_px']} px, "
          f"budget {tr['max_triangles_per_node']}/node), uploads {res['node_uploads']}, {res['renderer']}, "
          f"load {res['load_average_1min']:.1f}")
    print(f"{'strategy':44s} {'fps':>7s} {'synth fps':>9s} {'ms p50':>7s} {'x layer':>7s} "
          f"{'paper fps':>9s} {'paper x':>7s} {'skipped':>7s}")
    for name, r in res["strategies"].items():
        pf = f"{r['paper_fps']:.2f}" if r["paper_fps"] else "-"
        pr = f"{r['paper_ratio_to_mesh_layering']:.2f}" if r["paper_ratio_to_mesh_layering"] else "-"
        print(f"{name:44s} {r['fps']:7.1f} {r['fps_synthesis_only']:9.1f} {r['ms_median']:7.2f} "
              f"{r['ratio_to_mesh_layering']:7.2f} {pf:>9s} {pr:>7s} {r['nodes_skipped']:7d}")
    rs = res["restrict_secondary"]
    print(f"restricting the secondary node: {rs['ms_saved_per_frame']:.2f} ms/frame saved "
          f"(unrestricted is {rs['speedup']:.2f}x), {rs['nodes_skipped']} of {res['frames']} secondary draws skipped")
    print(f"targets (>= {TARGET_FPS:.0f} fps, <= {TARGET_RATIO}x layering): {'met' if res['targets']['met'] else 'MISSED'}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
