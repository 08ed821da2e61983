"""Full float32 precision for the matrix products of the simulator.

XLA on NVIDIA Ampere/Hopper GPUs (A100, H100, H200) runs float32 matrix
products in TF32 (a 10-bit mantissa) unless asked otherwise. The UKO/KF
covariance algebra does not survive that: on an H200 the Table-1 held-out
runs of ``jaxvs tune`` came back with 20-46 cm tracking RMS (1-2 cm on CPU).
Every public entry point of the loop and the estimator is traced inside
``jax.default_matmul_precision(MATMUL_PRECISION)``; on CPU this changes
nothing. The precision is fixed when a function is traced (jit caches by it).
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np

_CHOICES = ("highest", "high", "default")
_env = os.environ.get("JAXVS_MATMUL_PRECISION", "highest").strip().lower()
if _env not in _CHOICES:
    raise ValueError(f"JAXVS_MATMUL_PRECISION must be one of {_CHOICES}, got {_env!r}")
#: The matmul precision the simulator is traced with: "highest" (true
#: float32 products, the default) or None for XLA's default (TF32 on these
#: GPUs; faster, and wrong for this filter). Set by the environment variable
#: ``JAXVS_MATMUL_PRECISION`` = highest | high | default at import.
MATMUL_PRECISION = None if _env == "default" else _env


def full_precision(fn):
    """Trace ``fn`` with `MATMUL_PRECISION` matrix products."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if MATMUL_PRECISION is None:
            return fn(*args, **kwargs)
        with jax.default_matmul_precision(MATMUL_PRECISION):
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
