"""The GL context and readback orientation on the real headless driver, and the same views on other drivers."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ibr.gl import get_context, readback, renderer_name

ROOT = Path(__file__).resolve().parents[2]

_VS = """
#version 330
in vec2 in_pos;
void main() { gl_Position = vec4(in_pos, 0.0, 1.0); }
"""
_FS = """
#version 330
out vec4 color;
void main() { color = vec4(1.0, 0.5, 0.25, 1.0); gl_FragDepth = 0.25; }
"""


def _draw_top_left(ctx, w: int, h: int):
    """A triangle in NDC's top-left corner (x < 0, y > 0); returns (colour HxWx4, depth HxWx1)."""
    prog = ctx.program(vertex_shader=_VS, fragment_shader=_FS)
    vbo = ctx.buffer(np.array([-1.0, 1.0, -0.2, 1.0, -1.0, 0.2], np.float32).tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "2f", "in_pos")])
    color, depth = ctx.renderbuffer((w, h), 4, dtype="f4"), ctx.depth_renderbuffer((w, h))
    fbo = ctx.framebuffer([color], depth)
    try:
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable_only(ctx.DEPTH_TEST)
        vao.render()
        return readback(fbo), readback(fbo, attachment=-1, components=1)
    finally:
        for obj in (vao, vbo, prog, fbo, color, depth):
            obj.release()


def test_readback_is_top_down(gl_ctx):
    w, h = 40, 24  # not square, so a (w, h) / (h, w) mix-up shows
    rgba, depth = _draw_top_left(gl_ctx, w, h)
    assert rgba.shape == (h, w, 4) and depth.shape == (h, w, 1)
    drawn = rgba[..., 3] > 0
    assert drawn[0, 0] and not drawn[-1, -1] and not drawn[-1, 0] and not drawn[0, -1]
    rows, cols = np.nonzero(drawn)
    assert rows.max() < h // 2 and cols.max() < w // 2  # only the top-left quadrant
    np.testing.assert_array_equal(rgba[0, 0], [1.0, 0.5, 0.25, 1.0])  # float target: not clamped or quantised
    # The depth attachment comes back in the same orientation: 0.25 where drawn, the clear value elsewhere;
    # 24-bit fixed-point depth: 1e-6.
    np.testing.assert_allclose(depth[..., 0][drawn], 0.25, atol=1e-6)
    np.testing.assert_allclose(depth[..., 0][~drawn], 1.0, atol=1e-6)
    assert rgba.flags.writeable and rgba.flags.c_contiguous


def test_readback_into_kept_memory_is_the_same_image(gl_ctx):
    w, h = 40, 24
    prog = gl_ctx.program(vertex_shader=_VS, fragment_shader=_FS)
    vbo = gl_ctx.buffer(np.array([-1.0, 1.0, -0.2, 1.0, -1.0, 0.2], np.float32).tobytes())
    vao = gl_ctx.vertex_array(prog, [(vbo, "2f", "in_pos")])
    color = gl_ctx.renderbuffer((w, h), 4, dtype="f4")
    fbo = gl_ctx.framebuffer([color])
    try:
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0)
        vao.render()
        buf = np.empty((h, w, 3), np.float32)
        kept = readback(fbo, components=3, out=buf)
        np.testing.assert_array_equal(kept, readback(fbo, components=3))
        assert np.shares_memory(kept, buf) and kept[0, 0, 0] == 1.0  # top-down, like the copy
        with pytest.raises(ValueError, match="out"):
            readback(fbo, components=4, out=buf)  # 3 channels of room for 4
    finally:
        for obj in (vao, vbo, prog, fbo, color):
            obj.release()


def test_context_is_shared_and_named(gl_ctx):
    assert get_context() is gl_ctx
    assert isinstance(renderer_name(), str) and renderer_name()


@pytest.mark.parametrize("kwargs, match", [
    ({"dtype": "f8"}, "dtype"),
    ({"components": 5}, "components"),
    ({"attachment": -1, "components": 4}, "depth"),
])
def test_readback_refuses_bad_arguments(gl_ctx, kwargs, match):
    rb = gl_ctx.renderbuffer((4, 4), 4, dtype="f4")
    fbo = gl_ctx.framebuffer([rb])
    try:
        with pytest.raises(ValueError, match=match):
            readback(fbo, **kwargs)
    finally:
        fbo.release()
        rb.release()


def test_context_is_3_3_core_or_later(gl_ctx):
    assert gl_ctx.version_code >= 330
    assert gl_ctx.info["GL_CONTEXT_PROFILE_MASK"] & 1  # GL_CONTEXT_CORE_PROFILE_BIT


# ---- other drivers, each in a process of its own (a process's one context has one driver) ---------------

_RENDER = """
import json, sys
import numpy as np
from ibr.analytic import cast_node, smooth_pattern
from ibr.camera import Camera
from ibr.gl import get_context
from ibr.merge import STRATEGIES, Synthesizer
from ibr.triangulation import triangulate
from tests.ibr.open_room import SCENE

ctx = get_context()
# Two nodes of the open room, its floating box in front of them: real triangles, tears filled by the
# geometry shader, the sky through the open ceiling and the layering probe, merged by every strategy.
nodes = [cast_node(SCENE, c, 24, shade=smooth_pattern, sky=lambda d: 0.5 + 0.4 * d)
         for c in ((0.1, -0.4, 2.6), (1.2, 0.3, 2.0))]
camera = Camera((0.6, 0.0, 2.2), (-0.3, 0.4, -1.0), (0.0, 1.0, 0.0), 90.0, 48, 32)
out = {}
with Synthesizer(ctx, nodes, [triangulate(n) for n in nodes]) as syn:
    for name, view in zip(STRATEGIES, syn.render_many(camera, STRATEGIES)):
        out[name], out[name + ".tear"], out[name + ".background"] = view.color, view.tear, view.background
    node = syn.render_node(0, camera)
    out["node"], out["node.coverage"] = node.color, node.coverage
np.savez(sys.argv[1], **out)
print(json.dumps({"renderer": ctx.info["GL_RENDERER"], "version": ctx.version_code,
                  "core": bool(ctx.info["GL_CONTEXT_PROFILE_MASK"] & 1)}))
"""

_DRIVERS = {"llvmpipe": {"GALLIUM_DRIVER": "llvmpipe"}, "softpipe": {"GALLIUM_DRIVER": "softpipe"},
            "llvmpipe-128": {"GALLIUM_DRIVER": "llvmpipe", "LP_NATIVE_VECTOR_WIDTH": "128"}}
"""Mesa's drivers the views are rendered on: llvmpipe, the reference; softpipe, which offers OpenGL 3.3 core
and no more (what every shader is written for, `ibr.glsl`); llvmpipe with 4-wide vectors instead of the CPU's."""


@pytest.fixture(scope="module")
def driver_views(tmp_path_factory):
    """Per name of `_DRIVERS`: what `_RENDER` reports of its context and the arrays it rendered there, or None
    where no such Mesa driver makes the context (another driver, or none at all). The processes run at once."""
    folder = tmp_path_factory.mktemp("drivers")
    procs = {name: subprocess.Popen([sys.executable, "-c", _RENDER, str(folder / f"{name}.npz")], cwd=ROOT,
                                    env={**os.environ, **env}, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True)
             for name, env in _DRIVERS.items()}
    out = {}
    for name, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=120)
        if proc.returncode != 0:
            assert "cannot create a headless OpenGL context" in stderr, f"{name}: {stderr[-3000:]}"
            out[name] = None
            continue
        info = json.loads(stdout.splitlines()[-1])
        with np.load(folder / f"{name}.npz") as arrays:
            out[name] = None if _DRIVERS[name]["GALLIUM_DRIVER"] not in info["renderer"] else (info, dict(arrays))
    return out


def _rendered(driver_views, name: str):
    """``driver_views[name]``; a test fails where that driver made no context (Mesa's drivers are on every machine
    ``make setup`` prepares, and these tests are what says they work)."""
    assert driver_views[name] is not None, f"no Mesa {name} context here: install Mesa's EGL drivers (make setup)"
    return driver_views[name]


@pytest.mark.parametrize("name", list(_DRIVERS))
def test_every_driver_gives_a_3_3_core_context(driver_views, name):
    info, _ = _rendered(driver_views, name)
    assert info["version"] >= 330 and info["core"], info


def test_softpipe_draws_what_llvmpipe_does(driver_views):
    _, ref = _rendered(driver_views, "llvmpipe")
    _, soft = _rendered(driver_views, "softpipe")
    assert ref.keys() == soft.keys()
    for name in (k for k in ref if "." not in k):
        masks = [".coverage"] if name == "node" else [".tear", ".background"]
        # The two rasterizers may part only where a pixel centre lies within float noise of an edge.
        for m in masks:
            assert np.mean(ref[name + m] != soft[name + m]) <= 0.01, name + m
        if name == "node":
            real, sky = ref["node.coverage"] == 1, ref["node.coverage"] >= 2
        else:
            sky = ref[name + ".tear"] | ref[name + ".background"]
            real = ~sky
        assert real.any() and sky.any(), name
        off = np.abs(ref[name] - soft[name]).max(axis=-1) > 0.01
        # Real geometry: minified lookups read mip levels that each driver builds and filters its own way.
        assert np.mean(off[real]) <= 0.01, f"{name}: real geometry"
        # The sky and the gaps: softpipe's texelFetch (the sky's lookups) reads all four pixels of a 2x2 quad at
        # the mip level its first pixel asks for, stale where that pixel no longer runs (discarded, or past an
        # early return), so beside a silhouette the sky may come from a coarser level: a band a pixel or two wide.
        assert np.mean(off[sky]) <= 0.1, f"{name}: sky and gaps"


def test_llvmpipe_with_narrow_vectors_draws_the_same_bits(driver_views):
    _, ref = _rendered(driver_views, "llvmpipe")
    _, narrow = _rendered(driver_views, "llvmpipe-128")
    # The same arithmetic per pixel, in vectors of 4 lanes instead of the CPU's widest: nothing may change.
    for name, array in ref.items():
        np.testing.assert_array_equal(narrow[name], array, err_msg=name)


def test_a_driver_short_of_3_3_core_is_one_line_naming_its_version():
    code = ("from ibr.errors import InputError\nfrom ibr.gl import get_context\n"
            "try:\n    get_context()\nexcept InputError as e:\n    print(e)\n")
    env = {**os.environ, "GALLIUM_DRIVER": "llvmpipe", "MESA_GL_VERSION_OVERRIDE": "3.1"}
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=60)
    # GALLIUM_DRIVER=llvmpipe: Mesa's llvmpipe, on every machine make setup prepares, offers the overridden version.
    assert "llvmpipe" in proc.stdout, proc.stdout + proc.stderr[-3000:]
    assert proc.stdout.startswith("the OpenGL driver offers OpenGL 3.1 ") and "needs OpenGL 3.3 core" in proc.stdout
    assert proc.stdout.count("\n") == 1
