"""The one home of the project's compiled loops' settings: numba, with its cache in the user's cache folder.

numba compiles a function at its first call and keeps the machine code on disk. By default it keeps it
beside the source, so every fresh checkout would compile again (seconds for the scoring filters); here it
goes to ``<the user's cache folder>/numba`` (`user_cache_dir`), shared by every checkout, as Dr.Jit keeps its
kernels. ``$NUMBA_CACHE_DIR`` set by the user wins.
"""
from __future__ import annotations

import os
from pathlib import Path


def user_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/ibr-harness``, else ``~/.cache/ibr-harness``: the user's cache folder (XDG base
    directories), shared by every checkout and working folder."""
    xdg = os.environ.get("XDG_CACHE_HOME")
    # The XDG spec: a relative XDG_CACHE_HOME is invalid and is ignored.
    return (Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache") / "ibr-harness"


os.environ.setdefault("NUMBA_CACHE_DIR", str(user_cache_dir() / "numba"))

import numba  # noqa: E402  (reads NUMBA_CACHE_DIR when imported)

jit = numba.njit(cache=True)
"""Compile a function with numba (nopython, cached on disk, single-threaded)."""
