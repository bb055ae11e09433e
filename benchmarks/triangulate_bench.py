"""Triangulation cost and accuracy: time, triangle count and measured error per method and bound.

Writes benchmarks/out/triangulate_bench.json and prints a table; for ``bottomup`` and ``collapse``
the ratio of their triangles to topdown's at the same measured error (x/td, topdown interpolated
log-log over its sweep). By default the node is the
synthetic 6x256x256 box room with a sphere from the tests (analytic depth); ``--node FILE.exr``
uses a rendered node instead (e.g. reports/stonehenge/nodes/0.exr).

    .venv/bin/python benchmarks/triangulate_bench.py [--node FILE.exr] [--size 256] [--out FILE.json]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from ibr.node import read_node  # noqa: E402
from ibr.triangulation import METHODS, triangulate  # noqa: E402

BOUNDS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0)
"""Error bounds swept (px of reprojection error, see ibr.triangulation)."""


def synthetic_nodes(size: int) -> dict:
    """The test suite's analytic nodes: the off-centre box room with a sphere, and the inside
    of a sphere (smooth, no creases)."""
    from ibr.analytic import OFFCENTRE_SPHERE, inside_sphere_node, offcentre_room_node

    return {"room+sphere": offcentre_room_node(size, sphere=OFFCENTRE_SPHERE),
            "inside-sphere": inside_sphere_node(size)}


def topdown_triangles_at(rows: list[dict], error: float) -> float | None:
    """Topdown's triangle count at a measured max error, interpolated log-log over the sweep."""
    pts = sorted((r["measured_max"], r["triangles"]) for r in rows if r["method"] == "topdown"
                 and r["measured_max"] > 0)
    if not pts or not (pts[0][0] <= error <= pts[-1][0]):
        return None
    e, t = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.exp(np.interp(np.log(error), e, t)))


def run(node, name: str) -> list[dict]:
    rows = []
    for method in METHODS:
        for bound in (BOUNDS if method != "grid" else (0.5,)):
            t0 = time.perf_counter()
            mesh = triangulate(node, method=method, max_error=bound)
            dt = time.perf_counter() - t0
            st = mesh.stats
            rows.append({"node": name, "method": method, "max_error": bound, "seconds": round(dt, 4),
                         "triangles": st.triangles, "tear_triangles": st.tear_triangles,
                         "measured_max": st.measured_max, "measured_mean": st.measured_mean,
                         "uncovered": st.uncovered})
    for r in rows:
        if r["method"] in ("bottomup", "collapse"):
            td = topdown_triangles_at(rows, r["measured_max"])
            r["topdown_triangles_at_same_error"] = None if td is None else round(td, 1)
            r["ratio_to_topdown"] = None if td is None else round(r["triangles"] / td, 3)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--node", type=Path, help="a rendered node (EXR cube map) instead of the synthetic ones")
    ap.add_argument("--size", type=int, default=256, help="face size of the synthetic nodes")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "triangulate_bench.json")
    args = ap.parse_args()
    nodes = {args.node.name: read_node(args.node)} if args.node else synthetic_nodes(args.size)
    rows = []
    for name, node in nodes.items():
        rows += run(node, name)
    print(f"{'node':14} {'method':9} {'bound':>6} {'sec':>7} {'tris':>7} {'tears':>6} {'max px':>8} "
          f"{'mean px':>8} {'x/td':>6}")
    for r in rows:
        ratio = r.get("ratio_to_topdown")
        print(f"{r['node']:14} {r['method']:9} {r['max_error']:6.2f} {r['seconds']:7.3f} {r['triangles']:7d} "
              f"{r['tear_triangles']:6d} {r['measured_max']:8.4f} {r['measured_mean']:8.4f} "
              f"{'' if ratio is None else f'{ratio:6.2f}'}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"cpu_count": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
            "machine": platform.machine(), "face_size": next(iter(nodes.values())).size}
    args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
