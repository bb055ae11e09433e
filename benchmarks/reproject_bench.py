"""Reprojection speed: one node's ~30K-triangle mesh drawn along a camera path, readback included.

Compares `ibr.reproject.render` (projective cube-map texturing, two RGBA32F targets, culling)
with the floor (`harness.measure.raster_floor.FloorDraw`): the same triangles from the same buffers drawn
untextured into one RGBA32F target in one pass and read back. Writes
benchmarks/out/reproject_bench.json and prints a table; ``/floor`` is the bench's
``reprojection_vs_floor`` for this node (`harness.measure.raster_floor.measure_floor` times its own analytic one).

    .venv/bin/python benchmarks/reproject_bench.py [--node FILE.exr] [--frames 200]

Without ``--node`` it uses the synthetic box room with a sphere from the reprojection tests,
s = 256 per face (the paper's node size), triangulated with ``bottomup`` to ~30K triangles
(the paper's Stonehenge: 30K triangles for two such nodes).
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

from harness.measure.raster_floor import FloorDraw, interleaved_times, path_cameras  # noqa: E402
from ibr.camera import Camera  # noqa: E402
from ibr.gl import get_context, renderer_name  # noqa: E402
from ibr.node import read_node  # noqa: E402
from ibr.reproject import GpuNode, render  # noqa: E402
from ibr.triangulation import triangulate  # noqa: E402


def load_node(path: Path | None):
    """The node at ``path``, else the synthetic room; and a description of it."""
    if path is not None:
        return read_node(path), str(path)
    from ibr.analytic import cubic_room_node
    return cubic_room_node(256), "synthetic near-cubic room with sphere (ibr.analytic), s=256"


def time_sizes(node, mesh, frames: int) -> list[dict]:
    """Per output size: each variant's frame times (`harness.measure.raster_floor.interleaved_times`), and the mean
    faces drawn."""
    ctx = get_context()
    radius = 0.3 * float(np.median(node.depth[node.hit]))
    rows = []
    with GpuNode(ctx, mesh, node) as g:
        for size in (256, 512):
            cams = [Camera(tuple(node.center + np.asarray(c.eye)), c.forward, c.up, c.fov, size, size)
                    for c in path_cameras(frames, size, radius)]
            with FloorDraw(g, size) as floor:
                fns = {"render_cull": lambda c: render(g, c, cull=True),
                       "render_nocull": lambda c: render(g, c, cull=False),
                       "render_fill_gaps": lambda c: render(g, c, fill_gaps=True), "floor": floor}
                row = dict(zip(fns, interleaved_times(list(fns.values()), cams, warmup=5)))
            row["size"] = size
            faces = [render(g, c).faces_drawn for c in cams[:50]]
            row["mean_faces_drawn"] = float(np.mean(faces))
            rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--node", type=Path, help="node EXR (default: the synthetic room, s = 256)")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--triangles", type=int, default=30000, help="bottomup triangle budget")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "reproject_bench.json")
    args = ap.parse_args()

    node, source = load_node(args.node)
    t0 = time.perf_counter()
    # A bound finer than any budget can meet, so the budget decides the triangle count.
    mesh = triangulate(node, method="bottomup", max_error=1e-3, max_triangles=args.triangles)
    tri_seconds = time.perf_counter() - t0
    rows = time_sizes(node, mesh, args.frames)

    result = {
        "renderer": renderer_name(),
        "lp_num_threads": os.environ.get("LP_NUM_THREADS"),
        "load_average_1min": os.getloadavg()[0],  # other processes on the machine skew the times
        "node": source,
        "face_size": node.size,
        "triangles": mesh.num_triangles,
        "tear_triangles": int(mesh.tear.sum()),
        "triangulate_max_error_px": mesh.stats.measured_max,
        "triangulate_seconds": tri_seconds,
        "frames": args.frames,
        "results": [],
    }
    print(f"renderer: {result['renderer']}; node: {source}; {mesh.num_triangles} triangles "
          f"({result['tear_triangles']} tears), triangulated in {tri_seconds:.1f} s")
    print(f"{'size':>5} {'variant':>17} {'mean ms':>8} {'median ms':>9} {'p95 ms':>7} {'fps':>7} {'/floor':>7}")
    for row in rows:
        floor = float(np.median(row["floor"]))
        entry = {"size": row["size"], "mean_faces_drawn": row["mean_faces_drawn"]}
        for name in ("render_cull", "render_nocull", "render_fill_gaps", "floor"):
            t = row[name]
            med = float(np.median(t))
            entry[name] = {"mean_ms": 1e3 * float(t.mean()), "median_ms": 1e3 * med,
                           "p95_ms": 1e3 * float(np.percentile(t, 95)), "fps": 1.0 / med,
                           "vs_floor": med / floor}
            e = entry[name]
            print(f"{row['size']:>5} {name:>17} {e['mean_ms']:8.2f} {e['median_ms']:9.2f} {e['p95_ms']:7.2f} "
                  f"{e['fps']:7.1f} {e['vs_floor']:7.2f}")
        result["results"].append(entry)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
