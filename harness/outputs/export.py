"""Export: a scene's rendered node faces as a training set and a path's frames as its test split, for methods
that run outside ibr (a nerfstudio ``transforms.json``, a COLMAP text model, or the images alone).

Every convention here is stated in the README's "Exported datasets" section:

- Pixel centres at +0.5 (nerfstudio's and COLMAP's convention): pixel column ``j`` is centred at ``x = j + 0.5``.
  A cube face of size s samples ``u = 2j/(s-1) - 1`` (`ibr.cubemap.face_uv`: its border samples lie on the
  cube's edges), so its pinhole intrinsics are ``fx = fy = (s-1)/2`` and ``cx = cy = s/2``; in a
  pixel-centre-at-integer convention ``cx = cy = (s-1)/2``. A face spans 90 degrees from its first to its last
  sample centre (``2*atan(s/(s-1))`` from border to border). A path frame of width W and horizontal field of
  view f has ``fx = fy = W / (2 tan(f/2))``, ``cx = W/2``, ``cy = H/2``.
- Colour: 8-bit sRGB PNG through ibr's display transform (`ibr.display.to_display`, the images the metrics score).
- Depth: planar (z along the camera's optical axis, not the ray distance), scene units, float32 NPY
  (``depth_unit_scale_factor`` 1); 0 where the camera saw sky.
- Mask: 8-bit PNG, 255 where the pixel's ray hit geometry, 0 where it saw sky (nerfstudio and COLMAP both read 0
  as "ignore this pixel").
- Poses: nerfstudio camera-to-world in OpenGL axes (+x right, +y up, -z forward); COLMAP world-to-camera
  (``qw qx qy qz``, ``tx ty tz``) in OpenCV axes (+x right, +y down, +z forward). World units and axes are the
  scene's own.
- COLMAP points: the training faces' exported depth back-projected at an even pixel grid (`point_stride`),
  each with its pixel's exported colour, error 0 and a track of one observation: its own face's pixel centre,
  listed in that image's ``POINTS2D``.
"""
from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from harness.errors import UserError
from harness.outputs.folders import OutputDir
from harness.render.cache import Cache
from harness.render.mitsuba import face_size, render_node, render_truth
from harness.scene.spec import PathSpec, SceneSpec
from ibr.atomic import atomic_path, write_text_atomic
from ibr.camera import Camera
from ibr.cubemap import face_camera
from ibr.display import save_png, to_display

FORMATS = ("nerfstudio", "colmap", "images")
"""What ``ibr-harness export --format`` writes beside the images: transforms.json, a COLMAP text model, nothing."""
FACE_TAGS = ("px", "nx", "py", "ny", "pz", "nz")
"""File-name tags of the faces +X, -X, +Y, -Y, +Z, -Z (names stay plain: no signs)."""
SUBFOLDERS = ("images", "depth", "masks", "test", "sparse")
"""The folders an export writes under its output folder (each refused if it is a link)."""
TRAIN_MODEL, TEST_MODEL = ("sparse", "0"), ("sparse", "test")
"""Where the COLMAP text models of the training faces and of the test cameras go."""
OPENCV_FROM_OPENGL = np.diag([1.0, -1.0, -1.0])
"""Camera axes flipped between OpenGL (+y up, -z forward) and OpenCV (+y down, +z forward)."""
DEFAULT_POINTS = 100_000
"""Most depth-derived points a COLMAP export writes to ``sparse/0/points3D.txt`` (``--points``)."""


@dataclass(frozen=True, eq=False)
class ExportView:
    """One exported pinhole image: its file names, intrinsics (pixel centres at +0.5) and pose."""

    name: str
    """File stem (``node000_px``, ``0000``)."""
    folder: tuple[str, ...]
    """Folder its images, depth and mask folders sit in: () for the training faces, ("test",) for the frames."""
    width: int
    """Width in pixels."""
    height: int
    """Height in pixels."""
    fx: float
    """Focal length in pixels, horizontal."""
    fy: float
    """Focal length in pixels, vertical."""
    cx: float
    """Principal point, pixels from the image's left edge."""
    cy: float
    """Principal point, pixels from the image's top edge."""
    c2w: np.ndarray
    """Camera-to-world 4x4 in OpenGL camera axes (+x right, +y up, -z forward), float64."""

    def part(self, kind: str, suffix: str) -> tuple[str, ...]:
        """The path parts of this view's ``kind`` file (images, depth, masks)."""
        return (*self.folder, kind, f"{self.name}{suffix}")

    def relative(self, kind: str, suffix: str) -> str:
        """The same file as a relative POSIX path."""
        return "/".join(self.part(kind, suffix))


def _c2w(camera: Camera) -> np.ndarray:
    r, u, f = camera.basis()
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = r, u, -f, camera.eye
    return m


def face_view(center, face: int, size: int, k: int) -> ExportView:
    """The view of face ``face`` (of size ``size``) of node ``k`` at ``center``: exact edge-to-edge intrinsics."""
    # (s-1)/2 written out: the generic formula through face_fov's tangent would round it.
    f = (size - 1) / 2.0 if size > 1 else 0.5
    return ExportView(f"node{k:03d}_{FACE_TAGS[face]}", (), size, size, f, f, size / 2.0, size / 2.0,
                      _c2w(face_camera(center, face, size)))


def frame_view(camera: Camera, i: int) -> ExportView:
    """The view of path frame ``i`` taken by ``camera`` (square pixels, principal point at the centre)."""
    f = camera.width / (2.0 * math.tan(math.radians(camera.fov) / 2.0))
    return ExportView(f"{i:04d}", ("test",), camera.width, camera.height, f, f, camera.width / 2.0,
                      camera.height / 2.0, _c2w(camera))


def world_to_opencv(c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (3, 3) and translation (3,) taking world points into OpenCV camera axes (COLMAP's pose)."""
    rot = (c2w[:3, :3] @ OPENCV_FROM_OPENGL).T
    return rot, -rot @ c2w[:3, 3]


def quaternion(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (qw, qx, qy, qz), qw >= 0, of a rotation matrix (Shepperd's method: the largest of the
    four squared components is taken from the diagonal, so no division by a small number)."""
    m = np.asarray(rot, dtype=np.float64)
    diag = np.array([np.trace(m), m[0, 0] - m[1, 1] - m[2, 2], m[1, 1] - m[0, 0] - m[2, 2],
                     m[2, 2] - m[0, 0] - m[1, 1]])
    i = int(np.argmax(diag))
    q = np.empty(4)
    q[i] = math.sqrt(max(1.0 + diag[i], 0.0)) / 2.0
    s = 4.0 * q[i]
    off = {0: (m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]),
           1: (m[2, 1] - m[1, 2], m[0, 1] + m[1, 0], m[0, 2] + m[2, 0]),
           2: (m[0, 2] - m[2, 0], m[0, 1] + m[1, 0], m[1, 2] + m[2, 1]),
           3: (m[1, 0] - m[0, 1], m[0, 2] + m[2, 0], m[1, 2] + m[2, 1])}[i]
    q[[j for j in range(4) if j != i]] = np.asarray(off) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _save_npy(path, array: np.ndarray) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.save(fh, array)


def write_view_files(out: OutputDir, view: ExportView, color, depth, hit) -> tuple[np.ndarray, np.ndarray]:
    """A view's sRGB PNG, planar depth NPY (0 where sky) and mask PNG (255 geometry, 0 sky), each atomically;
    returns the sRGB image (uint8) and depth (float32) as written."""
    hit = np.asarray(hit, dtype=bool)
    srgb, planar = to_display(color), np.where(hit, depth, 0.0).astype(np.float32)
    save_png(out.file(*view.part("images", ".png")), srgb)
    _save_npy(out.file(*view.part("depth", ".npy")), planar)
    save_png(out.file(*view.part("masks", ".png")), np.where(hit, 255, 0).astype(np.uint8))
    return srgb, planar


@dataclass(frozen=True, eq=False)
class FacePoints:
    """Depth-derived 3D points of one exported training image, each observed at one of its pixel centres."""

    xy: np.ndarray
    """Observations, (n, 2) float64: pixel centres (+0.5) ``x`` right, ``y`` down, in the image's POINTS2D order."""
    xyz: np.ndarray
    """World positions, (n, 3) float64: the pixel's ray scaled to its exported planar depth."""
    rgb: np.ndarray
    """Colours, (n, 3) uint8: the exported 8-bit sRGB of the pixel."""


NO_POINTS = FacePoints(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
"""An image that observes no point (a test camera, or ``--points 0``)."""


def point_stride(sizes: Sequence[int], budget: int) -> int:
    """The smallest grid stride g (pixels, rows and columns alike) at which faces of ``sizes`` hold at most
    ``budget`` samples in all (``ceil(s / g)`` squared each), or ``max(sizes)`` (one sample a face) where even
    that is more than ``budget`` (`thin` then drops some); 0 when ``budget`` is 0 or there are no faces."""
    if budget <= 0 or not sizes:
        return 0
    # Grid counts shrink roughly as 1/g^2, so start just below the continuous answer and step up: few steps.
    g = max(1, math.isqrt(sum(s * s for s in sizes) // budget))
    while g < max(sizes) and sum((-(-s // g)) ** 2 for s in sizes) > budget:
        g += 1
    return min(g, max(sizes))


def thin(clouds: Sequence[FacePoints], budget: int) -> list[FacePoints]:
    """``clouds`` with at most ``budget`` points in all: evenly spaced ones over the points in order, where
    there are more (only when `point_stride` had fewer samples to give than faces)."""
    total = sum(len(c.xy) for c in clouds)
    if total <= budget:
        return list(clouds)
    keep = np.zeros(total, bool)
    keep[(np.arange(budget) * total) // budget] = True
    out, start = [], 0
    for c in clouds:
        k, start = keep[start:start + len(c.xy)], start + len(c.xy)
        out.append(FacePoints(c.xy[k], c.xyz[k], c.rgb[k]))
    return out


def face_points(view: ExportView, srgb: np.ndarray, depth: np.ndarray, stride: int) -> FacePoints:
    """The points of ``view`` at every ``stride``-th pixel in both directions (the grid centred in the image)
    where its exported planar ``depth`` (float32, 0 for sky) saw geometry, with the pixels' ``srgb`` colours."""
    if stride <= 0:
        return NO_POINTS
    rows, cols = (np.arange((n - 1 - stride * ((n - 1) // stride)) // 2, n, stride)
                  for n in (view.height, view.width))
    i, j = (a.ravel() for a in np.meshgrid(rows, cols, indexing="ij"))
    z = depth[i, j].astype(np.float64)
    keep = np.isfinite(z) & (z > 0)
    i, j, z = i[keep], j[keep], z[keep]
    xy = np.stack([j + 0.5, i + 0.5], axis=-1)
    local = np.stack([(xy[:, 0] - view.cx) / view.fx * z, (xy[:, 1] - view.cy) / view.fy * z, z], axis=-1)
    world = local @ (view.c2w[:3, :3] @ OPENCV_FROM_OPENGL).T + view.c2w[:3, 3]
    return FacePoints(xy, world, np.ascontiguousarray(srgb[i, j, :3], dtype=np.uint8))


def _ns_frame(view: ExportView, *, files: bool) -> dict:
    frame = {"file_path": view.relative("images", ".png")}
    if files:
        frame.update(depth_file_path=view.relative("depth", ".npy"), mask_path=view.relative("masks", ".png"))
    frame.update(transform_matrix=view.c2w.tolist(), fl_x=view.fx, fl_y=view.fy, cx=view.cx, cy=view.cy,
                 w=view.width, h=view.height)
    return frame


def transforms(train: Sequence[ExportView], test: Sequence[ExportView], *, with_truth: bool,
               about: dict) -> tuple[dict, dict]:
    """nerfstudio's ``transforms.json`` and ``transforms_test.json`` documents.

    The first holds the training faces; with the truth it holds the test frames too (their truth images, depth
    and masks) and names the split (``train_filenames``; ``val_filenames`` and ``test_filenames`` both the
    frames, as nerfstudio wants all three once one is given). The second holds the test cameras alone, their
    ``file_path`` naming where a method's render of that frame goes.
    """
    head = {"camera_model": "OPENCV", "depth_unit_scale_factor": 1.0, "ibr_export": about}
    frames = [_ns_frame(v, files=True) for v in train]
    doc = dict(head, frames=frames)
    if with_truth:
        doc["frames"] = frames + [_ns_frame(v, files=True) for v in test]
        names = [v.relative("images", ".png") for v in test]
        doc.update(train_filenames=[f["file_path"] for f in frames], val_filenames=names, test_filenames=names)
    return doc, dict(head, frames=[_ns_frame(v, files=False) for v in test])


def _num(x: float) -> str:
    return repr(float(x))


def _mean(total: int, count: int) -> str:
    return f"{total / count:.6g}" if count else "0"


def _points3d_text(points: Sequence[FacePoints]) -> str:
    lines, pid = [], 1
    for image_id, pts in enumerate(points, start=1):
        for idx, (p, c) in enumerate(zip(pts.xyz.tolist(), pts.rgb.tolist())):
            # Error 0: the point is its one observation's ray at the exported depth, so it reprojects onto it.
            lines.append(f"{pid} {p[0]!r} {p[1]!r} {p[2]!r} {c[0]} {c[1]} {c[2]} 0 {image_id} {idx}")
            pid += 1
    return "\n".join(["# 3D point list with one line of data per point:",
                      "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
                      f"# Number of points: {len(lines)}, mean track length: {_mean(len(lines), len(lines))}",
                      *lines]) + "\n"


def colmap_model(views: Sequence[ExportView], points: Sequence[FacePoints] | None = None) -> dict[str, str]:
    """COLMAP's text model of ``views``, with COLMAP's own header lines.

    Parameters
    ----------
    views : sequence of ExportView
        The images, in IMAGE_ID order from 1.
    points : sequence of FacePoints, optional
        Each view's depth-derived points (default none). POINT3D_IDs run from 1 over the views in order; each
        point's track is its one observation, listed in its view's POINTS2D line.

    Returns
    -------
    dict
        ``cameras.txt`` (one PINHOLE camera per distinct intrinsics), ``images.txt`` (world-to-camera, OpenCV
        axes; names relative to the views' ``images`` folder) and ``points3D.txt``, by file name.
    """
    points = list(points) if points is not None else [NO_POINTS] * len(views)
    if len(points) != len(views):
        raise ValueError(f"colmap_model: {len(points)} point sets for {len(views)} views")
    cams: dict[tuple, int] = {}
    image_lines, pid = [], 1
    for i, (v, pts) in enumerate(zip(views, points), start=1):
        key = (v.width, v.height, v.fx, v.fy, v.cx, v.cy)
        cam = cams.setdefault(key, len(cams) + 1)
        rot, t = world_to_opencv(v.c2w)
        pose = " ".join(_num(x) for x in (*quaternion(rot), *t))
        obs = " ".join(f"{x!r} {y!r} {pid + n}" for n, (x, y) in enumerate(pts.xy.tolist()))
        image_lines += [f"{i} {pose} {cam} {v.name}.png", obs]
        pid += len(pts.xy)
    cam_lines = [f"{c} PINHOLE {w} {h} {_num(fx)} {_num(fy)} {_num(cx)} {_num(cy)}"
                 for (w, h, fx, fy, cx, cy), c in cams.items()]
    observed = pid - 1
    return {"cameras.txt": "\n".join(["# Camera list with one line of data per camera:",
                                      "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
                                      f"# Number of cameras: {len(cams)}", *cam_lines]) + "\n",
            "images.txt": "\n".join(["# Image list with two lines of data per image:",
                                     "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
                                     "#   POINTS2D[] as (X, Y, POINT3D_ID)",
                                     f"# Number of images: {len(views)}, mean observations per image: "
                                     f"{_mean(observed, len(views))}", *image_lines]) + "\n",
            "points3D.txt": _points3d_text(points)}


@dataclass(frozen=True)
class Exported:
    """What an export wrote."""

    faces: int
    """Training images (node faces) written."""
    frames: int
    """Test cameras written."""
    truth: bool
    """Whether the test frames' truth images were written too."""
    removed: tuple[str, ...]
    """Files of an earlier export in the same folders, removed."""
    points: int = 0
    """Depth-derived points in the COLMAP training model's ``points3D.txt`` (0 for the other formats)."""


def _write_metadata(out: OutputDir, fmt: str, train, test, points, *, with_truth: bool, about: dict) -> None:
    if fmt == "nerfstudio":
        doc, test_doc = transforms(train, test, with_truth=with_truth, about=about)
        write_text_atomic(out.file("transforms.json"), json.dumps(doc, indent=2) + "\n")
        write_text_atomic(out.file("transforms_test.json"), json.dumps(test_doc, indent=2) + "\n")
    elif fmt == "colmap":
        for parts, views, pts in ((TRAIN_MODEL, train, points), (TEST_MODEL, test, None)):
            for name, text in colmap_model(views, pts).items():
                write_text_atomic(out.file(*parts, name), text)


def export_dataset(spec: SceneSpec, path: PathSpec, faces: Sequence[tuple[bool, ...]], sizes: Sequence[int], *,
                   fmt: str, with_truth: bool, variant: str, cache: Cache, out: OutputDir,
                   points: int = DEFAULT_POINTS, quiet: bool = False) -> Exported:
    """Write ``spec``'s node ``faces`` at their ``sizes`` (rendered or from the cache) as training images and
    ``path``'s frames as test cameras (with their truth images when ``with_truth``) under ``out``, in format
    ``fmt`` (`FORMATS`); a COLMAP export's training model holds at most ``points`` depth-derived points
    (`point_stride`, `face_points`)."""
    if fmt not in FORMATS:
        raise UserError(f"unknown export format {fmt!r}; pass --format {' | '.join(FORMATS)}")
    if points < 0:
        raise UserError(f"--points {points} is negative; pass 0 (no points) or more")
    train, test = [], [frame_view(c, i) for i, c in enumerate(path.cameras())]
    face_sizes = [face_size(spec, size) for wanted, size in zip(faces, sizes) for w in wanted if w]
    # One stride for all faces, fixed before any render: even density per pixel, nothing held back per face.
    stride, clouds = (point_stride(face_sizes, points) if fmt == "colmap" else 0), []
    total = sum(sum(f) for f in faces) + (len(test) if with_truth else 0)
    with tqdm(total=total, desc=f"export {spec.name}", unit="img", disable=True if quiet else None) as bar:
        for k, (wanted, size) in enumerate(zip(faces, sizes)):
            node = render_node(spec, k, faces=wanted, size=size, variant=variant, cache=cache)
            for f in (f for f in range(6) if node.faces[f]):
                view = face_view(node.center, f, node.color.shape[1], k)
                srgb, depth = write_view_files(out, view, node.color[f], node.depth[f], node.hit[f])
                train.append(view)
                clouds.append(face_points(view, srgb, depth, stride))
                bar.update(1)
        for view, camera in zip(test if with_truth else (), path.cameras()):
            frame = render_truth(spec, camera, variant=variant, cache=cache)
            write_view_files(out, view, frame.color, frame.depth, frame.hit)
            bar.update(1)
    about = {"scene": spec.name, "path": path.name, "variant": variant, "depth": "planar",
             "pixel_centers": 0.5, "color": "sRGB (ibr.display)", "mask": "255 geometry, 0 sky"}
    clouds = thin(clouds, points)
    _write_metadata(out, fmt, train, test, clouds, with_truth=with_truth, about=about)
    removed = [*out.finish(SUBFOLDERS[:4], ".png"), *out.finish(SUBFOLDERS[:4], ".npy"),
               *out.finish(("sparse",), ".txt")]
    return Exported(len(train), len(test), with_truth, tuple(str(p) for p in removed),
                    sum(len(c.xy) for c in clouds))
