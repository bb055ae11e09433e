"""What every shader shares, light to import (no GL context, no numpy): the coverage codes that shaders write
and read (`COVERAGE_GLSL`, never literals), exact GLSL constants, and the full-screen vertex shader.

Every shader is GLSL 3.30 core (``#version 330 core``), what `ibr.gl.get_context` asks the driver for: macOS
offers no more than OpenGL 4.1 core and Mesa's softpipe 3.3 core. So no shader may use what 3.3 lacks, such as a
sampler array indexed by a loop variable, ``layout(binding=)``, storage buffers or image load/store."""
from __future__ import annotations

COVERAGE_NONE, COVERAGE_REAL, COVERAGE_TEAR, COVERAGE_BACKGROUND = 0, 1, 2, 3
"""Coverage codes: nothing drawn, a real (textured) triangle, a tear triangle's gap fill, and
background: the node saw nothing in this direction (geometry at infinity or none at all)."""

COVERAGE_SKIRT_MARK = 0.25
"""Added to `COVERAGE_REAL` in a node's float target where a skirt triangle (``Mesh.skirt``) drew: still
real coverage (within half a unit of the code, and rounded away in `NodeView.coverage`), but merging
lets a nearer node's background outrank it. Added to `COVERAGE_TEAR` where the background pass fills
the gap behind a silhouette against the sky with that sky: merging counts it as that node's sky."""


def glsl_constants(**values: float) -> str:
    """GLSL ``const float`` declarations of ``values``, exact (``repr`` of each float)."""
    return "".join(f"const float {name} = {float(v)!r};\n" for name, v in values.items())


COVERAGE_GLSL = glsl_constants(
    COVERAGE_NONE=COVERAGE_NONE, COVERAGE_REAL=COVERAGE_REAL, COVERAGE_TEAR=COVERAGE_TEAR,
    COVERAGE_BACKGROUND=COVERAGE_BACKGROUND, COVERAGE_SKIRT_MARK=COVERAGE_SKIRT_MARK) + """\
// A code travels as an exact small whole number in a float target: half a unit tells codes apart.
bool coverage_is(float a, float code) { return abs(a - code) < 0.5; }
// Real coverage drawn by a skirt triangle (the mark is exact in float32).
bool coverage_skirt(float a) { return coverage_is(a, COVERAGE_REAL) && a > COVERAGE_REAL; }
// A gap fill with the sky behind a silhouette against the sky (the background pass; same mark).
bool coverage_sky_fill(float a) { return coverage_is(a, COVERAGE_TEAR) && a > COVERAGE_TEAR; }
"""
"""GLSL that declares the coverage codes, ``coverage_is(a, code)`` and ``coverage_skirt(a)``, for the
shaders that write or read them."""

FULLSCREEN_VERTEX_SHADER = """
#version 330 core
void main() {
    vec2 p = vec2((gl_VertexID << 1) & 2, gl_VertexID & 2);
    gl_Position = vec4(p * 2.0 - 1.0, 1.0, 1.0);  // depth 1: the far end, behind every triangle
}
"""
"""One triangle over the whole viewport at depth 1 (draw 3 vertices from an empty vertex array)."""
