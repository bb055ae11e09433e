"""Node placement: the fewest nodes, placed where a path needs them (the paper's future work, its section 7).

The cost model (`harness.placement.candidates`) gives, for every candidate centre c and every scored frame point p,
a weight w(c, p) in [0, 1]: 0 where c does not see p, else how densely c samples the surface there
relative to the frame's own camera.

**Objective.** F(S) = sum_p omega_p max_{c in S} w(c, p), with omega_p = 1 / (frames x the frame's
points): the mean over frames of each frame's density-weighted coverage. F is a weighted maximum
coverage (facility location) function: monotone and submodular.

**Selection** (`place`), one node at a time, n = 1, 2, ...:

1. *Greedy step.* Add a candidate of largest marginal gain g* = max_c F(S + c) - F(S), found by lazy
   greedy (Minoux 1978): gains are kept in a max-heap as upper bounds (submodularity: a gain only shrinks
   as S grows); the top is re-evaluated, and taken once it still tops the heap. Gains within `TIE_SLACK`
   of g* are ties, popped the same way, and the run's rule (below) picks among them: once F saturates
   (every point seen), every candidate ties, and a node that no frame would draw usefully is not added.
   After a refinement changed S, the bounds are recomputed.
2. *Refinement.* Each placed node is moved to each of its `PlacementSettings.neighbours` nearest
   candidates where that improves the worst frames under the run's own rule (each frame draws its
   `PlacementSettings.nodes_per_view` nearest nodes, `ibr.navigate.nearest_nodes`): the mean coverage
   of the worst tenth of the frames, then the mean coverage (each to `COVERAGE_STEP`), then the frames'
   mean distance to their nearest node (shorter is better). A move is accepted only while
   F(S) >= F(S_{n-1}) + max(g* - `TIE_SLACK`, 0), until no move helps (at most `REFINE_PASSES` sweeps).

**Guarantee.** Exact greedy gives F(S_n) >= (1 - (1 - 1/n)^n) OPT_n >= (1 - 1/e) OPT_n (Nemhauser,
Wolsey, Fisher 1978), OPT_n the best n candidates. Its proof needs only that each step gains at least
g* of the set before it; the ties and refinement keep each step's gain >= g* - `TIE_SLACK`, so
F(S_n) >= (1 - 1/e) OPT_n - n `TIE_SLACK`. F is also non-decreasing in n: more nodes never predict
less objective. The run's own rule is not submodular (a new node can push a better one out of a
frame's nearest), so ties and refinement optimize it directly, and the predicted coverage and tears
(`Selection.coverage`, `Selection.tears`) are reported under it; they usually, not always, improve with n.

**Cost.** The model holds C candidates x P points (P = frames x points per frame). One gain costs
O(P); plain greedy evaluates every remaining candidate per step, O(n C P) in all; lazy greedy
re-evaluates only the top of the heap while it stays valid (`Placement.evaluations` against
`Placement.plain_evaluations`). Ties and refinement cost O(n P) per candidate set tried:
O(window x n P) and O(n^2 x neighbours x P) per sweep, per step.
"""
from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from harness.placement.candidates import CostModel, cube_node, density_weight
from harness.errors import UserError
from harness.render.mitsuba import loaded_scene
from harness.scene.spec import PathSpec, SceneSpec
from ibr.camera import Vec3

MAX_PLACED = 32
"""Most nodes `place` places (the candidates near a path rarely support more)."""
REFINE_PASSES = 3
"""Most refinement sweeps over the placed nodes per step."""
WORST_SHARE = 0.1
"""Share of the frames whose mean coverage refinement raises first (the worst frames)."""
TIE_SLACK = 1e-3
"""Marginal gains within this of the largest count as tied (F is in [0, 1]: a thousandth of the frames'
points); the run's rule picks among them, and refinement may give up as much of the step's gain."""
COVERAGE_STEP = 1e-3
"""Coverage differences under this (a thousandth of a frame's points) are ties for refinement and the greedy
ties, broken by how near the frames' eyes are to their nearest node: once visibility saturates, a node near
the eyes reprojects with the least parallax (on torus/default, nodes placed by coverage alone past saturation
lowered PSNR)."""
_MSE_FLOOR = 1e-12
"""Least predicted MSE (120 dB): a fit with no error left stays finite."""
"""Improvement under which a refinement move is not taken (rounding of float sums)."""


@dataclass(frozen=True)
class Selection:
    """A set of node centres and what the cost model predicts for it."""

    centers: tuple[Vec3, ...]
    """Node centres, in path order."""
    candidates: tuple[int, ...]
    """Their rows in the cost model (-1 for a centre that is not a candidate, see `predict`)."""
    objective: float
    """F: the mean over scored frames of the density-weighted coverage (module docstring)."""
    coverage: float
    """Mean over scored frames of the share of a frame's points its nearest nodes see (the run's rule)."""
    worst: float
    """The lowest frame's coverage under that rule."""
    frame_coverage: tuple[float, ...]
    """Each scored frame's coverage under that rule, in `harness.placement.candidates.FrameSamples.frames` order."""

    @property
    def tears(self) -> float:
        """Predicted tear coverage: the mean share of frame points no drawn node sees."""
        return 1.0 - self.coverage


@dataclass(frozen=True, eq=False)
class Placement:
    """The chain of selections, one per node count, and what it cost."""

    model: CostModel
    """The cost model the selections were made on."""
    steps: tuple[Selection, ...]
    """The selection with 1, 2, ... nodes (each starts from the one before)."""
    evaluations: int
    """Marginal gains lazy greedy computed."""
    plain_evaluations: int
    """Marginal gains plain greedy would have computed for the same steps."""
    refinement_trials: int
    """Moves refinement tried."""
    seconds: float
    """Selection time (after the model), seconds."""

    @property
    def final(self) -> Selection:
        """The last selection (the most nodes)."""
        return self.steps[-1]


def _objective(model: CostModel, idx) -> float:
    return float(model.point_weight @ model.weight[list(idx)].max(axis=0))


def drawn_nodes(eyes: np.ndarray, centers: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Per eye (F, 3), the ``k`` nearest of ``centers`` (n, 3), nearest first, ties to the lower index: the
    rule of `ibr.navigate.nearest_nodes`, for every eye at once; int (F, min(k, n)), and each eye's distance
    to its nearest centre (F,)."""
    d = np.linalg.norm(eyes[:, None] - centers[None], axis=-1)
    return np.argsort(d, axis=1, kind="stable")[:, :k], d.min(axis=1)


def _rule(model: CostModel, seen: np.ndarray, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Under the run's rule, each scored frame's share of points its nearest nodes see (``seen``: (n, P), per
    centre), and its eye's distance to its nearest node."""
    s = model.samples
    order, near = drawn_nodes(s.eyes, centers, model.settings.nodes_per_view)
    drawn = np.zeros((len(s.frames), len(centers)), bool)
    np.put_along_axis(drawn, order, True, axis=1)
    covered = (seen & drawn.T[:, s.frame_of]).any(axis=0)
    return np.add.reduceat(covered.astype(np.float64), s.starts) / np.bincount(s.frame_of), near


def _key(model: CostModel, seen: np.ndarray, centers: np.ndarray) -> tuple[int, int, float]:
    """What ties and refinement raise for nodes at ``centers`` (``seen``: (n, P)): the worst frames' mean coverage
    under the run's rule, then the mean, each in steps of `COVERAGE_STEP`; then how close the frames' eyes are
    to their nearest node (minus the mean distance, in scene scales)."""
    coverage, near = _rule(model, seen, centers)
    worst = np.sort(coverage)[:max(1, math.ceil(WORST_SHARE * len(coverage)))]
    return (round(float(worst.mean()) / COVERAGE_STEP), round(float(coverage.mean()) / COVERAGE_STEP),
            -float(near.mean()) / model.candidates.scale)


def _predicted(centers: np.ndarray, rows, objective: float, coverage: np.ndarray) -> Selection:
    return Selection(centers=tuple(tuple(float(x) for x in c) for c in centers), candidates=tuple(int(r) for r in rows),
                     objective=objective, coverage=float(coverage.mean()), worst=float(coverage.min()),
                     frame_coverage=tuple(float(x) for x in coverage))


def _selection(model: CostModel, idx: list[int]) -> Selection:
    """The selection of candidates ``idx``, its centres in path order (station, then offsets)."""
    pos = model.candidates.positions[idx]
    cov, _ = _rule(model, model.weight[idx] > 0, pos)
    order = np.lexsort((model.candidates.offset[idx, 1], model.candidates.offset[idx, 0],
                        model.candidates.station[idx]))
    return _predicted(pos[order], np.asarray(idx)[order], _objective(model, idx), cov)


def _gains(model: CostModel, best: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Marginal gains of candidates ``rows`` over the per-point best weights ``best`` (float32 sums: their
    rounding, about 1e-6 of F, is far below `TIE_SLACK`)."""
    return np.maximum(model.weight[rows] - best, 0.0) @ model.point_weight.astype(np.float32)


def _lazy_window(model: CostModel, best: np.ndarray, heap: list, chosen: set[int]) -> tuple[list[int], float, int]:
    """Pop every candidate whose marginal gain is within `TIE_SLACK` of the largest off the bound heap (lazy
    greedy); returns them, the largest gain and the gains evaluated. ``heap`` holds (-upper bound, candidate);
    the popped candidates go back with their exact gains."""
    evaluations, exact = 0, []
    top = -math.inf
    while heap and -heap[0][0] >= top - TIE_SLACK:
        _, c = heapq.heappop(heap)
        if c in chosen:
            continue
        gain = float(_gains(model, best, np.array([c]))[0])
        evaluations += 1
        exact.append((gain, c))
        top = max(top, gain)
    for gain, c in exact:
        heapq.heappush(heap, (-gain, c))
    return [c for gain, c in exact if gain >= top - TIE_SLACK], top, evaluations


def _best_by_rule(model: CostModel, seen: np.ndarray, idx: list[int], window: list[int]) -> int:
    """The candidate of ``window`` whose addition to ``idx`` gives the best run-rule `_key` (``seen``: the
    model's weight > 0)."""
    pos = model.candidates.positions
    keys = [_key(model, seen[idx + [c]], pos[idx + [c]]) for c in window]
    return window[max(range(len(window)), key=lambda i: (keys[i], -i))]


def _neighbours(model: CostModel) -> np.ndarray:
    """Per candidate, the `PlacementSettings.neighbours` nearest other candidates, int (C, m)."""
    pos = model.candidates.positions
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    m = min(model.settings.neighbours, len(pos) - 1)
    return np.argsort(d, axis=1, kind="stable")[:, :m]


def _refine(model: CostModel, seen: np.ndarray, idx: list[int], floor: float,
            near: np.ndarray) -> tuple[list[int], int]:
    """Move placed nodes to nearby candidates while the worst frames improve and F stays >= ``floor``
    (module docstring; ``seen``: the model's weight > 0); returns the nodes and the moves tried."""
    pos = model.candidates.positions
    key, trials = _key(model, seen[idx], pos[idx]), 0
    for _ in range(REFINE_PASSES):
        moved = False
        for j in range(len(idx)):
            for c in near[idx[j]]:
                if c in idx:
                    continue
                trial = idx[:j] + [int(c)] + idx[j + 1:]
                trials += 1
                new = _key(model, seen[trial], pos[trial])
                if new > key and _objective(model, trial) >= floor:
                    idx, key, moved = trial, new, True
        if not moved:
            break
    return idx, trials


def place(model: CostModel, nodes: int, *, stop: Callable[[Selection], bool] | None = None) -> Placement:
    """Place up to ``nodes`` nodes on ``model`` (module docstring); stop early once ``stop`` is true.

    Parameters
    ----------
    model : CostModel
        Candidates and their weights (`harness.placement.candidates.build_model`).
    nodes : int
        Most nodes, 1..`MAX_PLACED` (and at most the candidates).
    stop : callable, keyword-only
        Called with each step's selection; the chain ends at the first that makes it true.
    """
    count = len(model.candidates.positions)
    if not 1 <= nodes <= min(MAX_PLACED, count):
        raise UserError(f"can place 1 to {min(MAX_PLACED, count)} nodes here ({count} candidates), asked for {nodes}")
    t0 = time.perf_counter()
    near, seen = _neighbours(model), model.weight > 0
    best = np.zeros(model.weight.shape[1], np.float32)
    heap = [(-g, c) for c, g in enumerate(_gains(model, best, np.arange(count)))]
    heapq.heapify(heap)
    idx: list[int] = []
    steps, evaluations, plain, trials = [], count, 0, 0
    for n in range(1, nodes + 1):
        window, gain, e = _lazy_window(model, best, heap, set(idx))
        evaluations, plain = evaluations + e, plain + count - len(idx)
        floor = (_objective(model, idx) if idx else 0.0) + max(gain - TIE_SLACK, 0.0)
        chosen, added = set(idx), _best_by_rule(model, seen, idx, window)
        idx, t = _refine(model, seen, idx + [added], floor, near)
        trials += t
        moved = set(idx) != set(chosen) | {added}
        best = model.weight[idx].max(axis=0)
        if moved:  # the bounds held for the set before the moves only: recompute them
            heap = [(-g, r) for r, g in enumerate(_gains(model, best, np.arange(count))) if r not in idx]
            heapq.heapify(heap)
            evaluations += count - len(idx)
        steps.append(_selection(model, idx))
        if stop is not None and stop(steps[-1]):
            break
    return Placement(model=model, steps=tuple(steps), evaluations=evaluations, plain_evaluations=plain,
                     refinement_trials=trials, seconds=time.perf_counter() - t0)


def predict(spec: SceneSpec, model: CostModel, centers, *, variant: str) -> Selection:
    """What the cost model predicts for any node centres (e.g. evenly spaced, or the scene's own)."""
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    loaded = loaded_scene(spec, variant)
    w = np.stack([density_weight(cube_node(loaded, p, model.settings.face_size), model.samples) for p in c])
    return _predicted(c, (-1,) * len(c), float(model.point_weight @ w.max(axis=0)), _rule(model, w > 0, c)[0])


def describe_placement(placement: Placement, selection: Selection, path: PathSpec) -> str:
    """The placed scene's comment: what was placed and the coverage the cost model predicts."""
    m, s = placement.model, selection
    k = m.settings.nodes_per_view
    return (f"Nodes placed by `ibr-harness place` for path {path.name!r}: {len(s.centers)} node(s);\n"
            f"cost model on {len(m.samples.frames)} of its {path.frames} frames, each drawing its {k} nearest "
            "node(s):\n"
            f"predicted coverage {100 * s.coverage:.2f}% (tears {100 * s.tears:.2f}%), worst frame "
            f"{100 * s.worst:.2f}%, density-weighted {s.objective:.4f}.")


@dataclass(frozen=True)
class PsnrModel:
    """Per frame and strategy, MSE = floor + slope x the frame's predicted tears: fitted on verification runs."""

    strategies: tuple[str, ...]
    """The strategies fitted."""
    floor: tuple[float, ...]
    """Each strategy's MSE with no tears (display values, per channel)."""
    slope: tuple[float, ...]
    """Each strategy's MSE added per unit of predicted tear share."""

    def predict(self, selection: Selection) -> float:
        """The best strategy's predicted pooled PSNR (dB) over the scored frames with ``selection``."""
        tears = 1.0 - np.asarray(selection.frame_coverage)
        return max(-10.0 * math.log10(max(float(np.mean(a + b * tears)), _MSE_FLOOR))
                   for a, b in zip(self.floor, self.slope))


@dataclass(frozen=True)
class Verified:
    """One verification run of a placed node set."""

    nodes: int
    """Node count."""
    predicted_db: float | None
    """The best strategy's pooled PSNR the model predicted before the run (None: no model yet)."""
    psnr_db: float
    """The best strategy's measured pooled PSNR (of the squared error over all frames: finite even where a
    frame is exact)."""
    strategy: str
    """That strategy."""


@dataclass(frozen=True, eq=False)
class PsnrSearch:
    """The fewest placed nodes whose run reaches a PSNR target, and the runs that showed it."""

    selection: Selection
    """The chosen node set (the most tried, if none reached the target)."""
    met: bool
    """Whether its run reached the target."""
    runs: tuple[Verified, ...]
    """Every verification run, in the order made."""


def fit_psnr(placement: Placement, results: dict) -> PsnrModel:
    """`PsnrModel` fitted by non-negative least squares on every scored frame of the runs ``results``
    ({node count: `harness.evaluate.results.RunResult`} of `placement`'s steps)."""
    from scipy.optimize import nnls

    frames = placement.model.samples.frames
    names = tuple(s.name for s in next(iter(results.values())).strategies)
    floors, slopes = [], []
    for j, name in enumerate(names):
        x, y = [], []
        for n, result in results.items():
            cov = placement.steps[n - 1].frame_coverage
            for f, i in enumerate(frames):
                score = result.strategies[j].frames[int(i)]
                if score.pixels:
                    x.append(1.0 - cov[f])
                    y.append(score.sq_error / (3 * score.pixels))
        (a, b), _ = nnls(np.column_stack([np.ones(len(x)), x]), np.array(y))
        floors.append(float(a))
        slopes.append(float(b))
    return PsnrModel(strategies=names, floor=tuple(floors), slope=tuple(slopes))


def _pooled_db(strategy) -> float:
    """A strategy's pooled PSNR over a run's frames; +inf where it made no error at all."""
    sq, pixels = sum(f.sq_error for f in strategy.frames), sum(f.pixels for f in strategy.frames)
    return math.inf if sq == 0 else -10.0 * math.log10(sq / (3 * pixels))


def _best(result) -> tuple[float, str]:
    """The best pooled PSNR of a run and its strategy."""
    return max((_pooled_db(s), s.name) for s in result.strategies)


def _next_count(placement: Placement, measured: dict, target_db: float) -> int | None:
    """The next node count to verify (the fewest predicted to reach ``target_db`` between the counts known to
    fall short and to reach it), or None when the answer is known."""
    passed = [n for n, (db, _) in measured.items() if db >= target_db]
    lo = max([n for n in measured if n not in passed], default=0)
    hi = min(passed, default=None)
    top = len(placement.steps) if hi is None else hi - 1
    if top <= lo:
        return None
    model = fit_psnr(placement, {n: r for n, (_, r) in measured.items()})
    for n in range(lo + 1, top + 1):
        if model.predict(placement.steps[n - 1]) >= target_db:
            return n
    return None if hi is not None else top


def place_for_psnr(placement: Placement, target_db: float, run: Callable[[Selection], object], *,
                   progress: Callable[[Verified], None] | None = None) -> PsnrSearch:
    """The fewest nodes of ``placement``'s chain whose run reaches ``target_db`` (best strategy's pooled PSNR).

    The first run verifies 2 nodes (1 if the chain has one); each next count is the fewest that
    `fit_psnr`'s model, fitted on all runs so far, predicts to reach the target among the counts not yet
    ruled out (more nodes are assumed not to lower PSNR); a run that falls short moves the search up.

    Parameters
    ----------
    placement : Placement
        The chain of selections (`place`).
    target_db : float
        The PSNR to reach, dB.
    run : callable
        Evaluates a selection (its centres as the scene's nodes) and returns its
        `harness.evaluate.results.RunResult` (`harness.evaluate.run.evaluate`).
    progress : callable, keyword-only
        Called with each verification run.
    """
    measured: dict[int, tuple[float, object]] = {}
    runs: list[Verified] = []
    n: int | None = min(2, len(placement.steps))
    while n is not None:
        predicted = fit_psnr(placement, {k: r for k, (_, r) in measured.items()}).predict(placement.steps[n - 1]) \
            if measured else None
        result = run(placement.steps[n - 1])
        db, name = _best(result)
        measured[n] = (db, result)
        runs.append(Verified(nodes=n, predicted_db=predicted, psnr_db=db, strategy=name))
        if progress:
            progress(runs[-1])
        n = _next_count(placement, measured, target_db)
    passed = [k for k, (db, _) in measured.items() if db >= target_db]
    chosen = min(passed) if passed else max(measured)
    return PsnrSearch(selection=placement.steps[chosen - 1], met=bool(passed), runs=tuple(runs))


AUTO_MAX_TEARS = 0.01
"""`--nodes auto`'s target: predicted tear coverage at most 1% of the frames' geometry."""
AUTO_MAX_NODES = 8
"""`--nodes auto`'s most nodes."""


@dataclass(frozen=True)
class Goal:
    """What `ibr-harness place` is asked for: exactly one of a node count, a PSNR and a tear share."""

    nodes: int | None = None
    """Place exactly this many nodes."""
    target_db: float | None = None
    """The fewest nodes whose run's best strategy reaches this pooled PSNR (dB), verified by runs."""
    max_tears: float | None = None
    """The fewest nodes whose predicted tear coverage is at most this share (0..1)."""
    max_nodes: int = AUTO_MAX_NODES
    """Most nodes a target may take."""

    def __post_init__(self) -> None:
        given = [f for f, v in (("--nodes", self.nodes), ("--target-db", self.target_db),
                                ("--max-tears", self.max_tears)) if v is not None]
        if len(given) != 1:
            raise UserError(f"give exactly one of --nodes N, --target-db DB and --max-tears FRACTION, got "
                            f"{' and '.join(given) if given else 'none'}")
        for name, n in (("--nodes", self.nodes), ("--max-nodes", self.max_nodes)):
            if n is not None and not 1 <= n <= MAX_PLACED:
                raise UserError(f"{name} must be an integer from 1 to {MAX_PLACED}, got {n}")
        if self.max_tears is not None and not 0.0 <= self.max_tears < 1.0:
            raise UserError(f"--max-tears must be a fraction in [0, 1), e.g. 0.01 for 1%, got {self.max_tears}")
        if self.target_db is not None and not math.isfinite(self.target_db):
            raise UserError(f"--target-db must be a finite number of dB, got {self.target_db}")

    @property
    def most(self) -> int:
        """The most nodes the chain needs."""
        return self.nodes if self.nodes is not None else self.max_nodes


def place_for(model: CostModel, goal: Goal) -> Placement:
    """The chain for a node count or a tear target (the PSNR target is `place_for_psnr`'s)."""
    most = min(goal.most, MAX_PLACED, len(model.candidates.positions))
    if goal.max_tears is None:
        return place(model, goal.most if goal.nodes is not None else most)
    return place(model, most, stop=lambda s: s.tears <= goal.max_tears)


def auto_place(spec: SceneSpec, path: PathSpec, *, variant: str) -> Placement:
    """`--nodes auto`: the chain up to the fewest nodes predicted to keep tears under `AUTO_MAX_TEARS`, at most
    `AUTO_MAX_NODES` (its `Placement.final` is the choice)."""
    from harness.placement.candidates import build_model

    return place_for(build_model(spec, path, variant=variant), Goal(max_tears=AUTO_MAX_TEARS))
