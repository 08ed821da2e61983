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

Scale: the default floor of column j is relative to A's own diagonal entry
A_jj (`pivot_floor`), not to a mean over the diagonal. The
filters' covariances mix units (m^2, rad^2, (m/s^2)^2: diagonals 1e-8 to
1e2 apart), and a floor taken from the mean would lift every pivot of the
small-unit states. A per-column relative floor is what a factorization of
the Jacobi-scaled matrix D^-1 A D^-1 (D = sqrt(diag A)) with a uniform
floor does, and the rest of the algorithm is invariant to that scaling in
floating point (van der Sluis), so the factorization needs no explicit
scaling: it is scale-aware by construction.

Two forms of the same algorithm, picked for the default backend
(``jax.default_backend()``) when the program is traced:

- CPU: the column loops above. A loop iteration costs ~0.1 us there and
  the compiled program stays small (measured: a 6x6 factorization and two
  solves in 1.8 us at batch 1; unrolled, 3.4 us and 2x the compile).
- GPU (and any other backend): for n <= UNROLL_MAX the same recursions
  unrolled into straight-line column arithmetic (static slices, no dots and
  no loop), which XLA fuses into a few kernels. A loop there launches its
  body's kernels once per column (~5 us each), and the frame step's program
  holds ~25 while loops, most of them these.

The two agree to float rounding (they sum in another order;
tests/test_estimation.py checks both on CPU). The choice is made at trace
time, not with ``jax.lax.platform_dependent``: that traces, differentiates
and lowers both forms into every program (17 % of the tuner's gradient
program, and a ``cond`` per factorization for partial evaluation to walk),
for a branch the compiler then drops. A program traced for the default
backend and run on another device (``jax.device_put`` to the CPU under a
GPU default) runs the other form: the same numbers to rounding, slower.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools

import jax
import jax.numpy as jnp

__all__ = ["form", "FORMS", "cholesky", "solve_lower", "solve_upper", "cho_solve", "pivot_floor", "lstsq", "UNROLL_MAX",
           "RELATIVE_PIVOT_FLOOR"]

#: Largest n unrolled off CPU (the loop filters factor at most 8x8 per frame).
UNROLL_MAX = 12
#: The forms a program can be traced with: None (per backend, above),
#: "looped" or "unrolled" (for tests and benchmarks: the GPU form on a CPU).
FORMS = (None, "looped", "unrolled")
_FORM: contextvars.ContextVar = contextvars.ContextVar("jaxvs_linalg_form", default=None)


@contextlib.contextmanager
def form(name: str | None):
    """Trace the factorizations inside this block in ``name``'s form (one of
    `FORMS`); scoped to the block and the thread (a context variable,
    not module state). A function already jitted keeps the form it was
    traced with."""
    if name not in FORMS:
        raise ValueError(f"jaxvs._linalg.form must be one of {FORMS}, got {name!r}")
    token = _FORM.set(name)
    try:
        yield
    finally:
        _FORM.reset(token)


def _per_backend(looped, unrolled, n, *args):
    """``looped(*args)`` for a CPU default backend, ``unrolled(*args)``
    otherwise (for n <= UNROLL_MAX), unless `form` chose one.

    Each form is called as a jitted function of its own: traced once per
    shape and dtype, its jaxpr is reused by every call of that shape in a
    trace (the loop's frame step factorizes a dozen 6x6 and 18x18 matrices),
    and JAX's differentiation and batching rules, which cache on that
    jaxpr, run once for it instead of once per call. XLA inlines the calls,
    so the compiled program and its numbers are the same (the golden set
    bit for bit). Measured on 2 cores: tracing the tuner's value and
    gradient 9.6-10.1 s -> 8.1 s, the forward loop 0.83 -> 0.76 s."""
    chosen = _FORM.get()
    if chosen is None:
        chosen = "looped" if jax.default_backend() == "cpu" else "unrolled"
    fun = looped if n > UNROLL_MAX or chosen == "looped" else unrolled
    return _jitted(fun)(*args)


@functools.cache
def _jitted(fun):
    return jax.jit(fun)  # one wrapper per form function: the module's few, kept for the process


#: A pivot below this fraction of its own diagonal entry marks a degenerate
#: direction: about 10 units in the last place of each format (float64, float32).
RELATIVE_PIVOT_FLOOR = {"float64": 1e-12, "float32": 1e-7}


def pivot_floor(A):
    """Default pivot floors (n,): `RELATIVE_PIVOT_FLOOR` of the format
    times |A_jj| for each column j, and > 0 (scale-aware: each state's floor is
    in its own units)."""
    rel = RELATIVE_PIVOT_FLOOR["float64" if A.dtype == jnp.float64 else "float32"]
    return jnp.maximum(rel * jnp.abs(jnp.diagonal(A, axis1=-2, axis2=-1)), jnp.finfo(A.dtype).tiny)


def cholesky(A, floor=None):
    """Lower L with L L^T = A for symmetric A (n, n); pivots below floor lifted.

    ``floor``: a scalar or per-column (n,) pivot floor in A's units (default
    `pivot_floor`, relative to each diagonal entry)."""
    A = jnp.asarray(A)
    if floor is None:
        floor = pivot_floor(A)
    floor = jnp.broadcast_to(jnp.asarray(floor, A.dtype), A.shape[-1:])
    return _per_backend(_cholesky_looped, _cholesky_unrolled, A.shape[-1], A, floor)


def _cholesky_looped(A, floor):
    """`cholesky` as a loop over the columns (the CPU form)."""
    n = A.shape[-1]
    idx = jnp.arange(n)

    def column(j, L):
        # v = A[:, j] - L[:, :j] @ L[j, :j]  (columns >= j of L are still 0)
        v = A[:, j] - L @ L[j]
        pivot = v[j]
        # A pivot at or below the floor marks a degenerate direction: lift it
        # to the floor and decouple it (zero sub-column), so nothing blows up.
        degenerate = pivot <= floor[j]
        d = jnp.sqrt(jnp.maximum(pivot, floor[j]))
        below = jnp.where(degenerate, 0.0, v / d)
        col = jnp.where(idx > j, below, jnp.where(idx == j, d, 0.0))
        return L.at[:, j].set(col)

    return jax.lax.fori_loop(0, n, column, jnp.zeros_like(A))


def _cholesky_unrolled(A, floor):
    """`cholesky` unrolled: column j is A[:, j] minus the sum over k < j
    of L[:, k] L[j, k], each a static slice (the GPU form)."""
    n = A.shape[-1]
    idx = jnp.arange(n)
    cols = []
    for j in range(n):
        v = A[:, j]
        for k in range(j):
            v = v - cols[k] * cols[k][j]
        pivot = v[j]
        degenerate = pivot <= floor[j]
        d = jnp.sqrt(jnp.maximum(pivot, floor[j]))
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


def lstsq(A, b):
    """x minimizing |A x - b| for A (m, n), m >= n, b (m,), by Householder QR
    (no normal equations: the error grows with cond(A), not cond(A)^2).

    In plain jnp ops like the rest of this module (a loop over the columns;
    unrolled off CPU for n <= UNROLL_MAX). A rank-deficient A gets a
    non-finite x in the null directions (a caller checks ``isfinite``)."""
    A = jnp.asarray(A)
    b = jnp.asarray(b, A.dtype)
    if A.ndim != 2 or A.shape[0] < A.shape[1] or b.shape != A.shape[:1]:
        raise ValueError(f"lstsq needs A (m, n) with m >= n and b (m,), got {A.shape} and {b.shape}")
    Rb = _per_backend(_householder_looped, _householder_unrolled, A.shape[1], jnp.concatenate([A, b[:, None]], 1))
    n = A.shape[1]
    return solve_upper(Rb[:n, :n], Rb[:n, n])


def _reflect(M, j):
    """M with the Householder reflection that zeroes column j below row j applied
    (rows < j untouched). Returns the new M."""
    m = M.shape[0]
    rows = jnp.arange(m)
    x = jnp.where(rows >= j, M[:, j], 0.0)
    alpha = jnp.sqrt(jnp.sum(x * x))
    sign = jnp.where(x[j] < 0, -1.0, 1.0)
    v = x.at[j].add(sign * alpha)  # v = x + sign(x_j) |x| e_j: no cancellation
    vv = jnp.sum(v * v)
    beta = jnp.where(vv > 0, 2.0 / jnp.where(vv > 0, vv, 1.0), 0.0)
    return M - beta * v[:, None] * (v @ M)[None, :]


def _householder_looped(M):
    return jax.lax.fori_loop(0, M.shape[1] - 1, lambda j, M: _reflect(M, j), M)


def _householder_unrolled(M):
    for j in range(M.shape[1] - 1):
        M = _reflect(M, j)
    return M
