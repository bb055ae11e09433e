"""Scene specifications: a Mitsuba 3 XML scene plus nodes, camera paths and render settings (TOML).

Parsing is strict: an unknown key, a value of the wrong type or out of range, or a name that is not
a plain file name raises `UserError` naming the problem and the fix. Loading never builds a path's
cameras, so a long path costs nothing until it is asked for.
"""
from __future__ import annotations

import difflib
import math
import os
import reprlib
import tomllib
import warnings
from dataclasses import MISSING, dataclass, fields, replace
from pathlib import Path, PureWindowsPath
from typing import Any, Callable

import numpy as np

from harness import REPO_ROOT
from harness.errors import UserError
from harness.scene.sensor import UP_WARN_DEG, UpAxisWarning, roll_deg, sensor_up
from ibr.camera import Camera
from ibr.errors import InputError
from ibr.files import TEXT_LIMIT, XML_LIMIT, check_regular, read_text

SCENES_DIR = REPO_ROOT / "scenes"
INTEGRATORS = ("direct", "path")
AUTO = "auto"
"""``face_resolution`` that sizes each node's faces for the views it serves."""

MAX_FRAMES = 100_000
"""Most frames a path may have: far more than an evaluation needs (the paper's walk has 250), few
enough that a typo such as an extra zero fails at load time instead of starting hours of renders."""
MAX_RESOLUTION = 16_384
"""Largest cube face size and path image width or height: the largest texture and render buffer
every OpenGL 4.1+ implementation must support (the reprojection needs 4.3). Whether the images fit
in memory is checked separately by the command line."""
MAX_SPP = 2**32 - 1
"""Most samples per pixel: ``mi.render`` takes ``spp`` as a 32-bit unsigned integer."""
MAX_DEPTH = 1024
"""Longest path for the ``path`` integrator; longer paths change nothing visible in these scenes.
Mitsuba's -1 (unbounded) is not accepted: render times must stay bounded."""
MAX_SEED = 2**32 - 2
"""Largest sampler seed: ``mi.render`` takes ``seed`` as a 32-bit unsigned integer, and the noise
floor renders each frame a second time with ``seed + 1``, which must fit too."""
_SLERP_EPS = 1e-9
"""Angle (radians) under which two directions count as equal, or as opposite, for slerp."""


@dataclass(frozen=True)
class RenderSettings:
    """How reference images are rendered."""

    face_resolution: int | str = 128
    """Cube face size in pixels, or `AUTO`: per node, the size its finest view needs
    (`harness.render.plan.node_face_sizes`)."""
    max_face_resolution: int = 1024
    """Largest face size `AUTO` picks (memory may lower it: `harness.outputs.preflight.fit_memory`)."""
    spp: int = 64
    """Colour samples per pixel for cube maps and ground truth."""
    integrator: str = "direct"
    """Mitsuba integrator for colour (``direct`` or ``path``); the scene's own is ignored."""
    max_depth: int = 6
    """Path length limit for the ``path`` integrator."""
    seed: int = 0
    """Sampler seed for colour renders (the noise floor uses another)."""


@dataclass(frozen=True)
class Key:
    """One key pose of a camera path."""

    eye: tuple[float, float, float]
    """Camera position."""
    look_at: tuple[float, float, float]
    """Point the camera looks at."""
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    """Approximate up vector."""


@dataclass(frozen=True)
class PathSpec:
    """A named camera path: keys spaced evenly over the frames."""

    name: str
    """Path name, unique within its scene."""
    frames: int
    """Number of frames."""
    fov: float
    """Horizontal field of view, degrees."""
    resolution: tuple[int, int]
    """Output (width, height) in pixels."""
    keys: tuple[Key, ...]
    """Key poses; eyes are interpolated linearly, directions by slerp."""

    def cameras(self) -> list[Camera]:
        """The camera of every frame."""
        return [self.camera(i) for i in range(self.frames)]

    def camera(self, frame: int) -> Camera:
        """The camera of frame ``frame`` (0-based)."""
        if not 0 <= frame < self.frames:
            raise UserError(f"path {self.name!r} has frames 0..{self.frames - 1}, asked for {frame}")
        w, h = self.resolution
        if len(self.keys) == 1 or self.frames == 1:
            k = self.keys[0]
            return Camera.look_at(k.eye, k.look_at, k.up, fov=self.fov, width=w, height=h)
        x = frame / (self.frames - 1) * (len(self.keys) - 1)
        i = min(int(math.floor(x)), len(self.keys) - 2)
        t = x - i
        a, b = self.keys[i], self.keys[i + 1]
        eye = (1 - t) * np.asarray(a.eye) + t * np.asarray(b.eye)
        fwd = _slerp(_forward(a), _forward(b), t)
        up = _slerp(_unit(np.asarray(a.up, dtype=float)), _unit(np.asarray(b.up, dtype=float)), t)
        try:
            return Camera(tuple(eye), tuple(fwd), tuple(up), self.fov, w, h)
        except InputError as e:  # the interpolated up can line up with the view between two keys
            raise UserError(f"path {self.name!r} frame {frame}: {e}; or add a key between keys {i} and {i + 1}") \
                from None


@dataclass(frozen=True)
class SceneSpec:
    """Everything needed to render a scene's references and evaluate it."""

    name: str
    """Scene name (built-in name or the TOML file's stem)."""
    source: Path
    """The TOML file the spec came from."""
    mitsuba: Path
    """The Mitsuba 3 XML scene file."""
    render: RenderSettings
    """Render settings."""
    nodes: tuple[tuple[float, float, float], ...]
    """Node (cube map) centres, in order; node k is ``nodes/<k>.exr``."""
    paths: tuple[PathSpec, ...]
    """Camera paths; the first is the default."""
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    """The scene's up axis, unit length: ``[scene] up``, else its Mitsuba sensor's (`harness.scene.sensor`), else +Y.
    Path keys without an ``up`` take it."""

    def path(self, name: str | None) -> PathSpec:
        """The path called ``name`` (the default path for None)."""
        if name is None:
            return self.paths[0]
        for p in self.paths:
            if p.name == name:
                return p
        raise UserError(f"scene {self.name!r} has no path {name!r}; choose one of: "
                        + ", ".join(p.name for p in self.paths))


SCENE_FILE_KEYS = ("scene", "render", "node", "path")
"""The tables of a scene TOML."""
SCENE_KEYS = ("mitsuba", "up")
"""Keys of ``[scene]``."""
NODE_KEYS = ("center",)
"""Keys of each ``[[node]]``."""
RENDER_KEYS = tuple(f.name for f in fields(RenderSettings))
"""Keys of ``[render]``: the `RenderSettings` fields, each optional."""
PATH_KEYS = tuple(f.name for f in fields(PathSpec))
"""Keys of each ``[[path]]``: the `PathSpec` fields."""
PATH_DEFAULTS: dict[str, Any] = {"frames": 30, "fov": 60.0, "resolution": (128, 128)}
"""Values of the ``[[path]]`` keys that may be left out."""
KEY_KEYS = tuple(f.name for f in fields(Key))
"""Keys of each entry of a path's ``keys``: the `Key` fields."""
_KEY_REQUIRED = tuple(f.name for f in fields(Key) if f.default is MISSING)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    if n == 0 or not np.isfinite(n):
        raise UserError(f"path key has a zero or non-finite direction {tuple(v.tolist())}; make look_at differ from eye")
    return v / n


def _forward(key: Key) -> np.ndarray:
    return _unit(np.asarray(key.look_at) - np.asarray(key.eye))


def _opposite(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether unit vectors ``a`` and ``b`` are opposite: slerp has no unique arc between them."""
    return math.pi - math.acos(float(np.clip(a @ b, -1.0, 1.0))) < _SLERP_EPS


def _slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    om = math.acos(float(np.clip(a @ b, -1.0, 1.0)))
    if om < _SLERP_EPS:
        return a
    if _opposite(a, b):  # parsed specs never get here (_check_turns); hand-built PathSpecs can
        raise UserError("consecutive path keys have opposite view or up directions; add a key between them")
    return (math.sin((1 - t) * om) * a + math.sin(t * om) * b) / math.sin(om)


BUILTIN_SUITE = SCENES_DIR / "suite.toml"
"""The suite of the built-in scenes (`harness.suite`): in ``scenes/``, but not a scene."""


def builtin_names() -> list[str]:
    """Names of the built-in scenes (the TOML files in ``scenes/`` but `BUILTIN_SUITE`)."""
    return sorted(p.stem for p in SCENES_DIR.glob("*.toml") if p.name != BUILTIN_SUITE.name)


def load_scene(name_or_path: str | Path) -> SceneSpec:
    """Load a built-in scene by name, or a scene TOML file by path."""
    p = Path(name_or_path)
    if p.suffix != ".toml":
        if str(name_or_path) not in builtin_names():
            raise UserError(f"unknown scene {str(name_or_path)!r}: give a scene TOML file or one of "
                            + ", ".join(builtin_names()))
        p = SCENES_DIR / f"{name_or_path}.toml"
    return parse_scene(read_toml(p, "scene file"), p)


def read_toml(p: Path, what: str) -> dict:
    """The TOML document in ``p`` (``what`` it is, for the message); UserError if it is missing, unreadable,
    malformed or not a regular file of at most `ibr.files.TEXT_LIMIT` bytes."""
    try:
        return tomllib.loads(read_text(p, what=what, limit=TEXT_LIMIT, error=UserError))
    except FileNotFoundError:
        raise UserError(f"{what} {p} does not exist; check the path") from None
    except OSError as e:
        raise UserError(f"{what} {p} cannot be read ({e.strerror}); check the path and its permissions") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{p}: malformed TOML ({e}); fix the syntax") from None


def plain_name(name: object, what: str) -> str:
    """``name`` if it can be used as one folder or file name as it is, else raise `UserError`.

    Parameters
    ----------
    name
        The name, e.g. a scene or path name from a spec.
    what
        What the name is, for the message (``"path name"``).

    Returns
    -------
    str
        ``name``, unchanged: not empty, no path separator, no control character, not starting with
        ``.`` (so neither ``.``, ``..`` nor a hidden file), not absolute and not a drive.
    """
    if not isinstance(name, str):
        raise UserError(f"{what} must be a string, got {_show(name)}")
    if not name:
        problem = "is empty"
    elif _has_control(name):
        problem = "contains a control character"
    elif any(s and s in name for s in ("/", "\\", os.sep, os.altsep)):
        problem = "contains a path separator"
    elif name.startswith("."):
        problem = "starts with '.'"
    elif os.path.isabs(name) or PureWindowsPath(name).drive:
        problem = "is an absolute path or a drive"
    else:
        return name
    raise UserError(f"{what} {name!r} {problem}, but it becomes a folder or file name; "
                    "rename it to a plain name such as 'my-scene_2'")


def _has_control(s: str) -> bool:
    return any(ord(c) < 32 or ord(c) == 127 for c in s)


def _show(v: object) -> str:
    """``repr(v)``, shortened: a message must stay one readable line."""
    return reprlib.repr(v)


def check_keys(table: dict, valid: tuple[str, ...], where: str) -> None:
    """Raise naming every key of ``table`` not in ``valid``, each with the nearest valid key."""
    unknown = sorted(str(k) for k in table if k not in valid)
    if unknown:
        named = []
        for k in unknown:
            close = difflib.get_close_matches(k, valid, n=1)
            named.append(f"{k!r} (did you mean {close[0]!r}?)" if close else repr(k))
        raise UserError(f"{where}: unknown key {', '.join(named)}; valid keys are {', '.join(valid)}")


def toml_table(v: object, what: str) -> dict:
    """``v``, a TOML table; raise naming ``what`` if it is something else."""
    if not isinstance(v, dict):
        raise UserError(f"{what} must be a table, got {_show(v)}")
    return v


def toml_tables(v: object, what: str, example: str) -> list[dict]:
    """``v``, an array of TOML tables; raise naming ``what`` with ``example`` if it is something else."""
    if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
        raise UserError(f"{what} must be an array of tables ({example}), got {_show(v)}")
    return v


def _number(v: object) -> float | None:
    """``v`` as a finite float if it is an int or float (not a bool), else None."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        x = float(v)
    except OverflowError:  # TOML integers have no size limit
        return None
    return x if math.isfinite(x) else None


def toml_vec3(v: object, what: str) -> tuple[float, float, float]:
    """``v``, three finite numbers, as floats; raise naming ``what`` if it is something else."""
    t = tuple(_number(x) for x in v) if isinstance(v, (list, tuple)) else ()
    if len(t) != 3 or None in t:
        raise UserError(f"{what} must be 3 finite numbers like [0.0, 1.0, 0.0], got {_show(v)}")
    return t


def _int_in(v: object, lo: int, hi: int, what: str, why: str = "") -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise UserError(f"{what} must be an integer from {lo} to {hi}{why}, got {_show(v)}")
    return v


def _integrator(v: object, what: str) -> str:
    if not isinstance(v, str) or v not in INTEGRATORS:
        raise UserError(f"{what} must be one of the strings {', '.join(map(repr, INTEGRATORS))}, got {_show(v)}")
    return v


def _face_resolution(v: object, what: str) -> int | str:
    if v == AUTO:
        return AUTO
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_RESOLUTION:
        raise UserError(f'{what} must be an integer from 1 to {MAX_RESOLUTION} or "{AUTO}", got {_show(v)}')
    return v


RENDER_CHECKS: dict[str, Callable[[object, str], Any]] = {
    "face_resolution": _face_resolution,
    "max_face_resolution": lambda v, w: _int_in(v, 2, MAX_RESOLUTION, w),
    "spp": lambda v, w: _int_in(v, 1, MAX_SPP, w),
    "integrator": _integrator,
    "max_depth": lambda v, w: _int_in(v, 1, MAX_DEPTH, w),
    "seed": lambda v, w: _int_in(v, 0, MAX_SEED, w, " (Mitsuba seeds are 32-bit and the noise floor uses seed + 1)"),
}
"""The check of each `RENDER_KEYS` value; each returns the value."""


def parse_scene(data: dict, source: Path) -> SceneSpec:
    """Validate a parsed scene TOML.

    Parameters
    ----------
    data
        The parsed TOML document.
    source
        The TOML file: its stem is the scene name and ``[scene] mitsuba`` is relative to its folder.

    Returns
    -------
    SceneSpec
        The scene; no camera of any path has been built.
    """
    source = Path(source)
    where = str(source)
    name = plain_name(source.stem, f"{where}: the scene name (the file name without .toml)")
    check_keys(toml_table(data, where), SCENE_FILE_KEYS, f"{where}: top level")
    if "scene" not in data:
        raise UserError(f'{where}: needs a [scene] table with mitsuba = "file.xml"')
    xml = _parse_mitsuba(data["scene"], source, where)
    up = _scene_up(data["scene"], xml, where)
    render = _parse_render(data.get("render", {}), where)
    nodes = _parse_nodes(data.get("node", []), where)
    tables = toml_tables(data.get("path", []), f"{where}: path", "[[path]] with name, frames and keys")
    if not tables:
        raise UserError(f"{where}: needs at least one [[path]] with name, frames and keys")
    paths: list[PathSpec] = []
    for i, table in enumerate(tables):
        p = _parse_path(table, i, where, up)
        # Path names become truth/<name> folders, which coincide on case-insensitive file systems.
        same = [q.name for q in paths if q.name.casefold() == p.name.casefold()]
        if same:
            raise UserError(f"{where}: path names {same[0]!r} and {p.name!r} would share a folder "
                            "(names are compared ignoring case); rename one")
        paths.append(p)
    return SceneSpec(name, source.resolve(), xml, render, nodes, tuple(paths), up)


def _scene_up(scene: dict, xml: Path, where: str) -> tuple[float, float, float]:
    """``[scene] up`` (unit length), else the Mitsuba sensor's up, else +Y."""
    if "up" in scene:
        up = np.asarray(toml_vec3(scene["up"], f"{where}: [scene] up"), dtype=np.float64)
        if not np.linalg.norm(up) > 0:
            raise UserError(f"{where}: [scene] up must not be zero; give the scene's up axis, e.g. [0, 0, 1]")
        return tuple(float(x) for x in up / np.linalg.norm(up))
    return sensor_up(xml) or (0.0, 1.0, 0.0)


def _parse_mitsuba(scene: object, source: Path, where: str) -> Path:
    scene = toml_table(scene, f"{where}: [scene]")
    check_keys(scene, SCENE_KEYS, f"{where}: [scene]")
    m = scene.get("mitsuba")
    if not isinstance(m, str) or not m or _has_control(m):
        raise UserError(f'{where}: [scene] needs mitsuba = "file.xml" (relative to the TOML file), got {_show(m)}')
    xml = (source.parent / m).resolve()
    if not xml.exists():
        raise UserError(f"{where}: Mitsuba scene {xml} does not exist; fix [scene] mitsuba")
    check_regular(xml, what="Mitsuba scene", limit=XML_LIMIT, error=UserError)
    return xml


def _parse_render(r: object, where: str) -> RenderSettings:
    r = toml_table(r, f"{where}: [render]")
    check_keys(r, RENDER_KEYS, f"{where}: [render]")
    return RenderSettings(**{k: RENDER_CHECKS[k](v, f"{where}: render.{k}") for k, v in r.items()})


def _parse_nodes(v: object, where: str) -> tuple[tuple[float, float, float], ...]:
    nodes = toml_tables(v, f"{where}: node", "[[node]] with center = [x, y, z], not [node]")
    if not nodes:
        raise UserError(f"{where}: needs at least one [[node]] with center = [x, y, z]")
    for i, n in enumerate(nodes):
        check_keys(n, NODE_KEYS, f"{where}: node {i}")
    return tuple(toml_vec3(n.get("center"), f"{where}: node {i} center") for i, n in enumerate(nodes))


def _parse_path(p: dict, i: int, where: str, up: tuple[float, float, float]) -> PathSpec:
    w = f"{where}: path {i}"
    check_keys(p, PATH_KEYS, w)
    if "name" not in p:
        raise UserError(f'{w}: needs name = "..."')
    name = plain_name(p["name"], f"{w}: name")
    w = f"{where}: path {name!r}"
    v = PATH_DEFAULTS | p
    frames = _int_in(v["frames"], 1, MAX_FRAMES, f"{w}: frames", " (split a longer walk into several paths)")
    fov = _number(v["fov"])
    if fov is None or not 0 < fov < 180:
        raise UserError(f"{w}: fov must be a number of degrees in (0, 180), got {_show(v['fov'])}")
    res = v["resolution"]
    if not isinstance(res, (list, tuple)) or len(res) != 2:
        raise UserError(f"{w}: resolution must be [width, height], got {_show(res)}")
    res = (_int_in(res[0], 1, MAX_RESOLUTION, f"{w}: resolution width"),
           _int_in(res[1], 1, MAX_RESOLUTION, f"{w}: resolution height"))
    example = "keys = [{eye = [...], look_at = [...]}, ...]"
    keys = tuple(_parse_key(k, j, w, fov, res, up) for j, k in enumerate(toml_tables(p.get("keys", []), f"{w}: keys",
                                                                                 example)))
    if not keys:
        raise UserError(f"{w}: needs {example}")
    _check_turns(keys, w)
    _warn_far_up(keys, up, w)
    return PathSpec(name, frames, fov, res, keys)


def _parse_key(k: dict, j: int, w: str, fov: float, res: tuple[int, int], up: tuple[float, float, float]) -> Key:
    where = f"{w}: key {j}"
    check_keys(k, KEY_KEYS, where)
    if any(n not in k for n in _KEY_REQUIRED):
        raise UserError(f"{where}: needs {' and '.join(_KEY_REQUIRED)}, like {{eye = [0, 0, 0], look_at = [0, 0, 1]}}")
    key = Key(**({"up": up} | {n: toml_vec3(v, f"{where} {n}") for n, v in k.items()}))
    if key.look_at == key.eye:
        raise UserError(f"{where}: look_at is the eye {key.eye}; make it the point the camera faces")
    # The key's own camera: Camera decides which directions and ups it takes (one that overflows
    # is rejected there, so numpy need not warn about it).
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            Camera.look_at(key.eye, key.look_at, key.up, fov=fov, width=res[0], height=res[1])
    except InputError as e:
        raise UserError(f"{where} (eye {key.eye}, look_at {key.look_at}, up {key.up}) gives no camera: {e}") \
            from None
    return key


def _warn_far_up(keys: tuple[Key, ...], up: tuple[float, float, float], w: str) -> None:
    """`UpAxisWarning` (once per path) when a key's camera is rolled more than `UP_WARN_DEG` from the scene's up."""
    for j, k in enumerate(keys):
        roll = roll_deg(_forward(k), k.up, up)
        if roll is not None and roll > UP_WARN_DEG:
            warnings.warn(f"{w}: key {j}'s up {tuple(k.up)} rolls its camera {roll:.0f} degrees from the scene's up "
                          f"{tuple(round(x, 6) for x in up)}; leave up out to take the scene's, or set [scene] up",
                          UpAxisWarning, stacklevel=2)
            return


def _check_turns(keys: tuple[Key, ...], w: str) -> None:
    """Reject consecutive keys whose views or ups are opposite: slerp cannot turn between them.

    This checks on the keys what building every frame's camera would, without building any.
    """
    for j, (a, b) in enumerate(zip(keys, keys[1:])):
        ups = _unit(np.asarray(a.up, dtype=float)), _unit(np.asarray(b.up, dtype=float))
        for what, (u, v) in (("view", (_forward(a), _forward(b))), ("up", ups)):
            if _opposite(u, v):
                raise UserError(f"{w}: keys {j} and {j + 1} have opposite {what} directions, so the turn "
                                "between them is ambiguous; add a key between them")


def with_settings(spec: SceneSpec, **overrides) -> SceneSpec:
    """The spec with render settings overridden (e.g. ``face_resolution=64``; None keeps the scene's own).

    Each override passes the check a ``[render]`` value of a scene file passes.
    """
    check_keys(overrides, RENDER_KEYS, "render setting override")
    given = {k: RENDER_CHECKS[k](v, f"--{k.replace('_', '-')}") for k, v in overrides.items() if v is not None}
    return replace(spec, render=replace(spec.render, **given))
