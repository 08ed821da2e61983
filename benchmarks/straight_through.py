"""The straight-through estimator gradient against the exact one, over the training distribution.

``jaxvs tune`` differentiates the closed loop with the estimator seen as the
identity on the pose (``TuneConfig.gradient = "straight-through"``, the
default): the values are exact, the derivatives a surrogate that skips the
UKO and KF in the backward pass. This measures how well the surrogate points
where the exact gradient does: for each of ``--batches`` training batches
(``TuneConfig.batch`` runs each, drawn as ``jaxvs tune`` draws its training
set, with its mismatch) both gradients of the tuner's objective, in float64,
at Table 1's gains and at gains moved along the exact gradient (a point a
run passes). Reported per batch: the cosine and whether the surrogate is a
descent direction of the exact objective (cosine > 0); summarized as the
minimum, median and mean cosine and the descent fraction.

    python -m benchmarks.straight_through [--batches 8] [--out FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np
from jax.flatten_util import ravel_pytree

from tuning import TuneConfig, make_problem, objective, take_runs

from ._common import RESULTS, machine_info, write_json

#: How far along the normalized exact gradient the second point lies (in raw-parameter units).
STEP = 0.5


def cosines(config: TuneConfig, batches: int) -> dict:
    """Per batch and point, the cosine of the straight-through and exact gradients (float64)."""
    with jax.enable_x64(True):
        problem = make_problem(dataclasses.replace(config, float64=True, train_runs=batches * config.batch))

        def grad_fn(sim_config):
            return jax.jit(jax.grad(lambda raw, trajs, keys, faults: objective(
                raw, sim_config, trajs, keys, config.weights, config.phi, faults=faults,
                limits=problem.limits, norm=problem.norm)))

        exact = grad_fn(dataclasses.replace(problem.sim_config, estimator_gradient="exact"))
        surrogate = grad_fn(dataclasses.replace(problem.sim_config, estimator_gradient="straight-through"))
        raw0 = problem.raw0()
        flat0, unravel = ravel_pytree(raw0)
        rows = {"table1": [], "moved": []}
        for b in range(batches):
            batch = take_runs(problem.sets["train"], slice(b * config.batch, (b + 1) * config.batch))
            g0 = np.asarray(ravel_pytree(exact(raw0, *batch))[0])
            moved = unravel(flat0 - STEP * g0 / np.linalg.norm(g0))
            for name, raw in (("table1", raw0), ("moved", moved)):
                ge = g0 if name == "table1" else np.asarray(ravel_pytree(exact(raw, *batch))[0])
                gs = np.asarray(ravel_pytree(surrogate(raw, *batch))[0])
                rows[name].append(float(ge @ gs / (np.linalg.norm(ge) * np.linalg.norm(gs))))
    return rows


def summarize(rows: dict) -> dict:
    out = {}
    for name, cos in rows.items():
        c = np.asarray(cos)
        out[name] = {"cosine": c.tolist(), "cosine_min": float(c.min()), "cosine_median": float(np.median(c)),
                     "cosine_mean": float(c.mean()), "descent_fraction": float(np.mean(c > 0))}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=8)
    ap.add_argument("--out", default=str(RESULTS / "straight_through.json"))
    args = ap.parse_args(argv)
    if args.batches < 1:
        ap.error(f"--batches must be >= 1, got {args.batches}")
    config = TuneConfig()
    t0 = time.perf_counter()
    out = {"machine": machine_info(), "batches": args.batches, "batch": config.batch, "duration_s": config.duration,
           "step": STEP, **summarize(cosines(config, args.batches)), "seconds": time.perf_counter() - t0}
    write_json(args.out, out)
    for name in ("table1", "moved"):
        r = out[name]
        print(f"straight-through vs exact gradient at {name} gains, {args.batches} batches of {config.batch}: cosine min "
              f"{r['cosine_min']:.3f}, median {r['cosine_median']:.3f}, mean {r['cosine_mean']:.3f}; "
              f"descent direction on {r['descent_fraction']:.0%}")
    print(f"({out['seconds']:.0f} s) -> {args.out}")


if __name__ == "__main__":
    main()
