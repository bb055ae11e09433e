"""Synthesis against a plain lookup of the node at node-centre frames, by face resolution and supersampling.

At a frame whose eye is a node's centre no parallax is left: every pixel's ray leaves from the node centre,
so the node's cube map alone says what the pixel sees. Three images of such a frame are scored against its
ground truth, as ``ibr-harness run`` scores (PSNR, SSIM and FLIP on display images, `harness.score.metrics`):

- the plain lookup (`cube_lookup`): each view pixel centre's ray direction (`ibr.camera.Camera.pixel_directions`)
  to a face and sample position (`ibr.cubemap.direction_to_face`), the node's colour cube map sampled
  bilinearly within that face; no geometry, no mip levels. A face's border samples lie on the cube's edges
  (`ibr.cubemap`), so every direction a face owns lies inside its own sample grid and the 2 x 2 samples are
  always that face's: the clamp at the face edges only absorbs rounding, and no sample of a neighbouring face
  is ever read. With supersampling K, the same lookup of the K x K finer camera, box-averaged
  (`lookup_supersampled`: the lookup's own anti-aliasing, for comparison);
- the synthesis (`ibr.merge.Synthesizer`, the run's options with ``supersample`` K, the run's triangulation:
  `harness.render.meshes.cached_triangulate`, ``bottomup`` at 0.5 px): the node alone, which is the run's
  ``nearest_node`` reference row (`Synthesizer.render_frame`'s ``nearest``: ``mesh_layering`` with one node,
  gap fill on); and every strategy with the scene's nodes, as a run draws them (the best strategy and the mean
  over strategies are reported beside it);
- the truth's noise level: the truth against a second render with the seed + 1, as a run's noise floor
  (`harness.evaluate.run`) compares them.

The criterion it backs (`CRITERIA_TEXT`) is judged on the node alone (the synthesis of the same node the lookup
reads), and the same booleans are given for the best strategy with the scene's nodes. Every node is rendered at
each face size through the render cache (only the faces the frames can see: `ibr.cull.visible_faces`), so a
second run reads them back.

``python -m harness.measure.node_centre [SCENE] [--path paper] [--frames 0,230] [--sizes 256,512,1024,2048]
[--out DIR] [--cache-dir DIR] [--quick]`` writes ``node_centre.json`` and ``node_centre.md`` (atomically).
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import platform
import resource
import sys
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from harness.errors import UserError
from harness.evaluate.config import REFERENCE, REFERENCE_STRATEGY, RunConfig
from harness.evaluate.diagnostics import frame_magnification
from harness.machine import cpu_name, git_commit
from harness.render.cache import Cache
from harness.render.meshes import cached_triangulate
from harness.render.mitsuba import effective_settings, face_depth_bound, render_node, render_truth
from harness.render.variant import resolve_variant
from harness.scene.spec import SceneSpec, load_scene, with_settings
from harness.score import metrics
from harness.score.regions import discontinuities
from ibr.atomic import write_text_atomic
from ibr.camera import Camera
from ibr.cubemap import FACE_NAMES, direction_to_face
from ibr.cull import visible_faces
from ibr.gl import get_context, renderer_name
from ibr.merge import Synthesizer, box_mean
from ibr.navigate import nearest_nodes
from ibr.node import Node

FULL_SIZES = (256, 512, 1024, 2048)
"""Face resolutions of the full measurement, px."""
QUICK_SIZES = (64, 128)
"""Face resolutions of ``--quick``."""
QUICK_PATH = "short"
"""``--quick``'s path (the scene's first path where it has none of that name)."""
QUICK_FRAMES = (0, 5)
"""``--quick``'s frames: on the short path of stonehenge, node 0's centre and a frame 0.6 m off it."""
QUICK_SPP = 4
"""``--quick``'s samples per pixel, nodes and truth alike."""
SUPERSAMPLES = (1, 4)
"""The synthesis's supersampling factors K."""
MARGIN_DB = 0.5
"""The criterion's least margin of the synthesis over the lookup, dB, at every face size."""
NOISE_GAP_DB = 1.5
"""The criterion's largest shortfall of the synthesis under the truth's noise PSNR, dB (largest size, K = 4)."""
CENTRE_TOL = 1e-6
"""A frame is at a node's centre when its eye lies within this distance of it, relative to max(1, |centre|)."""
CRITERIA_TEXT = ("node-centre frames: synthesis at least 0.5 dB above the plain bilinear lookup of the same node at "
                 "every face resolution, and within 1.5 dB of the truth's noise level at the largest (2048 px) with "
                 "supersampling 4")
ERROR_PARTS = ("background", "edges", "interior")
"""The disjoint parts of a frame its squared error is split into: the truth sees sky (off the edges), within 1 px of
a silhouette, depth jump or crease of the truth (`harness.score.regions.discontinuities`, dilated as a run's
``edges``), and the rest of the geometry."""


# ---- the plain lookup ------------------------------------------------------------------------------------------

def cube_lookup(node: Node, camera: Camera) -> np.ndarray:
    """The node's colour cube map sampled bilinearly along each pixel centre's ray of ``camera``, float32 (H, W, 3).

    No geometry: the ray's direction alone picks the face and the sample position (`ibr.cubemap.direction_to_face`;
    a direction on a cube edge goes to the face `numpy.argmax` picks, the lower axis, whose border samples
    there equal the neighbour's up to render noise). The 2 x 2 samples are always the picked face's; positions are
    clamped into its grid, which only rounding can leave (its border samples lie on the cube's edges).

    Raises
    ------
    UserError
        If a ray falls on a face the node does not hold (rendered without it).
    """
    s = node.size
    if s < 2:
        raise UserError(f"the lookup needs faces of at least 2 px, got {s}")
    face, row, col = direction_to_face(camera.pixel_directions())
    missing = sorted({int(f) for f in np.unique(face) if not node.faces[int(f)]})
    if missing:
        raise UserError(f"the lookup reads face(s) {', '.join(FACE_NAMES[f] for f in missing)} the node was "
                        "rendered without; render them")
    y, x = row * (s - 1), col * (s - 1)
    i0 = np.clip(np.floor(y).astype(np.int64), 0, s - 2)
    j0 = np.clip(np.floor(x).astype(np.int64), 0, s - 2)
    ty = np.clip(y - i0, 0.0, 1.0)[..., None]
    tx = np.clip(x - j0, 0.0, 1.0)[..., None]
    c = node.color
    top = (1.0 - tx) * c[face, i0, j0] + tx * c[face, i0, j0 + 1]
    bottom = (1.0 - tx) * c[face, i0 + 1, j0] + tx * c[face, i0 + 1, j0 + 1]
    return ((1.0 - ty) * top + ty * bottom).astype(np.float32)


def lookup_supersampled(node: Node, camera: Camera, k: int) -> np.ndarray:
    """`cube_lookup` of the ``k`` x ``k`` finer camera, each block averaged (`ibr.merge.box_mean`); ``k`` 1: the
    lookup itself."""
    return cube_lookup(node, camera) if k == 1 else box_mean(cube_lookup(node, camera.supersampled(k)), k)


def lookup_faces(camera: Camera) -> tuple[bool, ...]:
    """The faces `cube_lookup` reads for ``camera`` (from any centre: directions alone), at supersampling up to 4."""
    face, _, _ = direction_to_face(camera.supersampled(max(SUPERSAMPLES)).pixel_directions())
    return tuple(bool(np.any(face == f)) for f in range(6))


# ---- scoring ---------------------------------------------------------------------------------------------------

def _scores(truth_display: np.ndarray, linear: np.ndarray, *, with_flip: bool = True) -> dict:
    """PSNR, SSIM and FLIP of a linear image against a display-referred truth, as a run scores them."""
    test = metrics.display_floats(linear)
    out = {"psnr": metrics.psnr(truth_display, test, data_range=1.0).value,
           "ssim": metrics.ssim(truth_display, test, data_range=1.0).value}
    out["flip"] = metrics.flip(truth_display, test)[0].value if with_flip else None
    return out


def _frame_parts(truth) -> dict[str, np.ndarray]:
    """`ERROR_PARTS` of a truth frame, bool (H, W) each, disjoint and covering it."""
    edges = ndimage.binary_dilation(discontinuities(truth.depth, truth.hit, truth.normal),
                                    structure=np.ones((3, 3), bool))
    return {"background": ~truth.hit & ~edges, "edges": edges, "interior": truth.hit & ~edges}


def _error_budget(truth_display: np.ndarray, linear: np.ndarray, parts: dict[str, np.ndarray]) -> dict:
    """Per part of `ERROR_PARTS`: its pixels' share of the frame, its share of the squared error and its own PSNR."""
    sq = np.mean((truth_display.astype(np.float64) - metrics.display_floats(linear).astype(np.float64)) ** 2, axis=-1)
    total = float(sq.sum())
    out = {}
    for name, m in parts.items():
        e = float(sq[m].sum())
        out[name] = {"pixels": float(m.mean()), "error_share": e / total if total > 0 else None,
                     "psnr": metrics.psnr_of_mse(e / m.sum(), data_range=1.0).value if m.any() else None}
    return out


def _noise(spec: SceneSpec, camera: Camera, *, variant: str, cache: Cache) -> dict:
    """The truth against its second seed's render (a run's noise floor), both display-referred."""
    a = metrics.display_floats(render_truth(spec, camera, variant=variant, cache=cache).color)
    b = metrics.display_floats(render_truth(spec, camera, variant=variant, cache=cache,
                                            seed=spec.render.seed + 1).color)
    return {"psnr": metrics.psnr(a, b, data_range=1.0).value, "ssim": metrics.ssim(a, b, data_range=1.0).value,
            "flip": metrics.flip(a, b)[0].value, "seeds": [spec.render.seed, spec.render.seed + 1]}


# ---- the measurement -------------------------------------------------------------------------------------------

def _needed_faces(spec: SceneSpec, cameras: list[Camera], centre_nodes: list[int], *, variant: str) -> list[tuple]:
    """Per node, the faces some frame may draw (`ibr.cull.visible_faces`, as a run's plan), and for each frame's own
    node the faces its lookup reads."""
    out = []
    for k, c in enumerate(spec.nodes):
        bound = face_depth_bound(spec, k, variant=variant)
        seen = np.zeros(6, bool)
        for cam, own in zip(cameras, centre_nodes):
            seen |= visible_faces(c, bound, cam)
            if own == k:
                seen |= np.asarray(lookup_faces(cam))
        out.append(tuple(bool(f) for f in seen))
    return out


def _best(per_strategy: dict[str, dict]) -> tuple[str, dict]:
    """The strategy of highest PSNR (None ranks last)."""
    return max(per_strategy.items(), key=lambda kv: -math.inf if kv[1]["psnr"] is None else kv[1]["psnr"])


def _margin(a, b):
    return None if a is None or b is None else a - b


def _log(quiet: bool, msg: str) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def _frame_records(spec: SceneSpec, frames, cams, own, dist, at_centre, *, variant: str, cache: Cache,
                   quiet: bool) -> tuple[list, list, list[dict]]:
    """Per frame: its truth's display image, its error parts (`_frame_parts`) and its record (pose, node, noise)."""
    centres = np.asarray(spec.nodes, dtype=np.float64).reshape(-1, 3)
    displays, parts, records = [], [], []
    for f, cam, k, d, c in zip(frames, cams, own, dist, at_centre):
        _log(quiet, f"frame {f}: nearest node {k} at {d:.3g} (node centre: {c}); truth and noise floor")
        truth = render_truth(spec, cam, variant=variant, cache=cache)
        displays.append(metrics.display_floats(truth.color))
        parts.append(_frame_parts(truth))
        records.append({"frame": f, "eye": list(cam.eye), "forward": list(cam.forward), "node": k,
                        "node_centre": list(map(float, centres[k])), "distance": d, "at_node_centre": c,
                        "lookup_faces": [FACE_NAMES[i] for i, x in enumerate(lookup_faces(cam)) if x],
                        "noise": _noise(spec, cam, variant=variant, cache=cache), "sizes": []})
    return displays, parts, records


def _lookup_rows(s: int, nodes, cams, own, displays, parts) -> list[dict]:
    """Per frame at face size ``s``: the plain lookup of its node at each supersampling, scored."""
    rows = [{"size": s, "magnification": frame_magnification(cam, s), "lookup": {}, "synthesis": {},
             "error_budget": {}} for cam in cams]
    for i, (cam, k) in enumerate(zip(cams, own)):
        for K in SUPERSAMPLES:
            image = lookup_supersampled(nodes[k], cam, K)
            rows[i]["lookup"][str(K)] = _scores(displays[i], image)
            if K == 1:
                rows[i]["error_budget"]["lookup"] = _error_budget(displays[i], image, parts[i])
    return rows


def _synthesis_rows(rows: list[dict], nodes, meshes, cams, displays, parts, *, config: RunConfig, s: int,
                    quiet: bool) -> None:
    """Each row's synthesis at each supersampling: the node alone, every strategy, the best."""
    strategies = tuple(config.strategies)
    for K in SUPERSAMPLES:
        _log(quiet, f"faces {s} px: synthesis, supersample {K}")
        options = dataclasses.replace(config.options, supersample=K)
        with Synthesizer(get_context(), nodes, meshes, options=options) as syn:
            for i, cam in enumerate(cams):
                fv = syn.render_frame(cam, strategies, nearest=REFERENCE_STRATEGY)
                per = {name: _scores(displays[i], v.color) for name, v in zip(strategies, fv.views)}
                alone = _scores(displays[i], fv.nearest.color)
                best_name, best = _best(per)
                psnrs = [v["psnr"] for v in per.values() if v["psnr"] is not None]
                rows[i]["synthesis"][str(K)] = {
                    "node_alone": {**alone, "node": int(fv.nearest.nodes[0])},
                    "strategies": per, "best_strategy": best_name, "best": best,
                    "mean_psnr_over_strategies": float(np.mean(psnrs)) if psnrs else None}
                rows[i]["error_budget"][f"node_alone_k{K}"] = _error_budget(displays[i], fv.nearest.color, parts[i])


def _add_margins(row: dict, noise_psnr: float | None) -> None:
    """A row's margins: the node alone and the best strategy over the lookup, and the noise level's gap."""
    lk, syn = row["lookup"]["1"]["psnr"], row["synthesis"]
    alone = {str(K): syn[str(K)]["node_alone"]["psnr"] for K in SUPERSAMPLES}
    row["margin_db"] = {K: _margin(v, lk) for K, v in alone.items()}
    row["margin_best_db"] = {str(K): _margin(syn[str(K)]["best"]["psnr"], lk) for K in SUPERSAMPLES}
    row["margin_vs_supersampled_lookup_db"] = {K: _margin(v, row["lookup"][K]["psnr"]) for K, v in alone.items()}
    row["noise_gap_db"] = {K: _margin(noise_psnr, v) for K, v in alone.items()}


def _measure_size(spec: SceneSpec, s: int, faces, cams, own, displays, parts, records: list[dict], *,
                  config: RunConfig, variant: str, cache: Cache, quiet: bool) -> dict:
    """Every frame at face size ``s`` (its rows appended to ``records``); returns the size's timings."""
    ts = time.perf_counter()
    _log(quiet, f"faces {s} px: nodes ({', '.join(str(sum(f)) for f in faces)} faces)")
    nodes = [render_node(spec, k, faces=faces[k], size=s, variant=variant, cache=cache)
             for k in range(len(spec.nodes))]
    tr = time.perf_counter()
    meshes = [cached_triangulate(n, method=config.method, max_error=config.max_error, cache=cache) for n in nodes]
    tm = time.perf_counter()
    rows = _lookup_rows(s, nodes, cams, own, displays, parts)
    _synthesis_rows(rows, nodes, meshes, cams, displays, parts, config=config, s=s, quiet=quiet)
    for i, row in enumerate(rows):
        _add_margins(row, records[i]["noise"]["psnr"])
        records[i]["sizes"].append(row)
    return {"size": s, "nodes_s": tr - ts, "triangulate_s": tm - tr, "synthesis_and_scoring_s":
            time.perf_counter() - tm, "triangles": [m.num_triangles for m in meshes]}


def measure_node_centres(spec: SceneSpec, path_name: str | None, frames, sizes, *, variant: str, cache: Cache,
                         config: RunConfig = RunConfig(), quiet: bool = False) -> dict:
    """The node-centre measurement's document (what ``node_centre.json`` holds; the module docstring says what).

    Parameters
    ----------
    spec : SceneSpec
        The scene (its ``spp`` and seed as rendered; ``max_face_resolution`` is raised to the largest size).
    path_name : str or None
        The path (None: the scene's first).
    frames, sizes : sequences of int
        Frames of the path, and face resolutions (px, each >= 2).
    variant : str
        Mitsuba variant.
    cache : Cache
        Render cache (nodes, truth frames, meshes).
    config : RunConfig
        The strategies, triangulation and merge options (``supersample`` is set per K).
    quiet : bool
        No progress lines on stderr.
    """
    t0, c0 = time.perf_counter(), _cpu_seconds()
    sizes = tuple(int(s) for s in sizes)
    if not sizes or min(sizes) < 2:
        raise UserError(f"face sizes must be integers >= 2, got {list(sizes)}")
    spec = with_settings(spec, max_face_resolution=max(spec.render.max_face_resolution, *sizes))
    path = spec.path(path_name)
    frames = tuple(int(f) for f in frames)
    cams = [path.camera(f) for f in frames]
    centres = np.asarray(spec.nodes, dtype=np.float64).reshape(-1, 3)
    own = [int(nearest_nodes(centres, c.eye, 1)[0]) for c in cams]
    dist = [float(np.linalg.norm(np.asarray(c.eye) - centres[k])) for c, k in zip(cams, own)]
    at_centre = [d <= CENTRE_TOL * max(1.0, float(np.linalg.norm(centres[k]))) for d, k in zip(dist, own)]
    faces = _needed_faces(spec, cams, own, variant=variant)
    displays, parts, records = _frame_records(spec, frames, cams, own, dist, at_centre, variant=variant, cache=cache,
                                              quiet=quiet)
    timings = [_measure_size(spec, s, faces, cams, own, displays, parts, records, config=config, variant=variant,
                             cache=cache, quiet=quiet) for s in sizes]
    return {"scene": spec.name, "path": path.name, "criterion": CRITERIA_TEXT,
            "synthesis_judged": f"{REFERENCE} (the frame's node alone: {REFERENCE_STRATEGY} with one node, gap fill "
                                "on); best strategy with the scene's nodes reported beside it",
            "lookup": "bilinear within the face the pixel-centre ray's direction picks, no mip levels; face edges "
                      "clamp (only rounding reaches them: border samples lie on the cube's edges)",
            "frames": records, "criteria": _criteria(records, sizes),
            "settings": _settings(spec, path, sizes, faces, config, variant),
            "machine": {"cpu": cpu_name(), "cores": os.cpu_count(), "gl_renderer": renderer_name(),
                        "variant": variant, "python": platform.python_version(), "platform": platform.platform()},
            "timing": {"wall_s": time.perf_counter() - t0, "cpu_s": _cpu_seconds() - c0, "per_size": timings},
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "git_commit": git_commit()}


def _criteria(records: list[dict], sizes: tuple[int, ...]) -> dict:
    """The criterion's booleans per node-centre frame, on the node alone and on the best strategy, and overall."""
    largest = max(sizes)
    out = {"margin_db": MARGIN_DB, "noise_gap_db": NOISE_GAP_DB, "noise_size": largest, "noise_supersample": 4,
           "noise_rule": "synthesis PSNR >= noise PSNR - 1.5 dB (above the noise level passes)", "frames": []}
    for judged, margin_key in (("node_alone", "margin_db"), ("best", "margin_best_db")):
        verdicts = []
        for r in records:
            if not r["at_node_centre"]:
                continue
            rows = {row["size"]: row for row in r["sizes"]}

            def all_margins(K):
                ms = [rows[s][margin_key][str(K)] for s in sizes]
                return all(m is not None and m >= MARGIN_DB for m in ms), min((m for m in ms if m is not None),
                                                                                default=None)
            ok1, min1 = all_margins(1)
            ok4, min4 = all_margins(4)
            syn = rows[largest]["synthesis"]["4"][judged]["psnr"]
            noise = r["noise"]["psnr"]
            gap = _margin(noise, syn)
            verdicts.append({"frame": r["frame"], "margin_k1_every_size": ok1, "min_margin_k1_db": min1,
                             "margin_k4_every_size": ok4, "min_margin_k4_db": min4,
                             "within_noise_at_largest_k4": gap is not None and gap <= NOISE_GAP_DB,
                             "noise_gap_at_largest_k4_db": gap})
        out[judged] = {"frames": verdicts,
                       "met": bool(verdicts) and all(v["margin_k1_every_size"] and v["within_noise_at_largest_k4"]
                                                     for v in verdicts),
                       "met_k4_margins_too": bool(verdicts) and all(v["margin_k4_every_size"] for v in verdicts)}
    out["frames"] = [r["frame"] for r in records if r["at_node_centre"]]
    out["skipped_frames"] = [{"frame": r["frame"], "distance": r["distance"]} for r in records
                             if not r["at_node_centre"]]
    out["met"] = out["node_alone"]["met"]
    return out


def _settings(spec: SceneSpec, path, sizes, faces, config: RunConfig, variant: str) -> dict:
    r = effective_settings(spec, variant=variant).render
    return {"sizes": list(sizes), "supersamples": list(SUPERSAMPLES), "resolution": list(path.resolution),
            "fov": path.fov, "spp": r.spp, "integrator": r.integrator, "seed": r.seed,
            "faces": [[FACE_NAMES[i] for i, x in enumerate(f) if x] for f in faces],
            "strategies": list(config.strategies), "method": config.method, "max_error": config.max_error,
            "nodes_per_view": config.options.nodes_per_view, "node_centre_tolerance": CENTRE_TOL}


def _cpu_seconds() -> float:
    """User + sys seconds of this process (Mitsuba's and llvmpipe's threads included) and its finished children."""
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


# ---- outputs ---------------------------------------------------------------------------------------------------

def _f(v, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def node_centre_markdown(doc: dict) -> str:
    """The short table of ``node_centre.md``."""
    lines = [f"# Node-centre frames: {doc['scene']} / {doc['path']}", "",
             f"Criterion: {doc['criterion']}.", f"Synthesis judged: {doc['synthesis_judged']}.",
             f"Lookup: {doc['lookup']}.", "",
             "| frame | node (dist) | face px | mag | lookup | lookup K4 | alone K1 | margin K1 | alone K4 | margin K4 "
             "| best K1 | best K4 | noise | noise - alone K4 |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["frames"]:
        for row in r["sizes"]:
            syn = row["synthesis"]
            lines.append(
                f"| {r['frame']} | {r['node']} ({r['distance']:.2g}) | {row['size']} | {row['magnification']:.2f} "
                f"| {_f(row['lookup']['1']['psnr'])} | {_f(row['lookup']['4']['psnr'])} "
                f"| {_f(syn['1']['node_alone']['psnr'])} | {_f(row['margin_db']['1'])} "
                f"| {_f(syn['4']['node_alone']['psnr'])} | {_f(row['margin_db']['4'])} "
                f"| {_f(syn['1']['best']['psnr'])} {syn['1']['best_strategy']} "
                f"| {_f(syn['4']['best']['psnr'])} {syn['4']['best_strategy']} "
                f"| {_f(r['noise']['psnr'])} | {_f(row['noise_gap_db']['4'])} |")
    c = doc["criteria"]
    lines += ["", "PSNR in dB on display images against the truth; margins: synthesis - lookup (K = 1 lookup); "
              "noise: truth against its seed + 1 render.", "",
              "Where the error is (node alone against the K = 1 lookup): each part's PSNR, and its share of the "
              "squared error (edges: within 1 px of a silhouette, depth jump or crease of the truth).", "",
              "| frame | face px | edges px | edges: lookup / K1 / K4 | edges' error share K1 "
              "| interior: lookup / K1 / K4 | background: lookup / K1 / K4 |", "|---|---|---|---|---|---|---|"]
    for r in doc["frames"]:
        for row in r["sizes"]:
            b = row["error_budget"]
            parts = [b["lookup"], b["node_alone_k1"], b["node_alone_k4"]]
            cell = {p: " / ".join(_f(x[p]["psnr"]) for x in parts) for p in ERROR_PARTS}
            lines.append(f"| {r['frame']} | {row['size']} | {b['lookup']['edges']['pixels']:.3f} | {cell['edges']} "
                         f"| {_f(b['node_alone_k1']['edges']['error_share'])} | {cell['interior']} "
                         f"| {cell['background']} |")
    lines += ["", "(- : no error at all there, PSNR undefined.)", ""]
    for judged in ("node_alone", "best"):
        for v in c[judged]["frames"]:
            lines.append(f"- {judged}, frame {v['frame']}: margin >= {c['margin_db']} dB at every size K1 "
                         f"{v['margin_k1_every_size']} (min {_f(v['min_margin_k1_db'])}), "
                         f"K4 {v['margin_k4_every_size']} "
                         f"(min {_f(v['min_margin_k4_db'])}); within {c['noise_gap_db']} dB of the noise at "
                         f"{c['noise_size']} px K4 {v['within_noise_at_largest_k4']} "
                         f"(gap {_f(v['noise_gap_at_largest_k4_db'])})")
    lines += ["", f"Criterion met (node alone): {c['met']}; best strategy: {c['best']['met']}.",
              f"Wall {doc['timing']['wall_s']:.0f} s, CPU {doc['timing']['cpu_s']:.0f} s on {doc['machine']['cpu']} "
              f"({doc['machine']['cores']} cores), {doc['machine']['gl_renderer']}, {doc['machine']['variant']}.", ""]
    return "\n".join(lines)


def write_node_centre(doc: dict, out: Path) -> tuple[Path, Path]:
    """``node_centre.json`` and ``node_centre.md`` into ``out``, each atomically."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    j, m = out / "node_centre.json", out / "node_centre.md"
    write_text_atomic(j, json.dumps(doc, indent=1, allow_nan=False) + "\n")
    write_text_atomic(m, node_centre_markdown(doc))
    return j, m


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers separated by commas, got {text!r}") from None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m harness.measure.node_centre", description=__doc__.splitlines()[0])
    p.add_argument("scene", nargs="?", default="stonehenge", help="built-in scene name or scene TOML (stonehenge)")
    p.add_argument("--path", default=None, help="path name (default: paper; short with --quick)")
    p.add_argument("--frames", type=_int_list, default=None, help="frames, comma-separated (default 0,230)")
    p.add_argument("--sizes", type=_int_list, default=None, help="face sizes, px (default 256,512,1024,2048)")
    p.add_argument("--spp", type=int, default=None,
                   help=f"samples per pixel (default the scene's; --quick {QUICK_SPP})")
    p.add_argument("--out", type=Path, default=None, help="output folder (default reports/<scene>/node_centre)")
    p.add_argument("--cache-dir", type=Path, default=None, help="render cache folder (default the user's)")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default: the harness's pick)")
    p.add_argument("--quick", action="store_true", help=f"faces {','.join(map(str, QUICK_SIZES))}, the {QUICK_PATH} "
                   f"path's frames {','.join(map(str, QUICK_FRAMES))}, spp {QUICK_SPP}: well under a minute")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    return p


def _main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        spec = load_scene(args.scene)
        names = [p.name for p in spec.paths]
        if args.quick:
            path = args.path or (QUICK_PATH if QUICK_PATH in names else None)
            frames, sizes, spp = args.frames or QUICK_FRAMES, args.sizes or QUICK_SIZES, args.spp or QUICK_SPP
        else:
            path = args.path or ("paper" if "paper" in names else None)
            frames, sizes, spp = args.frames or (0, 230), args.sizes or FULL_SIZES, args.spp
        spec = with_settings(spec, spp=spp)
        variant = resolve_variant(args.variant)
        cache = Cache.default(args.cache_dir)
        doc = measure_node_centres(spec, path, frames, sizes, variant=variant, cache=cache, quiet=args.quiet)
        out = args.out or Path("reports") / spec.name / "node_centre"
        j, m = write_node_centre(doc, out)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(node_centre_markdown(doc))
    print(f"wrote {j} and {m}")
    return 0


if __name__ == "__main__":
    sys.exit(_main())
