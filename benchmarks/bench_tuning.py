"""Gradient tuner vs random search and CMA-ES at an equal trajectory budget.

Each method gets 1440 training trajectories (twice the default ``jaxvs tune``
run's 60 steps x 12; the gradient tuner runs 120 steps at the default
learning rate), the same training, validation and
held-out sets, and keeps its best iterate by validation. Reported: the
held-out objective of each method's gains, and the number of training
trajectories and the wall time (compiles included, from the start of each
method) the gradient tuner needed for its validation objective to reach
the best validation objective of random search and CMA-ES with their full
budget, against the wall time each of those took to find its best (the
gradient tuner validates every 2 steps here, for resolution).
Also: float32 vs float64 objective gradients at Table 1's gains on the
default objective (cosine similarity and relative error).

    python -m benchmarks.bench_tuning [--out FILE] [--budget N]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from jaxvs import control as C
from tuning import TuneConfig, gradient_free, make_problem, objective, tune
from tuning._tune import take_runs

from ._common import RESULTS, machine_info, write_json


def _held_out_objective(gains, problem):
    with jax.enable_x64(problem.config.float64):
        return problem.gains_loss(gains, "test")


def _gradient_precision(config, runs=8):
    """Objective gradient at Table 1 in float32 and float64 on the same runs."""
    grads = {}
    for x64 in (False, True):
        with jax.enable_x64(x64):
            problem = make_problem(dataclasses.replace(config, float64=x64, train_runs=max(runs, config.batch)))
            trajs, keys, faults = take_runs(problem.sets["train"], slice(0, runs))
            g = jax.jit(jax.grad(lambda r: objective(r, problem.sim_config, trajs, keys, config.weights, config.phi, faults=faults,
                                                     limits=problem.limits, norm=problem.norm)))(problem.raw0())
            grads[x64] = np.asarray(ravel_pytree(g)[0], np.float64)
    g32, g64 = grads[False], grads[True]
    return {"runs": runs, "duration_s": config.duration,
            "cosine_similarity": float(g32 @ g64 / (np.linalg.norm(g32) * np.linalg.norm(g64))),
            "relative_error": float(np.linalg.norm(g32 - g64) / np.linalg.norm(g64)),
            "sign_agreement": float(np.mean(np.sign(g32) == np.sign(g64)))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(RESULTS / "tuning.json"))
    ap.add_argument("--budget", type=int, default=None, help="training trajectories per method (default 1440: 120 steps x 12)")
    args = ap.parse_args(argv)

    base = TuneConfig()
    budget = args.budget or 1440
    # Same schedule and budget as the default run; validate often, no early stop.
    grad_cfg = dataclasses.replace(base, steps=budget // base.batch, validate_every=2, patience=10**6,
                                   checkpoint_every=10**6)
    out = {"machine": machine_info(), "budget_trajectories": budget, "config": dataclasses.asdict(base), "methods": {}}
    stamps = {}
    jax.clear_caches()  # each method compiles its own programs: wall times include every compile
    t0 = time.perf_counter()

    def stamp(info):  # wall time (compiles included) at each validation
        if info.val_loss is not None:
            stamps[info.step] = time.perf_counter() - t0

    res = tune(grad_cfg, progress=True, callbacks=[stamp])
    grad_seconds = time.perf_counter() - t0
    problem = res.problem
    grad_curve = [(s * base.batch, v) for s, v in res.history["val"]]
    grad_times = [stamps.get(s, 0.0) for s, _ in res.history["val"]]
    out["methods"]["gradient"] = {"seconds": grad_seconds, "best_validation": min(v for _, v in grad_curve),
                                  "held_out_objective": _held_out_objective(res.gains, problem),
                                  "validation_curve": grad_curve, "validation_seconds": grad_times, "gains": res.gains.as_dict()}
    for method in ("random", "cma"):
        jax.clear_caches()
        t0 = time.perf_counter()
        r = gradient_free(method, base, budget=budget, progress=True)
        vals = [v for _, v in r.history["val"]]
        best_val = min(vals)
        best_at = r.history["seconds"][int(np.argmin(vals))]
        reach = next(((n, t) for (n, v), t in zip(grad_curve, grad_times) if v <= best_val), (None, None))
        out["methods"][method] = {"seconds": time.perf_counter() - t0, "rounds": r.steps_run, "population": 12,
                                  "best_validation": best_val, "seconds_to_best": best_at,
                                  "held_out_objective": _held_out_objective(r.gains, problem),
                                  "validation_curve": r.history["val"], "validation_seconds": r.history["seconds"],
                                  "gains": r.gains.as_dict(), "gradient_trajectories_to_reach": reach[0],
                                  "gradient_seconds_to_reach": reach[1],
                                  "gradient_fraction_of_budget": None if reach[0] is None else reach[0] / budget}
    out["table1_held_out_objective"] = _held_out_objective(C.paper_gains(base.switch), problem)
    out["float32_vs_float64_gradient"] = _gradient_precision(base)
    path = write_json(args.out, out)
    print(f"Table 1 held-out objective {out['table1_held_out_objective']:.3f}")
    for name, m in out["methods"].items():
        extra = "" if name == "gradient" else (f"  (its best after {m['seconds_to_best']:.0f} s); gradient reaches it after "
                                               f"{m['gradient_trajectories_to_reach']} trajectories, {m['gradient_seconds_to_reach']} s")
        print(f"{name:>8}: best validation {m['best_validation']:.3f}, held out {m['held_out_objective']:.3f}, "
              f"{m['seconds']:.0f} s{extra}")
    print("float32 vs float64 gradient:", out["float32_vs_float64_gradient"])
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
