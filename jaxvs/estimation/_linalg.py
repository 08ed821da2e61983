"""Small dense linear algebra in plain jnp ops (no LAPACK custom calls).

The filters factor 6x6 to 18x18 matrices per trajectory inside vmapped
scans. jaxlib's batched LAPACK kernels (``jnp.linalg.cholesky`` on CPU)
dispatch the batch to a thread pool from inside XLA's own worker threads,
and that deadlocks here (jax 0.10.2, 2 cores: a vmapped UKO at batch >= 400
hangs in ``jax::ParallelBatchMap`` / ``lapack_dpotrf_ffi`` with 0% CPU).
Unrolled column algorithms on static sizes avoid the custom calls, fuse on
GPU, differentiate with plain autodiff and never return NaN: the Cholesky
clamps each pivot to ``floor`` (a modified Cholesky), so a matrix that is
not positive definite in floating point gets a tiny diagonal lift instead.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["cholesky", "solve_lower", "solve_upper", "cho_solve", "pivot_floor"]


def pivot_floor(A):
    """Default pivot floor: 1e-12 (float64) or 1e-7 (float32) times mean |diag|, > 0."""
    rel = 1e-12 if A.dtype == jnp.float64 else 1e-7
    scale = jnp.mean(jnp.abs(jnp.diagonal(A, axis1=-2, axis2=-1)), axis=-1)
    return jnp.maximum(rel * scale, jnp.finfo(A.dtype).tiny)


def cholesky(A, floor=None):
    """Lower L with L L^T = A for symmetric A (n, n); pivots clamped to >= floor."""
    A = jnp.asarray(A)
    n = A.shape[-1]
    if floor is None:
        floor = pivot_floor(A)
    cols = []
    for j in range(n):
        # v = A[j:, j] - L[j:, :j] @ L[j, :j]
        v = A[j:, j]
        if j:
            Lp = jnp.stack(cols, axis=-1)  # (n, j)
            v = v - Lp[j:] @ Lp[j]
        d = jnp.sqrt(jnp.maximum(v[0], floor))
        col = jnp.concatenate([jnp.zeros((j,), A.dtype), d[None], v[1:] / d])
        cols.append(col)
    return jnp.stack(cols, axis=-1)


def solve_lower(L, B):
    """X with L X = B (forward substitution); B (n,) or (n, k)."""
    n = L.shape[-1]
    vec = B.ndim == 1
    B = B[:, None] if vec else B
    rows = []
    for i in range(n):
        r = B[i]
        if i:
            r = r - L[i, :i] @ jnp.stack(rows)
        rows.append(r / L[i, i])
    X = jnp.stack(rows)
    return X[:, 0] if vec else X


def solve_upper(U, B):
    """X with U X = B (back substitution); B (n,) or (n, k)."""
    n = U.shape[-1]
    vec = B.ndim == 1
    B = B[:, None] if vec else B
    rows = [None] * n
    for i in reversed(range(n)):
        r = B[i]
        if i < n - 1:
            r = r - U[i, i + 1 :] @ jnp.stack(rows[i + 1 :])
        rows[i] = r / U[i, i]
    X = jnp.stack(rows)
    return X[:, 0] if vec else X


def cho_solve(L, B):
    """X with (L L^T) X = B."""
    return solve_upper(L.T, solve_lower(L, B))
