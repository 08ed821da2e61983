"""Small dense linear algebra in plain jnp ops (no LAPACK custom calls).

The filters factor 6x6 to 18x18 matrices per trajectory inside vmapped
scans. jaxlib's batched LAPACK kernels (``jnp.linalg.cholesky`` on CPU)
dispatch the batch to a thread pool from inside XLA's own worker threads,
and that deadlocks here (jax 0.10.2, 2 cores: a vmapped UKO at batch >= 400
hangs in ``jax::ParallelBatchMap`` / ``lapack_dpotrf_ffi`` with 0% CPU).
Column-by-column loops (``fori_loop``, small compiled graphs) avoid the
custom calls, differentiate with plain autodiff and never return NaN: the Cholesky
lifts each pivot below ``floor`` to the floor and decouples that direction
(a modified Cholesky), so a matrix that is not positive definite in
floating point gets a tiny diagonal lift instead of NaN.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["cholesky", "solve_lower", "solve_upper", "cho_solve", "pivot_floor"]


def pivot_floor(A):
    """Default pivot floor: 1e-12 (float64) or 1e-7 (float32) times mean |diag|, > 0."""
    rel = 1e-12 if A.dtype == jnp.float64 else 1e-7
    scale = jnp.mean(jnp.abs(jnp.diagonal(A, axis1=-2, axis2=-1)), axis=-1)
    return jnp.maximum(rel * scale, jnp.finfo(A.dtype).tiny)


def cholesky(A, floor=None):
    """Lower L with L L^T = A for symmetric A (n, n); pivots below floor lifted."""
    A = jnp.asarray(A)
    n = A.shape[-1]
    if floor is None:
        floor = pivot_floor(A)
    idx = jnp.arange(n)

    def column(j, L):
        # v = A[:, j] - L[:, :j] @ L[j, :j]  (columns >= j of L are still 0)
        v = A[:, j] - L @ L[j]
        pivot = v[j]
        # A pivot at or below the floor marks a degenerate direction: lift it
        # to the floor and decouple it (zero sub-column), so nothing blows up.
        degenerate = pivot <= floor
        d = jnp.sqrt(jnp.maximum(pivot, floor))
        below = jnp.where(degenerate, 0.0, v / d)
        col = jnp.where(idx > j, below, jnp.where(idx == j, d, 0.0))
        return L.at[:, j].set(col)

    return jax.lax.fori_loop(0, n, column, jnp.zeros_like(A))


def solve_lower(L, B):
    """X with L X = B (forward substitution); B (n,) or (n, k)."""
    n = L.shape[-1]
    vec = B.ndim == 1
    B = B[:, None] if vec else B

    def row(i, X):
        # rows >= i of X are still 0, so L[i] @ X only sums the solved ones
        return X.at[i].set((B[i] - L[i] @ X) / L[i, i])

    X = jax.lax.fori_loop(0, n, row, jnp.zeros_like(B))
    return X[:, 0] if vec else X


def solve_upper(U, B):
    """X with U X = B (back substitution); B (n,) or (n, k)."""
    n = U.shape[-1]
    vec = B.ndim == 1
    B = B[:, None] if vec else B

    def row(k, X):
        i = n - 1 - k
        return X.at[i].set((B[i] - U[i] @ X) / U[i, i])

    X = jax.lax.fori_loop(0, n, row, jnp.zeros_like(B))
    return X[:, 0] if vec else X


def cho_solve(L, B):
    """X with (L L^T) X = B."""
    return solve_upper(L.T, solve_lower(L, B))
