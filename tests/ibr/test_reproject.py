"""Single-node reprojection on real llvmpipe rasterization, against analytic truth."""
from __future__ import annotations

import numpy as np
import pytest

from ibr.analytic import CUBIC_HI, CUBIC_LO, CUBIC_SPHERE_C, CUBIC_SPHERE_R, cubic_room_node
from ibr.camera import Camera
from ibr.cubemap import AXIS, face_camera, face_directions
from ibr.mesh import Mesh, MeshStats
from ibr.node import Node
from ibr.reproject import GpuNode, render, upload_count
from ibr.glsl import COVERAGE_NONE, COVERAGE_REAL, COVERAGE_TEAR
from tests.images import dump_images


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


def _triangulate(node: Node, method: str) -> Mesh:
    from ibr.triangulation import triangulate

    return triangulate(node, method=method, max_error=0.5)


@pytest.fixture(scope="module")
def room():
    node = cubic_room_node(32)
    return node, _triangulate(node, "grid")


@pytest.mark.parametrize("method", ["grid", "bottomup", "topdown"])
def test_node_centre_reproduces_every_face(gl_ctx, method):
    s = 32
    node = cubic_room_node(s)
    mesh = _triangulate(node, method)
    with GpuNode(gl_ctx, mesh, node) as g:
        for k in range(6):
            cam = face_camera(node.center, k, s)
            # Tear triangles join samples that are pixel centres here, so their vertex-colour fill
            # is exact too; without it a silhouette pixel whose owning triangle is a tear stays open.
            view = render(g, cam, fill_gaps=True)
            p = psnr(view.color, node.color[k])
            if p < 60.0 or np.any(view.coverage == COVERAGE_NONE):
                dump_images(f"centre_{method}_face{k}", got=view.color, want=node.color[k],
                            coverage=view.coverage.astype(np.float32))
            assert np.all(view.coverage != COVERAGE_NONE), f"face {k}: {np.sum(view.coverage == 0)} holes"
            assert p >= 60.0, f"face {k}: PSNR {p:.1f} dB"
            if method == "grid":  # the simplifying methods move depth within their pixel error bound
                # Face k's camera measures planar depth along the face axis from the centre, as the
                # node does; float32 eye-space interpolation: 1e-5 relative.
                np.testing.assert_allclose(view.depth, node.depth[k], rtol=1e-5)
            real = render(g, cam, fill_gaps=False)
            covered = real.coverage == COVERAGE_REAL
            # At s = 32 the triangulator also flags steep (not discontinuous) wall bands as tears.
            assert covered.mean() > 0.5
            assert psnr(real.color[covered], node.color[k][covered]) >= 60.0


def _plane_node(s: int):
    """+Z face only: the oblique plane z = 1 + 0.5 x + 0.25 y (centre-relative) with a smooth checker,
    and a COARSE mesh of it (8 triangles on a 3x3 vertex grid): the mesh is the plane exactly."""
    n = np.array([-0.5, -0.25, 1.0])

    def pattern(p):
        # Smooth checkerboard in plane coordinates (x, y): band-limited so the cube samples hold it.
        return (0.5 + 0.45 * np.sin(np.pi * p[..., 0] / 0.5)[..., None] * np.sin(np.pi * p[..., 1] / 0.5)[..., None]
                * np.array([1.0, 0.8, 0.6])).astype(np.float32)

    def hit(d):
        return d * (1.0 / (d @ n))[..., None]

    d = face_directions(s)
    depth = np.full((6, s, s), np.inf, np.float32)
    points = hit(d[4])
    depth[4] = points[..., 2]
    color = np.zeros((6, s, s, 3), np.float32)
    color[4] = pattern(points)
    normal = np.zeros((6, s, s, 3), np.float32)
    normal[4] = n / np.linalg.norm(n)
    present = np.zeros(6, bool)
    present[4] = True
    node = Node(np.zeros(3), color, depth, depth < np.inf, normal, faces=tuple(present))
    g = np.array([-1.0, 0.0, 1.0])
    uu, vv = np.meshgrid(g, g)
    dirs = np.stack([-uu, -vv, np.ones_like(uu)], -1).reshape(-1, 3)  # +Z face: (-u, -v, 1)
    verts = hit(dirs)
    quads = [(r * 3 + c, r * 3 + c + 1, r * 3 + c + 4, r * 3 + c + 3) for r in range(2) for c in range(2)]
    tris = np.array([t for a, b, c, e in quads for t in ((a, b, c), (a, c, e))], np.int32)
    mesh = Mesh(center=np.zeros(3), vertices=verts.astype(np.float32), colors=pattern(verts), triangles=tris,
                face_offsets=np.array([0, 0, 0, 0, 0, len(tris), len(tris)]), tear=np.zeros(len(tris), bool),
                quality=np.ones(len(tris), np.float32), face_depth_max=np.array([0, 0, 0, 0, verts[:, 2].max(), 0]),
                stats=MeshStats("hand", 0.0, "px", 0.0, 0.0, len(tris), 0, 0.0))
    return node, mesh, n, pattern


def test_oblique_plane_texturing_is_projectively_exact(gl_ctx):
    node, mesh, n, pattern = _plane_node(64)
    cam = Camera.look_at((0.35, -0.25, -0.3), (0.1, 0.0, 1.5), (0, 1, 0), fov=60.0, width=96, height=96)
    with GpuNode(gl_ctx, mesh, node) as g:
        view = render(g, cam)
    d = cam.pixel_directions()
    eye = np.asarray(cam.eye)
    t = (1.0 - eye @ n) / (d @ n)  # ray-plane intersection per pixel centre
    truth_points = eye + t[..., None] * d
    truth = pattern(truth_points)
    covered = view.coverage == COVERAGE_REAL
    p = psnr(view.color[covered], truth[covered])
    if p < 40.0 or covered.mean() < 0.95:
        dump_images("oblique_plane", got=view.color, want=truth, coverage=covered.astype(np.float32))
    assert covered.mean() > 0.95  # the camera sees the plane only inside the node's +Z pyramid
    # Interpolating 2D texture coordinates across these big triangles misplaces the checks by whole
    # periods (the paper's Fig. 10a); exact projection leaves only the linear filter's error.
    assert p > 40.0, f"PSNR {p:.1f} dB"
    # View depth along the camera's forward axis, analytic: t (pixel_directions has forward component 1).
    np.testing.assert_allclose(view.depth[covered], t[covered], rtol=1e-5)
    # Static quality |N.V| at each pixel's plane point, V from the node centre (the origin);
    # float32 screen-space derivatives of the position: 1e-4.
    quality = np.abs(truth_points @ n) / (np.linalg.norm(truth_points, axis=-1) * np.linalg.norm(n))
    np.testing.assert_allclose(view.quality[covered], quality[covered], atol=1e-4)


_NAIVE_VS = """
#version 330
uniform mat4 mvp;
uniform float size;
in vec3 in_pos;
out vec2 v_st;
void main() {
    // The vertex's 2D texture coordinate on the +Z face, (-x/z, -y/z) -> texel space, interpolated
    // by the rasterizer with its usual perspective correction: the paper's double perspective.
    vec2 uv = vec2(-in_pos.x, -in_pos.y) / in_pos.z;
    v_st = ((uv + 1.0) * 0.5 * (size - 1.0) + 0.5) / size;
    gl_Position = mvp * vec4(in_pos, 1.0);
}
"""
_NAIVE_FS = """
#version 330
uniform sampler2D tex;
in vec2 v_st;
out vec4 color;
void main() { color = vec4(texture(tex, v_st).rgb, 1.0); }
"""


def test_naive_2d_texcoords_are_worse_than_projective(gl_ctx):
    """The same coarse plane through a test-only shader that interpolates 2D texcoords (Fig. 10a)."""
    from ibr.gl import readback

    node, mesh, n, pattern = _plane_node(64)
    cam = Camera.look_at((0.35, -0.25, -0.3), (0.1, 0.0, 1.5), (0, 1, 0), fov=60.0, width=96, height=96)
    d = cam.pixel_directions()
    eye = np.asarray(cam.eye)
    truth = pattern(eye + ((1.0 - eye @ n) / (d @ n))[..., None] * d)
    with GpuNode(gl_ctx, mesh, node) as g:
        exact = render(g, cam)
    prog = gl_ctx.program(vertex_shader=_NAIVE_VS, fragment_shader=_NAIVE_FS)
    vbo = gl_ctx.buffer(mesh.vertices.tobytes())
    ibo = gl_ctx.buffer(mesh.triangles.astype(np.int32).tobytes())
    vao = gl_ctx.vertex_array(prog, [(vbo, "3f", "in_pos")], ibo, index_element_size=4)
    tex = gl_ctx.texture((64, 64), 3, node.color[4].tobytes(), dtype="f4")
    target = gl_ctx.renderbuffer((96, 96), 4, dtype="f4")
    fbo = gl_ctx.framebuffer([target])
    try:
        mvp = cam.projection_matrix(0.01, 100.0) @ cam.view_matrix(mesh.center)
        prog["mvp"].write(mvp.T.astype(np.float32).tobytes())
        prog["size"].value = 64.0
        tex.filter = (gl_ctx.LINEAR, gl_ctx.LINEAR)
        tex.use(0)
        fbo.use()
        fbo.clear()
        gl_ctx.disable(gl_ctx.DEPTH_TEST)
        vao.render()
        naive = readback(fbo)
    finally:
        for obj in (vao, ibo, vbo, prog, tex, fbo, target):
            obj.release()
    both = (exact.coverage == COVERAGE_REAL) & (naive[..., 3] > 0)
    p_exact, p_naive = psnr(exact.color[both], truth[both]), psnr(naive[..., :3][both], truth[both])
    if p_naive > p_exact - 15.0:
        dump_images("naive_texcoords", exact=exact.color, naive=naive[..., :3], want=truth)
    assert both.mean() > 0.95
    assert p_naive < p_exact - 15.0, f"naive {p_naive:.1f} dB vs projective {p_exact:.1f} dB"


def _random_cameras(rng, n: int, *, spread: float, size: int = 32) -> list[Camera]:
    cams = []
    for _ in range(n):
        f = rng.normal(size=3)
        up = rng.normal(size=3)
        cams.append(Camera(tuple(rng.uniform(-spread, spread, 3)), tuple(f), tuple(up),
                           float(rng.uniform(30.0, 110.0)), size, size))
    return cams


def test_culling_never_changes_the_image(gl_ctx, room):
    node, mesh = room
    rng = np.random.default_rng(7)
    with_cull, without = [], []
    with GpuNode(gl_ctx, mesh, node) as g:
        for cam in _random_cameras(rng, 40, spread=1.2):
            for fill in (False, True):
                a = render(g, cam, cull=True, fill_gaps=fill)
                b = render(g, cam, cull=False, fill_gaps=fill)
                for name in ("color", "depth", "coverage", "quality", "stretch", "node_id"):
                    assert np.array_equal(getattr(a, name), getattr(b, name)), f"{name} differs for {cam}"
                with_cull.append(a.faces_drawn)
                without.append(b.faces_drawn)
    assert set(without) == {6}
    assert np.mean(with_cull) < 5.0, np.mean(with_cull)


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.15, -0.1, 0.12)])
@pytest.mark.parametrize("forward", [(1.0, 1.0, 1.0), (1.0, 0.0, -1.0), (-1.0, -1.0, 1.0)])
def test_no_cracks_along_cube_edges(gl_ctx, offset, forward):
    s = 64  # grazing wall bands at s = 32 would be tear triangles: keep this a pure seam test
    node = cubic_room_node(s, sphere=False)
    mesh = _triangulate(node, "grid")
    assert not mesh.tear.any()
    cam = Camera(tuple(np.asarray(offset)), forward, (0.0, 1.0, 0.0) if forward[1] == 0 else (0.0, 0.0, 1.0),
                 100.0, 64, 64)
    with GpuNode(gl_ctx, mesh, node) as g:
        view = render(g, cam)
    if np.any(view.coverage == COVERAGE_NONE):
        dump_images(f"cracks_{offset}_{forward}", color=view.color, coverage=view.coverage.astype(np.float32))
    assert np.all(view.coverage == COVERAGE_REAL), f"{np.sum(view.coverage == 0)} uncovered pixels"
    assert np.all(np.isfinite(view.depth))


def test_translation_invariance_far_from_origin(gl_ctx):
    far = np.array([1e6 + 0.3137, -2e6 + 0.771, 3e6 + 0.0551])  # not float32-representable
    near_node, far_node = cubic_room_node(32), cubic_room_node(32, center=far)
    cam = Camera((0.3, -0.2, 0.25), (1.0, -0.3, 0.6), (0.0, 1.0, 0.0), 80.0, 64, 64)
    moved = Camera(tuple(far + np.asarray(cam.eye)), cam.forward, cam.up, cam.fov, cam.width, cam.height)
    with GpuNode(gl_ctx, _triangulate(near_node, "grid"), near_node) as a, \
            GpuNode(gl_ctx, _triangulate(far_node, "grid"), far_node) as b:
        va, vb = render(a, cam, fill_gaps=True), render(b, moved, fill_gaps=True)
    p = psnr(va.color, vb.color)
    if p < 80.0:
        dump_images("translation", origin=va.color, far=vb.color)
    # float64 model-view and centre-relative vertices: exact up to float32 rounding of the matrix.
    # Rounding the centre to float32 anywhere (0.25 spacing at 3e6) would shift the image visibly.
    assert np.array_equal(va.coverage, vb.coverage)
    assert p > 80.0, f"PSNR {p:.1f} dB"
    np.testing.assert_allclose(va.depth, vb.depth, rtol=1e-6)


def test_tear_fill_closes_the_disocclusion_behind_the_sphere(gl_ctx):
    s = 64
    node = cubic_room_node(s)
    mesh = _triangulate(node, "grid")
    eye = np.array([-0.35, 0.25, -0.3])  # sideways of the centre so the wall behind the sphere shows
    cam = Camera.look_at(tuple(eye), tuple(CUBIC_SPHERE_C), (0, 1, 0), fov=70.0, width=64, height=64)
    with GpuNode(gl_ctx, mesh, node) as g:
        gaps = render(g, cam, fill_gaps=False)
        filled = render(g, cam, fill_gaps=True)
    # Analytic disocclusion: pixels whose ray from the eye hits a wall point that the segment from
    # the node centre to it passes through the sphere (the node never saw it).
    d = cam.pixel_directions()
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    safe = np.where(d == 0, 1.0, d)
    t_wall = np.min(np.where(d > 0, (CUBIC_HI - eye) / safe, np.where(d < 0, (CUBIC_LO - eye) / safe, np.inf)), -1)
    oc = eye - CUBIC_SPHERE_C
    b = np.einsum("...i,i->...", d, oc)
    disc = b * b - (oc @ oc - CUBIC_SPHERE_R ** 2)
    sees_sphere = (disc > 0) & (-b - np.sqrt(np.maximum(disc, 0)) > 0)
    wall = eye + t_wall[..., None] * d
    q = wall / np.linalg.norm(wall, axis=-1, keepdims=True)  # centre -> wall point, unit
    tc = np.einsum("...i,i->...", q, CUBIC_SPHERE_C)
    hidden = (~sees_sphere) & (tc > 0) & (tc ** 2 - (CUBIC_SPHERE_C @ CUBIC_SPHERE_C - CUBIC_SPHERE_R ** 2) > 0) \
        & (tc < np.linalg.norm(wall, axis=-1))
    if not np.any(gaps.coverage[hidden] == COVERAGE_NONE):
        dump_images("tear_fill", gaps=gaps.color, filled=filled.color, hidden=hidden.astype(np.float32))
    assert hidden.sum() > 20  # the pose really reveals some wall behind the sphere
    holes = gaps.coverage == COVERAGE_NONE
    assert holes[hidden].mean() > 0.5  # most of it is open without fill (tear-edge pixels may be drawn)
    assert np.all(filled.coverage[holes] == COVERAGE_TEAR)
    assert np.all(filled.coverage != COVERAGE_NONE)
    assert np.all(np.isfinite(filled.color)) and np.all(np.isfinite(filled.depth))
    # Where both views drew a real triangle they agree: tear triangles only add pixels.
    both = (gaps.coverage == COVERAGE_REAL) & (filled.coverage == COVERAGE_REAL)
    np.testing.assert_array_equal(gaps.color[both], filled.color[both])


def test_views_carry_node_id_quality_and_stretch(gl_ctx, room):
    node, mesh = room
    before = upload_count()
    g = GpuNode(gl_ctx, mesh, node, node_id=5)
    assert upload_count() == before + 1
    centre = render(g, face_camera(node.center, 0, 32), fill_gaps=True)
    close = render(g, Camera((2.3, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), 40.0, 32, 32))
    g.release()
    g.release()  # idempotent
    with pytest.raises(ValueError, match="released"):
        render(g, face_camera(node.center, 0, 32))
    assert np.all(centre.node_id == 5)
    assert np.all((centre.quality >= 0) & (centre.quality <= 1))
    # From the centre a face's camera samples one texel per pixel: no stretch (derivatives of
    # float32 sample coordinates: 1e-3).
    np.testing.assert_allclose(centre.stretch[1:-1, 1:-1], 1.0, atol=1e-3)
    # 0.5 from the +X wall with a 40 degree lens, each node sample covers many pixels.
    drawn = close.coverage == COVERAGE_REAL
    assert drawn.mean() > 0.9 and np.all(close.stretch[drawn] < 0.5)
    assert np.all(close.node_id[~drawn] == -1) and np.all(np.isinf(close.depth[~drawn]))


def test_each_view_owns_its_arrays(gl_ctx, room):
    """`render` reads back through memory it keeps between frames: a view must not change when the
    next one is drawn, nor share memory with it."""
    node, mesh = room
    with GpuNode(gl_ctx, mesh, node) as g:
        first = render(g, face_camera(node.center, 0, 32))
        kept = {name: getattr(first, name).copy() for name in ("color", "depth", "coverage", "quality", "stretch")}
        second = render(g, face_camera(node.center, 3, 32))
    for name, before in kept.items():
        np.testing.assert_array_equal(getattr(first, name), before, err_msg=name)
        assert not np.shares_memory(getattr(first, name), getattr(second, name)), name
        assert getattr(first, name).flags.c_contiguous and getattr(first, name).flags.writeable, name
    assert not np.array_equal(first.color, second.color)  # two different faces of the room


def test_mismatched_mesh_and_node_are_refused(gl_ctx, room):
    node, mesh = room
    with pytest.raises(ValueError, match="centre"):
        GpuNode(gl_ctx, mesh, cubic_room_node(32, center=(1.0, 0.0, 0.0)))


def _hand_mesh(quads: list[np.ndarray], faces: list[int]) -> Mesh:
    """A mesh of planar quads (4 corners each, centre-relative), two triangles each, grouped by face."""
    order = np.argsort(faces, kind="stable")
    verts = np.concatenate([quads[i] for i in order]).astype(np.float32)
    tris = np.concatenate([np.array([[0, 1, 2], [0, 2, 3]]) + 4 * j for j in range(len(quads))]).astype(np.int32)
    counts = np.bincount(np.repeat(np.asarray(faces)[order], 2), minlength=6)
    depth_max = np.array([max([np.max(np.abs(quads[i] @ AXIS[k])) for i in range(len(quads)) if faces[i] == k],
                              default=0.0) for k in range(6)])
    return Mesh(center=np.zeros(3), vertices=verts, colors=np.full(verts.shape, 0.5, np.float32), triangles=tris,
                face_offsets=np.concatenate([[0], np.cumsum(counts)]), tear=np.zeros(len(tris), bool),
                quality=np.ones(len(tris), np.float32), face_depth_max=depth_max,
                stats=MeshStats("hand", 0.0, "px", 0.0, 0.0, len(tris), 0, 0.0))


def test_depth_test_resolves_close_surfaces_with_the_eye_near_geometry(gl_ctx):
    """Log depth: two planes 1e-5 apart (relative) at 100 units resolve while geometry 1e-3 from the
    eye forces near ~ 4e-4. A hyperbolic 24-bit depth buffer resolves only ~1.5e-2 there."""
    z = 100.0
    square = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64) * 2.0 * z
    far_quad = np.column_stack([square, np.full(4, z)])
    near_quad = np.column_stack([square, np.full(4, z * (1 - 1e-5))])
    tiny = np.array([[1e-3, -1e-3, -1e-3], [1e-3, 1e-3, -1e-3], [1e-3, 1e-3, 1e-3], [1e-3, -1e-3, 1e-3]])
    # The far plane first: the near one must then pass the depth test against it.
    mesh = _hand_mesh([far_quad, near_quad, tiny], [4, 4, 0])
    s = 8
    depth = np.full((6, s, s), np.inf, np.float32)
    depth[4] = z
    node = Node(np.zeros(3), np.full((6, s, s, 3), 0.5, np.float32), depth, np.isfinite(depth),
                np.zeros((6, s, s, 3), np.float32), faces=(True, False, False, False, True, False))
    cam = Camera((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0), 60.0, 32, 32)
    with GpuNode(gl_ctx, mesh, node) as g:
        near, far = g.near_far(cam)
        assert near < 1e-3 and far > z
        view = render(g, cam)
    assert np.all(view.coverage == COVERAGE_REAL)
    # Float32 planar depth at 100 carries 8e-6 steps: the near plane is 1e-3 in front.
    np.testing.assert_allclose(view.depth, z * (1 - 1e-5), rtol=2e-6)


def test_shared_border_samples_come_from_the_lowest_index_face(gl_ctx):
    """Faces painted in different flat colours: on a cube edge every pixel shows the lower-index
    face's copy (the mesh's shared vertices hold that one too), never a float-noise mix of both."""
    s = 32
    room = cubic_room_node(s, sphere=False)
    paint = np.repeat(np.arange(6, dtype=np.float32)[:, None, None, None] / 5.0, 3, axis=-1) * np.ones((6, s, s, 3))
    node = Node(room.center, paint, room.depth, room.hit, room.normal)
    mesh = _triangulate(node, "grid")
    d = face_directions(s)
    a = np.abs(d)
    axis = np.argmax(a >= a.max(-1, keepdims=True), axis=-1)  # first axis reaching the max
    expected = 2 * axis + (np.take_along_axis(d, axis[..., None], -1)[..., 0] < 0)
    with GpuNode(gl_ctx, mesh, node) as g:
        for k in range(6):
            view = render(g, face_camera(node.center, k, s), fill_gaps=True)
            np.testing.assert_allclose(view.color[..., 0], expected[k] / 5.0, atol=1e-6, err_msg=f"face {k}")


def test_geometry_behind_the_eye_gives_an_empty_view(gl_ctx):
    node, mesh, _, _ = _plane_node(16)
    cam = Camera((0.0, 0.0, -0.5), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0), 90.0, 16, 16)
    with GpuNode(gl_ctx, mesh, node) as g:
        assert g.near_far(cam) is None
        view = render(g, cam, cull=False)
    assert view.faces_drawn == 0 and view.triangles_drawn == 0
    assert np.all(view.coverage == COVERAGE_NONE) and np.all(np.isinf(view.depth)) and np.all(view.node_id == -1)


def test_released_pipeline_is_rebuilt_on_next_use(gl_ctx, room):
    from ibr.reproject import release_pipeline

    node, mesh = room
    cam = face_camera(node.center, 4, node.size)
    with GpuNode(gl_ctx, mesh, node) as g:
        before = render(g, cam).color
    release_pipeline(gl_ctx)  # frees the shared programs and framebuffers deterministically
    with GpuNode(gl_ctx, mesh, node) as g:
        np.testing.assert_array_equal(render(g, cam).color, before)
