"""Baseline documents for the gate's tests (a helper module: test modules import it, it imports no test module)."""
from __future__ import annotations


def doc(**changes) -> dict:
    """A small valid baseline (and metrics) document, with top-level ``changes``."""
    d = {"format": 1, "scene": "spheres", "path": "short", "scene_hash": "ab" * 32, "variant": "scalar_rgb",
         "gl_renderer": "llvmpipe (LLVM 15.0.6, 256 bits)", "resolution": [64, 64], "spp": 4,
         "face_resolution": 16, "frames": 4, "triangulation": "bottomup 0.5 px",
         "strategies": {"a": {"psnr": 30.0, "ssim": 0.9, "flip": 0.05, "tear_coverage": 0.01},
                        "b": {"psnr": 28.0, "ssim": 0.8, "flip": 0.07, "tear_coverage": 0.02}}}
    d.update(changes)
    return d
