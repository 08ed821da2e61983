"""Chattering metrics for a sampled control signal u (N, ...) at period dt."""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["total_variation", "mean_abs_rate", "sign_change_frequency"]


def total_variation(u, axis: int = 0):
    """sum_k |u[k+1] - u[k]| along ``axis`` [units of u]."""
    return jnp.sum(jnp.abs(jnp.diff(jnp.asarray(u), axis=axis)), axis=axis)


def mean_abs_rate(u, dt, axis: int = 0):
    """mean_k |u[k+1] - u[k]| / dt [units of u per second]."""
    return jnp.mean(jnp.abs(jnp.diff(jnp.asarray(u), axis=axis)), axis=axis) / dt


def sign_change_frequency(u, dt, axis: int = 0, threshold: float = 0.0):
    """Sign changes of u per second [Hz]; samples with |u| <= threshold are
    ignored by carrying the last non-zero sign (so a hold at 0 is no change)."""
    u = jnp.moveaxis(jnp.asarray(u), axis, 0)
    s = jnp.where(jnp.abs(u) > threshold, jnp.sign(u), 0.0)

    def carry_sign(prev, cur):
        new = jnp.where(cur == 0.0, prev, cur)
        return new, new

    _, held = jax.lax.scan(carry_sign, jnp.zeros_like(s[0]), s)
    changes = jnp.sum((held[1:] * held[:-1]) < 0, axis=0)
    duration = dt * (u.shape[0] - 1)
    return changes / duration
