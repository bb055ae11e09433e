"""Scene specifications: a Mitsuba 3 XML scene plus nodes, camera paths and render settings (TOML)."""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.errors import UserError
from ibr.camera import Camera

SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"
INTEGRATORS = ("direct", "path")


@dataclass(frozen=True)
class RenderSettings:
    """How reference images are rendered."""

    face_resolution: int = 128
    """Cube face size in pixels."""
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
        ea, eb = np.asarray(a.eye), np.asarray(b.eye)
        eye = (1 - t) * ea + t * eb
        fwd = _slerp(_unit(np.asarray(a.look_at) - ea), _unit(np.asarray(b.look_at) - eb), t)
        up = _slerp(_unit(np.asarray(a.up, dtype=float)), _unit(np.asarray(b.up, dtype=float)), t)
        return Camera(tuple(eye), tuple(fwd), tuple(up), self.fov, w, h)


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

    def path(self, name: str | None) -> PathSpec:
        """The path called ``name`` (the default path for None)."""
        if name is None:
            return self.paths[0]
        for p in self.paths:
            if p.name == name:
                return p
        raise UserError(f"scene {self.name!r} has no path {name!r}; choose one of: "
                        + ", ".join(p.name for p in self.paths))


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    if n == 0 or not np.isfinite(n):
        raise UserError(f"path key has a zero or non-finite direction {tuple(v)}; make look_at differ from eye")
    return v / n


def _slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    dot = float(np.clip(a @ b, -1.0, 1.0))
    om = math.acos(dot)
    if om < 1e-9:
        return a
    if math.pi - om < 1e-9:
        raise UserError("consecutive path keys look in opposite directions; add a key between them")
    return (math.sin((1 - t) * om) * a + math.sin(t * om) * b) / math.sin(om)


def builtin_names() -> list[str]:
    """Names of the built-in scenes (the TOML files in ``scenes/``)."""
    return sorted(p.stem for p in SCENES_DIR.glob("*.toml"))


def load_scene(name_or_path: str | Path) -> SceneSpec:
    """Load a built-in scene by name, or a scene TOML file by path."""
    p = Path(name_or_path)
    if p.suffix != ".toml":
        if str(name_or_path) not in builtin_names():
            raise UserError(f"unknown scene {str(name_or_path)!r}: give a scene TOML file or one of "
                            + ", ".join(builtin_names()))
        p = SCENES_DIR / f"{name_or_path}.toml"
    if not p.is_file():
        raise UserError(f"scene file {p} does not exist; check the path")
    try:
        data = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{p}: malformed TOML ({e}); fix the syntax") from None
    return parse_scene(data, p)


def _vec3(v, what: str) -> tuple[float, float, float]:
    try:
        t = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        t = ()
    if len(t) != 3 or not all(math.isfinite(x) for x in t):
        raise UserError(f"{what} must be 3 finite numbers, got {v!r}")
    return t


def _positive_int(v, what: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
        raise UserError(f"{what} must be a positive integer, got {v!r}")
    return v


def parse_scene(data: dict, source: Path) -> SceneSpec:
    """Validate a parsed scene TOML; paths inside it are relative to ``source``."""
    where = str(source)
    scene = data.get("scene")
    if not isinstance(scene, dict) or "mitsuba" not in scene:
        raise UserError(f"{where}: needs a [scene] table with mitsuba = \"file.xml\"")
    xml = (source.parent / str(scene["mitsuba"])).resolve()
    if not xml.is_file():
        raise UserError(f"{where}: Mitsuba scene {xml} does not exist; fix [scene] mitsuba")
    r = data.get("render", {})
    if not isinstance(r, dict):
        raise UserError(f"{where}: [render] must be a table")
    unknown = set(r) - {"face_resolution", "spp", "integrator", "max_depth", "seed"}
    if unknown:
        raise UserError(f"{where}: unknown [render] field(s) {', '.join(sorted(unknown))}")
    render = RenderSettings(
        face_resolution=_positive_int(r.get("face_resolution", 128), f"{where}: render.face_resolution"),
        spp=_positive_int(r.get("spp", 64), f"{where}: render.spp"),
        integrator=str(r.get("integrator", "direct")),
        max_depth=_positive_int(r.get("max_depth", 6), f"{where}: render.max_depth"),
        seed=int(r.get("seed", 0)))
    if render.integrator not in INTEGRATORS:
        raise UserError(f"{where}: render.integrator must be one of {', '.join(INTEGRATORS)}, "
                        f"got {render.integrator!r}")
    nodes = data.get("node", [])
    if not isinstance(nodes, list) or not nodes:
        raise UserError(f"{where}: needs at least one [[node]] with center = [x, y, z]")
    centers = tuple(_vec3(n.get("center") if isinstance(n, dict) else None, f"{where}: node {i} center")
                    for i, n in enumerate(nodes))
    paths = []
    for i, p in enumerate(data.get("path", [])):
        w = f"{where}: path {i}"
        if not isinstance(p, dict) or not isinstance(p.get("name"), str) or not p["name"]:
            raise UserError(f"{w}: needs name = \"...\"")
        w = f"{where}: path {p['name']!r}"
        fov = p.get("fov", 60.0)
        if not isinstance(fov, (int, float)) or not 0 < fov < 180:
            raise UserError(f"{w}: fov must be in (0, 180) degrees, got {fov!r}")
        res = p.get("resolution", [128, 128])
        if not isinstance(res, list) or len(res) != 2:
            raise UserError(f"{w}: resolution must be [width, height], got {res!r}")
        res = (_positive_int(res[0], f"{w}: resolution width"), _positive_int(res[1], f"{w}: resolution height"))
        keys = []
        for j, k in enumerate(p.get("keys", [])):
            if not isinstance(k, dict) or "eye" not in k or "look_at" not in k:
                raise UserError(f"{w}: key {j} needs eye and look_at")
            key = Key(_vec3(k["eye"], f"{w}: key {j} eye"), _vec3(k["look_at"], f"{w}: key {j} look_at"),
                      _vec3(k.get("up", (0.0, 1.0, 0.0)), f"{w}: key {j} up"))
            d = np.subtract(key.look_at, key.eye)
            if np.linalg.norm(d) == 0 or np.linalg.norm(np.cross(d, key.up)) < 1e-9 * np.linalg.norm(d):
                raise UserError(f"{w}: key {j} looks along its up vector or at its own eye; change look_at or up")
            keys.append(key)
        if not keys:
            raise UserError(f"{w}: needs keys = [{{eye = [...], look_at = [...]}}, ...]")
        if any(q.name == p["name"] for q in paths):
            raise UserError(f"{w}: the name is used twice; rename one")
        paths.append(PathSpec(p["name"], _positive_int(p.get("frames", 30), f"{w}: frames"), float(fov),
                              res, tuple(keys)))
    if not paths:
        raise UserError(f"{where}: needs at least one [[path]] with name, frames and keys")
    for path in paths:  # slerp fails loudly on opposite keys: surface it at load time
        path.cameras()
    return SceneSpec(source.stem, source.resolve(), xml, render, centers, tuple(paths))
