"""Frame regions against exact geometry: analytic ray casts, and Mitsuba renders of the same room."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from harness.render.cache import Cache, node_digest
from harness.score.regions import CLASSES, CODES, REGION_OF_CODE, REGIONS, Regions, classify, code_sums
from harness.render.mitsuba import render_node, render_truth
from harness.scene.spec import load_scene
from ibr.camera import Camera
from tests.harness.scenes import emitter, room_xml, write_scene
from tests.ibr.open_room import BOX, NODE, band, box_node, exactly_visible, truth_points

SIDE_NODE = (0.7, -0.3, 2.4)
"""A second node, beside the first: together they see some of what either alone misses."""
CAMERA = Camera.look_at((2.2, -0.1, 3.0), (-0.6, 0.3, -4.0), fov=50.0, width=80, height=56)
"""Offset sideways from both nodes, looking at the box's shadow and up into the open ceiling."""


def _width(face: int, camera: Camera) -> int:
    """Truth pixels within one node sample of a silhouette (plus one), as in tests/ibr/test_visibility.py."""
    return int(np.ceil((2 / (face - 1)) / np.radians(camera.fov / camera.width))) + 1


def test_classes_partition_the_frame_and_follow_exact_visibility():
    nodes = [box_node(96), box_node(96, SIDE_NODE)]
    depth, hit, normal, _, points = truth_points(CAMERA)
    r = classify(depth, hit, normal, camera=CAMERA, nodes=nodes)
    masks = np.stack([r.mask(c) for c in CLASSES])
    np.testing.assert_array_equal(masks.sum(axis=0), 1)  # exclusive and covering
    np.testing.assert_array_equal(r.mask("edges") ^ r.mask("interior"), True)
    np.testing.assert_array_equal(r.mask("background"), ~hit)
    assert (~hit).sum() > 100, "the camera must see the sky through the open ceiling"
    sees = sum(exactly_visible(c, points).astype(int) for c in (NODE, SIDE_NODE))
    exact = np.where(hit, np.minimum(sees, 2) + 1, 0)
    away = ~band(exact, _width(96, CAMERA))
    for k, name in enumerate(CLASSES):
        assert (exact[away] == k).sum() > 30, f"the view must hold {name} pixels away from silhouettes"
    np.testing.assert_array_equal(r.label[away], exact[away])


def test_edges_are_the_one_pixel_dilation_of_the_exact_discontinuities():
    depth, hit, normal, surface, _ = truth_points(CAMERA)
    r = classify(depth, hit, normal, camera=CAMERA, nodes=[box_node(16)])
    # Neighbouring pixels on different surfaces (box faces, walls, sky) are the discontinuities: every
    # wall and box edge is a crease or a depth jump, and no surface here is curved.
    exact = ndimage.binary_dilation(band(surface, 0), structure=np.ones((3, 3), bool))
    np.testing.assert_array_equal(r.edges, exact)
    assert 0.02 < exact.mean() < 0.5


def test_regions_reject_a_frame_of_another_size_and_unknown_names():
    depth, hit, normal, _, _ = truth_points(CAMERA)
    with pytest.raises(ValueError, match="camera"):
        classify(depth[:, :-1], hit[:, :-1], normal[:, :-1], camera=CAMERA, nodes=[])
    r = classify(depth, hit, normal, camera=CAMERA, nodes=[])
    np.testing.assert_array_equal(r.mask("unseen"), hit)  # no node sees anything
    assert REGIONS[-3:] == ("edges", "interior", "view_dependent")
    with pytest.raises(ValueError, match="unknown region"):
        r.mask("sky")


def test_regions_survive_the_cache_and_damage_is_named(tmp_path):
    """A frame's regions through a cache entry come back equal; an entry whose codes are not classes fails its
    check (re-classified, not used); the key follows the nodes' contents."""
    from harness.score import regions as rc
    from harness.render.cache import Expect, cache_key

    nodes = [box_node(64), box_node(64, SIDE_NODE)]
    depth, hit, normal, _, _ = truth_points(CAMERA)
    r = classify(depth, hit, normal, camera=CAMERA, nodes=nodes)
    cache = Cache(tmp_path)
    key = cache_key(**rc.cache_parts("truth-key", [node_digest(n) for n in nodes]))
    expect = Expect("regions", hit.shape, channels=rc.CACHE_CHANNELS, check=rc.channels_defect)
    cache.put(key, expect.header(), rc.to_channels(r))
    back = rc.from_channels(cache.get(key, expect=expect)[1])
    np.testing.assert_array_equal(back.label, r.label)
    np.testing.assert_array_equal(back.edges, r.edges)
    assert back.label.dtype == r.label.dtype and back.edges.dtype == bool
    bad = rc.to_channels(r)
    bad["label"][0, 0] = 7.0
    assert "label" in rc.channels_defect(bad)
    bad = rc.to_channels(r)
    bad["edges"][0, 0] = 0.5
    assert "edges" in rc.channels_defect(bad)
    moved = box_node(64, (0.7, -0.3, 2.5))
    assert node_digest(moved) != node_digest(nodes[1]) and node_digest(box_node(64)) == node_digest(nodes[0])


def _box_xml() -> str:
    lo, hi = BOX
    c, h = (lo + hi) / 2, (hi - lo) / 2
    return (f'<shape type="cube"><transform name="to_world"><scale x="{h[0]}" y="{h[1]}" z="{h[2]}"/>'
            f'<translate x="{c[0]}" y="{c[1]}" z="{c[2]}"/></transform>{emitter((0.8, 0.8, 0.8))}</shape>')


@pytest.fixture(scope="module")
def mitsuba_room(tmp_path_factory, mitsuba_variant):
    """The analytic test room (open ceiling, floating box) rendered by Mitsuba: its node and spec."""
    spec = load_scene(write_scene(tmp_path_factory.mktemp("regions"), room_xml(omit=(2,)) + _box_xml(),
                                  nodes=[NODE], face_resolution=32, spp=1))
    return spec, render_node(spec, 0, variant=mitsuba_variant, cache=Cache(None))


def test_mitsuba_frames_classify_as_exact_ray_casts_do(mitsuba_room, mitsuba_variant):
    spec, node = mitsuba_room
    frame = render_truth(spec, CAMERA, variant=mitsuba_variant, cache=Cache(None))
    r = classify(frame.depth, frame.hit, frame.normal, camera=CAMERA, nodes=[node])
    _, hit, _, _, _ = truth_points(CAMERA)
    # Mitsuba's walls are oversized by 0.1% (room_xml): pixels on the room's outline may differ.
    outline = band(hit, 1)
    np.testing.assert_array_equal(r.mask("background")[~outline], ~hit[~outline])
    points = np.asarray(CAMERA.eye) + np.where(frame.hit, frame.depth, 0)[..., None] * CAMERA.pixel_directions()
    exact = np.where(frame.hit, np.where(exactly_visible(NODE, points), 2, 1), 0)
    away = ~band(exact, _width(32, CAMERA))
    assert (exact[away] == 1).sum() > 100
    np.testing.assert_array_equal(r.label[away], exact[away])


def test_mitsuba_at_the_node_centre_every_geometry_pixel_is_seen_but_beside_the_box(mitsuba_room, mitsuba_variant):
    spec, node = mitsuba_room
    cam = Camera.look_at(NODE, (-0.5, 0.6, -4.0), fov=80.0, width=36, height=30)
    frame = render_truth(spec, cam, variant=mitsuba_variant, cache=Cache(None))
    r = classify(frame.depth, frame.hit, frame.normal, camera=cam, nodes=[node])
    assert frame.hit.any() and (~frame.hit).any()
    # Except walls within one node sample of the box's outline: a node cell there straddles it, and seen_by's
    # nearest-sample split may give a wall point beside the outline to the box. The box is seen up to its outline.
    box = truth_points(cam)[3] >= 6
    keep = frame.hit & (box | ~band(box, _width(32, cam)))
    assert keep.sum() > 0.5 * frame.hit.sum()
    np.testing.assert_array_equal(r.label[keep], CLASSES.index("seen_one"))


def test_code_sums_are_weighted_bincounts_bit_for_bit():
    rng = np.random.default_rng(7)
    shape = (31, 45)
    regions = Regions(label=rng.integers(0, len(CLASSES), shape).astype(np.int8), edges=rng.random(shape) < 0.2,
                      view_dependent=rng.random(shape) < 0.3)
    maps = (rng.random(shape), rng.random(shape).astype(np.float32), rng.normal(size=shape))
    code = (regions.label.astype(np.intp) + len(CLASSES) * regions.edges
            + 2 * len(CLASSES) * regions.view_dependent).ravel()
    expected = np.stack([np.bincount(code, weights=None if m is None else m.ravel(), minlength=CODES)
                         for m in (None, *maps)], axis=1)
    sums = code_sums(regions, maps)
    np.testing.assert_array_equal(sums, expected)
    # each region's sums through REGION_OF_CODE are its own mask's
    for name, row in zip(REGIONS, REGION_OF_CODE @ sums):
        m = regions.mask(name)
        np.testing.assert_allclose(row, [m.sum(), *(np.sum(x[m], dtype=np.float64) for x in maps)], rtol=1e-12)
    with pytest.raises(ValueError, match="against regions of"):
        code_sums(regions, (np.zeros((3, 3)),))
