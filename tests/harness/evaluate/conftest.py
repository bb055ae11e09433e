"""The evaluation tests' shared run: every strategy along a short path of a small real scene."""
import pytest

from harness.evaluate.config import RunConfig
from harness.evaluate.run import evaluate
from harness.render.cache import Cache
from harness.scene.spec import load_scene, with_settings


@pytest.fixture(scope="session")
def small_run(mitsuba_variant, render_cache):
    """(spec, RunResult) of the spheres scene's short path at 32 px faces and 4 spp."""
    spec = with_settings(load_scene("spheres"), face_resolution=32, spp=4)
    result = evaluate(spec, spec.path("short"), config=RunConfig(noise_frames=2, workers=0),
                      variant=mitsuba_variant, cache=Cache(render_cache), progress=False)
    return spec, result
