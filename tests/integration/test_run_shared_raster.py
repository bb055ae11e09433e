"""The run's metrics from shared rasterization (`Synthesizer.render_frame` for every strategy at once) against one
rasterization per strategy: `harness.evaluate.run` gives the same results either way, timings aside (the
views themselves: tests/ibr/test_shared_raster.py)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ibr.merge import STRATEGIES, Synthesizer

_TIMINGS = frozenset({"ms_synthesis", "ms_total", "ms_per_frame", "render_ms_per_frame", "seconds", "created",
                      "fps", "render_over_synthesis"})
"""Fields of a run's results (and keys of its metrics.json) that are timings, derived from them, or the
clock: the two paths may differ there only."""


def _assert_same(a, b, where: str) -> None:
    """``a`` and ``b`` (results: dataclasses, tuples, dicts, arrays, numbers) equal but for `_TIMINGS`."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            if f.name not in _TIMINGS:
                _assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, (tuple, list)):
        assert isinstance(b, (tuple, list)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            if k not in _TIMINGS:
                _assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, float) and np.isnan(a):
        assert isinstance(b, float) and np.isnan(b), where
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


@pytest.mark.slow
def test_run_metrics_equal_the_per_strategy_path(gl_ctx, mitsuba_variant, tmp_path, monkeypatch):
    """harness.evaluate.run on spheres/short, shared rasterization against `render` per strategy: every
    metric, image and count per strategy identical, timings aside."""
    from harness.render.cache import Cache
    from harness.evaluate.config import RunConfig
    from harness.evaluate.run import evaluate
    from harness.scene.spec import load_scene, with_settings
    from harness.outputs.store import to_document

    spec = with_settings(load_scene("spheres"), face_resolution=16, spp=4)
    cache = Cache(tmp_path / "cache")
    config = RunConfig(noise_frames=2, workers=0)

    def run():
        return evaluate(spec, spec.path("short"), config=config, variant=mitsuba_variant, cache=cache,
                        progress=False)

    shared_calls = []
    render_frame = Synthesizer.render_frame

    def counted(self, camera, strategies, **kw):
        shared_calls.append(len(strategies))
        return render_frame(self, camera, strategies, **kw)

    monkeypatch.setattr(Synthesizer, "render_frame", counted)
    shared = run()
    assert max(shared_calls) == len(STRATEGIES)  # the scoring phase took the shared path

    # The per-strategy path: one rasterization per strategy, as `render` does, and the reference and the
    # nodes' tears from a rasterization of the nearest node alone (the others then drawn by render_node).
    def per_strategy(self, camera, strategies, **kw):
        frame = render_frame(self, camera, (), **kw)
        return dataclasses.replace(frame, views=tuple(render_frame(self, camera, (s,)).views[0] for s in strategies))

    monkeypatch.setattr(Synthesizer, "render_frame", per_strategy)
    alone = run()
    assert [s.name for s in shared.strategies] == list(STRATEGIES)
    for a, b in zip(shared.strategies, alone.strategies):
        _assert_same(a, b, a.name)
    _assert_same(shared, alone, "run")
    _assert_same(to_document(shared), to_document(alone), "metrics.json")
