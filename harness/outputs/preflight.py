"""Checks made before any work: memory for the requested sizes, and room in the output and cache
folders, so that a run that cannot finish fails in milliseconds with one line, not after hours.

The sizes are lower bounds (measured peaks, compressed files at half their raw size): a run
refused here could not have finished; one allowed may still need more.
"""
from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from harness.errors import UserError
from harness.outputs.folders import check_folder, format_bytes
from harness.scene.spec import AUTO, PathSpec, SceneSpec

NODE_PEAK_BYTES = 224
"""Peak memory per cube-map sample while one node is rendered and triangulated (measured: peak
RSS of ``render_node`` + ``triangulate(bottomup)`` at 256 and 512 px faces, slope)."""
NODE_KEPT_BYTES = 29
"""Memory per sample of a node that is kept (colour 12, depth 4, hit 1, normal 12 bytes)."""
TRUTH_PEAK_BYTES = 144
"""Peak memory per pixel of a ground-truth render (measured at 512 and 1024 px, slope)."""
EXR_BYTES = 16
"""Disk per sample of a node face or truth pixel: 8 float32 channels (32 bytes) at a ZIP ratio of 2."""
REPORT_BYTES = 128 * 1024
"""Disk for a run's metrics.json and reports (a lower bound: the smallest run, 1 strategy and 3 frames of 24x16,
writes a little more)."""


@dataclass(frozen=True)
class Needs:
    """What a command needs, at least."""

    memory: int
    """Bytes of memory."""
    out: int
    """Bytes in the output folder."""
    cache: int
    """Bytes in the cache folder."""


def needs(spec: SceneSpec, paths: list[PathSpec], *, face_sizes: Sequence[int], writes_renders: bool) -> Needs:
    """Lower bounds on what rendering ``paths`` of ``spec`` (and its nodes, at ``face_sizes`` px) needs.

    ``writes_renders``: the nodes and frames are written to the output folder (``render``); else
    the output folder takes a run's metrics and reports.
    """
    samples = [6 * s * s for s in face_sizes]
    pixels = max(p.resolution[0] * p.resolution[1] for p in paths)
    frames = sum(p.frames for p in paths)
    memory = max(samples) * NODE_PEAK_BYTES + sum(samples) * NODE_KEPT_BYTES + pixels * TRUTH_PEAK_BYTES
    images = EXR_BYTES * (sum(samples) + pixels * frames)
    return Needs(memory=memory, out=images if writes_renders else REPORT_BYTES, cache=images)


def fit_memory(spec: SceneSpec, paths: list[PathSpec], *, nodes_per_view: int, supersample: int = 1) -> SceneSpec:
    """``spec``, with `AUTO` faces its ``max_face_resolution`` halved until the nodes fit the available memory
    (said in a warning); `check` reports a run that fits at no size."""
    if spec.render.face_resolution != AUTO:
        return spec
    from harness.render.plan import node_face_sizes  # call time: the command line's parser imports this module

    # Capping every node's size at c is the same as sizing them under max_face_resolution = c.
    sizes = node_face_sizes(spec, paths, nodes_per_view=nodes_per_view, supersample=supersample)
    have, cap = available_memory(), spec.render.max_face_resolution
    fitted = cap
    while fitted > 2 and needs(spec, paths, face_sizes=[min(s, fitted) for s in sizes],
                               writes_renders=False).memory > have:
        fitted //= 2
    if fitted == cap:
        return spec
    warnings.warn(f"{spec.source}: face_resolution auto: faces capped at {fitted} px (max_face_resolution "
                  f"{cap}) to fit the {format_bytes(have)} of memory available", stacklevel=2)
    return replace(spec, render=replace(spec.render, max_face_resolution=fitted))


def available_memory() -> int:
    """Bytes of memory available to a new allocation (``MemAvailable``, else free physical pages)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def check(spec: SceneSpec, paths: list[PathSpec], *, face_sizes: Sequence[int], out: Path | None,
          cache_root: Path | None, writes_renders: bool) -> None:
    """UserError unless memory, the output folder and the cache folder can take the work (nodes at ``face_sizes``)."""
    n = needs(spec, paths, face_sizes=face_sizes, writes_renders=writes_renders)
    have = available_memory()
    if n.memory > have:
        raise UserError(f"{spec.source}: face_resolution {max(face_sizes)} and resolution "
                        f"{'x'.join(map(str, paths[0].resolution))} need at least {format_bytes(n.memory)} of memory, "
                        f"{format_bytes(have)} is available; lower face_resolution or resolution")
    if out is not None:
        check_folder(out, "--out", need_bytes=n.out)
    if cache_root is not None:
        check_folder(cache_root, "--cache-dir", need_bytes=n.cache)
