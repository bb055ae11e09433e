"""Degenerate node input, generated: read_node rejects it with a ValueError or returns a node that
is finite where it is hit, and that node triangulates and renders to finite colour."""
from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ibr.camera import Camera
from ibr.cubemap import face_directions
from ibr.merge import STRATEGIES, Synthesizer
from ibr.node import Node, mask_invalid_depth, read_node, write_node
from ibr.triangulation import triangulate

S = 6  # face size: every sample is a few pixels of the view, and each example takes milliseconds
BAD = [np.nan, np.inf, -np.inf, 0.0, -0.0, -1.0, -1e-30]
CAMERAS = [Camera((0.1, -0.05, 0.08), f, (0.0, 1.0, 0.0), 80.0, 16, 12)
           for f in ((1.0, 0.2, 0.1), (-0.3, 0.1, -1.0))]
_SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _valid_node() -> Node:
    """A closed room 1-3 units away (planar depth from the face directions), patterned colour."""
    d = face_directions(S)
    depth = (1.5 + 0.5 * np.sin(3 * d[..., 0]) * np.cos(2 * d[..., 1])).astype(np.float32)
    color = (0.5 + 0.4 * np.sin(d * np.array([2.0, 3.0, 5.0]))).astype(np.float32)
    normal = -d / np.linalg.norm(d, axis=-1, keepdims=True)
    return Node(np.array([0.3, -0.2, 0.1]), color, depth, np.ones((6, S, S), bool), normal.astype(np.float32))


def assert_usable(node: Node, gl_ctx) -> None:
    """Finite where hit, and every strategy draws it to finite colour (or triangulation refuses it)."""
    h = node.hit
    assert np.all(np.isfinite(node.depth[h])) and np.all(node.depth[h] > 0)
    assert np.all(np.isfinite(node.color[np.asarray(node.faces)]))
    try:
        mesh = triangulate(node, method="bottomup", max_error=0.5)
    except ValueError as e:
        assert str(e)  # e.g. a file whose corrupted header says 1-pixel faces
        return
    assert np.all(np.isfinite(mesh.vertices)) and np.all(np.isfinite(mesh.colors))
    cams = [Camera(tuple(np.asarray(c.eye) + node.center), c.forward, c.up, c.fov, c.width, c.height)
            for c in CAMERAS]
    with Synthesizer(gl_ctx, [node], [mesh]) as syn:
        for cam in cams:
            for s in STRATEGIES:
                v = syn.render(cam, s)
                assert np.all(np.isfinite(v.color)), s
                assert np.all(np.isfinite(v.contributions)), s


@st.composite
def depth_arrays(draw):
    """Valid depth with NaN, inf, zero and negative values mixed in at random samples."""
    base = _valid_node().depth.copy()
    n = draw(st.integers(1, base.size // 3))
    idx = draw(st.lists(st.integers(0, base.size - 1), min_size=n, max_size=n))
    vals = draw(st.lists(st.sampled_from(BAD), min_size=n, max_size=n))
    flat = base.reshape(-1)
    flat[idx] = vals
    return base


@_SETTINGS
@given(depth=depth_arrays(), hit_p=st.floats(0.3, 1.0), seed=st.integers(0, 2**16))
def test_invalid_depth_is_rejected_or_masked(gl_ctx, depth, hit_p, seed):
    good = _valid_node()
    hit = np.random.default_rng(seed).random(depth.shape) < hit_p
    bad = hit & ~(np.isfinite(depth) & (depth > 0))
    try:
        Node(good.center, good.color, depth, hit, good.normal)
        assert not bad.any(), "a node with invalid hit depth was accepted"
    except ValueError as e:
        assert bad.any()
        assert "depth" in str(e) and "mask_invalid_depth" in str(e)  # names the problem and the fix
    d, h, n = mask_invalid_depth(depth, hit)
    assert n == int(bad.sum())
    assert_usable(Node(good.center, good.color, d, h, good.normal), gl_ctx)


@pytest.fixture(scope="module")
def valid_file(tmp_path_factory) -> bytes:
    p = tmp_path_factory.mktemp("degenerate") / "node.exr"
    write_node(p, _valid_node())
    return p.read_bytes()


def _read(data: bytes, *, mask_invalid: bool):
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "node.exr"
        p.write_bytes(data)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                return read_node(p, mask_invalid=mask_invalid)
            except ValueError as e:
                msg = str(e)
                assert str(p) in msg and len(msg) > len(str(p)) + 20, msg  # names the file and the trouble
                return None


@_SETTINGS
@given(edits=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(0, 255)), min_size=1, max_size=8),
       keep=st.one_of(st.none(), st.floats(0, 1)), mask=st.booleans())
def test_corrupted_files_are_rejected_or_usable(gl_ctx, valid_file, edits, keep, mask):
    data = bytearray(valid_file)
    for where, byte in edits:
        data[int(where * len(data))] = byte
    if keep is not None:
        data = data[: int(keep * len(data))]
    node = _read(bytes(data), mask_invalid=mask)
    if node is not None:
        assert_usable(node, gl_ctx)


@_SETTINGS
@given(value=st.sampled_from(BAD), where=st.sampled_from(["Z", "R", "N.X"]), frac=st.floats(0.01, 0.5),
       seed=st.integers(0, 2**16))
def test_invalid_values_in_a_file_are_rejected_unless_masked(gl_ctx, value, where, frac, seed):
    import OpenEXR

    from ibr.node import node_channels

    node = _valid_node()
    ch = node_channels(node)
    rng = np.random.default_rng(seed)
    key = "RGB" if where == "R" else where
    target = ch[key][..., 0] if key == "RGB" else ch[key]
    target[rng.random(target.shape) < frac] = value
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "envmap": OpenEXR.ENVMAP_CUBE,
              "ibr_center": node.center, "ibr_format": 1, "ibr_faces": "111111"}
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "node.exr"
        OpenEXR.File(header, ch).write(str(p))
        strict = _read(p.read_bytes(), mask_invalid=False)
        masked = _read(p.read_bytes(), mask_invalid=True)
    changed = not np.array_equal(target, node_channels(node)[key][..., 0] if key == "RGB" else
                                 node_channels(node)[key], equal_nan=False)
    if where in ("Z", "R") and changed and not (where == "Z" and value > 0):
        assert strict is None, f"invalid {where} accepted without mask_invalid"
    assert masked is not None, f"mask_invalid must repair invalid {where}"
    assert_usable(masked, gl_ctx)


def test_geometry_beside_the_frustum_draws_nothing_and_does_not_raise(gl_ctx):
    """A patch straight above the eye of a camera looking ahead: near > far came out (found above)."""
    from ibr.reproject import GpuNode, render

    good = _valid_node()
    hit = np.zeros((6, S, S), bool)
    hit[2, 2:4, 2:4] = True  # the +Y face's middle: 1.5 above the centre, within 0.3 of it sideways
    node = Node(good.center, good.color, good.depth, hit, good.normal)
    mesh = triangulate(node, method="grid")
    assert mesh.num_triangles > 0
    cam = Camera(tuple(node.center), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0), 40.0, 16, 12)
    with GpuNode(gl_ctx, mesh, node) as g:
        assert g.near_far(cam) is None
        view = render(g, cam)
    assert view.triangles_drawn == 0 and np.all(np.isfinite(view.color))
