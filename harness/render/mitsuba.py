"""Reference renders with Mitsuba: node cube maps and ground-truth frames, through the cache.

Every image is two passes. Colour: ``spp`` samples per pixel, box filter, the spec's integrator;
``spp`` is always the count ``ldsampler`` takes (`effective_spp`), in cache keys and metadata alike.
Geometry: one sample at each pixel centre (``stratified``, ``jitter = false``, box filter) with the
``aov`` integrator, so depth and normals are those of the exact sample ray, never averaged across
a silhouette. Mitsuba's depth AOV is ``si.t`` measured from the near-clip point; it is turned into
planar depth along the camera's axis: ``Z = t * cos(theta) + near_clip``.
"""
from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from harness.render.cache import Cache, Expect, cache_key
from harness.errors import UserError
from harness.scene.files import (SceneFiles, content_hash, load_error_summary, scene_files,
                               warn_float32_precision)
from harness.scene.meshes import check_meshes
from harness.scene.spec import PathSpec, SceneSpec
from ibr.camera import Camera
from ibr.cubemap import FACE_NAMES, face_camera
from ibr.cull import visible_faces
from ibr.exr import (PREFIX, make_header, meta_from_header, missing_channels, pack_channels,
                     read_channels, unpack_channels, write_exr_atomic)
from ibr.jit import jit
from ibr.node import Node

RENDER_FORMAT = 3
"""Version of the render passes; part of every cache key."""
NEAR_CLIP_REL = 1e-4
"""Near clip distance as a fraction of the scene's bounding-box diagonal."""
INSIDE_DIRS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
                        + [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
"""Rays cast from a node centre to decide whether it lies inside a closed object."""


@dataclass(frozen=True, eq=False)
class Frame:
    """A ground-truth image for one camera: colour plus exact per-pixel geometry."""

    color: np.ndarray
    """Linear RGB, float32 (H, W, 3), box-filtered."""
    depth: np.ndarray
    """Planar depth along the camera's forward axis, float32 (H, W); +inf for background."""
    hit: np.ndarray
    """True where the pixel-centre ray hits geometry, bool (H, W)."""
    normal: np.ndarray
    """World-space shading normal, float32 (H, W, 3); zero for background."""
    camera: Camera
    """The camera that took the frame."""
    meta: dict = field(default_factory=dict)
    """Provenance strings (scene hash, spp, variant, ...)."""


def _unpack(ch: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Colour, depth, hit mask and normal of an entry's or a frame's channels (`ibr.exr`)."""
    px = unpack_channels(ch)
    return px.color, px.depth, px.hit, px.normal


NEGATIVE_COLOUR = -1e-6
"""Colour below this is negative radiance (a float32 render of a physical scene rounds to no less)."""


@jit
def _defect_counts(color, depth, hit, normal):
    # One pass for every check (each a pixel count): a cached frame is checked at every read.
    bad = np.zeros(6, np.int64)
    for y in range(depth.shape[0]):
        for x in range(depth.shape[1]):
            for c in range(color.shape[2]):
                if not np.isfinite(color[y, x, c]):
                    bad[0] += 1
                    break
            for c in range(color.shape[2]):
                # A box filter averages radiance, which is never negative: only a non-physical scene (a negative
                # emitter or reflectance) gives it, and the display clips it to black.
                if color[y, x, c] < NEGATIVE_COLOUR:
                    bad[5] += 1
                    break
            h, d = hit[y, x], depth[y, x]
            if h != 0 and h != 1:
                bad[1] += 1
            if h == 1 and not (np.isfinite(d) and d > 0):
                bad[2] += 1
            if h == 0 and d != np.inf:
                bad[3] += 1
            for c in range(normal.shape[2]):
                if not np.isfinite(normal[y, x, c]):
                    bad[4] += 1
                    break
    return bad


_DEFECTS = (("colour", "NaN or inf"), ("hit", "neither 0 nor 1"), ("depth", "NaN, inf or <= 0 where hit"),
            ("depth", "not +inf where nothing is hit"), ("normal", "NaN or inf"), ("colour", "negative"))
"""What each of `_defect_counts`' counts counts: the channel and what is wrong with it."""


def _defect(color, depth, hit, normal) -> str | None:
    """What makes an image's arrays unusable (a phrase), or None: a cache entry and a fresh render pass
    the same checks, so nothing is stored that a read would reject."""
    counts = _defect_counts(np.asarray(color), np.asarray(depth), np.asarray(hit, dtype=np.float32), np.asarray(normal))
    for (name, what), n in zip(_DEFECTS, counts):
        if n:
            return f"{name} is {what} at {int(n)} of {np.size(depth)} pixels"
    return None


def _entry_defect(ch: dict) -> str | None:
    px = unpack_channels(ch)
    return _defect(px.color, px.depth, px.stored_hit, px.normal)


def _expect(kind: str, shape: tuple[int, int], face: int | None = None) -> Expect:
    """What a cache entry of ``kind`` must hold: all channels at ``shape``, usable values, its face."""
    labels = () if face is None else (("ibr_face", FACE_NAMES[face]),)
    return Expect(kind, shape, labels=labels, check=_entry_defect)


def _require_usable(spec: SceneSpec, what: str, color, depth, hit, normal) -> None:
    """UserError unless a fresh render passes `_defect`: a bad render is never stored or used."""
    problem = _defect(color, depth, hit, normal)
    if problem is not None:
        raise UserError(f"{spec.mitsuba}: Mitsuba rendered {what} unusable ({problem}); check the scene's "
                        "emitters and materials (and shapes, for depth or normals) for NaN/inf or negative values")


_FRAME_KEYS = ("eye", "forward", "up", "fov")
"""Header keys (after ``ibr_``) of a frame's camera; the others are provenance."""


def write_frame(path, frame: Frame) -> None:
    """Write ``frame`` to an EXR (the channels of `ibr.exr`; the camera in the header)."""
    cam = frame.camera
    header = make_header({"eye": np.array(cam.eye, dtype=np.float64),
                          "forward": np.array(cam.forward, dtype=np.float64),
                          "up": np.array(cam.up, dtype=np.float64), "fov": float(cam.fov)}, frame.meta)
    write_exr_atomic(path, header, pack_channels(frame.color, frame.depth, frame.hit, frame.normal))


def read_frame(path) -> Frame:
    """Read a frame written by `write_frame`; UserError if the file is not one."""
    header, ch = read_channels(path)
    missing = missing_channels(ch) + [PREFIX + k for k in _FRAME_KEYS if PREFIX + k not in header]
    if missing:
        raise UserError(f"{path}: not a ground-truth frame (missing {', '.join(missing)}); re-render it")
    h, w = ch["Z"].shape
    cam = Camera(tuple(header["ibr_eye"]), tuple(header["ibr_forward"]), tuple(header["ibr_up"]),
                 float(header["ibr_fov"]), w, h)
    return Frame(*_unpack(ch), cam, meta_from_header(header, _FRAME_KEYS))


# ---- the scene ----------------------------------------------------------------------------

def _scene_files(spec: SceneSpec) -> SceneFiles:
    xml = Path(spec.mitsuba)
    if not xml.exists():  # anything but a regular file is reported by the walk
        raise UserError(f"Mitsuba scene {xml} does not exist; fix [scene] mitsuba in {spec.source}")
    return scene_files(xml)


def scene_hash(spec: SceneSpec) -> str:
    """sha256 of everything Mitsuba loads for the scene: the XML, its includes, every file they name.

    Each file is hashed with its name relative to the scene's folder; a file is re-read only when its
    mtime or size changed (`harness.scene.files.content_hash`).
    """
    return content_hash(_scene_files(spec))


@dataclass(frozen=True)
class LoadedScene:
    """A Mitsuba scene loaded for one variant, with what every pass needs to know about it."""

    scene: object
    """The ``mitsuba.Scene``."""
    lo: np.ndarray
    """Bounding-box minimum corner (3,)."""
    hi: np.ndarray
    """Bounding-box maximum corner (3,)."""
    near_clip: float
    """Near clip distance for every sensor (tiny against the scene)."""
    delta_lights_only: bool
    """Every emitter is a point, spot or directional light: no ray, so no BSDF-sampled one, can hit them."""


_SCENES: dict[tuple[str, str], LoadedScene] = {}
"""Loaded scenes by (content hash, variant): each scene is parsed once per process."""
_VALIDATED: set[tuple] = set()
"""(content hash, variant, node centres or path) already checked by `validate_nodes` / `validate_path`."""
MAX_PATH_EYES = 1000
"""Frames of a longer path whose eyes `validate_path` checks (evenly spaced), besides its key eyes."""


def _use_variant(variant: str):
    import mitsuba as mi

    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi


def _scene_bounds(scene) -> tuple[np.ndarray, np.ndarray] | None:
    """The scene's bounding box (lo, hi) over all its shapes, float64; None without geometry.

    Mitsuba merges shapes that share a BSDF into one mesh when it loads a scene, and that mesh's ``bbox()``
    (so the scene's) is left invalid though it is traced: such a mesh's bounds come from its vertices.
    """
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for shape in scene.shapes():
        box = shape.bbox()
        if box.valid():
            a, b = np.array(box.min, dtype=np.float64).ravel(), np.array(box.max, dtype=np.float64).ravel()
        elif hasattr(shape, "vertex_positions_buffer") and shape.vertex_count() > 0:
            v = np.array(shape.vertex_positions_buffer(), dtype=np.float64).reshape(-1, 3)
            a, b = v.min(axis=0), v.max(axis=0)
        else:
            continue
        lo, hi = np.minimum(lo, a), np.maximum(hi, b)
    return (lo, hi) if np.all(lo <= hi) else None


def loaded_scene(spec: SceneSpec, variant: str) -> LoadedScene:
    """``spec``'s Mitsuba scene loaded for ``variant``, parsed once per process; UserError if a mesh has a face index
    out of range (`harness.scene.meshes.check_meshes`, before Mitsuba reads it), Mitsuba cannot load it or it has no
    geometry."""
    mi = _use_variant(variant)
    files = _scene_files(spec)
    key = (content_hash(files), variant)
    if key not in _SCENES:
        check_meshes(files)  # Mitsuba reads PLY and serialized face indices unchecked
        try:
            scene = mi.load_file(str(spec.mitsuba))
        except Exception as e:  # Mitsuba raises RuntimeError for parse errors, plain Exception elsewhere
            # Mitsuba's text may quote the referenced files (a PLY header): pass on a sanitized summary.
            raise UserError(f"{spec.mitsuba}: Mitsuba cannot load the scene ({load_error_summary(e, files)}); "
                            "fix the XML or the file it names") from None
        bounds = _scene_bounds(scene)
        if bounds is None:
            raise UserError(f"{spec.mitsuba}: the scene has no geometry; add shapes")
        lo, hi = bounds
        warn_float32_precision(Path(spec.mitsuba), lo, hi)
        diag = float(np.linalg.norm(hi - lo))
        delta = all(mi.has_flag(e.flags(), mi.EmitterFlags.Delta) for e in scene.emitters())
        _SCENES[key] = LoadedScene(scene, lo, hi, NEAR_CLIP_REL * diag, delta_lights_only=delta)
    return _SCENES[key]


def _cast(loaded: LoadedScene, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hit flags (n,) and geometric normals (n, 3) of the rays ``origins[i] + t dirs[i]`` (both (n, 3))."""
    import mitsuba as mi

    n = len(dirs)
    if mi.variant().startswith("scalar"):
        hits, normals = np.zeros(n, bool), np.zeros((n, 3))
        for i, (o, d) in enumerate(zip(origins, dirs)):
            si = loaded.scene.ray_intersect(mi.Ray3f(mi.Point3f(*o), mi.Vector3f(*d)))
            hits[i], normals[i] = bool(si.is_valid()), np.array(si.n)
        return hits, normals
    col = lambda a, i: np.ascontiguousarray(a[:, i], dtype=np.float32)
    si = loaded.scene.ray_intersect(mi.Ray3f(mi.Point3f(*[col(origins, i) for i in range(3)]),
                                             mi.Vector3f(*[col(dirs, i) for i in range(3)])))
    return np.array(si.is_valid()).reshape(n), np.array(si.n).reshape(3, n).T


def back_faces(loaded: LoadedScene, points: np.ndarray) -> np.ndarray:
    """Per point (n, 3), how many of the `INSIDE_DIRS` rays cast from it hit a back face (n,).

    Inside a closed mesh every ray does (ray . normal > 0); outside, open geometry (a single-sided
    wall seen from behind) may turn a few rays, not most: more than half means inside an object.
    """
    dirs = INSIDE_DIRS / np.linalg.norm(INSIDE_DIRS, axis=1, keepdims=True)
    n, m = len(points), len(dirs)
    rays = np.tile(dirs, (n, 1))
    hits, normals = _cast(loaded, np.repeat(np.asarray(points, dtype=np.float64), m, axis=0), rays)
    return (hits & (np.einsum("ij,ij->i", rays, normals) > 0)).reshape(n, m).sum(axis=1)


def validate_nodes(spec: SceneSpec, *, variant: str) -> None:
    """UserError unless every node centre lies inside the scene bounds and outside all objects.

    A centre counts as inside an object when most rays cast from it hit a back face (`back_faces`).
    """
    loaded = loaded_scene(spec, variant)
    key = (scene_hash(spec), variant, spec.nodes)
    if key in _VALIDATED:
        return
    centres = np.asarray(spec.nodes, dtype=np.float64).reshape(-1, 3)
    for k, c in enumerate(centres):
        if np.any(c < loaded.lo) or np.any(c > loaded.hi):
            raise UserError(f"{spec.source}: node {k} centre {tuple(c.tolist())} is outside the scene bounds "
                            f"{tuple(np.round(loaded.lo, 6).tolist())}..{tuple(np.round(loaded.hi, 6).tolist())}; "
                            "move it inside")
    back = back_faces(loaded, centres)
    for k in np.nonzero(back > len(INSIDE_DIRS) / 2)[0]:
        raise UserError(f"{spec.source}: node {k} centre {tuple(centres[k].tolist())} is inside an object "
                        f"({int(back[k])} of {len(INSIDE_DIRS)} rays hit a back face); move it into free space")
    _VALIDATED.add(key)


def _path_frames(path: PathSpec) -> np.ndarray:
    """The frames whose eyes `validate_path` checks: all, or `MAX_PATH_EYES` evenly spaced ones."""
    if path.frames <= MAX_PATH_EYES:
        return np.arange(path.frames)
    return np.unique(np.rint(np.linspace(0, path.frames - 1, MAX_PATH_EYES)).astype(int))


def validate_path(spec: SceneSpec, path: PathSpec, *, variant: str) -> None:
    """UserError if the eye of a frame (or a key) of ``path`` lies inside an object.

    The test is `validate_nodes`' back-face test. Eyes outside the scene's bounding box are fine:
    a camera may look at the scene from outside. Paths longer than `MAX_PATH_EYES` frames are
    checked at that many evenly spaced frames plus their keys.
    """
    loaded = loaded_scene(spec, variant)
    key = (scene_hash(spec), variant, path)
    if key in _VALIDATED:
        return
    frames = _path_frames(path)
    eyes = np.array([path.camera(int(i)).eye for i in frames] + [k.eye for k in path.keys], dtype=np.float64)
    back = back_faces(loaded, eyes)
    bad = np.nonzero(back > len(INSIDE_DIRS) / 2)[0]
    if bad.size:
        j = int(bad[0])
        eye = tuple(round(float(v), 6) for v in eyes[j])
        if j < len(frames):
            x = frames[j] / max(path.frames - 1, 1) * (len(path.keys) - 1)
            a, b = math.floor(x), math.ceil(x)
            what, keys = f"frame {int(frames[j])} eye {eye}", f"key {a}" if a == b else f"keys {a} and {b}"
        else:
            what, keys = f"key {j - len(frames)} eye {eye}", f"key {j - len(frames)}"
        raise UserError(f"{spec.source}: path {path.name!r} {what} is inside an object ({int(back[j])} of "
                        f"{len(INSIDE_DIRS)} rays hit a back face); move {keys} so the camera stays in free space")
    _VALIDATED.add(key)


# ---- passes -------------------------------------------------------------------------------

def _sensor(mi, camera: Camera, near_clip: float, far_clip: float) -> dict:
    """Mitsuba's perspective sensor for ``camera``: its look_at gets the up already orthogonalised."""
    eye = np.asarray(camera.eye)
    _, up, forward = camera.basis()
    return {"type": "perspective", "fov": camera.fov, "fov_axis": "x",
            "near_clip": near_clip, "far_clip": far_clip,
            "to_world": mi.ScalarTransform4f().look_at(origin=list(eye), target=list(eye + forward),
                                                       up=[float(x) for x in up])}


def _interrupted(e: BaseException | None) -> bool:
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _color_sampler(spp: int) -> dict:
    # low-discrepancy: far less noise than independent at the same spp (a run's noise floor measures it)
    return {"type": "ldsampler", "sample_count": spp}


def effective_spp(spp: int, *, variant: str) -> int:
    """The samples per pixel Mitsuba's colour pass takes when asked for ``spp``.

    ``ldsampler`` rounds the count up (to a power of 4: 1..4 -> 4, 5..16 -> 16, 17..64 -> 64), so
    requests that round alike render identical images. The sampler itself is asked, not a copy of
    its rule, so a Mitsuba that rounds otherwise is still followed.
    """
    key = (int(spp), variant)
    if key not in _SPP:
        mi = _use_variant(variant)
        _SPP[key] = int(mi.load_dict(_color_sampler(int(spp))).sample_count())
    return _SPP[key]


_SPP: dict[tuple[int, str], int] = {}
"""Effective sample counts by (requested count, variant): Mitsuba logs a warning each time it rounds."""


def effective_settings(spec: SceneSpec, *, variant: str) -> SceneSpec:
    """``spec`` with ``render.spp`` replaced by the count actually rendered (`effective_spp`).

    Every render function applies it itself; callers apply it too so what they record (metrics,
    baselines) is the rendered count, not the requested one.
    """
    return replace(spec, render=replace(spec.render, spp=effective_spp(spec.render.spp, variant=variant)))


def _render(loaded: LoadedScene, cameras: list[Camera], integrator: dict, *, spp: int, seed: int,
            geometry: bool) -> list[np.ndarray]:
    """One Mitsuba render of ``cameras`` (equal sizes) through a batch sensor; one array per camera."""
    import mitsuba as mi

    w, h = cameras[0].width, cameras[0].height
    centre = (loaded.lo + loaded.hi) / 2.0
    diag = float(np.linalg.norm(loaded.hi - loaded.lo))
    sampler = {"type": "stratified", "sample_count": 1, "jitter": False} if geometry else _color_sampler(spp)
    film = lambda n: {"type": "hdrfilm", "width": n * w, "height": h, "rfilter": {"type": "box"},
                      "pixel_format": "rgb"}
    subs = {}
    for i, cam in enumerate(cameras):
        far = 2.0 * (float(np.linalg.norm(np.asarray(cam.eye) - centre)) + diag) + 1.0
        subs[f"s{i}"] = dict(_sensor(mi, cam, loaded.near_clip, far), film=film(1), sampler=sampler)
    sensor = subs["s0"] if len(cameras) == 1 else {"type": "batch", "film": film(len(cameras)),
                                                     "sampler": sampler, **subs}
    integ = mi.load_dict(integrator)
    try:
        img = np.array(mi.render(loaded.scene, sensor=mi.load_dict(sensor), integrator=integ,
                                 spp=1 if geometry else spp, seed=seed), dtype=np.float64)
    except RuntimeError as e:
        if _interrupted(e):  # Dr.Jit wraps Ctrl-C in a RuntimeError; let it be Ctrl-C again
            raise KeyboardInterrupt from None
        raise
    # Mitsuba takes Ctrl-C itself while it renders (it cancels the integrator, then passes the signal on): an image
    # it cut short is never returned as a render, whatever became of the signal.
    if integ.should_stop():
        raise KeyboardInterrupt
    return [img[:, i * w:(i + 1) * w] for i in range(len(cameras))]


def _geometry(loaded: LoadedScene, cameras: list[Camera]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Planar depth, hit mask and normal for each camera (pixel-centre rays)."""
    out = []
    for cam, a in zip(cameras, _render(loaded, cameras, {"type": "aov", "aovs": "dd:depth,nn:sh_normal"},
                                       spp=1, seed=0, geometry=True)):
        t, normal = a[..., 0], a[..., 1:4]
        hit = t > 0  # Mitsuba writes 0 for a miss
        cos = 1.0 / np.linalg.norm(cam.pixel_directions(), axis=-1)
        depth = np.where(hit, t * cos + loaded.near_clip, np.inf)
        out.append((depth.astype(np.float32), hit, np.where(hit[..., None], normal, 0.0).astype(np.float32)))
    return out


def _integrator(spec: SceneSpec, loaded: LoadedScene) -> dict:
    r = spec.render
    if r.integrator == "path":
        return {"type": "path", "max_depth": r.max_depth}
    if r.integrator == "direct" and loaded.delta_lights_only:
        # `direct` draws a BSDF sample after its emitter sample, and with delta lights alone it can only add zero:
        # dropping it leaves every image bit for bit the same (the emitter sample's dimensions come first) and
        # saves a ray cast per sample (`benchmarks/render_bench.py` times a frame).
        return {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}
    return {"type": r.integrator}


def _color(loaded: LoadedScene, camera: Camera, spec: SceneSpec, seed: int) -> np.ndarray:
    a = _render(loaded, [camera], _integrator(spec, loaded), spp=spec.render.spp, seed=seed, geometry=False)[0]
    return a[..., :3].astype(np.float32)


def _sub_seed(seed: int, *parts) -> int:
    """A 32-bit sampler seed per image, so each face's noise is independent of which faces share its run."""
    return int.from_bytes(hashlib.sha256(repr((seed,) + parts).encode()).digest()[:4], "little")


def _key(spec: SceneSpec, camera: Camera, kind: str, variant: str, seed: int) -> str:
    r = spec.render
    return cache_key(kind=kind, scene=scene_hash(spec), camera=camera, spp=r.spp, seed=seed, variant=variant,
                     integrator=r.integrator, max_depth=r.max_depth if r.integrator == "path" else None,
                     render_format=RENDER_FORMAT)


def _meta(spec: SceneSpec, variant: str, seed: int) -> dict:
    r = spec.render
    meta = {"scene_hash": scene_hash(spec), "spp": r.spp, "variant": variant, "integrator": r.integrator,
            "seed": seed}
    if r.integrator == "path":
        meta["max_depth"] = r.max_depth
    return meta


def face_size(spec: SceneSpec, size: int | None) -> int:
    """``size``, or None: the scene's ``face_resolution``, which is then a number of pixels, not ``"auto"``."""
    s = spec.render.face_resolution if size is None else size
    if not isinstance(s, int):
        raise ValueError('face_resolution "auto" sizes each node in the run\'s plan; pass the node\'s size')
    return s


def render_node(spec: SceneSpec, k: int, *, faces=None, size: int | None = None, variant: str, cache: Cache,
                progress: Callable[[int], None] | None = None) -> Node:
    """The cube map at ``spec.nodes[k]``, face by face from the cache or Mitsuba.

    Parameters
    ----------
    spec : SceneSpec
        The scene.
    k : int
        Node index.
    faces : sequence of 6 bool, optional
        Faces to render (default all); the others stay empty and ``Node.faces`` says so.
    size : int, optional
        Face size in pixels (`face_size`: the run's plan gives it, `harness.render.plan.node_face_sizes`).
    variant : str
        Mitsuba variant (see `harness.render.variant.resolve_variant`).
    cache : Cache
        Where faces are looked up and stored (``Cache(None)`` to always render).
    progress : callable, optional
        Called with 1 after each face is ready.

    Faces come from the cache when their entry passes its check (`harness.render.cache.Expect`); the
    others are rendered, and stored only if every one of them is usable: a render holding NaN or
    inf raises UserError and stores nothing.
    """
    if not 0 <= k < len(spec.nodes):
        raise UserError(f"scene {spec.name!r} has nodes 0..{len(spec.nodes) - 1}, asked for {k}")
    faces = (True,) * 6 if faces is None else tuple(bool(f) for f in faces)
    if len(faces) != 6:
        raise UserError(f"faces must list 6 flags (+X, -X, +Y, -Y, +Z, -Z), got {[bool(f) for f in faces]}")
    spec = effective_settings(spec, variant=variant)
    loaded = loaded_scene(spec, variant)
    validate_nodes(spec, variant=variant)
    s, center = face_size(spec, size), np.asarray(spec.nodes[k], dtype=np.float64)
    color, depth = np.zeros((6, s, s, 3), np.float32), np.full((6, s, s), np.inf, np.float32)
    hit, normal = np.zeros((6, s, s), bool), np.zeros((6, s, s, 3), np.float32)
    cams = {f: face_camera(center, f, s) for f in range(6) if faces[f]}
    keys = {f: _key(spec, cam, "node-face", variant, spec.render.seed) for f, cam in cams.items()}
    expects = {f: _expect("node-face", (s, s), f) for f in cams}
    missing = []
    for f in cams:
        entry = cache.get(keys[f], expect=expects[f])
        if entry is None:
            missing.append(f)
            continue
        color[f], depth[f], hit[f], normal[f] = _unpack(entry[1])
        if progress:
            progress(1)
    # Stored only once every missing face passed its check: a failed render leaves no entries.
    for f, (c, z, h, n) in _fresh_faces(loaded, spec, k, s, missing, progress).items():
        cache.put(keys[f], expects[f].header(), pack_channels(c, z, h, n))
        color[f], depth[f], hit[f], normal[f] = c, z, h, n
    meta = dict(_meta(spec, variant, spec.render.seed), face_size=s)
    return Node(center, color, depth, hit, normal, faces, meta)


def _fresh_faces(loaded: LoadedScene, spec: SceneSpec, k: int, s: int, missing: list[int],
                 progress: Callable[[int], None] | None) -> dict[int, tuple]:
    """Colour, depth, hit and normal of node ``k``'s ``missing`` faces at ``s`` px; UserError if one is unusable."""
    if not missing:
        return {}
    center = np.asarray(spec.nodes[k], dtype=np.float64)
    # Always all six faces in one batch: Mitsuba's floats depend (in the last bit) on the
    # batch's make-up, and a face's entry must not depend on which faces were missing.
    geo = _geometry(loaded, [face_camera(center, f, s) for f in range(6)])
    out = {}
    for f in missing:
        c = _color(loaded, face_camera(center, f, s), spec, _sub_seed(spec.render.seed, tuple(center), f))
        out[f] = (c, *geo[f])
        _require_usable(spec, f"node {k} face {FACE_NAMES[f]}", *out[f])
        if progress:
            progress(1)
    return out


def render_truth(spec: SceneSpec, camera: Camera, *, variant: str, cache: Cache, seed: int | None = None) -> Frame:
    """Ground truth for one camera: colour at the spec's (effective) spp plus the exact geometry pass.

    Checked like a node face: a cached entry that fails its check is re-rendered, and a fresh
    render holding NaN or inf raises UserError and is not stored.
    """
    seed = spec.render.seed if seed is None else int(seed)
    spec = effective_settings(spec, variant=variant)
    key = _key(spec, camera, "truth", variant, seed)
    expect = _expect("truth", (camera.height, camera.width))
    entry = cache.get(key, expect=expect)
    if entry is not None:
        color, depth, hit, normal = _unpack(entry[1])
        # The time Mitsuba took when the entry was made: a cached frame still knows its cost.
        seconds = _stored_seconds(entry[0])
    else:
        loaded = loaded_scene(spec, variant)  # on a miss only: finding the loaded scene stats and hashes its files
        t0 = time.perf_counter()
        depth, hit, normal = _geometry(loaded, [camera])[0]
        color = _color(loaded, camera, spec, seed)
        seconds = time.perf_counter() - t0
        eye = tuple(round(float(v), 6) for v in camera.eye)
        _require_usable(spec, f"the truth frame from eye {eye}", color, depth, hit, normal)
        cache.put(key, {**expect.header(), "ibr_render_seconds": repr(seconds)}, pack_channels(color, depth, hit, normal))
    return Frame(color, depth, hit, normal, camera, dict(_meta(spec, variant, seed), render_seconds=seconds))


def _stored_seconds(header: dict) -> float:
    """The render time an entry records; NaN when it records none or garbage (never trusted further)."""
    try:
        seconds = float(header.get("ibr_render_seconds", "nan"))
    except (TypeError, ValueError):
        return float("nan")
    return seconds if math.isfinite(seconds) and seconds >= 0 else float("nan")


# ---- face skipping ------------------------------------------------------------------------

def face_depth_bound(spec: SceneSpec, k: int, *, variant: str) -> np.ndarray:
    """Per face, the largest planar depth any geometry can have: the farthest bbox corner (6,)."""
    from ibr.cubemap import AXIS

    loaded = loaded_scene(spec, variant)
    corners = np.array([[x, y, z] for x in (loaded.lo[0], loaded.hi[0]) for y in (loaded.lo[1], loaded.hi[1])
                        for z in (loaded.lo[2], loaded.hi[2])]) - np.asarray(spec.nodes[k])
    return np.maximum((corners @ AXIS.T).max(axis=0), 0.0)


def needed_faces(spec: SceneSpec, path: PathSpec, *, variant: str | None = None) -> list[tuple[bool, ...]]:
    """Per node, the faces some frame of ``path`` may see (conservative: `ibr.cull.visible_faces`)."""
    if variant is None:
        from harness.render.variant import resolve_variant
        variant = resolve_variant()
    cameras = path.cameras()
    out = []
    for k, c in enumerate(spec.nodes):
        bound = face_depth_bound(spec, k, variant=variant)
        seen = np.zeros(6, bool)
        for cam in cameras:
            seen |= visible_faces(c, bound, cam)
        out.append(tuple(bool(x) for x in seen))
    return out


def skipped_names(faces) -> str:
    """Names of the faces that are off, e.g. "-Y, +Y"."""
    return ", ".join(FACE_NAMES[f] for f in range(6) if not faces[f])



# ---- renders made elsewhere (`harness.render.cluster`) --------------------------------------------

@dataclass(frozen=True)
class Slot:
    """Where an image rendered in another process goes: the entry `render_node` or `render_truth` reads."""

    key: str
    """The cache key."""
    expect: Expect
    """What the entry must hold."""
    what: str
    """The image, for messages (``node 0 face +X``)."""


def node_face_slot(spec: SceneSpec, k: int, face: int, *, size: int | None = None, variant: str) -> Slot:
    """The slot of face ``face`` of node ``k`` at ``size`` px (`face_size`; spp as rendered: `effective_settings`)."""
    spec = effective_settings(spec, variant=variant)
    s = face_size(spec, size)
    camera = face_camera(np.asarray(spec.nodes[k], dtype=np.float64), face, s)
    return Slot(key=_key(spec, camera, "node-face", variant, spec.render.seed),
                expect=_expect("node-face", (s, s), face), what=f"node {k} face {FACE_NAMES[face]}")


def truth_slot(spec: SceneSpec, camera: Camera, *, variant: str, seed: int | None = None) -> Slot:
    """The slot of the truth frame of ``camera`` (``seed`` None: the scene's own)."""
    spec = effective_settings(spec, variant=variant)
    seed = spec.render.seed if seed is None else int(seed)
    eye = tuple(round(float(v), 6) for v in camera.eye)
    return Slot(key=_key(spec, camera, "truth", variant, seed), expect=_expect("truth", (camera.height, camera.width)),
                what=f"the truth frame from eye {eye}")


def store_render(spec: SceneSpec, slot: Slot, cache: Cache, color, depth, hit, normal, *,
                 seconds: float | None = None) -> None:
    """Store an image rendered elsewhere in its slot, checked as a fresh render here is: UserError, and
    nothing stored, if it is unusable. ``seconds``: Mitsuba's time for a truth frame."""
    _require_usable(spec, slot.what, color, depth, hit, normal)
    header = slot.expect.header() | ({} if seconds is None else {"ibr_render_seconds": repr(float(seconds))})
    cache.put(slot.key, header, pack_channels(color, depth, hit, normal))
