"""The renders a run needs: the one place that decides them, which local rendering, the Dask client and
suites all read.

For a path: each node's faces that some frame of the path can see (`harness.render.mitsuba.needed_faces`),
every frame's ground truth, and the noise floor's second renders (the scene's seed + 1) of evenly spaced frames.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harness.render.mitsuba import needed_faces
from harness.scene.spec import PathSpec, SceneSpec
from ibr.camera import Camera


@dataclass(frozen=True)
class RenderPlan:
    """Every render of one run of a path."""

    faces: tuple[tuple[bool, ...], ...]
    """Per node, which of its six faces (+X, -X, +Y, -Y, +Z, -Z) the path can see."""
    cameras: tuple[Camera, ...]
    """The path's frames, each rendered once as the truth."""
    noise_frames: tuple[int, ...]
    """The frames rendered a second time, with ``noise_seed``, for the noise floor."""
    noise_seed: int
    """The second renders' sampler seed."""

    def truth_renders(self) -> list[tuple[Camera, int | None]]:
        """Every truth render as (camera, seed; None: the scene's own), a frame's second seed beside it."""
        noise = set(self.noise_frames)
        return [(cam, seed) for i, cam in enumerate(self.cameras)
                for seed in ((None, self.noise_seed) if i in noise else (None,))]


def noise_frame_indices(frames: int, count: int) -> list[int]:
    """The frames of ``frames`` that the noise floor renders a second time: ``count`` evenly spaced ones
    (fewer where they round to the same frame)."""
    return sorted(set(np.linspace(0, frames - 1, min(count, frames)).round().astype(int).tolist()))


def run_plan(spec: SceneSpec, path: PathSpec, *, noise_frames: int, variant: str) -> RenderPlan:
    """The renders a run of ``path`` needs, with ``noise_frames`` second renders for the noise floor."""
    cams = tuple(path.cameras())
    return RenderPlan(faces=tuple(tuple(f) for f in needed_faces(spec, path, variant=variant)), cameras=cams,
                      noise_frames=tuple(noise_frame_indices(len(cams), noise_frames)),
                      noise_seed=spec.render.seed + 1)
