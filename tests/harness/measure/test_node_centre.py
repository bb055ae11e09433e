"""`harness.measure.node_centre`: the plain lookup's conventions against the node's own faces and ibr's reprojection,
and the ``--quick`` measurement's document."""
from __future__ import annotations

import json

import numpy as np
import pytest

from harness.errors import UserError
from harness.measure.node_centre import (QUICK_FRAMES, QUICK_SIZES, SUPERSAMPLES, _main, cube_lookup,
                                         lookup_supersampled)
from harness.render.cache import Cache
from harness.render.meshes import cached_triangulate
from harness.render.mitsuba import render_node
from harness.scene.spec import load_scene, with_settings
from harness.score import metrics
from ibr.camera import Camera
from ibr.cubemap import face_camera
from ibr.merge import Synthesizer
from ibr.node import Node
from ibr.options import MergeOptions

SIZE = QUICK_SIZES[0]
"""The face size of the convention checks: ``--quick``'s smallest, so the session's cache holds it once."""


@pytest.fixture(scope="module")
def quick_node(mitsuba_variant, render_cache):
    """Stonehenge's node 0 at ``--quick``'s settings, all six faces."""
    spec = with_settings(load_scene("stonehenge"), spp=4)
    return spec, render_node(spec, 0, size=SIZE, variant=mitsuba_variant, cache=Cache(render_cache))


def test_lookup_at_a_face_camera_reads_back_the_face(quick_node, render_cache, gl_ctx):
    """From the node centre, a face's own camera puts every pixel centre on one of the face's samples: the lookup
    returns the stored colours, and so does ibr's reprojection of the node (its stated exactness case), so the two
    agree on the whole face, edges included (both give a cube edge to the lowest-index face's copy)."""
    spec, node = quick_node
    mesh = cached_triangulate(node, method="bottomup", max_error=0.5, cache=Cache(render_cache))
    with Synthesizer(gl_ctx, [node], [mesh], options=MergeOptions()) as syn:
        for f in range(6):
            cam = face_camera(node.center, f, SIZE)
            lk = cube_lookup(node, cam)
            # Off the border rows and columns no other face owns a sample: the bilinear weights are 0 and 1 up to
            # float64 rounding of the sample position (~1e-15), so the colours come back to float32 rounding.
            np.testing.assert_allclose(lk[1:-1, 1:-1], node.color[f, 1:-1, 1:-1], rtol=1e-6, atol=1e-7)
            view = syn.render_frame(cam, ("mesh_layering",), nearest="mesh_layering").nearest
            # The GPU reads the same texels at their centres in float32 (measured max 6e-6 on llvmpipe, over
            # colours up to ~1): a half-sample slip or a mirrored face would differ by the image's own contrast.
            np.testing.assert_allclose(view.color, lk, atol=1e-4)


def test_lookup_matches_the_reprojection_of_a_magnified_node(quick_node, render_cache, gl_ctx):
    """At a node-centre frame whose view is finer than the faces (no mip levels in the synthesis), the reprojection
    is the same bilinear read of the same texels away from silhouettes: an arbitrary view direction, not a face's."""
    spec, node = quick_node
    cam = spec.path("short").camera(0)  # eye at node 0, 1.76x finer than 64 px faces
    mesh = cached_triangulate(node, method="bottomup", max_error=0.5, cache=Cache(render_cache))
    with Synthesizer(gl_ctx, [node], [mesh], options=MergeOptions()) as syn:
        view = syn.render_frame(cam, ("mesh_layering",), nearest="mesh_layering").nearest
    d = np.abs(metrics.display_floats(cube_lookup(node, cam)) - metrics.display_floats(view.color)).max(axis=-1)
    # Measured: the median pixel is identical and 2.1% differ by > 0.01 (silhouettes: the skirt and the sky pass,
    # which never mixes a hit into the sky). Half a pixel of offset in either convention moves every textured
    # pixel by its local gradient: far more than 5% of the image past 0.01.
    assert np.median(d) < 1e-3
    assert np.mean(d > 0.01) < 0.05


def test_supersampled_lookup_is_the_box_mean_of_the_finer_lookup(quick_node):
    _, node = quick_node
    cam = Camera.look_at(node.center, node.center + np.array([0.3, -0.2, -1.0]), fov=70.0, width=8, height=6)
    fine = cube_lookup(node, cam.supersampled(2))
    np.testing.assert_allclose(lookup_supersampled(node, cam, 2),
                               fine.reshape(6, 2, 8, 2, 3).mean(axis=(1, 3)), rtol=1e-6, atol=1e-7)


def test_lookup_refuses_a_face_the_node_lacks(quick_node):
    _, node = quick_node
    only_px = Node(node.center, node.color, node.depth, node.hit, node.normal, (True,) + (False,) * 5, node.meta)
    cam = face_camera(node.center, 5, SIZE)  # looks along -Z
    with pytest.raises(UserError, match="-Z"):
        cube_lookup(only_px, cam)


def test_quick_measurement(tmp_path, render_cache, mitsuba_variant, gl_ctx, capsys):
    out = tmp_path / "nc"
    assert _main(["stonehenge", "--quick", "--out", str(out), "--cache-dir", str(render_cache),
                  "--variant", mitsuba_variant, "-q"]) == 0
    doc = json.loads((out / "node_centre.json").read_text())
    assert "| frame |" in (out / "node_centre.md").read_text()
    assert (doc["scene"], doc["path"]) == ("stonehenge", "short")
    assert doc["settings"]["sizes"] == list(QUICK_SIZES) and doc["settings"]["supersamples"] == list(SUPERSAMPLES)
    assert {"cpu", "cores", "gl_renderer", "variant"} <= set(doc["machine"])
    assert doc["timing"]["wall_s"] > 0 and doc["timing"]["cpu_s"] > 0
    frames = {r["frame"]: r for r in doc["frames"]}
    assert sorted(frames) == sorted(QUICK_FRAMES)
    # The short path starts at node 0's centre; its last frame is 0.6 m along +X from it.
    assert frames[0]["node"] == 0 and frames[0]["distance"] == 0.0 and frames[0]["at_node_centre"]
    assert frames[5]["node"] == 0 and frames[5]["distance"] == pytest.approx(0.6) and not frames[5]["at_node_centre"]
    assert doc["criteria"]["frames"] == [0] and doc["criteria"]["skipped_frames"][0]["frame"] == 5
    for judged in ("node_alone", "best"):
        (v,) = doc["criteria"][judged]["frames"]
        assert isinstance(v["margin_k1_every_size"], bool) and isinstance(v["within_noise_at_largest_k4"], bool)
        assert isinstance(doc["criteria"][judged]["met"], bool)
    for r in doc["frames"]:
        assert r["noise"]["psnr"] is not None and r["noise"]["seeds"] == [0, 1]
        assert [row["size"] for row in r["sizes"]] == list(QUICK_SIZES)
        for row in r["sizes"]:
            for K in map(str, SUPERSAMPLES):
                syn = row["synthesis"][K]
                assert set(syn["strategies"]) == set(doc["settings"]["strategies"])
                assert syn["best"]["psnr"] == max(s["psnr"] for s in syn["strategies"].values())
                assert row["margin_db"][K] == pytest.approx(syn["node_alone"]["psnr"] - row["lookup"]["1"]["psnr"])
                for scores in (row["lookup"][K], syn["node_alone"]):
                    assert 0 < scores["psnr"] < 80 and -1 <= scores["ssim"] <= 1 and 0 <= scores["flip"] <= 1
            budget = row["error_budget"]["lookup"]
            assert sum(p["pixels"] for p in budget.values()) == pytest.approx(1.0)
            assert sum(p["error_share"] for p in budget.values()) == pytest.approx(1.0)
    for row in frames[0]["sizes"]:
        # At the node centre both read the same node: the synthesis's texels are the lookup's in the interior, its
        # mip levels and skirts only filter more (measured +0.26 to +0.43 dB at 64 and 128 px). 0.1 dB below is
        # room for the GPU's float32 sampling; a broken pairing (another node, a slipped lookup) costs whole dB.
        for K in map(str, SUPERSAMPLES):
            assert row["margin_db"][K] >= -0.1, (row["size"], K, row["margin_db"])
    for row in frames[5]["sizes"]:
        # 0.6 m off the centre the lookup ignores all parallax (measured 9 dB against the synthesis's 18-20 dB).
        assert row["margin_db"]["1"] > 3.0
