"""Numerical stress cases (``ibr-harness stress``): each returns a verdict and the figure behind it.

The cases probe what an image-based renderer gets wrong numerically: scale and distance from the
origin (float32 cancellation), an observer at or between node centres, grazing and very near or
far geometry, background at infinity and none at all, odd image sizes and fields of view, and
broken node files. Scale and translation use real Mitsuba nodes and ground truth (the spheres
scene, small); the rest use nodes ray-cast analytically (`ibr.analytic`), whose truth is exact.
"""
from __future__ import annotations

import abc
import dataclasses
import math
import platform
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.score import metrics
from harness.score.metrics import Value
from ibr.analytic import Box, Plane, Sphere, cast_node, ray_cast, smooth_pattern
from ibr.camera import Camera
from ibr.merge import STRATEGIES, Synthesizer
from ibr.node import Node, read_node, write_node
from ibr.options import MergeOptions
from ibr.reproject import GpuNode, render
from ibr.glsl import COVERAGE_REAL
from ibr.triangulation import DEFAULT_METHOD, triangulate

PSNR_TOL_DB = 0.1
"""Largest PSNR change (any strategy, any frame) a scale or translation may cause."""
FLICKER_MAX = 0
"""Winner flips without a geometric reason allowed along the slow path over a wall."""


@dataclass(frozen=True)
class Case(abc.ABC):
    """One stress case's outcome; each kind of case holds the numbers behind its verdict."""

    name: str
    """Case name, e.g. ``scale_1e4``."""
    passed: bool
    """Whether the case met its criterion."""

    @property
    @abc.abstractmethod
    def figure(self) -> str:
        """The numbers behind the verdict, in words (e.g. ``max |dPSNR| 0.03 dB``)."""


@dataclass(frozen=True)
class InvarianceCase(Case):
    """A scale or translation of the scene against the unmoved one."""

    dpsnr_db: float
    """Largest |PSNR change| over strategies and frames, dB."""
    strategy: str
    """The strategy with that change."""
    base_psnr_db: float
    """Mean PSNR of the unmoved scene over strategies and frames, dB."""
    max_pixel_diff: float
    """Largest change of any display pixel."""

    @property
    def figure(self) -> str:
        """The PSNR change, where it was largest, and the pixel change."""
        return (f"max |dPSNR| {self.dpsnr_db:.4f} dB ({self.strategy}; base {self.base_psnr_db:.2f} dB; "
                f"max |d pixel| {self.max_pixel_diff:.1e})")


@dataclass(frozen=True)
class AtCentreCase(Case):
    """The observer at a node centre against that node's own image."""

    max_diff: float
    """Largest |colour difference| on the node's real pixels (inf where it has none)."""
    real_fraction: float
    """Share of the pixels where the node shows real geometry."""

    @property
    def figure(self) -> str:
        """The difference and where it was measured."""
        return (f"positional_weighted vs node's own image: max |diff| {self.max_diff:.2e} "
                f"on {self.real_fraction:.0%} of pixels")


@dataclass(frozen=True)
class NormalisedCase(Case):
    """An observer on the line through two node centres: every strategy finite and normalised."""

    non_finite: tuple[str, ...]
    """Strategies whose view is non-finite or whose weights are not normalised."""
    weight_min: float
    """Smallest positional_weighted contribution."""
    weight_max: float
    """Largest positional_weighted contribution."""

    @property
    def figure(self) -> str:
        """Which strategies failed, with the weight range; or that none did."""
        if not self.non_finite:
            return "finite and normalised for all strategies"
        return (f"non-finite or unnormalised: {', '.join(self.non_finite)}; positional weight range "
                f"{self.weight_min:.2f}..{self.weight_max:.2f}")


@dataclass(frozen=True)
class TwinCase(Case):
    """Two identical nodes at one centre against either node alone."""

    max_diff: float
    """Largest |colour difference| of positional_weighted on real pixels (inf where there are none)."""
    non_finite: tuple[str, ...]
    """Strategies whose view is non-finite or unnormalised."""

    @property
    def figure(self) -> str:
        """The difference, and the failing strategies if any."""
        return (f"positional_weighted vs either node alone: max |diff| {self.max_diff:.2e}"
                + (f"; non-finite: {', '.join(self.non_finite)}" if self.non_finite else ""))


@dataclass(frozen=True)
class GrazingCase(Case):
    """Nodes that see their surface almost edge-on."""

    triangles: int
    """Triangles of both nodes."""
    max_nv: float
    """Largest |N.V| of any triangle."""
    finite: bool
    """Whether every view is finite and normalised."""

    @property
    def figure(self) -> str:
        """Triangles, the largest |N.V| and whether the views are finite."""
        return f"{self.triangles} triangles, max |N.V| {self.max_nv:.3f}; outputs {'finite' if self.finite else 'NOT finite'}"


@dataclass(frozen=True)
class DepthRangeCase(Case):
    """Geometry from very near to very far in one node."""

    non_finite_views: int
    """Views that are non-finite or unnormalised."""
    views: int
    """Views synthesized."""
    real_fraction: float
    """Share of real geometry in the view from the node centre."""

    @property
    def figure(self) -> str:
        """Failed views and the real geometry seen from the centre."""
        return (f"{self.non_finite_views} of {self.views} views non-finite; "
                f"at the centre {self.real_fraction:.1%} real geometry")


@dataclass(frozen=True)
class FlickerCase(Case):
    """binary_merge's winner along a slow path."""

    flips: int
    """Pixels whose winner changed between frames while the quality order did not."""
    geometric: int
    """Pixels whose winner changed because the quality order swapped."""
    steps: int
    """Frame-to-frame steps of the path."""
    step: float
    """Length of one step, scene units."""

    @property
    def figure(self) -> str:
        """Flips with and without a geometric reason, and the path."""
        return (f"{self.flips} flips without a geometric reason ({self.geometric} where the quality order swapped) "
                f"over {self.steps} steps of {self.step:g}")


@dataclass(frozen=True)
class SkyCase(Case):
    """Open sky around geometry: background flagged where the node saw nothing, in the sky's colour."""

    sky_flagged: float
    """Smallest share (over strategies) of sky pixels flagged background."""
    geometry_flagged: float
    """Largest share (over strategies) of geometry pixels flagged background."""
    max_sky_error: float
    """Largest |colour error| on pixels flagged background."""
    band_px: int
    """Width of the band around silhouettes left out, pixels."""

    @property
    def figure(self) -> str:
        """Flagged shares and the sky colour error."""
        return (f"sky pixels flagged {self.sky_flagged:.1%}, geometry flagged {self.geometry_flagged:.2%}, "
                f"max sky colour error {self.max_sky_error:.4f} ({self.band_px}-pixel silhouette band left out)")


@dataclass(frozen=True)
class RoomCase(Case):
    """A closed room: no background anywhere."""

    background_pixels: int
    """Most pixels any strategy flagged background."""
    worst_psnr_db: float
    """Lowest PSNR of any strategy against the analytic truth, dB."""

    @property
    def figure(self) -> str:
        """Background pixels and the worst PSNR."""
        return f"{self.background_pixels} pixels flagged background; worst PSNR vs analytic truth {self.worst_psnr_db:.1f} dB"


@dataclass(frozen=True)
class ViewSizeCase(Case):
    """An odd output size or field of view."""

    defined: bool
    """Whether every view is finite and every metric finite or undefined with a reason."""
    psnr_min: float
    """Lowest defined PSNR over strategies, dB."""
    psnr_max: float
    """Highest defined PSNR over strategies, dB."""
    undefined: tuple[str, ...]
    """Why metrics are undefined, each reason once."""

    @property
    def figure(self) -> str:
        """Whether the views are defined, the PSNR range and undefined metrics."""
        return (f"finite={self.defined}; PSNR {self.psnr_min:.1f}..{self.psnr_max:.1f} dB"
                + (f"; undefined: {'; '.join(self.undefined)}" if self.undefined else ""))


@dataclass(frozen=True)
class RejectCase(Case):
    """Input that must be rejected with a ValueError."""

    message: str | None
    """The ValueError's message; None where the input was accepted."""

    @property
    def figure(self) -> str:
        """The rejection, or that there was none."""
        return "accepted; it must be rejected with a ValueError" if self.message is None else f"rejected: {self.message}"


@dataclass(frozen=True)
class InputCase(Case):
    """A broken node file: rejected, and for bad depth masked with a warning when asked."""

    message: str | None
    """The ValueError's message; None where the file was read without complaint."""
    warning: str | None
    """The warning of the masked read; None where it gave none or the file is not masked."""
    masked_finite: bool | None
    """Whether the masked node's views and metrics are defined; None where the file is not masked."""

    @property
    def figure(self) -> str:
        """The rejection and, for masked files, the warning and the views."""
        if self.message is None:
            return "read without complaint"
        if self.masked_finite is None:
            return f"rejected: {self.message}"
        return (f"rejected: {self.message}; masked ({'NO warning' if self.warning is None else self.warning}), views "
                f"{'finite' if self.masked_finite else 'NOT finite'}")


@dataclass(frozen=True)
class Sizes:
    """How large the stress renders are."""

    face: int
    """Cube face size of every node."""
    view: int
    """Output width and height of the synthesized views."""
    frames: int
    """Ground-truth frames of the scale and translation cases."""
    spp: int
    """Colour samples per pixel of the Mitsuba renders."""


QUICK = Sizes(face=32, view=48, frames=2, spp=4)
FULL = Sizes(face=64, view=64, frames=4, spp=16)


# ---- analytic scenes (`ibr.analytic`), ray-cast exactly ------------------------------------------

_ROOM = (Box((-1.5, -1.0, -1.2), (1.3, 1.1, 1.4)), Sphere((0.5, -0.3, 0.4), 0.35))
"""A closed room with a sphere in it: no background anywhere."""


def sky(d: np.ndarray) -> np.ndarray:
    """Colour of the environment at infinity in direction ``d`` (..., 3), linear RGB."""
    u = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return (0.45 + 0.3 * u * np.array([1.0, 0.8, -0.6])).astype(np.float32)


def _cast_node(scene, center, size: int) -> Node:
    """The node at ``center`` of ``scene`` (primitives of `ibr.analytic`): exact planar depth, `smooth_pattern`
    colour, `sky` where it misses."""
    return cast_node(scene, center, size, shade=smooth_pattern, sky=sky)


def _cast_view(scene, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Exact view of ``scene``: linear colour (H, W, 3) and hit mask (H, W)."""
    d = camera.pixel_directions()
    h = ray_cast(scene, camera.eye, d)
    return np.where(h.hit[..., None], smooth_pattern(h.point, h.normal), sky(d)).astype(np.float32), h.hit


def _finite_view(v) -> bool:
    """Colour and weights finite, each pixel's weights in [0, 1] summing to 1 (or 0 where nothing drew)."""
    w = v.contributions
    s = w.sum(-1)
    return bool(np.all(np.isfinite(v.color)) and np.all(np.isfinite(w)) and np.all((w >= -1e-6) & (w <= 1 + 1e-6))
                and np.all((np.abs(s - 1) < 1e-4) | (np.abs(s) < 1e-6)))


def _synthesize(nodes, cameras, strategies=STRATEGIES, *, method: str, options: MergeOptions = MergeOptions()):
    """Every strategy's view of every camera (the nodes triangulated by ``method``): list (cameras) of lists
    (strategies) of `View`."""
    from ibr.gl import get_context

    meshes = [triangulate(n, method=method) for n in nodes]
    with Synthesizer(get_context(), nodes, meshes, options=options) as syn:
        return [[syn.render(c, s) for s in strategies] for c in cameras]


# ---- scale and distance from the origin (Mitsuba nodes) ----------------------------------------

@dataclass(frozen=True, eq=False)
class RenderedSpheres:
    """Mitsuba nodes of the spheres scene and ground truth along a short path."""

    nodes: tuple[Node, ...]
    """The scene's nodes."""
    cameras: tuple[Camera, ...]
    """Frames of the path."""
    truth: tuple[np.ndarray, ...]
    """Display-referred ground truth of each frame."""


def rendered_spheres(sizes: Sizes, *, variant: str, cache) -> RenderedSpheres:
    """The spheres scene rendered small (``sizes``) through the render cache."""
    from harness.render.mitsuba import render_node, render_truth
    from harness.scene.spec import load_scene, with_settings

    spec = with_settings(load_scene("spheres"), face_resolution=sizes.face, spp=sizes.spp)
    path = dataclasses.replace(spec.path("default"), frames=sizes.frames, resolution=(sizes.view, sizes.view))
    nodes = tuple(render_node(spec, k, variant=variant, cache=cache) for k in range(len(spec.nodes)))
    cams = tuple(path.cameras())
    truth = tuple(metrics.display_floats(render_truth(spec, c, variant=variant, cache=cache).color) for c in cams)
    return RenderedSpheres(nodes, cams, truth)


def _psnrs(nodes, cameras, truth, *, method: str) -> tuple[np.ndarray, np.ndarray]:
    """PSNR (dB) of every strategy (rows) on every frame (columns) against ``truth``, and the
    synthesized display images (strategies, frames, H, W, 3)."""
    views = _synthesize(nodes, cameras, method=method)
    out = np.zeros((len(STRATEGIES), len(cameras)))
    images = np.zeros((len(STRATEGIES), len(cameras)) + truth[0].shape)
    for i, (per, t) in enumerate(zip(views, truth)):
        for j, v in enumerate(per):
            images[j, i] = metrics.display_floats(v.color)
            p = metrics.psnr(t, images[j, i], data_range=1.0).value
            out[j, i] = np.inf if p is None else p
    return out, images


def _moved(r: RenderedSpheres, *, scale: float = 1.0, offset=(0.0, 0.0, 0.0)) -> tuple[list[Node], list[Camera]]:
    """The nodes and cameras of ``r`` as a renderer of the scene scaled by ``scale`` about the
    origin, then translated by ``offset``, would give them."""
    off = np.asarray(offset, dtype=np.float64)
    nodes = [Node(n.center * scale + off, n.color, n.depth * np.float32(scale), n.hit, n.normal, n.faces, n.meta)
             for n in r.nodes]
    cams = [dataclasses.replace(c, eye=tuple(np.asarray(c.eye) * scale + off)) for c in r.cameras]
    return nodes, cams


def invariance_cases(r: RenderedSpheres, *, method: str = DEFAULT_METHOD) -> list[Case]:
    """Scale by 1e-3, 1e3, 1e4 and translate by 1e5, 1e6: every strategy's PSNR within 0.1 dB."""
    base, base_images = _psnrs(r.nodes, r.cameras, r.truth, method=method)
    out = []
    # Offsets with every component not representable in float32, so rounding anywhere shows.
    direction = np.array([1.0, -0.7137, 0.4321])
    for name, kw in (("scale_1e-3", dict(scale=1e-3)), ("scale_1e3", dict(scale=1e3)),
                     ("scale_1e4", dict(scale=1e4)), ("translate_1e5", dict(offset=1e5 * direction)),
                     ("translate_1e6", dict(offset=1e6 * direction))):
        p, images = _psnrs(*_moved(r, **kw), r.truth, method=method)
        with np.errstate(invalid="ignore"):
            diff = np.where(np.isinf(base) & np.isinf(p), 0.0, np.abs(p - base))
        worst = float(np.nanmax(np.where(np.isfinite(diff), diff, np.inf)))
        j = int(np.unravel_index(np.argmax(np.nan_to_num(diff, nan=np.inf)), diff.shape)[0])
        out.append(InvarianceCase(name=name, passed=worst <= PSNR_TOL_DB, dpsnr_db=worst, strategy=STRATEGIES[j],
                                  base_psnr_db=float(base.mean()),
                                  max_pixel_diff=float(np.abs(images - base_images).max())))
    return out


# ---- the observer at and between node centres ------------------------------------------------

def observer_cases(r: RenderedSpheres, view: int, *, method: str = DEFAULT_METHOD) -> list[Case]:
    """At a node centre, midway between two nodes, on their line beyond one, two nodes at one centre."""
    from ibr.gl import get_context

    ctx = get_context()
    a, b = r.nodes[0], r.nodes[1]
    look = np.array([-0.3, -1.0, -0.5])
    cam = lambda eye: Camera(tuple(eye), tuple(look), (0.0, 0.0, -1.0), 70.0, view, view)
    out = []
    mesh_a = triangulate(a, method=method)
    with GpuNode(ctx, mesh_a, a) as g:
        own = render(g, cam(a.center), fill_gaps=True)
    real = own.coverage == COVERAGE_REAL
    views = _synthesize([a, b], [cam(a.center)], ["positional_weighted"], method=method)[0][0]
    diff = float(np.abs(views.color[real] - own.color[real]).max()) if real.any() else math.inf
    out.append(AtCentreCase(name="observer_at_centre",
                            passed=bool(real.mean() > 0.2 and diff == 0.0 and _finite_view(views)),
                            max_diff=diff, real_fraction=float(real.mean())))
    for name, eye in (("observer_midway", 0.5 * (a.center + b.center)),
                      ("observer_on_line_beyond", a.center + 0.5 * (a.center - b.center))):
        vs = _synthesize([a, b], [cam(eye)], method=method)[0]
        bad = [s for s, v in zip(STRATEGIES, vs) if not _finite_view(v)]
        w = vs[STRATEGIES.index("positional_weighted")].contributions
        out.append(NormalisedCase(name=name, passed=not bad, non_finite=tuple(bad), weight_min=float(w.min()),
                                  weight_max=float(w.max())))
    twin = Node(a.center.copy(), a.color, a.depth, a.hit, a.normal, a.faces, a.meta)
    vs = _synthesize([a, twin], [cam(a.center + np.array([0.05, -0.1, 0.03]))], method=method)[0]
    bad = [s for s, v in zip(STRATEGIES, vs) if not _finite_view(v)]
    pos = vs[STRATEGIES.index("positional_weighted")]
    with GpuNode(ctx, mesh_a, a) as g:
        alone = render(g, cam(a.center + np.array([0.05, -0.1, 0.03])), fill_gaps=True)
    real = (alone.coverage == COVERAGE_REAL) & ~pos.tear & ~pos.background
    # Identical twins blend to the node's own image up to float32 rounding of w * c + w * c.
    d = float(np.abs(pos.color[real] - alone.color[real]).max()) if real.any() else math.inf
    out.append(TwinCase(name="two_nodes_one_centre", passed=not bad and d < 1e-5, max_diff=d, non_finite=tuple(bad)))
    return out


# ---- geometry: grazing, very near and very far, flicker ---------------------------------------

def grazing_case(face: int, view: int, *, method: str = DEFAULT_METHOD) -> Case:
    """Two nodes just above a strip of plane they see almost edge-on (|N.V| < 0.1 on every triangle)."""
    # From 0.05 above the plane the strip x in [0.5, 20] lies within 6 degrees of the horizon.
    scene = (Plane(2, lo=(0.5, -1.0), hi=(20.0, 1.0)),)
    nodes = [_cast_node(scene, (0.0, y, 0.05), face) for y in (-0.3, 0.3)]
    meshes = [triangulate(n, method=method) for n in nodes]
    # Skirt triangles (sky samples beside the strip, at its depth) face the node, not the plane.
    q = max((float(np.max(m.quality[~m.skirt], initial=0.0)) for m in meshes), default=0.0)
    ntri = sum(m.num_triangles for m in meshes)
    cams = [Camera((x, 0.0, 1.5), (3.0, 0.0, -1.5), (0.0, 0.0, 1.0), 60.0, view, view) for x in (0.0, 2.0)]
    views = [v for per in _synthesize(nodes, cams, method=method) for v in per]
    ok = all(_finite_view(v) for v in views)
    return GrazingCase(name="grazing_surface", passed=ok and q < 0.1 and ntri > 0, triangles=ntri, max_nv=q, finite=ok)


def depth_range_case(face: int, view: int, *, method: str = DEFAULT_METHOD) -> Case:
    """A sphere 1e-3 from the node centre and walls 1e4 away, in one node; eyes near and far."""
    scene = (Box((-1e4, -1e4, -1e4), (1e4, 1e4, 1e4)), Sphere((1e-3, 0.0, 0.0), 3e-4),
             Sphere((1.0, 0.4, -0.2), 0.3))
    nodes = [_cast_node(scene, c, face) for c in ((0.0, 0.0, 0.0), (0.0, 2e-3, 0.0))]
    cams = [Camera(eye, (1.0, 0.1, 0.0), (0.0, 1.0, 0.0), 60.0, view, view)
            for eye in ((0.0, 0.0, 0.0), (-5e-4, 0.0, 1e-4), (-0.3, 0.1, 0.1), (-50.0, 3.0, 2.0))]
    views = [v for per in _synthesize(nodes, cams, method=method) for v in per]
    bad = sum(not _finite_view(v) for v in views)
    near = views[0]
    seen = float((~near.tear & ~near.background).mean())
    return DepthRangeCase(name="depth_range_1e-3_to_1e4", passed=bad == 0 and seen > 0.99, non_finite_views=bad,
                          views=len(views), real_fraction=seen)


def flicker_case(face: int, view: int, *, method: str = DEFAULT_METHOD, frames: int = 8) -> Case:
    """binary_merge's winner along a path creeping 1e-4 of the node distance per frame over a wall."""
    from ibr.gl import get_context

    scene = (Plane(2, lo=(-50.0, -50.0), hi=(50.0, 50.0)),)
    nodes = [_cast_node(scene, c, face) for c in ((-1.0, 0.2, 2.0), (1.2, -0.1, 2.5))]
    meshes = [triangulate(n, method=method) for n in nodes]
    step = 1e-4 * 2.0
    cams = [Camera((0.1 + i * step, -1.0, 1.8), (0.0, 1.0, -1.0), (0.0, 0.0, 1.0), 60.0, view, view)
            for i in range(frames)]
    ctx = get_context()
    with Synthesizer(ctx, nodes, meshes) as syn:
        win, order, both = [], [], []
        for c in cams:
            v = syn.render(c, "binary_merge")
            singles = [syn.render_node(k, c) for k in v.nodes]
            real = [s.coverage == COVERAGE_REAL for s in singles]
            both.append(real[0] & real[1])
            # The node ids back in scene order, so argmax compares like with like across frames.
            w = v.contributions[..., np.argsort(v.nodes)]
            win.append(np.argmax(w, axis=-1))
            q = [s.quality for s in singles]
            order.append(np.where(np.asarray(v.nodes)[0] == 0, q[0] > q[1], q[1] > q[0]))
    flips = geometric = 0
    for i in range(1, frames):
        m = both[i] & both[i - 1]
        changed = m & (win[i] != win[i - 1])
        reason = order[i] != order[i - 1]
        geometric += int(np.count_nonzero(changed & reason))
        flips += int(np.count_nonzero(changed & ~reason))
    return FlickerCase(name="binary_merge_flicker", passed=flips <= FLICKER_MAX, flips=flips, geometric=geometric,
                       steps=frames - 1, step=step)


# ---- background at infinity, and none ----------------------------------------------------------

def background_cases(face: int, view: int, *, method: str = DEFAULT_METHOD) -> list[Case]:
    """Open sky around two spheres (background flagged, sky colours right); a closed room (none)."""
    out = []
    scene = (Sphere((0.0, 0.0, -3.0), 1.0), Sphere((1.2, 0.5, -4.5), 0.6))
    nodes = [_cast_node(scene, c, face) for c in ((0.0, 0.0, 0.0), (0.6, 0.2, 0.3))]
    cam = Camera((0.2, 0.1, 0.1), (0.1, 0.0, -1.0), (0.0, 1.0, 0.0), 70.0, view, view)
    want, hit = _cast_view(scene, cam)
    vs = _synthesize(nodes, [cam], method=method)[0]
    # Within two node samples of a silhouette the view cannot know which side it is on: the skirt
    # (sky samples next to a hit, drawn as geometry with their mixed colour) is one sample wide, and
    # the sky just past it is filtered from one side only.
    from scipy import ndimage

    band_px = math.ceil(2 * math.degrees(2 * math.atan(1.0 / (face - 1))) / (cam.fov / view)) + 1
    edge = hit ^ ndimage.binary_erosion(hit, border_value=1) | ~hit ^ ndimage.binary_erosion(~hit, border_value=1)
    clear = ~ndimage.binary_dilation(edge, iterations=band_px)
    errs, flagged, wrong = [], [], []
    for v in vs:
        bg = v.background & clear
        errs.append(float(np.abs(v.color[bg] - want[bg]).max()) if bg.any() else math.inf)
        flagged.append(float(v.background[~hit & clear].mean()))
        wrong.append(float(v.background[hit & clear].mean()))
    ok = all(_finite_view(v) for v in vs)
    # Linear filtering of the smooth sky at `face` samples per 90 degrees: well under 1%.
    out.append(SkyCase(name="background_at_infinity",
                       passed=ok and max(errs) < 0.01 and min(flagged) > 0.95 and max(wrong) < 0.02,
                       sky_flagged=min(flagged), geometry_flagged=max(wrong), max_sky_error=max(errs), band_px=band_px))
    nodes = [_cast_node(_ROOM, c, face) for c in ((0.0, 0.0, 0.0), (-0.4, 0.3, -0.2))]
    cam = Camera((-0.2, 0.15, -0.1), (0.6, -0.2, 0.5), (0.0, 1.0, 0.0), 90.0, view, view)
    want, _ = _cast_view(_ROOM, cam)
    vs = _synthesize(nodes, [cam], method=method)[0]
    bg = max(int(v.background.sum()) for v in vs)
    ok = all(_finite_view(v) for v in vs)
    p = min(metrics.psnr(metrics.display_floats(want), metrics.display_floats(v.color), data_range=1.0).value
            or math.inf for v in vs)
    out.append(RoomCase(name="enclosed_room_no_background", passed=ok and bg == 0 and p > 25.0, background_pixels=bg,
                        worst_psnr_db=p))
    return out


# ---- sizes and fields of view ------------------------------------------------------------------

def _metric_values(ref: np.ndarray, img: np.ndarray) -> list[Value]:
    return [metrics.psnr(ref, img, data_range=1.0), metrics.ssim(ref, img, data_range=1.0), metrics.flip(ref, img)[0]]


def _defined(values: list[Value]) -> bool:
    """Every value finite, or None with a reason."""
    return all((v.value is None and v.reason) or (v.value is not None and math.isfinite(v.value)) for v in values)


def size_cases(face: int, *, method: str = DEFAULT_METHOD) -> list[Case]:
    """1x1 and 3x5 faces (rejected), a 7x3 output, fields of view of 170 and 1 degrees."""
    out = []
    scene = _ROOM
    for name, make in (("face_1x1", lambda: triangulate(_cast_node(scene, (0.0, 0.0, 0.0), 1), method=method)),
                       ("face_3x5", lambda: Node(np.zeros(3), np.zeros((6, 3, 5, 3)), np.ones((6, 3, 5)),
                                                 np.ones((6, 3, 5), bool), np.zeros((6, 3, 5, 3))))):
        try:
            make()
            out.append(RejectCase(name=name, passed=False, message=None))
        except ValueError as e:
            out.append(RejectCase(name=name, passed=True, message=str(e)))
    nodes = [_cast_node(scene, c, face) for c in ((0.0, 0.0, 0.0), (-0.4, 0.3, -0.2))]
    for name, fov, w, h in (("output_7x3", 60.0, 7, 3), ("fov_170", 170.0, 64, 48), ("fov_1", 1.0, 32, 32)):
        cam = Camera((-0.1, 0.05, 0.0), (0.6, -0.2, 0.5), (0.0, 1.0, 0.0), fov, w, h)
        want, _ = _cast_view(scene, cam)
        vs = _synthesize(nodes, [cam], method=method)[0]
        vals = [x for v in vs for x in _metric_values(metrics.display_floats(want), metrics.display_floats(v.color))]
        ok = all(_finite_view(v) for v in vs) and _defined(vals)
        psnr = [x.value for x in vals[::3] if x.value is not None]
        undefined = sorted({x.reason for x in vals if x.value is None})
        out.append(ViewSizeCase(name=name, passed=ok, defined=ok, psnr_min=min(psnr), psnr_max=max(psnr),
                                undefined=tuple(undefined)))
    return out


# ---- degenerate input files ----------------------------------------------------------------------

def corruptions(node: Node) -> dict:
    """Named ways to break a node file: name -> function(valid path, out path) that writes it."""
    import OpenEXR

    from ibr.node import node_channels

    def channels(edit):
        def write(src: Path, dst: Path) -> None:
            ch = node_channels(node)
            edit(ch)
            header = {"compression": OpenEXR.ZIP_COMPRESSION, "envmap": OpenEXR.ENVMAP_CUBE,
                      "ibr_center": node.center, "ibr_format": 1, "ibr_faces": "111111"}
            OpenEXR.File(header, ch).write(str(dst))
        return write

    def depth(value):
        def edit(ch):
            z = ch["Z"]
            hit = ch["hit"] > 0.5
            idx = np.argwhere(hit)[:: max(1, int(hit.sum()) // 7)]
            z[tuple(idx.T)] = value
        return channels(edit)

    s = node.size

    def rows(n):
        return channels(lambda ch: ch.update({k: np.ascontiguousarray(v[:n]) for k, v in ch.items()}))

    def raw(fn):
        def write(src: Path, dst: Path) -> None:
            dst.write_bytes(fn(src.read_bytes()))
        return write

    return {"depth_nan": depth(np.nan), "depth_inf": depth(np.inf), "depth_zero": depth(0.0),
            "depth_negative": depth(-1.0), "faces_of_different_sizes": rows(5 * s + s // 2),
            "missing_face": rows(5 * s), "missing_z": channels(lambda ch: ch.pop("Z")),
            "truncated": raw(lambda b: b[: len(b) // 2]),
            "random_bytes": raw(lambda b: np.random.default_rng(7).bytes(len(b)))}


def _masked_read(path: Path, cam: Camera, want: np.ndarray, *, method: str) -> tuple[str | None, bool]:
    """Read a broken node with ``mask_invalid``: its warning (None: none given), and whether that
    warning came and the masked node's views and metrics against ``want`` are all defined."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        masked = read_node(path, mask_invalid=True)
    vs = _synthesize([masked], [cam], method=method)[0]
    vals = [x for v in vs for x in _metric_values(want, metrics.display_floats(v.color))]
    fine = all(_finite_view(v) for v in vs) and _defined(vals) and bool(caught)
    return (str(caught[0].message) if caught else None), fine


def degenerate_cases(face: int, view: int, *, method: str = DEFAULT_METHOD) -> list[Case]:
    """Each broken file is rejected with a ValueError, or masked with a warning when asked, and the
    masked node synthesizes finite views whose metrics are never NaN."""
    scene = _ROOM
    node = _cast_node(scene, (0.0, 0.0, 0.0), face)
    cam = Camera((0.1, 0.05, -0.1), (0.6, -0.2, 0.5), (0.0, 1.0, 0.0), 80.0, view, view)
    want = metrics.display_floats(_cast_view(scene, cam)[0])
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        good = Path(tmp) / "good.exr"
        write_node(good, node)
        for name, write in corruptions(node).items():
            bad = Path(tmp) / f"{name}.exr"
            write(good, bad)
            try:
                read_node(bad)
                out.append(InputCase(name=f"input_{name}", passed=False, message=None, warning=None,
                                     masked_finite=None))
                continue
            except ValueError as e:
                message = " ".join(str(e).split())
            warning = fine = None
            if name.startswith("depth_"):
                warning, fine = _masked_read(bad, cam, want, method=method)
            out.append(InputCase(name=f"input_{name}", passed=len(message) > 20 and fine is not False, message=message,
                                 warning=warning, masked_finite=fine))
    return out


# ---- the suite -----------------------------------------------------------------------------------

def run_all(*, quick: bool, variant: str, cache, method: str = DEFAULT_METHOD) -> list[Case]:
    """Every stress case at the ``QUICK`` or ``FULL`` sizes, every node triangulated by ``method``
    (`ibr.triangulation.METHODS`)."""
    sizes = QUICK if quick else FULL
    face, view = sizes.face, sizes.view
    r = rendered_spheres(sizes, variant=variant, cache=cache)
    cases = invariance_cases(r, method=method)
    cases += observer_cases(r, view, method=method)
    cases += [grazing_case(face, view, method=method), depth_range_case(face, view, method=method),
              flicker_case(face, view, method=method)]
    cases += background_cases(face, view, method=method)
    cases += size_cases(face, method=method)
    cases += degenerate_cases(face, view, method=method)
    return cases


def stress_document(cases: list[Case], *, variant: str, quick: bool, method: str = DEFAULT_METHOD) -> dict:
    """stress.json: the cases plus where and how (``method``: the triangulation) they ran."""
    from ibr.gl import renderer_name

    return {"format": 1, "quick": quick, "method": method, "variant": variant, "gl_renderer": renderer_name(),
            "machine": f"{platform.node()} {platform.machine()} {platform.system()} {platform.release()}",
            "python": platform.python_version(), "passed": all(c.passed for c in cases),
            "cases": [case_document(c) for c in cases]}


def case_document(case: Case) -> dict:
    """A case as stress.json holds it: name, verdict and the figure in words."""
    return {"name": case.name, "passed": case.passed, "figure": case.figure}


def cases_table(cases: list[Case]) -> str:
    """A plain-text table of the cases, one per line."""
    w = max(len(c.name) for c in cases)
    return "\n".join(f"{c.name:<{w}}  {'pass' if c.passed else 'FAIL'}  {c.figure}" for c in cases)


def markdown(doc: dict) -> str:
    """stress.md: the cases as a Markdown table."""
    esc = lambda s: str(s).replace("|", "\\|")
    lines = [f"# Stress cases ({'quick' if doc['quick'] else 'full'})", "",
             f"Triangulation {doc['method']}, variant {doc['variant']}, GL renderer {doc['gl_renderer']}, "
             f"{doc['machine']}.", "",
             "| case | verdict | figure |", "|---|---|---|"]
    lines += [f"| {c['name']} | {'pass' if c['passed'] else '**FAIL**'} | {esc(c['figure'])} |" for c in doc["cases"]]
    n = sum(c["passed"] for c in doc["cases"])
    return "\n".join(lines + ["", f"{n} of {len(doc['cases'])} cases passed.", ""])
