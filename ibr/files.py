"""Input files: each must be a regular file of bounded size, checked before it is opened for reading.

A FIFO blocks ``open`` until something writes to it, and a device such as ``/dev/zero`` never ends: read as
input, either hangs the command or fills memory. `check_regular` stats a path (``os.stat``, never opening it)
and raises `InputError` (or the caller's subclass of it) for anything but a regular file no larger than the
limit of its kind; `read_regular` and `read_text` also read it. The limits (below) are far above any real
input: they stop a runaway file, a special file being caught by the regular-file test whatever its size.

A missing file is left to the caller (``FileNotFoundError``), whose message knows how to make it.
"""
from __future__ import annotations

import os
import stat

from ibr.errors import InputError

_MIB = 2 ** 20
_GIB = 2 ** 30
TEXT_LIMIT = 64 * _MIB
"""Largest TOML or JSON document read (scene, suite, baseline): room for suites and baselines of many runs."""
XML_LIMIT = 256 * _MIB
"""Largest Mitsuba XML file (the main scene or an include), which may list many shapes inline."""
PLUGIN_LIMIT = 16 * _MIB
"""Largest strategy plugin (Python source)."""
DATA_LIMIT = 64 * _GIB
"""Largest mesh, texture or other file a scene names, and largest EXR image read: above a cube map at the
largest face size the harness renders, uncompressed."""

_KINDS = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISDIR, "a directory"), (stat.S_ISSOCK, "a socket"))


def _check(st: os.stat_result, path, what: str, limit: int, error: type[InputError]) -> None:
    if not stat.S_ISREG(st.st_mode):
        kind = next((name for test, name in _KINDS if test(st.st_mode)), "not a plain file")
        raise error(f"{path}: {what} is {kind}, not a regular file; pass a regular file")
    if st.st_size > limit:
        raise error(f"{path}: {what} is {st.st_size} bytes, more than the {_size(limit)} allowed for it; "
                    "pass the right file")


def _size(n: int) -> str:
    return f"{n / _GIB:g} GiB" if n >= _GIB else f"{n / _MIB:g} MiB" if n >= _MIB else f"{n} bytes"


def check_regular(path, *, what: str, limit: int, error: type[InputError] = InputError) -> None:
    """Raise ``error`` (`InputError` or a subclass: a caller's own type) unless ``path`` (followed through
    symbolic links) is a regular file of at most ``limit`` bytes; ``what`` names it in the message ("baseline",
    "plugin"). Nothing is opened; a missing file raises ``FileNotFoundError``."""
    _check(os.stat(path), path, what, limit, error)


def read_regular(path, *, what: str, limit: int, error: type[InputError] = InputError) -> bytes:
    """The bytes of ``path`` after `check_regular`."""
    check_regular(path, what=what, limit=limit, error=error)
    # Opened without blocking and checked again through the descriptor: a FIFO swapped in after the stat
    # can neither block the open nor be read.
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    with open(fd, "rb") as f:
        _check(os.fstat(f.fileno()), path, what, limit, error)
        return f.read()


def read_text(path, *, what: str, limit: int, error: type[InputError] = InputError) -> str:
    """The UTF-8 text of ``path`` after `check_regular`, newlines translated as ``Path.read_text`` does."""
    data = read_regular(path, what=what, limit=limit, error=error)
    return data.decode("utf-8").replace("\r\n", "\n").replace("\r", "\n")
