"""What a run measures and how (`RunConfig`), the names its results use, and what it hands each frame's
images to (`FrameWriter`).

It loads no Mitsuba and makes no GL context, so a command line reads the defaults (`dataclasses.fields` of
`RunConfig`) and checks its options before it loads `harness.evaluate.run`; the defaults that are ibr's (its
strategies, merge options and triangulation methods) need ibr's registry and merge modules.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from harness.errors import UserError
from harness.score.stats import EQUIVALENCE_DB, UNBOUNDED, Estimate, mean_ci
from ibr.options import MergeOptions
from ibr.strategies import STRATEGIES, get as get_strategy
from ibr.triangulation import DEFAULT_METHOD, METHODS

if TYPE_CHECKING:
    from harness.evaluate.scoring import FrameSynthesis

REFERENCE = "nearest_node"
"""Name of the reference row: the nearest node alone, with gap fill (`RunResult.reference`)."""
REFERENCE_SOURCE = "reference: the nearest node alone, gap fill on"
"""Its ``source``."""
REFERENCE_STRATEGY = "mesh_layering"
"""The strategy the reference runs with one node per view: its own real geometry, else its gap fill or sky."""


ERROR_SPACES = ("node", "path")
"""Where `RunConfig.max_error`'s pixels are: the node centre's face pixels, or the path's view pixels."""


METRIC_BOUNDS = {"psnr": UNBOUNDED, "iv_psnr": UNBOUNDED, "ssim": (-1.0, 1.0), "flip": (0.0, 1.0), "tear_coverage": (0.0, 1.0),
                 "ms": (0.0, math.inf)}
"""Each metric's range: its confidence intervals stay inside it (`harness.score.stats.mean_ci`)."""


def time_estimate(ms) -> Estimate:
    """Mean time in milliseconds over frames, with the t interval of independent samples.

    A frame's time measures the machine more than the path: its drift (warm-up, other load) is no
    dependence between views, and scores' serial intervals (`harness.score.stats.serial_dependence`)
    would read a warm-up as a path holding one effective frame.
    """
    return mean_ci(ms, bounds=METRIC_BOUNDS["ms"], serial=False)


WORKERS_PER_CORE = 4
"""Most scoring processes per core: each holds a copy of the scoring state, and more only wait for the cores."""


def max_workers() -> int:
    """The most scoring processes a run may ask for on this machine (`WORKERS_PER_CORE` per core)."""
    return WORKERS_PER_CORE * (os.cpu_count() or 1)


@dataclass(frozen=True)
class RunConfig:
    """What a run measures and how."""

    strategies: tuple[str, ...] = STRATEGIES
    """Strategies to score, in report order."""
    method: str = DEFAULT_METHOD
    """Triangulation method (`ibr.triangulation.METHODS`)."""
    max_error: float = 0.5
    """Triangulation error bound, reprojection pixels (of the space ``error_space`` names)."""
    error_space: str = "node"
    """Where ``max_error``'s pixels are (`ERROR_SPACES`): ``node``, the node centre's face pixels (as
    `ibr.triangulation.triangulate` takes it); ``path``, the path's view pixels, turned into each node's own
    bound by `harness.evaluate.error_bounds.node_error_bounds` over the frames that draw it."""
    options: MergeOptions = MergeOptions()
    """Merge parameters."""
    noise_frames: int = 12
    """Frames rendered a second time (another seed) for the noise floor."""
    workers: int = 2
    """Processes scoring frames while the GPU synthesizes the next ones (0: score in-process). Each scores on
    one thread (`harness.processes.OMP_ENV`), so on 2 cores two keep both busy while the synthesis waits for
    them, and a warm run is faster than with one (time ``ibr-harness run --workers`` both ways)."""
    timed_frames: int = 25
    """Frames (evenly spaced) timed again on an idle machine; the others' times are NaN. Each costs every
    strategy's whole frame once more (the reference's too), so a couple of dozen keep that small while
    giving a frame time's mean to a few percent on a quiet machine."""
    equivalence_db: float = EQUIVALENCE_DB
    """Practical-equivalence margin of paired PSNR verdicts, dB: smaller differences are ties."""

    def __post_init__(self) -> None:
        bad = [s for s in self.strategies if s not in STRATEGIES]
        if bad or not self.strategies:
            raise UserError(f"unknown strategy {', '.join(bad) or '(none given)'}; choose from {', '.join(STRATEGIES)}")
        if len(set(self.strategies)) != len(self.strategies):
            raise UserError("a strategy is listed twice; list each once")
        if self.method not in METHODS:
            raise UserError(f"unknown triangulation method {self.method!r}; choose one of {', '.join(METHODS)}")
        if not self.max_error > 0:
            raise UserError(f"max_error must be > 0 pixels, got {self.max_error}")
        if self.error_space not in ERROR_SPACES:
            raise UserError(f"unknown error space {self.error_space!r}; choose one of {', '.join(ERROR_SPACES)}")
        if self.noise_frames < 1 or self.workers < 0 or self.timed_frames < 1:
            raise UserError("noise_frames and timed_frames must be >= 1 and workers >= 0")
        if self.workers > max_workers():
            raise UserError(f"--workers {self.workers} is more scoring processes than this machine can run "
                            f"({os.cpu_count() or 1} cores); pass at most {max_workers()}")
        if not (math.isfinite(self.equivalence_db) and self.equivalence_db >= 0):
            raise UserError(f"the equivalence margin must be a finite number of dB >= 0 (e.g. 0.1), "
                            f"got {self.equivalence_db}")


    @property
    def nodes_drawn(self) -> int:
        """The most nodes a view of this run draws: ``options.nodes_per_view``, or more where a strategy draws more
        (smooth_knn: k - 1)."""
        return max([self.options.nodes_per_view] + [get_strategy(s).node_count(self.options) for s in self.strategies])


@dataclass(frozen=True)
class Quality:
    """A preset of the settings that trade run time for accuracy (``--quality``); an option given beside it wins."""

    face_resolution: int | str | None
    """Cube face size: ``"auto"`` (as fine as the views need), or None (the scene's own)."""
    nodes: str | None
    """``"auto"``: nodes placed for the path (``--nodes auto``); None: the scene's own."""
    supersample: int
    """Synthesis samples per view pixel side (`ibr.options.MergeOptions.supersample`)."""


QUALITIES = {"paper": Quality(face_resolution=None, nodes=None, supersample=MergeOptions().supersample),
             "best": Quality(face_resolution="auto", nodes="auto", supersample=2)}
"""The ``--quality`` presets: ``paper``, the scene's own settings (the paper's comparison, the default); ``best``,
the levers that pay on the default scene (``ibr-harness bench``'s levers table): faces as fine as the views need,
nodes placed for the path, and 2 x 2 supersampling."""
DEFAULT_QUALITY = "paper"
"""The preset a command uses without ``--quality``."""


def triangulation_label(method: str, max_error: float, error_space: str) -> str:
    """Provenance's ``triangulation``: e.g. ``bottomup 0.5 px`` (node space, as baselines have it) or
    ``bottomup 0.5 view px`` (path space)."""
    return f"{method} {max_error:g} {'px' if error_space == 'node' else 'view px'}"


class FrameWriter(Protocol):
    """What `harness.evaluate.run.evaluate` hands every frame to as it synthesizes it (``--save-images``:
    `harness.outputs.images.ImageWriter`)."""

    def write(self, frame: int, synthesis: FrameSynthesis) -> None:
        """Keep the images of frame ``frame``: its truth, each strategy's view and its regions."""
