"""Choosing the Mitsuba variant: ``cuda_ad_rgb`` where a GPU renders, else ``llvm_ad_rgb`` where it
really renders here, else ``scalar_rgb``.

The same probe serves a Dask worker (`harness.render.cluster`): each worker checks, once per process, that
it renders the run's variant before it takes a task.
"""
from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys
import warnings

from harness.errors import UserError

GPU = "cuda_ad_rgb"
"""The variant chosen first, where a CUDA GPU renders it."""
PREFERRED = "llvm_ad_rgb"
"""The CPU variant chosen where no GPU renders."""
FALLBACK = "scalar_rgb"
"""The variant left where neither renders (slow)."""
ORDER = (GPU, PREFERRED)
"""The variants `resolve_variant` tries, best first, before `FALLBACK`."""

# A bad libLLVM aborts the process on the first render (not a Python exception), and a missing GPU
# fails inside Dr.Jit's start-up, so the probe renders a tiny scene in a child process and only its
# exit status is trusted.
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
_running: dict[str, subprocess.Popen] = {}
"""Probes `start_probes` started and nothing has waited for yet, per variant name."""
_warned: list[str] = []
"""Variants whose fallback warning was already given (warn once per process)."""


def _may_have_cuda() -> bool:
    """Whether a CUDA driver may be here: the library Dr.Jit loads (``libcuda``, or the one
    ``DRJIT_LIBCUDA_PATH`` names) or NVIDIA's device node; without either the CUDA probe cannot
    succeed, so it is not started (it would cost every command a probe for nothing)."""
    return (bool(os.environ.get("DRJIT_LIBCUDA_PATH")) or os.path.exists("/dev/nvidiactl")
            or ctypes.util.find_library("cuda") is not None)


def _start(variant: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", _PROBE, variant], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def start_probes() -> None:
    """Start the probes `best_variant` will ask for, in child processes, without waiting for them.

    The command line calls it first, for a command that picks its variant itself, so a probe (an interpreter
    that imports Mitsuba and renders) runs on the other core while the command imports and reads
    its inputs, instead of after them.
    """
    for variant in ORDER:
        if variant not in _probed and variant not in _running and (not variant.startswith("cuda") or _may_have_cuda()):
            _running[variant] = _start(variant)


def renders(variant: str) -> bool:
    """Whether Mitsuba renders with ``variant`` in this environment (a probe render in a child process,
    once per process and variant; one `start_probes` started is waited for)."""
    if variant not in _probed:
        if variant.startswith("cuda") and not _may_have_cuda():
            _probed[variant] = False
            return False
        probe = _running.pop(variant, None) or _start(variant)
        try:
            _probed[variant] = probe.wait(timeout=300) == 0
        except subprocess.TimeoutExpired:
            probe.kill()
            probe.wait()
            _probed[variant] = False
    return _probed[variant]


def best_variant() -> str:
    """The first of `ORDER` that Mitsuba ships and `renders` here, else `FALLBACK`; activates nothing."""
    import mitsuba as mi

    return next((v for v in ORDER if v in mi.variants() and renders(v)), FALLBACK)


def resolve_variant(requested: str | None = None) -> str:
    """Pick, activate (``mi.set_variant``) and return the Mitsuba variant.

    Parameters
    ----------
    requested : str or None
        A variant name (the CLI's ``--variant``); used as given, without the fallback.
        None picks `best_variant`: ``cuda_ad_rgb`` where its probe renders, else ``llvm_ad_rgb``
        where its probe renders, else ``scalar_rgb`` with a warning.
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
    variant = best_variant()
    if variant == FALLBACK and PREFERRED not in _warned:
        _warned.append(PREFERRED)
        warnings.warn(f"Mitsuba variant {PREFERRED} does not render here (bad or missing libLLVM); "
                      f"using the slow {FALLBACK}: apt-get install libllvm19 to fix", stacklevel=2)
    mi.set_variant(variant)
    return variant
