"""The renders a run needs: the one place that decides them, which local rendering, the Dask client and
suites all read.

For a path: each node's faces that some frame of the path can see (`harness.render.mitsuba.needed_faces`), at
the node's face size (`node_face_sizes`), every frame's ground truth, and the noise floor's second renders (the
scene's seed + 1) of evenly spaced frames.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from harness.render.mitsuba import needed_faces
from harness.scene.spec import AUTO, PathSpec, SceneSpec
from ibr.camera import Camera
from ibr.navigate import nearest_nodes


@dataclass(frozen=True)
class RenderPlan:
    """Every render of one run of a path."""

    faces: tuple[tuple[bool, ...], ...]
    """Per node, which of its six faces (+X, -X, +Y, -Y, +Z, -Z) the path can see."""
    face_sizes: tuple[int, ...]
    """Per node, its face size in pixels (`node_face_sizes`)."""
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


def matching_face_size(camera: Camera, *, supersample: int = 1) -> int:
    """The smallest power-of-two face size whose sampling at its centre is as fine as ``camera``'s views synthesized
    at ``supersample`` x ``supersample`` samples per pixel (`ibr.options.MergeOptions.supersample`)."""
    need = supersample * camera.width / math.tan(math.radians(camera.fov) / 2.0) + 1.0
    return 1 << max(int(math.ceil(math.log2(need))), 1)


def node_face_sizes(spec: SceneSpec, paths: Sequence[PathSpec], *, nodes_per_view: int,
                    supersample: int = 1) -> tuple[int, ...]:
    """Per node, its face size: the scene's ``face_resolution``, or for `AUTO` the largest `matching_face_size`
    of the frames of ``paths`` that draw it (it is one of their ``nodes_per_view`` nearest nodes), synthesized at
    ``supersample``, at most ``max_face_resolution``.

    A node no frame draws takes the smallest size a drawn node got: only the per-node diagnostics see it.
    """
    r = spec.render
    if r.face_resolution != AUTO:
        return (r.face_resolution,) * len(spec.nodes)
    centres = np.asarray(spec.nodes, dtype=np.float64).reshape(-1, 3)
    need = [0] * len(centres)
    for path in paths:
        for cam in path.cameras():
            size = min(matching_face_size(cam, supersample=supersample), r.max_face_resolution)
            for k in nearest_nodes(centres, cam.eye, nodes_per_view):
                need[k] = max(need[k], size)
    smallest = min(s for s in need if s)
    return tuple(s or smallest for s in need)


def run_plan(spec: SceneSpec, path: PathSpec, *, noise_frames: int, nodes_per_view: int, variant: str,
             supersample: int = 1) -> RenderPlan:
    """The renders a run of ``path`` needs, with ``noise_frames`` second renders for the noise floor; a view draws
    ``nodes_per_view`` nodes (`harness.evaluate.config.RunConfig.nodes_drawn`) at ``supersample``."""
    cams = tuple(path.cameras())
    return RenderPlan(faces=tuple(tuple(f) for f in needed_faces(spec, path, variant=variant)),
                      face_sizes=node_face_sizes(spec, [path], nodes_per_view=nodes_per_view, supersample=supersample),
                      cameras=cams,
                      noise_frames=tuple(noise_frame_indices(len(cams), noise_frames)),
                      noise_seed=spec.render.seed + 1)
