"""The harness: reference renders with Mitsuba 3, scoring, reports, gates, benchmarks.

Its folders are the stages of a run, each importing only from those before it: `harness.scene` (scene
files) -> `harness.render` (Mitsuba renders, the cache, the cluster) -> `harness.score` (metrics,
regions, statistics) -> `harness.evaluate` (a run's phases and results) -> `harness.outputs` (the files
a run writes, the gate) -> `harness.measure` and `harness.placement` -> `harness.jobs` and
`harness.suite` (a run or a suite as the command line asks for it) -> `harness.cli`.
"""
from pathlib import Path

__version__ = "0.1.0"

REPO_ROOT = Path(__file__).resolve().parent.parent
"""The checkout (or installed tree) holding ``harness/``, ``scenes/`` and ``reports/baselines/``."""

__all__ = ["REPO_ROOT", "__version__"]
