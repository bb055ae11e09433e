"""A run as the command line and suites ask for it: prepared (settings applied, checked before any work),
evaluated, and its files written; the renders of ``render``; nodes placed for a path.

The one home of what ``ibr-harness run``, ``check``, ``render``, ``place`` and a suite's runs share, so a
run checks and writes the same way whoever starts it.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from harness.scene.spec import with_settings

if TYPE_CHECKING:  # the heavy modules are imported by the functions that use them: the CLI imports this module
    from harness.evaluate.config import FrameWriter, RunConfig
    from harness.evaluate.methods import MethodImages
    from harness.evaluate.results import RunResult
    from harness.outputs.folders import OutputDir
    from harness.placement.select import Placement
    from harness.render.cache import Cache
    from harness.scene.spec import PathSpec, SceneSpec


@dataclass(frozen=True)
class PreparedRun:
    """A run ready to evaluate: its scene with the run's settings, checked."""

    spec: SceneSpec
    """The scene with the run's settings (spp as Mitsuba takes it) and nodes."""
    path: PathSpec
    """The run's path."""


def prepare_run(named: SceneSpec, path: str | None, *, face_resolution: int | str | None, spp: int | None,
                nodes_per_view: int, variant: str, out: Path | None, cache_root: Path | None,
                nodes: tuple[tuple[float, float, float], ...] | None = None, supersample: int = 1) -> PreparedRun:
    """``named`` with the run's settings (and ``nodes``, when given), every input checked before any work:
    folders, free space and memory (`harness.outputs.preflight`; ``"auto"`` faces fitted to it, each view drawing
    ``nodes_per_view`` nodes at ``supersample``), node centres and path eyes in free space."""
    from harness.outputs import preflight
    from harness.render.mitsuba import effective_settings, validate_nodes, validate_path
    from harness.render.plan import node_face_sizes

    spec = with_settings(named, face_resolution=face_resolution, spp=spp)
    if nodes is not None:
        spec = replace(spec, nodes=nodes)
    p = spec.path(path)
    spec = preflight.fit_memory(spec, [p], nodes_per_view=nodes_per_view, supersample=supersample)
    preflight.check(spec, [p], face_sizes=node_face_sizes(spec, [p], nodes_per_view=nodes_per_view,
                                                          supersample=supersample), out=out,
                    cache_root=cache_root, writes_renders=False)
    spec = effective_settings(spec, variant=variant)  # record and compare the samples actually taken
    validate_nodes(spec, variant=variant)
    validate_path(spec, p, variant=variant)
    return PreparedRun(spec=spec, path=p)


def evaluate_run(run: PreparedRun, config: RunConfig, *, variant: str, cache: Cache, scheduler: str | None = None,
                 scheduler_timeout: float | None = None, quiet: bool = False, out: OutputDir | None = None,
                 save_images: bool = False, methods: tuple[MethodImages, ...] = (),
                 show_strategies: bool = True, writers: tuple[FrameWriter, ...] = ()) -> RunResult:
    """`harness.evaluate.run.evaluate` of a prepared run, its renders first on ``scheduler`` (if any; reached
    within `harness.render.cluster.connect_timeout` of ``scheduler_timeout``). With an output folder ``out`` an
    earlier run's frame images there are removed, and with ``save_images`` every frame's images are written there.
    ``methods`` and ``show_strategies``: imported methods scored beside the strategies (``ibr-harness score``);
    ``writers``: further writers handed every frame (``check``'s frame collector)."""
    from harness.evaluate.run import evaluate
    from harness.outputs import images
    from harness.render import cluster

    every = [*writers, *([images.ImageWriter(out, config.strategies)] if save_images else [])]
    writer = images.AllWriters(every) if every else None
    cache = cluster.prefetch_run(scheduler, run.spec, run.path, noise_frames=config.noise_frames,
                                 nodes_per_view=config.nodes_drawn, variant=variant, supersample=config.options.supersample,
                                 cache=cache, quiet=quiet, scheduler_timeout=scheduler_timeout)
    result = evaluate(run.spec, run.path, config=config, variant=variant, cache=cache,
                      progress=False if quiet else None, images=writer, methods=methods,
                      show_strategies=show_strategies)
    if out is not None:
        for suffix in images.SUFFIXES:
            out.finish((images.FOLDER,), suffix)
    return result


def write_run(out: OutputDir, result: RunResult, *folder: str) -> Path:
    """A run's files in ``out`` (under ``folder``): metrics.json, frames.csv, report.html and report.md;
    returns report.html's path."""
    from harness.outputs.report import write_report
    from harness.outputs.store import frames_csv, to_document, write_json
    from ibr.atomic import write_text_atomic

    write_json(out.file(*folder, "metrics.json"), to_document(result))
    write_text_atomic(out.file(*folder, "frames.csv"), frames_csv(result))
    html, _ = write_report(result, out.file(*folder, "report.html").parent)
    return html


def write_renders(spec: SceneSpec, faces: Sequence[tuple[bool, ...]], sizes: Sequence[int], paths: Sequence[PathSpec],
                  *, variant: str, cache: Cache, out: OutputDir, quiet: bool) -> list[Path]:
    """Every node (its ``faces`` at its ``sizes`` px) and every frame of ``paths``, rendered or from the cache,
    written under ``out`` (``nodes/<k>.exr``, ``truth/<path>/<i>.exr``); returns the files of an earlier run removed."""
    from tqdm import tqdm

    from harness.render.mitsuba import render_node, render_truth, write_frame
    from ibr.node import write_node

    total = sum(sum(f) for f in faces) + sum(p.frames for p in paths)
    with tqdm(total=total, desc=f"render {spec.name}", unit="img", disable=True if quiet else None) as bar:
        for k, (f, s) in enumerate(zip(faces, sizes)):
            node = render_node(spec, k, faces=f, size=s, variant=variant, cache=cache, progress=bar.update)
            write_node(out.file("nodes", f"{k}.exr"), node)
        for p in paths:
            for i in range(p.frames):
                write_frame(out.file("truth", p.name, f"{i:04d}.exr"),
                            render_truth(spec, p.camera(i), variant=variant, cache=cache))
                bar.update(1)
    return out.finish(("nodes", "truth"), ".exr")


@dataclass(frozen=True)
class AutoNodes:
    """A scene's nodes placed for a path (``--nodes auto``)."""

    spec: SceneSpec
    """The scene with the placed nodes."""
    placement: Placement
    """The placement (its final selection holds the nodes)."""
    scene_file: Path
    """The scene TOML written with them (placed.toml)."""


def auto_nodes(spec: SceneSpec, path: PathSpec, *folder: str, variant: str, out: OutputDir) -> AutoNodes:
    """Nodes placed for ``path`` (`harness.placement.select.auto_place`), the scene with them written to
    ``out``'s placed.toml (under ``folder``)."""
    from harness.placement.scene_toml import write_placed
    from harness.placement.select import auto_place, describe_placement
    from harness.render.mitsuba import validate_path

    out.check()
    validate_path(spec, path, variant=variant)
    placement = auto_place(spec, path, variant=variant)
    selection, target = placement.final, out.file(*folder, "placed.toml")
    write_placed(spec, selection.centers, target, describe_placement(placement, selection, path))
    return AutoNodes(spec=replace(spec, nodes=selection.centers), placement=placement, scene_file=target)


def psnr_search(spec: SceneSpec, path: PathSpec, placement: Placement, target_db: float, *, config: RunConfig,
                variant: str, cache: Cache, quiet: bool, show: Callable):
    """`harness.placement.select.place_for_psnr` verified by `harness.evaluate.run.evaluate` runs; ``show``
    is called with each run's outcome."""
    from harness.evaluate.run import evaluate
    from harness.placement.select import place_for_psnr
    from harness.render.mitsuba import effective_settings

    spec = effective_settings(spec, variant=variant)

    def run(selection):
        return evaluate(replace(spec, nodes=selection.centers), path, config=config, variant=variant, cache=cache,
                        progress=False if quiet else None)

    return place_for_psnr(placement, target_db, run, progress=show)
