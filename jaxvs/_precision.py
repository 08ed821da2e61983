"""Full float32 precision for the matrix products of the simulator.

XLA on NVIDIA Ampere/Hopper GPUs (A100, H100, H200) runs float32 matrix
products in TF32 (a 10-bit mantissa) unless asked otherwise. The UKO/KF
covariance algebra does not survive that: on an H200 the Table-1 held-out
runs of ``jaxvs tune`` came back with 20-46 cm tracking RMS (1-2 cm on CPU).
Every public entry point of the loop and the estimator is traced inside
``jax.default_matmul_precision(matmul_precision())``; on CPU this changes
nothing. The precision is fixed when a function is traced (jit caches by it).
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np

_CHOICES = ("highest", "high", "default")
#: The environment variable that sets the precision: highest | high | default.
PRECISION_ENV = "JAXVS_MATMUL_PRECISION"


def matmul_precision() -> str | None:
    """The matmul precision the simulator is traced with, from
    ``JAXVS_MATMUL_PRECISION``: "highest" (true float32 products, the
    default), "high", or None for "default" (XLA's: TF32 on these GPUs;
    faster, and wrong for this filter). Read when a function is traced, so
    a bad value is a ValueError naming the variable there (the CLI checks it
    before any work), never an error at import."""
    value = os.environ.get(PRECISION_ENV, "highest").strip().lower()
    if value not in _CHOICES:
        raise ValueError(f"{PRECISION_ENV} must be one of {_CHOICES}, got {os.environ.get(PRECISION_ENV)!r}")
    return None if value == "default" else value


def full_precision(fn):
    """Trace ``fn`` with `matmul_precision` matrix products."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        precision = matmul_precision()
        if precision is None:
            return fn(*args, **kwargs)
        with jax.default_matmul_precision(precision):
            return fn(*args, **kwargs)

    return wrapper


def default_float():
    """The active default float dtype: float32, or float64 under ``jax_enable_x64``."""
    return jnp.result_type(float)


def as_default_float(tree):
    """``tree`` with every floating-point array leaf cast to `default_float`.

    The loop's carry takes its dtype from the inputs; under ``jax_enable_x64``
    a float32 trajectory next to float64 constants (NumPy defaults, the
    estimator's noise levels) would change dtype inside the scan. The public
    entry points cast their inputs once, so float64 just works and float32
    stays float32. NumPy leaves stay NumPy (host values), Python scalars
    and integer, boolean and key leaves are left alone."""
    dtype = default_float()

    def cast(x):
        if isinstance(x, np.ndarray | np.floating):
            return np.asarray(x, dtype) if np.issubdtype(x.dtype, np.floating) and x.dtype != dtype else x
        if isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating) and x.dtype != dtype:
            return x.astype(dtype)
        return x

    return jax.tree_util.tree_map(cast, tree)
