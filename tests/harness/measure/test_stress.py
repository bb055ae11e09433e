"""``ibr-harness stress``: the quick suite through the command line, and the pieces it stands on."""
from __future__ import annotations

import json

import numpy as np
import pytest

from harness.measure import stress
from harness.cli import main
from harness.measure.stress import InvarianceCase, RejectCase, _cast_node, _cast_view
from ibr.analytic import Box, Sphere, ray_cast
from ibr.camera import Camera
from ibr.triangulation import DEFAULT_METHOD, triangulate

CASES = ["scale_1e-3", "scale_1e3", "scale_1e4", "translate_1e5", "translate_1e6", "observer_at_centre",
         "observer_midway", "observer_on_line_beyond", "two_nodes_one_centre", "grazing_surface",
         "depth_range_1e-3_to_1e4", "binary_merge_flicker", "background_at_infinity",
         "enclosed_room_no_background", "face_1x1", "face_3x5", "output_7x3", "fov_170", "fov_1",
         "input_depth_nan", "input_depth_inf", "input_depth_zero", "input_depth_negative",
         "input_faces_of_different_sizes", "input_missing_face", "input_missing_z", "input_truncated",
         "input_random_bytes"]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory, gl_ctx, mitsuba_variant, render_cache):
    """One ``stress --quick`` run (a few seconds): exit status, printed table, output folder and the
    cases `stress.run_all` returned to the command. Its renders go to the session's cache, where the topdown
    run below finds them."""
    out = tmp_path_factory.mktemp("stress")
    import contextlib
    import io

    cases = []
    run_all = stress.run_all

    def recording(**kwargs):
        cases.extend(run_all(**kwargs))
        return cases

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), pytest.MonkeyPatch.context() as mp:
        mp.setattr(stress, "run_all", recording)
        rc = main(["stress", "--quick", "--out", str(out), "--cache-dir", str(render_cache),
                   "--variant", mitsuba_variant])
    return rc, buf.getvalue(), out, cases


@pytest.mark.slow
def test_quick_suite_passes_every_case_and_writes_its_report(quick_run):
    rc, printed, out, cases = quick_run
    doc = json.loads((out / "stress.json").read_text())
    failed = [c for c in doc["cases"] if not c["passed"]]
    assert not failed, failed
    assert rc == 0
    assert [c["name"] for c in doc["cases"]] == CASES
    assert doc["cases"] == [{"name": c.name, "passed": c.passed, "figure": c.figure} for c in cases]
    assert all(c["figure"] for c in doc["cases"])
    assert doc["quick"] is True and doc["passed"] is True and doc["method"] == DEFAULT_METHOD
    assert doc["variant"] and doc["gl_renderer"] and doc["machine"]
    md = (out / "stress.md").read_text()
    assert all(f"| {name} | pass |" in md for name in CASES)
    assert f"{len(CASES)} of {len(CASES)} stress cases passed" in printed
    assert not list(out.glob(".stress.json.*"))  # written atomically: no temporary left behind


@pytest.mark.slow
def test_scale_and_translation_figures_are_within_a_tenth_of_a_db(quick_run):
    moved = [c for c in quick_run[3] if c.name.startswith(("scale_", "translate_"))]
    assert [c.name for c in moved] == CASES[:5]
    for c in moved:
        assert isinstance(c, InvarianceCase) and c.strategy in stress.STRATEGIES
        assert c.dpsnr_db <= stress.PSNR_TOL_DB, c
        assert f"max |dPSNR| {c.dpsnr_db:.4f} dB" in c.figure


def test_moved_nodes_are_what_casting_the_moved_scene_gives():
    """The scale and translation cases move node data; that must equal rendering the moved scene."""
    scene = (Box((-1.5, -1.0, -1.2), (1.3, 1.1, 1.4)), Sphere((0.5, -0.3, 0.4), 0.35))
    s, off = 1e3, np.array([1e5, -7.1e4, 4.3e4])
    moved = (Box(np.array((-1.5, -1.0, -1.2)) * s + off, np.array((1.3, 1.1, 1.4)) * s + off),
             Sphere(np.array((0.5, -0.3, 0.4)) * s + off, 0.35 * s))
    a = _cast_node(scene, (0.1, 0.2, -0.1), 16)
    r = stress.RenderedSpheres((a,), (Camera((0.0, 0.1, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), 60.0, 8, 8),), ())
    (got,), (cam,) = stress._moved(r, scale=s, offset=off)
    want = _cast_node(moved, np.array((0.1, 0.2, -0.1)) * s + off, 16)
    np.testing.assert_allclose(got.center, want.center, rtol=1e-15)
    np.testing.assert_array_equal(got.hit, want.hit)
    # float32 depth: the moved scene's depth is s times the original's up to one rounding each.
    np.testing.assert_allclose(got.depth[got.hit], want.depth[want.hit], rtol=3e-7)
    np.testing.assert_allclose(cam.eye, np.array((0.0, 0.1, 0.0)) * s + off, rtol=1e-15)


def test_cast_gives_exact_planar_depth_and_sky():
    """The analytic caster behind most cases: walls at known distances, spheres along their axis."""
    room = (Box((-1.0, -2.0, -3.0), (4.0, 5.0, 6.0)),)
    n = _cast_node(room, (0.0, 0.0, 0.0), 9)
    # Face centres look straight down the axes: planar depth is the distance to each wall.
    np.testing.assert_allclose(n.depth[:, 4, 4], [4.0, 1.0, 5.0, 2.0, 6.0, 3.0], rtol=1e-7)
    assert n.hit.all()
    h = ray_cast((Sphere((0.0, 0.0, -5.0), 1.0),), (0.0, 0.0, 0.0), np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]))
    np.testing.assert_allclose(h.t[0], 4.0)
    np.testing.assert_allclose(h.normal[0], [0.0, 0.0, 1.0])
    assert np.isinf(h.t[1])
    color, hit = _cast_view((), Camera((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0), 40.0, 5, 4))
    assert not hit.any()
    np.testing.assert_allclose(color[2, 2], stress.sky(np.array([0.0, 0.0, -1.0])), atol=0.05)


def test_reports_show_failures():
    cases = [RejectCase(name="a_case", passed=True, message="fine"), RejectCase(name="b", passed=False, message="x | y")]
    t = stress.cases_table(cases)
    assert "a_case  pass  rejected: fine" in t and "FAIL" in t.splitlines()[1]
    md = stress.markdown({"quick": True, "method": "topdown", "variant": "v", "gl_renderer": "g", "machine": "m",
                          "cases": [stress.case_document(c) for c in cases]})
    assert "| b | **FAIL** | rejected: x \\| y |" in md and "1 of 2 cases passed" in md
    assert "Triangulation topdown," in md


@pytest.mark.slow
def test_method_triangulates_every_node_the_cases_build(tmp_path, gl_ctx, mitsuba_variant, render_cache):
    # Every mesh of the suite goes through `triangulate` (the stress module's name for it): record the methods.
    methods = []

    def recording(node, **kwargs):
        methods.append(kwargs.get("method"))
        return triangulate(node, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(stress, "triangulate", recording)
        rc = main(["stress", "--quick", "--method", "topdown", "--out", str(tmp_path),
                   "--cache-dir", str(render_cache), "--variant", mitsuba_variant])
    doc = json.loads((tmp_path / "stress.json").read_text())
    # topdown passes every case as bottomup does (the collapse method does not yet: see stress.md of
    # `ibr-harness stress --quick --method collapse`).
    assert rc == 0 and doc["passed"] and doc["method"] == "topdown"
    assert len(methods) > 20 and set(methods) == {"topdown"}
    assert "Triangulation topdown," in (tmp_path / "stress.md").read_text()


def test_method_must_be_a_known_one(capsys):
    with pytest.raises(SystemExit) as e:
        main(["stress", "--quick", "--method", "delaunay"])
    assert e.value.code == 2
    assert "invalid choice: 'delaunay'" in capsys.readouterr().err


def test_out_must_be_a_folder(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["stress", "--quick", "--out", str(f)]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


def test_sky_next_to_a_node_silhouette_is_not_tinted(gl_ctx):
    """At face 64 the parallax band once showed sphere colour as sky (0.28 off); now the sky only."""
    case = stress.background_cases(64, 64)[0]
    assert isinstance(case, stress.SkyCase)
    assert case.passed, case.figure
    assert case.max_sky_error < 0.01, case.figure
