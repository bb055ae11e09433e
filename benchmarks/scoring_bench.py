"""Scoring time per frame: `harness.evaluate.scoring.score_frame` with SSIM/FLIP map reuse across strategies
(`metrics.score_maps_reusing`) and without, and the metric implementations against the ones they replace.

Each frame of ``--scene``/``--path`` (default stonehenge/short) is synthesized as `harness.evaluate.run` does
(`Synthesizer.render_many` for the run's strategies, plus the one-node reference; nodes and truth through the
harness's cache ``--cache``), then:

- scored by evaluate's `score_frame` (6 strategies + reference) with ``REUSE_MAPS`` on and off, interleaved
  frame by frame, best of ``--repeats``; both must give the same scores;
- every image's maps computed in full by scikit-image's `structural_similarity` and NVIDIA's flip-evaluator
  (what scoring used before) and by `metrics.ssim_full_map` and `harness.score.flip` (the reference image's half once
  per frame), best of ``--repeats`` per frame; it reports the largest map differences too.

Also reports the fraction of pixels identical to the first strategy. Writes benchmarks/out/scoring_bench.json.

    .venv/bin/python benchmarks/scoring_bench.py [--cache /tmp/basecache] [--repeats 3] [--frames N] [--step K]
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
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from harness.processes import keep_freed_memory, quiet_openmp  # noqa: E402

quiet_openmp()  # the scoring processes' thread and memory settings, before numpy loads
keep_freed_memory()

import numpy as np  # noqa: E402

from harness.evaluate import run as ev  # noqa: E402
from harness.evaluate import scoring  # noqa: E402
from harness.evaluate.config import RunConfig  # noqa: E402
from harness.score import metrics  # noqa: E402
from harness.score import flip
from harness.render.cache import Cache  # noqa: E402
from harness.render.cache import node_digest  # noqa: E402
from harness.scene.spec import load_scene  # noqa: E402
from harness.render.variant import resolve_variant  # noqa: E402
from ibr.gl import get_context  # noqa: E402
from ibr.merge import Synthesizer  # noqa: E402


def jobs(scene: str, path: str, cache: Path, frames: int | None, step: int) -> tuple[list[scoring.ScoreJob], RunConfig]:
    spec = load_scene(scene)
    p = spec.path(path)
    config = RunConfig(workers=0)
    run = ev._Run(spec=spec, path=p, config=config, variant=resolve_variant(None), cache=Cache(cache), quiet=True)
    nodes, meshes = ev._nodes_and_meshes(run)
    cams = p.cameras()[::step][:frames]
    ctx = get_context()
    with Synthesizer(ctx, nodes, meshes, options=config.options) as syn, \
            Synthesizer(ctx, nodes, meshes, options=dataclasses.replace(config.options, nodes_per_view=1)) as ref:
        gpu = ev._NodeSynthesis(nodes=tuple(nodes), syn=syn, reference=ref, digests=tuple(node_digest(n) for n in nodes))
        return [ev._synthesize_frame(run, gpu, c, want_maps=False).job for c in cams], config


def timed(job: scoring.ScoreJob, reuse: bool) -> tuple[float, scoring.ScoredFrame]:
    scoring.REUSE_MAPS = reuse
    t = time.perf_counter()
    out = scoring.score_frame(job)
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


def _best(fn, repeats: int) -> tuple[float, object]:
    """Best wall seconds of ``fn()`` over ``repeats`` calls, and its result."""
    best, out = np.inf, None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def implementations(job: scoring.ScoreJob, repeats: int) -> dict[str, float]:
    """Seconds to compute every image's SSIM and FLIP maps of one frame in full: with scikit-image and
    flip-evaluator per image, and with this harness's implementations (the truth's halves once); and the
    largest map differences between the two."""
    import flip_evaluator
    from skimage.metrics import structural_similarity

    t32 = np.clip(job.truth, 0, 1).astype(np.float32)
    i32 = [np.clip(im, 0, 1).astype(np.float32) for im in job.images]
    kw = dict(data_range=1.0, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, channel_axis=-1, full=True)

    def old():
        return ([structural_similarity(job.truth, im, **kw)[1].mean(axis=-1) for im in job.images],
                [flip_evaluator.evaluate(t32, i, "LDR", inputsRGB=True, applyMagma=False)[0].reshape(t32.shape[:2])
                 for i in i32])

    def new():
        st, ft = metrics.ssim_truth(job.truth), flip.prepare(t32)
        return ([metrics.ssim_full_map(st, im, data_range=1.0) for im in job.images],
                [flip.flip_map(ft, flip.prepare(i)) for i in i32])

    s_old, (ssim_old, flip_old) = _best(old, repeats)
    s_new, (ssim_new, flip_new) = _best(new, repeats)
    return {"old_s": s_old, "new_s": s_new,
            "ssim_max_diff": max(float(np.abs(a - b).max()) for a, b in zip(ssim_old, ssim_new)),
            "flip_max_diff": max(float(np.abs(a - b).max()) for a, b in zip(flip_old, flip_new)),
            "flip_mean_max_diff": max(abs(float(a.mean(dtype=np.float64)) - float(b.mean(dtype=np.float64)))
                                      for a, b in zip(flip_old, flip_new))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="stonehenge")
    ap.add_argument("--path", default="short")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/basecache"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--step", type=int, default=1, help="every step-th frame of the path (then --frames of them)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "scoring_bench.json")
    a = ap.parse_args()
    js, config = jobs(a.scene, a.path, a.cache, a.frames, a.step)
    full_s, reuse_s, worst, same_px, recomputed = [], [], 0.0, [], []
    impl = [implementations(job, a.repeats) for job in js]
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
    scoring.REUSE_MAPS = True
    h, w = js[0].truth.shape[:2]
    out = dict(scene=a.scene, path=a.path, frames=len(js), step=a.step, size=[w, h], images_per_frame=len(js[0].images),
               strategies=list(config.strategies), repeats=a.repeats, tile=metrics.REUSE_TILE,
               ssim_radius=metrics.SSIM_RADIUS, flip_radius=metrics.FLIP_RADIUS,
               full_ms_per_frame_median=1e3 * float(np.median(full_s)),
               reuse_ms_per_frame_median=1e3 * float(np.median(reuse_s)),
               full_ms_per_frame_mean=1e3 * float(np.mean(full_s)),
               reuse_ms_per_frame_mean=1e3 * float(np.mean(reuse_s)),
               ratio_reuse_over_full=float(np.sum(reuse_s) / np.sum(full_s)),
               identical_to_first_fraction=float(np.mean(same_px)),
               flip_recomputed_fraction=float(np.mean(recomputed)),
               max_abs_metric_difference=worst,
               maps_ms_per_frame_skimage_and_flip_evaluator_median=1e3 * float(np.median([i["old_s"] for i in impl])),
               maps_ms_per_frame_harness_median=1e3 * float(np.median([i["new_s"] for i in impl])),
               maps_ssim_max_abs_difference=max(i["ssim_max_diff"] for i in impl),
               maps_flip_max_abs_difference=max(i["flip_max_diff"] for i in impl),
               maps_flip_mean_max_abs_difference=max(i["flip_mean_max_diff"] for i in impl),
               cpu_count=os.cpu_count(), load_average=os.getloadavg()[0],
               openblas_num_threads=os.environ.get("OPENBLAS_NUM_THREADS"))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
