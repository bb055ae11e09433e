"""The merge shader: one fragment shader per strategy and node count, generated from the strategy's GLSL.

The shader reads each node's slot (colour and coverage, depth, quality, stretch), decides per pixel which
samples are real geometry, candidates and close, and hands them to the strategy's ``merge_weights`` (the
contract is in `ibr.strategies`' docstring); where no slot holds real geometry it takes the nearest node's
gap fill or sky itself. It writes the colour with a `FLAG_*` per pixel and the per-slot weights.

It takes only a strategy's name and GLSL (`MergeSource`), so it does not import `ibr.strategies`; the
registry imports it, to compile a plugin's GLSL on loading.
"""
from __future__ import annotations

import re
from typing import Protocol

import moderngl

from ibr.errors import InputError
from ibr.options import MAX_NODES
from ibr.glsl import COVERAGE_GLSL, FULLSCREEN_VERTEX_SHADER, glsl_constants
from ibr.tolerances import tol

FLAG_REAL, FLAG_TEAR, FLAG_BACKGROUND = 0, 1, 2
"""What the merge shader says of each output pixel: real geometry, a visibility gap, the background."""


class MergeSource(Protocol):
    """What the shader takes of a strategy (an `ibr.strategies.Strategy` is one)."""

    @property
    def name(self) -> str:
        """How errors call it."""

    @property
    def glsl(self) -> str:
        """GLSL defining ``merge_weights``."""


SAMPLE_GLSL = """\
struct Sample {
    vec3 rgb;
    float coverage;
    float depth;
    float quality;
    float stretch;
    float weight;
    bool real;
    bool candidate;
    bool close;
};
"""
"""The ``Sample`` struct a strategy's ``merge_weights`` receives per slot (`ibr.strategies`' contract)."""

_NORMALIZE_GLSL = """\
void normalize_weights(inout float w[SLOTS], in Sample s[SLOTS]) {
    float sum = 0.0;
    for (int i = 0; i < n; ++i) sum += w[i];
    if (sum > WEIGHT_EPS) {
        for (int i = 0; i < n; ++i) w[i] /= sum;
    } else {
        // Every weight vanished (grazing triangles, q = 0): an even average of the close samples.
        float m = 0.0;
        for (int i = 0; i < n; ++i) { w[i] = s[i].close ? 1.0 : 0.0; m += w[i]; }
        for (int i = 0; i < n; ++i) w[i] /= m;
    }
}
"""

_MERGE_FS = """#version 330 core
const int SLOTS = %SLOTS%;
// Compile-time constants (one program per strategy and node count): llvmpipe then unrolls the
// loops and keeps the per-slot arrays in registers, where uniforms made it index memory.
const int n = %N%;
uniform sampler2D col[SLOTS];   // rgb, coverage (ibr.reproject's codes)
uniform sampler2D dat[SLOTS];   // planar depth, quality, stretch, node id
uniform float node_w[SLOTS];
uniform float depth_tol;
uniform float soft_sigma;
uniform vec3 soft_exp;
layout(location = 0) out vec4 out_color;   // rgb, output flag
layout(location = 1) out vec4 out_weight;  // weight of each slot
const float BIG = 3.0e38;
%CONSTANTS%%COVERAGE%%SAMPLE%%NORMALIZE%#line 1
%STRATEGY%
#line %AFTER%
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec4 c[SLOTS];
    vec4 d[SLOTS];
    // Slot by slot, not a loop: GLSL 3.30 indexes a sampler array with constants only.
    %FETCH%
    // Nodes with zero view weight only fill gaps: find whether any preferred node covers the pixel.
    bool real[SLOTS];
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
    float w[SLOTS] = float[SLOTS](0.0, 0.0, 0.0, 0.0);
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
    } else {
        Sample s[SLOTS];
        float zmin = BIG;
        for (int i = 0; i < n; ++i) {
            bool use = real[i] && (!any_pref || node_w[i] > 0.0);
            if (use) zmin = min(zmin, d[i].x);
            s[i] = Sample(c[i].rgb, c[i].a, d[i].x, d[i].y, d[i].z, node_w[i], real[i], use, false);
        }
        for (int i = n; i < SLOTS; ++i) s[i] = Sample(vec3(0.0), 0.0, 0.0, 0.0, 0.0, 0.0, false, false, false);
        float lim = zmin * (1.0 + depth_tol);
        for (int i = 0; i < n; ++i) s[i].close = s[i].candidate && s[i].depth <= lim;
        merge_weights(s, zmin, w);
    }
    vec3 rgb = vec3(0.0);
    for (int i = 0; i < n; ++i) rgb += w[i] * c[i].rgb;
    out_color = vec4(rgb, flag);
    out_weight = vec4(w[0], w[1], w[2], w[3]);
}
"""
_MERGE_FS = (_MERGE_FS.replace("%SLOTS%", str(MAX_NODES))
             .replace("%CONSTANTS%", glsl_constants(WEIGHT_EPS=tol.weight_eps, FLAG_REAL=FLAG_REAL,
                                                    FLAG_TEAR=FLAG_TEAR, FLAG_BACKGROUND=FLAG_BACKGROUND))
             .replace("%COVERAGE%", COVERAGE_GLSL).replace("%SAMPLE%", SAMPLE_GLSL)
             .replace("%NORMALIZE%", _NORMALIZE_GLSL))


def merge_shader(strategy: MergeSource, n: int) -> str:
    """The merge fragment shader of ``strategy`` for ``n`` nodes (1 to `MAX_NODES`)."""
    if not 1 <= n <= MAX_NODES:
        raise InputError(f"a merge combines 1..{MAX_NODES} nodes, got {n}")
    head, tail = _MERGE_FS.split("%STRATEGY%\n")
    # The shader's own lines after the strategy's keep their numbers in `_MERGE_FS` (for its errors).
    after = head.count("\n") + 3
    fetch = " ".join(f"c[{i}] = texelFetch(col[{i}], p, 0); d[{i}] = texelFetch(dat[{i}], p, 0);" for i in range(n))
    return (head.replace("%N%", str(n)) + strategy.glsl.rstrip("\n") + "\n"
            + tail.replace("%AFTER%", str(after)).replace("%FETCH%", fetch))


def compile_merge(ctx: moderngl.Context, strategy: MergeSource, n: int) -> moderngl.Program:
    """The merge program of ``strategy`` for ``n`` nodes (its samplers ``col`` and ``dat`` still unbound).

    Raises
    ------
    InputError
        If its GLSL does not compile or link; the message holds the compiler's log on one line.
    """
    try:
        prog = ctx.program(vertex_shader=FULLSCREEN_VERTEX_SHADER, fragment_shader=merge_shader(strategy, n))
    except moderngl.Error as e:
        log = " ".join(re.sub(r"={3,}", " ", str(e)).split())
        lines = strategy.glsl.rstrip("\n").count("\n") + 1
        raise InputError(f"strategy {strategy.name!r}: its glsl does not compile ({log}); fix merge_weights "
                         f"(the log's lines 1 to {lines} are its glsl's; ibr.strategies states the contract)") from None
    return prog


def check_glsl(strategy: MergeSource, ctx: moderngl.Context | None = None) -> None:
    """Compile ``strategy``'s merge for every node count now (`compile_merge`), rather than on first use.

    ``ctx``: the GL context (default `ibr.gl.get_context`).
    """
    from ibr.gl import get_context

    ctx = ctx or get_context()
    for n in range(1, MAX_NODES + 1):
        compile_merge(ctx, strategy, n).release()
