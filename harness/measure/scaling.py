"""``ibr-harness bench --scaling``: how the cost of ``ibr-harness run`` grows with the work it is given.

One factor at a time around a base configuration (`ScalingPlan.base`): frames, view resolution, cube face
resolution, nodes and strategies. Each configuration is a temporary scene TOML (the bench scene with one path,
its nodes spread along that path's eyes, low spp) run as a subprocess twice: once untimed to fill the render
cache, then timed (warm). Its wall time, CPU time (user + sys) and peak memory (the child's ``ru_maxrss``, from
``os.wait4``) are kept.

A run's wall time is a fixed start-up (imports, Mitsuba's and the GL context's set-up, loading nodes) plus a cost
per frame, so every point but the frames factor's runs at two frame counts (`ScalingPlan.frame_pair`) and its cost
per frame is the difference over the frames between them: the start-up would otherwise flatten the slopes. The
slopes are least-squares lines through log cost against log size (`fit_slope`): the total wall time against frames,
the cost per frame against pixels, face pixels, nodes and strategies. A slope of 1 is cost proportional to the work.
"""
from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

import harness
from harness.errors import UserError
from harness.machine import cpu_name
from harness.scene.spec import PathSpec, SceneSpec, load_scene
from ibr.atomic import write_text_atomic
from ibr.merge import STRATEGIES

SCALING_FORMAT = 1
FACTORS = ("frames", "resolution", "face_resolution", "nodes", "strategies")
"""The factors varied, in the order of the document and the figure."""
SIZES = {"frames": "frames", "resolution": "view pixels (width x height)", "face_resolution": "face pixels",
         "nodes": "nodes", "strategies": "strategies"}
"""What each factor's size (the fit's x) counts."""
SCALING_TARGETS = {"resolution_slope": 1.1, "per_pixel_1024_vs_256": 1.2}
"""Ceilings: the warm cost per frame grows at most as pixels^1.1 over the grid's view resolutions, and at
1024x1024 the warm cost per pixel is at most 1.2x its cost at 256x256 (measured by the full grid only)."""
HD = (1920, 1080)
"""The HD frame whose warm cost per frame the document states on its own."""
SCALING_NOTE = ("each configuration is ibr-harness run of a temporary scene TOML (the bench scene, one path, nodes "
                "along its eyes), run untimed to fill the render cache, then timed warm; cost per frame is "
                "(wall(N2) - wall(N1)) / (N2 - N1) over the frame pair, which removes the fixed start-up; slopes "
                "are least-squares fits of log cost against log size (total wall for frames, cost per frame "
                "otherwise)")
"""What scaling.json's numbers are."""


@dataclass(frozen=True)
class Config:
    """One configuration ``ibr-harness run`` is given."""

    frames: int
    """Frames of the path."""
    resolution: tuple[int, int]
    """View (width, height), pixels."""
    face_resolution: int
    """Cube face size, pixels."""
    nodes: int
    """Nodes, spread along the path's eyes."""
    strategies: int
    """How many strategies, the first of `ibr.merge.STRATEGIES`."""


@dataclass(frozen=True)
class ScalingPlan:
    """The grid one scaling measurement runs."""

    path: str
    """The bench scene's path whose keys every configuration's path takes."""
    base: Config
    """The configuration each factor varies one value of (at ``frame_pair``'s second count)."""
    frame_pair: tuple[int, int]
    """The two frame counts a point other than the frames factor's runs at."""
    frames: tuple[int, ...]
    """Frame counts of the frames factor."""
    resolutions: tuple[tuple[int, int], ...]
    """View resolutions of the resolution factor."""
    face_resolutions: tuple[int, ...]
    """Face resolutions of the face_resolution factor."""
    nodes: tuple[int, ...]
    """Node counts of the nodes factor."""
    strategies: tuple[int, ...]
    """Strategy counts of the strategies factor."""
    spp: int
    """Samples per pixel of every render (low: ground truth at HD is Mitsuba's most expensive part)."""
    workers: int | None
    """``run --workers`` (None: its default)."""
    repeats: int
    """Timed warm runs per configuration: the least wall and CPU time are kept (the machine's other load only ever
    adds time), the largest peak RSS."""
    quick: bool
    """A reduced grid: a smoke test of the shape, not a measurement."""


def full_scaling_plan() -> ScalingPlan:
    """The full grid on the ``paper`` path's keys (long: HD ground truth, up to 1000 frames)."""
    return ScalingPlan("paper", Config(60, (256, 256), 256, 2, len(STRATEGIES)), (30, 60), (60, 125, 250, 500, 1000),
                       ((128, 128), (256, 256), (512, 512), (1024, 1024), HD), (128, 256, 512, 1024), (2, 4, 6, 8),
                       (1, 2, 4, len(STRATEGIES)), 4, None, 2, False)


def quick_scaling_plan() -> ScalingPlan:
    """A reduced grid on the ``short`` path's keys: few frames, small views and faces, scoring in-process."""
    return ScalingPlan("short", Config(24, (128, 128), 32, 2, 1), (4, 24), (4, 12, 24),
                       ((64, 64), (128, 128), (256, 256)), (32, 64), (2, 4), (1, 3), 4, 0, 2, True)


@dataclass(frozen=True)
class RunCost:
    """One warm run measured."""

    config: Config
    """What it ran."""
    wall_s: float
    """Wall time, s (the least of `ScalingPlan.repeats`)."""
    cpu_s: float
    """User + sys time of the run and its waited-for children, s (the least)."""
    peak_rss_bytes: int
    """Largest resident set of the run or any of its children, bytes (the largest)."""


@dataclass(frozen=True)
class ScalingPoint:
    """One value of a factor: its warm runs and the costs derived from them."""

    value: int
    """Its size on the fit's x axis (frames, view pixels, face pixels, nodes, strategies)."""
    label: str
    """The value as a user writes it, e.g. ``1920x1080``."""
    runs: tuple[RunCost, ...]
    """Its warm runs, fewest frames first."""
    wall_per_frame_s: float | None
    """Marginal wall time per frame, s: over the frame pair (frames factor: from the previous point; None first)."""
    cpu_per_frame_s: float | None
    """Marginal CPU time per frame, s, likewise."""
    startup_s: float | None
    """The fixed wall time the frame pair's line leaves at zero frames, s (None for the frames factor)."""
    wall_per_pixel_s: float | None
    """``wall_per_frame_s`` over the view's pixels, s."""


@dataclass(frozen=True)
class ScalingFactor:
    """One factor varied: its points and the slopes of log cost against log size."""

    name: str
    """One of `FACTORS`."""
    points: tuple[ScalingPoint, ...]
    """Its values, smallest first."""
    slope: float | None
    """Log-log slope of the wall cost (total for frames, per frame otherwise); None where a cost is not positive."""
    cpu_slope: float | None
    """The same of the CPU cost."""
    rss_slope: float | None
    """Log-log slope of the peak RSS of the largest run of each point."""


@dataclass(frozen=True)
class ScalingResult:
    """A scaling measurement: the plan, the machine, every factor."""

    scene: str
    """The bench scene's name."""
    plan: ScalingPlan
    """What was run."""
    factors: tuple[ScalingFactor, ...]
    """In `FACTORS` order."""
    machine: dict
    """CPU, cores, Mitsuba variant, Python, load average at the start and end."""
    created: str
    """When the measurement ended (UTC, ISO 8601)."""
    elapsed_s: float
    """Wall time of the whole measurement, s."""


def fit_slope(sizes, costs) -> float | None:
    """Least-squares slope of log cost against log size (numpy ``polyfit`` of degree 1).

    Parameters
    ----------
    sizes, costs : sequence of float
        Sizes (positive) and their costs.

    Returns
    -------
    float or None
        The slope; None with fewer than two points, two equal sizes only, or a cost that is not positive (a marginal
        cost lost in the timing noise has no logarithm).
    """
    x, y = np.asarray(sizes, dtype=np.float64), np.asarray(costs, dtype=np.float64)
    if x.size < 2 or np.unique(x).size < 2 or not (np.all(np.isfinite(y)) and np.all(y > 0) and np.all(x > 0)):
        return None
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def fit_line(frames, walls) -> tuple[float, float]:
    """``(a, b)`` of the least-squares line ``wall = a + b * frames``: start-up and cost per frame."""
    b, a = np.polyfit(np.asarray(frames, dtype=np.float64), np.asarray(walls, dtype=np.float64), 1)
    return float(a), float(b)


# ---- scene files ---------------------------------------------------------------------------

def _spread_eyes(path: PathSpec, n: int) -> list[tuple[float, float, float]]:
    """``n`` points evenly spaced by arc length along the polyline of ``path``'s key eyes, ends included."""
    eyes = [k.eye for k in path.keys]
    # A key that only turns the camera adds no length to the polyline.
    pts = np.asarray(eyes[:1] + [e for prev, e in zip(eyes, eyes[1:]) if e != prev], dtype=np.float64)
    if len(pts) < 2:
        raise UserError(f"path {path.name!r}: scaling spreads nodes along its eyes; it needs two distinct key eyes")
    if n < 2:
        raise UserError(f"scaling needs at least 2 nodes (both ends of path {path.name!r}), got {n}")
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    at = np.linspace(0.0, arc[-1], n)
    return [tuple(float(np.interp(s, arc, pts[:, j])) for j in range(3)) for s in at]


def _vec(v) -> str:
    """A vector as a TOML array of floats (``repr``: the shortest text that reads back exactly)."""
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def scaling_scene_toml(spec: SceneSpec, path: PathSpec, config: Config, spp: int) -> str:
    """A scene TOML of ``spec``'s Mitsuba scene with one path (``path``'s keys at ``config``'s frames and
    resolution), ``config``'s face size and nodes along the path's eyes, at ``spp``."""
    r = spec.render
    lines = ["[scene]", f"mitsuba = {json.dumps(str(spec.mitsuba))}", f"up = {_vec(spec.up)}", "",
             "[render]", f"face_resolution = {config.face_resolution}", f"spp = {spp}",
             f'integrator = "{r.integrator}"', f"max_depth = {r.max_depth}", f"seed = {r.seed}", ""]
    for c in _spread_eyes(path, config.nodes):
        lines += ["[[node]]", f"center = {_vec(c)}", ""]
    lines += ["[[path]]", f'name = "{path.name}"', f"frames = {config.frames}", f"fov = {path.fov!r}",
              f"resolution = [{config.resolution[0]}, {config.resolution[1]}]", "keys = ["]
    lines += [f"    {{ eye = {_vec(k.eye)}, look_at = {_vec(k.look_at)}, up = {_vec(k.up)} }}," for k in path.keys]
    return "\n".join(lines + ["]", ""])


# ---- measurement ---------------------------------------------------------------------------

def _maxrss_bytes(ru) -> int:
    """``ru_maxrss`` in bytes (Linux counts KiB, macOS bytes)."""
    return int(ru.ru_maxrss) * (1 if sys.platform == "darwin" else 1024)


def timed_run(argv: list[str], label: str) -> tuple[float, float, int]:
    """Wall s, CPU s (user + sys) and peak RSS bytes of one child process; UserError with its last line where it
    fails. ``os.wait4`` gives this child's own usage, where ``RUSAGE_CHILDREN``'s peak is every child's so far."""
    with tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=err)
        try:
            _, status, ru = os.wait4(p.pid, 0)
        except BaseException:
            p.kill()
            p.wait()
            raise
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        if p.returncode != 0:
            err.seek(0)
            lines = err.read().decode(errors="replace").strip().splitlines() or ["(no output)"]
            raise UserError(f"the scaling run {label} failed (exit {p.returncode}): {lines[-1]}")
    return wall, ru.ru_utime + ru.ru_stime, _maxrss_bytes(ru)


class _Runner:
    """Runs configurations warm in one temporary folder and one render cache, each configuration once."""

    def __init__(self, spec: SceneSpec, plan: ScalingPlan, variant: str, tmp: Path):
        self.spec, self.plan, self.variant, self.tmp = spec, plan, variant, tmp
        self.path = spec.path(plan.path)
        self.done: dict[Config, RunCost] = {}

    def argv(self, config: Config, toml: Path) -> list[str]:
        """The ``ibr-harness run`` command line of ``config``'s scene file."""
        workers = () if self.plan.workers is None else ("--workers", str(self.plan.workers))
        return [sys.executable, "-m", "harness.cli", "run", str(toml), "--path", self.path.name, "-q",
                "--cache-dir", str(self.tmp / "cache"), "--out", str(self.tmp / "out"), "--variant", self.variant,
                "--strategies", ",".join(STRATEGIES[:config.strategies]), *workers]

    def cost(self, config: Config) -> RunCost:
        """``config`` run untimed (filling the cache), then timed `ScalingPlan.repeats` times; measured once per
        configuration."""
        if config not in self.done:
            # The stem names the scene in the run's outputs; one file per configuration keeps each readable.
            folder = self.tmp / f"c{len(self.done)}"
            folder.mkdir()
            toml = folder / f"{self.spec.name}.toml"
            write_text_atomic(toml, scaling_scene_toml(self.spec, self.path, config, self.plan.spp))
            label = _describe(config)
            timed_run(self.argv(config, toml), f"{label} (cache fill)")
            walls, cpus, rsss = zip(*(timed_run(self.argv(config, toml), label) for _ in range(self.plan.repeats)))
            self.done[config] = RunCost(config, min(walls), min(cpus), max(rsss))
        return self.done[config]


def _describe(c: Config) -> str:
    w, h = c.resolution
    return (f"{c.frames} frames {w}x{h}, {c.face_resolution} px faces, {c.nodes} nodes, "
            f"{c.strategies} strategies")


def _pair_point(runner: _Runner, value: int, label: str, config: Config) -> ScalingPoint:
    """A point measured at the plan's two frame counts: its marginal cost per frame and its start-up."""
    n1, n2 = runner.plan.frame_pair
    a, b = runner.cost(replace(config, frames=n1)), runner.cost(replace(config, frames=n2))
    per_frame = (b.wall_s - a.wall_s) / (n2 - n1)
    w, h = config.resolution
    return ScalingPoint(value, label, (a, b), per_frame, (b.cpu_s - a.cpu_s) / (n2 - n1),
                        b.wall_s - n2 * per_frame, per_frame / (w * h))


def _frames_points(runner: _Runner) -> tuple[ScalingPoint, ...]:
    """The frames factor: one run per frame count, each cost per frame the marginal one from the previous count."""
    runs = [runner.cost(replace(runner.plan.base, frames=n)) for n in runner.plan.frames]
    w, h = runner.plan.base.resolution
    points = []
    for i, r in enumerate(runs):
        prev = runs[i - 1] if i else None
        dn = r.config.frames - prev.config.frames if prev else 0
        per_frame = (r.wall_s - prev.wall_s) / dn if prev else None
        points.append(ScalingPoint(r.config.frames, f"{r.config.frames} frames", (r,), per_frame,
                                   (r.cpu_s - prev.cpu_s) / dn if prev else None, None,
                                   None if per_frame is None else per_frame / (w * h)))
    return tuple(points)


def _factor_points(runner: _Runner, name: str) -> tuple[ScalingPoint, ...]:
    """The points of factor ``name``: the base configuration with that one value changed."""
    plan, base = runner.plan, runner.plan.base
    if name == "frames":
        return _frames_points(runner)
    if name == "resolution":
        return tuple(_pair_point(runner, w * h, f"{w}x{h}", replace(base, resolution=(w, h)))
                     for w, h in plan.resolutions)
    if name == "face_resolution":
        return tuple(_pair_point(runner, f * f, f"{f} px", replace(base, face_resolution=f))
                     for f in plan.face_resolutions)
    if name == "nodes":
        return tuple(_pair_point(runner, n, f"{n} nodes", replace(base, nodes=n)) for n in plan.nodes)
    return tuple(_pair_point(runner, k, f"{k} strateg{'y' if k == 1 else 'ies'}", replace(base, strategies=k))
                 for k in plan.strategies)


def _factor(name: str, points: tuple[ScalingPoint, ...]) -> ScalingFactor:
    """``points`` with their slopes: the total time against frames, the cost per frame otherwise."""
    if name == "frames":
        walls, cpus = [p.runs[-1].wall_s for p in points], [p.runs[-1].cpu_s for p in points]
    else:
        walls, cpus = [p.wall_per_frame_s for p in points], [p.cpu_per_frame_s for p in points]
    sizes = [p.value for p in points]
    return ScalingFactor(name, points, fit_slope(sizes, walls), fit_slope(sizes, cpus),
                         fit_slope(sizes, [max(r.peak_rss_bytes for r in p.runs) for p in points]))


def _machine(variant: str, load_start: float) -> dict:
    """This machine, now."""
    return {"cpu": cpu_name(), "cores": os.cpu_count(), "variant": variant, "python": platform.python_version(),
            "load_average_start": load_start, "load_average_end": os.getloadavg()[0]}


def run_scaling(scene: str, *, quick: bool, variant: str, path: str | None = None,
                plan: ScalingPlan | None = None) -> ScalingResult:
    """Measure every factor of the scaling grid.

    Parameters
    ----------
    scene
        Built-in scene name or scene TOML.
    quick
        The reduced grid (`quick_scaling_plan`) instead of the full one (`full_scaling_plan`); ignored where
        ``plan`` is given.
    variant
        Mitsuba variant of every run.
    path
        The path whose keys the configurations take (None: the plan's, else the scene's first).
    plan
        A grid of one's own (tests run a tinier one).

    Returns
    -------
    ScalingResult
        Every factor's points and slopes.
    """
    spec = load_scene(scene)
    plan = plan or (quick_scaling_plan() if quick else full_scaling_plan())
    names = [p.name for p in spec.paths]
    plan = replace(plan, path=path if path is not None else plan.path if plan.path in names else names[0])
    spec.path(plan.path)  # UserError naming the scene's paths where it has none of that name
    load_start, t0 = os.getloadavg()[0], time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ibr-scaling-") as tmp:
        runner = _Runner(spec, plan, variant, Path(tmp))
        factors = tuple(_factor(name, _factor_points(runner, name))
                        for name in tqdm(FACTORS, desc="scaling", unit="factor"))
    return ScalingResult(spec.name, plan, factors, _machine(variant, load_start),
                         datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                         time.perf_counter() - t0)


# ---- document ------------------------------------------------------------------------------

def _point_document(p: ScalingPoint) -> dict:
    """A point of scaling.json: one list entry per warm run, the derived costs beside them."""
    return {"value": p.value, "label": p.label, "frames": [r.config.frames for r in p.runs],
            "wall_s": [r.wall_s for r in p.runs], "cpu_s": [r.cpu_s for r in p.runs],
            "peak_rss_bytes": [r.peak_rss_bytes for r in p.runs], "wall_per_frame_s": p.wall_per_frame_s,
            "cpu_per_frame_s": p.cpu_per_frame_s, "startup_s": p.startup_s, "wall_per_pixel_s": p.wall_per_pixel_s}


def _factor_document(f: ScalingFactor) -> dict:
    """A factor of scaling.json; the frames factor adds its line ``wall = startup + per_frame * frames``."""
    d = {"size": SIZES[f.name], "cost": "total wall s" if f.name == "frames" else "wall s per frame",
         "points": [_point_document(p) for p in f.points], "slope": f.slope, "cpu_slope": f.cpu_slope,
         "rss_slope": f.rss_slope}
    if f.name == "frames" and len(f.points) >= 2:
        a, b = fit_line([p.value for p in f.points], [p.runs[-1].wall_s for p in f.points])
        d["line"] = {"startup_s": a, "wall_per_frame_s": b}
    return d


def _per_pixel_ratio(resolution: ScalingFactor) -> float | None:
    """Cost per pixel at 1024x1024 over that at 256x256 (None where either is missing or not positive)."""
    at = {p.label: p.wall_per_pixel_s for p in resolution.points}
    hi, lo = at.get("1024x1024"), at.get("256x256")
    return hi / lo if hi is not None and lo is not None and lo > 0 and hi > 0 else None


def scaling_table(result: ScalingResult) -> dict:
    """The ``scaling`` table: base configuration, factors, the five slopes, the HD frame's cost, the targets."""
    plan, by = result.plan, {f.name: f for f in result.factors}
    hd = next((p for p in by["resolution"].points if p.label == f"{HD[0]}x{HD[1]}"), None)
    slopes = {f"{n}_slope": by[n].slope for n in FACTORS}
    ratio = _per_pixel_ratio(by["resolution"])
    measured = {"resolution_slope": slopes["resolution_slope"], "per_pixel_1024_vs_256": ratio}
    base = asdict(plan.base)
    base["resolution"] = list(plan.base.resolution)
    return {
        "note": SCALING_NOTE, "path": plan.path, "spp": plan.spp, "workers": plan.workers, "repeats": plan.repeats,
        "frame_pair": list(plan.frame_pair), "base": base, "strategies_order": list(STRATEGIES),
        "factors": {f.name: _factor_document(f) for f in result.factors}, "slopes": slopes,
        "hd": None if hd is None else {"resolution": list(HD), "wall_per_frame_s": hd.wall_per_frame_s,
                                       "cpu_per_frame_s": hd.cpu_per_frame_s,
                                       "wall_per_pixel_s": hd.wall_per_pixel_s},
        "per_pixel_1024_vs_256": ratio, "targets": SCALING_TARGETS,
        "targets_met": {k: None if v is None else v <= SCALING_TARGETS[k] for k, v in measured.items()},
    }


def scaling_document(result: ScalingResult) -> dict:
    """scaling.json: the run's context and its `scaling_table`."""
    return {"format": SCALING_FORMAT, "benchmark": "scaling", "quick": result.plan.quick, "scene": result.scene,
            "created": result.created, "package_version": harness.__version__, "machine": result.machine,
            "elapsed_s": result.elapsed_s, "scaling": scaling_table(result)}
