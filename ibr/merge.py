"""Combining nodes into one view: the paper's four strategies (section 6) and two later ones.

The built-in strategies (`ibr.strategies.BUILTINS`; plugins register more), by name:

- ``mesh_layering`` (paper 6.1): the nearest node first; each next node only fills what the
  nodes before it left without real geometry (z-buffered within a node). An occlusion query on
  the earlier nodes' coverage (the paper's stencil, section 7) skips the next node when they left
  no gap; otherwise it is drawn everywhere and the merge keeps the first real sample of each pixel
  (masking its fragments instead cost more than it saved on llvmpipe).
- ``binary_merge`` (6.2): per pixel, samples more than ``depth_tol`` (relative) behind the
  nearest lose; among the rest the highest triangle quality |N.V| wins.
- ``weighted_blending`` (6.3): as binary merge, but the close samples blend as sum(q p) / sum(q).
- ``positional_weighted`` (6.4): the qualities are also weighted by t_i, the normalised inverse
  distance of the observer to node i (t = d2 / (d1 + d2) for two nodes). Normalised per pixel in
  the merge shader, which the paper's OpenGL could not do. A node with t = 0 (the observer is at
  another node's centre) only fills gaps, so the view at a node centre is that node's image.
- ``soft_z``: after MPEG's reference view synthesizer (RVS, Fachada et al. 2018) and TMIV: a soft
  depth test exp(-((z - z_min) / (sigma z_min))^2) instead of a hard cut, and weights from the
  triangle's stretch in the target view and its static quality, its depth and the camera's
  distance to the node, each raised to an exponent.
- ``smooth_knn``: after the Unstructured Lumigraph (Buehler et al. 2001): the k nearest nodes with
  weights 1 - d_i / d_k that fall to zero at the k-th nearest, so the active set can change along
  a path without a pop.

A skirt triangle (``Mesh.skirt``: geometry made of the background samples along a silhouette) may
reach up to a sample past the silhouette: where a nearer node (earlier slot) saw the sky, that sky
outranks it, so at a node centre no other node's skirt covers the node's own sky. So does the sky a
nearer node fills in behind its own silhouette against the sky (`ibr.reproject`'s background pass):
without it, the strip beside each silhouette that the eye's parallax reveals would go to the farther
node's gap fill or skirt, and two-node strategies would fall far below the nearest node alone on
background pixels (the ``background`` region of an ``ibr-harness run`` report).

Every strategy takes any number of nodes, up to `MAX_NODES` per view, and returns a `View`: the
colour, the tear mask (pixels that no node covered with real geometry, before gap fill) and the
per-pixel contribution of each node. Where every weight is zero, a pixel falls back to an even
average of its close samples; no division is left undefined, so outputs are never NaN.

Each strategy is a record of `ibr.strategies` (its node count, node weights and GLSL merge function);
`ibr.merge_shader` generates its merge shader from the record, so a plugin's strategy runs exactly as a
built-in does; each view a plugin's strategy merges is held to the GLSL contract (`ibr.strategies.check_merge`).
Only the merge pass differs between strategies: `Synthesizer.render_many` rasterizes each node of a
frame once and runs every strategy's merge on the same slots, with views equal to `Synthesizer.render`'s
for each strategy alone (see there for how skipped nodes and timings are kept).

Anti-aliasing (``MergeOptions.supersample`` = K > 1): every view is synthesized at K x K its camera's
resolution (`ibr.camera.Camera.supersampled`, the same pose and field of view) and each K x K block averaged
into one pixel (`box_mean`), as the ground truth's box filter averages its samples: the colour (the sky
included), the contributions (then the block's mean weight of each node) and the masks, whose pixel is set where
at least `MASK_COVERAGE` of its block is. K = 1 takes none of this code.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Sequence

import moderngl
import numpy as np

from ibr.camera import Camera
from ibr.errors import InputError
from ibr.gl import readback, release_framebuffer
from ibr.merge_shader import FLAG_BACKGROUND, FLAG_REAL, FLAG_TEAR, compile_merge
from ibr.mesh import Mesh
from ibr.navigate import WorkingSet, nearest_nodes
from ibr.node import Node
from ibr.options import MAX_NODES, MergeOptions, WeightParams
from ibr.reproject import GpuNode, NodeView, Targets, coverage_codes, draw, render
from ibr.glsl import COVERAGE_GLSL, COVERAGE_REAL, FULLSCREEN_VERTEX_SHADER
# The registry's views keep their old names here: STRATEGIES, PAPER_STRATEGIES and SOURCES.
from ibr.strategies import PAPER_STRATEGIES, SOURCES, STRATEGIES, Strategy, registered  # noqa: F401
from ibr.strategies import check_merge, get as get_strategy


@dataclass(frozen=True, eq=False)
class View:
    """A synthesized view and what went into it; images are H x W, row 0 at the top."""

    color: np.ndarray
    """Linear RGB, float32 (H, W, 3), finite everywhere."""
    tear: np.ndarray
    """Visibility gaps: no node covered the pixel with real geometry, and none saw the sky in its
    direction (gap fill, if any, lands here), bool (H, W). Supersampled: where at least `MASK_COVERAGE` of
    the pixel's block is."""
    background: np.ndarray
    """Pixels no node covered with real geometry but the nearest node saw nothing in that direction
    (the sky, or an environment at infinity), bool (H, W). Supersampled: as ``tear``, and never where
    ``tear`` is."""
    contributions: np.ndarray
    """Weight of each node of ``nodes`` per pixel, float32 (H, W, len(nodes)); rows sum to 1 or 0
    (supersampled: the block's mean, so rows sum to the share of its samples that rows of 1 had)."""
    nodes: tuple[int, ...]
    """Indices of the nodes used, in slot order (nearest first)."""
    faces_drawn: int
    """Cube faces sent to the GPU, over all nodes."""
    triangles_drawn: int
    """Triangles sent to the GPU, over all nodes."""
    nodes_skipped: int
    """Nodes of ``nodes`` not drawn at all, because the nodes before them left no gap to fill."""
    seconds_synthesis: float
    """Wall time to synthesize on the GPU (finished), without reading back."""
    seconds_total: float
    """Wall time including readback."""


@dataclass(frozen=True, eq=False)
class FrameViews:
    """One frame of `Synthesizer.render_frame`: each strategy's view from one rasterization of its nodes, and
    what that rasterization shows of the nodes alone."""

    views: tuple[View, ...]
    """Each strategy's view, in the order asked (`Synthesizer.render_many`'s)."""
    nearest: View | None
    """The nearest node alone, merged by the strategy asked for it: what `Synthesizer.render` gives with
    ``nodes_per_view=1`` where that strategy then draws one node (e.g. ``mesh_layering``), timings aside; None
    if none was asked."""
    real: tuple[np.ndarray | None, ...]
    """Per node of the synthesizer: where that node alone draws real geometry, bool (H, W), which is
    ``render_node(k, camera).coverage == COVERAGE_REAL`` (supersampled: of the supersampled camera, then
    thresholded at `MASK_COVERAGE` per block); None for a node this frame did not draw, or all None when not
    asked."""


MASK_COVERAGE = 0.5
"""A supersampled mask's pixel is set where at least this share of its block's samples is."""


def box_mean(image: np.ndarray, k: int) -> np.ndarray:
    """The mean of each ``k`` x ``k`` block of an (H k, W k, ...) image, float32 (H, W, ...): accumulated in
    float64 and rounded to float32 once; a bool image gives each block's share of True."""
    h, w = image.shape[0] // k, image.shape[1] // k
    a = image.view(np.uint8) if image.dtype == bool else image
    # One strided add per sample of the block: a reduction over a reshaped 6-D view costs several times more.
    # Float32 samples add exactly in float64, so the order of the additions cannot change the result.
    acc = np.zeros((h, w, *image.shape[2:]), np.float64)
    for i in range(k):
        for j in range(k):
            acc += a[i:h * k:k, j:w * k:k]
    acc /= k * k
    return acc.astype(np.float32)


def _downsampled_view(view: View, k: int) -> View:
    """``view`` synthesized at ``k`` times the resolution, box-averaged to its own; the averaging's time is
    synthesis (the anti-aliasing filter)."""
    t0 = time.perf_counter()
    tear = box_mean(view.tear, k) >= MASK_COVERAGE
    # A tie (k even: half the block a gap, half sky) goes to the tear, so that the two masks stay disjoint.
    background = (box_mean(view.background, k) >= MASK_COVERAGE) & ~tear
    color, contributions = box_mean(view.color, k), box_mean(view.contributions, k)
    dt = time.perf_counter() - t0
    return replace(view, color=color, tear=tear, background=background, contributions=contributions,
                   seconds_synthesis=view.seconds_synthesis + dt, seconds_total=view.seconds_total + dt)


def _downsampled(frame: FrameViews, k: int) -> FrameViews:
    """``frame`` synthesized at ``k`` times the resolution, box-averaged to its own (`_downsampled_view`)."""
    return FrameViews(views=tuple(_downsampled_view(v, k) for v in frame.views),
                      nearest=None if frame.nearest is None else _downsampled_view(frame.nearest, k),
                      real=tuple(None if m is None else box_mean(m, k) >= MASK_COVERAGE for m in frame.real))


# The paper's stencil as an occlusion query: which pixels did the earlier nodes leave without real geometry?
_PROBE_FS = """
#version 330 core
uniform int n_masks;
uniform sampler2D masks[3];  // the earlier nodes' colour targets
out vec4 out_color;
%COVERAGE%
// Mask by mask, not a loop: GLSL 3.30 indexes a sampler array with constants only.
#define REAL_IN(i) (n_masks > i && coverage_is(texelFetch(masks[i], ivec2(gl_FragCoord.xy), 0).a, COVERAGE_REAL))
void main() {
    if (REAL_IN(0) || REAL_IN(1) || REAL_IN(2)) discard;
    out_color = vec4(0.0);
}
""".replace("%COVERAGE%", COVERAGE_GLSL)


def _set_array(uniform, values) -> None:
    """Write the leading ``values`` a uniform array kept (moderngl wants a scalar for length 1)."""
    kept = list(values)[: uniform.array_length]
    uniform.value = kept[0] if len(kept) == 1 else tuple(kept)


class _Slots:
    """Per output size: the render targets of each node slot (`ibr.reproject.Targets`; entries are
    (framebuffer, (colour, data) textures, targets)), the merge output, and an empty slot."""

    def __init__(self, ctx: moderngl.Context, size: tuple[int, int]) -> None:
        self.slots = []
        for _ in range(MAX_NODES):
            targets = Targets(ctx, size)
            self.slots.append((targets.framebuffer, (targets.color, targets.data), targets))
        self.out_tex = [ctx.renderbuffer(size, 4, dtype="f4") for _ in range(2)]
        self.out = ctx.framebuffer(self.out_tex)
        # What a cleared slot holds: the merge reads these for a node its strategy skipped.
        zeros = np.zeros((size[1], size[0], 4), np.float32).tobytes()
        self.empty = [ctx.texture(size, 4, data=zeros, dtype="f4") for _ in range(2)]
        for t in self.empty:
            t.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.rgba = np.empty((size[1], size[0], 4), np.float32)  # readback memory kept between frames

    def real(self, i: int) -> np.ndarray:
        """Where slot ``i``'s node drew real geometry, bool (H, W)."""
        return coverage_codes(readback(self.slots[i][0], attachment=0, out=self.rgba)[..., 3]) == COVERAGE_REAL

    def release(self) -> None:
        for _, _, targets in self.slots:
            targets.release()
        release_framebuffer(self.out, *self.out_tex)
        for t in self.empty:
            t.release()


class Synthesizer:
    """Synthesizes views of a set of nodes with any strategy (the `ibr` entry point for navigation).

    Parameters
    ----------
    ctx : moderngl.Context
        The context (`ibr.gl.get_context`).
    nodes, meshes : sequences of Node and Mesh
        Every node of the scene and its triangulation, index-aligned.
    options : MergeOptions
        Strategy parameters.
    working_set : WorkingSet or None
        Another synthesizer's ``working_set`` (of the same nodes and meshes), to draw from its uploads; it stays
        that synthesizer's to release. None: an own one.

    Nodes are uploaded through a `WorkingSet`, so a path that keeps the same nodes uploads each
    once (see ``uploads``). `render_many` synthesizes several strategies from one rasterization.
    Release with `release` or use as a context manager.
    """

    def __init__(self, ctx: moderngl.Context, nodes: Sequence[Node], meshes: Sequence[Mesh], *,
                 options: MergeOptions = MergeOptions(), working_set: WorkingSet | None = None) -> None:
        self.ctx = ctx
        self.options = options
        capacity = max(s.node_count(options) for s in registered())
        self._owns_working_set = working_set is None
        if working_set is None:
            working_set = WorkingSet(ctx, nodes, meshes, capacity=capacity)
        elif working_set.nodes != list(nodes) or working_set.meshes != list(meshes):
            raise ValueError("a shared working set must hold the synthesizer's own nodes and meshes, in order")
        working_set.reserve(capacity)
        self.working_set = working_set
        self._merge: dict[tuple[Strategy, int], tuple[moderngl.Program, moderngl.VertexArray]] = {}
        self.probe = ctx.program(vertex_shader=FULLSCREEN_VERTEX_SHADER, fragment_shader=_PROBE_FS)
        self.probe["masks"].value = (1, 2, 3)
        self.probe_vao = ctx.vertex_array(self.probe, [])
        self.query = ctx.query(samples=True)
        self._slots: dict[tuple[int, int], _Slots] = {}

    @property
    def uploads(self) -> int:
        """Node uploads so far."""
        return self.working_set.uploads

    def select(self, eye, strategy: str) -> np.ndarray:
        """Indices of the nodes a view from ``eye`` combines with ``strategy``, nearest first."""
        return nearest_nodes(self.working_set.centers, eye, get_strategy(strategy).node_count(self.options))

    def render(self, camera: Camera, strategy: str) -> View:
        """Synthesize the view of ``camera`` with ``strategy`` (`render_many` with that strategy alone:
        its timings hold the whole rasterization, as the paper's frame rates do)."""
        return self.render_many(camera, (strategy,))[0]

    def render_many(self, camera: Camera, strategies: Sequence[str]) -> tuple[View, ...]:
        """Synthesize the view of ``camera`` with each of ``strategies``, rasterizing each node once.

        Strategies that draw the same nodes in the same order (``Strategy.nodes``: every built-in but
        ``smooth_knn`` draws the ``nodes_per_view`` nearest; ``smooth_knn`` the ``knn_k - 1`` nearest, the
        same ones with the default options) share one rasterization: each node is drawn once into its slot
        (under its own near and far planes, as `render_node` draws it), then each strategy runs its own merge
        pass on the slots.

        The views equal what `render` returns for each strategy alone, exactly (colour, masks,
        contributions, nodes, faces and triangles drawn, ``nodes_skipped``): a node is drawn once when
        any strategy of the group draws it; a strategy that would have skipped it (it only fills gaps
        and the nodes before it left none, ``MergeOptions.restrict_secondary``) counts it as skipped,
        leaves it out of its own later gap tests, and its merge reads an all-zero slot in its place,
        exactly what a skipped slot holds when drawn alone.

        Timings: ``seconds_synthesis`` is an even share of the group's shared work (node choice,
        uploads, rasterization, finished) plus the strategy's own merge pass (finished);
        ``seconds_total`` adds its own readback. So the views' ``seconds_total`` add up to the call's
        wall time, and for one strategy they are `render`'s.

        Parameters
        ----------
        camera : Camera
            The view; its resolution sets the output size.
        strategies : sequence of str
            Registered strategy names (`ibr.strategies.names`; a name may repeat).

        Returns
        -------
        tuple of View
            One per strategy, in the order given.
        """
        return self.render_frame(camera, strategies).views

    def render_frame(self, camera: Camera, strategies: Sequence[str], *, nearest: str | None = None,
                     real: bool = False) -> FrameViews:
        """`render_many`'s views, and from the same rasterization the nearest node alone and each drawn
        node's real geometry.

        Parameters
        ----------
        camera : Camera
            The view; its resolution sets the output size.
        strategies : sequence of str
            Registered strategy names, as `render_many` takes them.
        nearest : str or None, keyword-only
            Also merge the nearest node's slot alone with this strategy (`FrameViews.nearest`): one more merge
            pass, no drawing. Its ``seconds_synthesis`` is that pass alone.
        real : bool, keyword-only
            Also read back where each drawn node covers real geometry (`FrameViews.real`).

        Returns
        -------
        FrameViews

        Supersampled (``MergeOptions.supersample`` = K > 1), everything is synthesized at K x K the camera's
        resolution and box-averaged to it (`box_mean`; the module docstring says how), each view's timings
        including its averaging.
        """
        k = self.options.supersample
        if k == 1:
            return self._frame(camera, strategies, nearest, real)
        fine = camera.supersampled(k)
        most = min(self.ctx.info["GL_MAX_TEXTURE_SIZE"], self.ctx.info["GL_MAX_RENDERBUFFER_SIZE"])
        if max(fine.width, fine.height) > most:
            raise InputError(f"supersample {k} of a {camera.width}x{camera.height} view renders {fine.width}x"
                             f"{fine.height} pixels, past this OpenGL's largest target ({most}); lower supersample")
        return _downsampled(self._frame(fine, strategies, nearest, real), k)

    def _frame(self, camera: Camera, strategies: Sequence[str], nearest: str | None, real: bool) -> FrameViews:
        """`render_frame` at ``camera``'s own resolution (one sample per pixel)."""
        strategies = tuple(strategies)
        records = [get_strategy(s) for s in strategies]
        t0 = time.perf_counter()
        plans = [self._nodes_and_weights(camera.eye, s) for s in strategies]
        groups: dict[tuple[int, ...], list[int]] = {}
        for m, (order, _) in enumerate(plans):
            groups.setdefault(tuple(int(i) for i in order), []).append(m)
        alone = None if nearest is None else self._nodes_and_weights(camera.eye, nearest, count=1)
        if alone is not None and not any(order[0] == alone[0][0] for order in groups):
            groups[(int(alone[0][0]),)] = []  # nothing else draws the nearest node (no strategies asked)
        slots = self._slots_for(camera)
        views: list[View | None] = [None] * len(strategies)
        masks: list[np.ndarray | None] = [None] * len(self.working_set.nodes)
        alone_view = None
        for order, members in groups.items():
            self.working_set.reserve(len(order))  # a strategy registered after this synthesizer was made
            gpu = self.working_set.acquire(order)
            drawn, per_slot = self._draw_nodes(gpu, camera, slots, [(plans[m][1], records[m].layered) for m in members])
            self.ctx.finish()
            t1 = time.perf_counter()
            share = (t1 - t0) / max(len(members), 1)
            for m, (faces, tris, skipped) in zip(members, drawn):
                views[m] = self._merge_view(slots, order, strategies[m], plans[m][1], skipped,
                                            faces=faces, triangles=tris, shared_s=share)
            if alone is not None and alone_view is None and order[0] == alone[0][0]:
                faces, tris = per_slot[0]
                alone_view = self._merge_view(slots, order[:1], nearest, alone[1], frozenset(), faces=faces,
                                              triangles=tris, shared_s=0.0)
            if real:
                for i, d in enumerate(per_slot):
                    if d is not None and masks[order[i]] is None:
                        masks[order[i]] = slots.real(i)
            t0 = time.perf_counter()
        return FrameViews(views=tuple(views), nearest=alone_view, real=tuple(masks))

    def _merge_view(self, slots, order: tuple[int, ...], strategy: str, weights, skipped, *, faces: int,
                    triangles: int, shared_s: float) -> View:
        """One strategy's merge pass over drawn slots, read back as a `View` (``shared_s``: its share
        of the drawing's time)."""
        tm = time.perf_counter()
        self._merge_pass(slots, len(order), strategy, weights, skipped)
        self.ctx.finish()
        t2 = time.perf_counter()
        # GL picks the channels (far faster than numpy copies of strided ones); the flags go to kept memory.
        color = readback(slots.out, attachment=0, components=3)
        flag = np.rint(readback(slots.out, attachment=0, out=slots.rgba)[..., 3])
        wts = readback(slots.out, attachment=1, components=len(order))
        t3 = time.perf_counter()
        record = get_strategy(strategy)
        if not record.builtin:  # a plugin's GLSL may break the contract on any view; the built-ins keep it
            check_merge(record, color, wts, flag == FLAG_REAL, f"in a view of nodes {order}")
        synthesis = shared_s + (t2 - tm)
        return View(color=color, tear=flag == FLAG_TEAR, background=flag == FLAG_BACKGROUND, contributions=wts,
                    nodes=order, faces_drawn=faces, triangles_drawn=triangles, nodes_skipped=len(skipped),
                    seconds_synthesis=synthesis, seconds_total=synthesis + (t3 - t2))

    def render_node(self, k: int, camera: Camera) -> NodeView:
        """Draw node ``k`` alone, as `ibr.reproject.render` does (no gap fill, culled), with the upload
        this synthesizer keeps for it.

        Parameters
        ----------
        k : int
            Index of the node in the ``nodes`` this synthesizer was made with.
        camera : Camera
            The view; its resolution sets the output size.

        Returns
        -------
        NodeView
            The node's own image, coverage, depth and quality per pixel.
        """
        if not 0 <= k < len(self.working_set.nodes):
            raise IndexError(f"node {k} out of range: this synthesizer holds {len(self.working_set.nodes)} nodes")
        (g,) = self.working_set.acquire([k])
        return render(g, camera)

    def node_real(self, k: int, camera: Camera) -> np.ndarray:
        """Where node ``k`` alone draws real geometry in ``camera``'s view, bool (H, W): `FrameViews.real`'s mask, for
        a node the frame did not draw (supersampled as the views are)."""
        s = self.options.supersample
        if s == 1:
            return self.render_node(k, camera).coverage == COVERAGE_REAL
        return box_mean(self.render_node(k, camera.supersampled(s)).coverage == COVERAGE_REAL, s) >= MASK_COVERAGE

    def _nodes_and_weights(self, eye, strategy: str, *, count: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The nodes a view from ``eye`` draws (nearest first; the ``count`` nearest if given) and their weights
        (``Strategy.weights``)."""
        opt = self.options
        order = self.select(eye, strategy) if count is None else nearest_nodes(self.working_set.centers, eye, count)
        # smooth_knn weights need the k-th node's distance, which is not drawn.
        ring = nearest_nodes(self.working_set.centers, eye, max(opt.knn_k, len(order)))
        params = WeightParams(knn_k=opt.knn_k, cam_exponent=opt.soft_exponents[2])
        weights = get_strategy(strategy).node_weights(self.working_set.centers[ring], eye, params)[: len(order)]
        return order, weights

    def _slots_for(self, camera: Camera) -> _Slots:
        """The slot framebuffers for ``camera``'s output size (made on first use)."""
        size = (camera.width, camera.height)
        slots = self._slots.get(size)
        if slots is None:
            slots = self._slots[size] = _Slots(self.ctx, size)
        return slots

    def _draw_nodes(self, gpu: list[GpuNode], camera: Camera, slots: _Slots,
                    plans: Sequence[tuple[np.ndarray, bool]]
                    ) -> tuple[list[tuple[int, int, frozenset[int]]], list[tuple[int, int] | None]]:
        """Draw each node into its slot under its own near and far planes, once for every plan (weights,
        layering) that draws it, and the first node always; per plan (faces, triangles, the slots it skips),
        and per slot (faces, triangles) drawn, None where no plan drew it."""
        opt = self.options
        per_slot: list[tuple[int, int] | None] = [None] * len(gpu)
        faces = [0] * len(plans)
        tris = [0] * len(plans)
        skipped: list[set[int]] = [set() for _ in plans]
        for i, g in enumerate(gpu):
            fbo, _, targets = slots.slots[i]
            fbo.use()  # the probes' target: they count samples and leave nothing the merge reads
            # A node that only fills gaps (every later node in layering; a zero-weight node in a
            # blend) is skipped when the earlier nodes that outrank it left no gap. A slot a plan
            # skipped holds nothing for it (its merge reads zeros there), so it covers no gap.
            gaps: dict[tuple[int, ...], bool] = {}
            users = []
            for m, (weights, layering) in enumerate(plans):
                if opt.restrict_secondary and i > 0 and (layering or weights[i] <= 0):
                    masks = tuple(j for j in range(i) if (layering or weights[j] > 0) and j not in skipped[m])
                    if masks:
                        if masks not in gaps:
                            gaps[masks] = self._has_gap([slots.slots[j][1][0] for j in masks])
                        if not gaps[masks]:
                            skipped[m].add(i)
                            continue
                users.append(m)
            if not users and i > 0:
                continue
            # Cleared only for a node some plan draws: a slot every plan skipped is never read.
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            # Drawn unmasked: the merge ignores what masks would hide, and on llvmpipe a masked
            # draw cost more than a full one (benchmarks/merge_bench.py).
            # Each node's own planes: its slot is then exactly what it draws alone (`render_node`, the
            # reference), and each slot's depth buffer serves that slot only.
            f, t = per_slot[i] = draw(g, camera, g.near_far(camera), targets, fill_gaps=opt.fill_gaps)
            for m in users:
                faces[m] += f
                tris[m] += t
        return [(faces[m], tris[m], frozenset(skipped[m])) for m in range(len(plans))], per_slot

    def _merge_pass(self, slots: _Slots, n: int, strategy: str, weights: np.ndarray,
                    skipped: frozenset[int] = frozenset()) -> None:
        """Combine the first ``n`` slots into ``slots.out`` with the merge shader; the ``skipped``
        slots read as cleared (all zero), as when the strategy's own draw skipped them."""
        opt = self.options
        self.ctx.disable(moderngl.DEPTH_TEST)
        slots.out.use()
        prog, vao = self._merge_program(get_strategy(strategy), n)
        # The compiler drops the uniforms (and trailing array slots) a strategy does not read.
        if "node_w" in prog:
            _set_array(prog["node_w"], [float(x) for x in weights])
        for name, value in (("depth_tol", opt.depth_tol), ("soft_sigma", opt.soft_sigma),
                            ("soft_exp", tuple(opt.soft_exponents))):
            if name in prog:
                prog[name].value = value
        for i in range(n):
            tex = slots.empty if i in skipped else slots.slots[i][1]
            tex[0].use(2 * i)
            tex[1].use(2 * i + 1)
        vao.render(moderngl.TRIANGLES, vertices=3)

    def _merge_program(self, strategy: Strategy, n: int) -> tuple[moderngl.Program, moderngl.VertexArray]:
        """The merge program of ``strategy`` for ``n`` nodes (compiled on first use; `InputError` if it
        does not compile)."""
        entry = self._merge.get((strategy, n))
        if entry is None:
            prog = compile_merge(self.ctx, strategy, n)
            for name, first in (("col", 0), ("dat", 1)):
                if name in prog:
                    _set_array(prog[name], range(first, 2 * MAX_NODES, 2))
            entry = self._merge[(strategy, n)] = (prog, self.ctx.vertex_array(prog, []))
        return entry

    def _has_gap(self, masks) -> bool:
        """Whether any pixel of the bound framebuffer is left uncovered by real geometry of ``masks``."""
        self.ctx.disable(moderngl.DEPTH_TEST)  # no depth writes: the probe must leave no trace
        self.probe["n_masks"].value = len(masks)
        for j, m in enumerate(masks):
            m.use(1 + j)
        with self.query:
            self.probe_vao.render(moderngl.TRIANGLES, vertices=3)
        return bool(self.query.samples)

    def release(self) -> None:
        """Free GPU objects (uploaded nodes unless the working set is another synthesizer's, framebuffers, the
        merge program)."""
        if self._owns_working_set:
            self.working_set.release()
        for s in self._slots.values():
            s.release()
        self._slots.clear()
        for prog, vao in self._merge.values():
            vao.release()
            prog.release()
        self._merge.clear()
        self.probe_vao.release()
        self.probe.release()  # moderngl queries have no release; they go with the context

    def __enter__(self) -> "Synthesizer":
        return self

    def __exit__(self, *exc) -> None:
        self.release()
