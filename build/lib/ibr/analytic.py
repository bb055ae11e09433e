"""Exact ray casts of simple scenes, and the nodes they make: closed-form truth without a renderer.

A scene is a sequence of primitives: `Sphere`, `Box` (seen from outside, or from inside as a room,
with sides left open to the sky if asked) and `Plane` (unbounded, or a rectangle of it). `ray_cast`
intersects rays from one origin with each primitive in float64 and keeps the nearest hit in front
of the origin (ray parameter t > 0; on a tie, the earlier primitive). `cast_node` casts the rays of a
cube map's samples, `ibr.cubemap.face_directions`, whose major-axis component is +-1: the ray
parameter is then the node's planar depth ``Z``, and the hit point is ``centre + Z * d``.

Surfaces are numbered in scene order, so the hit surface tells primitives and box sides apart: a
box has six, its sides in cube-face order (+X, -X, +Y, -Y, +Z, -Z as in `ibr.cubemap.FACE_NAMES`),
a sphere and a plane one each. Normals are unit vectors: a box's and a plane's face the ray origin
(a box seen from inside is a room, whose walls face into it); a sphere's point out of it, seen from
inside too.

The last section holds the reference scenes the ibr tests and the benchmarks share.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ibr.cubemap import face_directions
from ibr.errors import InputError
from ibr.node import Node

Shade = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Colour of hit points: ``shade(points, normals)`` with arrays (..., 3), returning linear RGB (..., 3)."""
Sky = Callable[[np.ndarray], np.ndarray]
"""Colour of rays that miss: ``sky(directions)`` with directions (..., 3), returning linear RGB (..., 3)."""


def _point(value, what: str) -> np.ndarray:
    p = np.asarray(value, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise InputError(f"{what} must be 3 finite numbers, got {np.asarray(value).tolist()}")
    return p


@dataclass(frozen=True, eq=False)
class Sphere:
    """A sphere, seen from outside or from inside.

    Parameters
    ----------
    center : array_like, shape (3,)
        Centre.
    radius : float
        Radius, positive.
    """

    center: np.ndarray
    """Centre, float64 (3,)."""
    radius: float
    """Radius."""
    surfaces: ClassVar[int] = 1
    """Surfaces it numbers in a scene."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point(self.center, "sphere centre"))
        r = float(self.radius)
        if not (np.isfinite(r) and r > 0):
            raise InputError(f"sphere radius must be positive and finite, got {self.radius!r}")
        object.__setattr__(self, "radius", r)

    def _intersect(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        oc = o - self.center
        a = np.einsum("...i,...i->...", d, d)
        b = np.einsum("...i,i->...", d, oc)
        disc = b * b - a * (oc @ oc - self.radius * self.radius)
        root = np.sqrt(np.maximum(disc, 0.0))
        near, far = (-b - root) / a, (-b + root) / a
        # From inside, the near root lies behind the origin and the far one is the surface seen.
        t = np.where(near > 0, near, far)
        t = np.where((disc > 0) & (t > 0), t, np.inf)
        normal = (o + np.where(np.isfinite(t), t, 0.0)[..., None] * d - self.center) / self.radius
        return t, normal, np.zeros(t.shape, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class Box:
    """An axis-aligned box, seen from outside or, from a point in it, as a room.

    Parameters
    ----------
    lo, hi : array_like, shape (3,)
        Its minimum and maximum corners, ``lo < hi`` on every axis.
    open_sides : tuple of int, keyword-only
        Sides (cube-face order: 0 +X, 1 -X, 2 +Y, 3 -Y, 4 +Z, 5 -Z) that rays pass through, e.g. a
        room's missing ceiling; a ray entering through one meets the inside of the side it leaves by.
    """

    lo: np.ndarray
    """Minimum corner, float64 (3,)."""
    hi: np.ndarray
    """Maximum corner, float64 (3,)."""
    open_sides: tuple[int, ...] = ()
    """Sides rays pass through, in cube-face order."""
    surfaces: ClassVar[int] = 6
    """Surfaces it numbers in a scene: its sides."""

    def __init__(self, lo, hi, *, open_sides: Sequence[int] = ()) -> None:
        object.__setattr__(self, "lo", _point(lo, "box corner lo"))
        object.__setattr__(self, "hi", _point(hi, "box corner hi"))
        if not np.all(self.lo < self.hi):
            raise InputError(f"box corners must have lo < hi on every axis, got {self.lo.tolist()} "
                             f"and {self.hi.tolist()}")
        sides = tuple(int(s) for s in open_sides)
        if any(not 0 <= s < 6 for s in sides):
            raise InputError(f"open sides must be cube-face indices 0..5, got {list(open_sides)}")
        object.__setattr__(self, "open_sides", sides)

    def _intersect(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t1, t2 = (self.lo - o) / d, (self.hi - o) / d
        # A ray parallel to a slab stays in it for ever or never enters it.
        flat = d == 0
        within = (self.lo <= o) & (o <= self.hi)
        near = np.where(flat, np.where(within, -np.inf, np.inf), np.minimum(t1, t2))
        far = np.where(flat, np.where(within, np.inf, -np.inf), np.maximum(t1, t2))
        axis_in, axis_out = near.argmax(axis=-1), far.argmin(axis=-1)
        t_in, t_out = near.max(axis=-1), far.min(axis=-1)
        comp_in = np.take_along_axis(d, axis_in[..., None], -1)[..., 0]
        comp_out = np.take_along_axis(d, axis_out[..., None], -1)[..., 0]
        # Entering along +axis crosses the -axis side (odd index); leaving along +axis, the +axis side.
        side_in, side_out = 2 * axis_in + (comp_in > 0), 2 * axis_out + (comp_out < 0)
        crosses = t_in <= t_out
        enter = crosses & (t_in > 0) & ~np.isin(side_in, self.open_sides)
        leave = crosses & (t_out > 0) & ~np.isin(side_out, self.open_sides) & ~enter
        t = np.where(enter, t_in, np.where(leave, t_out, np.inf))
        axis, comp = np.where(enter, axis_in, axis_out), np.where(enter, comp_in, comp_out)
        normal = -np.sign(comp)[..., None] * np.eye(3)[axis]
        return t, normal, np.where(enter, side_in, side_out)


@dataclass(frozen=True, eq=False)
class Plane:
    """The plane ``x[axis] = offset``, or the rectangle of it within ``lo`` and ``hi``; seen from either side.

    Parameters
    ----------
    axis : int
        0, 1 or 2: the plane's normal axis.
    offset : float, keyword-only
        Where the plane crosses that axis.
    lo, hi : tuple of float, keyword-only
        Bounds of the other two coordinates, in increasing axis order (for ``axis = 2``: x, then y);
        unbounded by default.
    """

    axis: int
    """The normal axis."""
    offset: float = 0.0
    """Where the plane crosses the axis."""
    lo: tuple[float, float] = (-np.inf, -np.inf)
    """Lower bounds of the other two coordinates."""
    hi: tuple[float, float] = (np.inf, np.inf)
    """Upper bounds of the other two coordinates."""
    surfaces: ClassVar[int] = 1
    """Surfaces it numbers in a scene."""

    def __init__(self, axis: int, *, offset: float = 0.0, lo=(-np.inf, -np.inf), hi=(np.inf, np.inf)) -> None:
        if axis not in (0, 1, 2):
            raise InputError(f"plane axis must be 0, 1 or 2, got {axis!r}")
        lo, hi = tuple(float(x) for x in lo), tuple(float(x) for x in hi)
        if len(lo) != 2 or len(hi) != 2 or not all(a <= b for a, b in zip(lo, hi)) or not np.isfinite(offset):
            raise InputError(f"plane bounds must be two (lo, hi) pairs with lo <= hi and a finite offset, got "
                             f"lo {lo}, hi {hi}, offset {offset}")
        object.__setattr__(self, "axis", int(axis))
        object.__setattr__(self, "offset", float(offset))
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    def _intersect(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = self.axis
        u, v = (i for i in range(3) if i != k)
        t = np.where(d[..., k] != 0, (self.offset - o[k]) / d[..., k], np.inf)
        p = o + np.where(np.isfinite(t), t, 0.0)[..., None] * d
        inside = ((t > 0) & (p[..., u] >= self.lo[0]) & (p[..., u] <= self.hi[0]) & (p[..., v] >= self.lo[1])
                  & (p[..., v] <= self.hi[1]))
        # An origin on the plane sees it from the + side.
        normal = np.eye(3)[k] * np.sign((o[k] - self.offset) or 1.0)
        return np.where(inside, t, np.inf), np.broadcast_to(normal, d.shape), np.zeros(t.shape, dtype=np.int64)


Primitive = Sphere | Box | Plane
"""What a scene is made of."""


@dataclass(frozen=True, eq=False)
class Hits:
    """What rays from one origin hit (`ray_cast`); arrays over the rays' shape (...)."""

    t: np.ndarray
    """Ray parameter of the hit, float64: the hit point is ``origin + t * direction``; inf where nothing is hit."""
    hit: np.ndarray
    """Whether the ray hit a surface, bool."""
    normal: np.ndarray
    """Unit normal at the hit, float64 (..., 3) (see the module docstring for its side); zero on a miss."""
    point: np.ndarray
    """Hit point, float64 (..., 3); the origin on a miss."""
    surface: np.ndarray
    """Index of the surface hit, int (numbered in scene order, see the module docstring); -1 on a miss."""


def ray_cast(scene: Sequence[Primitive], origin, directions) -> Hits:
    """The nearest hit in front of ``origin`` along each direction, exactly (float64).

    Parameters
    ----------
    scene : sequence of Sphere, Box or Plane
        The primitives; where two are hit at the same t, the earlier one wins.
    origin : array_like, shape (3,)
        Where every ray starts.
    directions : array_like, shape (..., 3)
        Ray directions, of any nonzero length: t is measured in units of each direction's length
        (planar depth for directions whose major component is +-1).

    Returns
    -------
    Hits
        Ray parameter, hit flag, normal, hit point and surface index of every ray.
    """
    o = _point(origin, "ray origin")
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim < 1 or d.shape[-1] != 3:
        raise InputError(f"ray directions must have shape (..., 3), got {d.shape}")
    t = np.full(d.shape[:-1], np.inf)
    normal = np.zeros(d.shape)
    surface = np.full(d.shape[:-1], -1, dtype=np.int64)
    first = 0
    # A direction parallel to a box side or plane divides by zero; each primitive handles the inf and NaN.
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for prim in scene:
            tp, n, side = prim._intersect(o, d)
            near = tp < t
            t = np.where(near, tp, t)
            normal = np.where(near[..., None], n, normal)
            surface = np.where(near, first + side, surface)
            first += prim.surfaces
        hit = np.isfinite(t)
        point = o + np.where(hit, t, 0.0)[..., None] * d
    return Hits(t=t, hit=hit, normal=normal, point=point, surface=surface)


def cast_node(scene: Sequence[Primitive], center, size: int, *, shade: Shade | None = None, sky: Sky | None = None,
              relative: bool = False, faces: tuple[bool, ...] = (True,) * 6) -> Node:
    """The node at ``center`` that an exact renderer of ``scene`` would make: planar depth, hits, normals, colour.

    Parameters
    ----------
    scene : sequence of Sphere, Box or Plane
        The primitives.
    center : array_like, shape (3,)
        The node's centre.
    size : int
        Samples per cube-face side.
    shade : callable, keyword-only
        Colour of the hits, ``shade(points, normals)`` (`Shade`); black if None.
    sky : callable, keyword-only
        Colour of the misses, ``sky(directions)`` (`Sky`) with the samples' directions; black if None.
    relative : bool, keyword-only
        Whether ``scene`` is given relative to ``center``: rays then start at the scene's origin and
        ``shade`` gets node-relative points, so a node far from the world origin has the same
        geometry, to the bit, as one at it.
    faces : tuple of bool, keyword-only
        Which faces the node flags as rendered (`ibr.node.Node.faces`); every face is cast regardless.

    Returns
    -------
    Node
        float32 maps, depth +inf and normal zero where a sample misses.
    """
    c = _point(center, "node centre")
    d = face_directions(size)
    h = ray_cast(scene, np.zeros(3) if relative else c, d)
    lit = np.zeros(d.shape) if shade is None else shade(h.point, h.normal)
    dark = np.zeros(d.shape) if sky is None else sky(d)
    color = np.where(h.hit[..., None], lit, dark)
    return Node(c, color.astype(np.float32), np.where(h.hit, h.t, np.inf).astype(np.float32), h.hit,
                np.where(h.hit[..., None], h.normal, 0.0).astype(np.float32), faces)


def checker_pattern(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Half-unit checks of ``points`` (..., 3), tinted by ``normals``: a `Shade` with edges inside faces."""
    check = (np.floor(points * 2.0).sum(axis=-1) % 2)[..., None]
    return 0.2 + 0.6 * check * np.array([1.0, 0.8, 0.6]) + 0.1 * np.abs(normals)


def smooth_pattern(points: np.ndarray, normals: np.ndarray, *, normal_phase: float = 0.0) -> np.ndarray:
    """A smooth procedural texture of ``points`` (..., 3), linear RGB in (0.1, 0.9): a `Shade` that node
    samples resolve (no edges inside a face); ``normals`` shift its phase by ``normal_phase`` per unit
    (0: not used), so surfaces meeting at a crease differ in colour."""
    p = points
    return 0.5 + 0.4 * np.sin(np.stack([2.1 * p[..., 0] + 1.3 * p[..., 2], 1.7 * p[..., 1] - 0.9 * p[..., 0],
                                        1.1 * p[..., 2] + 1.9 * p[..., 1] + 0.5], -1) + normal_phase * normals)


# ---- reference scenes: shared by the ibr tests and the benchmarks --------------------------------

OFFCENTRE_LO = np.array([-3.0, -1.5, -4.0])
OFFCENTRE_HI = np.array([5.0, 2.5, 3.0])
"""The off-centre box room's corners relative to the node centre (off-centre, so most walls are tilted)."""
OFFCENTRE_SPHERE = ((1.5, 0.3, -1.0), 0.8)
"""A sphere inside the off-centre room (centre relative to the node centre, radius), seen by the +X and -Z faces."""


def offcentre_room_node(size: int, *, center=(0.0, 0.0, 0.0), sphere: tuple | None = None) -> Node:
    """The off-centre box room (`OFFCENTRE_LO`, `OFFCENTRE_HI`), checker-textured, around a node.

    Parameters
    ----------
    size : int
        Samples per cube-face side.
    center : array_like, shape (3,), keyword-only
        The node's centre; the room moves with it.
    sphere : tuple, keyword-only
        (centre relative to the node centre, radius) of a sphere in the room (e.g. `OFFCENTRE_SPHERE`), or None.
    """
    scene = [Box(OFFCENTRE_LO, OFFCENTRE_HI)] + ([] if sphere is None else [Sphere(*sphere)])
    return cast_node(scene, center, size, shade=checker_pattern, relative=True)


def inside_sphere_node(size: int, *, offset=(1.0, 0.5, -0.3), radius: float = 4.0) -> Node:
    """A node at the origin inside a sphere, off its centre: one smooth curved surface everywhere, no creases.

    Parameters
    ----------
    size : int
        Samples per cube-face side.
    offset : array_like, shape (3,), keyword-only
        The sphere's centre.
    radius : float, keyword-only
        Its radius (the origin must lie inside).
    """
    return cast_node([Sphere(offset, radius)], (0.0, 0.0, 0.0), size,
                     shade=lambda p, n: 0.5 + 0.4 * np.sin(3.0 * p))


# The centre is off the room's middle on purpose. A near-cube keeps walls from being seen at
# grazing angles, where neighbouring samples jump in depth enough for the triangulator to call
# them tears.
CUBIC_LO, CUBIC_HI = np.array([-2.2, -2.3, -2.6]), np.array([2.8, 2.7, 2.4])
"""The near-cubic room's corners relative to the node centre."""
CUBIC_SPHERE_C, CUBIC_SPHERE_R = np.array([0.9, -0.3, 1.0]), 0.45
"""The sphere in the near-cubic room: centre (relative to the node centre) and radius."""


def cubic_room_node(size: int, center=(0.0, 0.0, 0.0), *, sphere: bool = True) -> Node:
    """The near-cubic room (`CUBIC_LO`, `CUBIC_HI`) with, by default, its sphere, smoothly textured.

    Parameters
    ----------
    size : int
        Samples per cube-face side.
    center : array_like, shape (3,)
        The node's centre; the room moves with it.
    sphere : bool, keyword-only
        Whether the sphere (`CUBIC_SPHERE_C`, `CUBIC_SPHERE_R`) is in the room.
    """
    scene = [Box(CUBIC_LO, CUBIC_HI)] + ([Sphere(CUBIC_SPHERE_C, CUBIC_SPHERE_R)] if sphere else [])
    return cast_node(scene, center, size, shade=smooth_pattern, relative=True)
