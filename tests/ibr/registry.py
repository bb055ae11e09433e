"""The strategy registry in tests (a helper module: test modules import it, it imports no test module).

The registry is the process's, and `ibr.strategies` has no way to take a strategy out again (a plugin's
strategy stays for the process's life), so the tests that register strategies put it back here.
"""
from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from ibr import strategies


@contextmanager
def registry_scope() -> Iterator[None]:
    """The registry as it was before the block when the block ends: whatever was registered inside it is gone,
    whatever was unregistered is back, in its old place."""
    before = dict(strategies._REGISTRY)
    try:
        yield
    finally:
        strategies._REGISTRY.clear()
        strategies._REGISTRY.update(before)


def unregister(name: str) -> None:
    """Take strategy ``name`` out of the registry (`InputError` if none is registered under it)."""
    strategies.get(name)
    del strategies._REGISTRY[name]
