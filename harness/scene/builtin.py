"""The built-in scenes: a deterministic generator for ``scenes/`` and a human-readable summary.

``python -m harness.scene.builtin`` (re)writes every built-in scene's TOML spec, Mitsuba 3 XML file and
mesh files. The geometry is procedural, but the written files are plain inputs like a user's own.
Every scene is lit by two ``directional`` emitters (a key and a weaker fill, so shadows are not
black) and nothing else. With the ``direct`` integrator the only randomness is then pixel
antialiasing and the per-sample choice between the two lights, which a low-discrepancy sampler
evens out: two renders of a frame at the scene's own spp with different seeds agree far more closely
with ``ldsampler`` than with the default ``independent`` sampler (a run's noise floor compares two such
renders).
"""
from __future__ import annotations

import argparse
import colorsys
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from harness.scene.spec import AUTO, SCENES_DIR, Key, PathSpec, RenderSettings, SceneSpec
from ibr.camera import Vec3


GENERATED_BY = "harness.scenes"
"""The generator's name written into the Mitsuba files (XML comment, PLY comment): the module's name when
the committed scenes were made. It is part of every built-in scene's content hash, so changing it would
change the identity of every committed baseline; the TOML files, which are not hashed, name the module as
it is now (``harness.scene.builtin``)."""


@dataclass(frozen=True)
class Shape:
    """One Mitsuba built-in shape (or PLY mesh) with a diffuse material."""

    kind: str
    """Mitsuba shape plugin: ``cube``, ``sphere``, ``rectangle`` or ``ply``."""
    name: str
    """XML id, unique within the scene."""
    reflectance: str
    """The XML element that gives the diffuse ``reflectance`` (an ``rgb`` or a texture)."""
    scale: Vec3 = (1.0, 1.0, 1.0)
    """Scale applied to the unit shape first."""
    rotations: tuple[tuple[Vec3, float], ...] = ()
    """(axis, degrees) rotations applied in order after the scale."""
    translate: Vec3 = (0.0, 0.0, 0.0)
    """Translation applied last."""
    filename: str = ""
    """Mesh file next to the XML (``ply`` shapes only)."""


@dataclass(frozen=True)
class Light:
    """A directional emitter."""

    direction: Vec3
    """Direction the light travels (from the light into the scene)."""
    irradiance: Vec3
    """RGB irradiance on a surface facing the light."""


@dataclass(frozen=True)
class Builtin:
    """Everything the generator writes for one built-in scene."""

    name: str
    """Scene name; the files are ``<name>.toml`` and ``<name>.xml``."""
    title: str
    """One line saying what the scene is for (the TOML's header comment)."""
    shapes: tuple[Shape, ...]
    """Geometry."""
    lights: tuple[Light, ...]
    """Directional emitters (key first)."""
    nodes: tuple[Vec3, ...]
    """Node centres, in order."""
    paths: tuple[PathSpec, ...]
    """Camera paths; the first is the default."""
    render: RenderSettings
    """Render settings."""
    meshes: tuple[tuple[str, bytes], ...] = ()
    """(file name, contents) of mesh files the XML refers to."""


def _f(x: float) -> str:
    # 4 decimals keep the files readable; the same formatter writes node centres and path keys,
    # so a key placed on a node parses to exactly the node's centre.
    return repr(round(float(x), 4) + 0.0)


def _v(v) -> str:
    return "[" + ", ".join(_f(x) for x in v) + "]"


def _rgb(c: Vec3) -> str:
    return f'<rgb name="reflectance" value="{", ".join(_f(x) for x in c)}"/>'


def _dir(azimuth: float, elevation: float = 0.0) -> np.ndarray:
    """Unit direction: azimuth degrees clockwise from -Z seen from above (towards +X), elevation up."""
    a, e = math.radians(azimuth), math.radians(elevation)
    return np.array([math.sin(a) * math.cos(e), math.sin(e), -math.cos(a) * math.cos(e)])


def _key(eye, direction, up: Vec3 = (0.0, 1.0, 0.0)) -> Key:
    eye = np.asarray(eye, dtype=float)
    return Key(tuple(eye), tuple(eye + 4.0 * np.asarray(direction, dtype=float)), up)


def _ground(half: float, color: Vec3) -> Shape:
    # rectangle is [-1, 1]^2 in z = 0 facing +Z; -90 degrees about X turns it to face +Y
    return Shape("rectangle", "ground", _rgb(color), (half, half, 1.0), (((1.0, 0.0, 0.0), -90.0),))


def _box(name: str, color: Vec3, size: Vec3, center: Vec3, *, yaw: float = 0.0, tilt: float = 0.0) -> Shape:
    """A box of full extents ``size`` (x width, y height, z depth) tilted about its X then turned about Y."""
    rot = []
    if tilt:
        rot.append(((1.0, 0.0, 0.0), tilt))
    if yaw:
        rot.append(((0.0, 1.0, 0.0), yaw))
    return Shape("cube", name, _rgb(color), tuple(s / 2 for s in size), tuple(rot), center)


def _sphere(name: str, color: Vec3, radius: float, center: Vec3) -> Shape:
    return Shape("sphere", name, _rgb(color), (radius,) * 3, (), center)


# --------------------------------------------------------------------------------------- stonehenge

def _stonehenge() -> Builtin:
    rng = np.random.default_rng(1997)

    def grey() -> Vec3:
        base = 0.42 + rng.uniform(-0.05, 0.05)
        return tuple(base + rng.uniform(-0.03, 0.03, 3) + np.array([0.02, 0.01, -0.02]))

    # one generator in a fixed order: the ring first, then the stones inside it
    shapes = [_ground(30.0, (0.24, 0.36, 0.16)), *_sarsen_circle(rng, grey), *_inner_stones(rng, grey)]
    # sun behind the nodes' right shoulder lights the stone faces the paper path looks at
    lights = (Light(tuple(-_dir(140.0, 40.0)), (4.3, 4.1, 3.7)), Light(tuple(-_dir(-50.0, 30.0)), (1.0, 1.1, 1.3)))
    n0, n1 = (-1.5, 1.7, 0.5), (1.5, 1.7, 0.5)
    return Builtin("stonehenge", "a ruined stone circle like the paper's test model (default scene)",
                   tuple(shapes), lights, (n0, n1), _stonehenge_paths(n0, n1), RenderSettings(256, 64))


def _sarsen_circle(rng: np.random.Generator, grey: Callable[[], Vec3]) -> list[Shape]:
    """The outer ring: 16 uprights, lintels over 11 of the gaps."""
    shapes = []
    n, radius, height = 16, 7.0, 2.2
    # lintels over 11 of the 16 gaps: the missing ones make it a ruin, as the real monument is
    lintel_gaps = {0, 1, 2, 3, 5, 6, 8, 9, 10, 12, 13}
    carried = lintel_gaps | {(g + 1) % n for g in lintel_gaps}
    for i in range(n):
        phi = 360.0 * i / n + rng.uniform(-2.0, 2.0)
        r = radius + rng.uniform(-0.12, 0.12)
        p = r * _dir(phi)
        # a stone faces the centre: its 0.6 m thickness is radial; free stones lean a little
        tilt = 0.0 if i in carried else rng.uniform(3.0, 7.0) * rng.choice([-1.0, 1.0])
        yaw = -phi + rng.uniform(-3.0, 3.0)
        # 0.3 m buried so a leaning stone stays on the ground
        shapes.append(_box(f"upright_{i:02d}", grey(), (1.0, height + 0.3, 0.6),
                           (p[0], (height - 0.3) / 2, p[2]), yaw=yaw, tilt=tilt))
    for g in sorted(lintel_gaps):
        mid = 360.0 * (g + 0.5) / n
        chord = 2 * radius * math.sin(math.pi / n)
        p = radius * math.cos(math.pi / n) * _dir(mid)
        shapes.append(_box(f"lintel_{g:02d}", grey(), (chord + 0.3, 0.45, 0.7),
                           (p[0], height + 0.225, p[2]), yaw=-mid + rng.uniform(-1.5, 1.5)))
    return shapes


def _inner_stones(rng: np.random.Generator, grey: Callable[[], Vec3]) -> list[Shape]:
    """The trilithon horseshoe, the altar and two fallen stones."""
    shapes = []
    # inner horseshoe of taller trilithons on the far (-Z) side, open towards the nodes
    for j, phi in enumerate((-62.0, -20.0, 22.0, 64.0)):
        h = 3.0 if j in (1, 2) else 2.7
        c = 4.3 * _dir(phi)
        tangent = _dir(phi + 90.0)
        for s, side in enumerate((-1.0, 1.0)):
            q = c + side * 0.8 * tangent
            shapes.append(_box(f"trilithon_{j}_{s}", grey(), (0.9, h + 0.3, 0.7), (q[0], (h - 0.3) / 2, q[2]),
                               yaw=-phi + rng.uniform(-2.0, 2.0)))
        shapes.append(_box(f"trilithon_{j}_lintel", grey(), (2.7, 0.45, 0.75), (c[0], h + 0.225, c[2]),
                           yaw=-phi))
    altar = 2.3 * _dir(8.0)
    shapes.append(_box("altar", (0.46, 0.38, 0.33), (2.0, 0.5, 0.8), (altar[0], 0.25, altar[2]), yaw=-8.0))
    fallen = 5.6 * _dir(135.0)
    shapes.append(_box("fallen_stone", grey(), (1.0, 0.6, 2.3), (fallen[0], 0.3, fallen[2]), yaw=20.0))
    fallen = 5.5 * _dir(-115.0)
    shapes.append(_box("fallen_lintel", grey(), (2.9, 0.45, 0.7), (fallen[0], 0.225, fallen[2]), yaw=70.0))
    return shapes


def _stonehenge_paths(n0: Vec3, n1: Vec3) -> tuple[PathSpec, ...]:
    """The paper path along the baseline between the nodes, a short one and an orbit."""
    # look across the baseline (towards -Z, slightly down) at the trilithons and the ring behind them
    look = _dir(0.0, -4.0)
    third = [tuple(np.asarray(n0) + t * (np.asarray(n1) - np.asarray(n0))) for t in (1 / 3, 2 / 3)]
    paper = PathSpec("paper", 250, 60.0, (256, 256),
                     (_key(n0, look), _key(third[0], look), _key(third[1], look), _key(n1, look),
                      _key(n1, _dir(50.0, -4.0))))
    short = PathSpec("short", 6, 60.0, (64, 64), (_key(n0, look), _key((-0.9, 1.7, 0.5), look)))
    arc = [(1.5 * math.cos(a), 1.7, 0.5 + 1.5 * math.sin(a))
           for a in np.radians([180.0, 135.0, 90.0, 45.0, 0.0])]
    target = np.array([0.0, 1.3, -6.5])
    orbit = PathSpec("orbit", 24, 60.0, (128, 128),
                     tuple(_key(e, (target - e) / np.linalg.norm(target - e)) for e in arc))
    return paper, short, orbit


# ----------------------------------------------------------------------------------------- spheres

def _spheres() -> Builtin:
    shapes = (_ground(10.0, (0.5, 0.47, 0.4)),
              # a backdrop wall behind the spheres; it also lifts the scene's bounds above the top node
              Shape("rectangle", "wall", _rgb((0.35, 0.42, 0.55)), (6.0, 3.0, 1.0), (), (0.0, 3.0, -4.0)),
              _sphere("big_red", (0.75, 0.12, 0.1), 1.0, (0.0, 1.0, 1.0)),
              _sphere("blue", (0.12, 0.25, 0.75), 0.6, (-1.3, 0.6, -1.1)),
              _sphere("green", (0.15, 0.6, 0.2), 0.5, (1.4, 0.5, -0.8)),
              _sphere("yellow", (0.8, 0.7, 0.12), 0.4, (0.3, 0.4, -2.4)),
              _sphere("floating_violet", (0.55, 0.2, 0.7), 0.35, (-0.4, 2.3, -1.4)))
    lights = (Light(tuple(-_dir(-30.0, 55.0)), (4.0, 3.85, 3.6)), Light(tuple(-_dir(140.0, 30.0)), (0.9, 1.0, 1.2)))
    top, side = (0.3, 4.6, 0.2), (0.4, 1.3, 5.2)
    aim = np.array([0.0, 0.7, -0.4])

    def at(e) -> Key:
        return _key(e, aim - np.asarray(e))

    mid = tuple(np.asarray(top) + 0.35 * (np.asarray(side) - np.asarray(top)))
    default = PathSpec("default", 12, 60.0, (128, 128), (at(top), at(side)))
    short = PathSpec("short", 4, 60.0, (64, 64), (at(top), at(mid)))
    return Builtin("spheres", "spheres seen from a top node and a side node (paper Figures 3, 9, 14)",
                   shapes, lights, (top, side), (default, short), RenderSettings(128, 64))


# ------------------------------------------------------------------------------------------- torus

def _torus_ply(major: float, minor: float, *, n_major: int = 64, n_minor: int = 32) -> bytes:
    """A binary PLY torus around the Z axis, hue going around the ring as float r, g, b vertex colours."""
    u = np.arange(n_major) * (2 * math.pi / n_major)
    v = np.arange(n_minor) * (2 * math.pi / n_minor)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    normal = np.stack([np.cos(vv) * np.cos(uu), np.cos(vv) * np.sin(uu), np.sin(vv)], axis=-1)
    ring = np.stack([np.cos(uu), np.sin(uu), np.zeros_like(uu)], axis=-1)
    # rounded before the float32 cast so the bytes do not depend on the last bit of libm cos/sin
    pos = np.round(major * ring + minor * normal, 6)
    hue = [colorsys.hsv_to_rgb(h, 0.85, 0.9) for h in u / (2 * math.pi)]
    # Mitsuba keeps integer colours unnormalised: store floats in [0, 1]
    color = np.repeat(np.asarray(hue)[:, None, :], n_minor, axis=1)
    vert = np.concatenate([pos, np.round(normal, 6), np.round(color, 6)], axis=-1).reshape(-1, 9).astype("<f4")
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    a = i * n_minor + j
    b = (i + 1) % n_major * n_minor + j
    c = (i + 1) % n_major * n_minor + (j + 1) % n_minor
    d = i * n_minor + (j + 1) % n_minor
    # (a, b, c) runs along +u then +v: counter-clockwise seen from outside, since du x dv = normal
    tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    faces = np.zeros(len(tri), dtype=[("n", "u1"), ("idx", "<i4", 3)])
    faces["n"], faces["idx"] = 3, tri
    header = (f"ply\nformat binary_little_endian 1.0\ncomment generated by python -m {GENERATED_BY}\n"
              f"element vertex {len(vert)}\n"
              + "".join(f"property float {p}\n" for p in ("x", "y", "z", "nx", "ny", "nz", "r", "g", "b"))
              + f"element face {len(tri)}\nproperty list uchar int vertex_indices\nend_header\n")
    return header.encode("ascii") + vert.tobytes() + faces.tobytes()


def _torus() -> Builtin:
    major, minor = 1.2, 0.45
    center = (0.0, major + minor, 0.0)
    shapes = (_ground(15.0, (0.4, 0.4, 0.38)),
              Shape("ply", "rainbow_torus", '<texture type="mesh_attribute" name="reflectance">'
                    '<string name="name" value="vertex_color"/></texture>', translate=center,
                    filename="torus.ply"),
              _sphere("sphere", (0.85, 0.85, 0.82), 0.7, (2.4, 0.7, 1.2)))
    lights = (Light(tuple(-_dir(-25.0, 45.0)), (4.6, 4.4, 4.1)), Light(tuple(-_dir(160.0, 30.0)), (1.0, 1.0, 1.1)))
    n0, n1 = (0.0, 1.65, 5.0), (-2.2, 1.65, 6.0)
    look = _dir(0.0, -2.0)
    default = PathSpec("default", 24, 60.0, (128, 128),
                       (_key(n0, look), _key(n1, look), _key(n1, _dir(30.0, -2.0))))
    short = PathSpec("short", 4, 60.0, (64, 64), (_key(n0, look), _key((-0.6, 1.65, 5.3), look)))
    return Builtin("torus", "a rainbow torus and a sphere (paper Figures 15-20)", shapes, lights, (n0, n1),
                   (default, short), RenderSettings(128, 64), (("torus.ply", _torus_ply(major, minor)),))


# ----------------------------------------------------------------------------------------- checker

def _checker() -> Builtin:
    checks = ('<texture type="checkerboard" name="reflectance">'
              '<rgb name="color0" value="0.85, 0.85, 0.85"/><rgb name="color1" value="0.04, 0.04, 0.04"/>'
              # the pattern has 2 x 2 checks per unit of uv; uv spans [0, 1] over the square
              '<transform name="to_uv"><scale x="4" y="4"/></transform></texture>')
    shapes = (Shape("rectangle", "checkerboard", checks, (4.0, 4.0, 1.0), (((1.0, 0.0, 0.0), -90.0),)),
              # a wall at the far end gives the scene height, so a node above the square is inside its bounds
              Shape("rectangle", "wall", _rgb((0.3, 0.45, 0.6)), (5.0, 1.5, 1.0), (), (0.0, 1.5, -4.0)))
    lights = (Light(tuple(-_dir(-20.0, 60.0)), (3.6, 3.5, 3.3)), Light(tuple(-_dir(160.0, 35.0)), (0.6, 0.6, 0.7)))
    node = (0.0, 1.0, 3.3)
    look = _dir(0.0, -25.0)
    default = PathSpec("default", 8, 60.0, (128, 128), (_key(node, look), _key((0.3, 1.2, 3.8), look)))
    short = PathSpec("short", 3, 60.0, (64, 64), (_key(node, look), _key((0.1, 1.05, 3.45), look)))
    return Builtin("checker", "an obliquely seen checkerboard square (paper Figure 10, texture perspective)",
                   shapes, lights, (node,), (default, short), RenderSettings(128, 64))


BUILTIN_SCENES = (_stonehenge, _spheres, _torus, _checker)
"""Builders of the built-in scenes; ``stonehenge`` (the first) is the default scene."""


# ------------------------------------------------------------------------------------------ writers

def scene_xml(scene: Builtin) -> str:
    """The Mitsuba 3 XML of a built-in scene (no sensor or integrator: the harness supplies both)."""
    out = ['<?xml version="1.0" encoding="utf-8"?>',
           f"<!-- {scene.name}: {scene.title}. Generated by python -m {GENERATED_BY}; do not edit. -->",
           '<scene version="3.0.0">']
    for light in scene.lights:
        out += ['    <emitter type="directional">',
                f'        <vector name="direction" x="{_f(light.direction[0])}" y="{_f(light.direction[1])}" '
                f'z="{_f(light.direction[2])}"/>',
                f'        <rgb name="irradiance" value="{", ".join(_f(x) for x in light.irradiance)}"/>',
                "    </emitter>"]
    for s in scene.shapes:
        out.append(f'    <shape type="{s.kind}" id="{s.name}">')
        if s.filename:
            out.append(f'        <string name="filename" value="{s.filename}"/>')
        out.append('        <transform name="to_world">')
        if s.scale != (1.0, 1.0, 1.0):
            out.append(f'            <scale x="{_f(s.scale[0])}" y="{_f(s.scale[1])}" z="{_f(s.scale[2])}"/>')
        for axis, angle in s.rotations:
            out.append(f'            <rotate x="{_f(axis[0])}" y="{_f(axis[1])}" z="{_f(axis[2])}" '
                       f'angle="{_f(angle)}"/>')
        out += [f'            <translate x="{_f(s.translate[0])}" y="{_f(s.translate[1])}" '
                f'z="{_f(s.translate[2])}"/>',
                "        </transform>",
                f'        <bsdf type="diffuse">{s.reflectance}</bsdf>',
                "    </shape>"]
    out.append("</scene>")
    return "\n".join(out) + "\n"


def scene_toml(scene: Builtin) -> str:
    """The TOML spec of a built-in scene, in the format ``harness.scene.spec.parse_scene`` reads."""
    r = scene.render
    out = [f"# {scene.name}: {scene.title}.",
           "# Generated by `python -m harness.scene.builtin`; edit harness/scene/builtin.py and rerun it instead of this file.",
           "", "[scene]", f'mitsuba = "{scene.name}.xml"', "", "[render]",
           f"face_resolution = {r.face_resolution}", f"spp = {r.spp}", f'integrator = "{r.integrator}"',
           f"max_depth = {r.max_depth}", f"seed = {r.seed}"]
    for c in scene.nodes:
        out += ["", "[[node]]", f"center = {_v(c)}"]
    for p in scene.paths:
        out += ["", "[[path]]", f'name = "{p.name}"', f"frames = {p.frames}", f"fov = {_f(p.fov)}",
                f"resolution = [{p.resolution[0]}, {p.resolution[1]}]", "keys = ["]
        out += [f"    {{ eye = {_v(k.eye)}, look_at = {_v(k.look_at)}, up = {_v(k.up)} }}," for k in p.keys]
        out.append("]")
    return "\n".join(out) + "\n"


def write_scenes(out_dir: Path) -> list[Path]:
    """Write every built-in scene's TOML, XML and mesh files into ``out_dir``; returns the paths written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for build in BUILTIN_SCENES:
        scene = build()
        files = [(f"{scene.name}.toml", scene_toml(scene).encode()), (f"{scene.name}.xml", scene_xml(scene).encode())]
        for name, data in files + list(scene.meshes):
            path = out_dir / name
            path.write_bytes(data)
            written.append(path)
    return written


def _faces(r: RenderSettings) -> str:
    if r.face_resolution == AUTO:
        return f"auto (at most {r.max_face_resolution} px)"
    return f"{r.face_resolution}x{r.face_resolution}"


def describe_scene(spec: SceneSpec) -> str:
    """A few human-readable lines about a scene: source, render settings, nodes and paths."""
    r = spec.render
    lines = [f"{spec.name}  ({spec.source})",
             f"  mitsuba {spec.mitsuba.name}; faces {_faces(r)}, {r.spp} spp, "
             f"{r.integrator} integrator"]
    lines += [f"  node {i}: centre ({', '.join(f'{x:g}' for x in c)})" for i, c in enumerate(spec.nodes)]
    for i, p in enumerate(spec.paths):
        lines.append(f"  path {p.name}: {p.frames} frames, {p.resolution[0]}x{p.resolution[1]}, "
                     f"fov {p.fov:g}, {len(p.keys)} keys" + ("  (default)" if i == 0 else ""))
    return "\n".join(lines)


def regenerate_scenes(argv: list[str] | None = None) -> int:
    """Regenerate the built-in scene files (``python -m harness.scene.builtin [--out DIR]``)."""
    ap = argparse.ArgumentParser(prog="python -m harness.scene.builtin", description=regenerate_scenes.__doc__)
    ap.add_argument("--out", type=Path, default=SCENES_DIR, help=f"output folder (default {SCENES_DIR})")
    args = ap.parse_args(argv)
    for path in write_scenes(args.out):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(regenerate_scenes())
