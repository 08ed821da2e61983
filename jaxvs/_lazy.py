"""A module attribute that moved elsewhere, kept importable and loaded on first use."""

from __future__ import annotations

import importlib

__all__ = ["moved_names"]


def moved_names(module: str, target: str, names):
    """A module ``__getattr__`` for ``module`` that returns ``names`` from
    ``target`` (imported on first use) and raises AttributeError otherwise."""
    names = frozenset(names)

    def __getattr__(name):
        if name in names:
            return getattr(importlib.import_module(target), name)
        raise AttributeError(f"module {module!r} has no attribute {name!r}")

    return __getattr__
