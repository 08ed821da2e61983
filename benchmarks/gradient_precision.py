"""float32 vs float64 objective gradients over the training distribution.

For each of ``--batches`` training batches (``TuneConfig.batch`` runs each,
drawn as ``jaxvs tune`` draws its training set) the tuner's objective
gradient at Table 1's gains, in float32 and in float64 on the same runs
(the same noise: the simulator draws in float32 in both). Reported per
batch: the cosine similarity and the relative error; summarized as the
minimum, median and mean cosine.

    python -m benchmarks.gradient_precision [--batches 32] [--out FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np
from jax.flatten_util import ravel_pytree

from tuning import TuneConfig, make_problem, objective
from tuning import take_runs

from ._common import RESULTS, machine_info, write_json


def gradients(config: TuneConfig, batches: int, x64: bool):
    """(batches, n_params) objective gradients at Table 1, one row per batch."""
    with jax.enable_x64(x64):
        problem = make_problem(dataclasses.replace(config, float64=x64, train_runs=batches * config.batch))
        grad = jax.jit(jax.grad(lambda raw, trajs, keys, faults: objective(
            raw, problem.sim_config, trajs, keys, config.weights, config.phi, faults=faults,
            limits=problem.limits, norm=problem.norm)))
        raw0, rows = problem.raw0(), []
        for b in range(batches):
            trajs, keys, faults = take_runs(problem.sets["train"], slice(b * config.batch, (b + 1) * config.batch))
            rows.append(np.asarray(ravel_pytree(grad(raw0, trajs, keys, faults))[0], np.float64))
        return np.stack(rows)


def compare(g32, g64):
    cos = np.sum(g32 * g64, 1) / (np.linalg.norm(g32, axis=1) * np.linalg.norm(g64, axis=1))
    rel = np.linalg.norm(g32 - g64, axis=1) / np.linalg.norm(g64, axis=1)
    return {"cosine": cos.tolist(), "relative_error": rel.tolist(),
            "cosine_min": float(cos.min()), "cosine_median": float(np.median(cos)), "cosine_mean": float(cos.mean()),
            "relative_error_max": float(rel.max())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=32)
    ap.add_argument("--out", default=str(RESULTS / "gradient_precision.json"))
    args = ap.parse_args(argv)
    if args.batches < 1:
        ap.error(f"--batches must be >= 1, got {args.batches}")
    config = TuneConfig()
    t0 = time.perf_counter()
    g32 = gradients(config, args.batches, False)
    g64 = gradients(config, args.batches, True)
    out = {"machine": machine_info(), "batches": args.batches, "batch": config.batch, "duration_s": config.duration,
           "gradient": config.gradient, **compare(g32, g64), "seconds": time.perf_counter() - t0}
    write_json(args.out, out)
    print(f"float32 vs float64 gradient over {args.batches} batches of {config.batch}: cosine min {out['cosine_min']:.4f}, "
          f"median {out['cosine_median']:.4f}, mean {out['cosine_mean']:.4f}; relative error max "
          f"{out['relative_error_max']:.3f} ({out['seconds']:.0f} s) -> {args.out}")


if __name__ == "__main__":
    main()
