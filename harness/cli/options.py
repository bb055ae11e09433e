"""The options several commands share, and what a command does with them first."""
from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING

import mitsuba as mi

from harness import jobs
from harness.errors import UserError
from harness.evaluate.config import (DEFAULT_QUALITY, ERROR_SPACES, QUALITIES, REFERENCE, WORKERS_PER_CORE,
                                     FrameWriter, Quality, RunConfig)
from harness.outputs import preflight
from harness.outputs.folders import OutputDir, check_folder
from harness.outputs.gate import Tolerances
from harness.placement.scene_toml import load_for_placement
from harness.placement.select import AUTO_MAX_NODES, AUTO_MAX_TEARS
from harness.render.cache import Cache
from harness.render.cluster import CONNECT_TIMEOUT_S, LOCAL, SCHEDULER_ENV, SCHEDULER_TIMEOUT_ENV, connect_timeout
from harness.render.mitsuba import needed_faces, skipped_names, validate_nodes, validate_path
from harness.render.plan import node_face_sizes
from harness.render.variant import resolve_variant
from harness.scene.spec import PathSpec, SceneSpec, load_scene
from ibr.options import SUPERSAMPLE_FACTORS, MergeOptions
from ibr.probe import probe
from ibr.strategies import load_plugin
from ibr.triangulation import METHODS

if TYPE_CHECKING:  # annotations only: the heavy modules load when a command runs
    from harness.evaluate.methods import MethodImages
    from harness.evaluate.results import RunResult

MITSUBA_LOG = ("Error", "Warn", "Info", "Debug")
"""Mitsuba's log level by ``-v`` count: errors only by default (its warnings, such as the sampler rounding
spp up, would interleave with the progress bars), warnings with -v, and so on."""


def add_common(p: argparse.ArgumentParser) -> None:
    """``--variant``, ``--cache-dir`` and ``--no-cache``: the options of every command that renders."""
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant (default: cuda_ad_rgb where a GPU renders it, else llvm_ad_rgb if it works "
                        "here, else scalar_rgb)")
    p.add_argument("--cache-dir", type=Path, default=None,
                   help="render cache folder (default: $IBR_HARNESS_CACHE, else $XDG_CACHE_HOME/ibr-harness, "
                        "else ~/.cache/ibr-harness)")
    p.add_argument("--no-cache", action="store_true", help="render everything, store nothing")


def add_scheduler(p: argparse.ArgumentParser) -> None:
    """``--scheduler`` and ``--scheduler-timeout``: where the command's renders run (`harness.render.cluster`)."""
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help=f"render on this Dask scheduler (tcp://host:8786; '{LOCAL}': a local cluster on this "
                        f"machine); default ${SCHEDULER_ENV}, else in this process")
    p.add_argument("--scheduler-timeout", default=None, metavar="SECONDS",
                   help=f"give up on --scheduler when it has not answered as a Dask scheduler within this many "
                        f"seconds (exit 2); default ${SCHEDULER_TIMEOUT_ENV}, else {CONNECT_TIMEOUT_S:g}")


def add_plugins(p: argparse.ArgumentParser) -> None:
    """``--plugin FILE.py`` (repeatable): strategies of one's own (`ibr.strategies.load_plugin`)."""
    p.add_argument("--plugin", action="append", type=Path, default=[], metavar="FILE.py",
                   help="a Python file that registers merge strategies (ibr.register_strategy); they join "
                        "--strategies and the report like the built-ins (repeatable; examples/strategies/)")


def add_nodes_auto(p: argparse.ArgumentParser) -> None:
    """``--nodes auto``: nodes placed for the path instead of the scene's own."""
    p.add_argument("--nodes", choices=("auto",), default=None,
                   help=f"auto: place the nodes for --path (default the first path) instead of the scene's own: the "
                        f"fewest predicted to keep tears under {100 * AUTO_MAX_TEARS:g}%%, at most {AUTO_MAX_NODES} (as "
                        f"`place --max-tears {AUTO_MAX_TEARS:g} --max-nodes {AUTO_MAX_NODES}`); writes placed.toml to the "
                        "output folder")


def add_tolerances(p: argparse.ArgumentParser) -> None:
    """One ``--tolerance-*`` option per `harness.outputs.gate.Tolerances` field, default and help from the field;
    and ``--same-platform``."""
    for f in fields(Tolerances):  # None where not given: a baseline's own tolerances then win over the default
        p.add_argument(f.metadata["option"], dest=f"tolerance_{f.name}", type=float, default=None,
                       metavar="X", help=f"{f.metadata['help']} (default: the baseline's, else {f.default:g})")
    p.add_argument("--same-platform", action="store_true",
                   help="refuse (exit 2) a baseline with no numbers of this platform (Mitsuba variant, GL renderer, "
                        "CPU) instead of comparing its numbers with the tolerances")


def given_tolerances(args: argparse.Namespace) -> dict[str, float]:
    """The ``--tolerance-*`` options given (`add_tolerances`), by `Tolerances` field, each checked."""
    given = {f.name: v for f in fields(Tolerances) if (v := getattr(args, f"tolerance_{f.name}")) is not None}
    Tolerances(**given)  # UserError naming a negative or non-finite one
    return given


def tolerances(args: argparse.Namespace) -> Tolerances:
    """The `Tolerances` of parsed ``--tolerance-*`` options (`add_tolerances`); a missing one takes its default."""
    return Tolerances(**given_tolerances(args))


def add_evaluation(p: argparse.ArgumentParser) -> None:
    """The options of an evaluation; their defaults are `harness.evaluate.config.RunConfig`'s own."""
    default = {f.name: f.default for f in fields(RunConfig)}
    p.add_argument("--path", default=None, help="camera path (default: the scene's first)")
    p.add_argument("--strategies", default=None,
                   help=f"comma-separated strategies, of {', '.join(default['strategies'])} (default: all of them)")
    p.add_argument("--method", default=default["method"],
                   help=f"triangulation method: {', '.join(METHODS)} (default %(default)s, a quadtree; the paper's "
                        "is topdown, adaptive Delaunay; collapse: edge collapse, the fewest triangles)")
    p.add_argument("--max-error", type=float, default=default["max_error"],
                   help="triangulation error bound, pixels of --error-space (default %(default)s)")
    p.add_argument("--error-space", choices=ERROR_SPACES, default=default["error_space"],
                   help="where --max-error's pixels are: node (the node centre's face pixels) or path (the "
                        "path's view pixels, turned into a bound per node) (default %(default)s)")
    p.add_argument("--face-resolution", type=face_size_arg, default=None, metavar="PX|auto",
                   help="override the scene's cube face size; auto: per node, as fine as the views it serves need "
                        "(at most the scene's max_face_resolution)")
    p.add_argument("--spp", type=int, default=None, help="override the scene's samples per pixel")
    p.add_argument("--supersample", default=None, metavar="K",
                   help="synthesize each view at K x K its resolution and box-average it (anti-aliased "
                        "silhouettes, as the truth's box filter does; more synthesis time): "
                        f"{', '.join(map(str, SUPERSAMPLE_FACTORS))} (default: --quality's, "
                        f"{default['options'].supersample} for {DEFAULT_QUALITY})")
    p.add_argument("--workers", type=int, default=default["workers"],
                   help=f"scoring processes (default %(default)s; 0 scores in-process; at most {WORKERS_PER_CORE} per core)")
    p.add_argument("--equivalence-db", type=float, default=default["equivalence_db"],
                   help="paired PSNR differences within this many dB read 'tied in practice' (default %(default)s)")
    p.add_argument("--save-images", action="store_true",
                   help="also write every frame's truth, syntheses, error and region maps (PNG and EXR) under "
                        "<out>/images/")
    add_plugins(p)
    add_common(p)
    add_scheduler(p)


def add_quality(p: argparse.ArgumentParser) -> None:
    """``--quality PRESET`` (`harness.evaluate.config.QUALITIES`): settings that trade run time for accuracy."""
    described = "; ".join(f"{name}: {_quality_text(q)}" for name, q in QUALITIES.items())
    p.add_argument("--quality", default=DEFAULT_QUALITY, metavar="PRESET",
                   help=f"{' | '.join(QUALITIES)} ({described}); an option given beside it wins (default %(default)s, "
                        "the paper's comparison)")


def _quality_text(q: Quality) -> str:
    faces = "the scene's faces" if q.face_resolution is None else f"--face-resolution {q.face_resolution}"
    nodes = "its nodes" if q.nodes is None else f"--nodes {q.nodes}"
    return f"{faces}, {nodes}, --supersample {q.supersample}"


def quality_name(args: argparse.Namespace) -> str:
    """The ``--quality`` preset's name (`DEFAULT_QUALITY` for a command without it); UserError naming the presets
    for another name."""
    name = getattr(args, "quality", DEFAULT_QUALITY)
    if name not in QUALITIES:
        raise UserError(f"--quality must be one of {', '.join(QUALITIES)}, got {name!r}")
    return name


def quality(args: argparse.Namespace) -> Quality:
    """The ``--quality`` preset (`quality_name`)."""
    return QUALITIES[quality_name(args)]


def _apply_quality(args: argparse.Namespace) -> None:
    """The ``--quality`` preset's settings, for the options of it this command has and the user did not give."""
    preset = quality(args)
    for f in fields(Quality):
        if f.name in vars(args) and getattr(args, f.name) is None:
            setattr(args, f.name, getattr(preset, f.name))


def face_size_arg(text: str) -> int | str:
    """``--face-resolution``: a number of pixels as an int, else the text, which `with_settings` checks."""
    try:
        return int(text)
    except ValueError:
        return text


def requested_strategies(option: str | None) -> tuple[str, ...] | None:
    """The strategies a comma-separated ``--strategies`` names (None: the option was not given)."""
    return tuple(s.strip() for s in option.split(",") if s.strip()) if option else None


def supersample(option) -> int:
    """``--supersample``'s K; UserError unless it is one of `ibr.options.SUPERSAMPLE_FACTORS` (checked here, not by
    argparse, whose errors print the usage too)."""
    if str(option).strip() not in {str(k) for k in SUPERSAMPLE_FACTORS}:
        raise UserError(f"--supersample must be one of {', '.join(map(str, SUPERSAMPLE_FACTORS))}, got {option!r}")
    return int(option)


def run_config(args: argparse.Namespace) -> RunConfig:
    """The `RunConfig` of the evaluation options a command has (`add_evaluation`; ``place`` has only
    ``--strategies``); the others keep RunConfig's defaults."""
    given = {f.name: getattr(args, f.name) for f in fields(RunConfig)
             if f.name != "strategies" and f.name in vars(args)}
    if "supersample" in vars(args):
        k = MergeOptions().supersample if args.supersample is None else supersample(args.supersample)
        given["options"] = MergeOptions(supersample=k)
    strategies = requested_strategies(args.strategies)
    return RunConfig(**given, **({} if strategies is None else {"strategies": strategies}))


def start(args: argparse.Namespace) -> None:
    """What every command does first: Mitsuba's log level from ``-v``, ``--scheduler-timeout`` resolved and
    checked (`harness.render.cluster.connect_timeout`), and every ``--plugin`` file imported and its strategies
    probed (`ibr.probe.probe`), so they are registered, and sound, before any option is checked; the ``--quality``
    preset's settings filled in where their options were not given."""
    mi.set_log_level(getattr(mi.LogLevel, MITSUBA_LOG[min(args.verbose, len(MITSUBA_LOG) - 1)]))
    _apply_quality(args)
    if "scheduler_timeout" in vars(args):
        args.scheduler_timeout = connect_timeout(args.scheduler_timeout)
    for path in getattr(args, "plugin", ()):
        load_plugin(path, reserved=(REFERENCE,), probe=probe)  # its functions and GLSL fail now, not mid-run


def cache(args: argparse.Namespace) -> Cache:
    """The render cache of ``--cache-dir`` and ``--no-cache``."""
    return Cache.default(args.cache_dir, enabled=not args.no_cache)


def checked_cache(args: argparse.Namespace, out: Path) -> Cache:
    """`check_folder` on ``out`` (``--out``) and the cache folder, before any work; returns the cache."""
    check_folder(out, "--out")
    c = cache(args)
    if c.root is not None:
        check_folder(c.root, "--cache-dir")
    return c


def scene(args: argparse.Namespace) -> SceneSpec:
    """The scene ``args.scene``; with ``--nodes auto`` it may have no nodes of its own."""
    return load_for_placement(args.scene) if args.nodes == "auto" else load_scene(args.scene)


def nodes_as_asked(args: argparse.Namespace, spec: SceneSpec, path: PathSpec, out: OutputDir) -> SceneSpec:
    """``spec`` itself, or with ``--nodes auto`` with nodes placed for ``path`` (placed.toml written to ``out``),
    said in one line."""
    if args.nodes != "auto":
        return spec
    auto = jobs.auto_nodes(spec, path, variant=resolve_variant(args.variant), out=out)
    selection = auto.placement.final
    print(f"placed {len(selection.centers)} node(s) for path {path.name!r}: predicted tears "
          f"{selection.tears:.2%}; scene with these nodes: {auto.scene_file}")
    return auto.spec


@dataclass(frozen=True)
class NodeRenders:
    """What `render` and `export` render of a scene's nodes, every input checked."""

    spec: SceneSpec
    """The scene, its ``max_face_resolution`` lowered where memory asks (`harness.outputs.preflight.fit_memory`)."""
    sizes: tuple[int, ...]
    """Each node's face size (`harness.render.plan.node_face_sizes`)."""
    faces: list[tuple[bool, ...]]
    """Per node, the faces to render (all six where no one path decides)."""
    variant: str
    """The Mitsuba variant."""


def node_renders(args: argparse.Namespace, spec: SceneSpec, paths: list[PathSpec], out: OutputDir, cache: Cache, *,
                 seen_by: PathSpec | None) -> NodeRenders:
    """The nodes of ``spec`` sized for ``paths``, with the faces ``seen_by`` needs (None: every face), checked
    (memory, disk, node centres, paths) before anything is written; skipped faces said one line per node."""
    per_view = RunConfig().nodes_drawn  # "auto" faces: sized for the views a default run draws, at --quality's K
    k = quality(args).supersample
    spec = preflight.fit_memory(spec, paths, nodes_per_view=per_view, supersample=k)
    sizes = node_face_sizes(spec, paths, nodes_per_view=per_view, supersample=k)
    preflight.check(spec, paths, face_sizes=sizes, out=out.root, cache_root=cache.root, writes_renders=True)
    variant = resolve_variant(args.variant)
    validate_nodes(spec, variant=variant)
    for path in paths:
        validate_path(spec, path, variant=variant)
    faces = needed_faces(spec, seen_by, variant=variant) if seen_by else [(True,) * 6] * len(spec.nodes)
    for k, f in enumerate(faces):
        if not all(f):
            print(f"node {k}: skipped faces {skipped_names(f)} (not seen by path {seen_by.name!r})")
    return NodeRenders(spec=spec, sizes=sizes, faces=faces, variant=variant)


def evaluate_as_asked(args: argparse.Namespace, named: SceneSpec, out: OutputDir | None, *,
                      methods: Callable[[jobs.PreparedRun], tuple[MethodImages, ...]] | None = None,
                      show_strategies: bool = True,
                      writers: tuple[FrameWriter, ...] = ()) -> tuple[jobs.PreparedRun, RunResult]:
    """What the evaluation options ask for of ``named`` (the loaded ``args.scene``), checked before any work
    (``out``, the output folder, with the cache folder); with ``--save-images`` the frames' images go to ``out``.
    ``methods`` finds the imported methods' images of the prepared run (``score``), checked before any work too;
    ``writers`` are handed every frame besides ``--save-images``' (``check``'s frame collector)."""
    config = run_config(args)
    c = cache(args)
    variant = resolve_variant(args.variant)
    prepared = jobs.prepare_run(named, args.path, face_resolution=args.face_resolution, spp=args.spp,
                                nodes_per_view=config.nodes_drawn, variant=variant,
                                supersample=config.options.supersample,
                                out=None if out is None else out.root, cache_root=c.root)
    imported = () if methods is None else methods(prepared)
    result = jobs.evaluate_run(prepared, config, variant=variant, cache=c, scheduler=args.scheduler,
                               scheduler_timeout=args.scheduler_timeout, quiet=args.quiet, out=out,
                               save_images=args.save_images, methods=imported, show_strategies=show_strategies,
                               writers=writers)
    return prepared, result
