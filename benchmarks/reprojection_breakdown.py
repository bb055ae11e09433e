"""Where reprojection's time over the floor goes: the real fragment shader against cut-down ones, and the passes.

`harness.measure.raster_floor.measure_floor`'s node and cameras; each variant of `ibr.reproject`'s real-triangle fragment shader
is uploaded with its own pipeline and timed interleaved, frame by frame, with the floor (`harness.measure.raster_floor.FloorDraw`),
so each ratio to the floor holds on a noisy machine. The variants only time: their images are wrong.

- ``current``: the shader as it is;
- ``lod0``: the texture read at the base level (no per-pixel level);
- ``fetch``: one texel fetched, no filtering;
- ``no_lookup``: no texture read (the mip-level arithmetic the compiler then drops);
- ``no_frag_depth``: the rasterizer's depth instead of the log depth;
- ``trivial``: constant outputs, every uniform kept (what the rest of `render` costs: vertex shader, two targets,
  background pass, readback and the view's arrays).

Then the phases of the real `render`: the triangles alone (finished), `draw` (triangles and background) and the
whole `render` (with readback into a `NodeView`). Writes benchmarks/out/reprojection_breakdown.json.

    .venv/bin/python benchmarks/reprojection_breakdown.py [--repeats 40] [--rounds 2]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("LP_NUM_THREADS", str(os.cpu_count() or 2))

import moderngl  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from harness.measure import raster_floor as fl  # noqa: E402
from ibr import reproject as rp  # noqa: E402
from ibr.gl import get_context, renderer_name  # noqa: E402

_LOOKUP = "vec3 rgb = textureLod(faces, vec3((lookup_xy + 0.5) / size, float(face)), lod).rgb;"
_DEPTH = "gl_FragDepth = gap"
# Every uniform `ibr.reproject` sets stays in use, or moderngl refuses to set it.
_KEEP = "float(textureSize(faces, 0).x) * 1e-30"


def variants() -> dict[str, str]:
    """The fragment shaders timed, by name."""
    base = rp._REAL_SHADERS["fragment_shader"]
    if _LOOKUP not in base or _DEPTH not in base:
        raise SystemExit("ibr.reproject's fragment shader changed: update this benchmark's variants")
    head = base[:base.index("void main() {")]
    uniforms = "size + node_id + inv_near + inv_log_range + float(skirt) + float(face) + float(defer) + " \
               "float(present) + float(fill)"
    return {
        "current": base,
        "lod0": base.replace(_LOOKUP, _LOOKUP.replace("lod).rgb", "0.0).rgb")),
        "fetch": base.replace(_LOOKUP, "vec3 rgb = texelFetch(faces, ivec3(lookup_xy + 0.5, face), 0).rgb;"),
        "no_lookup": base.replace(_LOOKUP, f"vec3 rgb = v_color + vec3({_KEEP} + lod * 1e-30);"),
        "no_frag_depth": base.replace(_DEPTH, "out_data.w += 1e-30 * (inv_near + inv_log_range); float unused = gap"),
        "trivial": head + f"void main() {{ out_color = vec4({uniforms} + {_KEEP}, 0.0, 0.0, 1.0); "
                          "out_data = vec4(1.0); }",
    }


def _phases(g: rp.GpuNode):
    """The real `render`'s phases as callables of a camera."""
    ctx = g.ctx

    def triangles(cam):
        t = g._pipe.targets(cam.width, cam.height)
        t.clear()
        ctx.enable_only(moderngl.DEPTH_TEST)
        g._texture.use(0)
        ranges, _ = g.draw_ranges(g._has_face & rp.visible_faces(g.center, g.face_depth_max, cam))
        rp._draw_triangles(g, cam, g.near_far(cam), ranges, fill_gaps=False)
        ctx.finish()

    def draw(cam):
        t = g._pipe.targets(cam.width, cam.height)
        t.clear()
        rp.draw(g, cam, g.near_far(cam), t)
        ctx.finish()

    return {"triangles": triangles, "draw": draw, "render": lambda cam: rp.render(g, cam)}


def _against_floor(fns: dict, floor, cameras, rounds: int) -> dict[str, dict]:
    """Median ms of each function and of the floor, and their ratio, per round (interleaved)."""
    out = {name: [] for name in fns}
    for _ in range(rounds):
        times = fl.interleaved_times([floor, *fns.values()], cameras)
        f = float(np.median(times[0]))
        for name, t in zip(fns, times[1:]):
            out[name].append({"ms": round(1e3 * float(np.median(t)), 3), "floor_ms": round(1e3 * f, 3),
                              "ratio": round(float(np.median(t)) / f, 3)})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=40, help="frames per timing (default %(default)s)")
    ap.add_argument("--rounds", type=int, default=2, help="timings of each variant (default %(default)s)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "reprojection_breakdown.json")
    args = ap.parse_args()
    ctx = get_context()
    mesh, node = fl.room_mesh(30000), fl.room_node(256)
    cameras = fl.path_cameras(args.repeats, 256, 0.3 * float(np.min(fl._ROOM_HI)))
    base = rp._REAL_SHADERS["fragment_shader"]
    results = {}
    try:
        for name, shader in variants().items():
            rp._REAL_SHADERS["fragment_shader"] = shader
            rp.release_pipeline(ctx)  # the next upload compiles this variant
            with rp.GpuNode(ctx, mesh, node) as g, fl.FloorDraw(g, 256) as floor:
                results[name] = _against_floor({name: lambda c, g=g: rp.render(g, c)}, floor, cameras,
                                               args.rounds)[name]
    finally:
        rp._REAL_SHADERS["fragment_shader"] = base
        rp.release_pipeline(ctx)
    with rp.GpuNode(ctx, mesh, node) as g, fl.FloorDraw(g, 256) as floor:
        phases = _against_floor(_phases(g), floor, cameras, args.rounds)
    doc = {"renderer": renderer_name(), "triangles": mesh.num_triangles, "size": 256, "repeats": args.repeats,
           "shaders": results, "phases": phases}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    for group in ("shaders", "phases"):
        for name, rounds in doc[group].items():
            print(f"{group:8} {name:14} " + "  ".join(f"{r['ms']:6.2f} ms ({r['ratio']:.2f}x floor {r['floor_ms']:.2f})"
                                                     for r in rounds))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
