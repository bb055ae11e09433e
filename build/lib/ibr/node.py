"""A node: a cube map with colour and planar depth at a centre, read from and written to EXR.

File layout (OpenEXR's own cube map, see `ibr.cubemap`): one image ``s`` wide and ``6s`` tall,
``envmap`` = cube, holding the channels of `ibr.exr` (colour, planar depth ``Z`` measured from the
node centre at the exact sample direction, ``hit``, normals).

Header: ``ibr_center`` (float64 x3), ``ibr_faces`` (which faces hold data, e.g. "111111"),
``ibr_format`` (int), and free-form provenance strings ``ibr_<key>``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ibr.errors import InputError
from ibr.exr import (CHANNELS, make_header, meta_from_header, missing_channels, pack_channels,
                     read_channels, unpack_channels, write_exr_atomic)

FORMAT_VERSION = 1
_RESERVED = ("center", "faces", "format")
"""Header keys (after ``ibr_``) that are the node's own, not provenance."""


@dataclass(frozen=True, eq=False)
class Node:
    """One z-buffered cube map (a node of the paper's navigation graph)."""

    center: np.ndarray
    """Centre of projection, world units, float64 (3,)."""
    color: np.ndarray
    """Linear RGB, float32 (6, s, s, 3), faces in OpenEXR order."""
    depth: np.ndarray
    """Planar depth along each face's axis, float32 (6, s, s); +inf where nothing was hit."""
    hit: np.ndarray
    """True where a sample ray hit geometry, bool (6, s, s)."""
    normal: np.ndarray
    """World-space unit normal at the hit, float32 (6, s, s, 3); zero for background."""
    faces: tuple[bool, ...] = (True,) * 6
    """Which faces hold rendered data (a face no view needs may be skipped)."""
    meta: dict = field(default_factory=dict)
    """Provenance strings (scene hash, spp, variant, ...), written to and read from the header."""

    def __post_init__(self) -> None:
        c = np.asarray(self.center, dtype=np.float64)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise InputError(f"node centre must be 3 finite numbers, got {c.tolist()}")
        object.__setattr__(self, "center", c)
        color = np.asarray(self.color, dtype=np.float32)
        if color.ndim != 4 or color.shape[0] != 6 or color.shape[1] != color.shape[2] or color.shape[3] != 3:
            raise InputError(f"node colour must have shape (6, s, s, 3), got {color.shape}")
        s = color.shape[1]
        depth = np.asarray(self.depth, dtype=np.float32)
        hit = np.asarray(self.hit, dtype=bool)
        normal = np.asarray(self.normal, dtype=np.float32)
        for name, arr, shape in (("depth", depth, (6, s, s)), ("hit", hit, (6, s, s)),
                                 ("normal", normal, (6, s, s, 3))):
            if arr.shape != shape:
                raise InputError(f"node {name} must have shape {shape} to match the colour, got {arr.shape}")
        if len(self.faces) != 6:
            raise InputError(f"node faces must list 6 flags, got {self.faces!r}")
        faces = tuple(bool(f) for f in self.faces)
        present = np.asarray(faces)
        bad = hit & present[:, None, None] & ~(np.isfinite(depth) & (depth > 0))
        if bad.any():
            f = int(np.argwhere(bad)[0][0])
            raise InputError(f"node has {int(bad.sum())} hit samples with NaN, infinite, zero or negative "
                             f"depth (first on face {f}); re-render it or mask them with "
                             "ibr.node.mask_invalid_depth")
        if not np.all(np.isfinite(color[present])):
            raise InputError("node colour holds NaN or inf; re-render the node")
        object.__setattr__(self, "color", color)
        object.__setattr__(self, "depth", np.where(hit, depth, np.float32(np.inf)).astype(np.float32))
        object.__setattr__(self, "hit", hit)
        object.__setattr__(self, "normal", normal)
        object.__setattr__(self, "faces", faces)

    @property
    def size(self) -> int:
        """Face size s in pixels."""
        return int(self.color.shape[1])

    def points(self) -> np.ndarray:
        """Hit points relative to the centre, float64 (6, s, s, 3); inf for background."""
        from ibr.cubemap import face_directions
        with np.errstate(invalid="ignore"):
            return face_directions(self.size) * self.depth[..., None].astype(np.float64)


def mask_invalid_depth(depth, hit) -> tuple[np.ndarray, np.ndarray, int]:
    """Mark hit samples with NaN, infinite or non-positive depth as background.

    Returns the new depth, the new hit mask and the number of samples masked.
    """
    depth = np.asarray(depth, dtype=np.float32)
    hit = np.asarray(hit, dtype=bool)
    bad = hit & ~(np.isfinite(depth) & (depth > 0))
    return np.where(bad, np.float32(np.inf), depth), hit & ~bad, int(bad.sum())


def node_channels(node: Node) -> dict:
    """The node's channels in the file layout (6s rows x s columns)."""
    s = node.size
    stack = lambda a: a.reshape((6 * s, s) + a.shape[3:])
    return pack_channels(stack(node.color), stack(node.depth), stack(node.hit), stack(node.normal))


def write_node(path, node: Node) -> None:
    """Write ``node`` to ``path`` as an OpenEXR cube map (atomically)."""
    header = make_header({"center": node.center.astype(np.float64), "format": FORMAT_VERSION,
                          "faces": "".join("1" if f else "0" for f in node.faces)}, node.meta, cube=True)
    write_exr_atomic(path, header, node_channels(node))


def read_node(path, *, mask_invalid: bool = False) -> Node:
    """Read a node written by `write_node` (or any EXR cube map with these channels).

    With ``mask_invalid``, hit samples whose depth is NaN, inf or <= 0 become background
    (with a warning) instead of being rejected.
    """
    import warnings

    header, ch = read_channels(path)
    missing = missing_channels(ch)
    if missing:
        raise InputError(f"{path}: missing channel(s) {', '.join(missing)} (has {', '.join(sorted(ch))}); "
                         f"a node needs {', '.join(CHANNELS)}")
    h, w = ch["Z"].shape
    if h != 6 * w:
        raise InputError(f"{path}: image is {w}x{h}; a cube map is s wide and 6s tall (faces stacked)")
    if "ibr_center" not in header:
        raise InputError(f"{path}: header has no ibr_center; write nodes with ibr.write_node")
    s = w
    f = lambda a: a.reshape((6, s, s) + a.shape[2:])
    px = unpack_channels(ch)
    color, normal, depth, hit = f(px.color), f(px.normal), f(px.depth), f(px.hit)
    faces_flag = str(header.get("ibr_faces", "111111"))
    faces = tuple(c == "1" for c in faces_flag) if len(faces_flag) == 6 else (True,) * 6
    if mask_invalid:
        depth, hit, n = mask_invalid_depth(depth, hit)
        if n:
            warnings.warn(f"{path}: masked {n} samples with invalid depth as background", stacklevel=2)
    color = np.nan_to_num(color, nan=0.0, posinf=0.0, neginf=0.0) if mask_invalid else color
    meta = meta_from_header(header, _RESERVED)
    try:
        return Node(np.asarray(header["ibr_center"], dtype=np.float64), color, depth, hit, normal, faces, meta)
    except InputError as e:  # name the file, and the reader's own way to mask bad depth
        hint = "" if mask_invalid else " (or read it with read_node(path, mask_invalid=True))"
        raise InputError(f"{path}: {e}{hint}") from None
