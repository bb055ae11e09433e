"""Shared fixtures: the one GL context and the Mitsuba variant, plus image dumps on failure."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

# llvmpipe uses every core by default; the CI machine has two and pytest is one process.
os.environ.setdefault("LP_NUM_THREADS", "2")

FAILURES = Path(__file__).resolve().parent / "_failures"


@pytest.fixture(scope="session")
def gl_ctx():
    """The process's moderngl context (EGL, headless)."""
    from ibr.gl import get_context

    try:
        return get_context()
    except RuntimeError as e:
        pytest.skip(reason=f"no headless OpenGL context (install libegl1 libgl1-mesa-dri): {e}")


@pytest.fixture(scope="session")
def mitsuba_variant():
    """The Mitsuba variant the harness would pick here (llvm_ad_rgb, else scalar_rgb)."""
    from harness.variant import resolve_variant

    return resolve_variant()


def dump_images(test_name: str, **images: np.ndarray) -> Path:
    """Write the images that explain a failed image test to tests/_failures/<test_name>/ as PNG."""
    import matplotlib.image

    out = FAILURES / test_name
    out.mkdir(parents=True, exist_ok=True)
    for name, img in images.items():
        a = np.nan_to_num(np.asarray(img, dtype=np.float64))
        if a.ndim == 2:
            lo, hi = float(a.min()), float(a.max())
            a = (a - lo) / (hi - lo) if hi > lo else np.zeros_like(a)
        matplotlib.image.imsave(out / f"{name}.png", np.clip(a, 0, 1) ** (1 / 2.2) if a.ndim == 3 else a)
    return out
