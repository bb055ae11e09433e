"""The one place that creates the OpenGL context and reads framebuffers back into numpy.

The context is headless (EGL): Mesa llvmpipe on a CPU-only machine, the GPU driver where there is
one; record `renderer_name` with every result. It is OpenGL 3.3 core, what every shader is written for
(`ibr.glsl`), so drivers that offer no more (Mesa's softpipe; macOS, 4.1 core) run them too. OpenGL
returns the bottom row first; `readback` flips it, so every other module sees images top-down (row 0 at
the top), like numpy and EXR.
"""
from __future__ import annotations

import moderngl
import numpy as np

from ibr.errors import InputError

GL_REQUIRED = 330
"""The OpenGL core version the context is asked for (moderngl's ``require``), that of the shaders' GLSL."""

_CONTEXT: moderngl.Context | None = None

_DTYPES = {"f4": np.float32, "u1": np.uint8, "i4": np.int32, "u4": np.uint32}


def get_context() -> moderngl.Context:
    """The process-wide standalone moderngl context (EGL, headless), created on first use.

    Raises
    ------
    InputError
        If the driver offers an OpenGL context, but none of 3.3 core; the message names the version it offers.
    RuntimeError
        If EGL cannot create an OpenGL context at all; the message says which packages fix it.
    """
    global _CONTEXT
    if _CONTEXT is None:
        try:
            _CONTEXT = moderngl.create_context(standalone=True, backend="egl", require=GL_REQUIRED)
        except Exception as e:  # moderngl raises plain Exception subclasses for driver failures
            offered = _offered_version()
            if offered is not None:
                raise InputError(f"the OpenGL driver offers {offered}; ibr needs OpenGL 3.3 core (GLSL 3.30): "
                                 "use a newer driver or another GPU") from None
            raise RuntimeError(
                f"cannot create a headless OpenGL context through EGL ({e}); "
                "install libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri") from e
    return _CONTEXT


def _offered_version() -> str | None:
    """The version and renderer of an OpenGL 3.0 context, which a driver short of 3.3 core may still make
    (it gives its newest version then); None if EGL makes none either."""
    try:
        ctx = moderngl.create_context(standalone=True, backend="egl", require=300)
    except Exception:  # as in get_context
        return None
    try:
        return f"OpenGL {ctx.info['GL_VERSION']} ({ctx.info['GL_RENDERER']})"
    finally:
        ctx.release()


def renderer_name() -> str:
    """The GL renderer string (e.g. ``llvmpipe (LLVM 15.0.6, 256 bits)``), for provenance."""
    return str(get_context().info["GL_RENDERER"])


def readback(fbo: moderngl.Framebuffer, *, attachment: int = 0, components: int = 4,
             dtype: str = "f4", out: np.ndarray | None = None) -> np.ndarray:
    """Read one attachment of ``fbo`` as a top-down H x W x C numpy array.

    Parameters
    ----------
    fbo : moderngl.Framebuffer
        The framebuffer to read (its full viewport size).
    attachment : int
        Colour attachment index, or -1 for the depth attachment (then ``components`` must be 1
        and ``dtype`` ``"f4"``; values are the depth buffer's [0, 1] window depth).
    components : int
        Channels to read, 1 to 4 (the first ones of the attachment).
    dtype : str
        moderngl dtype: ``"f4"``, ``"u1"``, ``"i4"`` or ``"u4"``.
    out : numpy.ndarray, optional
        A C-contiguous (H, W, components) array of that dtype to read into, kept between frames:
        a frame's fresh arrays cost page faults, most of a large view's readback (`benchmarks/reproject_bench.py`
        times views with their readback).
        The result is then a top-down view of ``out``, valid until its next use.

    Returns
    -------
    numpy.ndarray, shape (H, W, components)
        Row 0 is the top of the image; writable and C-ordered unless ``out`` was given.
    """
    if dtype not in _DTYPES:
        raise ValueError(f"readback dtype must be one of {sorted(_DTYPES)}, got {dtype!r}")
    if not 1 <= components <= 4:
        raise ValueError(f"readback components must be 1 to 4, got {components}")
    if attachment == -1 and (components != 1 or dtype != "f4"):
        raise ValueError("depth readback (attachment=-1) needs components=1 and dtype='f4'")
    w, h = fbo.size
    if out is None:
        raw = fbo.read(attachment=attachment, components=components, dtype=dtype)
        # Copied so callers get a writable, C-ordered array independent of moderngl's buffer.
        return np.ascontiguousarray(np.frombuffer(raw, dtype=_DTYPES[dtype]).reshape(h, w, components)[::-1])
    if out.shape != (h, w, components) or out.dtype != _DTYPES[dtype] or not out.flags.c_contiguous:
        raise ValueError(f"readback out must be a C-contiguous {(h, w, components)} {np.dtype(_DTYPES[dtype])} "
                         f"array, got {out.shape} {out.dtype}")
    fbo.read_into(out, components=components, attachment=attachment, dtype=dtype)
    return out[::-1]


def release_framebuffer(fbo: moderngl.Framebuffer, *attachments) -> None:
    """Release ``fbo`` and ``attachments``, binding the default framebuffer first.

    moderngl remembers the bound framebuffer and binds that name again before the next one it
    creates; had the name been deleted, Mesa reports GL_INVALID_OPERATION there.
    """
    fbo.ctx.detect_framebuffer(0).use()
    fbo.release()
    for a in attachments:
        a.release()
