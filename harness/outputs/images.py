"""A run's pictures outside the report: per-frame image files (``--save-images``), and the region map
colours the report shares.

`ImageWriter` writes, for every frame ``NNNN`` (four digits, as ``render`` names truth frames), under the
output folder's ``images/``:

- ``truth/NNNN.png``: the ground truth, display-referred: the image every score compares, rounded to 8 bits;
- ``truth/NNNN.exr``: the ground truth, linear, with its depth, hit mask, normals and camera
  (`harness.render.mitsuba.write_frame`; `harness.render.mitsuba.read_frame` reads it back);
- ``regions/NNNN.png``: the frame's region map in the report's colours, edges hatched;
  ``regions/NNNN.exr``: channels ``class`` (index into `harness.score.regions.CLASSES`) and ``edges`` (1 on an edge);
- ``<strategy>/NNNN.png`` and ``<strategy>/NNNN.exr``: the synthesis, display-referred and linear (channels
  ``R G B``, and ``tear`` and ``background``: 1 where the view has a gap fill or sky, `ibr.merge.View`);
- ``<strategy>/error/NNNN.exr``: channel ``sq_error``, the squared display error per pixel, mean of the
  three channels (so its mean is the MSE of the frame's PSNR: ``-10 log10(mean)``);
  ``<strategy>/error/NNNN.png``: its square root (the RMS error, 0..1) in magma.

Every file is written atomically and inside the output folder (`harness.outputs.folders.OutputDir`).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from harness.errors import UserError
from harness.outputs.folders import OutputDir
from harness.score.regions import CLASSES, Regions
from ibr.camera import Camera
from ibr.display import quantize, save_png
from ibr.exr import make_header, write_exr_atomic

if TYPE_CHECKING:
    from harness.evaluate.scoring import FrameSynthesis

FOLDER = "images"
"""The subfolder of the output folder that holds the image files."""
RESERVED = ("truth", "regions")
"""The folders under `FOLDER` that are not a strategy's."""
SUFFIXES = (".png", ".exr")
"""The kinds of file `ImageWriter` writes (what `OutputDir.finish` sweeps of an earlier run)."""

REGION_COLOURS = {
    "background": (0.62, 0.75, 0.90),
    "unseen": (0.85, 0.15, 0.15),
    "seen_one": (0.97, 0.68, 0.15),
    "seen_many": (0.22, 0.62, 0.30),
    "edges": (0.22, 0.22, 0.22),
    "interior": (0.78, 0.78, 0.76),
    "view_dependent": (0.55, 0.35, 0.75),
}
"""Colour of each region (`harness.score.regions.REGIONS`) in the region maps and the budget chart: sky blue
for background, red for what no node saw, amber for one node, green for several; dark and light grey
for the edge/interior split; violet for view-dependent shading."""
EDGE_HATCH = (0.08, 0.08, 0.08)
"""Edge pixels of a region map: every other pixel (a checkerboard) in this near-black, over the class colour."""


def save_display_png(path, display: np.ndarray) -> None:
    """Write display values in [0, 1] ((H, W) or (H, W, 3)) as an 8-bit PNG, each the nearest level, atomically."""
    save_png(path, quantize(display))


def region_image(regions: Regions) -> np.ndarray:
    """A frame's classes in `REGION_COLOURS`, edge pixels hatched: a checkerboard of `EDGE_HATCH`, (H, W, 3)."""
    colours = np.array([REGION_COLOURS[c] for c in CLASSES])
    label = np.asarray(regions.label, dtype=np.intp)
    image = colours[label]
    ii, jj = np.indices(label.shape)
    image[np.asarray(regions.edges, dtype=bool) & ((ii + jj) % 2 == 0)] = EDGE_HATCH
    return image


def _camera_header(camera: Camera, **labels: str) -> dict:
    """The EXR header of a frame's image: its camera, as `harness.render.mitsuba.write_frame` stores it, and labels."""
    return make_header({"eye": np.array(camera.eye, dtype=np.float64),
                        "forward": np.array(camera.forward, dtype=np.float64),
                        "up": np.array(camera.up, dtype=np.float64), "fov": float(camera.fov)}, labels)


def squared_error(truth: np.ndarray, image: np.ndarray) -> np.ndarray:
    """Per pixel, the squared difference of two display images, mean of the three channels, float32 (H, W)."""
    diff = np.asarray(truth, dtype=np.float64) - np.asarray(image, dtype=np.float64)
    return np.mean(diff * diff, axis=-1).astype(np.float32)


class ImageWriter:
    """Writes each frame's images as the run synthesizes them (the layout in the module docstring)."""

    def __init__(self, out: OutputDir, strategies: tuple[str, ...]) -> None:
        clash = sorted(set(strategies) & set(RESERVED))
        if clash:
            raise UserError(f"--save-images keeps {' and '.join(RESERVED)} images in folders of those names, and a "
                            f"strategy is named {', '.join(clash)}; register it under another name")
        self.out = out
        """The output folder (files go under its `FOLDER`)."""
        self.strategies = strategies
        """The strategies in the order the frame's views come."""

    def _file(self, *parts: str):
        return self.out.file(FOLDER, *parts)

    def write(self, frame: int, synthesis: "FrameSynthesis") -> None:
        """Every image of frame ``frame`` (`harness.evaluate.scoring.FrameSynthesis`: its truth, views and regions)."""
        from matplotlib import colormaps

        from harness.render.mitsuba import write_frame

        name, job, truth = f"{frame:04d}", synthesis.job, synthesis.truth
        save_display_png(self._file("truth", f"{name}.png"), job.truth)
        write_frame(self._file("truth", f"{name}.exr"), truth)
        self._write_regions(name, job.regions)
        for s, view, display in zip(self.strategies, synthesis.views, job.images):
            header = _camera_header(truth.camera, strategy=s, frame=frame)
            save_display_png(self._file(s, f"{name}.png"), display)
            write_exr_atomic(self._file(s, f"{name}.exr"), header, {
                "RGB": np.ascontiguousarray(view.color, dtype=np.float32),
                "tear": view.tear.astype(np.float32), "background": view.background.astype(np.float32)})
            sq = squared_error(job.truth, display)
            write_exr_atomic(self._file(s, "error", f"{name}.exr"), header, {"sq_error": sq})
            save_display_png(self._file(s, "error", f"{name}.png"), colormaps["magma"](np.sqrt(sq))[..., :3])

    def _write_regions(self, name: str, regions: Regions) -> None:
        save_display_png(self._file("regions", f"{name}.png"), region_image(regions))
        write_exr_atomic(self._file("regions", f"{name}.exr"), make_header({}), {
            "class": regions.label.astype(np.float32), "edges": regions.edges.astype(np.float32)})



class AllWriters:
    """Hands every frame to each of several `harness.evaluate.config.FrameWriter` s, in order (``check``: its
    frame collector and, with ``--save-images``, an `ImageWriter`)."""

    def __init__(self, writers) -> None:
        self.writers = tuple(writers)
        """The writers."""

    def write(self, frame: int, synthesis: "FrameSynthesis") -> None:
        """Frame ``frame`` to each writer."""
        for w in self.writers:
            w.write(frame, synthesis)
