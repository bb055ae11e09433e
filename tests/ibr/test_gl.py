"""The GL context and readback orientation on the real headless driver."""
from __future__ import annotations

import numpy as np
import pytest

from ibr.gl import get_context, readback, renderer_name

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
