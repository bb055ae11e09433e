"""A package's public names, imported on first use (PEP 562, the way scikit-image's ``lazy_loader`` does it,
with aliases): importing the package, or one light module of it, does not import its heavy modules."""
from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping


def attach(package: str, public: Mapping[str, str]) -> tuple[Callable[[str], object], Callable[[], list[str]], list[str]]:
    """``__getattr__``, ``__dir__`` and ``__all__`` for ``package``'s ``__init__``.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    public : mapping of str to str
        Each public name to ``"module:attribute"``, the module relative to ``package``.
    """
    def __getattr__(name: str) -> object:
        target = public.get(name)
        if target is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module, attr = target.split(":")
        return getattr(importlib.import_module(f"{package}.{module}"), attr)

    def __dir__() -> list[str]:
        return sorted(public)

    return __getattr__, __dir__, sorted(public)
