"""An example merge strategy for ``--plugin``: depth-weighted blending.

    ibr-harness run stonehenge --path short --plugin examples/strategies/depth_weighted.py \\
        --strategies mesh_layering,positional_weighted,depth_weighted

Per pixel, every real sample of the nodes a view draws (a ``candidate``) weighs its triangle's
quality |N.V| times its node's weight times ``(zmin / depth) ** DEPTH_POWER``, ``zmin`` being the
nearest candidate's depth. Samples of the nearest surface keep about their quality; samples of a
surface behind it fade smoothly (2 % deeper: x0.53, 10 %: x0.05, 50 %: x2e-6) instead of being cut
at a threshold as the paper's blends cut them. Node weights fall off as 1 / distance^2 from the
eye, so the nearer node leads sooner than the paper's 1 / distance.

A plugin is an ordinary Python file that registers `ibr.Strategy` records with
`ibr.register_strategy`; `ibr.strategies` states the GLSL contract (what ``merge_weights`` gets and
must set). ``ibr-harness run/check/bench --plugin FILE.py`` imports it, checks that its GLSL
compiles, runs it on a few tiny views (`ibr.probe`), and scores it with the built-ins; in Python,
``ibr.load_plugin(path, probe=ibr.probe.probe)`` does the same.
"""
import numpy as np

import ibr

DEPTH_POWER = 32.0
"""How fast a sample behind the nearest surface fades: its weight scales by (zmin / depth) ** this."""


def inverse_square_weights(centers: np.ndarray, eye: np.ndarray, params: ibr.WeightParams) -> np.ndarray:
    """Normalised 1 / distance^2 of each node from the eye; at a node's centre, that node alone.

    ``centers``: (n, 3), nearest first; ``eye``: (3,); ``params`` (k of smooth_knn, ...) is not needed here.
    """
    d = np.linalg.norm(centers - eye, axis=1)
    at = d <= 1e-12 * max(float(d.max()), 1.0)
    w = at.astype(np.float64) if at.any() else 1.0 / d**2
    return w / w.sum()


GLSL = f"""
const float DEPTH_POWER = {DEPTH_POWER!r};
void merge_weights(in Sample s[SLOTS], in float zmin, inout float w[SLOTS]) {{
    for (int i = 0; i < n; ++i)
        if (s[i].candidate) w[i] = s[i].quality * s[i].weight * pow(zmin / s[i].depth, DEPTH_POWER);
    normalize_weights(w, s);  // sum to 1; where every weight vanished, the close samples share evenly
}}
"""

ibr.register_strategy(ibr.Strategy(
    name="depth_weighted", source="example plugin: quality x node weight x (zmin / depth)^32 (examples/strategies)",
    glsl=GLSL, weights=inverse_square_weights))
