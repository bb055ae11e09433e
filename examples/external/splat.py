"""Forward point splatting: an outside view-synthesis method for an ``ibr-harness export`` dataset.

    python examples/external/splat.py DATASET_DIR --out IMAGES_DIR [--format png|exr]

Every pixel of every training image (an exported cube face) becomes a point: a hit pixel (mask 255) is the
world point its planar depth puts it at, a sky pixel (mask 0) a direction at infinity. For each test camera the
points are projected and splatted into a z-buffer:

- each point covers a ``kx`` x ``ky`` block of pixels, its size the spacing of its right and lower neighbours
  once projected (a magnified surface gets bigger splats, so it shows no holes); where a neighbour lies across
  a depth edge, the spacing comes from the depth ratio (face depth over test depth) instead;
- the nearest depth wins a pixel; splats within `DEPTH_BAND` of it (the same surface) are blended with a
  Gaussian weight of their distance from the pixel centre, in linear light; sky loses to any geometry;
- a minified view is z-buffered at up to `SUPERSAMPLE` times its resolution each way and box-filtered back, so a
  silhouette pixel mixes both sides as a render's does;
- a pixel no splat reached takes the colour of its nearest covered pixel; a frame that sees nothing at all
  takes the mean sky colour of the training images.

It reads only the nerfstudio files the export writes: ``transforms.json`` (the training faces: ``file_path``,
``depth_file_path``, ``mask_path``, ``transform_matrix`` camera-to-world in OpenGL axes, ``fl_x fl_y cx cy w
h`` with pixel centres at +0.5) and ``transforms_test.json`` (the test cameras; without it, the frames named by
``test_filenames`` in ``transforms.json``). Images are 8-bit sRGB, depth planar float32 NPY in scene units.
It writes one image per test camera, named as that camera's ``file_path`` (``test/images/0000.png`` gives
``IMAGES_DIR/0000.png``): 8-bit sRGB PNG, or linear float32 EXR with ``--format exr``.

Only numpy, scipy, Pillow (and OpenEXR for ``--format exr``): it imports nothing of ibr or harness.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import secrets
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from scipy import ndimage

KMAX = 5
"""Largest splat side in pixels: beyond it a magnified surface's holes are left to the nearest-neighbour fill
(a bigger cap costs ``k**2`` entries per point and smears silhouettes)."""
DEPTH_BAND = 0.05
"""Splats at most this much (relative) deeper than a pixel's nearest one count as the same surface and are
blended; anything deeper is hidden. 5 % is well above the spread of one surface inside a few-pixel splat and
below the gaps between separate objects."""
SUPERSAMPLE = 4
SPLAT_PIXELS = 3.0
"""Median splat width (z-buffer pixels) the supersampling aims at: a splat much wider than the pixels it is
filtered down to grows each silhouette by only a fraction of an output pixel (3 measured best of 1, 2, 3)."""
"""Largest z-buffer supersampling factor (each way) of a minified view; costs its square in memory."""
SIZE_SLACK = 1e-3
"""How far (pixels) a splat's size may exceed an integer before its block grows by a pixel."""
EDGE_JUMP = 0.1
"""Neighbouring face pixels whose depths differ by more than this (relative) lie across a depth edge: their
projected spacing would size a splat across the gap, so the depth-ratio estimate is used there instead."""
OPENCV_FROM_OPENGL = np.diag([1.0, -1.0, -1.0])
"""Camera axes flipped between nerfstudio's OpenGL (+y up, -z forward) and OpenCV (+y down, +z forward)."""


class DatasetError(Exception):
    """A missing or malformed dataset: one line on stderr, exit 2."""


@dataclass(frozen=True)
class Camera:
    """A pinhole camera as the export writes it (pixel centres at +0.5)."""

    name: str
    """``file_path`` from the transforms file."""
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    rot: np.ndarray
    """Camera-to-world rotation in OpenCV axes (3, 3): columns are +x right, +y down, +z forward."""
    eye: np.ndarray
    """Camera centre in world coordinates (3,)."""


@dataclass(frozen=True)
class Points:
    """Every training pixel as a splat source, concatenated over the faces."""

    xyz: np.ndarray
    """World point (hit) or world direction (sky), (n, 3) float64."""
    finite: np.ndarray
    """1.0 for a point, 0.0 for a direction at infinity (homogeneous w), (n,)."""
    color: np.ndarray
    """Linear RGB, (n, 3) float32."""
    spacing: np.ndarray
    """World size of the pixel at unit test depth: face depth / face focal length (1 / focal for sky), (n,)."""
    right: np.ndarray
    """Index of the right neighbour on the same surface, or the point itself, (n,)."""
    down: np.ndarray
    """Index of the lower neighbour on the same surface, or the point itself, (n,)."""
    sky_mean: np.ndarray
    """Mean linear colour of the sky pixels (of all pixels if none is sky), (3,)."""


def srgb_to_linear(v: np.ndarray) -> np.ndarray:
    """The sRGB curve inverted: display values in [0, 1] to linear light."""
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(v: np.ndarray) -> np.ndarray:
    """Linear light to sRGB display values, clipped to [0, 1] (the curve ibr's display transform uses)."""
    v = np.clip(v, 0.0, 1.0)
    return np.where(v <= 0.0031308, v * 12.92, 1.055 * np.power(v, 1 / 2.4) - 0.055)


# ---- reading the dataset -------------------------------------------------------------------------------------

def _read_json(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such file; export the dataset first (ibr-harness export)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: not a readable transforms file ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("frames"), list):
        raise DatasetError(f"{path}: no 'frames' list; is it an ibr-harness nerfstudio export?")
    return doc


def parse_camera(frame: dict, where: str) -> Camera:
    """The `Camera` of one transforms ``frame``; DatasetError naming ``where`` if a field is missing or wrong."""
    try:
        c2w = np.asarray(frame["transform_matrix"], dtype=np.float64)
        cam = Camera(str(frame["file_path"]), int(frame["w"]), int(frame["h"]), float(frame["fl_x"]),
                     float(frame["fl_y"]), float(frame["cx"]), float(frame["cy"]),
                     c2w[:3, :3] @ OPENCV_FROM_OPENGL, c2w[:3, 3].copy())
        bad = c2w.shape != (4, 4) or not np.all(np.isfinite(c2w))
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise DatasetError(f"{where}: malformed frame ({type(e).__name__}: {e})") from None
    if bad or min(cam.width, cam.height) < 1 or min(cam.fx, cam.fy) <= 0:
        raise DatasetError(f"{where}: malformed frame {cam.name!r} (pose, size or focal length)")
    return cam


def load_cameras(root: Path) -> tuple[list[tuple[Camera, dict]], list[Camera]]:
    """The training faces (each camera with its transforms frame) and the test cameras of dataset ``root``."""
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset folder; export one first (ibr-harness export)")
    doc = _read_json(root / "transforms.json")
    tests = set(doc.get("test_filenames") or ())
    train = [(parse_camera(f, f"{root / 'transforms.json'} frame {i}"), f) for i, f in enumerate(doc["frames"])]
    train = [(c, f) for c, f in train if c.name not in tests]
    test_doc = root / "transforms_test.json"
    if test_doc.exists():
        frames = _read_json(test_doc)["frames"]
        test = [parse_camera(f, f"{test_doc} frame {i}") for i, f in enumerate(frames)]
    else:  # an export with the truth names its test frames in transforms.json too
        test = [parse_camera(f, f"{root / 'transforms.json'}") for f in doc["frames"] if f.get("file_path") in tests]
    if not train:
        raise DatasetError(f"{root / 'transforms.json'}: no training frames")
    if not test:
        raise DatasetError(f"{root}: no test cameras (transforms_test.json missing or empty)")
    return train, test


def _read_face(root: Path, cam: Camera, frame: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A face's linear colour (h, w, 3), planar depth (h, w) and hit mask (h, w), checked against its size."""
    try:
        rgb = np.asarray(Image.open(root / frame["file_path"]).convert("RGB"), dtype=np.float32) / 255.0
        depth = np.load(root / frame["depth_file_path"], allow_pickle=False).astype(np.float64)
        mask = np.asarray(Image.open(root / frame["mask_path"]).convert("L")) > 127
    except KeyError as e:
        raise DatasetError(f"{root / 'transforms.json'}: frame {cam.name!r} has no {e}") from None
    except (OSError, ValueError) as e:
        raise DatasetError(f"{root}: frame {cam.name!r}: unreadable file ({e})") from None
    shape = (cam.height, cam.width)
    if rgb.shape[:2] != shape or depth.shape != shape or mask.shape != shape:
        raise DatasetError(f"{root}: frame {cam.name!r}: image, depth or mask is not {cam.width} x {cam.height}")
    # A hit needs a usable depth; a bad one is treated as sky rather than thrown to infinity.
    hit = mask & np.isfinite(depth) & (depth > 0)
    return srgb_to_linear(rgb), depth, hit


# ---- training pixels as points --------------------------------------------------------------------------------

def pixel_rays(cam: Camera) -> np.ndarray:
    """World directions through every pixel centre, scaled so their camera z is 1 (planar depth), (h, w, 3)."""
    j, i = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    local = np.stack([(j - cam.cx) / cam.fx, (i - cam.cy) / cam.fy, np.ones_like(j)], axis=-1)
    return local @ cam.rot.T


def _neighbours(depth: np.ndarray, hit: np.ndarray, offset: int) -> tuple[np.ndarray, np.ndarray]:
    """Global indices of each pixel's right and lower neighbour where both lie on one surface (both sky, or both
    hit without a depth edge between them); the pixel itself elsewhere (its splat is then sized by depth)."""
    h, w = hit.shape
    index = offset + np.arange(h * w).reshape(h, w)
    out = []
    for axis in (1, 0):
        a, b = [slice(None)] * 2, [slice(None)] * 2
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        with np.errstate(invalid="ignore"):
            smooth = np.abs(depth[a] - depth[b]) <= EDGE_JUMP * np.minimum(depth[a], depth[b])
        same = (hit[a] & hit[b] & smooth) | (~hit[a] & ~hit[b])
        n = index.copy()
        n[a] = np.where(same, index[b], index[a])
        out.append(n.ravel())
    return out[0], out[1]


def gather_points(root: Path, train: list[tuple[Camera, dict]]) -> Points:
    """Every pixel of every training face as a point (hit) or a direction at infinity (sky)."""
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("xyz", "finite", "color", "spacing", "right", "down")}
    offset, sky = 0, []
    for cam, frame in train:
        color, depth, hit = _read_face(root, cam, frame)
        rays = pixel_rays(cam)
        # Sky keeps its ray (unit camera z) as a direction; a hit is the point its planar depth reaches.
        z = np.where(hit, depth, 1.0)
        parts["xyz"].append((np.where(hit[..., None], cam.eye, 0.0) + rays * z[..., None]).reshape(-1, 3))
        parts["finite"].append(hit.ravel().astype(np.float64))
        parts["color"].append(color.reshape(-1, 3))
        parts["spacing"].append((z / math.sqrt(cam.fx * cam.fy)).ravel())
        right, down = _neighbours(np.where(hit, depth, np.nan), hit, offset)
        parts["right"].append(right)
        parts["down"].append(down)
        sky.append(color[~hit])
        offset += hit.size
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    sky_px = np.concatenate(sky)
    sky_mean = sky_px.mean(axis=0) if len(sky_px) else cat["color"].mean(axis=0)
    return Points(cat["xyz"], cat["finite"], cat["color"].astype(np.float32), cat["spacing"], cat["right"],
                  cat["down"], sky_mean)


# ---- one test camera ------------------------------------------------------------------------------------------

def project(points: Points, cam: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous pixel coordinates x, y (centres at +0.5) and camera z of every point in ``cam``; sky points
    move with the camera's rotation only (they are at infinity). z <= 0 is behind the camera."""
    local = (points.xyz - points.finite[:, None] * cam.eye) @ cam.rot
    z = local[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = local[:, 0] / z * cam.fx + cam.cx
        y = local[:, 1] / z * cam.fy + cam.cy
    return x, y, z


def splat_sizes(points: Points, cam: Camera, keep: np.ndarray, x, y, z) -> tuple[np.ndarray, np.ndarray]:
    """The footprint (width, height) in test pixels of the points ``keep``: the largest projected distance to
    their right and lower neighbours; a missing neighbour (across an edge, off the face, behind the camera)
    counts as the depth ratio's estimate (face depth / test depth, times the focal lengths) instead."""
    fallback = points.spacing[keep] * math.sqrt(cam.fx * cam.fy) / z[keep]
    nbrs = (points.right[keep], points.down[keep])
    valid = [(n != keep) & (z[n] > 0) for n in nbrs]
    sizes = []
    for coord in (x, y):
        d = [np.where(v, np.abs(coord[n] - coord[keep]), fallback) for n, v in zip(nbrs, valid)]
        sizes.append(np.maximum(d[0], d[1]))
    return sizes[0], sizes[1]


def _expand(x, y, sx, sy) -> tuple[np.ndarray, ...]:
    """Every (point, pixel) pair of the splats: a block of ceil(size) pixels (at most `KMAX`) centred on each
    point. Returns the point (index into the given arrays), the pixel column and row, and the Gaussian weight
    of the pixel centre's distance from the point."""
    # A size a rounding above an integer (a same-grid reprojection: exactly 1) keeps that integer, else every
    # pixel would take in its neighbours.
    kx = np.clip(np.ceil(sx - SIZE_SLACK), 1, KMAX).astype(np.int64)
    ky = np.clip(np.ceil(sy - SIZE_SLACK), 1, KMAX).astype(np.int64)
    counts = kx * ky
    owner = np.repeat(np.arange(len(x)), counts)
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    k = kx[owner]
    # Pixel j's centre is j + 0.5: a block of k starts at the first centre at or right of x - k/2.
    col = np.ceil(x - kx / 2 - 0.5).astype(np.int64)[owner] + within % k
    row = np.ceil(y - ky / 2 - 0.5).astype(np.int64)[owner] + within // k
    # sigma is half the splat (at least half a pixel): splats of one surface blend smoothly into each other
    # instead of showing blocks.
    dx = (col + 0.5 - x[owner]) / np.maximum(sx, 1.0)[owner]
    dy = (row + 0.5 - y[owner]) / np.maximum(sy, 1.0)[owner]
    return owner, col, row, np.exp(-2.0 * (dx * dx + dy * dy))


def _visible(pix: np.ndarray, depth: np.ndarray, n: int) -> np.ndarray:
    """Which splat entries lie on their pixel's nearest surface: at most `DEPTH_BAND` deeper than the nearest
    entry of that pixel (the z-buffer: nearest depth wins, and what is nearly as near is the same surface)."""
    nearest = np.full(n, np.inf)
    np.minimum.at(nearest, pix, depth)
    return depth <= nearest[pix] * (1.0 + DEPTH_BAND)


def supersampling(sx: np.ndarray, sy: np.ndarray) -> int:
    """How many z-buffer pixels per output pixel (each way) a frame needs: enough that its median splat is
    `SPLAT_PIXELS` wide. A minified view z-buffered at its own resolution gives each silhouette pixel wholly to the
    nearer surface; at this factor, box-filtered back, it is a mixed pixel as in a render."""
    if len(sx) == 0:
        return 1
    median = max(float(np.median(np.sqrt(sx * sy))), 1e-6)
    return int(np.clip(np.ceil(SPLAT_PIXELS / median - SIZE_SLACK), 1, SUPERSAMPLE))


def splat(points: Points, cam: Camera) -> tuple[np.ndarray, np.ndarray, int]:
    """The points z-buffered into ``cam`` at a `supersampling` factor f: linear colour (f h, f w, 3), the mask of
    the pixels some splat covered, and f."""
    x, y, z = project(points, cam)
    inside = (z > 0) & (x > -KMAX) & (x < cam.width + KMAX) & (y > -KMAX) & (y < cam.height + KMAX)
    keep = np.flatnonzero(inside)
    sx, sy = splat_sizes(points, cam, keep, x, y, z)
    f = supersampling(sx, sy)
    h, w = cam.height * f, cam.width * f
    # The camera f times finer (fx, cx, ... times f) puts every point at f times its coordinates.
    owner, col, row, weight = _expand(x[keep] * f, y[keep] * f, sx * f, sy * f)
    on = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    owner, weight, pix = keep[owner[on]], weight[on], (row * w + col)[on]
    # Sky is at infinity: it loses every pixel to geometry and is all one depth among itself.
    depth = np.where(points.finite[owner] > 0, z[owner], np.inf)
    same = _visible(pix, depth, h * w)
    pix, weight, owner = pix[same], weight[same], owner[same]
    total = np.bincount(pix, weight, minlength=h * w)
    color = np.stack([np.bincount(pix, weight * points.color[owner, c], minlength=h * w) for c in range(3)], -1)
    covered = total > 0
    color[covered] /= total[covered, None]
    return color.reshape(h, w, 3), covered.reshape(h, w), f


def fill_holes(color: np.ndarray, covered: np.ndarray, sky_mean: np.ndarray) -> np.ndarray:
    """``color`` with every uncovered pixel set to its nearest covered pixel's colour (the mean sky colour if
    none is covered): a disocclusion takes what surrounds it rather than a flat colour."""
    if covered.all():
        return color
    if not covered.any():
        return np.broadcast_to(sky_mean, color.shape).copy()
    ri, ci = ndimage.distance_transform_edt(~covered, return_distances=False, return_indices=True)
    return color[ri, ci]


def render(points: Points, cam: Camera) -> np.ndarray:
    """The method's linear RGB image (h, w, 3) float32 of test camera ``cam``."""
    color, covered, f = splat(points, cam)
    color = fill_holes(color, covered, points.sky_mean)
    # The box filter back to the output's pixels: each is the mean of its f x f z-buffer pixels.
    return color.reshape(cam.height, f, cam.width, f, 3).mean(axis=(1, 3)).astype(np.float32)


# ---- writing the images -------------------------------------------------------------------------------------

def output_name(cam: Camera, fmt: str) -> str:
    """The file a test camera's image goes to: its ``file_path``'s stem (the export's frame index, ``0000``)."""
    return f"{Path(cam.name).stem}.{fmt}"


def _write_atomic(path: Path, write) -> None:
    # A hidden sibling renamed into place: a reader (the score command) never sees half an image.
    tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp{path.suffix}"
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_image(path: Path, linear: np.ndarray, fmt: str) -> None:
    """``linear`` (h, w, 3) as an 8-bit sRGB PNG or a linear float32 EXR at ``path``, atomically."""
    if fmt == "png":
        srgb = np.round(linear_to_srgb(linear) * 255.0).astype(np.uint8)
        _write_atomic(path, lambda tmp: Image.fromarray(srgb, "RGB").save(tmp, format="PNG"))
        return
    import OpenEXR  # only --format exr needs it

    channels = {c: np.ascontiguousarray(linear[..., i], dtype=np.float32) for i, c in enumerate("RGB")}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    _write_atomic(path, lambda tmp: OpenEXR.File(header, channels).write(str(tmp)))


# ---- the command line ----------------------------------------------------------------------------------------

def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line: the dataset folder, ``--out`` and ``--format``."""
    p = argparse.ArgumentParser(prog="splat.py", description="Forward point splatting of an ibr-harness "
                                "nerfstudio export: one image per test camera.")
    p.add_argument("dataset", type=Path, help="folder of an `ibr-harness export --format nerfstudio`")
    p.add_argument("--out", type=Path, required=True, help="folder for the images (made if missing)")
    p.add_argument("--format", choices=("png", "exr"), default="png",
                   help="8-bit sRGB PNG or linear float32 EXR (default %(default)s)")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary line")
    return p.parse_args(argv)


def run(args: argparse.Namespace) -> int:
    """Render every test camera of ``args.dataset`` into ``args.out``."""
    start = time.perf_counter()
    train, test = load_cameras(args.dataset)
    points = gather_points(args.dataset, train)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DatasetError(f"{args.out}: cannot make the output folder ({e.strerror})") from None
    for cam in test:
        write_image(args.out / output_name(cam, args.format), render(points, cam), args.format)
    if not args.quiet:
        print(f"splat: {len(test)} image(s) from {len(train)} face(s) ({len(points.color)} points) in "
              f"{args.out} in {time.perf_counter() - start:.1f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point: exit 0, or 2 with one line on stderr for a missing or malformed dataset."""
    args = parse_args(argv)
    try:
        return run(args)
    except DatasetError as e:
        print(f"splat.py: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
