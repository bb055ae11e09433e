"""The one EXR codec: the channels and ``ibr_`` header of node cube maps, truth frames and cache entries.

Channels, all float32, one image (H rows x W columns):

- ``R``, ``G``, ``B``: linear colour (box-filtered over each pixel); written as one ``RGB`` entry.
- ``Z``: planar depth along the camera's (a cube face's) axis; ``+inf`` where the ray hits nothing.
- ``hit``: 1 where the sample ray hits geometry, 0 for background.
- ``N.X``, ``N.Y``, ``N.Z``: world-space shading normal at the hit, 0 for background.

Header: ZIP compression, the file's typed values as ``ibr_<name>`` (a node's centre, a frame's
camera, a cache entry's key) and free-form provenance strings as ``ibr_<key>`` (`make_header`,
`meta_from_header`). Files are written atomically (`write_exr_atomic`).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import OpenEXR

from ibr.atomic import atomic_path
from ibr.errors import InputError
from ibr.files import DATA_LIMIT, check_regular

CHANNELS = ("R", "G", "B", "Z", "hit", "N.X", "N.Y", "N.Z")
"""The channels every node, truth frame and cache entry holds."""
PREFIX = "ibr_"
"""The prefix of every header entry the project writes."""


@dataclass(frozen=True, eq=False)
class Pixels:
    """One image's arrays as the channels hold them (any leading shape: (H, W) or (6, s, s))."""

    color: np.ndarray
    """Linear RGB, float32 (..., 3)."""
    depth: np.ndarray
    """Planar depth, float32 (...); +inf for background."""
    stored_hit: np.ndarray
    """The ``hit`` channel as stored, float32 (...): 1 hit, 0 background (anything else is damage)."""
    normal: np.ndarray
    """World-space normal, float32 (..., 3); zero for background."""

    @property
    def hit(self) -> np.ndarray:
        """True where a sample ray hit geometry, bool (...)."""
        return self.stored_hit > 0.5


def pack_channels(color, depth, hit, normal) -> dict:
    """The channel dict `write_exr_atomic` takes, from H x W (x 3) colour, depth, hit and normal."""
    c = lambda a: np.ascontiguousarray(a, dtype=np.float32)
    normal = np.asarray(normal)
    return {"RGB": c(color), "Z": c(depth), "hit": c(hit), "N.X": c(normal[..., 0]),
            "N.Y": c(normal[..., 1]), "N.Z": c(normal[..., 2])}


def unpack_channels(ch: dict) -> Pixels:
    """The arrays of a channel dict read by `read_channels` (every name in `CHANNELS` present)."""
    color = np.stack([ch["R"], ch["G"], ch["B"]], axis=-1)
    normal = np.stack([ch["N.X"], ch["N.Y"], ch["N.Z"]], axis=-1)
    return Pixels(color, ch["Z"], ch["hit"], normal)


def missing_channels(ch: dict) -> list[str]:
    """The names in `CHANNELS` that ``ch`` lacks, in order."""
    return [c for c in CHANNELS if c not in ch]


def make_header(values: dict, meta: dict | None = None, *, cube: bool = False) -> dict:
    """An EXR header: ZIP compression, ``envmap`` = cube if ``cube``, ``ibr_<name>`` for each of
    ``values`` (kept as given: arrays, numbers, strings) and then for each of ``meta`` (as strings)."""
    header = {"compression": OpenEXR.ZIP_COMPRESSION}
    if cube:
        header["envmap"] = OpenEXR.ENVMAP_CUBE
    header.update({PREFIX + k: v for k, v in values.items()})
    header.update({PREFIX + k: str(v) for k, v in (meta or {}).items()})
    return header


def meta_from_header(header: dict, reserved=()) -> dict:
    """The ``ibr_<key>`` entries of ``header`` by key (prefix dropped), less the ``reserved`` keys."""
    return {k[len(PREFIX):]: v for k, v in header.items()
            if k.startswith(PREFIX) and k[len(PREFIX):] not in reserved}


def write_exr_atomic(path, header: dict, channels: dict) -> None:
    """Write an EXR through a temporary file in the same folder, then rename it into place."""
    with atomic_path(path) as tmp:
        OpenEXR.File(header, channels).write(str(tmp))


def read_channels(path) -> tuple[dict, dict]:
    """Header and float32 channel arrays of an EXR file; InputError naming the file if unreadable or not a regular
    file of at most `ibr.files.DATA_LIMIT` bytes."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file; render it first (ibr-harness render)")
    check_regular(path, what="OpenEXR image", limit=DATA_LIMIT)
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            header = dict(f.header())
            flat = {k: np.array(v.pixels, dtype=np.float32) for k, v in f.channels().items()}
    except Exception as e:  # the OpenEXR binding raises plain Exception subclasses for corrupt data
        raise InputError(f"{path}: not a readable OpenEXR file ({e}); re-render it") from None
    return header, flat
