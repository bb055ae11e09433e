"""Shared fixtures: the one GL context (its state reset after each test), the Mitsuba variant, and a deadline
(`no_hang`) for tests that hand the code a FIFO.

Image dumps for failed image tests are in `tests.images`, scene builders in `tests.harness.scenes`
and `tests.ibr.synthetic`: helpers live in modules that are not test modules, so nothing imports one.
"""
from __future__ import annotations

import os
import signal

import pytest

# llvmpipe uses every core by default; the CI machine has two and pytest is one process.
os.environ.setdefault("LP_NUM_THREADS", "2")
# Importing ibr.jit fixes numba's cache folder in this process's environment, so the commands that tests
# run with another $XDG_CACHE_HOME or $HOME reuse the compiled scoring loops instead of compiling them again.
import ibr.jit  # noqa: E402,F401


@pytest.fixture(scope="session")
def gl_ctx():
    """The process's moderngl context (EGL, headless); `_gl_state` resets it around each test."""
    from ibr.gl import get_context

    try:
        return get_context()
    except RuntimeError as e:
        pytest.skip(reason=f"no headless OpenGL context (install libegl1 libgl1-mesa-dri): {e}")


def reset_gl_state(ctx) -> None:
    """Put back OpenGL's initial state (the spec's defaults, as a fresh context has them), as
    moderngl's own test suite does between tests: no capability enabled, default blending, depth
    function, rasterizer settings and provoking vertex, and no framebuffer of the test bound."""
    import moderngl

    ctx.enable_only(moderngl.NOTHING)
    ctx.blend_func = moderngl.ONE, moderngl.ZERO
    ctx.blend_equation = moderngl.FUNC_ADD
    ctx.depth_func = "<"
    ctx.front_face = "ccw"
    ctx.cull_face = "back"
    ctx.wireframe = False
    ctx.polygon_offset = 0.0, 0.0
    ctx.point_size = 1.0
    ctx.line_width = 1.0
    ctx.provoking_vertex = moderngl.LAST_VERTEX_CONVENTION
    ctx.detect_framebuffer(0).use()  # the default framebuffer; its viewport is (0, 0, 0, 0) headless
    ctx.scissor = None


@pytest.fixture(autouse=True)
def _gl_state(request):
    """For a test using `gl_ctx` (itself or through a fixture): no GL error before or after it, and
    GL state reset on both sides, so no test sees what another (or a module fixture) left behind."""
    if "gl_ctx" not in request.fixturenames:
        yield
        return
    ctx = request.getfixturevalue("gl_ctx")
    before = ctx.error  # reading the error clears it
    reset_gl_state(ctx)
    if before != "GL_NO_ERROR":
        pytest.fail(f"GL error {before} before the test (left by a fixture or an earlier test)")
    yield
    after = ctx.error
    reset_gl_state(ctx)
    if after != "GL_NO_ERROR":
        pytest.fail(f"the test left GL error {after}")


@pytest.fixture(scope="session")
def mitsuba_variant():
    """The Mitsuba variant the harness would pick here (llvm_ad_rgb, else scalar_rgb)."""
    from harness.render.variant import resolve_variant

    return resolve_variant()


BLOCKED_S = 20
"""Seconds after which `no_hang` fails a test: opening a FIFO for reading waits for a writer forever."""


@pytest.fixture
def no_hang():
    """Fail, instead of hanging, a test whose code would block reading its input (a FIFO)."""
    def expire(signum, frame):
        raise TimeoutError(f"blocked for {BLOCKED_S} s reading an input: a FIFO was opened")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(BLOCKED_S)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


@pytest.fixture(scope="session")
def render_cache(tmp_path_factory):
    """One render cache folder for the session: each small test scene's nodes and truth frames are rendered by
    the first test that needs them and read from the cache by the others. Only for tests where the cache is a
    means, not what they check (entries are content-addressed and every read is checked)."""
    return tmp_path_factory.mktemp("render-cache")


def pytest_collection_modifyitems(config, items):
    """Every test that needs the Mitsuba variant (itself or through a fixture) renders: mark it slow."""
    for item in items:
        if "mitsuba_variant" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.slow)
