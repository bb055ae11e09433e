"""Reference renders with Mitsuba: node cube maps and ground-truth frames, through the cache.

Every image is two passes. Colour: ``spp`` samples per pixel, box filter, the spec's integrator.
Geometry: one sample at each pixel centre (``stratified``, ``jitter = false``, box filter) with the
``aov`` integrator, so depth and normals are those of the exact sample ray, never averaged across
a silhouette. Mitsuba's depth AOV is ``si.t`` measured from the near-clip point; it is turned into
planar depth along the camera's axis: ``Z = t * cos(theta) + near_clip``.
"""
from __future__ import annotations

import hashlib
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from harness.cache import Cache, cache_key
from harness.errors import UserError
from harness.spec import PathSpec, SceneSpec
from ibr.camera import Camera
from ibr.cubemap import FACE_NAMES, face_camera
from ibr.cull import visible_faces
from ibr.node import Node, read_channels, write_exr_atomic

RENDER_FORMAT = 3
"""Version of the render passes; part of every cache key."""
NEAR_CLIP_REL = 1e-4
"""Near clip distance as a fraction of the scene's bounding-box diagonal."""
_INSIDE_DIRS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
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


def _pack(color, depth, hit, normal) -> dict:
    c = lambda a: np.ascontiguousarray(a, dtype=np.float32)
    return {"RGB": c(color), "Z": c(depth), "hit": c(hit), "N.X": c(normal[..., 0]),
            "N.Y": c(normal[..., 1]), "N.Z": c(normal[..., 2])}


def _unpack(ch: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    color = np.stack([ch["R"], ch["G"], ch["B"]], axis=-1)
    normal = np.stack([ch["N.X"], ch["N.Y"], ch["N.Z"]], axis=-1)
    return color, ch["Z"], ch["hit"] > 0.5, normal


def write_frame(path, frame: Frame) -> None:
    """Write ``frame`` to an EXR (channels R, G, B, Z, hit, N.X, N.Y, N.Z; camera in the header)."""
    import OpenEXR

    cam = frame.camera
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "ibr_eye": np.array(cam.eye, dtype=np.float64),
              "ibr_forward": np.array(cam.forward, dtype=np.float64),
              "ibr_up": np.array(cam.up, dtype=np.float64), "ibr_fov": float(cam.fov)}
    for k, v in frame.meta.items():
        header[f"ibr_{k}"] = str(v)
    write_exr_atomic(path, header, _pack(frame.color, frame.depth, frame.hit, frame.normal))


def read_frame(path) -> Frame:
    """Read a frame written by `write_frame`."""
    header, ch = read_channels(path)
    missing = [k for k in ("R", "G", "B", "Z", "hit", "N.X", "N.Y", "N.Z", "ibr_eye") if k not in ch and
               k not in header]
    if missing:
        raise ValueError(f"{path}: not a ground-truth frame (missing {', '.join(missing)}); re-render it")
    h, w = ch["Z"].shape
    cam = Camera(tuple(header["ibr_eye"]), tuple(header["ibr_forward"]), tuple(header["ibr_up"]),
                 float(header["ibr_fov"]), w, h)
    meta = {k[4:]: v for k, v in header.items()
            if k.startswith("ibr_") and k not in ("ibr_eye", "ibr_forward", "ibr_up", "ibr_fov")}
    return Frame(*_unpack(ch), cam, meta)


# ---- the scene ----------------------------------------------------------------------------

def referenced_files(xml: Path) -> list[Path]:
    """Files a Mitsuba XML refers to (``<string name="filename">``, ``<include filename>``)."""
    try:
        root = ET.parse(xml).getroot()
    except ET.ParseError as e:
        raise UserError(f"{xml}: malformed XML ({e}); fix the scene file") from None
    out = []
    for el in root.iter():
        name = el.get("value") if el.tag == "string" and el.get("name") == "filename" else \
            el.get("filename") if el.tag == "include" else None
        if name is not None:
            out.append((xml.parent / name).resolve())
    return out


def scene_hash(spec: SceneSpec) -> str:
    """sha256 of the scene's XML text and of every file it references."""
    xml = Path(spec.mitsuba)
    if not xml.is_file():
        raise UserError(f"Mitsuba scene {xml} does not exist; fix [scene] mitsuba in {spec.source}")
    files = referenced_files(xml)
    for p in files:
        if not p.is_file():
            raise UserError(f"{xml}: referenced file {p} does not exist; add it or fix the filename")
    # Every cache key needs the hash: re-read large mesh files only when one of them changed.
    signature = tuple((str(p), p.stat().st_mtime_ns, p.stat().st_size) for p in [xml, *files])
    if signature not in _HASHES:
        h = hashlib.sha256(xml.read_bytes())
        for p in files:
            h.update(f"\n{p.name}\n".encode())
            h.update(p.read_bytes())
        _HASHES[signature] = h.hexdigest()
    return _HASHES[signature]


_HASHES: dict[tuple, str] = {}
"""Content hashes by the (path, mtime, size) of the XML and the files it references."""


@dataclass(frozen=True)
class _Loaded:
    """A Mitsuba scene loaded for one variant, with what every pass needs to know about it."""

    scene: object
    """The ``mitsuba.Scene``."""
    lo: np.ndarray
    """Bounding-box minimum corner (3,)."""
    hi: np.ndarray
    """Bounding-box maximum corner (3,)."""
    near_clip: float
    """Near clip distance for every sensor (tiny against the scene)."""


_SCENES: dict[tuple[str, str], _Loaded] = {}
"""Loaded scenes by (content hash, variant): each scene is parsed once per process."""
_VALIDATED: set[tuple[str, str, tuple]] = set()
"""(content hash, variant, node centres) already checked by `validate_nodes`."""


def _use_variant(variant: str):
    import mitsuba as mi

    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi


def _load(spec: SceneSpec, variant: str) -> _Loaded:
    mi = _use_variant(variant)
    key = (scene_hash(spec), variant)
    if key not in _SCENES:
        try:
            scene = mi.load_file(str(spec.mitsuba))
        except Exception as e:  # Mitsuba raises RuntimeError for parse errors, plain Exception elsewhere
            msg = " ".join(str(e).split())
            raise UserError(f"{spec.mitsuba}: Mitsuba cannot load the scene ({msg}); fix the XML") from None
        box = scene.bbox()
        if not box.valid():
            raise UserError(f"{spec.mitsuba}: the scene has no geometry; add shapes")
        lo, hi = np.array(box.min, dtype=np.float64).ravel(), np.array(box.max, dtype=np.float64).ravel()
        diag = float(np.linalg.norm(hi - lo))
        _SCENES[key] = _Loaded(scene, lo, hi, NEAR_CLIP_REL * diag)
    return _SCENES[key]


def scene_bounds(spec: SceneSpec, *, variant: str) -> tuple[np.ndarray, np.ndarray]:
    """The scene's bounding box (min corner, max corner)."""
    s = _load(spec, variant)
    return s.lo.copy(), s.hi.copy()


def _cast(loaded: _Loaded, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hit flags (n,) and geometric normals (n, 3) of rays from ``origin``."""
    import mitsuba as mi

    n = len(dirs)
    if mi.variant().startswith("scalar"):
        hits, normals = np.zeros(n, bool), np.zeros((n, 3))
        for i, d in enumerate(dirs):
            si = loaded.scene.ray_intersect(mi.Ray3f(mi.Point3f(*origin), mi.Vector3f(*d)))
            hits[i], normals[i] = bool(si.is_valid()), np.array(si.n)
        return hits, normals
    o = mi.Point3f(*[np.full(n, x, dtype=np.float32) for x in origin])
    si = loaded.scene.ray_intersect(mi.Ray3f(o, mi.Vector3f(*[np.ascontiguousarray(dirs[:, i], dtype=np.float32)
                                                              for i in range(3)])))
    return np.array(si.is_valid()).reshape(n), np.array(si.n).reshape(3, n).T


def validate_nodes(spec: SceneSpec, *, variant: str) -> None:
    """UserError unless every node centre lies inside the scene bounds and outside all objects.

    A centre counts as inside an object when most of the rays cast from it hit a back face
    (ray . normal > 0): inside a closed mesh every ray does, while outside, open geometry
    (a single-sided wall seen from behind) may turn a few rays, not most.
    """
    loaded = _load(spec, variant)
    key = (scene_hash(spec), variant, spec.nodes)
    if key in _VALIDATED:
        return
    for k, c in enumerate(spec.nodes):
        c = np.asarray(c, dtype=np.float64)
        if np.any(c < loaded.lo) or np.any(c > loaded.hi):
            raise UserError(f"{spec.source}: node {k} centre {tuple(c)} is outside the scene bounds "
                            f"{tuple(np.round(loaded.lo, 6))}..{tuple(np.round(loaded.hi, 6))}; move it inside")
        dirs = _INSIDE_DIRS / np.linalg.norm(_INSIDE_DIRS, axis=1, keepdims=True)
        hits, normals = _cast(loaded, c, dirs)
        back = hits & (np.einsum("ij,ij->i", dirs, normals) > 0)
        if back.sum() > len(dirs) / 2:
            raise UserError(f"{spec.source}: node {k} centre {tuple(c)} is inside an object "
                            f"({int(back.sum())} of {len(dirs)} rays hit a back face); move it into free space")
    _VALIDATED.add(key)


# ---- passes -------------------------------------------------------------------------------

def _sensor(mi, camera: Camera, near_clip: float, far_clip: float) -> dict:
    eye = np.asarray(camera.eye)
    return {"type": "perspective", "fov": camera.fov, "fov_axis": "x",
            "near_clip": near_clip, "far_clip": far_clip,
            "to_world": mi.ScalarTransform4f().look_at(origin=list(eye), target=list(eye + camera.basis()[2]),
                                                       up=list(camera.mitsuba_up()))}


def _interrupted(e: BaseException | None) -> bool:
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _render(loaded: _Loaded, cameras: list[Camera], integrator: dict, *, spp: int, seed: int,
            geometry: bool) -> list[np.ndarray]:
    """One Mitsuba render of ``cameras`` (equal sizes) through a batch sensor; one array per camera."""
    import mitsuba as mi

    w, h = cameras[0].width, cameras[0].height
    centre = (loaded.lo + loaded.hi) / 2.0
    diag = float(np.linalg.norm(loaded.hi - loaded.lo))
    sampler = {"type": "stratified", "sample_count": 1, "jitter": False} if geometry else \
        {"type": "ldsampler", "sample_count": spp}  # low-discrepancy: ~20 dB less noise than independent
    film = lambda n: {"type": "hdrfilm", "width": n * w, "height": h, "rfilter": {"type": "box"},
                      "pixel_format": "rgb"}
    subs = {}
    for i, cam in enumerate(cameras):
        far = 2.0 * (float(np.linalg.norm(np.asarray(cam.eye) - centre)) + diag) + 1.0
        subs[f"s{i}"] = dict(_sensor(mi, cam, loaded.near_clip, far), film=film(1), sampler=sampler)
    sensor = subs["s0"] if len(cameras) == 1 else {"type": "batch", "film": film(len(cameras)),
                                                     "sampler": sampler, **subs}
    try:
        img = np.array(mi.render(loaded.scene, sensor=mi.load_dict(sensor), integrator=mi.load_dict(integrator),
                                 spp=1 if geometry else spp, seed=seed), dtype=np.float64)
    except RuntimeError as e:
        if _interrupted(e):  # Dr.Jit wraps Ctrl-C in a RuntimeError; let it be Ctrl-C again
            raise KeyboardInterrupt from None
        raise
    return [img[:, i * w:(i + 1) * w] for i in range(len(cameras))]


def _geometry(loaded: _Loaded, cameras: list[Camera]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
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


def _integrator(spec: SceneSpec) -> dict:
    r = spec.render
    return {"type": "path", "max_depth": r.max_depth} if r.integrator == "path" else {"type": r.integrator}


def _color(loaded: _Loaded, camera: Camera, spec: SceneSpec, seed: int) -> np.ndarray:
    a = _render(loaded, [camera], _integrator(spec), spp=spec.render.spp, seed=seed, geometry=False)[0]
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


def render_node(spec: SceneSpec, k: int, *, faces=None, variant: str, cache: Cache,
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
    variant : str
        Mitsuba variant (see `harness.variant.resolve_variant`).
    cache : Cache
        Where faces are looked up and stored (``Cache(None)`` to always render).
    progress : callable, optional
        Called with 1 after each face is ready.
    """
    if not 0 <= k < len(spec.nodes):
        raise UserError(f"scene {spec.name!r} has nodes 0..{len(spec.nodes) - 1}, asked for {k}")
    faces = (True,) * 6 if faces is None else tuple(bool(f) for f in faces)
    if len(faces) != 6:
        raise UserError(f"faces must list 6 flags (+X, -X, +Y, -Y, +Z, -Z), got {faces!r}")
    loaded = _load(spec, variant)
    validate_nodes(spec, variant=variant)
    s, center = spec.render.face_resolution, np.asarray(spec.nodes[k], dtype=np.float64)
    color, depth = np.zeros((6, s, s, 3), np.float32), np.full((6, s, s), np.inf, np.float32)
    hit, normal = np.zeros((6, s, s), bool), np.zeros((6, s, s, 3), np.float32)
    cams = {f: face_camera(center, f, s) for f in range(6) if faces[f]}
    keys = {f: _key(spec, cam, "node-face", variant, spec.render.seed) for f, cam in cams.items()}
    missing = []
    for f in cams:
        entry = cache.get(keys[f])
        if entry is None:
            missing.append(f)
            continue
        color[f], depth[f], hit[f], normal[f] = _unpack(entry[1])
        if progress:
            progress(1)
    if missing:
        # Always all six faces in one batch: Mitsuba's floats depend (in the last bit) on the
        # batch's make-up, and a face's entry must not depend on which faces were missing.
        geo = _geometry(loaded, [face_camera(center, f, s) for f in range(6)])
        for f in missing:
            z, h, n = geo[f]
            c = _color(loaded, cams[f], spec, _sub_seed(spec.render.seed, tuple(center), f))
            cache.put(keys[f], {"ibr_kind": "node-face", "ibr_face": FACE_NAMES[f]}, _pack(c, z, h, n))
            color[f], depth[f], hit[f], normal[f] = c, z, h, n
            if progress:
                progress(1)
    meta = dict(_meta(spec, variant, spec.render.seed), face_size=s)
    return Node(center, color, depth, hit, normal, faces, meta)


def render_truth(spec: SceneSpec, camera: Camera, *, variant: str, cache: Cache, seed: int | None = None) -> Frame:
    """Ground truth for one camera: colour at the spec's spp plus the exact geometry pass."""
    seed = spec.render.seed if seed is None else int(seed)
    loaded = _load(spec, variant)
    key = _key(spec, camera, "truth", variant, seed)
    entry = cache.get(key)
    if entry is not None:
        color, depth, hit, normal = _unpack(entry[1])
        # The time Mitsuba took when the entry was made: a cached frame still knows its cost.
        seconds = float(entry[0].get("ibr_render_seconds", "nan"))
    else:
        t0 = time.perf_counter()
        depth, hit, normal = _geometry(loaded, [camera])[0]
        color = _color(loaded, camera, spec, seed)
        seconds = time.perf_counter() - t0
        cache.put(key, {"ibr_kind": "truth", "ibr_render_seconds": repr(seconds)}, _pack(color, depth, hit, normal))
    return Frame(color, depth, hit, normal, camera, dict(_meta(spec, variant, seed), render_seconds=seconds))


# ---- face skipping ------------------------------------------------------------------------

def face_depth_bound(spec: SceneSpec, k: int, *, variant: str) -> np.ndarray:
    """Per face, the largest planar depth any geometry can have: the farthest bbox corner (6,)."""
    from ibr.cubemap import AXIS

    loaded = _load(spec, variant)
    corners = np.array([[x, y, z] for x in (loaded.lo[0], loaded.hi[0]) for y in (loaded.lo[1], loaded.hi[1])
                        for z in (loaded.lo[2], loaded.hi[2])]) - np.asarray(spec.nodes[k])
    return np.maximum((corners @ AXIS.T).max(axis=0), 0.0)


def needed_faces(spec: SceneSpec, path: PathSpec, *, variant: str | None = None) -> list[tuple[bool, ...]]:
    """Per node, the faces some frame of ``path`` may see (conservative: `ibr.cull.visible_faces`)."""
    if variant is None:
        from harness.variant import resolve_variant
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

