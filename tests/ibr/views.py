"""Comparing synthesized views in tests (a helper module: test modules import it, it imports no test module)."""
from __future__ import annotations

import numpy as np


def assert_views_equal(a, b, what: str) -> None:
    """Two views equal in every field but their timings."""
    for f in ("color", "tear", "background", "contributions"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f"{what}: {f}")
        assert getattr(a, f).dtype == getattr(b, f).dtype, f"{what}: {f} dtype"
    for f in ("nodes", "faces_drawn", "triangles_drawn", "nodes_skipped"):
        assert getattr(a, f) == getattr(b, f), f"{what}: {f} {getattr(a, f)} != {getattr(b, f)}"
