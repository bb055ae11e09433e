"""A frame's scoring: the job a scoring worker gets (`ScoreJob`, made by `score_job`), its scores
(`score_frame`: a `ScoredFrame`), and the `Scorer` that runs the jobs in worker processes while the GPU goes
on. `harness.measure.bench` times these same functions, so its numbers are the run's.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass

import numpy as np

from harness.evaluate.handoff import Handoff, SharedArrays
from harness.evaluate.results import FrameScore, PixelError, RegionScore
from harness.processes import tied_pool
from harness.render.mitsuba import Frame
from harness.score import metrics
from harness.score.ivpsnr import iv_psnr
from harness.score.metrics import Value
from harness.score.regions import REGION_OF_CODE, REGIONS, Regions, code_sums
from ibr.display import display_values_reusing
from ibr.merge import View


@dataclass(frozen=True)
class ScoreJob:
    """One frame's display images and regions, sent to a scoring worker."""

    truth: np.ndarray
    """Ground truth, sRGB display values (H, W, 3)."""
    hit: np.ndarray
    """Where ground truth sees geometry, bool (H, W)."""
    images: tuple[np.ndarray, ...]
    """Each strategy's synthesis, sRGB display values (H, W, 3), in strategy order, then each imported method's
    image (`harness.evaluate.methods`), then the reference's."""
    reals: tuple[np.ndarray | None, ...]
    """Each image's real-geometry mask (neither tear nor background), bool (H, W), in the same order; None for an
    imported image, whose tears are not known."""
    second: tuple[np.ndarray | None, ...]
    """Per strategy and imported method, where a node other than the nearest supplied colour, bool (H, W); None:
    one node, or imported."""
    regions: Regions
    """The frame's regions (from geometry: the same for every strategy)."""
    want_maps: bool
    """Whether to keep the FLIP error maps (only the picture strips' frames need them)."""


@dataclass(frozen=True)
class Scored:
    """One strategy on one frame: its scores, and its FLIP error map where a picture strip needs it."""

    score: FrameScore
    """The scores against ground truth; the times are NaN until the run's timing phase measures them."""
    error: np.ndarray | None
    """FLIP error map, float32 (H, W); None unless the job wanted maps."""


@dataclass(frozen=True)
class ScoredFrame:
    """Every image of one frame scored: the strategies, the reference, and each pair of strategies."""

    strategies: tuple[Scored, ...]
    """Each strategy's scores, in strategy order."""
    reference: Scored
    """The nearest node alone's."""
    pairs: tuple[PixelError, ...]
    """Per pair of strategies (`itertools.combinations` order): the pixels where they differ, with each's error."""


@dataclass(frozen=True)
class FrameSynthesis:
    """One frame synthesized by every strategy, by the nearest node alone, and by each node alone."""

    job: ScoreJob
    """Its display images and regions, to score."""
    views: tuple[View, ...]
    """Each strategy's merged view, in strategy order."""
    nodes: tuple[int, ...]
    """The nodes its strategies drew (its regions' nodes)."""
    single_node_tears: tuple[Value, ...]
    """Each node's tear coverage when it alone draws the frame, in node order."""
    render_ms: float
    """Mitsuba's time to render the frame's ground truth, milliseconds (NaN if not recorded)."""
    truth: Frame
    """The ground-truth render (linear colour, geometry, camera), for `harness.evaluate.config.FrameWriter`."""


def _region_scores(sq: np.ndarray, smap: np.ndarray | None, fmap: np.ndarray, regions: Regions) -> tuple[RegionScore, ...]:
    """Each region's pixels, pooled squared error, PSNR and SSIM and FLIP map means, from the frame's maps."""
    sums = code_sums(regions, (sq, fmap, sq if smap is None else smap))
    out = []
    for name, (n, se, fl, ss) in zip(REGIONS, REGION_OF_CODE @ sums):
        if n == 0:
            empty = Value(None, "region empty in this frame")
            out.append(RegionScore(name=name, pixels=0, sq_error=0.0, psnr=empty, ssim=empty, flip=empty))
            continue
        ssim = Value(None, f"image smaller than the {metrics.SSIM_WIN}-pixel SSIM window") if smap is None \
            else Value(float(ss / n))
        out.append(RegionScore(name=name, pixels=int(n), sq_error=float(se),
                               psnr=metrics.psnr_of_mse(float(se) / (3 * n), data_range=1.0), ssim=ssim,
                               flip=Value(float(fl / n))))
    return tuple(out)


UNKNOWN_TEARS = Value(None, "not known for imported images (they carry no tear mask)")
"""An imported method's tear coverage (`harness.evaluate.methods`)."""
REUSE_MAPS = True
"""Whether `score_frame` reuses SSIM and FLIP maps across a frame's images (`metrics.score_maps_reusing`); the
results equal full scoring to rounding, and tests switch it off to check that."""


def pooled_psnr(sq_error: float, pixels: int, empty: str) -> Value:
    """PSNR of a squared error summed over ``pixels`` pixels of three channels; None with ``empty`` if none."""
    return metrics.psnr_of_mse(sq_error / (3 * pixels), data_range=1.0) if pixels else Value(None, empty)


def _score_image(job: ScoreJob, real: np.ndarray, sq: np.ndarray, maps: metrics.Maps, interior: np.ndarray,
                 iv: Value) -> Scored:
    """One synthesized display image against the truth display image (``sq``: its squared error per pixel;
    ``maps``: its SSIM and FLIP maps, from `metrics.score_maps_reusing`; ``interior``: the truth's geometry
    mask eroded by the SSIM window, `metrics.ssim_interior`; ``iv``: its IV-PSNR against the truth)."""
    hit = job.hit
    fl, fmap, smap = maps.flip_mean, maps.flip, maps.ssim
    n_hit = int(np.count_nonzero(hit))
    flip_geometry = Value(float(fmap[hit].mean())) if n_hit else Value(None, "ground truth sees no geometry")
    total = float(sq.sum())
    # PSNRs from the squared errors already summed per pixel: metrics.psnr's, pooled over the three channels.
    score = FrameScore(psnr=pooled_psnr(total, sq.size, "empty mask"), ssim=maps.ssim_mean, flip=fl,
                       psnr_geometry=pooled_psnr(float(sq[hit].sum()), n_hit, "empty mask"),
                       ssim_geometry=metrics.ssim_over(maps.ssim_mean, smap, interior),
                       flip_geometry=flip_geometry,
                       tear_coverage=UNKNOWN_TEARS if real is None else metrics.tear_coverage(real, hit),
                       ms_synthesis=math.nan, ms_total=math.nan, pixels=int(hit.size), sq_error=total,
                       regions=_region_scores(sq, smap, fmap, job.regions), iv_psnr=iv)
    return Scored(score=score, error=fmap.astype(np.float32) if job.want_maps else None)


def _pixel_error(mask: np.ndarray, sq: np.ndarray, sq_other: np.ndarray) -> PixelError:
    """Both images' squared errors summed over ``mask``."""
    idx = np.flatnonzero(mask)  # gathered once for both sums: the values (and sums) of boolean indexing
    return PixelError(pixels=int(idx.size), sq_error=float(sq.reshape(-1)[idx].sum()),
                      sq_error_other=float(sq_other.reshape(-1)[idx].sum()))


def score_frame(job: ScoreJob) -> ScoredFrame:
    """Every image of one frame scored (a worker's job; the bench times it as ``scoring_ms_per_frame``)."""
    errors: dict[int, np.ndarray] = {}  # images that are one array (identical views) share their errors
    ivs: dict[int, Value] = {}
    for image in job.images:
        if id(image) not in errors:
            d = job.truth - image
            d *= d
            errors[id(image)] = metrics.channel_sum(d)
            ivs[id(image)] = iv_psnr(job.truth, image, data_range=1.0)
    sq = [errors[id(image)] for image in job.images]
    diffs = metrics.PairDiffs(job.images)  # the reuse plan's comparisons serve the pairs' too
    maps = metrics.score_maps_reusing(job.truth, job.images, data_range=1.0, reuse=REUSE_MAPS, diffs=diffs)
    interior = metrics.ssim_interior(job.hit)
    scored = [_score_image(job, real, e, m, interior, ivs[id(image)])
              for real, e, m, image in zip(job.reals, sq, maps, job.images)]
    n = len(job.second)
    strategies = tuple(dataclasses.replace(sc, score=dataclasses.replace(
        sc.score, second_node=None if m is None else _pixel_error(m, sq[j], sq[n])))
        for j, (sc, m) in enumerate(zip(scored[:n], job.second)))
    pairs = tuple(_pixel_error(diffs(i, j), sq[i], sq[j]) for i, j in itertools.combinations(range(n), 2))
    return ScoredFrame(strategies=strategies, reference=scored[n], pairs=pairs)


def _warm_up() -> None:
    """A scoring worker's first job: import the scorer and load its compiled loops (`harness.score.filters`,
    `harness.score.ivpsnr`), so the processes start while the run still reads its nodes on one core, not once the GPU
    waits for them."""
    rng = np.random.default_rng(0)
    truth = rng.random((metrics.SSIM_WIN + 1, metrics.SSIM_WIN + 2, 3))
    metrics.score_maps_reusing(truth, [truth, 0.5 * truth], data_range=1.0)
    iv_psnr(truth, 0.5 * truth, data_range=1.0)


def _score_handed(job: ScoreJob, arrays: SharedArrays) -> ScoredFrame:
    """`score_frame` in a worker, of a job whose truth and images came through shared memory (`_stripped`)."""
    truth, *images = arrays.arrays()
    return score_frame(dataclasses.replace(job, truth=truth, images=tuple(images)))


def _stripped(job: ScoreJob) -> ScoreJob:
    """``job`` without its truth and images: they travel in shared memory (`harness.evaluate.handoff`), the rest pickled."""
    return dataclasses.replace(job, truth=np.empty((0, 0, 3)), images=())


class Scorer:
    """Scores frames in submission order: in-process, or in tied worker processes while the GPU goes on (started,
    and warmed up, when made: make it before the run's first phase)."""

    def __init__(self, workers: int) -> None:
        self._workers = workers
        self._pool = tied_pool(workers) if workers else None
        # One job per worker spawns every process now (a spawn pool starts one per job waiting).
        self._warming = [self._pool.submit(_warm_up) for _ in range(workers)] if workers else []
        # A block per job in flight: `_collect` lets at most 2 per worker wait, and one more is being queued.
        self._handoff = Handoff(2 * workers + 1) if workers else None
        self._pending: deque[tuple[Future, int]] = deque()
        self._scored: list[ScoredFrame] = []

    def __enter__(self) -> "Scorer":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is not None and self._pool is not None:  # failed or interrupted: nothing more to score
            self._pool.kill()
        self.close()

    def close(self) -> None:
        """End the worker processes and free the shared blocks (idempotent); what was scored stays in `finish`'s
        result."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._handoff.close()

    def submit(self, job: ScoreJob) -> None:
        """Score ``job`` now, or queue it for the workers."""
        if self._pool is None:
            self._scored.append(score_frame(job))
            return
        slot, arrays = self._handoff.put((job.truth, *job.images))
        self._pending.append((self._pool.submit(_score_handed, _stripped(job), arrays), slot))
        self._collect(block=False)

    def finish(self) -> tuple[ScoredFrame, ...]:
        """Every submitted frame's scores, in frame order, once all are done."""
        self._collect(block=True)
        for f in self._warming:
            f.result()  # a worker that could not even warm up raises here, with its traceback
        return tuple(self._scored)

    def _collect(self, *, block: bool) -> None:
        # The GPU may run at most two frames per worker ahead, so queued images do not pile up in memory.
        while self._pending and (block or self._pending[0][0].done() or len(self._pending) > 2 * self._workers):
            future, slot = self._pending.popleft()
            self._scored.append(future.result())
            self._handoff.release(slot)


def _second(view: View) -> np.ndarray | None:
    """Where a node other than the nearest supplied colour to ``view``; None if it drew one node."""
    return np.any(view.contributions[..., 1:] > 0, axis=-1) if len(view.nodes) > 1 else None


def _display_images(views) -> tuple[np.ndarray, ...]:
    """Each view's display image (`metrics.display_floats`), converted only where its colour differs from the first
    view's (`ibr.display.display_values_reusing`); a view of identical colour shares the first's array, which the
    scorer then scores once."""
    first = metrics.display_floats(views[0].color)
    return (first,) + tuple(display_values_reusing(v.color, views[0].color, first) for v in views[1:])


def frame_nodes(views) -> tuple[int, ...]:
    """The nodes some view of a frame drew, ascending: those its regions are classified with."""
    return tuple(sorted(set().union(*(v.nodes for v in views))))


def score_job(truth: Frame, views, reference: View, regions: Regions, *, want_maps: bool,
              imported: tuple[np.ndarray, ...] = ()) -> ScoreJob:
    """The `ScoreJob` of a frame: its truth, each strategy's view (in strategy order), each imported method's
    display image (``imported``), the reference's view and the frame's regions (`harness.score.regions.classify`
    with `frame_nodes`)."""
    views = tuple(views)
    *ours, ref = _display_images(views + (reference,))
    return ScoreJob(truth=metrics.display_floats(truth.color), hit=truth.hit,
                    images=(*ours, *imported, ref),
                    reals=(*(~v.tear & ~v.background for v in views), *(None,) * len(imported),
                           ~reference.tear & ~reference.background),
                    second=(*(_second(v) for v in views), *(None,) * len(imported)), regions=regions,
                    want_maps=want_maps)
