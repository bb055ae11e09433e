"""Reprojection against the rasterizer's floor: one node's view beside the plain draw of its triangles.

`measure_floor` builds an analytic node in numpy (a box room with a sphere, ray-cast exactly; no
renderer), triangulates it, uploads it once and times, interleaved frame by frame along one camera
path so that load from other processes hits both alike:

- the reprojection: `ibr.reproject.render` (culling, drawing, shading, readback into a `NodeView`);
- the floor: the same triangles from the same vertex and index buffers, drawn in one call by
  trivial shaders (position only, a constant colour) into one float target of the same size with
  a depth buffer, and read back.

The median times' ratio is the bench's ``reprojection_vs_floor``. The mesh is the ``grid``
triangulation of the scene sampled at s per face (12 (s - 1)^2 triangles, s = 51 for 30K: every
triangle the same size, made in a fraction of a second), textured with the same scene's node at
``texture_face`` samples per face (256 by default, the paper's node size), so the texture has its
usual size.
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import moderngl
import numpy as np

from harness.errors import UserError
from ibr.analytic import CUBIC_HI, CUBIC_LO, CUBIC_SPHERE_C, CUBIC_SPHERE_R, Box, Sphere, cast_node, smooth_pattern
from ibr.camera import Camera
from ibr.gl import get_context, readback, renderer_name
from ibr.mesh import Mesh
from ibr.node import Node
from ibr.reproject import GpuNode, render
from ibr.triangulation import triangulate

_FLOOR_VS = """
#version 330
uniform mat4 mvp;
in vec3 in_pos;
void main() { gl_Position = mvp * vec4(in_pos, 1.0); }
"""
_FLOOR_FS = """
#version 330
out vec4 color;
void main() { color = vec4(1.0); }
"""


@dataclass(frozen=True)
class FloorTiming:
    """Median time of one node's reprojection and of the plain draw of its triangles, in one process."""

    reprojection_ms: float
    """Median wall time of `ibr.reproject.render` (culling, drawing, readback into a `NodeView`), ms."""
    floor_ms: float
    """Median wall time of the floor: the same triangles untextured, one target, read back, ms."""
    ratio: float
    """``reprojection_ms / floor_ms``."""
    triangles: int
    """Triangles of the node's mesh (tears included)."""
    size: int
    """Width and height of the view, pixels."""
    repeats: int
    """Frames timed for each of the two (after a few untimed ones)."""
    renderer: str
    """The GL renderer that drew them (``ibr.gl.renderer_name``)."""


def room_node(face: int) -> Node:
    """The analytic room with its sphere (`ibr.analytic.cubic_room_node`'s scene) as a node at the origin,
    ``face`` samples per cube face, coloured by a smooth pattern of position and normal."""
    scene = (Box(CUBIC_LO, CUBIC_HI), Sphere(CUBIC_SPHERE_C, CUBIC_SPHERE_R))
    return cast_node(scene, np.zeros(3), face, shade=functools.partial(smooth_pattern, normal_phase=0.3),
                     relative=True)


def room_mesh(triangles: int) -> Mesh:
    """The ``grid`` triangulation of `room_node` at the face size whose 12 (s - 1)^2 triangles come
    nearest ``triangles``."""
    face = max(2, round(math.sqrt(triangles / 12.0)) + 1)
    return triangulate(room_node(face), method="grid")


def path_cameras(n: int, size: int, radius: float, *, fov: float = 75.0) -> list[Camera]:
    """``n`` views along a loop of ``radius`` around the node centre, looking around (every face
    gets its turn), ``size`` pixels square."""
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    eyes = radius * np.stack([np.cos(t), 0.3 * np.sin(2 * t), np.sin(t)], 1)
    fwd = np.stack([np.cos(1.5 * t + 1.0), 0.4 * np.sin(t), np.sin(1.5 * t + 1.0)], 1)
    return [Camera(tuple(e), tuple(f), (0.0, 1.0, 0.0), fov, size, size) for e, f in zip(eyes, fwd)]


class FloorDraw:
    """The floor for ``gpu_node``: its triangles from its own buffers, untextured, into one RGBA32F
    target (with depth) of ``size`` x ``size`` pixels, read back; call it with a camera.

    Use as a context manager, or call `release`.
    """

    def __init__(self, gpu_node: GpuNode, size: int) -> None:
        ctx = gpu_node.ctx
        self._node = gpu_node
        self._prog = ctx.program(vertex_shader=_FLOOR_VS, fragment_shader=_FLOOR_FS)
        self._vao = gpu_node.vertex_array(self._prog, "in_pos")
        self._target, self._depth = ctx.renderbuffer((size, size), 4, dtype="f4"), ctx.depth_renderbuffer((size, size))
        self._fbo = ctx.framebuffer([self._target], self._depth)
        self._pixels = np.empty((size, size, 4), np.float32)  # as `render` reads into kept memory

    def __call__(self, camera: Camera) -> np.ndarray:
        planes = self._node.near_far(camera) or (1e-3, 1.0)  # nothing in view: any planes draw nothing
        mvp = camera.projection_matrix(*planes) @ camera.view_matrix(self._node.center)
        self._prog["mvp"].write(mvp.T.astype(np.float32).tobytes())
        self._fbo.use()
        self._fbo.clear(depth=1.0)
        self._node.ctx.enable_only(moderngl.DEPTH_TEST)
        # The node's planes put near at 1e-6 far inside the room (`ibr.reproject` draws a log depth):
        # the farthest walls round to depth 1 in 24 bits, which a < test against the clear would drop.
        self._node.ctx.depth_func = "<="
        self._vao.render(moderngl.TRIANGLES)
        return readback(self._fbo, out=self._pixels)

    def release(self) -> None:
        """Free the program, vertex array and target."""
        self._node.ctx.detect_framebuffer(0).use()
        for obj in (self._vao, self._prog, self._fbo, self._target, self._depth):
            obj.release()

    def __enter__(self) -> "FloorDraw":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def interleaved_times(fns, cameras, *, warmup: int = 3) -> list[np.ndarray]:
    """Wall time (s) of each function of ``fns`` on each of ``cameras``, the functions taking turns
    frame by frame, after ``warmup`` untimed frames (shader compilation, allocation)."""
    for cam in cameras[:warmup]:
        for fn in fns:
            fn(cam)
    times = [[] for _ in fns]
    for cam in cameras:
        for fn, t in zip(fns, times):
            t0 = time.perf_counter()
            fn(cam)
            t.append(time.perf_counter() - t0)
    return [np.asarray(t) for t in times]


def measure_floor(*, triangles: int = 30000, size: int = 256, repeats: int = 40,
                  texture_face: int = 256) -> FloorTiming:
    """Time one node's reprojection against the plain draw of its triangles, in this process.

    Parameters
    ----------
    triangles : int
        About how many triangles the node's mesh has (the paper's Stonehenge: 30K).
    size : int
        Width and height of the views, pixels.
    repeats : int
        Frames timed for each (a loop around the node centre, inside the room).
    texture_face : int
        Samples per cube face of the node that textures the mesh.

    Returns
    -------
    FloorTiming
        Both medians and their ratio (quick at the defaults: `ibr-harness bench` runs it in either mode).

    Raises
    ------
    UserError
        If a number is out of range.
    """
    for name, value, low in (("triangles", triangles, 12), ("size", size, 1), ("repeats", repeats, 1),
                             ("texture_face", texture_face, 2)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise UserError(f"{name} must be an integer >= {low}, got {value!r}")
    ctx = get_context()
    mesh = room_mesh(triangles)
    cameras = path_cameras(repeats, size, 0.3 * float(np.min(CUBIC_HI)))
    with GpuNode(ctx, mesh, room_node(texture_face)) as g, FloorDraw(g, size) as floor:
        reprojection, plain = (float(np.median(t)) for t in interleaved_times([lambda c: render(g, c), floor], cameras))
    return FloorTiming(reprojection_ms=1e3 * reprojection, floor_ms=1e3 * plain, ratio=reprojection / plain,
                       triangles=mesh.num_triangles, size=size, repeats=repeats, renderer=renderer_name())
