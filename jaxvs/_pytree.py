"""Dataclass pytrees whose checks run when a user builds one, never when JAX does.

``jax.tree_util.register_dataclass`` rebuilds a container through its
``__init__`` on every unflatten (``tree_map``, ``vmap``, ``grad``'s
cotangents, jit outputs), so checks in ``__post_init__`` fired on zeros,
stacked batches and tracers, and synced the host on every jit output.
`pytree_dataclass` registers the same fields (``metadata=dict(static=True)``
marks the static ones) with an unflatten that sets the fields without calling
``__init__``: like Equinox's ``__check_init__``, a container's checks run on
construction by user code (the boundary where values enter) and tree
operations see a plain container.
"""

from __future__ import annotations

import dataclasses

import jax

__all__ = ["pytree_dataclass"]


def pytree_dataclass(cls):
    """Register the frozen dataclass ``cls`` as a pytree (data fields are
    children, ``static`` fields the treedef's aux data) whose unflatten skips
    ``__init__`` / ``__post_init__``. Returns ``cls``."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"pytree_dataclass needs a dataclass, got {cls!r}")
    fields = [f for f in dataclasses.fields(cls) if f.init]
    data = tuple(f.name for f in fields if not f.metadata.get("static", False))
    meta = tuple(f.name for f in fields if f.metadata.get("static", False))
    keys = tuple(jax.tree_util.GetAttrKey(n) for n in data)

    def flatten_with_keys(obj):
        return [(k, getattr(obj, n)) for k, n in zip(keys, data)], tuple(getattr(obj, n) for n in meta)

    def flatten(obj):
        return [getattr(obj, n) for n in data], tuple(getattr(obj, n) for n in meta)

    def unflatten(aux, children):
        obj = object.__new__(cls)
        for n, v in zip(data, children):
            object.__setattr__(obj, n, v)
        for n, v in zip(meta, aux):
            object.__setattr__(obj, n, v)
        return obj

    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)
    return cls
