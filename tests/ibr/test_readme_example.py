"""The README's Python example runs as written, on nodes ibr wrote, and its PNG shows the scene."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from PIL import Image

import ibr
from ibr.analytic import Box, cast_node, smooth_pattern
from ibr.display import display_values

README = Path(__file__).resolve().parents[2] / "README.md"
LO, HI = np.array([-5.0, 0.0, -7.0]), np.array([5.0, 5.0, 4.0])
"""A closed room (world coordinates) standing in for the scene the example names ..."""
CENTRES = (np.array([-1.5, 1.7, 0.5]), np.array([1.5, 1.7, 0.5]))
"""... and stonehenge's two node centres in it."""


def _example() -> str:
    """The first python code block of the README's "Python API" section."""
    section = README.read_text(encoding="utf-8").split("\n## Python API\n", 1)
    assert len(section) == 2, "README.md has no '## Python API' section"
    block = re.search(r"```python\n(.*?)\n```", section[1].split("\n## ", 1)[0], re.S)
    assert block, "the README's Python API section has no python code block"
    return block.group(1)


def _world(c: np.ndarray):
    """The room's texture in world coordinates, for a node at ``c`` (cast_node passes points relative to it)."""
    return lambda p, n: smooth_pattern(p + c, n)


def _truth(camera: ibr.Camera) -> np.ndarray:
    """The room seen through ``camera``, ray-cast at the pixel centres: linear RGB (H, W, 3)."""
    d = camera.pixel_directions()
    eye = np.asarray(camera.eye)
    with np.errstate(divide="ignore"):
        t_wall = np.where(d > 0, (HI - eye) / d, np.where(d < 0, (LO - eye) / d, np.inf))
    axis = np.argmin(t_wall, axis=-1)
    t = np.take_along_axis(t_wall, axis[..., None], -1)
    normal = -np.sign(np.take_along_axis(d, axis[..., None], -1)) * np.eye(3)[axis]
    return smooth_pattern(eye + d * t, normal)


def test_the_readme_python_example_runs_and_saves_the_view(tmp_path, monkeypatch, gl_ctx):
    code = _example()
    folder = tmp_path / "reports" / "stonehenge" / "nodes"
    for k, c in enumerate(CENTRES):
        ibr.write_node(folder / f"{k}.exr", cast_node([Box(LO - c, HI - c)], c, 64, shade=_world(c), relative=True))
    monkeypatch.chdir(tmp_path)
    scope = {"__name__": "readme_example"}
    exec(compile(code, f"{README}: Python API", "exec"), scope)
    png = np.asarray(Image.open(tmp_path / "view.png"))
    camera = scope["camera"]
    assert png.shape == (camera.height, camera.width, 3) and png.dtype == np.uint8
    truth = np.rint(display_values(_truth(camera)) * 255).astype(np.uint8)
    from skimage.metrics import peak_signal_noise_ratio  # here: it imports scipy.stats, a second of collection

    # The 64 px faces' texture sampling leaves ~34 dB; a mirrored or misplaced view scores under 20.
    assert peak_signal_noise_ratio(truth, png, data_range=255) > 30.0
    assert peak_signal_noise_ratio(truth, png[:, ::-1], data_range=255) < 20.0
    assert not scope["view"].tear.any() and not scope["view"].background.any()  # a closed room: all real
