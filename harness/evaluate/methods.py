"""Images of a view-synthesis method made elsewhere (``ibr-harness score``): one per path frame, read and checked.

A method's folder holds one image per frame of the path, PNG (8-bit sRGB, as display values) or EXR (linear RGB,
turned into display values the way the harness's own syntheses are: `harness.score.metrics.display_floats`).
Files are named by frame index (``0000.png``, ``17.exr``: the digits of the stem), or listed in frame order in a
``frames.txt`` of the folder (one file name per line). The folder is untrusted: every file is a regular file of
bounded size inside it, of the path's frame size, with three channels (RGB; an alpha channel is dropped) of finite,
non-negative values; a missing or extra frame is an error, never a silent skip.
"""
from __future__ import annotations

import hashlib
import io
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.errors import UserError
from harness.score import metrics
from ibr.errors import InputError
from ibr.exr import read_channels
from ibr.files import DATA_LIMIT, TEXT_LIMIT, read_regular, read_text

IMAGE_SUFFIXES = (".png", ".exr")
"""The image files a method's folder may hold: PNG is sRGB display values, EXR linear RGB."""
LIST_FILE = "frames.txt"
"""A folder's optional list of its images in frame order."""
_INDEXED = re.compile(r"^(\d+)$")


@dataclass(frozen=True)
class MethodImages:
    """A method's images of a path, one file per frame, checked for count and names (not yet read)."""

    name: str
    """The method's name in the outputs (``--name``)."""
    folder: Path
    """Where its images are."""
    files: tuple[Path, ...]
    """Each frame's image, in frame order."""


def _listed(folder: Path, frames: int) -> list[Path]:
    """The files ``frames.txt`` names, one per line in frame order (blank lines ignored)."""
    text = read_text(folder / LIST_FILE, what="frame list", limit=TEXT_LIMIT, error=UserError)
    names = [line.strip() for line in text.splitlines() if line.strip()]
    if len(names) != frames:
        raise UserError(f"{folder / LIST_FILE} lists {len(names)} images and the path has {frames} frames; list "
                        "one image per frame, in frame order")
    files = []
    for n in names:
        p = folder / n
        if Path(n).name != n or p.suffix.lower() not in IMAGE_SUFFIXES:
            raise UserError(f"{folder / LIST_FILE}: {n!r} is not a .png or .exr file name in that folder; list the "
                            "folder's own image files")
        files.append(p)
    return files


def _indexed(folder: Path, frames: int, suffixes: tuple[str, ...]) -> list[Path]:
    """The folder's images (of ``suffixes``) named by frame index, checked to be exactly frames 0 .. ``frames - 1``."""
    by_frame: dict[int, Path] = {}
    for p in sorted(folder.iterdir()):
        m = _INDEXED.match(p.stem)
        if p.suffix.lower() not in suffixes or m is None:
            continue
        i = int(m.group(1))
        if i in by_frame:
            raise UserError(f"{folder}: frame {i} has two images ({by_frame[i].name}, {p.name}); keep one, or pick "
                            "one kind with --image-type png or exr")
        by_frame[i] = p
    missing = [i for i in range(frames) if i not in by_frame]
    extra = sorted(i for i in by_frame if i >= frames)
    if missing or extra:
        said = (f"no image of frame(s) {_span(missing)}" if missing else "") + \
            ("; " if missing and extra else "") + (f"images of frame(s) {_span(extra)} past the path's end" if extra else "")
        raise UserError(f"{folder}: {said} (the path has {frames} frames, 0 to {frames - 1}); give one image per "
                        f"frame named by its index (0000.png), or list them in {LIST_FILE}")
    return [by_frame[i] for i in range(frames)]


def _span(indices: list[int]) -> str:
    """A few indices, then how many more."""
    shown = ", ".join(map(str, indices[:5]))
    return shown + (f" and {len(indices) - 5} more" if len(indices) > 5 else "")


def find_images(folder: Path | str, name: str, *, frames: int, kind: str | None = None) -> MethodImages:
    """A method's images of a path of ``frames`` frames in ``folder`` (`LIST_FILE`'s order, else by index; ``kind``
    ``"png"`` or ``"exr"``: only those files); UserError naming what is missing or extra."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"--images {folder} is not a folder; pass the folder of the method's images, one per frame")
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        raise UserError(f"--name {name!r} must be a plain name (letters, digits, '_', '.', '-'); it names the method "
                        "in the outputs")
    if kind is not None and f".{kind}" not in IMAGE_SUFFIXES:
        raise UserError(f"--image-type must be png or exr, got {kind!r}")
    suffixes = IMAGE_SUFFIXES if kind is None else (f".{kind}",)
    files = _listed(folder, frames) if (folder / LIST_FILE).exists() else _indexed(folder, frames, suffixes)
    return MethodImages(name=name, folder=folder, files=tuple(files))


def method_source(images: MethodImages) -> str:
    """A method's ``source`` in the results: where its images came from."""
    return f"imported images: {images.folder}"


def method_digest(images: MethodImages) -> str:
    """A digest of a method's files (names, sizes, modification times): which images were scored, without reading
    them twice."""
    h = hashlib.sha256()
    for p in images.files:
        st = p.stat()
        h.update(f"{p.name}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def _png_display(path: Path) -> np.ndarray:
    """A PNG's RGB as display values in [0, 1] (8 or 16 bits), float64 (H, W, 3)."""
    from PIL import Image

    try:
        with Image.open(io.BytesIO(read_regular(path, what="PNG image", limit=DATA_LIMIT, error=UserError))) as im:
            mode = im.mode
            a = np.asarray(im)
    except (OSError, ValueError, Image.DecompressionBombError) as e:
        raise UserError(f"{path}: not a readable PNG ({e}); write it again") from None
    if mode.startswith("I;16") or a.dtype == np.uint16:
        scale = 65535.0
    elif a.dtype == np.uint8:
        scale = 255.0
    else:
        raise UserError(f"{path}: a PNG of mode {mode}; write 8- or 16-bit RGB")
    if a.ndim == 2:
        raise UserError(f"{path}: a one-channel PNG; write RGB (the path's frames are colour)")
    return a[..., :3].astype(np.float64) / scale


def _exr_display(path: Path) -> np.ndarray:
    """An EXR's linear R, G, B as display values (`harness.score.metrics.display_floats`), (H, W, 3)."""
    try:
        _, ch = read_channels(path)
    except InputError as e:
        raise UserError(str(e).replace("re-render it", "write it again")) from None
    names = {k.upper(): k for k in ch}
    rgb = [names.get(c) for c in "RGB"]
    if "RGB" in ch and ch["RGB"].ndim == 3:
        linear = ch["RGB"]
    elif None not in rgb:
        linear = np.stack([ch[k] for k in rgb], axis=-1)
    else:
        raise UserError(f"{path}: no R, G and B channels (it has {', '.join(sorted(ch))}); write linear RGB")
    if not np.all(np.isfinite(linear)) or np.any(linear < 0):
        raise UserError(f"{path}: NaN, infinite or negative colour values; write finite linear RGB >= 0")
    return metrics.display_floats(linear)


def read_display(images: MethodImages, frame: int, *, shape: tuple[int, int]) -> np.ndarray:
    """Frame ``frame``'s image as display values (H, W, 3), checked to be ``shape`` (H, W)."""
    path = images.files[frame]
    if not path.exists():
        raise UserError(f"{path}: no such file (frame {frame} of method {images.name!r}); write it")
    display = _png_display(path) if path.suffix.lower() == ".png" else _exr_display(path)
    if display.shape[:2] != tuple(shape) or display.shape[2] != 3:
        raise UserError(f"{path}: {display.shape[1]}x{display.shape[0]} pixels with {display.shape[2]} channels, and "
                        f"the path's frames are {shape[1]}x{shape[0]} RGB; render the method at the path's resolution")
    return display
