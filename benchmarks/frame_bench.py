"""Where one frame of ``ibr-harness run`` spends its time, phase by phase, as `harness.evaluate.run` runs them.

For every ``--step``-th frame of ``--scene``/``--path`` (default stonehenge/paper; nodes and truth from the cache
``--cache``, rendered there if missing), in one process:

- ``truth``: reading the ground-truth frame from the cache;
- ``synthesis``: `Synthesizer.render_frame` (every strategy, the reference and each node's real geometry from one
  rasterization), against ``synthesis_separate``: what the run did before, `render_many` plus the one-node
  reference synthesizer's `render` plus `render_node` for every other node (interleaved frame by frame, so the
  ratio holds on a noisy machine);
- ``regions``, ``score_job`` (display images and masks) and ``score_frame`` (what a scoring worker does).

CPU time (user + system of this process, llvmpipe's threads included) and wall time per frame, in ms. Writes
benchmarks/out/frame_bench.json.

    .venv/bin/python benchmarks/frame_bench.py [--cache DIR] [--step 5] [--scene stonehenge] [--path paper]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the run's scoring workers (harness.processes)
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from harness.processes import keep_freed_memory  # noqa: E402

keep_freed_memory()  # as the run's processes
from harness.evaluate import run as ev  # noqa: E402
from harness.evaluate import scoring  # noqa: E402
from harness.evaluate.config import REFERENCE_STRATEGY, RunConfig  # noqa: E402
from harness.render.cache import Cache  # noqa: E402
from harness.render.cache import node_digest  # noqa: E402
from harness.render.mitsuba import effective_settings  # noqa: E402
from harness.scene.spec import load_scene  # noqa: E402
from harness.render.variant import resolve_variant  # noqa: E402
from ibr.gl import get_context  # noqa: E402
from ibr.merge import Synthesizer  # noqa: E402
from ibr.glsl import COVERAGE_REAL  # noqa: E402


class _Clock:
    """Sums of CPU and wall seconds per phase."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = {}
        self.wall: dict[str, float] = {}

    def time(self, name: str, f, *args, **kw):
        w, c = time.perf_counter(), time.process_time()
        out = f(*args, **kw)
        self.wall[name] = self.wall.get(name, 0.0) + time.perf_counter() - w
        self.cpu[name] = self.cpu.get(name, 0.0) + time.process_time() - c
        return out


def _separate(gpu: ev._NodeSynthesis, camera, strategies):
    """The former synthesis: the strategies, the reference and every other node's tears, each drawn again."""
    views = gpu.syn.render_many(camera, strategies)
    ref = gpu.reference.render(camera, REFERENCE_STRATEGY)
    others = [gpu.syn.render_node(k, camera).coverage == COVERAGE_REAL for k in range(len(gpu.nodes))
              if k != ref.nodes[0]]
    return views, ref, others


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="stonehenge")
    ap.add_argument("--path", default="paper")
    ap.add_argument("--cache", type=Path, default=None, help="render cache (default the harness's)")
    ap.add_argument("--step", type=int, default=5, help="every step-th frame of the path")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "frame_bench.json")
    args = ap.parse_args()

    variant = resolve_variant(None)
    spec = effective_settings(load_scene(args.scene), variant=variant)
    path = spec.path(args.path)
    run = ev._Run(spec=spec, path=path, config=RunConfig(), variant=variant, cache=Cache(args.cache), quiet=True)
    nodes, meshes = ev._nodes_and_meshes(run)
    cams = path.cameras()[::args.step]
    ctx, options, strategies = get_context(), run.config.options, run.config.strategies
    clock = _Clock()
    with Synthesizer(ctx, nodes, meshes, options=options) as syn, \
            Synthesizer(ctx, nodes, meshes, options=dataclasses.replace(options, nodes_per_view=1)) as ref:
        gpu = ev._NodeSynthesis(nodes=tuple(nodes), syn=syn, reference=ref, digests=tuple(node_digest(n) for n in nodes))
        syn.render_frame(cams[0], strategies, nearest=REFERENCE_STRATEGY, real=True)  # compile, upload
        _separate(gpu, cams[0], strategies)
        for cam in cams:
            truth = clock.time("truth", run.truth, cam)
            frame = clock.time("synthesis", syn.render_frame, cam, strategies, nearest=REFERENCE_STRATEGY,
                               real=True)
            clock.time("synthesis_separate", _separate, gpu, cam, strategies)
            regions = clock.time("regions", ev._frame_regions, run, gpu, cam, truth, scoring.frame_nodes(frame.views))
            job = clock.time("score_job", scoring.score_job, truth, frame.views, frame.nearest, regions, want_maps=False)
            clock.time("score_frame", scoring.score_frame, job)
    n = len(cams)
    doc = {"scene": spec.name, "path": path.name, "frames": n,
           "cpu_ms_per_frame": {k: round(v / n * 1e3, 2) for k, v in clock.cpu.items()},
           "wall_ms_per_frame": {k: round(v / n * 1e3, 2) for k, v in clock.wall.items()}}
    doc["synthesis_separate_over_shared_cpu"] = round(clock.cpu["synthesis_separate"] / clock.cpu["synthesis"], 3)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    for k in clock.cpu:
        print(f"{k:20s} cpu {doc['cpu_ms_per_frame'][k]:8.1f} ms  wall {doc['wall_ms_per_frame'][k]:8.1f} ms")
    print(f"separate / shared synthesis (CPU): {doc['synthesis_separate_over_shared_cpu']}; wrote {args.out}")


if __name__ == "__main__":
    main()
