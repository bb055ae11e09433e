"""The one place that holds numerical tolerances (in the manner of trimesh's ``tol``)."""
import math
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
    """Relative depth jump between neighbouring samples that marks a silhouette (tear); `ibr.visibility.seen_by`
    carries no surface across such a jump to a point behind the nearer side."""
    reprojection_baseline_rel: float = 0.1
    """Reference viewer displacement of triangulation's pixel error unit, as a fraction of the
    node's median planar depth (see `ibr.triangulation`)."""
    face_tie_rel: float = 1e-5
    """Relative gap between a direction's two largest components under which reprojection treats it
    as on the cube edge and samples the lowest-index face holding data (as shared vertices do)."""
    gap_stretch: float = 0.5
    """A tear triangle's fragment is a visibility gap where the view magnifies its source samples
    by more than 1 / gap_stretch beyond what a pure rotation at the node centre would."""
    mip_lod_bias: float = -1.0
    """Added to log2(samples per pixel) when a view shrinks a node: mip filtering is wider than the
    ground truth's box filter, and -1 matched it best on stonehenge's short path, better than 0 and
    than no mipmaps (``ibr-harness run stonehenge --path short`` scores it)."""
    weight_eps: float = 1e-8
    """Sum of blend weights under which a pixel falls back to the nearest sample."""
    merge_share_slack: float = 1e-4
    """How far a merged share may lie below 0, or a real-geometry pixel's shares' sum from 1, before a strategy's
    merge breaks the GLSL contract (`ibr.strategies.check_merge`): well above float32 rounding of a normalised
    blend of `ibr.options.MAX_NODES` shares, well below a visible change of colour."""
    sky_weight_eps: float = 1e-6
    """Bilinear sky weight of a background pixel's four nearest samples under which none counts as
    sky (the 3x3 neighbourhood's sky is used): a 0 / 0 guard, far below a sky sample's real weight."""
    sample_ray_snap: float = 1e-3
    """Distance, in samples, under which a ray not drawn by the mesh is a geometry sample's own ray and
    the background pass shows that sample (at a node centre: float32 puts such rays within 1e-5)."""
    sky_gap_depth_rel: float = 0.04
    """Relative planar depth by which a point of the eye's ray must lie in front of a node's sample for
    the background pass's silhouette march (`ibr.reproject`) to count it as seen by the node: the
    march then stops without claiming the pixel. The figure of `discontinuity_rel`, so a simplified
    surface (which strays from its samples by less than a tear's jump) never reads as open space."""
    sky_gap_steps: int = 512
    """Most steps of that march (each about a third of a sample): far more than any silhouette's
    parallax strip at the harness's face sizes; a march that runs out claims nothing."""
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
    seen_rounding_rel: float = 1e-4
    """Relative depth disagreement `ibr.visibility.seen_by` allows for float32 storage and the renderer's
    ray-intersection rounding (the figure of `depth_rel`, which tests renders against analytic depth)."""
    seen_cell_spacings: float = math.sqrt(2.0)
    """Margin of `ibr.visibility.seen_by` for what a tangent plane misses (curvature, shading normals), in
    node sample spacings 2 / (s - 1): the cell's diagonal, the farthest a point lies from the corner that
    extrapolates to it."""
    normal_min: float = 0.5
    """Length under which a node normal counts as absent (a renderer that wrote none): `seen_by` then
    compares that sample's own depth instead of its tangent plane's."""

tol = NumericTolerances()
