"""Where a ground-truth frame shows view-dependent shading: pixels whose first hit has a glossy or delta BSDF.

Image-based rendering from fixed nodes cannot reproduce such shading (a highlight or a reflection moves with
the eye), so the harness reports its share of frames. The rays are the geometry pass's pixel-centre rays
(`harness.render.mitsuba`), cast with Mitsuba's own ``scene.ray_intersect``; the test is on the hit BSDF's
flags, which are the plugin's (a ``principled`` BSDF is glossy whatever its ``specular``), the union of both
sides for ``twosided``. The mask is its own cache entry, keyed by scene, camera and variant: it does not
depend on the colour pass's samples, and truth entries stay valid.
"""
from __future__ import annotations

import numpy as np

from harness.render.cache import Cache, Expect, cache_key
from harness.render.mitsuba import LoadedScene, loaded_scene, scene_hash
from harness.scene.spec import SceneSpec
from ibr.camera import Camera

SHADING_FORMAT = 1
"""Version of the mask's definition (which flags count); part of its cache key."""
CHANNEL = "shading"
"""The entry's one channel: 1 view-dependent, 0 not (or nothing hit)."""


def _view_dependent(mi, flags):
    """Whether BSDF ``flags`` (an int, or a UInt32 per lane) have a glossy or delta lobe.

    Mitsuba's ``Delta`` includes ``Null`` (a ``mask``'s or a ``null`` BSDF's pass-through, seen through, not
    shaded), so the two delta lobes are tested one by one; OR-ing the enum gives a plain int `has_flag` refuses.
    """
    f = mi.BSDFFlags
    return (mi.has_flag(flags, f.Glossy) | mi.has_flag(flags, f.DeltaReflection)
            | mi.has_flag(flags, f.DeltaTransmission))


def _first_hit_view_dependent(loaded: LoadedScene, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Per ray ``origins[i] + t dirs[i]`` (both (n, 3)), whether its first hit's BSDF is view-dependent (n,)."""
    import mitsuba as mi

    n = len(dirs)
    if mi.variant().startswith("scalar"):
        out = np.zeros(n, bool)
        for i, (o, d) in enumerate(zip(origins, dirs)):
            si = loaded.scene.ray_intersect(mi.Ray3f(mi.Point3f(*o), mi.Vector3f(*d)))
            # A miss's si.bsdf() crashes the scalar variant: ask only a hit.
            out[i] = bool(si.is_valid()) and bool(_view_dependent(mi, si.bsdf().flags()))
        return out
    col = lambda a, i: np.ascontiguousarray(a[:, i], dtype=np.float32)
    si = loaded.scene.ray_intersect(mi.Ray3f(mi.Point3f(*[col(origins, i) for i in range(3)]),
                                             mi.Vector3f(*[col(dirs, i) for i in range(3)])))
    return np.array(si.is_valid() & _view_dependent(mi, si.bsdf().flags())).reshape(n)


def _mask_defect(channels: dict) -> str | None:
    """What makes a stored mask unusable (a phrase), or None: every value must be exactly 0 or 1."""
    m = channels[CHANNEL]
    bad = int(np.count_nonzero((m != 0) & (m != 1)))
    return f"{CHANNEL} is neither 0 nor 1 at {bad} of {m.size} pixels" if bad else None


def _shading_key(spec: SceneSpec, camera: Camera, *, variant: str) -> str:
    """The cache key of ``camera``'s mask: scene content, camera and variant (no spp, seed or integrator)."""
    return cache_key(kind="shading", scene=scene_hash(spec), camera=camera, variant=variant,
                     shading_format=SHADING_FORMAT)


def render_shading(spec: SceneSpec, camera: Camera, *, variant: str, cache: Cache) -> np.ndarray:
    """bool (H, W): pixels whose first hit has a view-dependent (glossy or delta) BSDF; misses are False.

    The rays are `harness.render.mitsuba.render_truth`'s geometry-pass rays: from the eye through each pixel
    centre, starting at the sensor's near clip. A cached mask is used when it has the camera's shape and only
    0/1 values, else it is computed again (the scene is loaded only then) and stored.
    """
    key = _shading_key(spec, camera, variant=variant)
    expect = Expect("shading", (camera.height, camera.width), channels=(CHANNEL,), check=_mask_defect)
    entry = cache.get(key, expect=expect)
    if entry is not None:
        return entry[1][CHANNEL] > 0.5
    loaded = loaded_scene(spec, variant)
    dirs = camera.pixel_directions().reshape(-1, 3)
    # Mitsuba's perspective sensor starts each ray at the near clip plane; dirs have forward component 1.
    origins = np.asarray(camera.eye, dtype=np.float64) + loaded.near_clip * dirs
    unit = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    mask = _first_hit_view_dependent(loaded, origins, unit).reshape(camera.height, camera.width)
    cache.put(key, expect.header(), {CHANNEL: np.ascontiguousarray(mask, dtype=np.float32)})
    return mask
