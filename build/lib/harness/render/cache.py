"""A content-addressed cache of rendered images: one EXR per node face and per truth frame, and per frame's
regions (`harness.score.regions`, derived from the frame and its nodes, kept beside them); and one ``.npz`` of arrays
per triangulated node (`harness.render.meshes`).

The key is a sha256 over everything that changes the pixels (see `cache_key`). Entries are
written through a temporary file and renamed into place, so a killed run leaves either a whole
entry or a temporary file; temporary files are never read and are swept when a cache is opened.

Every read is checked against what the caller expects (`Expect`): the ``ibr_cache_key`` header
must equal the key, the ``ibr_kind`` and other identifying header values must match, every
channel must be present with the expected shape, and the caller's value check must pass. An
entry that fails (or cannot be read at all) gives one `CacheWarning` naming its path and the
problem and counts as a miss; the caller re-renders it and its ``put`` overwrites the entry.
The cache only compares header values, never acts on them.
"""
from __future__ import annotations

import hashlib
import os
import time
import warnings
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ibr.atomic import atomic_path
from ibr.errors import InputError
from ibr.exr import CHANNELS, read_channels, write_exr_atomic
from ibr.jit import user_cache_dir
from ibr.node import Node

CACHE_FORMAT = 1
"""Bump when the meaning of an entry changes, so old entries stop matching."""
CACHE_ENV = "IBR_HARNESS_CACHE"
"""The environment variable naming the cache folder (``--cache-dir`` wins over it)."""
TEMP_SUFFIX = ".tmp.exr"
"""Suffix `ibr.exr.write_exr_atomic` gives its temporary files."""
ARRAYS_TEMP_SUFFIX = ".tmp.npz"
"""Suffix of `Cache.put_arrays`' temporary files (`ibr.atomic.atomic_path`'s for an ``.npz`` entry)."""
STALE_TEMP_S = 600.0
"""Age after which a temporary file belongs to a dead writer (a write takes milliseconds)."""


def default_dir() -> Path:
    """``$XDG_CACHE_HOME/ibr-harness``, else ``~/.cache/ibr-harness``: the user's cache folder (XDG base
    directories, `ibr.jit.user_cache_dir`), shared by every checkout and working folder."""
    return user_cache_dir()


class CacheWarning(UserWarning):
    """A cache entry failed its check on read; it is re-rendered and overwritten."""


@dataclass(frozen=True)
class CacheStats:
    """How many entries were found and how many had to be rendered."""

    hits: int = 0
    """Entries read from the cache."""
    misses: int = 0
    """Entries rendered or computed (and stored, if the cache is enabled)."""


@dataclass(frozen=True)
class Expect:
    """What an entry must hold to be used; anything else is a miss."""

    kind: str
    """The entry's ``ibr_kind`` header value (``node-face``, ``truth``)."""
    shape: tuple[int, int]
    """(height, width) of every channel."""
    channels: tuple[str, ...] = CHANNELS
    """Channels that must be present (by default every channel of the codec, `ibr.exr.CHANNELS`)."""
    labels: tuple[tuple[str, str], ...] = ()
    """Further identifying header (name, value) pairs that must match exactly, e.g. the face."""
    check: Callable[[dict], str | None] | None = None
    """Checks the channel values: returns what is wrong with them (a phrase), or None if usable."""

    def header(self) -> dict:
        """The identifying header values an entry written for this expectation carries."""
        return {"ibr_kind": self.kind, **dict(self.labels)}

    def problem(self, key: str, header: dict, channels: dict) -> str | None:
        """What makes the entry unusable as ``key``'s, or None if it is what was expected."""
        if header.get("ibr_cache_key") != key:
            return "it was stored under another key (a copied or misplaced file)"
        for name, value in self.header().items():
            if header.get(name) != value:
                # any type may be stored there: keep the warning to one short line
                shown = " ".join(repr(header.get(name)).split())[:40]
                return f"header {name} is {shown}, expected {value!r}"
        missing = [c for c in self.channels if c not in channels]
        if missing:
            return f"missing channel(s) {', '.join(missing)}"
        wrong = sorted({channels[c].shape for c in self.channels} - {self.shape})
        if wrong:
            h, w = self.shape
            return f"channels of {' and '.join(f'{s[-1]}x{s[0]}' for s in wrong)} pixels, expected {w}x{h}"
        return self.check(channels) if self.check is not None else None


def cache_key(**parts) -> str:
    """sha256 (hex) of the parts, in name order; floats enter by ``repr`` so no digit is lost."""
    h = hashlib.sha256(f"ibr-harness-cache:{CACHE_FORMAT}".encode())
    for name in sorted(parts):
        h.update(f"\n{name}={parts[name]!r}".encode())
    return h.hexdigest()


class Cache:
    """A folder of EXR entries named by key; ``Cache(None)`` stores nothing and always misses."""

    def __init__(self, root: Path | str | None):
        self.root = None if root is None else Path(root)
        self.stats = CacheStats()
        if self.root is not None:
            self._sweep()

    @classmethod
    def default(cls, cache_dir: Path | str | None = None, *, enabled: bool = True) -> "Cache":
        """The cache at ``cache_dir``, else ``$IBR_HARNESS_CACHE``, else the user's cache folder (`default_dir`)."""
        if not enabled:
            return cls(None)
        return cls(cache_dir or os.environ.get(CACHE_ENV) or default_dir())

    def path(self, key: str) -> Path:
        """Where the entry for ``key`` lives (whether or not it exists)."""
        if self.root is None:
            raise ValueError("a disabled cache has no entry paths; open it with a folder")
        return self.root / key[:2] / f"{key}.exr"

    def get(self, key: str, *, expect: Expect) -> tuple[dict, dict] | None:
        """Header and channels of the entry, or None (counted as a miss).

        None when the entry is absent, and, with one `CacheWarning` naming the file and the
        problem, when it is unreadable or fails ``expect``: the caller re-renders it and its
        `put` overwrites the entry.
        """
        if self.root is not None and self.path(key).is_file():
            path = self.path(key)
            try:
                header, channels = read_channels(path)
            except InputError:  # read_channels' error for a damaged or truncated file
                problem = "not a readable OpenEXR file"
            else:
                problem = expect.problem(key, header, channels)
            if problem is None:
                self.stats = replace(self.stats, hits=self.stats.hits + 1)
                return header, channels
            warnings.warn(f"cache entry {path} ({expect.kind}) is unusable: {problem}; re-rendering it",
                          CacheWarning, stacklevel=2)
        self.stats = replace(self.stats, misses=self.stats.misses + 1)
        return None

    def holds(self, key: str) -> bool:
        """Whether an entry file exists for ``key`` (unchecked and uncounted: `get` checks what it reads)."""
        return self.root is not None and self.path(key).is_file()

    def put(self, key: str, header: dict, channels: dict) -> None:
        """Store an entry atomically (nothing happens for a disabled cache)."""
        if self.root is not None:
            write_exr_atomic(self.path(key), dict(header, ibr_cache_key=key), channels)

    def get_arrays(self, key: str, *, kind: str, check: Callable[[dict], str | None]) -> dict | None:
        """The arrays of an entry that is no image (``.npz``, e.g. a triangulated node), or None.

        None when the entry is absent, and, with one `CacheWarning` naming the file and the problem, when it
        is unreadable, holds another key or kind, or fails ``check`` (which returns what is wrong, or None):
        the caller makes it again and its `put_arrays` overwrites the entry. Pickled objects are never loaded.
        Not counted in `stats`, which counts renders.
        """
        if self.root is None or not self.arrays_path(key).is_file():
            return None
        path = self.arrays_path(key)
        try:
            with open(path, "rb") as fh:  # closed however np.load fails
                loaded = np.load(fh, allow_pickle=False)
                if not isinstance(loaded, np.lib.npyio.NpzFile):  # one bare .npy array
                    raise ValueError("not an archive")
                with loaded as f:
                    arrays = {name: f[name] for name in f.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            problem = f"not a readable .npz file ({type(e).__name__})"
        else:
            stored = {name: str(arrays.pop(name, np.array(""))[()]) for name in ("ibr_cache_key", "ibr_kind")}
            if stored["ibr_cache_key"] != key:
                problem = "it was stored under another key (a copied or misplaced file)"
            elif stored["ibr_kind"] != kind:
                problem = f"it holds a {stored['ibr_kind']!r} entry, expected {kind!r}"
            else:
                problem = check(arrays)
        if problem is None:
            return arrays
        warnings.warn(f"cache entry {path} ({kind}) is unusable: {problem}; making it again", CacheWarning,
                      stacklevel=2)
        return None

    def put_arrays(self, key: str, kind: str, arrays: dict) -> None:
        """Store named arrays as an ``.npz`` entry atomically (nothing happens for a disabled cache)."""
        if self.root is None:
            return
        with atomic_path(self.arrays_path(key)) as tmp, open(tmp, "wb") as f:
            np.savez(f, ibr_cache_key=np.array(key), ibr_kind=np.array(kind), **arrays)

    def arrays_path(self, key: str) -> Path:
        """Where the ``.npz`` entry for ``key`` lives (whether or not it exists)."""
        return self.path(key).with_suffix(".npz")

    def entries(self) -> list[Path]:
        """Whole entries in the cache folder (temporary files excluded)."""
        if self.root is None or not self.root.is_dir():
            return []
        return sorted(p for p in self.root.glob("*/*.exr") if not p.name.startswith("."))

    def temp_files(self) -> list[Path]:
        """Temporary files left in the cache folder (writes in progress or from killed runs)."""
        if self.root is None or not self.root.is_dir():
            return []
        return sorted([*self.root.glob(f"*/.*{TEMP_SUFFIX}"), *self.root.glob(f"*/.*{ARRAYS_TEMP_SUFFIX}")])

    def _sweep(self) -> None:
        now = time.time()
        for p in self.temp_files():
            try:
                if now - p.stat().st_mtime > STALE_TEMP_S:
                    p.unlink()
            except FileNotFoundError:
                pass  # its writer just finished or another process swept it


def node_digest(node: Node) -> str:
    """sha256 of what `harness.score.regions.classify` and the triangulation read of ``node``: its centre, rendered faces, depth, hit mask and normals."""
    h = hashlib.sha256(np.asarray(node.center, dtype=np.float64).tobytes())
    h.update(np.asarray(node.faces, dtype=bool).tobytes())
    for a in (node.depth, node.hit, node.normal):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()
