"""The one home of the harness's compiled loops' settings: numba, with its cache in the user's cache folder.

numba compiles a function at its first call and keeps the machine code on disk. By default it keeps it
beside the source, so every fresh checkout would compile again (a few seconds for the scoring filters); here
it goes to ``<the user's cache folder>/numba`` (`harness.cache.default_dir`), shared by every checkout, as
Dr.Jit keeps its kernels. ``$NUMBA_CACHE_DIR`` set by the user wins.
"""
from __future__ import annotations

import os

from harness.cache import default_dir

os.environ.setdefault("NUMBA_CACHE_DIR", str(default_dir() / "numba"))

import numba  # noqa: E402  (reads NUMBA_CACHE_DIR when imported)

jit = numba.njit(cache=True)
"""Compile a function with numba (nopython, cached on disk, single-threaded)."""
