"""Cost of classifying a frame's regions (`harness.score.regions.classify`), the per-frame work regions add, against
reading them back from the render cache as a warm run does.

Nodes and truth frames come through the render cache (warm it with ``ibr-harness render``); every
``--stride``-th frame of the path is classified once against all the path's nodes, stored in a temporary
cache and read back (`harness.render.cache.Cache.get`, checked, as `harness.evaluate.run` reads them). Writes JSON
(atomically) and prints the medians::

    .venv/bin/python benchmarks/regions_bench.py [--scene stonehenge] [--path paper] [--stride 25] \\
        [--cache-dir DIR] [--out benchmarks/out/regions_bench.json]
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from harness.score import regions as rg
from harness.render.cache import Cache, Expect, cache_key, node_digest
from harness.score.regions import classify
from harness.render.mitsuba import needed_faces, render_node, render_truth
from harness.scene.spec import load_scene
from harness.render.variant import resolve_variant
from ibr.atomic import write_text_atomic


def main(argv=None) -> int:
    """Time `classify` on the path's frames and write the JSON."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="stonehenge")
    p.add_argument("--path", default="paper")
    p.add_argument("--stride", type=int, default=25)
    p.add_argument("--cache-dir", type=Path, default=None)
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "out" / "regions_bench.json")
    args = p.parse_args(argv)
    variant = resolve_variant()
    spec = load_scene(args.scene)
    path = spec.path(args.path)
    cache = Cache.default(args.cache_dir)
    nodes = [render_node(spec, k, faces=f, variant=variant, cache=cache)
             for k, f in enumerate(needed_faces(spec, path, variant=variant))]
    ms, read_ms = [], []
    digests = [node_digest(n) for n in nodes]
    with tempfile.TemporaryDirectory() as tmp:
        store = Cache(tmp)
        for i in range(0, path.frames, args.stride):
            cam = path.camera(i)
            truth = render_truth(spec, cam, variant=variant, cache=cache)
            t0 = time.perf_counter()
            regions = classify(truth.depth, truth.hit, truth.normal, camera=cam, nodes=nodes)
            ms.append((time.perf_counter() - t0) * 1e3)
            key = cache_key(**rg.cache_parts(f"frame {i}", digests))
            expect = Expect("regions", truth.hit.shape, channels=rg.CACHE_CHANNELS, check=rg.channels_defect)
            store.put(key, expect.header(), rg.to_channels(regions))
            t0 = time.perf_counter()
            rg.from_channels(store.get(key, expect=expect)[1])
            read_ms.append((time.perf_counter() - t0) * 1e3)
    doc = {"scene": spec.name, "path": path.name, "resolution": list(path.resolution), "nodes": len(nodes),
           "face_resolution": spec.render.face_resolution, "frames": len(ms), "classify_ms": ms,
           "median_ms": float(np.median(ms)), "cached_read_ms": read_ms,
           "cached_read_median_ms": float(np.median(read_ms))}
    write_text_atomic(args.out, json.dumps(doc, indent=1) + "\n")
    print(f"{spec.name}/{path.name}: classify {doc['median_ms']:.1f} ms per frame, read from the cache "
          f"{doc['cached_read_median_ms']:.1f} ms (medians of {len(ms)}); {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
