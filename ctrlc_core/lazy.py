"""Names a module re-exports from submodules that import heavy packages (torch) on first use."""

from __future__ import annotations

import importlib
from collections.abc import Callable


def lazy_exports(module_name: str, package: str, names: dict[str, str]) -> tuple[Callable, Callable]:
    """``names``: exported name -> submodule relative to ``package`` (e.g. ``"model.checkpoint"``).
    -> (``__getattr__``, ``__dir__``) for the module ``module_name`` (PEP 562): a name is
    imported from its submodule when first asked for."""
    module = importlib.import_module(module_name)

    def __getattr__(name: str):
        if name in names:
            return getattr(importlib.import_module(f".{names[name]}", package), name)
        raise AttributeError(f"module {module_name!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted(set(vars(module)) | set(names))

    return __getattr__, __dir__


__all__ = ["lazy_exports"]
