"""The levers table of ``ibr-harness bench``: what each accuracy lever costs and buys on the whole run.

Each lever is ``ibr-harness run`` with some settings (`LEVERS`): the paper's configuration, then faces as fine as
the views need, nodes placed for the path, supersampled synthesis, and all of them together. Each runs twice as a
subprocess, cold (a fresh empty render cache) and warm (the same again), and its metrics.json gives the best
strategy's pooled PSNR, tears and synthesis time per frame: run time against error for the choices a user makes
first. The ``--quality`` presets (`harness.evaluate.config.QUALITIES`) are the rows that pay.
"""
from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

from tqdm import tqdm

from harness.errors import UserError
from harness.evaluate.config import QUALITIES, Quality


@dataclass(frozen=True)
class Lever:
    """One row of the table: the settings ``ibr-harness run`` gets besides the plan's own."""

    name: str
    """What the row adds to the paper's configuration."""
    args: tuple[str, ...]
    """Its options on the ``run`` command line."""


def _preset_args(q: Quality) -> tuple[str, ...]:
    """A preset's settings as explicit options, so they win over the plan's own (quick mode's small faces)."""
    return tuple(a for option, v in (("--face-resolution", q.face_resolution), ("--nodes", q.nodes),
                                     ("--supersample", q.supersample)) if v is not None for a in (option, str(v)))


_BEST = QUALITIES["best"]
BEST_LEVER = Lever(f"all, supersample {_BEST.supersample} (--quality best)", _preset_args(_BEST))
"""The ``best`` preset's row."""
SUPERSAMPLE_LEVER = Lever("+ supersample 2", ("--supersample", "2"))
"""Supersampling alone, the cheapest lever (quick mode's)."""
LEVERS = (
    Lever("paper configuration", ()),
    Lever("+ auto faces", ("--face-resolution", "auto")),
    Lever("+ placed nodes", ("--nodes", "auto")),
    SUPERSAMPLE_LEVER,
    Lever("+ supersample 4", ("--supersample", "4")),
    BEST_LEVER,
    Lever(f"all, supersample {2 if _BEST.supersample == 4 else 4}",
          _preset_args(replace(_BEST, supersample=2 if _BEST.supersample == 4 else 4))),
)
"""The rows, the paper's configuration first (the bench's end-to-end run); ``all`` rows are the ``best`` preset
(`harness.evaluate.config.QUALITIES`) with either supersampling."""


LEVERS_NOTE = ("each row is ibr-harness run of the bench's path with its settings, cold (a fresh empty render cache) "
               "then warm; best: the strategy of highest pooled PSNR, its tears and synthesis ms per frame")
"""What bench.json's ``levers`` rows are."""


def quality_lever(name: str) -> Lever:
    """The row of the ``--quality`` preset ``name``."""
    return {"paper": LEVERS[0], "best": BEST_LEVER}[name]


@dataclass(frozen=True)
class LeverPoint:
    """One lever measured: its run's best strategy, and the run's time cold and warm."""

    lever: str
    """`Lever.name`."""
    command: str
    """The run's command line (its cache and output folders are temporary)."""
    best_strategy: str
    """The strategy of highest pooled PSNR."""
    best_pooled_psnr: float | None
    """Its pooled PSNR over the path, dB (None: undefined, identical images)."""
    tear_coverage: float | None
    """Its mean tear coverage over the frames."""
    ms_synthesis: float | None
    """Its mean synthesis time per frame, ms (the run's timing phase)."""
    face_resolutions: tuple[int, ...]
    """Each node's face size as rendered."""
    nodes: int
    """Nodes the run drew from."""
    cold_run_s: float
    """Wall time with a fresh empty render cache, s."""
    warm_run_s: float
    """Wall time again, the cache filled, s."""
    cold_cpu_s: float
    """CPU time (user + sys) of the cold run and its children, s."""
    warm_cpu_s: float
    """CPU time (user + sys) of the warm run and its children, s."""


def _children_cpu() -> float:
    """User + sys seconds of every finished child process so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _timed(argv: list[str], label: str) -> tuple[float, float]:
    """Wall and CPU seconds of one run; UserError with its last line where it fails."""
    t0, c0 = time.perf_counter(), _children_cpu()
    r = subprocess.run(argv, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    if r.returncode != 0:
        tail = (r.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise UserError(f"the bench's run {label} failed (exit {r.returncode}): {tail}")
    return wall, cpu


def _best(metrics: dict) -> tuple[str, dict]:
    """The strategy of highest pooled PSNR in a metrics.json document (an undefined one, identical images, is best)."""
    def key(item):
        v = item[1].get("psnr_pooled")
        return float("inf") if v is None else v

    return max(metrics["strategies"].items(), key=key)


def measure_lever(scene: str, lever: Lever, *, path: str, run_args: tuple[str, ...], variant: str) -> LeverPoint:
    """``lever``'s run of ``path`` cold then warm (``run_args``: the bench plan's own options, which the lever's
    follow and override)."""
    with tempfile.TemporaryDirectory(prefix="ibr-bench-") as tmp:
        out = Path(tmp) / "out"
        argv = [sys.executable, "-m", "harness.cli", "run", scene, "--cache-dir", str(Path(tmp) / "cache"),
                "--out", str(out), "--variant", variant, "--path", path, *run_args, *lever.args]
        cold_s, cold_cpu = _timed(argv, f"{lever.name!r} cold")
        warm_s, warm_cpu = _timed(argv, f"{lever.name!r} warm")
        doc = json.loads((out / "metrics.json").read_text())
    name, best = _best(doc)
    return LeverPoint(lever=lever.name, command=" ".join(["ibr-harness", *argv[3:]]), best_strategy=name,
                      best_pooled_psnr=best.get("psnr_pooled"), tear_coverage=best.get("tear_coverage"),
                      ms_synthesis=best.get("ms_synthesis"),
                      face_resolutions=tuple(doc["node_face_resolutions"]),
                      nodes=len(doc["node_face_resolutions"]), cold_run_s=cold_s, warm_run_s=warm_s,
                      cold_cpu_s=cold_cpu, warm_cpu_s=warm_cpu)


def measure_levers(scene: str, *, path: str, run_args: tuple[str, ...], variant: str,
                   levers: tuple[Lever, ...] = LEVERS) -> tuple[LeverPoint, ...]:
    """Every lever of ``levers`` measured (`measure_lever`), in order, with a progress bar."""
    return tuple(measure_lever(scene, lever, path=path, run_args=run_args, variant=variant)
                 for lever in tqdm(levers, desc="levers", unit="run"))
