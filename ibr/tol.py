"""The one place that holds numerical tolerances (in the manner of trimesh's ``tol``)."""
from dataclasses import dataclass


@dataclass(frozen=True)
class NumericTolerances:
    """Numerical tolerances shared by every stage; change them here and nowhere else."""

    unit: float = 1e-12
    """Length below which a direction vector is treated as zero (normalisation guard)."""
    depth_rel: float = 1e-4
    """Relative agreement expected between stored planar depth and analytic depth."""
    merge_depth_rel: float = 0.02
    """Relative depth difference under which two nodes' samples are the same surface."""
    discontinuity_rel: float = 0.04
    """Relative depth jump between neighbouring samples that marks a silhouette (tear)."""
    reprojection_baseline_rel: float = 0.1
    """Reference viewer displacement of triangulation's pixel error unit, as a fraction of the
    node's median planar depth (see `ibr.triangulate`)."""
    face_tie_rel: float = 1e-5
    """Relative gap between a direction's two largest components under which reprojection treats it
    as on the cube edge and samples the lowest-index face (as triangulation's shared vertices do)."""
    gap_stretch: float = 0.5
    """A tear triangle's fragment is a visibility gap where the view magnifies its source samples
    by more than 1 / gap_stretch beyond what a pure rotation at the node centre would."""
    mip_lod_bias: float = -1.0
    """Added to log2(samples per pixel) when a view shrinks a node: mip filtering is wider than the
    ground truth's box filter, and -1 matched it best (stonehenge short path: 19.95 dB against
    19.62 dB at 0 and 19.83 dB without mipmaps)."""
    weight_eps: float = 1e-8
    """Sum of blend weights under which a pixel falls back to the nearest sample."""
    sky_weight_eps: float = 1e-6
    """Bilinear sky weight of a background pixel's four nearest samples under which none counts as
    sky (the 3x3 neighbourhood's sky is used): a 0 / 0 guard, far below a sky sample's real weight."""
    far_margin_rel: float = 1e-3
    """Relative margin on reprojection's far plane so float32 rounding never clips the farthest vertex;
    it widens the log depth range by only log(1.001) = 1e-3."""
    soft_weight_floor: float = 1e-6
    """Least stretch x quality soft_z raises to its exponent, so an edge-on triangle (0) stays finite
    under a zero or negative exponent; far below the value of any triangle really seen."""
    at_node_rel: float = 1e-12
    """Observer-to-node distance, relative to the view's farthest node (or 1, if larger), under which
    the observer is at that centre: well above float64 noise (1e-16), far below any real offset."""
    cull_margin_rel: float = 1e-12
    """Margin of the pyramid test (`ibr.cull`), relative to eye-to-centre distance plus face depth, under
    which solids that only touch (the shared apex) are apart: above float64 noise, far below a pixel."""

tol = NumericTolerances()
