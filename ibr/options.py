"""What a view's merge is parameterised by: the strategies' options, the per-node weights' parameters, and how
many nodes a view draws.

A leaf of `ibr`'s merge modules: `ibr.strategies` (the records), `ibr.merge_shader` (their GLSL) and
`ibr.merge` (the synthesizer) all read these, and this module imports none of them.
"""
from __future__ import annotations

from dataclasses import dataclass

from ibr.errors import InputError
from ibr.tolerances import tol

MAX_NODES = 4
"""Most nodes one view combines (the merge shader's texture slots; its weight output is one vec4)."""
SUPERSAMPLE_FACTORS = (1, 2, 3, 4)
"""The supersampling factors a view may be synthesized at (`MergeOptions.supersample`)."""


@dataclass(frozen=True)
class MergeOptions:
    """Parameters of the strategies (the defaults are what the harness measures)."""

    depth_tol: float = tol.merge_depth_rel
    """Relative depth difference under which two nodes' samples are the same surface."""
    fill_gaps: bool = True
    """Fill pixels no node covers with real geometry from tear triangles (paper Fig. 14b)."""
    nodes_per_view: int = 2
    """How many of the nearest nodes a view combines (the paper: 2)."""
    knn_k: int = 3
    """smooth_knn: weights fall to zero at the k-th nearest node (k - 1 nodes contribute)."""
    soft_sigma: float = 0.02
    """soft_z: width of the soft depth test, relative to the nearest depth."""
    soft_exponents: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """soft_z: exponents of (stretch x quality, nearest depth / depth, 1 / camera distance)."""
    restrict_secondary: bool = True
    """Skip a gap-filling node (later nodes in layering, zero-weight ones in blends) when the nodes
    before it left no gap (same image, less work)."""
    supersample: int = 1
    """Synthesize each view at this many times its resolution on each side and average each block (a box
    filter, as the ground truth's; `ibr.merge.Synthesizer`); 1: one sample per pixel."""

    def __post_init__(self) -> None:
        if not 0 <= self.depth_tol < 1:
            raise InputError(f"depth_tol must be in [0, 1), got {self.depth_tol}")
        if not 1 <= self.nodes_per_view <= MAX_NODES:
            raise InputError(f"nodes_per_view must be 1..{MAX_NODES}, got {self.nodes_per_view}")
        # k = 2 leaves one contributing node, whose weight is always 1: it would pop.
        if not 3 <= self.knn_k <= MAX_NODES + 1:
            raise InputError(f"knn_k must be 3..{MAX_NODES + 1}, got {self.knn_k}")
        if not self.soft_sigma > 0:
            raise InputError(f"soft_sigma must be > 0, got {self.soft_sigma}")
        k = self.supersample
        if isinstance(k, bool) or not isinstance(k, int) or k not in SUPERSAMPLE_FACTORS:
            raise InputError(f"supersample must be one of {', '.join(map(str, SUPERSAMPLE_FACTORS))}, got {k!r}")


@dataclass(frozen=True)
class WeightParams:
    """What per-node weights may depend on besides the node centres and the eye."""

    knn_k: int = 3
    """smooth_knn's k: its weights reach zero at the distance of the k-th nearest node."""
    cam_exponent: float = 1.0
    """soft_z's exponent on 1 / distance to the node."""


def merged_node_count(options: MergeOptions) -> int:
    """``options.nodes_per_view``: the nearest nodes a view combines (the paper: 2)."""
    return options.nodes_per_view


def knn_node_count(options: MergeOptions) -> int:
    """``options.knn_k - 1``: the k-th nearest node only sets where the weights reach zero."""
    return options.knn_k - 1
