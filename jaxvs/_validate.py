"""Boundary checks shared by the public API: clear ValueErrors naming the argument.

They run outside ``jit`` on concrete values; on tracers (inside ``jit``/``vmap``)
value checks are skipped and only static shapes are checked, which is the
documented contract of every public function.
"""

from __future__ import annotations

from typing import Sequence

import jax
import numpy as np


def is_concrete(x) -> bool:
    """True for Python/NumPy numbers and arrays whose values are known now."""
    if isinstance(x, jax.core.Tracer):
        return False
    return isinstance(x, (int, float, np.ndarray, np.number, jax.Array))


def shape_of(x) -> tuple:
    return tuple(np.shape(x))


def check_shape(name: str, x, shape: Sequence[int | None]) -> None:
    """Raise ValueError unless x has ``shape`` (None matches any length)."""
    got = shape_of(x)
    if len(got) != len(shape) or any(s is not None and g != s for g, s in zip(got, shape)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{name} must have shape {want}, got {got}")


def check_finite(name: str, x) -> None:
    if is_concrete(x) and not np.all(np.isfinite(np.asarray(x))):
        raise ValueError(f"{name} must be finite, got {np.asarray(x)!r}")


def check_positive(name: str, x, *, allow_zero: bool = False) -> None:
    """Finite and > 0 (>= 0 with allow_zero), elementwise; skipped on tracers."""
    if not is_concrete(x):
        return
    arr = np.asarray(x, dtype=float)
    check_finite(name, arr)
    bad = arr < 0 if allow_zero else arr <= 0
    if np.any(bad):
        rel = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be {rel}, got {arr!r}")


def check_choice(name: str, value, choices: Sequence[str]) -> None:
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; choose one of {', '.join(map(repr, choices))}")


def check_int(name: str, value, *, minimum: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")


#: The paper's 5 task axes (jaxvs.control.AXES; kept here so the control
#: modules and the loaders share one per-axis check).
TASK_AXES = ("x", "y", "z", "A", "B")


def per_axis(name: str, value):
    """``value`` as per-axis values (..., 5) over `TASK_AXES`: a scalar
    is broadcast; concrete inputs become float64 NumPy (exported values stay
    exact: Table 1's 0.13 stays 0.13), traced inputs stay JAX arrays.
    ValueError naming ``name`` for any other shape."""
    import jax.numpy as jnp

    n = len(TASK_AXES)
    concrete = is_concrete(value) or (isinstance(value, (list, tuple)) and all(is_concrete(v) for v in value))
    arr = np.asarray(value, dtype=float) if concrete else jnp.asarray(value)
    if arr.ndim == 0:
        arr = np.full((n,), arr) if isinstance(arr, np.ndarray) else jnp.broadcast_to(arr, (n,))
    if arr.shape[-1:] != (n,):
        raise ValueError(f"{name} must be a scalar or have shape (5,) (axes {TASK_AXES}), got {arr.shape}")
    return arr
