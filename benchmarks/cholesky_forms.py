"""Batched Cholesky: the library's (``jax.lax.linalg.cholesky``: cuSolver on a
GPU, LAPACK on a CPU) against jaxvs' unrolled and looped forms
(:mod:`jaxvs._linalg`), factor plus two triangular solves, as the filters
use them: covariances (n, n) for n = 6 (the UKO) and 18 (the KF size;
above UNROLL_MAX only the looped form exists), at several batch sizes.
Reported: microseconds per call of the whole batch (best of 5) and the
largest difference from the library's factor.

    python -m benchmarks.cholesky_forms [--batches 1 1000 10000] [--out FILE]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from jaxvs import _linalg

from ._common import RESULTS, best_of, machine_info, write_json


def _spd(batch, n, seed=0):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((batch, n, n)).astype(np.float32)
    scale = np.logspace(-4, 1, n).astype(np.float32)  # mixed units, as in the filters
    return (A @ np.swapaxes(A, -1, -2) + n * np.eye(n, dtype=np.float32)) * scale[:, None] * scale[None, :]


def forms():
    def library(A, B):
        L = jax.lax.linalg.cholesky(A)
        y = jax.lax.linalg.triangular_solve(L, B, left_side=True, lower=True)
        return L, jax.lax.linalg.triangular_solve(L, y, left_side=True, lower=True, transpose_a=True)

    def ours(form):
        def f(A, B):
            with _linalg.form(form):
                L = _linalg.cholesky(A)
                return L, _linalg.cho_solve(L, B)
        return f

    return {"library": library, "unrolled": ours("unrolled"), "looped": ours("looped")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 1000, 10000])
    ap.add_argument("--sizes", type=int, nargs="+", default=[6, 12, 18])
    ap.add_argument("--out", default=str(RESULTS / f"cholesky_forms_{jax.default_backend()}.json"))
    args = ap.parse_args(argv)
    rows = []
    for n in args.sizes:
        for batch in args.batches:
            A = jnp.asarray(_spd(batch, n))
            B = jnp.ones((batch, n, 2), jnp.float32)
            ref = None
            for name, fn in forms().items():
                if name == "unrolled" and n > _linalg.UNROLL_MAX:
                    continue
                f = jax.jit(jax.vmap(fn))
                L, _ = f(A, B)
                jax.block_until_ready(L)
                ref = L if ref is None else ref
                us = 1e6 * best_of(lambda: jax.block_until_ready(f(A, B)), 5)
                err = float(jnp.max(jnp.abs(L - ref) / jnp.maximum(jnp.abs(ref), 1e-30) * (jnp.abs(ref) > 1e-6 * jnp.abs(ref).max())))
                rows.append({"n": n, "batch": batch, "form": name, "us": us, "max_relative_difference": err})
                print(f"n={n:2d} batch={batch:6d} {name:9s} {us:10.1f} us  rel.diff {err:.1e}", flush=True)
    write_json(args.out, {"machine": machine_info(), "rows": rows})
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
