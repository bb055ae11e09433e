"""Combining nodes into one view: the paper's four strategies (section 6) and two later ones.

Strategies, by name:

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
without it, the strip beside each silhouette that the eye's parallax reveals went to the farther
node's gap fill or skirt (stonehenge, short path: two-node strategies 13.7 dB on background pixels
against 22.6 dB for the nearest node alone).

Every strategy takes any number of nodes, up to `MAX_NODES` per view, and returns a `View`: the
colour, the tear mask (pixels that no node covered with real geometry, before gap fill) and the
per-pixel contribution of each node. Where every weight is zero, a pixel falls back to an even
average of its close samples; no division is left undefined, so outputs are never NaN.

Only the merge pass differs between strategies: `Synthesizer.render_many` rasterizes each node of a
frame once and runs every strategy's merge on the same slots, with views equal to `Synthesizer.render`'s
for each strategy alone (see there for how skipped nodes and timings are kept).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import moderngl
import numpy as np

from ibr.camera import Camera
from ibr.errors import InputError
from ibr.gl import readback, release_framebuffer
from ibr.mesh import Mesh
from ibr.navigate import STRATEGIES, WorkingSet, nearest_nodes, node_weights
from ibr.node import Node
from ibr.reproject import (COVERAGE_GLSL, FULLSCREEN_VERTEX_SHADER, GpuNode, NodeView, draw, glsl_constants, render,
                           shared_near_far)
from ibr.tol import tol

PAPER_STRATEGIES = STRATEGIES[:4]
"""The four strategies of the paper's section 6, in its order."""
SOURCES = {
    "mesh_layering": "Darsa et al. 1997, section 6.1",
    "binary_merge": "Darsa et al. 1997, section 6.2",
    "weighted_blending": "Darsa et al. 1997, section 6.3",
    "positional_weighted": "Darsa et al. 1997, section 6.4",
    "soft_z": "MPEG RVS (Fachada et al., ICIP 2018) / TMIV blending weights",
    "smooth_knn": "Unstructured Lumigraph Rendering (Buehler et al., SIGGRAPH 2001)",
}
MAX_NODES = 4
"""Most nodes one view combines (the merge shader's texture slots)."""
_CODE = {name: i for i, name in enumerate(STRATEGIES)}
_FLAG_REAL, _FLAG_TEAR, _FLAG_BACKGROUND = 0, 1, 2
"""What the merge shader says of each output pixel: real geometry, a visibility gap, the background."""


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


@dataclass(frozen=True, eq=False)
class View:
    """A synthesized view and what went into it; images are H x W, row 0 at the top."""

    color: np.ndarray
    """Linear RGB, float32 (H, W, 3), finite everywhere."""
    tear: np.ndarray
    """Visibility gaps: no node covered the pixel with real geometry, and none saw the sky in its
    direction (gap fill, if any, lands here), bool (H, W)."""
    background: np.ndarray
    """Pixels no node covered with real geometry but the nearest node saw nothing in that direction
    (the sky, or an environment at infinity), bool (H, W)."""
    contributions: np.ndarray
    """Weight of each node of ``nodes`` per pixel, float32 (H, W, len(nodes)); rows sum to 1 or 0."""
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


_MERGE_FS = """
#version 430
uniform sampler2D col[4];   // rgb, coverage (ibr.reproject's codes)
uniform sampler2D dat[4];   // planar depth, quality, stretch, node id
// Compile-time constants (one program per node count and strategy): llvmpipe then unrolls the
// loops and keeps the per-slot arrays in registers, where uniforms made it index memory.
const int n = %N%;
const int strategy = %STRATEGY%;
uniform float node_w[4];
uniform float depth_tol;
uniform float soft_sigma;
uniform vec3 soft_exp;
layout(location = 0) out vec4 out_color;   // rgb, output flag
layout(location = 1) out vec4 out_weight;  // weight of each slot
const float BIG = 3.0e38;
%COVERAGE%
%FLAGS%
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec4 c[4];
    vec4 d[4];
    for (int i = 0; i < n; ++i) { c[i] = texelFetch(col[i], p, 0); d[i] = texelFetch(dat[i], p, 0); }
    // Nodes with zero view weight only fill gaps: find whether any preferred node covers the pixel.
    bool real[4];
    bool any_pref = false;
    bool any_real = false;
    bool sky_before = false;
    for (int i = 0; i < n; ++i) {
        // A skirt triangle may reach up to a sample past its silhouette: where a nearer node saw
        // the sky in this direction, that node's sky outranks it.
        real[i] = coverage_is(c[i].a, COVERAGE_REAL) && !(sky_before && coverage_skirt(c[i].a));
        sky_before = sky_before || coverage_is(c[i].a, COVERAGE_BACKGROUND) || coverage_sky_fill(c[i].a);
        any_real = any_real || real[i];
        any_pref = any_pref || (real[i] && node_w[i] > 0.0);
    }
    float w[4] = float[4](0.0, 0.0, 0.0, 0.0);
    float flag = FLAG_REAL;
    if (!any_real) {
        // No real geometry: the nearest node's own word for the pixel, a gap fill (it lies between
        // two surfaces that node saw) or its sky; the sky of a farther node is seen along the
        // direction from there, not from this eye, so it does not outrank a nearer node's gap.
        flag = FLAG_TEAR;
        for (int i = 0; i < n; ++i) {
            bool sky = coverage_is(c[i].a, COVERAGE_BACKGROUND);
            if (sky || coverage_is(c[i].a, COVERAGE_TEAR)) {
                w[i] = 1.0;
                flag = sky ? FLAG_BACKGROUND : FLAG_TEAR;
                break;
            }
        }
    } else if (strategy == 0) {
        // Layering: the first node (nearest first) with real geometry.
        for (int i = 0; i < n; ++i)
            if (real[i]) { w[i] = 1.0; break; }
    } else {
        bool use[4];
        float zmin = BIG;
        for (int i = 0; i < n; ++i) {
            use[i] = real[i] && (!any_pref || node_w[i] > 0.0);
            if (use[i]) zmin = min(zmin, d[i].x);
        }
        float lim = zmin * (1.0 + depth_tol);
        if (strategy == 1) {
            int best = -1;
            float qb = -1.0;
            for (int i = 0; i < n; ++i)
                if (use[i] && d[i].x <= lim && d[i].y > qb) { qb = d[i].y; best = i; }
            w[best] = 1.0;
        } else {
            float sum = 0.0;
            for (int i = 0; i < n; ++i) {
                if (!use[i]) continue;
                float wi;
                if (strategy == 4) {
                    float r = (d[i].x - zmin) / (soft_sigma * zmin);
                    wi = exp(-r * r) * pow(max(d[i].z * d[i].y, %SOFT_FLOOR%), soft_exp.x)
                       * pow(zmin / d[i].x, soft_exp.y) * node_w[i];
                } else {
                    wi = d[i].x <= lim ? d[i].y * (strategy == 2 ? 1.0 : node_w[i]) : 0.0;
                }
                w[i] = wi;
                sum += wi;
            }
            if (sum > %EPS%) {
                for (int i = 0; i < n; ++i) w[i] /= sum;
            } else {
                // Every weight vanished (grazing triangles, q = 0): an even average of the close samples.
                float m = 0.0;
                for (int i = 0; i < n; ++i) { w[i] = (use[i] && d[i].x <= lim) ? 1.0 : 0.0; m += w[i]; }
                for (int i = 0; i < n; ++i) w[i] /= m;
            }
        }
    }
    vec3 rgb = vec3(0.0);
    for (int i = 0; i < n; ++i) rgb += w[i] * c[i].rgb;
    out_color = vec4(rgb, flag);
    out_weight = vec4(w[0], w[1], w[2], w[3]);
}
"""
_MERGE_FS = (_MERGE_FS.replace("%EPS%", repr(tol.weight_eps))
             .replace("%SOFT_FLOOR%", repr(float(tol.soft_weight_floor)))
             .replace("%COVERAGE%", COVERAGE_GLSL)
             .replace("%FLAGS%", glsl_constants(FLAG_REAL=_FLAG_REAL, FLAG_TEAR=_FLAG_TEAR,
                                                FLAG_BACKGROUND=_FLAG_BACKGROUND)))


# The paper's stencil as an occlusion query: which pixels did the earlier nodes leave without real geometry?
_PROBE_FS = """
#version 430
uniform int n_masks;
uniform sampler2D masks[3];  // the earlier nodes' colour targets
out vec4 out_color;
%COVERAGE%
void main() {
    for (int i = 0; i < n_masks; ++i) {
        float a = texelFetch(masks[i], ivec2(gl_FragCoord.xy), 0).a;
        if (coverage_is(a, COVERAGE_REAL)) discard;
    }
    out_color = vec4(0.0);
}
""".replace("%COVERAGE%", COVERAGE_GLSL)


def _set_array(uniform, values) -> None:
    """Write the leading ``values`` a uniform array kept (moderngl wants a scalar for length 1)."""
    kept = list(values)[: uniform.array_length]
    uniform.value = kept[0] if len(kept) == 1 else tuple(kept)


class _Slots:
    """Per output size: one float framebuffer per node slot, the merge output, and an empty slot."""

    def __init__(self, ctx: moderngl.Context, size: tuple[int, int]) -> None:
        self.slots = []
        for _ in range(MAX_NODES):
            tex = [ctx.texture(size, 4, dtype="f4") for _ in range(2)]
            for t in tex:
                t.filter = (moderngl.NEAREST, moderngl.NEAREST)
            depth = ctx.depth_renderbuffer(size)
            self.slots.append((ctx.framebuffer(tex, depth), tex, depth))
        self.out_tex = [ctx.renderbuffer(size, 4, dtype="f4") for _ in range(2)]
        self.out = ctx.framebuffer(self.out_tex)
        # What a cleared slot holds: the merge reads these for a node its strategy skipped.
        zeros = np.zeros((size[1], size[0], 4), np.float32).tobytes()
        self.empty = [ctx.texture(size, 4, data=zeros, dtype="f4") for _ in range(2)]
        for t in self.empty:
            t.filter = (moderngl.NEAREST, moderngl.NEAREST)

    def release(self) -> None:
        for fbo, tex, depth in self.slots:
            release_framebuffer(fbo, depth, *tex)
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

    Nodes are uploaded through a `WorkingSet`, so a path that keeps the same nodes uploads each
    once (see ``uploads``). `render_many` synthesizes several strategies from one rasterization.
    Release with `release` or use as a context manager.
    """

    def __init__(self, ctx: moderngl.Context, nodes: Sequence[Node], meshes: Sequence[Mesh], *,
                 options: MergeOptions = MergeOptions()) -> None:
        self.ctx = ctx
        self.options = options
        self.working_set = WorkingSet(ctx, nodes, meshes,
                                      capacity=max(options.nodes_per_view, options.knn_k - 1))
        self._merge: dict[tuple[int, int], tuple[moderngl.Program, moderngl.VertexArray]] = {}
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
        k = self.options.knn_k - 1 if strategy == "smooth_knn" else self.options.nodes_per_view
        return nearest_nodes(self.working_set.centers, eye, max(k, 1))

    def render(self, camera: Camera, strategy: str) -> View:
        """Synthesize the view of ``camera`` with ``strategy`` (`render_many` with that strategy alone:
        its timings hold the whole rasterization, as the paper's frame rates do)."""
        return self.render_many(camera, (strategy,))[0]

    def render_many(self, camera: Camera, strategies: Sequence[str]) -> tuple[View, ...]:
        """Synthesize the view of ``camera`` with each of ``strategies``, rasterizing each node once.

        Strategies that draw the same nodes in the same order (every strategy but ``smooth_knn`` draws
        the ``nodes_per_view`` nearest; ``smooth_knn`` the ``knn_k - 1`` nearest, the same ones with the
        default options) share one rasterization: each node is drawn once into its slot under the
        near and far planes of that node set, then each strategy runs its own merge pass on the slots.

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
            Names from `STRATEGIES` (a name may repeat).

        Returns
        -------
        tuple of View
            One per strategy, in the order given.
        """
        strategies = tuple(strategies)
        for strategy in strategies:
            if strategy not in _CODE:
                raise InputError(f"unknown strategy {strategy!r}; choose one of {', '.join(STRATEGIES)}")
        t0 = time.perf_counter()
        plans = [self._nodes_and_weights(camera.eye, s) for s in strategies]
        groups: dict[tuple[int, ...], list[int]] = {}
        for m, (order, _) in enumerate(plans):
            groups.setdefault(tuple(int(i) for i in order), []).append(m)
        slots = self._slots_for(camera)
        views: list[View | None] = [None] * len(strategies)
        for order, members in groups.items():
            gpu = self.working_set.acquire(order)
            drawn = self._draw_nodes(gpu, camera, slots,
                                     [(plans[m][1], strategies[m] == "mesh_layering") for m in members])
            self.ctx.finish()
            t1 = time.perf_counter()
            share = (t1 - t0) / len(members)
            for m, (faces, tris, skipped) in zip(members, drawn):
                views[m] = self._merge_view(slots, order, strategies[m], plans[m][1], skipped,
                                            faces=faces, triangles=tris, shared_s=share)
            t0 = time.perf_counter()
        return tuple(views)

    def _merge_view(self, slots, order: tuple[int, ...], strategy: str, weights, skipped, *, faces: int,
                    triangles: int, shared_s: float) -> View:
        """One strategy's merge pass over drawn slots, read back as a `View` (``shared_s``: its share
        of the drawing's time)."""
        tm = time.perf_counter()
        self._merge_pass(slots, len(order), strategy, weights, skipped)
        self.ctx.finish()
        t2 = time.perf_counter()
        rgba = readback(slots.out, attachment=0)
        wts = readback(slots.out, attachment=1)[..., : len(order)]
        t3 = time.perf_counter()
        flag = np.rint(rgba[..., 3])
        synthesis = shared_s + (t2 - tm)
        return View(color=np.ascontiguousarray(rgba[..., :3]), tear=flag == _FLAG_TEAR,
                    background=flag == _FLAG_BACKGROUND, contributions=np.ascontiguousarray(wts),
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

    def _nodes_and_weights(self, eye, strategy: str) -> tuple[np.ndarray, np.ndarray]:
        """The nodes a view from ``eye`` draws (nearest first) and their `node_weights`."""
        opt = self.options
        order = self.select(eye, strategy)
        # smooth_knn weights need the k-th node's distance, which is not drawn.
        ring = nearest_nodes(self.working_set.centers, eye, opt.knn_k)
        weights = node_weights(self.working_set.centers[ring], eye, strategy, knn_k=opt.knn_k,
                               cam_exponent=opt.soft_exponents[2])[: len(order)]
        return order, weights

    def _slots_for(self, camera: Camera) -> _Slots:
        """The slot framebuffers for ``camera``'s output size (made on first use)."""
        size = (camera.width, camera.height)
        slots = self._slots.get(size)
        if slots is None:
            slots = self._slots[size] = _Slots(self.ctx, size)
        return slots

    def _draw_nodes(self, gpu: list[GpuNode], camera: Camera, slots: _Slots,
                    plans: Sequence[tuple[np.ndarray, bool]]) -> list[tuple[int, int, frozenset[int]]]:
        """Draw each node into its slot under one depth mapping, once for every plan (weights,
        layering) that draws it; per plan (faces, triangles, the slots it skips)."""
        opt = self.options
        planes = shared_near_far(gpu, camera)
        faces = [0] * len(plans)
        tris = [0] * len(plans)
        skipped: list[set[int]] = [set() for _ in plans]
        for i, g in enumerate(gpu):
            fbo, tex, _ = slots.slots[i]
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
            if not users:
                continue
            # Cleared only for a node some plan draws: a slot every plan skipped is never read.
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            # Drawn unmasked: the merge ignores what masks would hide, and on llvmpipe a masked
            # draw cost more than a full one (benchmarks/merge_bench.py).
            f, t = draw(g, camera, planes, fill_gaps=opt.fill_gaps)
            for m in users:
                faces[m] += f
                tris[m] += t
        return [(faces[m], tris[m], frozenset(skipped[m])) for m in range(len(plans))]

    def _merge_pass(self, slots: _Slots, n: int, strategy: str, weights: np.ndarray,
                    skipped: frozenset[int] = frozenset()) -> None:
        """Combine the first ``n`` slots into ``slots.out`` with the merge shader; the ``skipped``
        slots read as cleared (all zero), as when the strategy's own draw skipped them."""
        opt = self.options
        self.ctx.disable(moderngl.DEPTH_TEST)
        slots.out.use()
        prog, vao = self._merge_program(n, _CODE[strategy])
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

    def _merge_program(self, n: int, code: int) -> tuple[moderngl.Program, moderngl.VertexArray]:
        """The merge program for ``n`` nodes and strategy number ``code`` (compiled on first use)."""
        entry = self._merge.get((n, code))
        if entry is None:
            src = _MERGE_FS.replace("%N%", str(n)).replace("%STRATEGY%", str(code))
            prog = self.ctx.program(vertex_shader=FULLSCREEN_VERTEX_SHADER, fragment_shader=src)
            for name, first in (("col", 0), ("dat", 1)):
                if name in prog:
                    _set_array(prog[name], range(first, 2 * MAX_NODES, 2))
            entry = self._merge[(n, code)] = (prog, self.ctx.vertex_array(prog, []))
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
        """Free GPU objects (uploaded nodes, framebuffers, the merge program)."""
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
