"""Reference-render cost: seconds per node (6 faces, colour + geometry) and per ground-truth frame,
against face resolution and spp, for each usable Mitsuba variant. Writes
``benchmarks/out/render_bench.json`` and prints a table.

    .venv/bin/python benchmarks/render_bench.py [--scene stonehenge] [--res 64 128 256] [--spp 4 16 64]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from pathlib import Path

from harness.render.cache import Cache
from harness.render.mitsuba import render_node, render_truth
from harness.scene.spec import load_scene
from harness.render.variant import FALLBACK, PREFERRED, resolve_variant

OUT = Path(__file__).resolve().parent / "out" / "render_bench.json"


def _best_of(fn, *, budget_s: float = 1.0, max_runs: int = 3) -> float:
    """Fastest of up to ``max_runs`` timings, stopping once ``budget_s`` is spent."""
    times, spent = [], 0.0
    while len(times) < max_runs and (not times or spent < budget_s):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
        spent += times[-1]
    return min(times)


def bench(scene: str, resolutions: list[int], spps: list[int]) -> dict:
    """Timings for every variant that renders here."""
    base = load_scene(scene)
    variants = [PREFERRED, FALLBACK] if resolve_variant() == PREFERRED else [FALLBACK]
    rows = []
    for variant in variants:
        for res in resolutions:
            for spp in spps:
                spec = dataclasses.replace(base, render=dataclasses.replace(base.render, face_resolution=res, spp=spp))
                cam = dataclasses.replace(base.paths[0].camera(0), width=res, height=res)
                nocache = Cache(None)
                render_node(spec, 0, variant=variant, cache=nocache)  # warm-up: scene load, kernel compile
                render_truth(spec, cam, variant=variant, cache=nocache)
                node_s = _best_of(lambda: render_node(spec, 0, variant=variant, cache=nocache))
                frame_s = _best_of(lambda: render_truth(spec, cam, variant=variant, cache=nocache))
                rows.append({"variant": variant, "resolution": res, "spp": spp, "node_s": node_s,
                             "frame_s": frame_s, "msamples_per_s": 7 * res * res * spp / 1e6 / (node_s + frame_s)})
    return {"scene": scene, "integrator": base.render.integrator, "machine": platform.node(),
            "cpus": os.cpu_count(), "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="stonehenge")
    ap.add_argument("--res", type=int, nargs="+", default=[64, 128, 256])
    ap.add_argument("--spp", type=int, nargs="+", default=[4, 16, 64])
    args = ap.parse_args()
    t = time.perf_counter()
    result = bench(args.scene, args.res, args.spp)
    result["total_s"] = time.perf_counter() - t
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'variant':<12} {'res':>5} {'spp':>4} {'node s':>8} {'frame s':>8} {'Msamp/s':>8}")
    for r in result["rows"]:
        print(f"{r['variant']:<12} {r['resolution']:>5} {r['spp']:>4} {r['node_s']:>8.3f} {r['frame_s']:>8.3f} "
              f"{r['msamples_per_s']:>8.2f}")
    print(f"total {result['total_s']:.1f} s; wrote {OUT}")


if __name__ == "__main__":
    main()
