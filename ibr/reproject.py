"""Single-node reprojection: draw one node's triangulated cube map from any camera (paper 4.3, 5, A).

Texturing is projectively exact (the paper's appendix): no 2D texture coordinate is interpolated.
Every triangle comes from one cube face's triangulation, and each face's triangles are drawn in
their own calls with the face as a uniform. Each vertex carries its position relative to the node
centre in that face's frame (right, down, axis: a signed permutation of the coordinates, so
exact); the rasterizer interpolates it perspective-correctly (exact for planar triangles) and the
fragment shader divides by the axis component, which lands on the face in OpenEXR's layout
(`ibr.cubemap`), and samples the face's layer of a 2D texture array. A fragment of a face's
triangle looks into that face (its direction is a positive mix of the vertices'), so no fragment
picks a face. From the node centre the lookup lands on texel centres, so the stored image is
reproduced. On a cube edge (within `ibr.tolerances.NumericTolerances.face_tie_rel`) the lookup snaps
onto the border texels, which on every face hold the copy of the lowest-index face that holds data
(`GpuNode`), the copy the mesh's shared vertices hold; triangles never read a skipped face's
texels. A 2x2 pixel quad whose fragments fall on different faces by that rule samples the base
level (no mip level means anything across an edge).

Silhouettes against the background: the mesh's skirt (`ibr.triangulation.skirt_samples`) is drawn as
geometry, so the background pass reprojects only the pure background samples (no hit neighbour),
by direction, and never a silhouette's mixed colour.

Per-triangle data costs nothing per vertex: the face and the tear and skirt flags are uniforms per
draw call (triangles are drawn in ranges of one kind and face) and the static quality |N.V| is
computed per fragment from screen-space derivatives of the position (the triangle's exact plane).
Fetching per-triangle data through ``gl_PrimitiveID`` costs a share of every frame on llvmpipe, and
duplicating vertices more (`benchmarks/reproject_bench.py` times a frame).

Depth: moderngl only offers a 24-bit fixed-point depth buffer (no float depth, no clip control for
reversed Z; llvmpipe has both extensions, moderngl 5.13 exposes neither), so the shader writes a
logarithmic depth, ``log(z / near) / log(far / near)``, into ``gl_FragDepth``: its resolution is a
constant *relative* step, ``log(far / near) / 2**24`` (8e-7 for far / near = 1e6), at every
distance and scene scale, where the hardware's hyperbolic depth loses everything far from the near
plane and a linear one everything close to the eye.
The ``depth`` output is the linear planar view depth in float32, written to a colour target: clip
w, which the fragment shader reads as ``1 / gl_FragCoord.w`` (no varying of its own).

Cost: a small multiple of the plain untextured draw of the same triangles (the bench's
``reprojection_vs_floor``, `harness.measure.raster_floor.measure_floor`; `benchmarks/reprojection_breakdown.py`
splits it up). Rasterization and shading take most of a frame, then vertex shading and binning on the
calling thread and the readback into `NodeView`'s six arrays (the floor reads one target); culling and
the other Python are small. In the rasterization the texture lookup and the second float target (the
floor's own shader drawing into both targets shows it) are the largest parts; the rest is spread over
the quality, sample, mip, seam and log-depth arithmetic, no piece of which (nor ``gl_FragDepth``,
which disables early depth rejection) matters alone. A fragment shader that only writes constants
still costs well above the floor: the two targets, the varyings and the per-frame Python and
readback. The geometry shader costs little (few tears), and culling saves no time on llvmpipe,
only triangles. Shading once per pixel after a geometry pass instead (deferred) costs the same as
shading in place.

Numerics: vertices stay relative to the node centre (float32-safe); the model-view matrix is
built in float64 from the camera relative to the centre and cast to float32 afterwards, so a
scene 1e6 from the origin renders like one at the origin.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import moderngl
import numpy as np

from ibr.camera import Camera
from ibr.cubemap import AXIS, RIGHT, UP
from ibr.cull import visible_faces
from ibr.gl import readback, release_framebuffer
from ibr.glsl import (COVERAGE_BACKGROUND, COVERAGE_GLSL, COVERAGE_NONE, FULLSCREEN_VERTEX_SHADER)
from ibr.mesh import Mesh
from ibr.node import Node
from ibr.tolerances import tol
from ibr.triangulation import canonical_index, skirt_samples

NEAR_FLOOR = 1e-6
"""Smallest near / far ratio: geometry nearer the eye than this fraction of far is clipped."""

# Shared by the mesh and background shaders: OpenEXR's cube layout (ibr.cubemap) and the codes.
_COMMON_GLSL = """
uniform sampler2DArray faces;  // rgb = colour, a = 1 where the node holds geometry or no data
uniform float size;
uniform float node_id;
uniform int present;  // bit k: face k holds data (a skipped face's texels are no image)
layout(location = 0) out vec4 out_color;  // rgb, coverage
layout(location = 1) out vec4 out_data;   // planar depth, quality, stretch, node id
const vec3 RIGHT[6] = vec3[6](%RIGHT%);
const vec3 UP[6] = vec3[6](%UP%);
const vec3 AXIS[6] = vec3[6](%AXIS%);
%COVERAGE%
// On (or within float noise of) a cube edge the lowest-index face that holds data wins: x, then
// y, then z, the face whose copy of a shared border sample the mesh's vertices hold too. Both
// faces store the same ray there, but a renderer's two copies differ by noise and footprint.
// Selects, not a loop with early returns: llvmpipe runs every lane through every branch.
int cube_face(vec3 d) {
    vec3 a = abs(d);
    bvec3 major = greaterThanEqual(a, vec3(max(a.x, max(a.y, a.z)) * (1.0 - %TIE%)));
    ivec3 k = ivec3(0, 2, 4) + ivec3(not(greaterThanEqual(d, vec3(0.0))));
    bvec3 held = notEqual((ivec3(present) >> k) & 1, ivec3(0));
    bvec3 both = bvec3(major.x && held.x, major.y && held.y, major.z && held.z);
    return both.x ? k.x : both.y ? k.y : both.z ? k.z : major.x ? k.x : major.y ? k.y : k.z;
}
// Continuous (column, row) sample index of direction d on face k.
vec2 cube_xy(vec3 d, int k) {
    return (vec2(dot(d, RIGHT[k]), -dot(d, UP[k])) / dot(d, AXIS[k]) + 1.0) * 0.5 * (size - 1.0);
}
vec4 cube_lookup(vec2 xy, int k) {
    return textureLod(faces, vec3((xy + 0.5) / size, float(k)), 0.0);
}
"""

_VERTEX_SHADER = """
#version 330 core
uniform mat4 model_view;
uniform mat4 projection;
uniform int face;  // the cube face whose triangulation this draw call's triangles come from
const vec3 RIGHT[6] = vec3[6](%RIGHT%);
const vec3 UP[6] = vec3[6](%UP%);
const vec3 AXIS[6] = vec3[6](%AXIS%);
in vec3 in_pos;
in vec3 in_color;
out vec3 %P%face_pos;
out vec3 %P%color;
void main() {
    // The position in the face's own frame (right, down, axis): a signed permutation of in_pos, so
    // exact; projecting it onto the face is one divide per fragment.
    %P%face_pos = vec3(dot(in_pos, RIGHT[face]), -dot(in_pos, UP[face]), dot(in_pos, AXIS[face]));
    %P%color = in_color;
    // Two products, not one: clip z and w then come from the same eye-space z. With near / far at
    // 1e-6 the far margin is ~1e-9 of w in clip space, and one product with a float32 model-view-
    // projection, its rows rounded apart, clipped the farthest walls.
    gl_Position = projection * (model_view * vec4(in_pos, 1.0));
}
"""

# Tear triangles only: is this one a visibility gap? From the node centre a tear triangle is a
# one-sample sliver between two surfaces; where the eye sees it under a much larger solid angle than
# the node centre does, the eye looks through it into what the node never saw. Elsewhere it is only
# the band between two samples (all of it, at the centre). Solid angles, unlike projected areas,
# do not depend on where the view looks.
_TEAR_GEOMETRY_SHADER = """
#version 330 core
layout(triangles) in;
layout(triangle_strip, max_vertices = 3) out;
uniform vec3 eye_face;  // the eye relative to the node centre, in the face's frame (as vs_face_pos)
in vec3 vs_face_pos[];
in vec3 vs_color[];
out vec3 v_face_pos;
out vec3 v_color;
flat out int g_gap;
// Van Oosterom and Strackee (1983): the solid angle of triangle abc seen from the origin.
float solid_angle(vec3 a, vec3 b, vec3 c) {
    float la = length(a), lb = length(b), lc = length(c);
    float den = la * lb * lc + dot(a, b) * lc + dot(a, c) * lb + dot(b, c) * la;
    return 2.0 * atan(abs(dot(a, cross(b, c))), den);
}
void main() {
    // Solid angles do not change under the face frame's rotation (a signed permutation of axes).
    float from_node = solid_angle(vs_face_pos[0], vs_face_pos[1], vs_face_pos[2]);
    float from_eye = solid_angle(vs_face_pos[0] - eye_face, vs_face_pos[1] - eye_face, vs_face_pos[2] - eye_face);
    int gap = from_eye * %GAP% > from_node ? 1 : 0;
    for (int i = 0; i < 3; ++i) {
        gl_Position = gl_in[i].gl_Position;
        v_face_pos = vs_face_pos[i];
        v_color = vs_color[i];
        g_gap = gap;
        EmitVertex();
    }
    EndPrimitive();
}
"""

_FRAGMENT_SHADER = """
#version 330 core
%COMMON%
uniform int face;
uniform int defer;  // bits +x, -x, +y, -y: the face beyond that edge (in ndc) has a lower index and data
uniform bool fill;
uniform bool skirt;  // this draw call's triangles have a skirt vertex (Mesh.skirt)
uniform float inv_near;
uniform float inv_log_range;
in vec3 v_face_pos;
in vec3 v_color;
%GAP_IN%
const float LOD_BIAS = %LOD_BIAS%;
void main() {
    bool gap = %GAP_FLAG%;
    if (gap && !fill) discard;
    // Derivatives never cross a triangle, and the position is exact on its plane, so this is the
    // triangle's own normal; |N.V| with V towards this pixel's point is the static quality there.
    vec3 n = cross(dFdx(v_face_pos), dFdy(v_face_pos));
    float quality = abs(dot(normalize(n), normalize(v_face_pos)));
    // Every fragment of a face's triangle looks into that face (its direction is a positive mix of
    // the vertices'), so the face is the draw call's: no per-fragment face selection.
    vec2 ndc = v_face_pos.xy / v_face_pos.z;
    vec2 sample_xy = (ndc + 1.0) * 0.5 * (size - 1.0);
    // On (or within float noise of) a cube edge, the border texels: every face's texture holds the
    // lowest-index face's copy there (GpuNode), as the shared vertices do, and snapping onto them
    // keeps the interpolation noise from mixing in the next texel inward.
    vec2 a = abs(ndc);
    bvec2 on_edge = greaterThanEqual(a, vec2(1.0 - %TIE%));
    vec2 lookup_xy = (mix(ndc, sign(ndc), on_edge) + 1.0) * 0.5 * (size - 1.0);
    // A 2x2 quad whose fragments belong to different faces by the edge rule (`cube_face`: beyond an
    // edge, or on one beside a lower-index face that holds data) samples the base level: one face's
    // mip level there averages its clamped edge in for the next face's samples, which cost up to
    // 5 dB in views that shrink the node a lot (stress output_7x3, fov_170).
    ivec2 side = ivec2(lessThan(ndc, vec2(0.0)));  // which edge of each axis, as in `defer`
    bool on_lower = (on_edge.x && ((defer >> side.x) & 1) != 0) || (on_edge.y && ((defer >> (2 + side.y)) & 1) != 0);
    float other_face = (max(a.x, a.y) * (1.0 - %TIE%) > 1.0 || on_lower) ? 1.0 : 0.0;
    bool seam = dFdx(other_face) != 0.0 || dFdy(other_face) != 0.0;
    vec2 gx = seam ? vec2(1.0, 0.0) : dFdx(sample_xy);
    vec2 gy = seam ? vec2(0.0, 1.0) : dFdy(sample_xy);
    // Source samples per target pixel (area): below 1 the texture is magnified (stretched).
    float texels = abs(determinant(mat2(gx, gy)));
    // A view that shrinks the node (pixels wider than a sample) averages the samples under each
    // pixel through the mipmaps, as the ground truth's box filter does. The level is computed
    // here, not by the sampler, so that a view at the node's own resolution (the exactness case)
    // reads the base level only.
    float lod = max(log2(max(max(length(gx), length(gy)), 1e-30)) + LOD_BIAS, 0.0);
    vec3 rgb = textureLod(faces, vec3((lookup_xy + 0.5) / size, float(face)), lod).rgb;
    out_color = gap ? vec4(v_color, COVERAGE_TEAR)
                    : vec4(rgb, COVERAGE_REAL + (skirt ? COVERAGE_SKIRT_MARK : 0.0));
    // The planar view depth is clip w (the eye-space -z), which the rasterizer interpolates anyway.
    float depth = 1.0 / gl_FragCoord.w;
    out_data = vec4(depth, quality, min(texels, 1.0), node_id);
    // A gap fill is no surface: it must never hide a real triangle of this node, so it sits just in
    // front of the background (depth 1) and behind all real geometry (log depth < 1 - 7e-5).
    gl_FragDepth = gap ? %GAP_DEPTH% : log(depth * inv_near) * inv_log_range;
}
"""

_BACKGROUND_SHADER = """
#version 330 core
// Drawn after the triangles. It never writes gl_FragDepth, so a driver may test depth before running
// it and skip every pixel they covered, as llvmpipe does (GLSL 3.30 has no early_fragment_tests).
%COMMON%
uniform vec3 cam_right;
uniform vec3 cam_up;
uniform vec3 cam_forward;
uniform vec2 tan_half;
uniform vec2 viewport;
// Bilinear filter over the pure sky samples only (alpha 0): hits and the skirt, whose colour mixes
// in the silhouette's, are drawn as geometry; the plain filter would tint the sky with them (found
// by ibr-harness stress, background_at_infinity). Where the nearest four samples hold no pure sky,
// the pure sky samples of the 3x3 neighbourhood the band test saw.
vec3 sky_lookup(vec2 xy, int k) {
    ivec2 b = ivec2(floor(xy));
    vec2 f = xy - vec2(b);
    int last = int(size) - 1;
    vec3 sum = vec3(0.0);
    float wsum = 0.0;
    for (int j = 0; j < 2; ++j)
        for (int i = 0; i < 2; ++i) {
            vec4 t = texelFetch(faces, ivec3(clamp(b + ivec2(i, j), ivec2(0), ivec2(last)), k), 0);
            float w = (i == 1 ? f.x : 1.0 - f.x) * (j == 1 ? f.y : 1.0 - f.y) * (1.0 - t.a);
            sum += w * t.rgb;
            wsum += w;
        }
    if (wsum > %SKY_EPS%) return sum / wsum;
    ivec2 r = ivec2(floor(xy + 0.5));
    sum = vec3(0.0);
    wsum = 0.0;
    for (int j = -1; j <= 1; ++j)
        for (int i = -1; i <= 1; ++i) {
            vec4 t = texelFetch(faces, ivec3(clamp(r + ivec2(i, j), ivec2(0), ivec2(last)), k), 0);
            sum += (1.0 - t.a) * t.rgb;
            wsum += 1.0 - t.a;
        }
    return sum / max(wsum, %SKY_EPS%);
}
uniform bool fill;
uniform vec3 eye_rel;      // the eye relative to the node centre
uniform sampler2DArray depths;  // planar depth of hits, -1 elsewhere
// A pixel no triangle of the node covered, whose direction d the node saw geometry in: where is
// the eye's ray E + t d (t > 0) hidden from the node? Seen from the node centre its points run
// along the directions d + s (E - C), s = 1 / t, from d (t = infinity) back towards the eye. March
// them from d: while each lies behind the node's sample in its direction the ray is still hidden;
// a pure sky sample there means the ray went behind a silhouette against the sky (no tear triangle
// spans one): the gap is filled with that sky, the far side of the silhouette, as tear triangles
// fill theirs from the surfaces they span. A point the node sees in front of its sample (the ray
// crossed a surface the mesh missed), a skipped face or too many steps: no claim.
bool behind_sky_silhouette(vec3 dn, out int ks, out vec2 xys) {
    ks = 0;
    xys = vec2(0.0);
    vec3 e = eye_rel;
    float step_angle = 0.33 * 2.0 / (size - 1.0);
    if (length(cross(dn, e)) <= step_angle * 1e-3 * max(length(e), 1e-30)) return false;
    float s = 0.0;
    vec3 u = dn;
    for (int i = 0; i < %STEPS%; ++i) {
        float rate = length(cross(u, e)) / dot(u, u);  // angular speed of u(s) / |u| along s
        if (rate <= 0.0) return false;
        s += step_angle / rate;
        u = dn + s * e;
        int k = cube_face(u);
        if (((present >> k) & 1) == 0) return false;
        vec2 xy = cube_xy(u, k);
        ivec2 r = clamp(ivec2(floor(xy + 0.5)), ivec2(0), ivec2(int(size) - 1));
        if (texelFetch(faces, ivec3(r, k), 0).a < 1.0) {
            ks = k;
            xys = xy;
            return true;
        }
        float z = texelFetch(depths, ivec3(r, k), 0).r;
        // The ray's point here, relative to the centre, is u / s: its planar depth on face k.
        if (z > 0.0 && dot(u, AXIS[k]) / s < z * (1.0 - %DEPTH_REL%)) return false;
    }
    return false;
}
void main() {
    // Background is at infinity: its direction is the view ray's, whatever the eye's position.
    vec2 ndc = gl_FragCoord.xy / viewport * 2.0 - 1.0;
    vec3 d = cam_forward + ndc.x * tan_half.x * cam_right + ndc.y * tan_half.y * cam_up;
    int k = cube_face(d);
    vec2 xy = cube_xy(d, k);
    // A ray that is a geometry sample's own (at the node centre pixel centres fall on the mesh's
    // vertices, and the fill rule leaves those on its right and bottom boundary open) shows that
    // sample, as the node's image does: the skirt's outer samples, and a hit beside a skipped face.
    ivec2 r = ivec2(floor(xy + 0.5));
    vec2 off = abs(xy - vec2(r));
    if (max(off.x, off.y) < %SNAP% && ((present >> k) & 1) != 0) {
        vec4 t = texelFetch(faces, ivec3(r, k), 0);
        if (t.a >= 1.0) {
            out_color = vec4(t.rgb, COVERAGE_BACKGROUND);
            out_data = vec4(0.0, 0.0, 1.0, node_id);
            return;
        }
    }
    // Claim the band between a last skirt sample and the first pure sky sample too (the
    // triangulation drops triangles that touch pure sky, so nothing else draws there): a pixel
    // is background when its one-sample neighbourhood touches pure sky.
    float known = min(min(cube_lookup(xy + vec2(-0.5, -0.5), k).a, cube_lookup(xy + vec2(0.5, -0.5), k).a),
                      min(cube_lookup(xy + vec2(-0.5, 0.5), k).a, cube_lookup(xy + vec2(0.5, 0.5), k).a));
    if (known >= 1.0) {
        // The node saw geometry in this direction, yet none of its triangles covers the pixel: the
        // eye looks past a silhouette into what the node never saw. Gap fill (only when filling).
        int ks;
        vec2 xys;
        if (!fill || !behind_sky_silhouette(normalize(d), ks, xys)) discard;
        out_color = vec4(sky_lookup(xys, ks), COVERAGE_TEAR + COVERAGE_SKIRT_MARK);
        out_data = vec4(%BIG%, 0.0, 1.0, node_id);
        return;
    }
    out_color = vec4(sky_lookup(xy, k), COVERAGE_BACKGROUND);
    out_data = vec4(0.0, 0.0, 1.0, node_id);
}
"""


def _glsl_vec3s(rows: np.ndarray) -> str:
    return ", ".join(f"vec3({x:.1f}, {y:.1f}, {z:.1f})" for x, y, z in rows)


_COMMON_GLSL = (_COMMON_GLSL.replace("%RIGHT%", _glsl_vec3s(RIGHT)).replace("%UP%", _glsl_vec3s(UP))
                .replace("%AXIS%", _glsl_vec3s(AXIS)).replace("%TIE%", repr(float(tol.face_tie_rel)))
                .replace("%COVERAGE%", COVERAGE_GLSL))
_FRAGMENT_SHADER = (_FRAGMENT_SHADER.replace("%COMMON%", _COMMON_GLSL).replace("%TIE%", repr(float(tol.face_tie_rel)))
                    .replace("%GAP_DEPTH%", repr(1.0 - 2.0 ** -20))
                    .replace("%LOD_BIAS%", repr(float(tol.mip_lod_bias))))
_TEAR_GEOMETRY_SHADER = _TEAR_GEOMETRY_SHADER.replace("%GAP%", repr(float(tol.gap_stretch)))
_VERTEX_SHADER = (_VERTEX_SHADER.replace("%RIGHT%", _glsl_vec3s(RIGHT)).replace("%UP%", _glsl_vec3s(UP))
                  .replace("%AXIS%", _glsl_vec3s(AXIS)))
_REAL_SHADERS = dict(vertex_shader=_VERTEX_SHADER.replace("%P%", "v_"),
                     fragment_shader=_FRAGMENT_SHADER.replace("%GAP_IN%", "").replace("%GAP_FLAG%", "false"))
_TEAR_SHADERS = dict(vertex_shader=_VERTEX_SHADER.replace("%P%", "vs_"), geometry_shader=_TEAR_GEOMETRY_SHADER,
                     fragment_shader=_FRAGMENT_SHADER.replace("%GAP_IN%", "flat in int g_gap;")
                     .replace("%GAP_FLAG%", "g_gap != 0"))
_BACKGROUND_SHADER = (_BACKGROUND_SHADER.replace("%COMMON%", _COMMON_GLSL)
                      .replace("%SKY_EPS%", repr(float(tol.sky_weight_eps)))
                      .replace("%SNAP%", repr(float(tol.sample_ray_snap)))
                      .replace("%STEPS%", str(int(tol.sky_gap_steps)))
                      .replace("%DEPTH_REL%", repr(float(tol.sky_gap_depth_rel)))
                      .replace("%BIG%", repr(3.0e38)))

_UPLOAD_TOTAL = [0]  # a list so GpuNode can count without a global statement


def upload_count() -> int:
    """How many nodes have been uploaded to the GPU in this process (one per `GpuNode`)."""
    return _UPLOAD_TOTAL[0]


@dataclass(frozen=True, eq=False)
class NodeView:
    """One node's mesh drawn from one camera: float images, all H x W, row 0 at the top."""

    color: np.ndarray
    """Linear RGB, float32 (H, W, 3); 0 where nothing was drawn."""
    depth: np.ndarray
    """Planar view depth (distance along the camera's forward axis), float32 (H, W); +inf where nothing."""
    coverage: np.ndarray
    """0 nothing drawn, 1 a real triangle, 2 a tear triangle's gap fill, 3 background (`COVERAGE_NONE`
    and so on); uint8 (H, W)."""
    quality: np.ndarray
    """The paper's static quality |N.V| of the drawing triangle, float32 (H, W), 0 where nothing: N its
    plane's normal, V the direction from the node centre to the pixel's point on it (`Mesh.quality`
    evaluates the same at the triangle's centroid)."""
    stretch: np.ndarray
    """Source samples per target pixel (area, from screen-space derivatives of the sample coordinates),
    clamped to [0, 1]: 1 = no magnification, 0.25 = each sample spread over 4 pixels; float32 (H, W);
    0 where nothing was drawn."""
    node_id: np.ndarray
    """Which node drew each pixel (`GpuNode.node_id`), int32 (H, W); -1 where nothing."""
    faces_drawn: int
    """Number of cube faces whose triangles were sent to the GPU."""
    triangles_drawn: int
    """Number of triangles sent to the GPU."""
    seconds: float
    """Wall time of `render`, culling, drawing and readback included."""


class Targets:
    """The render targets of one node's view at one size: ``color`` (rgb, coverage) and ``data``
    (planar depth, quality, stretch, node id), float32 textures with nearest filtering that the merge
    pass reads, and a depth buffer; `framebuffer` holds the three.

    Parameters
    ----------
    ctx : moderngl.Context
        The context.
    size : tuple of int
        (width, height) in pixels.
    """

    def __init__(self, ctx: moderngl.Context, size: tuple[int, int]) -> None:
        self.color, self.data = (ctx.texture(size, 4, dtype="f4") for _ in range(2))
        for tex in (self.color, self.data):
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._depth = ctx.depth_renderbuffer(size)
        self.framebuffer = ctx.framebuffer([self.color, self.data], self._depth)
        # Readback memory kept between frames (`ibr.gl.readback`'s ``out``).
        self._rgba = np.empty((size[1], size[0], 4), np.float32)
        self._rgb = np.empty((size[1], size[0], 3), np.float32)

    def clear(self) -> None:
        """Empty the view (colour, data and coverage 0, depth 1) and bind `framebuffer`."""
        self.framebuffer.use()
        self.framebuffer.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)

    def release(self) -> None:
        """Free the framebuffer and its attachments."""
        release_framebuffer(self.framebuffer, self.color, self.data, self._depth)


class _Pipeline:
    """The shader programs and the render targets (one set per output size) shared by all nodes of a context."""

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self.program = ctx.program(**_REAL_SHADERS)
        self.tear_program = ctx.program(**_TEAR_SHADERS)
        self.background = ctx.program(vertex_shader=FULLSCREEN_VERTEX_SHADER, fragment_shader=_BACKGROUND_SHADER)
        for prog in (self.program, self.tear_program, self.background):
            prog["faces"].value = 0
        self.background["depths"].value = 1
        self.background_vao = ctx.vertex_array(self.background, [])
        self._targets: dict[tuple[int, int], Targets] = {}

    def targets(self, width: int, height: int) -> Targets:
        """The targets `render` draws into at this size (made on first use)."""
        t = self._targets.get((width, height))
        if t is None:
            t = self._targets[(width, height)] = Targets(self.ctx, (width, height))
        return t

    def release(self) -> None:
        for t in self._targets.values():
            t.release()
        self._targets.clear()
        for obj in (self.background_vao, self.background, self.program, self.tear_program):
            obj.release()


_CORNERS = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij"), -1).reshape(8, 3)
"""Which of (min, max) each of a box's 8 corners takes per axis."""

_PIPELINES: dict[int, _Pipeline] = {}


def _pipeline(ctx: moderngl.Context) -> _Pipeline:
    p = _PIPELINES.get(id(ctx))
    if p is None or p.ctx is not ctx:
        p = _PIPELINES[id(ctx)] = _Pipeline(ctx)
    return p


def release_pipeline(ctx: moderngl.Context) -> None:
    """Release the programs and cached framebuffers `render` made for ``ctx`` (made again on next use)."""
    p = _PIPELINES.pop(id(ctx), None)
    if p is not None and p.ctx is ctx:
        p.release()


def _check_upload(mesh: Mesh, node: Node, node_id: int) -> np.ndarray:
    """The mesh's face offsets, after checking that ``mesh`` belongs to ``node`` and ``node_id`` fits."""
    center = np.asarray(mesh.center, dtype=np.float64)
    if not np.array_equal(center, node.center):
        raise ValueError(f"mesh centre {center.tolist()} differs from node centre {node.center.tolist()}; "
                         "triangulate this node, or pass the node the mesh was made from")
    nt = mesh.num_triangles
    offsets = np.asarray(mesh.face_offsets, dtype=np.int64)
    if offsets.shape != (7,) or offsets[0] != 0 or offsets[-1] != nt or np.any(np.diff(offsets) < 0):
        raise ValueError(f"mesh face_offsets must be 7 non-decreasing numbers from 0 to {nt}, got {offsets}")
    if int(node_id) < 0 or int(node_id) >= 2 ** 24:
        raise ValueError(f"node_id must be in [0, 2**24) to survive a float32 target, got {node_id}")
    return offsets


def _deferring_edges(present: np.ndarray) -> list[int]:
    """Per face k, bits for its edges ndc x = +1, x = -1, y = +1, y = -1 (the face frame the shaders
    use: right, down, axis) whose neighbour face has a lower index and holds data (``present``):
    directions on such an edge belong to that neighbour by the edge rule."""
    out = []
    for k in range(6):
        bits = 0
        for bit, toward in enumerate((RIGHT[k], -RIGHT[k], -UP[k], UP[k])):
            j = int(np.flatnonzero(np.all(AXIS == toward, axis=1))[0])
            bits |= (j < k and bool(present[j])) << bit
        out.append(bits)
    return out


class GpuNode:
    """One node's mesh and colour cube map, uploaded once and drawn from any number of cameras.

    Parameters
    ----------
    ctx : moderngl.Context
        The context (`ibr.gl.get_context`).
    mesh : Mesh
        The node's triangulation (vertices relative to ``mesh.center``). Each face's triangles are
        textured from that face alone, so they must lie in its pyramid of directions (edges
        included), as every face's own image-space triangulation (`ibr.triangulation`) does.
    node : Node
        The node whose colour faces texture the mesh; its centre must be the mesh's.
    node_id : int
        Written to `NodeView.node_id` where this node draws.

    Triangles are reordered for drawing: all real triangles grouped by face, then all tear
    triangles grouped by face, so a view without gap filling skips tears with no shader work.
    Each face's texture holds, on its border texels, the copy of the lowest-index face that holds
    data for that sample (the shared vertices' copy), since a face's triangles sample their own face.
    Use as a context manager, or call `release`, to free the GPU objects deterministically.
    """

    def __init__(self, ctx: moderngl.Context, mesh: Mesh, node: Node, *, node_id: int = 0) -> None:
        offsets = _check_upload(mesh, node, node_id)
        self.center = np.asarray(mesh.center, dtype=np.float64)
        self.node_id = int(node_id)
        self.size = node.size
        self.face_depth_max = np.asarray(mesh.face_depth_max, dtype=np.float64)
        self.num_triangles = mesh.num_triangles
        self.ctx = ctx
        self._pipe = _pipeline(ctx)
        self._upload_geometry(mesh, offsets)
        rgba_bytes, z_bytes = self._upload_textures(node)
        self.bytes_uploaded = self._vbo.size + self._ibo.size + rgba_bytes + z_bytes
        self._released = False
        _UPLOAD_TOTAL[0] += 1

    def _upload_geometry(self, mesh: Mesh, offsets: np.ndarray) -> None:
        """Vertex and index buffers (triangles sorted by kind, then face) and per-face vertex boxes."""
        face_of = np.repeat(np.arange(6), np.diff(offsets))
        tear = np.asarray(mesh.tear, dtype=bool)
        skirt = np.asarray(mesh.skirt, dtype=bool)
        # Kinds 2 * tear + skirt, in that order, then by face; stable within a face.
        order = np.lexsort((face_of, skirt, tear))
        counts = np.zeros((4, 6), dtype=np.int64)
        np.add.at(counts, (2 * tear.astype(np.int64) + skirt, face_of), 1)
        starts = np.concatenate([[0], np.cumsum(counts.ravel())[:-1]]).reshape(4, 6)
        # (first, count, tear, skirt, face) of every non-empty (kind, face) range, kind-major.
        self._ranges = [(int(starts[kind, k]), int(counts[kind, k]), kind >= 2, kind % 2 == 1, k)
                        for kind in range(4) for k in range(6) if counts[kind, k] > 0]

        verts = np.asarray(mesh.vertices, dtype=np.float32)
        # Per-face boxes of the vertices (float64, centre-relative) give near and far for any eye.
        self._boxes = np.zeros((6, 2, 3))
        tri = np.asarray(mesh.triangles, dtype=np.int64)
        self._has_face = np.diff(offsets) > 0
        for k in np.flatnonzero(self._has_face):
            v = verts[tri[offsets[k]:offsets[k + 1]].ravel()].astype(np.float64)
            self._boxes[k] = v.min(axis=0), v.max(axis=0)
        # The boxes of the faces with triangles and their corners, made once: `near_far` runs every frame.
        boxes = self._boxes[self._has_face]
        self._box_lo, self._box_hi = boxes[:, 0].copy(), boxes[:, 1].copy()
        self._box_corners = boxes[:, _CORNERS, np.arange(3)]  # (faces, 8, 3)

        ctx = self.ctx
        vertex_data = np.hstack([verts, np.asarray(mesh.colors, dtype=np.float32)])
        self._vbo = ctx.buffer(np.ascontiguousarray(vertex_data).tobytes() or b"\0" * 24)
        self._ibo = ctx.buffer(np.ascontiguousarray(tri[order].astype(np.int32)).tobytes() or b"\0" * 12)
        # Real triangles never show vertex colours (the compiler drops them): skip those bytes.
        self._vao = ctx.vertex_array(self._pipe.program, [(self._vbo, "3f 12x", "in_pos")], self._ibo,
                                     index_element_size=4)
        self._vao_tear = ctx.vertex_array(self._pipe.tear_program, [(self._vbo, "3f 3f", "in_pos", "in_color")],
                                          self._ibo, index_element_size=4)

    def _upload_textures(self, node: Node) -> tuple[int, int]:
        """The colour (+ known-geometry alpha) and hit-depth texture arrays; returns their byte sizes."""
        ctx, s = self.ctx, node.size
        self.present = int(sum(1 << k for k, f in enumerate(node.faces) if f))
        self._defer_edges = _deferring_edges(np.asarray(node.faces, dtype=bool))
        # Alpha marks where the node holds geometry (hits and the skirt the mesh draws), or holds no
        # data (a skipped face): everywhere else the node saw nothing, and the background pass may
        # claim the pixel.
        known = node.hit | skirt_samples(node) | ~np.asarray(node.faces)[:, None, None]
        self.has_background = bool((~known).any())
        rgba = np.concatenate([node.color, known[..., None].astype(np.float32)], axis=-1)
        # A face's triangles sample only their own face (`_FRAGMENT_SHADER`): its border texels hold
        # the copy of the lowest-index face that holds data, as the shared vertices do.
        canon = canonical_index(s, np.asarray(node.faces, dtype=bool)).reshape(-1)
        rgba = rgba.reshape(-1, 4)[canon].reshape(rgba.shape)
        self._texture = ctx.texture_array((s, s, 6), 4, np.ascontiguousarray(rgba).tobytes(), dtype="f4")
        self._texture.build_mipmaps()
        self._texture.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        self._texture.repeat_x = False
        self._texture.repeat_y = False
        # Planar depth of the hits, for the background pass's march behind silhouettes (-1 elsewhere).
        z = np.where(node.hit & np.asarray(node.faces)[:, None, None], node.depth, -1.0).astype(np.float32)
        self._depths = ctx.texture_array((s, s, 6), 1, np.ascontiguousarray(z).tobytes(), dtype="f4")
        self._depths.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._depths.repeat_x = False
        self._depths.repeat_y = False
        return rgba.nbytes, z.nbytes

    def near_far(self, camera: Camera) -> tuple[float, float] | None:
        """Near and far planes for ``camera`` from the mesh bounds; None when none of it can be in view.

        Both come from every face's bounds (not just the visible ones), so culling cannot change
        the depth mapping and the images with and without culling are identical.
        """
        if not self._has_face.any():
            return None
        eye = np.asarray(camera.eye) - self.center
        f = np.asarray(camera.forward, dtype=np.float64)
        f = f / float(np.linalg.norm(f))  # the camera's unit forward (`Camera.basis`), without its other axes
        far = float(np.max((self._box_corners - eye) @ f))
        if not far > 0:
            return None
        far *= 1.0 + tol.far_margin_rel  # float rounding must not clip the farthest vertex
        gap = np.maximum(self._box_lo - eye, 0) + np.maximum(eye - self._box_hi, 0)
        tx, ty = camera.tan_half
        # A point at distance d inside the frustum has view depth >= d * cos(half-diagonal angle).
        near = 0.5 * math.sqrt(float(np.min((gap * gap).sum(axis=1)))) / math.sqrt(1.0 + tx * tx + ty * ty)
        near = max(near, NEAR_FLOOR * far)
        # Every point in the frustum lies deeper than 2 * near: with far below that, the mesh is
        # all beside the frustum, and near > far would raise (tests/ibr/test_degenerate_input.py).
        return (near, far) if 2.0 * near < far else None

    def draw_ranges(self, faces: np.ndarray) -> tuple[list[tuple[int, int, bool, bool, int]], int]:
        """(first triangle, count, tear, skirt, face) ranges to draw for the faces flagged in
        ``faces``, one per kind and face (the face is a uniform of the draw call), and the number of
        faces that have something to draw.

        Tear triangles are always drawn: only their gap fragments depend on ``fill_gaps``.
        """
        drawn = np.asarray(faces, dtype=bool).tolist()
        return [r for r in self._ranges if drawn[r[4]]], int(np.count_nonzero(faces & self._has_face))

    def vertex_array(self, program: moderngl.Program, position: str) -> moderngl.VertexArray:
        """A vertex array of ``program`` over this node's own vertex and index buffers, with the
        positions (centre-relative) in its attribute ``position`` (for measurements: `harness.measure.raster_floor`)."""
        return self.ctx.vertex_array(program, [(self._vbo, "3f 12x", position)], self._ibo, index_element_size=4)

    def check_live(self) -> None:
        """Raise ValueError if this node was released (its GPU objects are gone)."""
        if self._released:
            raise ValueError("this GpuNode was released; upload the node again with GpuNode(ctx, mesh, node)")

    def release(self) -> None:
        """Free the node's GPU buffers and texture (idempotent)."""
        if self._released:
            return
        for obj in (self._vao, self._vao_tear, self._vbo, self._ibo, self._texture, self._depths):
            obj.release()
        self._released = True

    def __enter__(self) -> "GpuNode":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def draw(gpu_node: GpuNode, camera: Camera, planes: tuple[float, float] | None, targets: Targets, *,
         fill_gaps: bool = False, cull: bool = True) -> tuple[int, int]:
    """Draw ``gpu_node`` into ``targets``, cleared beforehand (`Targets.clear`).

    First the triangles, then the background (directions where the node saw nothing) where they
    left the depth buffer clear.
    ``planes`` are the near and far planes (`GpuNode.near_far`, or planes holding several
    nodes; None when no geometry is in front of the eye).
    Returns (faces drawn, triangles drawn).
    """
    gpu_node.check_live()
    targets.framebuffer.use()
    gpu_node.ctx.enable_only(moderngl.DEPTH_TEST)
    gpu_node._texture.use(0)
    faces = gpu_node._has_face.copy()
    if cull:
        faces &= visible_faces(gpu_node.center, gpu_node.face_depth_max, camera)
    ranges, faces_drawn = gpu_node.draw_ranges(faces) if planes is not None else ([], 0)
    if ranges:
        _draw_triangles(gpu_node, camera, planes, ranges, fill_gaps=fill_gaps)
    if gpu_node.has_background:
        _draw_background(gpu_node, camera, fill_gaps=fill_gaps)
    return (faces_drawn, int(sum(r[1] for r in ranges))) if ranges else (0, 0)


def _draw_background(gpu_node: GpuNode, camera: Camera, *, fill_gaps: bool = False) -> None:
    """The background part of `draw`: one full-screen pass, kept where no triangle was. With
    ``fill_gaps`` it also fills the gaps behind silhouettes against the sky (coverage tear)."""
    pipe = gpu_node._pipe
    bg = pipe.background
    gpu_node._depths.use(1)
    bg["eye_rel"].value = tuple(float(x) for x in np.asarray(camera.eye, dtype=np.float64) - gpu_node.center)
    bg["fill"].value = bool(fill_gaps)
    r, u, f = camera.basis()
    for name, v in (("cam_right", r), ("cam_up", u), ("cam_forward", f)):
        bg[name].value = tuple(float(x) for x in v)
    bg["tan_half"].value = camera.tan_half
    bg["viewport"].value = (float(camera.width), float(camera.height))
    bg["size"].value = float(gpu_node.size)
    bg["node_id"].value = float(gpu_node.node_id)
    bg["present"].value = gpu_node.present
    # After the triangles, at depth 1 with a <= test: only where no triangle was kept (a
    # background fragment costs five texture lookups; early depth tests skip it elsewhere).
    gpu_node.ctx.depth_func = "<="
    pipe.background_vao.render(moderngl.TRIANGLES, vertices=3)


def _draw_triangles(gpu_node: GpuNode, camera: Camera, planes: tuple[float, float], ranges, *,
                    fill_gaps: bool) -> None:
    """The triangle part of `draw`: uniforms, then one call per (first, count, tear, skirt, face) range."""
    near, far = planes
    pipe, ctx = gpu_node._pipe, gpu_node.ctx
    mv = camera.view_matrix(gpu_node.center).T.astype(np.float32).tobytes()  # float64, centre-relative, cast once
    proj = camera.projection_matrix(near, far).T.astype(np.float32).tobytes()
    tears = any(r[2] for r in ranges)
    for prog in (pipe.program, pipe.tear_program) if tears else (pipe.program,):
        prog["model_view"].write(mv)
        prog["projection"].write(proj)
        prog["size"].value = float(gpu_node.size)
        prog["node_id"].value = float(gpu_node.node_id)
        prog["inv_near"].value = 1.0 / near
        prog["inv_log_range"].value = 1.0 / math.log(far / near)
        if "fill" in prog:  # the real-triangle program has no gaps, and the compiler drops it there
            prog["fill"].value = bool(fill_gaps)
    eye_rel = np.asarray(camera.eye, dtype=np.float64) - gpu_node.center
    ctx.depth_func = "<"
    for first, count, tear, skirt, face in ranges:
        prog = pipe.tear_program if tear else pipe.program
        prog["skirt"].value = skirt
        prog["face"].value = face
        prog["defer"].value = gpu_node._defer_edges[face]
        if tear:  # the eye in the face's frame (right, down, axis), as the vertex shader puts positions
            prog["eye_face"].value = (float(eye_rel @ RIGHT[face]), float(-(eye_rel @ UP[face])),
                                      float(eye_rel @ AXIS[face]))
        (gpu_node._vao_tear if tear else gpu_node._vao).render(moderngl.TRIANGLES, vertices=3 * count,
                                                               first=3 * first)


def coverage_codes(alpha: np.ndarray) -> np.ndarray:
    """The coverage codes (``COVERAGE_*``) of a colour target's alpha channel, uint8."""
    # Codes and marks are exact small floats (c or c + 0.25): truncation rounds the skirt mark away.
    return alpha.astype(np.uint8)


def _read_view(targets: Targets, node_id: int, faces_drawn: int, triangles_drawn: int, t0: float) -> NodeView:
    """A `NodeView` of drawn ``targets`` (``t0``: when `render` began). GL picks the channels: it
    converts them far faster than numpy copies strided ones (`benchmarks/reproject_bench.py` times the readback)."""
    fbo = targets.framebuffer
    coverage = coverage_codes(readback(fbo, attachment=0, out=targets._rgba)[..., 3])
    color = np.ascontiguousarray(readback(fbo, attachment=0, components=3, out=targets._rgb))
    data = readback(fbo, attachment=1, components=3, out=targets._rgb)
    empty = coverage == COVERAGE_NONE
    depth = np.ascontiguousarray(data[..., 0])
    depth[empty | (coverage == COVERAGE_BACKGROUND)] = np.inf
    ids = np.full(coverage.shape, node_id, dtype=np.int32)
    ids[empty] = -1
    return NodeView(color=color, depth=depth, coverage=coverage, quality=np.ascontiguousarray(data[..., 1]),
                    stretch=np.ascontiguousarray(data[..., 2]), node_id=ids, faces_drawn=faces_drawn,
                    triangles_drawn=triangles_drawn, seconds=time.perf_counter() - t0)


def render(gpu_node: GpuNode, camera: Camera, *, fill_gaps: bool = False, cull: bool = True) -> NodeView:
    """Draw ``gpu_node`` as seen by ``camera``.

    Parameters
    ----------
    gpu_node : GpuNode
        The uploaded node.
    camera : Camera
        The view; its resolution sets the output size.
    fill_gaps : bool
        Draw tear triangles with their vertex colours interpolated (paper Fig. 14b, coverage 2);
        False leaves the gaps open.
    cull : bool
        Draw only the faces `ibr.cull.visible_faces` keeps (paper section 5); the image is the same.

    Returns
    -------
    NodeView
    """
    gpu_node.check_live()
    t0 = time.perf_counter()
    targets = gpu_node._pipe.targets(camera.width, camera.height)
    targets.clear()
    faces_drawn, tris = draw(gpu_node, camera, gpu_node.near_far(camera), targets, fill_gaps=fill_gaps, cull=cull)
    return _read_view(targets, gpu_node.node_id, faces_drawn, tris, t0)
