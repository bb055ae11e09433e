"""Image dumps for failed image tests: what a test saw, as PNG, under tests/_failures/<test>/."""
from __future__ import annotations

from pathlib import Path

import numpy as np

FAILURES = Path(__file__).resolve().parent / "_failures"
"""Where `dump_images` writes (git-ignored)."""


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
