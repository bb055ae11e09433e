"""Scene suites: a collection of runs (scenes x paths x settings), one summary, one verdict.

A suite TOML lists runs; strict like a scene TOML (`harness.scene.spec`): an unknown key, a wrong type or
value, an unknown scene, path or strategy raises `UserError` naming the file and the fix::

    [suite]                      # optional: settings every [[run]] takes unless it sets its own
    face_resolution = 64         # cube face size or "auto", or a list of them (one run each)
    spp = 16                     # samples per pixel, or a list
    strategies = ["mesh_layering", "positional_weighted"]   # scored in every run (default: all)

    [[run]]
    scenes = ["stonehenge", "spheres"]  # built-in names or scene TOMLs (relative to the suite file)
    paths = ["short"]                   # default: each scene's first path
    nodes = [[[-1.5, 1.7, 0.5], [1.5, 1.7, 0.5]]]  # node layouts, one run each (one scene only)

Each ``[[run]]`` expands into scenes x paths x face resolutions x spp x node layouts; each run is named
``<scene>-<path>-<face>px-<spp>spp`` (``-nodes<i>`` for the i-th layout). `run_suite` renders every
run's images first, all together (over a Dask cluster where a scheduler is given:
`harness.render.cluster`), then evaluates the runs one by one into ``runs/<name>/`` (metrics.json,
report.html, report.md) and writes ``suite.json`` and ``suite.html`` (a run x strategy table of PSNR
and tears, each row linking to its report, and the rankings over runs: `pool_runs`). With a `Gate`, each
run is compared with its baseline ``<baselines>/<name>.json`` by `harness.outputs.gate`; a run whose
baseline is missing or of something else is "not comparable" and is not evaluated. The suite's exit
status: 2 if any run is not comparable, else 1 if any regressed, else 0.

Frames along one path are far from independent, so one run rarely settles which of two strategies is
better; runs of other scenes and paths are (close to) independent samples. The rankings pool each run's
mean paired PSNR difference over the runs, paired by run, with a Student t interval over runs.
"""
from __future__ import annotations

import datetime
import hashlib
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from itertools import product
from pathlib import Path

from tqdm import tqdm

from harness.errors import UserError
from harness.evaluate.config import DEFAULT_QUALITY, QUALITIES, Quality, RunConfig
from harness.jobs import PreparedRun, auto_nodes, evaluate_run, prepare_run, write_run
from harness.outputs import gate, gate_frames
from harness.outputs.html import ENV
from harness.outputs.store import to_document, write_json
from harness.processes import safe_points
from harness.render import cluster
from harness.render.mitsuba import scene_hash
from harness.render.plan import run_plan
from harness.score.stats import INCONCLUSIVE, TIED, Comparison, Estimate, decide, mean_ci
# The scene parser's own checks, so a suite file fails the way a scene file does.
from harness.scene.spec import (AUTO, RENDER_CHECKS, SCENES_DIR, PathSpec, SceneSpec, check_keys, load_scene, read_toml,
                                toml_table, toml_tables, toml_vec3)
from harness.placement.scene_toml import load_for_placement
from ibr.atomic import write_text_atomic
from ibr.merge import STRATEGIES
from ibr.options import MergeOptions

SUITE_KEYS = ("suite", "run")
"""The tables of a suite TOML."""
SETTING_KEYS = ("face_resolution", "spp", "strategies", "nodes")
"""Keys of ``[suite]``, each also a key of a ``[[run]]`` (which wins)."""
RUN_KEYS = ("scenes", "paths", *SETTING_KEYS)
"""Keys of each ``[[run]]``."""
RUNS = "runs"
"""The subfolder of a suite's output folder that holds one folder per run."""
DONE, PASSED, REGRESSION, NOT_COMPARABLE, WRITTEN = "done", "passed", "regression", "not comparable", "baseline written"
STATUSES = (DONE, PASSED, REGRESSION, NOT_COMPARABLE, WRITTEN)
"""A run's outcome: evaluated (no gate); compared and within tolerance; compared and worse; not comparable
with its baseline (not evaluated, or its settings differ); its baseline rewritten."""
MIN_POOLED_RUNS = 2
"""Fewest runs a pooled comparison ranks on (with a defined difference): a t interval over runs needs two."""
RANKINGS_METHOD = ("mean over runs of each run's mean paired per-frame PSNR difference; 95% Student t interval "
                   "over runs, which are treated as independent; each run's own interval respects its frames' "
                   "serial dependence")
"""How the rankings' pooled interval is formed (suite.json's ``rankings_method``, said under suite.html's table)."""


@dataclass(frozen=True)
class SuiteRun:
    """One run of a suite: a scene's path at one set of settings."""

    name: str
    """Unique plain name: ``<scene>-<path>-<face>px-<spp>spp`` (``-nodes<i>``; then ``-<digest>`` of the scene
    file's path where scene files of one stem meet); its folder and baseline."""
    scene: str
    """Built-in scene name, or the absolute path of a scene TOML."""
    path: str
    """Camera path name."""
    face_resolution: int | str
    """Cube face size, or ``"auto"`` (`harness.render.plan.node_face_sizes`)."""
    spp: int
    """Samples per pixel asked for (Mitsuba may round it up: `harness.render.mitsuba.effective_spp`)."""
    strategies: tuple[str, ...]
    """Strategies scored."""
    nodes: tuple[tuple[float, float, float], ...] | None
    """Node centres replacing the scene's (None: the scene's own)."""
    supersample: int = 1
    """Synthesis samples per view pixel side (`ibr.options.MergeOptions.supersample`)."""
    placed: bool = False
    """Nodes placed for the path before the run (``--nodes auto``; only where ``nodes`` is None)."""


@dataclass(frozen=True)
class Suite:
    """A parsed suite file."""

    source: Path
    """The suite TOML."""
    name: str
    """Its stem."""
    runs: tuple[SuiteRun, ...]
    """Every run, in file order."""


@dataclass(frozen=True)
class Gate:
    """How `run_suite` holds each run to a baseline."""

    baselines: Path
    """Folder of baselines, ``<run name>.json`` each."""
    update: bool
    """Rewrite the baselines from this suite's runs instead of comparing."""
    tolerances: Mapping[str, float]
    """The tolerances given on the command line, by `harness.outputs.gate.Tolerances` field (the others: each
    baseline file's, else the defaults)."""
    same_platform: bool
    """Refuse a baseline with no numbers of this platform (`harness.outputs.gate.check_platform`)."""


@dataclass(frozen=True)
class Cell:
    """One strategy of one run, as the summary shows it."""

    strategy: str
    """Strategy name."""
    psnr: float | None
    """Mean PSNR over the frames, dB (None: undefined)."""
    tear_coverage: float | None
    """Mean tear coverage, a fraction of the geometry pixels (None: undefined)."""


@dataclass(frozen=True)
class RunDiff:
    """One run's paired PSNR comparison of two strategies, as much of it as the rankings pool."""

    a: str
    """First strategy."""
    b: str
    """Second strategy."""
    mean: float | None
    """The run's mean per-frame PSNR difference a - b, dB (None: no frame where both are defined)."""
    outcome: str
    """The run's own outcome (`Comparison.outcome`)."""
    winner: str | None
    """The run's own winner (`Comparison.winner`)."""
    margin: float
    """The run's practical-equivalence margin, dB."""


def run_diffs(comparisons: tuple[Comparison, ...]) -> tuple[RunDiff, ...]:
    """What the rankings keep of a run's paired comparisons (`harness.evaluate.results.RunResult.comparisons`)."""
    return tuple(RunDiff(a=c.a, b=c.b, mean=c.diff.mean, outcome=c.outcome, winner=c.winner, margin=c.margin)
                 for c in comparisons)


@dataclass(frozen=True)
class PooledComparison:
    """Two strategies' PSNR difference a - b pooled over the runs that compared them, paired by run."""

    a: str
    """First strategy."""
    b: str
    """Second strategy."""
    runs: int
    """Runs that compared the two."""
    diff: Estimate
    """Mean over those runs of each run's mean difference a - b, dB, with its 95% Student t interval over
    runs (``n``: the runs whose difference is defined)."""
    margin: float
    """Practical-equivalence margin, dB: the runs' own."""
    a_wins: int
    """Runs whose own comparison found a better."""
    b_wins: int
    """Runs whose own comparison found b better."""
    ties: int
    """Runs whose own comparison was tied in practice."""
    undecided: int
    """Runs whose own comparison was neither (inconclusive, or too few or too correlated frames)."""

    @property
    def evidence_short(self) -> str | None:
        """Why it ranks nothing: fewer than `MIN_POOLED_RUNS` runs with a defined difference (no interval);
        else None. The runs' frame counts play no part: each run is one sample."""
        n = self.diff.n
        if n >= MIN_POOLED_RUNS:
            return None
        return (f"{INCONCLUSIVE}: {n} run{'' if n == 1 else 's'} with a defined difference; pooling needs "
                f"{MIN_POOLED_RUNS}, add scenes or paths")

    @property
    def winner(self) -> str | None:
        """The better strategy over runs, by `Comparison.winner`'s rule (`harness.score.stats.decide`)."""
        return decide(self.a, self.b, self.diff, margin=self.margin, short=self.evidence_short)[0]

    @property
    def outcome(self) -> str:
        """In `Comparison.outcome`'s words: ``'<winner> better'``, else `evidence_short`, else `TIED` when the
        whole interval lies within +-margin, else `INCONCLUSIVE`."""
        return decide(self.a, self.b, self.diff, margin=self.margin, short=self.evidence_short)[1]


def _pooled(a: str, b: str, diffs: list[RunDiff]) -> PooledComparison:
    """The pair (a, b) over ``diffs``, one per run; a run that compared them as (b, a) enters negated."""
    margins = {d.margin for d in diffs}
    if len(margins) != 1:
        raise ValueError(f"runs compared {a} and {b} with different equivalence margins {sorted(margins)}")
    means = [d.mean if d.a == a or d.mean is None else -d.mean for d in diffs]
    a_wins, b_wins = sum(d.winner == a for d in diffs), sum(d.winner == b for d in diffs)
    ties = sum(d.outcome == TIED for d in diffs)
    return PooledComparison(a=a, b=b, runs=len(diffs), diff=mean_ci(means, serial=False), margin=margins.pop(),
                            a_wins=a_wins, b_wins=b_wins, ties=ties, undecided=len(diffs) - a_wins - b_wins - ties)


def pool_runs(runs: Iterable[tuple[RunDiff, ...]]) -> tuple[PooledComparison, ...]:
    """The rankings: every two strategies that at least `MIN_POOLED_RUNS` runs compared, pooled over those runs.

    Parameters
    ----------
    runs : iterable of tuple of RunDiff
        Per evaluated run, its paired comparisons (`run_diffs`), each pair at most once.

    Returns
    -------
    tuple of PooledComparison
        In the order the pairs first appear, each the way round it first appears. The pooled difference is
        `RANKINGS_METHOD`: runs of other scenes and paths are (close to) independent samples, so the plain
        t interval over their means (``mean_ci(..., serial=False)``) holds, whatever each run's frames did.
    """
    pairs: dict[tuple[str, str], list[RunDiff]] = {}
    for diffs in runs:
        for d in diffs:
            pairs.setdefault((d.b, d.a) if (d.b, d.a) in pairs else (d.a, d.b), []).append(d)
    return tuple(_pooled(a, b, ds) for (a, b), ds in pairs.items() if len(ds) >= MIN_POOLED_RUNS)


@dataclass(frozen=True)
class Outcome:
    """What became of one run."""

    run: SuiteRun
    """The run."""
    status: str
    """One of `STATUSES`."""
    message: str
    """The verdict's summary, why it is not comparable, or ''."""
    cells: tuple[Cell, ...]
    """Per strategy; empty when the run was not evaluated."""
    noise_floor_psnr: float | None
    """The run's noise floor, mean PSNR dB (None: not evaluated or undefined)."""
    report: str | None
    """Its report.html relative to the suite's folder (None: not evaluated)."""
    failed: tuple[gate.Finding, ...] = ()
    """The checks out of tolerance (a regression)."""
    diffs: tuple[RunDiff, ...] = ()
    """Its paired PSNR comparisons, for the rankings; empty when the run was not evaluated."""


@dataclass(frozen=True)
class SuiteResult:
    """A whole suite's outcome."""

    suite: Suite
    """The suite."""
    variant: str
    """Mitsuba variant of every run."""
    created: str
    """When it ran (UTC, ISO 8601)."""
    gated: bool
    """Whether the runs were held to baselines (``suite check``)."""
    outcomes: tuple[Outcome, ...]
    """Per run, in suite order."""
    rankings: tuple[PooledComparison, ...] = ()
    """Every two strategies compared by at least `MIN_POOLED_RUNS` runs, pooled over them (`pool_runs`)."""

    @property
    def exit_status(self) -> int:
        """2 if any run is not comparable, else 1 if any regressed, else 0."""
        statuses = {o.status for o in self.outcomes}
        return 2 if NOT_COMPARABLE in statuses else 1 if REGRESSION in statuses else 0


# ---- parsing -------------------------------------------------------------------------------

def load_suite(path: Path | str, *, quality: Quality = QUALITIES[DEFAULT_QUALITY]) -> Suite:
    """The suite in the TOML file ``path`` at ``quality`` (`parse_suite`); UserError naming the problem and the fix."""
    return parse_suite(read_toml(Path(path), "suite file"), Path(path), quality=quality)


def parse_suite(data: dict, source: Path, *, quality: Quality = QUALITIES[DEFAULT_QUALITY]) -> Suite:
    """Validate a parsed suite TOML (``source``: the file, for messages and relative scene files); every run at the
    preset ``quality`` (``--quality``), whose face resolution and placed nodes apply where the file gives none."""
    where = str(source)
    check_keys(toml_table(data, where), SUITE_KEYS, f"{where}: top level")
    defaults = toml_table(data.get("suite", {}), f"{where}: [suite]")
    check_keys(defaults, SETTING_KEYS, f"{where}: [suite]")
    tables = toml_tables(data.get("run", []), f"{where}: run", "[[run]] with scenes = [...]")
    if not tables:
        raise UserError(f'{where}: needs at least one [[run]] with scenes = ["stonehenge", ...]')
    runs: list[SuiteRun] = []
    for i, table in enumerate(tables):
        check_keys(table, RUN_KEYS, f"{where}: run {i}")
        for run in _expand(defaults | table, Path(source), f"{where}: run {i}", quality):
            if any(replace(r, name=run.name) == run for r in runs):
                raise UserError(f"{where}: run {i} repeats the run {run.name!r}; list each scene, path and "
                                "setting once")
            runs.append(run)
    return Suite(source=Path(source).resolve(), name=Path(source).stem, runs=_distinct_names(runs))


def _distinct_names(runs: list[SuiteRun]) -> tuple[SuiteRun, ...]:
    """``runs`` with the runs of scene files that share a stem (``a/room.toml``, ``b/room.toml``) named apart by a
    digest of each file's path: a run's name is its folder and its baseline, so two must never meet."""
    scenes: dict[str, set[str]] = {}
    for r in runs:
        scenes.setdefault(r.name, set()).add(r.scene)
    def named(r: SuiteRun) -> SuiteRun:
        if len(scenes[r.name]) == 1:
            return r
        return replace(r, name=f"{r.name}-{hashlib.sha256(r.scene.encode()).hexdigest()[:8]}")
    return tuple(named(r) for r in runs)


def _list(v: object, what: str) -> list:
    """``v`` as a non-empty list (a single value stands for a list of one)."""
    items = v if isinstance(v, list) else [v]
    if not items:
        raise UserError(f"{what} must not be an empty list")
    return items


def _names(v: object, what: str) -> list[str]:
    items = _list(v, what)
    if not all(isinstance(x, str) and x for x in items):
        raise UserError(f"{what} must be a list of names like [\"stonehenge\"], got {items!r:.80}")
    return items


def _strategies(v: object, what: str) -> tuple[str, ...]:
    names = _names(v, what)
    bad = [s for s in names if s not in STRATEGIES]
    if bad or len(set(names)) != len(names):
        raise UserError(f"{what}: {'unknown ' + ', '.join(bad) if bad else 'a strategy is listed twice'}; "
                        f"list each once, from {', '.join(STRATEGIES)}")
    return tuple(names)


def _layouts(v: object, what: str) -> list[tuple[tuple[float, float, float], ...]]:
    layouts = _list(v, what)
    if not all(isinstance(layout, list) and layout for layout in layouts):
        raise UserError(f"{what} must be a list of node layouts, each a list of centres: [[[x, y, z], ...], ...]")
    return [tuple(toml_vec3(c, f"{what} layout {i} centre {j}") for j, c in enumerate(layout))
            for i, layout in enumerate(layouts)]


def _expand(table: dict, source: Path, where: str, quality: Quality) -> list[SuiteRun]:
    """The runs of one ``[[run]]`` (its keys over ``[suite]``'s, then ``quality``'s, then the scene's)."""
    if "scenes" not in table:
        raise UserError(f'{where}: needs scenes = ["stonehenge", ...] (built-in names or scene TOML files)')
    specs = [_scene(s, source, where) for s in _names(table["scenes"], f"{where}: scenes")]
    layouts = _layouts(table["nodes"], f"{where}: nodes") if "nodes" in table else [None]
    if "nodes" in table and len(specs) > 1:
        raise UserError(f"{where}: nodes are centres in one scene's coordinates; give them in a [[run]] of one scene")
    strategies = _strategies(table["strategies"], f"{where}: strategies") if "strategies" in table else STRATEGIES
    runs = []
    for spec in specs:
        wanted = _names(table["paths"], f"{where}: paths") if "paths" in table else [spec.paths[0].name]
        try:
            paths = [spec.path(p).name for p in wanted]
        except UserError as e:
            raise UserError(f"{where}: {e}") from None
        faces, spps = ([RENDER_CHECKS[k](x, f"{where}: {k}") for x in _list(table.get(k, default), f"{where}: {k}")]
                       for k, default in (("face_resolution", quality.face_resolution or spec.render.face_resolution),
                                          ("spp", spec.render.spp)))
        for path, face, spp, (i, nodes) in product(paths, faces, spps, enumerate(layouts)):
            placed = nodes is None and quality.nodes == AUTO
            name = (f"{spec.name}-{path}-{face}{'' if face == AUTO else 'px'}-{spp}spp"
                    + ("" if nodes is None else f"-nodes{i}") + ("-placed" if placed else "")
                    + ("" if quality.supersample == 1 else f"-ss{quality.supersample}"))
            scene = spec.name if spec.source.parent == SCENES_DIR.resolve() else str(spec.source)
            runs.append(SuiteRun(name=name, scene=scene, path=path, face_resolution=face, spp=spp,
                                 strategies=strategies, nodes=nodes, supersample=quality.supersample, placed=placed))
    return runs


def _scene(name: str, source: Path, where: str) -> SceneSpec:
    """The scene ``name`` names: a built-in, or a TOML file relative to the suite's folder."""
    try:
        return load_scene(source.parent / name if name.endswith(".toml") else name)
    except UserError as e:
        raise UserError(f"{where}: {e}") from None


# ---- running ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Prepared:
    """A run of the suite ready to evaluate."""

    run: SuiteRun
    """The run."""
    prepared: PreparedRun
    """Its scene with the run's settings and nodes, and its path, checked."""

    @property
    def spec(self) -> SceneSpec:
        return self.prepared.spec

    @property
    def path(self) -> PathSpec:
        return self.prepared.path


def _prepare(run: SuiteRun, *, variant: str, out, cache_root: Path | None) -> _Prepared:
    """``run``'s scene and path, checked as ``ibr-harness run`` checks them before any work; its nodes placed first
    where it asks (placed.toml in its folder of ``out``, an `harness.outputs.folders.OutputDir`)."""
    spec, nodes = (load_for_placement if run.placed else load_scene)(run.scene), run.nodes
    if run.placed:
        nodes = auto_nodes(spec, spec.path(run.path), RUNS, run.name, variant=variant, out=out).spec.nodes
    return _Prepared(run=run, prepared=prepare_run(spec, run.path, face_resolution=run.face_resolution,
                                                  spp=run.spp, nodes=nodes, variant=variant, out=out.root,
                                                  nodes_per_view=_config(run).nodes_drawn, cache_root=cache_root,
                                                  supersample=run.supersample))


def _config(run: SuiteRun, workers: int = RunConfig.workers) -> RunConfig:
    """What ``run`` measures: its strategies at its supersampling."""
    return RunConfig(strategies=run.strategies, workers=workers, options=MergeOptions(supersample=run.supersample))


@dataclass(frozen=True, eq=False)
class _Held:
    """A run's baseline as ``check`` holds a run to one: its numbers, its levels and its frames."""

    baseline: gate.Baseline
    """The baseline, checked against the run before rendering."""
    levels: gate.Levels
    """The fail and warn levels: the suite's tolerances, else the baseline file's, else the defaults."""
    store: gate_frames.FrameStore | None
    """Its frames store (None: it keeps none)."""
    no_store: str
    """Why there is no store (the ``frames:`` line), else empty."""


def _baseline(p: _Prepared, g: Gate) -> _Held:
    """The run's baseline, checked as ``check`` checks one before rendering; UserError if not comparable."""
    path = g.baselines / f"{p.run.name}.json"
    b = gate.load_baseline(path)
    gate.check_identity(b, scene=p.spec.name, path=p.path.name, scene_hash=scene_hash(p.spec))
    gate.check_strategies(b, p.run.strategies)
    store, no_store = gate.baseline_store(path, b)
    return _Held(baseline=b, levels=gate.resolve_levels(b.levels, g.tolerances, {}), store=store, no_store=no_store)


def _evaluate(p: _Prepared, *, variant: str, cache, out, workers: int, quiet: bool,
              collector: gate_frames.FrameCollector | None):
    """Evaluate one run (each frame also handed to ``collector``, where a gate keeps frames) and write its files into
    ``runs/<name>/`` of ``out`` (an `harness.outputs.folders.OutputDir`); returns the result, its baseline document
    (with its per-frame numbers) and its report's link."""
    result = evaluate_run(p.prepared, _config(p.run, workers), variant=variant, cache=cache, quiet=quiet,
                          writers=() if collector is None else (collector,))
    html = write_run(out, result, RUNS, p.run.name)
    doc = {**to_document(result, per_frame=False), gate.PER_FRAME_KEY: gate.per_frame_document(result)}
    return result, doc, html.relative_to(out.root).as_posix()


def _outcome(p: _Prepared, result, doc: dict, report: str, g: Gate | None, held: _Held | None,
             collector: gate_frames.FrameCollector | None) -> Outcome:
    """The run's cells and, with a gate, its verdict with its frames' drift (or its baseline and frames rewritten)."""
    cells = tuple(Cell(strategy=s.name, psnr=s.psnr.mean, tear_coverage=s.tear_coverage.mean)
                  for s in result.strategies)
    done = Outcome(run=p.run, status=DONE, message="", cells=cells, noise_floor_psnr=result.noise_floor.psnr.mean,
                   report=report, diffs=run_diffs(result.comparisons))
    if g is None:
        return done
    if g.update:
        target = g.baselines / f"{p.run.name}.json"
        gate.update_with_frames(target, doc, collector, result)
        return replace(done, status=WRITTEN, message=str(target))
    try:
        verdict = gate.verdict(held.baseline, doc, held.levels, same_platform=g.same_platform)
    except UserError as e:  # other settings (or, with same_platform, another platform): known only once run
        return replace(done, status=NOT_COMPARABLE, message=str(e))
    drift = None if held.store is None else gate_frames.compare_frames(held.store, collector)
    frames = held.no_store if drift is None else drift.document()["line"]
    return replace(done, status=PASSED if verdict.passed else REGRESSION, message=f"{verdict.summary()}; {frames}",
                   failed=verdict.failed)


def _plan_line(suite: Suite, todo: list[_Prepared], skipped: dict, renders: tuple[int, int]) -> str:
    """What the suite is about to do: how many runs, how many frames they score, how many of their renders the cache
    lacks (``renders``: missing, in all), and the runs it skips."""
    frames = sum(p.path.frames for p in todo)
    left_out = f"; {len(skipped)} not comparable with their baselines" if skipped else ""
    return (f"suite {suite.name}: {len(todo)} of {len(suite.runs)} runs to evaluate, {frames} frames in all, "
            f"{renders[0]} of {renders[1]} images still to render{left_out}")


def _suite_jobs(todo: list[_Prepared], variant: str) -> list:
    """Every render the runs of ``todo`` read (`harness.render.cluster.plan_jobs`)."""
    return [j for p in todo for j in cluster.plan_jobs(p.spec, run_plan(
        p.spec, p.path, noise_frames=RunConfig.noise_frames,
        nodes_per_view=_config(p.run).nodes_drawn, variant=variant, supersample=p.run.supersample))]


def run_suite(suite: Suite, *, out, variant: str, cache, scheduler: str | None = None,
              scheduler_timeout: float | None = None, workers: int = 1, check: Gate | None = None,
              quiet: bool = False) -> SuiteResult:
    """Render, evaluate and (with ``check``) gate every run of ``suite``; write suite.json and suite.html.

    Parameters
    ----------
    suite : Suite
        The runs.
    out : harness.outputs.folders.OutputDir
        The suite's output folder: ``runs/<name>/`` per run, ``suite.json``, ``suite.html``; files an
        earlier suite left under ``runs/`` are removed.
    variant : str
        Mitsuba variant of every run.
    cache : harness.render.cache.Cache
        Render cache.
    scheduler : str or None
        Dask scheduler for the renders (`harness.render.cluster.scheduler_address`; None: this process).
    scheduler_timeout : float or None
        Seconds to reach it in (`harness.render.cluster.connect_timeout`; None: its default).
    workers : int
        Scoring processes per run (`harness.evaluate.config.RunConfig.workers`).
    check : Gate or None
        Hold each run to its baseline (or rewrite the baselines); None: just run.
    quiet : bool
        No progress bars.
    """
    prepared = [_prepare(r, variant=variant, out=out, cache_root=cache.root) for r in suite.runs]
    skipped, baselines = {}, {}
    for p in prepared:
        if check is not None and not check.update:
            try:
                baselines[p.run.name] = _baseline(p, check)
            except UserError as e:
                skipped[p.run.name] = Outcome(run=p.run, status=NOT_COMPARABLE, message=str(e), cells=(),
                                              noise_floor_psnr=None, report=None)
    todo = [p for p in prepared if p.run.name not in skipped]
    jobs = _suite_jobs(todo, variant)
    print(_plan_line(suite, todo, skipped, cluster.render_counts(jobs, variant=variant, cache=cache)), file=sys.stderr)
    # Every run's renders at once: a cluster spreads the whole collection over its workers.
    cache = cluster.prefetch(scheduler, lambda: jobs, variant=variant, cache=cache, quiet=quiet,
                             scheduler_timeout=scheduler_timeout)
    outcomes = dict(skipped)
    # A bar over the runs (each run draws its own over its frames): a suite of thousands shows where it is.
    for p in safe_points(tqdm(todo, desc=f"suite {suite.name}", unit="run", disable=True if quiet else None)):
        held = baselines.get(p.run.name)
        collector = None if check is None else gate_frames.collector_for(
            p.run.strategies, p.path.frames, None if held is None else held.store, update=check.update)
        result, doc, report = _evaluate(p, variant=variant, cache=cache, out=out, workers=workers, quiet=quiet,
                                        collector=collector)
        outcomes[p.run.name] = _outcome(p, result, doc, report, check, held, collector)
    created = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    ordered = tuple(outcomes[r.name] for r in suite.runs)
    result = SuiteResult(suite=suite, variant=variant, created=created, gated=check is not None and not check.update,
                         outcomes=ordered, rankings=pool_runs(o.diffs for o in ordered))
    write_summary(result, out)
    return result


# ---- the summary -----------------------------------------------------------------------------

SUMMARY_FORMAT = 1
"""Version of suite.json."""


def _finite(x: float | None) -> float | None:
    return None if x is None or x != x or x in (float("inf"), float("-inf")) else float(x)


def _ranking_doc(p: PooledComparison) -> dict:
    """One entry of suite.json's ``rankings``."""
    return {"a": p.a, "b": p.b, "runs": p.runs, "runs_pooled": p.diff.n, "psnr_diff": _finite(p.diff.mean),
            "psnr_diff_ci95": [_finite(p.diff.lo), _finite(p.diff.hi)], "winner": p.winner, "outcome": p.outcome,
            "equivalence_db": p.margin, "runs_a_better": p.a_wins, "runs_b_better": p.b_wins, "runs_tied": p.ties,
            "runs_undecided": p.undecided}


def suite_document(result: SuiteResult) -> dict:
    """suite.json: per run its settings, outcome, report and each strategy's mean PSNR and tears (null
    where undefined); the rankings over runs and how they are formed (`RANKINGS_METHOD`)."""
    def run_doc(o: Outcome) -> dict:
        r = o.run
        return {"name": r.name, "scene": r.scene, "path": r.path, "face_resolution": r.face_resolution, "spp": r.spp,
                "nodes": None if r.nodes is None else [list(c) for c in r.nodes], "placed": r.placed,
                "supersample": r.supersample, "status": o.status,
                "message": o.message, "report": o.report, "noise_floor_psnr": _finite(o.noise_floor_psnr),
                "strategies": {c.strategy: {"psnr": _finite(c.psnr), "tear_coverage": _finite(c.tear_coverage)}
                               for c in o.cells},
                "failed": [{"strategy": f.strategy, "metric": f.metric, "baseline": f.baseline,
                            "current": _finite(f.current), "note": f.note} for f in o.failed]}

    return {"format": SUMMARY_FORMAT, "suite": result.suite.name, "source": str(result.suite.source),
            "created": result.created, "variant": result.variant, "gated": result.gated,
            "exit_status": result.exit_status, "runs": [run_doc(o) for o in result.outcomes],
            "rankings_method": RANKINGS_METHOD, "rankings": [_ranking_doc(p) for p in result.rankings]}


_HTML = ENV.get_template("suite.html.j2")


def write_summary(result: SuiteResult, out) -> None:
    """Write suite.json and suite.html into ``out`` (an `harness.outputs.folders.OutputDir`), atomically, and remove
    the files an earlier suite left under ``runs/``."""
    doc = suite_document(result)
    strategies = [s for s in STRATEGIES if any(s in r["strategies"] for r in doc["runs"])]
    verdict = {0: "every run passed", 1: "a regression", 2: "a run is not comparable"}[result.exit_status]
    write_json(out.file("suite.json"), doc)
    write_text_atomic(out.file("suite.html"), _HTML.render(doc=doc, strategies=strategies, verdict=verdict))
    for suffix in (".json", ".csv", ".html", ".md"):
        out.finish((RUNS,), suffix)


def runs_table(result: SuiteResult) -> str:
    """A plain-text table: each run's status, best strategy by PSNR, and what fell short or why."""
    lines = [f"{'run':<36} {'status':<16} {'best PSNR dB':>24}  note"]
    for o in result.outcomes:
        defined = [c for c in o.cells if c.psnr is not None]
        best = max(defined, key=lambda c: c.psnr, default=None)
        shown = "" if best is None else f"{best.strategy} {best.psnr:.2f}"
        note = "; ".join(f"{f.strategy} {f.metric}: {f.note}" for f in o.failed) or \
            (o.message if o.status == NOT_COMPARABLE else "")
        lines.append(f"{o.run.name:<36} {o.status:<16} {shown:>24}  {note}")
    return "\n".join(lines)


def suite_summary(result: SuiteResult, out) -> str:
    """The one-line summary the command prints last: the runs' statuses and how many pairs the rankings settle."""
    counts = {s: sum(o.status == s for o in result.outcomes) for s in STATUSES}
    parts = ", ".join(f"{n} {s}" for s, n in counts.items() if n)
    ranked = result.rankings
    pooled = "" if not ranked else (f"; over runs {sum(p.winner is not None for p in ranked)} of {len(ranked)} "
                                    f"strategy pairs ranked, {sum(p.outcome == TIED for p in ranked)} {TIED}")
    return (f"suite {result.suite.name}: {len(result.outcomes)} runs ({parts}){pooled}; "
            f"summary: {out.file('suite.html')}")
