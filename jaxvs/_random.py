"""Random draws that are the same numbers in every float dtype.

``jax.random.normal(key, shape, float64)`` is not the float32 draw in more
digits: it consumes other bits of the key's stream. A run under
``jax_enable_x64`` would then see other pixel noise, outliers and scenarios
than the same run in float32, and the two could not be compared run for
run. Every draw of the simulator goes through these helpers: drawn in
float32, then cast, so an x64 run is the float32 run in higher precision.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["normal", "uniform"]


def normal(key, shape=(), dtype=None):
    """Standard normal draws (``shape``), drawn in float32 and cast to ``dtype``
    (default: the default float dtype)."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    return jax.random.normal(key, shape, jnp.float32).astype(dtype)


def uniform(key, shape=(), dtype=None, minval=0.0, maxval=1.0):
    """Uniform draws in [minval, maxval): a float32 draw in [0, 1), cast, then
    scaled in ``dtype`` (default: the default float dtype)."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    u = jax.random.uniform(key, shape, jnp.float32).astype(dtype)
    minval, maxval = jnp.asarray(minval, dtype), jnp.asarray(maxval, dtype)
    return minval + u * (maxval - minval)
