"""The one home of the project's compiled loops' settings: numba, with its cache in the user's cache folder.

numba compiles a function at its first call and keeps the machine code on disk. By default it keeps it
beside the source, so every fresh checkout would compile again (seconds for the scoring filters); here it
goes to ``<the user's cache folder>/numba`` (`user_cache_dir`), shared by every checkout, as Dr.Jit keeps its
kernels. ``$NUMBA_CACHE_DIR`` set by the user wins.

Some modules call a compiled function at import, so what would break numba breaks every command before its
arguments are read: here it does not. A numba variable numba cannot use (``NUMBA_NUM_THREADS=0``, a value it
cannot parse) is an `InputError` naming it, raised before numba runs with it; a bad file in the cache folder
(garbage, truncated) is removed with one `JitCacheWarning`, and its function compiled again.
"""
from __future__ import annotations

import os
import re
import warnings
from pathlib import Path

from ibr.errors import InputError


def user_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/ibr-harness``, else ``~/.cache/ibr-harness``: the user's cache folder (XDG base
    directories), shared by every checkout and working folder."""
    xdg = os.environ.get("XDG_CACHE_HOME")
    # The XDG spec: a relative XDG_CACHE_HOME is invalid and is ignored.
    return (Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache") / "ibr-harness"


_UNPARSED = re.compile(r"Environment variable '(\w+)' is defined but its associated value '(.*)' could not be parsed",
                       re.DOTALL)
"""numba's warning for a variable of its own whose value it ignores."""


def _import_numba():
    """numba, imported; InputError for ``NUMBA_NUM_THREADS`` below 1 (numba's import raises) or any numba variable
    numba cannot parse (it warns, with a traceback, and runs without it)."""
    threads = os.environ.get("NUMBA_NUM_THREADS")
    if threads is not None:
        try:
            usable = int(threads) >= 1
        except ValueError:
            usable = False
        if not usable:
            raise InputError(f"$NUMBA_NUM_THREADS is {threads!r}, not a number of threads >= 1; unset it or set it "
                             "to one such as 2")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        import numba
    for w in caught:
        bad = _UNPARSED.match(str(w.message))
        if bad:
            reason = str(w.message).strip().splitlines()[-1]
            raise InputError(f"${bad[1]} is {bad[2]!r}, a value numba cannot use ({reason}); unset it or fix it")
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)  # the others, to the caller's filters
    return numba


os.environ.setdefault("NUMBA_CACHE_DIR", str(user_cache_dir() / "numba"))
numba = _import_numba()  # reads NUMBA_CACHE_DIR when imported

from numba.core.caching import FunctionCache  # noqa: E402


class JitCacheWarning(UserWarning):
    """A compiled function's files in numba's cache folder could not be read; they were removed."""


class _Cache(FunctionCache):
    """numba's disk cache of one function, which a bad file does not break.

    numba unpickles a function's index (``.nbi``) and code (``.nbc``) files unchecked, so garbage or a truncated
    file raises at every first call. Here the function's files are removed instead (only names of its own, in a
    folder inside ``$NUMBA_CACHE_DIR``, without following links), and it compiles again and stores fresh ones.
    """

    def load_overload(self, sig, target_context):
        try:
            return super().load_overload(sig, target_context)
        except Exception as e:  # noqa: BLE001 (unpickling a bad file raises anything: UnpicklingError, EOFError, ...)
            self._discard(e)
            return None

    def _discard(self, error: Exception) -> None:
        """Remove this function's files, or, where that fails, cache nothing for it in this process; warn once."""
        index = Path(self._cache_file._index_path)  # numba names a function's files nowhere public
        folder = Path(os.path.realpath(index.parent))
        ours = re.compile(re.escape(index.name) + "|" + re.escape(index.stem) + r"\.\d+\.nbc")
        problem = f"{type(error).__name__}: {' '.join(str(error).split())[:80]}".rstrip(": ")
        try:
            if not folder.is_relative_to(os.path.realpath(numba.config.CACHE_DIR)):
                raise OSError(f"{folder} is outside $NUMBA_CACHE_DIR")
            for entry in os.scandir(folder):
                if ours.fullmatch(entry.name):
                    os.unlink(entry.path)  # a link goes, not what it points to
        except OSError as e:
            self.disable()
            what = f"cannot remove it ({e}), so it compiles at every start; delete {folder}"
        else:
            what = "removed it; compiling again"
        # Filed under the index file with no line, so the warning is one line: the file and what happened.
        warnings.warn_explicit(f"numba's cache of {self._py_func.__qualname__} is unreadable ({problem}); {what}",
                               JitCacheWarning, str(folder / index.name), 0, module=__name__)


def jit(func):
    """``func`` compiled with numba (nopython, single-threaded), its machine code cached on disk (`_Cache`)."""
    dispatcher = numba.njit(func)
    dispatcher._cache = _Cache(func)  # numba.njit(cache=True), with a cache class numba has no option for
    return dispatcher
