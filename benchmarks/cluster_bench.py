"""Renders on Dask against renders in-process: the cold ``ibr-harness render`` of the default scene
in this process, on a `distributed.LocalCluster` (``--scheduler local``), and on a ``dask scheduler``
with 1 and with 2 ``dask worker`` processes on this machine; and the overhead per task. Writes
``benchmarks/out/cluster_bench.json`` and prints a table.

    .venv/bin/python benchmarks/cluster_bench.py [--scene stonehenge] [--path paper] [--tasks 200]

Each render is a fresh ``ibr-harness render`` process with an empty cache (cold: Mitsuba's import, the
scene's load and its kernels' compilation included); the workers are started, and have joined, before
the clock starts, as on a cluster whose workers outlive a command. The overhead per task is the
round trip of ``--tasks`` tasks through the scheduler with one worker: tasks that do nothing, and
tasks that return a truth frame's arrays at the path's resolution (what a render task sends back).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from harness.render.cluster import LOCAL, Image, Rendered, spawn
from harness.scene.spec import load_scene
from harness.render.variant import resolve_variant

OUT = Path(__file__).resolve().parent / "out" / "cluster_bench.json"


def _render_s(scene: str, path: str, variant: str, scheduler: str | None) -> float:
    """Wall seconds of a cold ``ibr-harness render`` (fresh process, empty cache)."""
    with tempfile.TemporaryDirectory(prefix="ibr-cluster-bench-") as tmp:
        argv = [sys.executable, "-m", "harness.cli", "render", scene, "--path", path, "--variant", variant,
                "--cache-dir", f"{tmp}/cache", "--out", f"{tmp}/out"] + (["--scheduler", scheduler] if scheduler else [])
        t0 = time.perf_counter()
        r = subprocess.run(argv, capture_output=True, text=True, env=dict(os.environ, IBR_HARNESS_SCHEDULER=""))
        seconds = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed (exit {r.returncode}): {r.stderr.strip()[-400:]}")
    return seconds


def _nothing(i: int) -> int:
    return i


def _frame(shape: tuple[int, int]) -> Rendered:
    """What a truth task returns, at ``shape`` (random values: nothing compresses away in transit)."""
    rng = np.random.default_rng(0)
    h, w = shape
    return Rendered(images=(Image(color=rng.random((h, w, 3), dtype=np.float32),
                                  depth=rng.random((h, w), dtype=np.float32), hit=np.ones((h, w), bool),
                                  normal=rng.random((h, w, 3), dtype=np.float32)),), seconds=0.0)


def _overhead_ms(address: str, tasks: int, shape: tuple[int, int]) -> dict:
    """Milliseconds per task of ``tasks`` empty tasks and of as many frame-returning ones."""
    from distributed import Client, as_completed

    out = {}
    with Client(address, set_as_default=False) as client:
        for label, fn, arg in (("empty_task_ms", _nothing, 0), ("frame_task_ms", _frame, shape)):
            client.submit(fn, arg, pure=False).result()  # warm-up: the function reaches the worker
            t0 = time.perf_counter()
            futures = [client.submit(fn, arg, pure=False) for _ in range(tasks)]
            for f in as_completed(futures, loop=client.loop):
                f.result()
            out[label] = (time.perf_counter() - t0) / tasks * 1e3
    return out


def bench(scene: str, path: str, tasks: int) -> dict:
    """Every timing of the benchmark."""
    variant = resolve_variant()
    p = load_scene(scene).path(path)
    cold = {"in_process": _render_s(scene, path, variant, None),
            "local_cluster": _render_s(scene, path, variant, LOCAL)}
    for n in (1, 2):
        with spawn(n) as procs:
            cold[f"workers_{n}"] = _render_s(scene, path, variant, procs.address)
            if n == 1:
                overhead = _overhead_ms(procs.address, tasks, (p.resolution[1], p.resolution[0]))
    return {"scene": scene, "path": path, "frames": p.frames, "resolution": list(p.resolution), "variant": variant,
            "cores": os.cpu_count(), "machine": platform.node(), "cold_render_s": cold,
            "overhead_per_task": dict(overhead, tasks=tasks),
            "faster_without_cluster": cold["in_process"] <= min(v for k, v in cold.items() if k != "in_process")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="stonehenge")
    ap.add_argument("--path", default="paper")
    ap.add_argument("--tasks", type=int, default=200)
    args = ap.parse_args()
    result = bench(args.scene, args.path, args.tasks)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    out = OUT if args.path == "paper" else OUT.with_name(f"cluster_bench_{args.path}.json")
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{args.scene}/{args.path} ({result['frames']} frames, {result['cores']} cores, {result['variant']}): "
          "cold render, s")
    for k, v in result["cold_render_s"].items():
        print(f"  {k:<14} {v:8.1f}")
    o = result["overhead_per_task"]
    print(f"overhead per task: {o['empty_task_ms']:.2f} ms empty, {o['frame_task_ms']:.2f} ms returning a frame; "
          f"wrote {out}")


if __name__ == "__main__":
    main()
