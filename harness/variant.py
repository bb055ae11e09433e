"""Choosing the Mitsuba variant: ``llvm_ad_rgb`` when it really renders here, else ``scalar_rgb``."""
from __future__ import annotations

import subprocess
import sys
import warnings

from harness.errors import UserError

PREFERRED = "llvm_ad_rgb"
FALLBACK = "scalar_rgb"

# A bad libLLVM aborts the process on the first render (not a Python exception), so the probe
# renders a tiny scene in a child process and only its exit status is trusted.
_PROBE = """
import sys, mitsuba as mi
mi.set_variant(sys.argv[1])
scene = mi.load_dict({"type": "scene", "s": {"type": "sphere"}, "e": {"type": "constant"}})
sensor = mi.load_dict({"type": "perspective", "to_world": mi.ScalarTransform4f().look_at(
    origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]), "film": {"type": "hdrfilm", "width": 8, "height": 8}})
img = mi.render(scene, sensor=sensor, integrator=mi.load_dict({"type": "direct"}), spp=1)
print(float(mi.TensorXf(img).numpy().sum()))
"""

_probed: dict[str, bool] = {}
"""Probe outcome per variant name, for this process."""
_warned: list[str] = []
"""Variants whose fallback warning was already given (warn once per process)."""


def _probe(variant: str) -> bool:
    if variant not in _probed:
        try:
            r = subprocess.run([sys.executable, "-c", _PROBE, variant], capture_output=True, timeout=300)
            _probed[variant] = r.returncode == 0
        except subprocess.TimeoutExpired:
            _probed[variant] = False
    return _probed[variant]


def resolve_variant(requested: str | None = None) -> str:
    """Pick, activate (``mi.set_variant``) and return the Mitsuba variant.

    Parameters
    ----------
    requested : str or None
        A variant name (the CLI's ``--variant``); used as given, without the fallback.
        None picks ``llvm_ad_rgb`` if a probe render in a subprocess succeeds, else
        ``scalar_rgb`` with a warning.
    """
    import mitsuba as mi

    if requested is not None:
        if requested not in mi.variants():
            raise UserError(f"unknown Mitsuba variant {requested!r}; choose one of: " + ", ".join(mi.variants()))
        try:
            mi.set_variant(requested)
        except (ImportError, AttributeError, RuntimeError) as e:
            raise UserError(f"Mitsuba variant {requested!r} is not usable here ({e}); choose one of: "
                            + ", ".join(mi.variants())) from None
        return requested
    variant = PREFERRED if PREFERRED in mi.variants() and _probe(PREFERRED) else FALLBACK
    if variant == FALLBACK and PREFERRED not in _warned:
        _warned.append(PREFERRED)
        warnings.warn(f"Mitsuba variant {PREFERRED} does not render here (bad or missing libLLVM); "
                      f"using the slow {FALLBACK}: apt-get install libllvm19 to fix", stacklevel=2)
    mi.set_variant(variant)
    return variant
