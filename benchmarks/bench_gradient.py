"""Where the tuner's gradient cost goes, against a forward pass of the same batch.

Run: ``python -m benchmarks.bench_gradient [--repeats 5] [--out FILE]``. On
the default ``TuneConfig`` (a minibatch of 12 runs x 120 frames with the
training mismatch) it times the objective alone and its value and gradient
through the closed loop, each compiled once, best of ``repeats``, for:

* ``gradient="exact"`` (derivatives through the UKO -> KF cascade) and
  ``"straight-through"`` (the tuner's default: the estimate's derivative is
  the true pose's, :func:`jaxvs.sim.closed_loop.estimate`),
* float64 (the tuner's default on CPU) and float32,
* exact with the scan body rematerialized (``jax.checkpoint`` of the frame
  step: the backward pass recomputes each frame instead of storing it).

Issue 19 aims for a gradient at most 4x the forward run of the same batch.
The compile times of both programs are reported too.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import time

import jax

from jaxvs.sim import closed_loop
from tuning import TuneConfig
from tuning import make_problem, objective, take_runs

from ._common import RESULTS, best_of, machine_info, write_json


@contextlib.contextmanager
def _remat_step():
    step = closed_loop.step
    closed_loop.step = jax.checkpoint(step, static_argnums=(1,))
    try:
        yield
    finally:
        closed_loop.step = step


def _case(gradient: str, float64: bool, remat: bool, repeats: int) -> dict:
    config = dataclasses.replace(TuneConfig(), gradient=gradient, float64=float64)
    with jax.enable_x64(float64), (_remat_step() if remat else contextlib.nullcontext()):
        problem = make_problem(config)
        trajs, keys, faults = take_runs(problem.sets["train"], slice(0, config.batch))
        raw = problem.raw0()

        def f(r):
            return objective(r, problem.sim_config, trajs, keys, config.weights, config.phi, faults=faults,
                             limits=problem.limits, norm=problem.norm)

        fwd, vg = jax.jit(f), jax.jit(jax.value_and_grad(f))
        t0 = time.perf_counter()
        jax.block_until_ready(fwd(raw))
        c_f = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(vg(raw))
        c_g = time.perf_counter() - t0
        t_f = best_of(lambda: jax.block_until_ready(fwd(raw)), repeats)
        t_g = best_of(lambda: jax.block_until_ready(vg(raw)), repeats)
    frames = config.batch * int(round(config.duration * 30))
    return {"gradient": gradient, "float64": float64, "remat": remat, "batch": config.batch,
            "frames_per_run": int(round(config.duration * 30)), "forward_s": t_f, "gradient_s": t_g,
            "gradient_over_forward": t_g / t_f, "forward_compile_s": c_f, "gradient_compile_s": c_g,
            "gradient_trajectory_steps_per_s": frames / t_g}


def bench(repeats: int = 5) -> dict:
    cases = [("straight-through", True, False), ("exact", True, False), ("exact", True, True),
             ("straight-through", False, False), ("exact", False, False)]
    return {"cases": [_case(g, x64, remat, repeats) for g, x64, remat in cases]}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default=str(RESULTS / "gradient.json"))
    args = p.parse_args(argv)
    result = {"machine": machine_info(), **bench(args.repeats)}
    write_json(args.out, result)
    print("| gradient | dtype | remat | forward [s] | value and gradient [s] | ratio | compile forward / gradient [s] |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for c in result["cases"]:
        print(f"| {c['gradient']} | {'float64' if c['float64'] else 'float32'} | {'yes' if c['remat'] else 'no'} | "
              f"{c['forward_s']:.3f} | {c['gradient_s']:.3f} | {c['gradient_over_forward']:.2f}x | "
              f"{c['forward_compile_s']:.1f} / {c['gradient_compile_s']:.1f} |")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
