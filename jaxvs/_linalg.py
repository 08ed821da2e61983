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

Two forms of the same algorithm, picked per backend when the program is
lowered (``jax.lax.platform_dependent``):

- CPU: the column loops above. A loop iteration costs ~0.1 us there and
  the compiled program stays small (measured: a 6x6 factorization and two
  solves in 1.8 us at batch 1; unrolled, 3.4 us and 2x the compile).
- GPU (and any other backend): for n <= UNROLL_MAX the same recursions
  unrolled into straight-line column arithmetic (static slices, no dots and
  no loop), which XLA fuses into a few kernels. A loop there launches its
  body's kernels once per column (~5 us each), and the frame step's program
  holds ~25 while loops, most of them these.

The two agree to float rounding (they sum in another order;
tests/test_estimation.py checks both on CPU).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["cholesky", "solve_lower", "solve_upper", "cho_solve", "pivot_floor", "UNROLL_MAX"]

#: Largest n unrolled off CPU (the loop filters factor at most 8x8 per frame).
UNROLL_MAX = 12
#: Which form a program traced from now on uses: None (per backend, above),
#: "looped" or "unrolled" (for tests and benchmarks: the GPU form on a CPU).
#: Read at trace time; a function already jitted keeps the form it was traced with.
FORM: str | None = None


def _per_backend(looped, unrolled, n, *args):
    """``looped(*args)`` on CPU, ``unrolled(*args)`` elsewhere (for n <= UNROLL_MAX)."""
    if FORM not in (None, "looped", "unrolled"):
        raise ValueError(f"jaxvs._linalg.FORM must be None, 'looped' or 'unrolled', got {FORM!r}")
    if n > UNROLL_MAX or FORM == "looped":
        return looped(*args)
    if FORM == "unrolled":
        return unrolled(*args)
    return jax.lax.platform_dependent(*args, cpu=looped, default=unrolled)


def pivot_floor(A):
    """Default pivot floor: 1e-12 (float64) or 1e-7 (float32) times mean |diag|, > 0."""
    rel = 1e-12 if A.dtype == jnp.float64 else 1e-7
    scale = jnp.mean(jnp.abs(jnp.diagonal(A, axis1=-2, axis2=-1)), axis=-1)
    return jnp.maximum(rel * scale, jnp.finfo(A.dtype).tiny)


def cholesky(A, floor=None):
    """Lower L with L L^T = A for symmetric A (n, n); pivots below floor lifted."""
    A = jnp.asarray(A)
    if floor is None:
        floor = pivot_floor(A)
    floor = jnp.asarray(floor, A.dtype)
    return _per_backend(_cholesky_looped, _cholesky_unrolled, A.shape[-1], A, floor)


def _cholesky_looped(A, floor):
    """:func:`cholesky` as a loop over the columns (the CPU form)."""
    n = A.shape[-1]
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


def _cholesky_unrolled(A, floor):
    """:func:`cholesky` unrolled: column j is A[:, j] minus the sum over k < j
    of L[:, k] L[j, k], each a static slice (the GPU form)."""
    n = A.shape[-1]
    idx = jnp.arange(n)
    cols = []
    for j in range(n):
        v = A[:, j]
        for k in range(j):
            v = v - cols[k] * cols[k][j]
        pivot = v[j]
        degenerate = pivot <= floor
        d = jnp.sqrt(jnp.maximum(pivot, floor))
        below = jnp.where(degenerate, 0.0, v / d)
        cols.append(jnp.where(idx > j, below, jnp.where(idx == j, d, 0.0)))
    return jnp.stack(cols, axis=-1)


def _as_matrix(B):
    B = jnp.asarray(B)
    return (B[:, None], True) if B.ndim == 1 else (B, False)


def solve_lower(L, B):
    """X with L X = B (forward substitution); B (n,) or (n, k)."""
    B, vec = _as_matrix(B)
    X = _per_backend(_solve_lower_looped, _solve_lower_unrolled, L.shape[-1], L, B)
    return X[:, 0] if vec else X


def _solve_lower_unrolled(L, B):
    rows = []
    for i in range(L.shape[-1]):
        r = B[i]
        for k in range(i):
            r = r - L[i, k] * rows[k]
        rows.append(r / L[i, i])
    return jnp.stack(rows)


def _solve_upper_unrolled(U, B):
    n = U.shape[-1]
    rows = [None] * n
    for i in reversed(range(n)):
        r = B[i]
        for k in range(i + 1, n):
            r = r - U[i, k] * rows[k]
        rows[i] = r / U[i, i]
    return jnp.stack(rows)


def _solve_lower_looped(L, B):
    n = L.shape[-1]

    def row(i, X):
        # rows >= i of X are still 0, so L[i] @ X only sums the solved ones
        return X.at[i].set((B[i] - L[i] @ X) / L[i, i])

    return jax.lax.fori_loop(0, n, row, jnp.zeros_like(B))


def solve_upper(U, B):
    """X with U X = B (back substitution); B (n,) or (n, k)."""
    B, vec = _as_matrix(B)
    X = _per_backend(_solve_upper_looped, _solve_upper_unrolled, U.shape[-1], U, B)
    return X[:, 0] if vec else X


def _solve_upper_looped(U, B):
    n = U.shape[-1]

    def row(k, X):
        i = n - 1 - k
        return X.at[i].set((B[i] - U[i] @ X) / U[i, i])

    return jax.lax.fori_loop(0, n, row, jnp.zeros_like(B))


def cho_solve(L, B):
    """X with (L L^T) X = B."""
    return solve_upper(L.T, solve_lower(L, B))
