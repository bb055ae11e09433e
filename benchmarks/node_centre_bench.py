"""Node-centre frames: the synthesis against a plain bilinear lookup of the node's own cube map.

At a node centre a view sees exactly what the node saw, so the synthesis should do as well as
reading the node's image in each pixel's direction. For each frame asked for, this script

- finds the node nearest the frame's eye (and says how far the eye is from it, and which frames of
  the path are nearest each node centre);
- synthesizes the view with ``mesh_layering`` and ``positional_weighted`` the way
  `harness.evaluate.run.evaluate` does (nodes rendered through the cache with the faces the path needs,
  ``triangulate(method="bottomup", max_error=0.5)``, default `ibr.merge.MergeOptions`);
- looks the nearest node's colour up in every view pixel's direction: `ibr.cubemap.direction_to_face`,
  bilinear within the face, clamped at the face's edges (OpenEXR's faces are sampled edge to edge,
  so the border samples are shared with the neighbour face and no cross-face filtering is needed);
- scores all three against the ground truth (`harness.render.mitsuba.render_truth`) as PSNR of display
  images (`harness.score.metrics.display_floats`, `harness.score.metrics.psnr` with ``data_range=1.0``), over the
  whole frame and split into geometry and sky (the truth's hit mask).

Writes JSON (atomically, `ibr.atomic.write_text_atomic`) and prints a table::

    .venv/bin/python benchmarks/node_centre_bench.py [--scene stonehenge] [--path paper] \\
        [--frames 0,200,230] [--out benchmarks/out/node_centre_bench.json] [--cache-dir DIR]

The JSON records the git commit of the tree the script ran from and whether its method files
(``ibr/``) differ from that commit, so before/after runs from different worktrees stay apart.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

os.environ.setdefault("LP_NUM_THREADS", str(os.cpu_count() or 2))

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from harness import metrics  # noqa: E402
from harness.render.cache import Cache  # noqa: E402
from harness.render.mitsuba import effective_settings, needed_faces, render_node, render_truth  # noqa: E402
from harness.scene.spec import load_scene  # noqa: E402
from harness.render.variant import resolve_variant  # noqa: E402
from ibr.atomic import write_text_atomic  # noqa: E402
from ibr.camera import Camera  # noqa: E402
from ibr.cubemap import direction_to_face  # noqa: E402
from ibr.gl import get_context, renderer_name  # noqa: E402
from ibr.merge import Synthesizer  # noqa: E402
from ibr.node import Node  # noqa: E402
from ibr.options import MergeOptions  # noqa: E402
from ibr.triangulation import triangulate  # noqa: E402

STRATEGIES = ("mesh_layering", "positional_weighted")
"""The strategies compared with the lookup (the issue's node-centre test)."""
METHOD, MAX_ERROR = "bottomup", 0.5
"""Triangulation as `harness.evaluate.config.RunConfig` defaults it."""


def lookup(node: Node, camera: Camera) -> tuple[np.ndarray, int]:
    """The node's colour in each of ``camera``'s pixel directions, bilinear within a face.

    Parameters
    ----------
    node : Node
        The cube map to read.
    camera : Camera
        The view; only its pixel directions are used (the eye is taken to be the node centre).

    Returns
    -------
    color : ndarray, float64 (H, W, 3)
        Linear RGB.
    absent : int
        Pixels whose direction falls on a face the node does not hold (they read as zero).

    Row and column come from `ibr.cubemap.direction_to_face` as fractions of the way from the
    first to the last sample; the four samples around them are blended and the position is
    clamped to the face, so a direction on a cube edge reads that face's own border samples.
    """
    s = node.size
    face, fr, fc = direction_to_face(camera.pixel_directions())
    r = np.clip(fr, 0.0, 1.0) * (s - 1)
    c = np.clip(fc, 0.0, 1.0) * (s - 1)
    r0 = np.clip(np.floor(r).astype(np.int64), 0, max(s - 2, 0))
    c0 = np.clip(np.floor(c).astype(np.int64), 0, max(s - 2, 0))
    r1, c1 = np.minimum(r0 + 1, s - 1), np.minimum(c0 + 1, s - 1)
    tr = np.clip(r - r0, 0.0, 1.0)[..., None]
    tc = np.clip(c - c0, 0.0, 1.0)[..., None]
    col = node.color.astype(np.float64)
    top = (1 - tc) * col[face, r0, c0] + tc * col[face, r0, c1]
    bottom = (1 - tc) * col[face, r1, c0] + tc * col[face, r1, c1]
    absent = int(np.count_nonzero(~np.asarray(node.faces)[face]))
    return (1 - tr) * top + tr * bottom, absent


def _psnr(truth: np.ndarray, image: np.ndarray, mask=None) -> float | None:
    """PSNR (dB) of two display images, over ``mask`` if given; None if undefined."""
    return metrics.psnr(truth, image, data_range=1.0, mask=mask).value


def _scores(truth: np.ndarray, image: np.ndarray, hit: np.ndarray) -> dict:
    """Whole-frame, geometry and sky PSNR of a display image against the truth's."""
    return {"psnr": _psnr(truth, image), "psnr_geometry": _psnr(truth, image, hit),
            "psnr_sky": _psnr(truth, image, ~hit)}


def _git(*args: str) -> str | None:
    """Output of a read-only git command in this script's tree, or None."""
    try:
        out = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    # rstrip only: ``status --porcelain`` lines start with a space-padded status column.
    return out.stdout.rstrip("\n") if out.returncode == 0 else None


def nearest_frames(path, centers: np.ndarray) -> list[dict]:
    """Per node: the smallest eye distance over the path and the frames that reach it."""
    eyes = np.array([path.camera(i).eye for i in range(path.frames)], dtype=np.float64)
    out = []
    for k, c in enumerate(centers):
        d = np.linalg.norm(eyes - c, axis=1)
        best = float(d.min())
        frames = np.flatnonzero(d <= best + 1e-9)
        out.append({"node": k, "distance_min": best, "frames": [int(frames[0]), int(frames[-1])],
                    "frame_count": int(frames.size)})
    return out


def run(scene: str, path_name: str, frames: list[int], cache: Cache, variant: str) -> dict:
    """Score every frame of ``frames``: the lookup of the nearest node and each of `STRATEGIES`.

    Parameters
    ----------
    scene, path_name : str
        Built-in scene (or TOML) and one of its paths.
    frames : list of int
        Frame indices of the path.
    cache : Cache
        Render cache (nodes and truth frames).
    variant : str
        Mitsuba variant.

    Returns
    -------
    dict
        The JSON document (see the module docstring).
    """
    spec = effective_settings(load_scene(scene), variant=variant)
    path = spec.path(path_name)
    faces = needed_faces(spec, path, variant=variant)
    nodes = [render_node(spec, k, faces=f, variant=variant, cache=cache) for k, f in enumerate(faces)]
    meshes = [triangulate(n, method=METHOD, max_error=MAX_ERROR) for n in nodes]
    centers = np.array([n.center for n in nodes])
    rows = []
    with Synthesizer(get_context(), nodes, meshes, options=MergeOptions()) as syn:
        for i in frames:
            cam = path.camera(i)
            dist = np.linalg.norm(centers - np.asarray(cam.eye, dtype=np.float64), axis=1)
            k = int(np.argmin(dist))
            truth = render_truth(spec, cam, variant=variant, cache=cache)
            t = metrics.display_floats(truth.color)
            look, absent = lookup(nodes[k], cam)
            look_d = metrics.display_floats(look)
            row = {"frame": i, "eye": [float(x) for x in cam.eye], "node": k, "eye_to_node": float(dist[k]),
                   "geometry_fraction": float(truth.hit.mean()), "lookup_absent_face_pixels": absent,
                   "lookup": _scores(t, look_d, truth.hit)}
            for s in STRATEGIES:
                v = syn.render(cam, s)
                img = metrics.display_floats(v.color)
                row[s] = {**_scores(t, img, truth.hit), "psnr_vs_lookup": _psnr(look_d, img),
                          "tear_fraction": float(v.tear.mean()), "background_fraction": float(v.background.mean()),
                          "nodes": [int(n) for n in v.nodes]}
            rows.append(row)
    status = _git("status", "--porcelain", "--", "ibr", "harness")
    return {"scene": spec.name, "path": path.name, "method": METHOD, "max_error": MAX_ERROR,
            "strategies": list(STRATEGIES), "variant": variant, "renderer": renderer_name(),
            "root": str(ROOT), "commit": _git("rev-parse", "HEAD"),
            "modified_files": None if status is None else [ln[3:] for ln in status.splitlines()],
            "nearest_frames": nearest_frames(path, centers), "frames": rows}


def _table(doc: dict) -> str:
    """A markdown table of the document's whole-frame PSNRs."""
    def f(x):
        return "-" if x is None else f"{x:.2f}"
    lines = ["| frame | node | eye-node (m) | lookup | " + " | ".join(STRATEGIES) + " |",
             "|---|---|---|---|" + "---|" * len(STRATEGIES)]
    for r in doc["frames"]:
        lines.append(f"| {r['frame']} | {r['node']} | {r['eye_to_node']:.2e} | {f(r['lookup']['psnr'])} | "
                     + " | ".join(f(r[s]["psnr"]) for s in STRATEGIES) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scene", default="stonehenge", help="built-in scene or scene TOML (default %(default)s)")
    p.add_argument("--path", default="paper", help="camera path (default %(default)s)")
    p.add_argument("--frames", default="0,200,230", help="comma-separated frame indices (default %(default)s)")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "node_centre_bench.json",
                   help="JSON output path (default benchmarks/out/node_centre_bench.json)")
    p.add_argument("--cache-dir", default=None, help="render cache folder (default: the harness's)")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default: the harness's choice)")
    args = p.parse_args(argv)
    frames = [int(x) for x in args.frames.split(",") if x.strip()]
    doc = run(args.scene, args.path, frames, Cache.default(args.cache_dir), resolve_variant(args.variant))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out, json.dumps(doc, indent=2) + "\n")
    print(_table(doc))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
