"""The strategy registry in tests (a helper module: test modules import it, it imports no test module).

The registry is the process's: the tests that register strategies put it back with `registry_scope`, and take
a strategy out with `unregister`.
"""
from __future__ import annotations

from ibr import strategies
from ibr.strategies import registry_scope

__all__ = ["registry_scope", "unregister"]


def unregister(name: str) -> None:
    """Take strategy ``name`` out of the registry (`InputError` if none is registered under it)."""
    strategies.get(name)
    del strategies._REGISTRY[name]
