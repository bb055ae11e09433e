"""Mitsuba test scenes with closed-form answers: an emitting box room, marker spheres, scene files.

Every colour comes from an area light behind a black BSDF, so a pixel's value is exactly the
radiance of what it sees (no noise at any spp). `write_scene` writes the XML and its scene TOML.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ibr.cubemap import AXIS

ROOM = np.array([3.0, 2.0, 4.0])
"""Half extents of the test room (not a cube, so its edges do not line up with cube-face edges)."""
WALL_RADIANCE = np.array([[0.9, 0.1, 0.1], [0.1, 0.9, 0.1], [0.1, 0.1, 0.9],
                          [0.9, 0.9, 0.1], [0.9, 0.1, 0.9], [0.1, 0.9, 0.9]])
"""Emitted colour of the walls at +X, -X, +Y, -Y, +Z, -Z (same order as the cube faces)."""
_WALL_UP = [(0, 1, 0), (0, 1, 0), (0, 0, 1), (0, 0, 1), (0, 1, 0), (0, 1, 0)]
_WALL_SCALE = [(2, 1), (2, 1), (0, 2), (0, 2), (0, 1), (0, 1)]  # room axes that lookat's local x, y map to


def xml_vec(x) -> str:
    """A vector as Mitsuba XML writes it: "x, y, z" with every digit of each float."""
    return ", ".join(repr(float(a)) for a in x)


def emitter(radiance) -> str:
    """Black BSDF plus an area light: the pixel colour is exactly ``radiance`` (no noise)."""
    return (f'<bsdf type="diffuse"><rgb name="reflectance" value="0"/></bsdf>'
            f'<emitter type="area"><rgb name="radiance" value="{xml_vec(radiance)}"/></emitter>')


def room_xml(omit=()) -> str:
    """Six inward-facing emitting walls around the origin (half extents ``ROOM``), minus ``omit``."""
    out = []
    for w in range(6):
        if w in omit:
            continue
        a, b = _WALL_SCALE[w]
        # Oversized a little so no ray slips between walls at the room's edges.
        sx, sy = ROOM[a] * 1.001, ROOM[b] * 1.001
        origin = AXIS[w] * ROOM[w // 2]
        out.append(f'<shape type="rectangle"><transform name="to_world"><scale x="{sx}" y="{sy}"/>'
                   f'<lookat origin="{xml_vec(origin)}" target="0, 0, 0" up="{xml_vec(_WALL_UP[w])}"/></transform>'
                   f'{emitter(WALL_RADIANCE[w])}</shape>')
    return "\n".join(out)


def markers_xml(center, radius=0.3, dist=2.0) -> str:
    """A small emitting sphere on each of the six axes around ``center``, coloured WALL_RADIANCE[k]."""
    centres = np.asarray(center) + dist * AXIS
    return "\n".join(f'<shape type="sphere"><point name="center" value="{xml_vec(centres[k])}"/>'
                     f'<float name="radius" value="{radius}"/>{emitter(WALL_RADIANCE[k])}</shape>'
                     for k in range(6))


def write_scene(folder: Path, shapes: str, *, nodes, paths=None, face_resolution=16, spp=4,
                integrator="direct", name="scene"):
    """Write ``<name>.xml`` and ``<name>.toml`` into ``folder``; returns the TOML path."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.xml").write_text(f'<scene version="3.0.0">\n{shapes}\n</scene>\n')
    paths = paths or [{"name": "main", "frames": 2, "fov": 60.0, "resolution": [24, 16],
                       "keys": [((0.2, 0.1, 0.0), (0.2, 0.1, 1.0)), ((0.4, 0.1, 0.3), (1.0, 0.1, 1.0))]}]
    lines = [f'[scene]\nmitsuba = "{name}.xml"\n',
             f'[render]\nface_resolution = {face_resolution}\nspp = {spp}\nintegrator = "{integrator}"\n']
    for c in nodes:
        lines.append(f"[[node]]\ncenter = [{xml_vec(c)}]\n")
    for p in paths:
        keys = ", ".join(f"{{eye = [{xml_vec(e)}], look_at = [{xml_vec(t)}]}}" for e, t in p["keys"])
        lines.append(f'[[path]]\nname = "{p["name"]}"\nframes = {p["frames"]}\nfov = {p["fov"]}\n'
                     f'resolution = {list(p["resolution"])}\nkeys = [{keys}]\n')
    toml = folder / f"{name}.toml"
    toml.write_text("\n".join(lines))
    return toml


def room_depth(center, dirs) -> tuple[np.ndarray, np.ndarray]:
    """Analytic distance along ``dirs`` (major component +-1, so it is the planar depth) to the room,
    and which wall (0..5 in cube-face order) each ray hits."""
    c = np.asarray(center)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dirs > 0, (ROOM - c) / dirs, np.where(dirs < 0, (-ROOM - c) / dirs, np.inf))
    axis = np.argmin(t, axis=-1)
    wall = 2 * axis + (np.take_along_axis(dirs, axis[..., None], -1)[..., 0] < 0)
    return t.min(axis=-1), wall


# ---- the command-line tests' scene: the room, two nodes, two short paths ---------------------

PATHS = [{"name": "short", "frames": 3, "fov": 40.0, "resolution": [24, 16],
          "keys": [((0, 0, 0.5), (0, 0.1, 3)), ((0.3, 0.2, 0.8), (0.5, 0.2, 4))]},
         {"name": "turn", "frames": 2, "fov": 60.0, "resolution": [24, 16],
          "keys": [((0, 0, 0), (1, 0, 0)), ((0, 0, 0), (0, 0, 1))]}]
"""Two short paths inside the room, as `write_scene` takes them."""
NODES = [(0.3, -0.2, 0.5), (0.0, 0.1, -0.5)]
"""Two node centres inside the room (`room_xml`)."""


# ---- node placement's scenes: boxes beside a walk, and a wall the path walks around -------------

def box_xml(lo, hi, radiance=(0.5, 0.5, 0.5)) -> str:
    """A closed emitting box (Mitsuba's ``cube``) spanning corners ``lo`` and ``hi``."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    half, mid = (hi - lo) / 2, (hi + lo) / 2
    return (f'<shape type="cube"><transform name="to_world"><scale value="{xml_vec(half)}"/>'
            f'<translate value="{xml_vec(mid)}"/></transform>{emitter(radiance)}</shape>')


BESIDE_BOXES = [((x - 0.3, -0.6, 0.32), (x + 0.3, 0.6, 0.8)) for x in (-1.5, 0.0, 1.5)]
"""Boxes (lo, hi) behind `BESIDE_PATH`'s cameras (out of view, so the scene scale is the room's), where
candidates offset from the walk by a tenth of the scale fall."""
BESIDE_PATH = {"name": "walk", "frames": 8, "fov": 60.0, "resolution": [24, 16],
               "keys": [((-2.0, 0.0, 0.0), (-2.0, -0.2, -4.0)), ((2.0, 0.0, 0.0), (2.0, -0.2, -4.0))]}
"""A straight walk along x between the boxes, looking at the room's -Z wall."""

WALL_BOX = ((-1.5, -2.0, -0.1), (1.5, 0.6, 0.1))
"""A wall across the room (lo, hi): floor to above the eyes, open at both ends."""
BEHIND = ((-0.4, -1.3, -1.8), (0.4, -0.5, -1.0))
"""A box behind the wall (lo, hi): what the path sees only once it has walked around the wall."""
AROUND_PATH = {"name": "around", "frames": 9, "fov": 60.0, "resolution": [24, 16],
               "keys": [((0.0, -0.5, 2.6), (0.0, -0.9, -1.4)), ((2.4, -0.5, 0.0), (0.0, -0.9, -1.4)),
                        ((1.2, -0.5, -2.6), (0.0, -0.9, -1.4))]}
"""From in front of the wall, around its +x end, to behind it, always facing the box behind it."""


def beside_boxes_scene(folder: Path, **kwargs) -> Path:
    """The room with `BESIDE_BOXES` and `BESIDE_PATH` (one node at the path's start); returns the TOML."""
    shapes = room_xml() + "\n" + "\n".join(box_xml(lo, hi) for lo, hi in BESIDE_BOXES)
    return write_scene(folder, shapes, nodes=[(-2.0, 0.0, 0.0)], paths=[BESIDE_PATH], name="beside", **kwargs)


def around_wall_scene(folder: Path, **kwargs) -> Path:
    """The room with `WALL_BOX`, the box `BEHIND` it and `AROUND_PATH`; returns the TOML."""
    shapes = "\n".join([room_xml(), box_xml(*WALL_BOX, radiance=(0.2, 0.2, 0.6)),
                        box_xml(*BEHIND, radiance=(0.9, 0.6, 0.1))])
    return write_scene(folder, shapes, nodes=[(0.0, -0.5, 2.6)], paths=[AROUND_PATH], name="around", **kwargs)


def referenced_files(xml: Path) -> list[Path]:
    """Files a Mitsuba XML loads besides itself, as the scene hash finds them: includes (recursively), then the
    files plugins name (`harness.scene.files.scene_files`)."""
    from harness.scene.files import scene_files

    files = scene_files(xml)
    return [*files.includes, *files.data]


def scene_bounds(spec, *, variant: str) -> tuple[np.ndarray, np.ndarray]:
    """The scene's bounding box (min corner, max corner), as Mitsuba loads ``spec``'s scene for ``variant``."""
    from harness.render.mitsuba import loaded_scene

    loaded = loaded_scene(spec, variant)
    return loaded.lo.copy(), loaded.hi.copy()
