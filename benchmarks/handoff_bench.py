"""What a scoring worker's frame costs besides the scoring: the pickled images, and glibc's handling of freed memory.

Synthesizes every ``--step``-th frame of ``--scene``/``--path`` (default stonehenge/paper; nodes and truth from the
cache ``--cache``) as `harness.evaluate.run` does, then in two fresh processes, one with glibc's default malloc and one
after `harness.processes.keep_freed_memory` (what the run's processes do), scores each frame two ways, best of
``--repeats``, reporting user and system CPU ms per frame:

- ``pickled``: the job unpickled (as a pool worker receives it), then `score_frame`;
- ``handed``: the truth and images read in place from shared memory (`harness.evaluate.handoff`), then `score_frame`.

Also times pickling a job in the sending process. Writes benchmarks/out/handoff_bench.json.

    .venv/bin/python benchmarks/handoff_bench.py [--cache DIR] [--step 20] [--repeats 2]
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the run's scoring workers (harness.processes)
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _jobs(scene: str, path: str, cache: Path | None, step: int) -> list:
    from harness.evaluate import run as ev
    from harness.evaluate.config import RunConfig
    from harness.render.cache import Cache
    from harness.render.cache import node_digest
    from harness.render.mitsuba import effective_settings
    from harness.scene.spec import load_scene
    from harness.render.variant import resolve_variant
    from ibr.gl import get_context
    from ibr.merge import Synthesizer

    variant = resolve_variant(None)
    spec = effective_settings(load_scene(scene), variant=variant)
    p = spec.path(path)
    run = ev._Run(spec=spec, path=p, config=RunConfig(), variant=variant, cache=Cache(cache), quiet=True)
    nodes, meshes = ev._nodes_and_meshes(run)
    with Synthesizer(get_context(), nodes, meshes, options=run.config.options) as syn:
        gpu = ev._NodeSynthesis(nodes=tuple(nodes), syn=syn, reference=syn, digests=tuple(node_digest(n) for n in nodes))
        return [ev._synthesize_frame(run, gpu, cam, want_maps=False).job for cam in p.cameras()[::step]]


def _child(blob_path: str, keep: bool, repeats: int) -> None:
    """In a fresh process: score the saved jobs both ways; prints JSON."""
    if keep:
        from harness.processes import keep_freed_memory
        keep_freed_memory()
    from harness.evaluate import scoring
    from harness.evaluate.handoff import Handoff

    blobs = pickle.loads(Path(blob_path).read_bytes())
    with Handoff(len(blobs)) as handoff:
        handed = []
        for b in blobs:
            job = pickle.loads(b)
            handed.append((scoring._stripped(job), handoff.put((job.truth, *job.images))[1]))
        scoring._score_handed(*handed[0])  # compiled loops loaded, first allocations made

        def cpu(fn) -> tuple[float, float]:
            best = (float("inf"), float("inf"))
            for _ in range(repeats):
                t = os.times()
                fn()
                u, s = os.times().user - t.user, os.times().system - t.system
                best = min(best, (u, s), key=sum)
            return best

        pickled = cpu(lambda: [scoring.score_frame(pickle.loads(b)) for b in blobs])
        shared = cpu(lambda: [scoring._score_handed(j, a) for j, a in handed])
    n = len(blobs)
    print(json.dumps({name: {"user_ms": round(u / n * 1e3, 1), "sys_ms": round(s / n * 1e3, 1)}
                      for name, (u, s) in (("pickled", pickled), ("handed", shared))}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="stonehenge")
    ap.add_argument("--path", default="paper")
    ap.add_argument("--cache", type=Path, default=None, help="render cache (default the harness's)")
    ap.add_argument("--step", type=int, default=20, help="every step-th frame of the path")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "handoff_bench.json")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child(args.child[0], args.child[1] == "keep", args.repeats)
        return
    jobs = _jobs(args.scene, args.path, args.cache, args.step)
    t0 = time.process_time()
    blobs = [pickle.dumps(j, protocol=pickle.HIGHEST_PROTOCOL) for j in jobs]
    dumps_ms = (time.process_time() - t0) / len(jobs) * 1e3
    doc = {"scene": args.scene, "path": args.path, "frames": len(jobs), "job_mb": round(len(blobs[0]) / 1e6, 2),
           "pickle_dumps_ms": round(dumps_ms, 1)}
    with tempfile.TemporaryDirectory() as tmp:
        blob_path = Path(tmp) / "jobs.pkl"
        blob_path.write_bytes(pickle.dumps(blobs))
        for malloc in ("default", "keep"):
            out = subprocess.run([sys.executable, __file__, "--repeats", str(args.repeats), "--child", str(blob_path),
                                  malloc], capture_output=True, text=True, check=True, cwd=ROOT).stdout
            doc[f"malloc_{malloc}"] = json.loads(out.strip().splitlines()[-1])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"job {doc['job_mb']} MB, pickling it {doc['pickle_dumps_ms']} ms")
    for malloc in ("default", "keep"):
        for way, v in doc[f"malloc_{malloc}"].items():
            print(f"malloc {malloc:8s} {way:8s} user {v['user_ms']:6.1f} ms  sys {v['sys_ms']:6.1f} ms per frame")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
