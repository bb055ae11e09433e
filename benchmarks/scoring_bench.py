"""Scoring time per frame, SSIM/FLIP map reuse across strategies (`metrics.score_maps_reusing`) against full
scoring of every image.

Each frame of ``--scene``/``--path`` (default stonehenge/short) is synthesized as `harness.evaluate` does
(`Synthesizer.render_many` for the run's strategies, plus the one-node reference; nodes and truth through the
harness's cache ``--cache``), then scored by evaluate's `_score` (6 strategies + reference) with
``REUSE_MAPS`` on and off, interleaved frame by frame, best of ``--repeats``. Also checks that both give the
same scores and reports the fraction of pixels identical to the first strategy. Writes
benchmarks/out/scoring_bench.json.

    .venv/bin/python benchmarks/scoring_bench.py [--cache /tmp/basecache] [--repeats 3] [--frames N]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("LP_NUM_THREADS", str(os.cpu_count() or 2))

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from harness import evaluate as ev  # noqa: E402
from harness import metrics  # noqa: E402
from harness.cache import Cache  # noqa: E402
from harness.spec import load_scene  # noqa: E402
from harness.variant import resolve_variant  # noqa: E402
from ibr.gl import get_context  # noqa: E402
from ibr.merge import Synthesizer  # noqa: E402


def jobs(scene: str, path: str, cache: Path, frames: int | None) -> tuple[list[ev.ScoreJob], ev.RunConfig]:
    spec = load_scene(scene)
    p = spec.path(path)
    config = ev.RunConfig(workers=0)
    run = ev._Run(spec=spec, path=p, config=config, variant=resolve_variant(None), cache=Cache(cache), quiet=True)
    nodes, meshes = ev._nodes_and_meshes(run)
    cams = p.cameras()[:frames]
    ctx = get_context()
    with Synthesizer(ctx, nodes, meshes, options=config.options) as syn, \
            Synthesizer(ctx, nodes, meshes, options=dataclasses.replace(config.options, nodes_per_view=1)) as ref:
        gpu = ev._Gpu(nodes=tuple(nodes), syn=syn, reference=ref)
        return [ev._synthesize_frame(run, gpu, c, want_maps=False).job for c in cams], config


def timed(job: ev.ScoreJob, reuse: bool) -> tuple[float, ev.FrameScores]:
    ev.REUSE_MAPS = reuse
    t = time.perf_counter()
    out = ev._score(job)
    return time.perf_counter() - t, out


def _recomputed(images) -> float:
    """Fraction of a frame's image pixels whose FLIP map `score_maps_reusing` recomputes (the first's included)."""
    h, w = images[0].shape[:2]
    area, done = h * w, [images[0]]
    for im in images[1:]:
        diffs = [np.any(im != d, axis=-1) for d in done]
        d = min(diffs, key=np.count_nonzero)
        if d.any():
            boxes = metrics._worth(metrics._boxes(d, metrics.FLIP_RADIUS, metrics.REUSE_TILE), h, w,
                                   metrics.FLIP_RADIUS)
            area += sum((y1 - y0) * (x1 - x0) for y0, y1, x0, x1 in boxes)
            done.append(im)
    return area / (h * w * len(images))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="stonehenge")
    ap.add_argument("--path", default="short")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/basecache"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "scoring_bench.json")
    a = ap.parse_args()
    js, config = jobs(a.scene, a.path, a.cache, a.frames)
    full_s, reuse_s, worst, same_px, recomputed = [], [], 0.0, [], []
    for job in js:
        best = {True: np.inf, False: np.inf}
        for _ in range(a.repeats):
            for reuse in (False, True):
                s, scored = timed(job, reuse)
                best[reuse] = min(best[reuse], s)
                if reuse:
                    r = scored
                else:
                    f = scored
        for x, y in zip(r.strategies + (r.reference,), f.strategies + (f.reference,)):
            for name in ("ssim", "flip", "ssim_geometry", "flip_geometry"):
                vx, vy = getattr(x.score, name).value, getattr(y.score, name).value
                if vx is not None:
                    worst = max(worst, abs(vx - vy))
            for rx, ry in zip(x.score.regions, y.score.regions):
                for name in ("ssim", "flip"):
                    vx, vy = getattr(rx, name).value, getattr(ry, name).value
                    if vx is not None:
                        worst = max(worst, abs(vx - vy))
        full_s.append(best[False])
        reuse_s.append(best[True])
        first = job.images[0]
        recomputed.append(_recomputed(job.images))
        same_px.append(float(np.mean([np.mean(np.all(im == first, axis=-1)) for im in job.images[1:]])))
    ev.REUSE_MAPS = True
    h, w = js[0].truth.shape[:2]
    out = dict(scene=a.scene, path=a.path, frames=len(js), size=[w, h], images_per_frame=len(js[0].images),
               strategies=list(config.strategies), repeats=a.repeats, tile=metrics.REUSE_TILE,
               ssim_radius=metrics.SSIM_RADIUS, flip_radius=metrics.FLIP_RADIUS,
               full_ms_per_frame_median=1e3 * float(np.median(full_s)),
               reuse_ms_per_frame_median=1e3 * float(np.median(reuse_s)),
               full_ms_per_frame_mean=1e3 * float(np.mean(full_s)),
               reuse_ms_per_frame_mean=1e3 * float(np.mean(reuse_s)),
               ratio_reuse_over_full=float(np.sum(reuse_s) / np.sum(full_s)),
               identical_to_first_fraction=float(np.mean(same_px)),
               flip_recomputed_fraction=float(np.mean(recomputed)),
               max_abs_metric_difference=worst, cpu_count=os.cpu_count())
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
