"""harness.render.meshes: triangulated nodes in the render cache, read back exactly and checked like every entry."""
from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from harness.render import meshes
from harness.render.cache import Cache, CacheWarning
from ibr.analytic import cubic_room_node
from ibr.mesh import mesh_arrays
from ibr.triangulation import triangulate


@pytest.fixture(scope="module")
def node():
    """The analytic room with its sphere (`ibr.analytic.cubic_room_node`): silhouettes, tears, no renderer."""
    return cubic_room_node(33)


def _assert_same(a, b) -> None:
    """Every array and statistic equal, but the time each triangulation took."""
    for name, x in mesh_arrays(a).items():
        if name != "stats_seconds":
            np.testing.assert_array_equal(x, mesh_arrays(b)[name], err_msg=name)


def _no_triangulation(*args, **kwargs):
    raise AssertionError("triangulated again, though the cache holds the mesh")


def test_a_cached_mesh_is_the_one_triangulation_made(node, tmp_path, monkeypatch):
    cache = Cache(tmp_path)
    made = meshes.cached_triangulate(node, method="bottomup", max_error=0.5, cache=cache)
    _assert_same(made, triangulate(node, method="bottomup", max_error=0.5))
    assert [p.suffix for p in tmp_path.rglob("*") if p.is_file()] == [".npz"] and not cache.temp_files()
    monkeypatch.setattr(meshes, "triangulate", _no_triangulation)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a whole entry reads without a warning
        again = meshes.cached_triangulate(node, method="bottomup", max_error=0.5, cache=cache)
    _assert_same(again, made)
    assert again.stats == made.stats  # the triangulation time it took when made, as a cached frame's render time


def test_the_key_holds_everything_the_mesh_depends_on(node):
    key = meshes.mesh_key(node, method="bottomup", max_error=0.5)
    brighter = dataclasses.replace(node, color=node.color * 1.01)
    moved = dataclasses.replace(node, center=node.center + 1e-9)
    others = [meshes.mesh_key(node, method="topdown", max_error=0.5), meshes.mesh_key(node, method="bottomup",
              max_error=0.25), meshes.mesh_key(brighter, method="bottomup", max_error=0.5),
              meshes.mesh_key(moved, method="bottomup", max_error=0.5)]
    assert key == meshes.mesh_key(cubic_room_node(33), method="bottomup", max_error=0.5)
    assert len({key, *others}) == 5


def _truncate(path, other) -> None:
    path.write_bytes(path.read_bytes()[:200])


def _misplace(path, other) -> None:
    path.write_bytes(other.read_bytes())


def _bad_index(path, other) -> None:
    with np.load(path) as f:
        arrays = dict(f)
    arrays["triangles"] = arrays["triangles"].copy()
    arrays["triangles"][0, 0] = len(arrays["vertices"])
    with open(path, "wb") as out:
        np.savez(out, **arrays)


@pytest.mark.parametrize("damage, problem", [(_truncate, r"not a readable \.npz file"),
                                             (_misplace, "stored under another key"),
                                             (_bad_index, r"not a mesh \(a triangle names a vertex outside")])
def test_a_damaged_entry_warns_once_and_is_made_again(node, tmp_path, damage, problem):
    cache = Cache(tmp_path)
    made = meshes.cached_triangulate(node, method="bottomup", max_error=0.5, cache=cache)
    meshes.cached_triangulate(node, method="bottomup", max_error=1.0, cache=cache)
    path = cache.arrays_path(meshes.mesh_key(node, method="bottomup", max_error=0.5))
    damage(path, cache.arrays_path(meshes.mesh_key(node, method="bottomup", max_error=1.0)))
    with pytest.warns(CacheWarning, match=problem) as record:
        again = meshes.cached_triangulate(node, method="bottomup", max_error=0.5, cache=cache)
    assert len(record) == 1 and str(path) in str(record[0].message)
    _assert_same(again, made)
    assert cache.get_arrays(path.stem, kind=meshes.KIND, check=lambda a: None) is not None  # overwritten whole


def test_without_a_cache_folder_nothing_is_kept(node):
    mesh = meshes.cached_triangulate(node, method="bottomup", max_error=0.5, cache=Cache(None))
    _assert_same(mesh, triangulate(node, method="bottomup", max_error=0.5))


def test_the_sources_digest_tells_a_moved_module_from_the_old_layout(tmp_path):
    """Each source counts by its path in the package: moving a module to another folder changes the key,
    where hashing bare names (the same names, in the same order) would not."""
    def digest(layout: dict[str, str]) -> str:
        root = tmp_path / str(len(list(tmp_path.iterdir())))
        for name, text in layout.items():
            (root / name).parent.mkdir(parents=True, exist_ok=True)
            (root / name).write_text(text)
        return meshes.sources_digest(root)

    before = digest({"a/m.py": "x = 1", "c/n.py": "y = 2"})
    assert digest({"b/m.py": "x = 1", "c/n.py": "y = 2"}) != before
    assert digest({"a/m.py": "x = 1", "c/n.py": "y = 2"}) == before
