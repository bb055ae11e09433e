"""Node placement's cost model: candidate centres near a path, and what each sees of the path's frames.

Everything here is geometry from cheap Mitsuba ray casts (depth, hit and geometric normal; no shading),
at low resolution:

- **Frames.** A subset of the path's frames (at most `PlacementSettings.max_frames`, evenly spaced),
  each cast at `PlacementSettings.frame_size` pixels on its long side. Their hit points are the
  "truth points" every candidate is scored on.
- **Scale.** The scene's length unit for placement is the median distance from the frames' eyes to
  the points they see (`CandidateSet.scale`): every offset and margin is a fraction of it, so a scene
  in millimetres or kilometres gets the same candidates as one in metres.
- **Candidates.** `PlacementSettings.stations` points evenly spaced along the path by arc length
  (a path that only turns has one), each on the path and offset from it: laterally (across the path's
  direction, in the horizontal of its camera) and vertically (along the camera's up), by the fractions
  of the scale in `PlacementSettings.lateral` and `PlacementSettings.vertical`, both signs. A candidate
  is kept only inside the scene's bounds, outside every object (`harness.render.mitsuba.validate_nodes`' back-face
  test) and at least `PlacementSettings.clearance` scales from every surface (its own cube map's nearest
  hit: a ray-cast clearance in all directions).
- **Weights.** Each candidate's cube map is cast at `PlacementSettings.face_size` pixels per face; a
  frame point counts for the candidate when `ibr.visibility.seen_by` says the map places a surface
  there (the test the region scores use), with weight ``min(1, a_frame / a_node)``: ``a`` is the surface
  area one sample covers there (solid angle per sample times distance squared, over the cosine of the
  angle to the surface normal), ``a_frame`` for the frame's camera, ``a_node`` for the candidate. Each
  camera's solid angle per sample is taken relative to its own at its image (face) centre, so a node at
  the frame's eye weighs about 1, and one farther from the surface or at a more grazing angle less.
  The two resolutions' ratio, the same for every candidate, is left out: with it, a node of coarser
  faces than the path's pixels would gain by moving closer to the surfaces than the eye, whose
  parallax costs far more (disocclusions) than the denser samples give.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from harness.errors import UserError
from harness.render.mitsuba import INSIDE_DIRS, LoadedScene, back_faces, loaded_scene
from harness.scene.spec import PathSpec, SceneSpec
from ibr.camera import Camera
from ibr.cubemap import face_directions
from ibr.node import Node
from ibr.options import MergeOptions
from ibr.visibility import seen_by

MIN_WEIGHT = 1e-3
"""Least weight of a point a candidate sees (grazing views stay distinguishable from unseen points)."""
_GRAZING_COS = 1e-3
"""Cosine to the surface under which a sample's footprint is taken as this cosine's (no division by 0)."""


@dataclass(frozen=True)
class PlacementSettings:
    """Sizes of the cost model and of the selection (the defaults place stonehenge/paper's 8 nodes quickly:
    `benchmarks/placement_bench.py` times it)."""

    face_size: int = 96
    """Cube face size of the candidates' cheap casts, pixels: a sample cell must be finer than the parallax
    slivers a node off the eye leaves beside silhouettes (much coarser faces hid them)."""
    frame_size: int = 40
    """Long side of the path frames' cheap casts, pixels (the aspect ratio is the path's)."""
    max_frames: int = 48
    """Most path frames scored (evenly spaced); shorter paths use all their frames."""
    stations: int = 24
    """Points along the path (by arc length) that candidates are placed on and around."""
    lateral: tuple[float, ...] = (0.05, 0.1)
    """Lateral offsets of candidates from the path, fractions of the scene scale (both sides). Farther nodes
    see more in the cost model but, as the run draws them (stretched, magnified), leave more tears than
    they fill: wider offsets left stonehenge/paper with more tears (`benchmarks/placement_bench.py` reports
    the tears per node count)."""
    vertical: tuple[float, ...] = (0.05,)
    """Vertical offsets of candidates from the path, fractions of the scene scale (up and down)."""
    clearance: float = 0.02
    """Least distance of a candidate from any surface, a fraction of the scene scale."""
    neighbours: int = 8
    """Candidates nearest a placed node that refinement tries moving it to."""
    nodes_per_view: int = MergeOptions().nodes_per_view
    """Nodes each frame draws (the run's nearest-node rule), for the predicted coverage."""

    def __post_init__(self) -> None:
        for name in ("face_size", "frame_size", "max_frames", "stations", "neighbours", "nodes_per_view"):
            if getattr(self, name) < (2 if name in ("face_size", "frame_size") else 1):
                raise UserError(f"placement setting {name} must be >= {2 if 'size' in name else 1}, "
                                f"got {getattr(self, name)}")
        offsets = self.lateral + self.vertical + (self.clearance,)
        if not all(math.isfinite(x) and x >= 0 for x in offsets):
            raise UserError("placement offsets and clearance must be finite fractions >= 0 of the scene scale")


@dataclass(frozen=True, eq=False)
class FrameSamples:
    """The cheap casts of the scored path frames: their hit points, grouped by frame."""

    frames: np.ndarray
    """Path frame indices scored, int (F,), each with at least one hit point."""
    eyes: np.ndarray
    """Their eyes, float64 (F, 3)."""
    points: np.ndarray
    """Hit points, float64 (P, 3), frame by frame in ``frames`` order."""
    normals: np.ndarray
    """Unit geometric normals there, float64 (P, 3)."""
    frame_of: np.ndarray
    """Index into ``frames`` of each point, int (P,), non-decreasing."""
    starts: np.ndarray
    """Index of each frame's first point, int (F,) (for ``np.add.reduceat``)."""
    area: np.ndarray
    """Surface area one frame pixel covers at each point, in units of the image-centre pixel's solid angle,
    float64 (P,)."""


@dataclass(frozen=True, eq=False)
class CandidateSet:
    """Candidate node centres in free space near the path."""

    positions: np.ndarray
    """Centres, float64 (C, 3)."""
    station: np.ndarray
    """Index of the path station each candidate was placed around, int (C,)."""
    offset: np.ndarray
    """Lateral and vertical offset from that station, in scene scales, float64 (C, 2)."""
    scale: float
    """The scene's length scale: median distance from the scored frames' eyes to their hit points."""
    dropped: tuple[int, int, int]
    """Positions dropped as outside the bounds, inside an object, and too close to a surface."""


@dataclass(frozen=True, eq=False)
class CostModel:
    """What every candidate sees of every scored frame point, weighted by sampling density."""

    candidates: CandidateSet
    """The candidates (rows of ``weight``)."""
    samples: FrameSamples
    """The scored frames (columns of ``weight``: their points)."""
    weight: np.ndarray
    """Density weight in [`MIN_WEIGHT`, 1] where the candidate sees the point, else 0, float32 (C, P)."""
    point_weight: np.ndarray
    """Each point's share of the objective, 1 / (frames x the frame's points), float64 (P,)."""
    settings: PlacementSettings
    """The sizes used."""
    seconds: float
    """Time to build the model (casts and visibility), seconds."""


@dataclass(frozen=True, eq=False)
class _Hits:
    """Ray-cast results."""

    t: np.ndarray
    """Distance along each unit ray to the hit, float64 (n,); inf where nothing is hit."""
    normal: np.ndarray
    """Unit geometric normal at the hit, float64 (n, 3); zero where nothing is hit."""


def depth_cast(loaded: LoadedScene, origins: np.ndarray, dirs: np.ndarray) -> _Hits:
    """Nearest hits of the rays ``origins[i] + t dirs[i]`` (unit ``dirs``), with their distances, cast as
    `harness.render.mitsuba.back_faces` casts its rays (one vectorized call; the scalar variant loops)."""
    import mitsuba as mi

    n = len(dirs)
    if mi.variant().startswith("scalar"):
        t, normal = np.full(n, np.inf), np.zeros((n, 3))
        for i, (o, d) in enumerate(zip(origins, dirs)):
            si = loaded.scene.ray_intersect(mi.Ray3f(mi.Point3f(*o), mi.Vector3f(*d)))
            if si.is_valid():
                t[i], normal[i] = float(si.t), np.array(si.n)
        return _Hits(t=t, normal=normal)
    col = lambda a, i: np.ascontiguousarray(a[:, i], dtype=np.float32)
    si = loaded.scene.ray_intersect(mi.Ray3f(mi.Point3f(*[col(origins, i) for i in range(3)]),
                                             mi.Vector3f(*[col(dirs, i) for i in range(3)])))
    valid = np.array(si.is_valid()).reshape(n)
    t = np.where(valid, np.array(si.t, dtype=np.float64).reshape(n), np.inf)
    normal = np.where(valid[:, None], np.array(si.n, dtype=np.float64).reshape(3, n).T, 0.0)
    return _Hits(t=t, normal=normal)


def scored_frames(path: PathSpec, max_frames: int) -> np.ndarray:
    """Indices of the path frames the cost model scores: all, or ``max_frames`` evenly spaced ones."""
    if path.frames <= max_frames:
        return np.arange(path.frames)
    return np.unique(np.rint(np.linspace(0, path.frames - 1, max_frames)).astype(int))


def _cheap_camera(camera: Camera, size: int) -> Camera:
    """``camera`` at ``size`` pixels on its long side (at least 1 on the other)."""
    w, h = camera.width, camera.height
    f = size / max(w, h)
    return Camera(camera.eye, camera.forward, camera.up, camera.fov, max(1, round(w * f)), max(1, round(h * f)))


def frame_samples(loaded: LoadedScene, path: PathSpec, settings: PlacementSettings) -> FrameSamples:
    """The hit points of the scored frames' cheap casts, with each point's real-resolution pixel footprint."""
    kept, eyes, points, normals, area, counts = [], [], [], [], [], []
    for i in scored_frames(path, settings.max_frames):
        real = path.camera(int(i))
        cam = _cheap_camera(real, settings.frame_size)
        d = cam.pixel_directions().reshape(-1, 3)
        length = np.linalg.norm(d, axis=1)
        unit = d / length[:, None]
        eye = np.asarray(real.eye)
        hits = depth_cast(loaded, np.broadcast_to(eye, unit.shape), unit)
        ok = np.isfinite(hits.t)
        if not ok.any():
            continue
        # solid angle per sample in this direction, in units of the sample at the image centre
        omega = 1.0 / length[ok] ** 3
        cos = np.maximum(np.abs(np.einsum("ij,ij->i", hits.normal[ok], unit[ok])), _GRAZING_COS)
        kept.append(int(i))
        eyes.append(eye)
        points.append(eye + hits.t[ok, None] * unit[ok])
        normals.append(hits.normal[ok])
        area.append(omega * hits.t[ok] ** 2 / cos)
        counts.append(int(ok.sum()))
    if not kept:
        raise UserError(f"path {path.name!r} sees no geometry in any frame; nodes cannot be placed for it")
    frame_of = np.repeat(np.arange(len(kept)), counts)
    return FrameSamples(frames=np.array(kept), eyes=np.array(eyes), points=np.concatenate(points),
                        normals=np.concatenate(normals), frame_of=frame_of,
                        starts=np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp),
                        area=np.concatenate(area))


def arc_positions(path: PathSpec, fractions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points at ``fractions`` (0..1) of the path's eye polyline by arc length, float64 (n, 3), and the
    frame each lies in or at, int (n,); a path that only turns gives its one eye and frame 0 for all."""
    eyes = np.array([path.camera(i).eye for i in range(path.frames)])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(eyes, axis=0), axis=1))])
    fractions = np.asarray(fractions, dtype=np.float64)
    if arc[-1] <= 0:
        return np.repeat(eyes[:1], len(fractions), axis=0), np.zeros(len(fractions), dtype=int)
    s = fractions * arc[-1]
    pos = np.stack([np.interp(s, arc, eyes[:, k]) for k in range(3)], axis=1)
    return pos, np.minimum(np.searchsorted(arc, s), path.frames - 1)


def _station_axes(path: PathSpec, pos: np.ndarray, frame: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Lateral and vertical unit directions (n, 3) at each station: across the path and along the camera up."""
    tangent = np.gradient(pos, axis=0) if len(pos) > 1 else np.zeros_like(pos)
    lateral, vertical = [], []
    for t, i in zip(tangent, frame):
        right, up, _ = path.camera(int(i)).basis()
        t = t - (t @ up) * up
        # across the walk in the camera's horizontal; where the path stands still (or climbs straight up), the
        # camera's right
        side = np.cross(t, up) if np.linalg.norm(t) > 1e-9 * scale else right
        lateral.append(side / np.linalg.norm(side))
        vertical.append(up)
    return np.array(lateral), np.array(vertical)


def _raw_candidates(path: PathSpec, settings: PlacementSettings, scale: float) -> tuple[np.ndarray, ...]:
    """Every candidate position before the free-space checks, deduplicated: (positions, station, offsets)."""
    n = settings.stations
    pos, frame = arc_positions(path, np.linspace(0.0, 1.0, n) if n > 1 else np.array([0.5]))
    lateral, vertical = _station_axes(path, pos, frame, scale)
    offsets = [(0.0, 0.0)] + [(s * a, 0.0) for a in settings.lateral if a > 0 for s in (-1, 1)] \
        + [(0.0, s * a) for a in settings.vertical if a > 0 for s in (-1, 1)]
    out, station, off = [], [], []
    for j in range(n):
        for a, b in offsets:
            out.append(pos[j] + scale * (a * lateral[j] + b * vertical[j]))
            station.append(j)
            off.append((a, b))
    out = np.array(out)
    # stations of a path that stands still coincide: keep each position once
    _, first = np.unique(np.round(out / (scale * 1e-6)), axis=0, return_index=True)
    first = np.sort(first)
    return out[first], np.array(station)[first], np.array(off, dtype=np.float64)[first]


def cube_node(loaded: LoadedScene, center: np.ndarray, face_size: int) -> Node:
    """A depth-only cube map (zero colour, geometric normals) at ``center``, ``face_size`` pixels per face."""
    d = face_directions(face_size).reshape(-1, 3)
    length = np.linalg.norm(d, axis=1)
    unit = d / length[:, None]
    hits = depth_cast(loaded, np.broadcast_to(np.asarray(center, dtype=np.float64), unit.shape), unit)
    shape = (6, face_size, face_size)
    return Node(center, np.zeros(shape + (3,), np.float32), (hits.t / length).reshape(shape),
                np.isfinite(hits.t).reshape(shape), hits.normal.reshape(shape + (3,)))


def _free_weights(loaded: LoadedScene, positions: np.ndarray, samples: FrameSamples,
                  settings: PlacementSettings, margin: float) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int]]:
    """Which ``positions`` are free (inside the bounds, outside objects, ``margin`` from every surface), the
    `density_weight` rows of those that are, and how many each check dropped. One cube map at a time: at
    useful face sizes all of them would not fit in memory together."""
    inside_box = np.all((positions >= loaded.lo) & (positions <= loaded.hi), axis=1)
    free = inside_box.copy()
    if free.any():
        back = back_faces(loaded, positions[free])
        free[np.flatnonzero(free)[back > len(INSIDE_DIRS) / 2]] = False
    outside = int(free.sum())
    length = np.linalg.norm(face_directions(settings.face_size), axis=-1)
    rows = []
    for k in np.flatnonzero(free):
        node = cube_node(loaded, positions[k], settings.face_size)
        if float(np.min(node.depth * length)) < margin:
            free[k] = False
            continue
        rows.append(density_weight(node, samples))
    weight = np.stack(rows) if rows else np.zeros((0, len(samples.points)), np.float32)
    return free, weight, (int((~inside_box).sum()), int(inside_box.sum()) - outside, outside - len(rows))


def density_weight(node: Node, samples: FrameSamples) -> np.ndarray:
    """Per frame point, the candidate's weight (module docstring): 0 where `seen_by` says it does not see the
    point, else ``min(1, a_frame / a_node)`` (at least `MIN_WEIGHT`), float32 (P,)."""
    seen = np.flatnonzero(seen_by(samples.points, node))
    w = np.zeros(len(samples.points), np.float32)
    r = samples.points[seen] - node.center
    dist = np.linalg.norm(r, axis=1)
    unit = r / dist[:, None]
    # a cube sample's solid angle over |d|^3 (d with major component 1), in units of a face centre's
    omega = np.max(np.abs(unit), axis=1) ** 3
    cos = np.maximum(np.abs(np.einsum("ij,ij->i", samples.normals[seen], unit)), _GRAZING_COS)
    w[seen] = np.clip(samples.area[seen] / (omega * dist ** 2 / cos), MIN_WEIGHT, 1.0)
    return w


def build_model(spec: SceneSpec, path: PathSpec, *, variant: str,
                settings: PlacementSettings = PlacementSettings()) -> CostModel:
    """Candidates near ``path`` and the weight of every scored frame point for each (module docstring).

    Parameters
    ----------
    spec, path : SceneSpec, PathSpec
        The scene (its own nodes are ignored) and the path to place nodes for.
    variant : str, keyword-only
        Mitsuba variant (`harness.render.variant.resolve_variant`).
    settings : PlacementSettings, keyword-only
        Sizes of the casts and of the candidate set.
    """
    t0 = time.perf_counter()
    loaded = loaded_scene(spec, variant)
    samples = frame_samples(loaded, path, settings)
    scale = float(np.median(np.linalg.norm(samples.points - samples.eyes[samples.frame_of], axis=1)))
    raw, station, offset = _raw_candidates(path, settings, scale)
    keep, weight, dropped = _free_weights(loaded, raw, samples, settings, settings.clearance * scale)
    if not len(weight):
        raise UserError(f"no candidate node position near path {path.name!r} is in free space (of {len(raw)}: "
                        f"{dropped[0]} outside the scene bounds, {dropped[1]} inside objects, {dropped[2]} too close "
                        "to a surface); move the path away from the geometry")
    counts = np.bincount(samples.frame_of, minlength=len(samples.frames))
    candidates = CandidateSet(positions=raw[keep], station=station[keep], offset=offset[keep], scale=scale,
                              dropped=dropped)
    return CostModel(candidates=candidates, samples=samples, weight=weight,
                     point_weight=1.0 / (len(samples.frames) * counts[samples.frame_of]), settings=settings,
                     seconds=time.perf_counter() - t0)
