"""Node choice and the working set along a path, and the per-node weights of each strategy."""
from __future__ import annotations

import numpy as np
import pytest

from ibr.camera import Camera
from ibr.merge import Synthesizer
from ibr.navigate import WorkingSet, nearest_nodes
from ibr.options import MergeOptions, WeightParams
from ibr.reproject import GpuNode, render, upload_count
from ibr.strategies import get as get_strategy
from ibr.triangulation import triangulate
from tests.ibr.synthetic import GREEN, RED, plane_node


def test_nearest_nodes_orders_by_distance_and_breaks_ties_by_index():
    centers = np.array([[3.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0], [0.0, 5, 0]])
    np.testing.assert_array_equal(nearest_nodes(centers, (0, 0, 0), 3), [1, 2, 0])
    np.testing.assert_array_equal(nearest_nodes(centers, (0, 0, 0), 10), [1, 2, 0, 3])
    with pytest.raises(ValueError, match="at least one node"):
        nearest_nodes(centers, (0, 0, 0), 0)


# ---- node weights -----------------------------------------------------------------------------

def _node_weights(centers, eye, strategy: str, *, knn_k: int = 3) -> np.ndarray:
    """Strategy ``strategy``'s weights of ``centers`` seen from ``eye`` (its record's, as `Synthesizer` takes them)."""
    return get_strategy(strategy).node_weights(centers, eye, WeightParams(knn_k=knn_k))


def test_positional_t_is_the_normalised_inverse_distance():
    rng = np.random.default_rng(3)
    centers = rng.normal(size=(2, 3)) * 4
    for eye in rng.normal(size=(20, 3)) * 4:
        d1, d2 = np.linalg.norm(centers - eye, axis=1)
        np.testing.assert_allclose(_node_weights(centers, eye, "positional_weighted"),
                                   [d2 / (d1 + d2), d1 / (d1 + d2)], rtol=1e-12)
    # At a node centre: exactly that node (no 1 - 1e-17 left to the other).
    w = _node_weights(centers, centers[0], "positional_weighted")
    assert w[0] == 1.0 and w[1] == 0.0
    # Two nodes at one centre, the observer there: an even split, not a division by zero.
    same = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(_node_weights(same, same[0], "positional_weighted"), [0.5, 0.5])
    for strategy in ("soft_z", "smooth_knn"):
        w = _node_weights(same, same[0], strategy)
        assert np.all(np.isfinite(w)) and w.sum() == pytest.approx(1.0), strategy
    for strategy in ("mesh_layering", "binary_merge", "weighted_blending"):
        np.testing.assert_array_equal(_node_weights(centers, centers[1], strategy), [1.0, 1.0])
    with pytest.raises(ValueError, match="unknown strategy"):
        _node_weights(centers, centers[0], "nearest")


def _line_nodes(n: int) -> np.ndarray:
    return np.stack([np.arange(n) * 2.0, np.zeros(n), np.zeros(n)], axis=1)


def _full_weights(centers, eye, strategy, k):
    """Per node of the scene (zero for the nodes a view does not use), as `Synthesizer` assigns them."""
    ring = nearest_nodes(centers, eye, k)
    w = np.zeros(len(centers))
    w[ring] = _node_weights(centers[ring], eye, strategy, knn_k=k)
    return w


def test_smooth_knn_weight_of_the_kth_node_is_zero():
    centers = _line_nodes(5)
    rng = np.random.default_rng(5)
    for eye in rng.uniform(-1, 9, size=(30, 3)) * (1, 0.3, 0.3):
        for k in (2, 3, 4):
            ring = nearest_nodes(centers, eye, k)
            w = _node_weights(centers[ring], eye, "smooth_knn", knn_k=k)
            assert w[k - 1] == 0.0
            assert w.sum() == pytest.approx(1.0) and np.all(w >= 0)
            assert np.all(np.diff(w[: k - 1]) <= 1e-12)  # nearer nodes weigh more


def test_smooth_knn_does_not_pop_when_the_node_set_changes():
    centers = _line_nodes(7)
    # Dense samples along the line of nodes, slightly off it: the k-set changes at every midpoint.
    xs = np.linspace(-0.5, 12.5, 13001)
    eyes = np.stack([xs, np.full_like(xs, 0.3), np.zeros_like(xs)], axis=1)
    step = xs[1] - xs[0]
    # k = 2 leaves one contributing node, whose normalised weight is always 1: it must pop.
    for k in (3, 4):
        knn = np.array([_full_weights(centers, e, "smooth_knn", k) for e in eyes])
        pos = np.array([_full_weights(centers, e, "positional_weighted", k - 1) for e in eyes])
        sets = np.array([tuple(np.sort(nearest_nodes(centers, e, k))) for e in eyes])
        assert (np.any(sets[1:] != sets[:-1], axis=1)).sum() >= 3  # the path crosses set changes
        jump_knn = np.abs(np.diff(knn, axis=0)).max()
        # Weights 1 - d_i / d_k are Lipschitz with a constant near 1 / d_k (~1 / 0.3 here, plus the
        # normalisation): a continuous weight moves O(step) per step; a pop moves O(1).
        assert jump_knn < 20 * step, (k, jump_knn)
        if k == 3:  # positional blending of the two nearest (the paper's) does pop at a set change
            assert np.abs(np.diff(pos, axis=0)).max() > 0.1


# ---- the working set ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def plane_nodes():
    """Four analytic nodes above the plane z = 0 along x, and their meshes."""
    nodes = [plane_node((4.0 * i, 0.0, 2.0 + 0.3 * i), RED if i % 2 else GREEN) for i in range(4)]
    return nodes, [triangulate(n, method="grid") for n in nodes]


def _path(x0: float, x1: float, n: int) -> list[Camera]:
    return [Camera((x, 0.5, 1.5), (0.3, 0.0, -1.0), (0.0, 1.0, 0.0), 60.0, 32, 32)
            for x in np.linspace(x0, x1, n)]


def test_a_path_that_keeps_its_nodes_uploads_each_once(gl_ctx, plane_nodes):
    nodes, meshes = plane_nodes
    before = upload_count()
    with Synthesizer(gl_ctx, nodes[:2], meshes[:2]) as synth:
        for i, cam in enumerate(_path(-1.0, 5.0, 12)):
            synth.render(cam, ("mesh_layering", "binary_merge", "weighted_blending", "positional_weighted")[i % 4])
        assert synth.uploads == 2
    assert upload_count() - before == 2  # the GPU-side count agrees


def test_moving_between_nodes_reuploads_only_on_set_changes(gl_ctx, plane_nodes):
    nodes, meshes = plane_nodes
    opts = MergeOptions(nodes_per_view=2)  # working-set capacity 2 (smooth_knn draws k - 1 = 2)
    centers = np.array([n.center for n in nodes])
    with Synthesizer(gl_ctx, nodes, meshes, options=opts) as synth:
        assert synth.working_set.capacity == 2
        prev, expected, changes = None, 0, 0
        for cam in _path(-1.0, 13.0, 40):
            now = set(nearest_nodes(centers, cam.eye, 2).tolist())
            entering = len(now - prev) if prev is not None else len(now)
            changes += prev is not None and now != prev
            expected += entering
            before = synth.uploads
            view = synth.render(cam, "positional_weighted")
            assert synth.uploads - before == entering
            assert set(view.nodes) == now
            prev = now
        # Along the line of nodes each change swaps one node: 2 uploads, then one per change.
        assert changes == 2 and synth.uploads == expected == 2 + changes


def test_working_set_rejects_more_nodes_than_it_holds(gl_ctx, plane_nodes):
    nodes, meshes = plane_nodes
    with WorkingSet(gl_ctx, nodes, meshes, capacity=2) as ws:
        with pytest.raises(ValueError, match="raise capacity"):
            ws.acquire([0, 1, 2])
        ws.acquire([0, 1])
        ws.acquire([1, 2])  # 0 leaves, 2 enters
        ws.acquire([2, 1])
        assert ws.uploads == 3
    with pytest.raises(ValueError, match="one mesh per node"):
        WorkingSet(gl_ctx, nodes, meshes[:2])


def test_render_node_is_the_nodes_own_render_with_the_kept_upload(gl_ctx, plane_nodes):
    nodes, meshes = plane_nodes
    cam = _path(3.0, 3.0, 1)[0]
    with Synthesizer(gl_ctx, nodes, meshes) as synth:
        view = synth.render(cam, "mesh_layering")
        uploads = synth.uploads
        for k in view.nodes:
            alone = synth.render_node(k, cam)
            with GpuNode(gl_ctx, meshes[k], nodes[k], node_id=k) as g:
                expect = render(g, cam)
            for field in ("color", "depth", "coverage", "quality", "stretch", "node_id"):
                np.testing.assert_array_equal(getattr(alone, field), getattr(expect, field), err_msg=field)
        assert synth.uploads == uploads  # the view's nodes were live already
        with pytest.raises(IndexError, match="out of range"):
            synth.render_node(len(nodes), cam)
        with pytest.raises(IndexError, match="out of range"):
            synth.render_node(-1, cam)
