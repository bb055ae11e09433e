"""Diagnostics against independent truth: magnification by its closed form, view-dependent shading against the
glossy object's own pixels (from the truth's exact geometry), the noise bound against the floor."""
import dataclasses
import math

import numpy as np
import pytest

from harness.evaluate.config import RunConfig
from harness.evaluate.diagnostics import NOISE_BOUND_DB, diagnose, frame_magnification, matching_face_size
from harness.evaluate.run import evaluate
from harness.render.cache import Cache
from harness.render.mitsuba import render_truth
from harness.scene.spec import load_scene
from ibr.camera import Camera
from tests.harness.scenes import NODES, room_xml, write_scene, xml_vec

GLOSSY_CENTRE, GLOSSY_RADIUS = np.array([0.2, 0.1, 2.2]), 0.5
PATH = {"name": "look", "frames": 3, "fov": 50.0, "resolution": [32, 24],
        "keys": [((0.0, 0.0, 0.0), (0.2, 0.1, 2.2)), ((0.3, 0.1, 0.2), (0.2, 0.1, 2.2))]}


def test_magnification_is_the_ratio_of_angular_sampling_at_the_centres():
    cam = Camera.look_at((0, 0, 0), (0, 0, 1), fov=60.0, width=256, height=256)
    # 2 tan(30 deg) / 256 radians per view pixel against 2 / 255 per face sample
    assert frame_magnification(cam, 256) == pytest.approx((2 / 255) / (2 * math.tan(math.radians(30)) / 256), rel=1e-12)
    assert frame_magnification(cam, 512) < 1 <= frame_magnification(cam, 256)
    assert matching_face_size(cam) == 512 and frame_magnification(cam, matching_face_size(cam)) <= 1


def _scene(tmp_path, bsdf: str):
    sphere = (f'<shape type="sphere"><point name="center" value="{xml_vec(GLOSSY_CENTRE)}"/>'
              f'<float name="radius" value="{GLOSSY_RADIUS}"/>{bsdf}</shape>')
    return load_scene(write_scene(tmp_path, room_xml() + "\n" + sphere, nodes=NODES, paths=[PATH], spp=4))


def _sphere_share(spec, variant) -> float:
    """The sphere's share of the path's pixels, from the truth's geometry pass (hit points on its surface)."""
    shares = []
    for cam in spec.path("look").cameras():
        frame = render_truth(spec, cam, variant=variant, cache=Cache(None))
        points = np.asarray(cam.eye) + np.where(frame.hit, frame.depth, 0.0)[..., None] * cam.pixel_directions()
        on = frame.hit & (np.abs(np.linalg.norm(points - GLOSSY_CENTRE, axis=-1) - GLOSSY_RADIUS) < 1e-3)
        shares.append(on.mean())
    return float(np.mean(shares))


@pytest.mark.slow
def test_glossy_object_is_named_with_its_share_and_a_diffuse_one_is_not(tmp_path, mitsuba_variant):
    config = RunConfig(strategies=("binary_merge",), noise_frames=2, workers=0)
    glossy = _scene(tmp_path / "glossy", '<bsdf type="roughconductor"/>')
    result = evaluate(glossy, glossy.path("look"), config=config, variant=mitsuba_variant,
                      cache=Cache(tmp_path / "cache"), progress=False)
    found = {d.code: d for d in result.diagnostics}
    share = _sphere_share(glossy, mitsuba_variant)
    assert share > 0.05  # the sphere fills a good part of the views
    # within 20% of the object's share (the bound; the two agree to a pixel or so)
    assert found["view_dependent_shading"].value == pytest.approx(share, rel=0.2)
    budget = result.strategies[0].budget.view_dependent
    assert budget.region == "view_dependent" and 0 < budget.share < 1
    # the views (32 px across 50 degrees) sample finer than the 16 px faces: named, with the face size that matches
    assert found["undersampled_nodes"].value == pytest.approx(max(result.magnification), rel=1e-12)
    fix = matching_face_size(glossy.path("look").cameras()[0])
    assert f"render {fix} px faces" in found["undersampled_nodes"].message
    diffuse = _scene(tmp_path / "diffuse", '<bsdf type="diffuse"/>')
    plain = evaluate(diffuse, diffuse.path("look"), config=config, variant=mitsuba_variant,
                     cache=Cache(tmp_path / "cache"), progress=False)
    assert "view_dependent_shading" not in {d.code for d in plain.diagnostics}
    assert next(r for r in plain.strategies[0].regions if r.name == "view_dependent").fraction == 0


def test_noise_bound_names_a_strategy_near_a_perfect_synthesis(small_run):
    _, result = small_run
    assert "noise_bound" not in {d.code for d in result.diagnostics}  # far from the noise here
    best = max(s.psnr_pooled.value for s in result.strategies)
    # a truth whose own noise would put a perfect synthesis 0.5 dB above the best strategy
    variance = 10 ** (-(best + 0.5) / 10)
    noisy = dataclasses.replace(result, noise_floor=dataclasses.replace(result.noise_floor, mse_pooled=2 * variance))
    (bound,) = [d for d in diagnose(noisy) if d.code == "noise_bound"]
    assert bound.value == pytest.approx(0.5, abs=1e-9) and bound.value <= NOISE_BOUND_DB and "raise spp" in bound.message


def _lit_room(tmp_path, size: int):
    """Diffuse walls lit by an area light (Monte Carlo noise at low spp), one node at the origin, and a path
    whose frames sit at the node centre with pixel centres on the face's samples (``tan(fov/2) = s/(s-1)``)."""
    from tests.harness.scenes import ROOM

    walls = room_xml().replace('<rgb name="reflectance" value="0"/>', '<rgb name="reflectance" value="0.7"/>')
    walls = "\n".join(line for line in walls.splitlines())
    walls = walls.replace("<emitter type=\"area\">", "<!--").replace("</emitter>", "-->")
    light = (f'<shape type="rectangle"><transform name="to_world"><scale x="0.8" y="0.8"/>'
             f'<lookat origin="0, {ROOM[1] * 0.95}, 0.5" target="0, 0, 0.5" up="0, 0, 1"/></transform>'
             f'<emitter type="area"><rgb name="radiance" value="8, 8, 8"/></emitter></shape>')
    fov = 2 * math.degrees(math.atan(size / (size - 1)))
    path = {"name": "centre", "frames": 2, "fov": fov, "resolution": [size, size],
            "keys": [((0.0, 0.0, 0.0), (0.0, 0.0, 1.0)), ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))]}
    return load_scene(write_scene(tmp_path, walls + "\n" + light, nodes=[(0.0, 0.0, 0.0)], paths=[path],
                                  face_resolution=size, spp=4))


@pytest.mark.slow
def test_at_a_node_centre_the_clean_score_is_about_3_db_above_the_raw_one(tmp_path, mitsuba_variant):
    # The synthesis there is the node's own render (another seed, the same spp): its squared error against one
    # noisy truth is the two renders' noise, twice the truth's; less the truth's, half of it is left: +3 dB.
    spec = _lit_room(tmp_path, 32)
    result = evaluate(spec, spec.path("centre"), config=RunConfig(strategies=("binary_merge",), noise_frames=2,
                                                                  workers=0),
                      variant=mitsuba_variant, cache=Cache(tmp_path / "cache"), progress=False)
    (s,) = result.strategies
    assert max(result.magnification) <= 1 + 1e-9 and "undersampled_nodes" not in {d.code for d in result.diagnostics}
    raw, clean = s.psnr_pooled.value, s.noise_corrected.psnr_pooled.value
    assert raw < result.noise_floor.perfect_psnr.value  # the node's noise is on top of the truth's
    # the band for a held-out node centre
    assert 1.5 <= clean - raw <= 3.5, (raw, clean)
