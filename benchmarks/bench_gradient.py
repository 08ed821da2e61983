"""Cost of the tuner's gradient against a forward pass of the same batch.

Run: ``python -m benchmarks.bench_gradient [--repeats 5] [--out FILE]``. On
the default ``TuneConfig`` (a minibatch of 12 runs x 120 frames, float64 on
CPU) it times one optimizer step (value and gradient of the objective
through the closed loop, plus the Adam update) and the objective alone,
each compiled once, best of ``repeats``; issue 21 aims for a gradient
trajectory-step at most 4x a forward one.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from tuning import TuneConfig
from tuning._tune import make_train_step, objective_jit, sim_config_for

from ._common import RESULTS, best_of, machine_info, write_json


def bench(repeats: int = 5) -> dict:
    config = TuneConfig()
    dtype = np.float64 if config.float64 else np.float32
    with jax.enable_x64(config.float64):
        step, raw, opt_state, train, keys = make_train_step(config)
        idx = np.arange(config.batch)
        sub, sub_keys = jax.tree_util.tree_map(lambda x: x[idx], train), keys[idx]
        sim_config = sim_config_for(config, dtype)
        forward = lambda: jax.block_until_ready(  # noqa: E731
            objective_jit(raw, sim_config, sub, sub_keys, config.weights, config.phi))
        gradient = lambda: jax.block_until_ready(step(raw, opt_state, sub, sub_keys))  # noqa: E731
        forward(), gradient()  # compile both
        t_f, t_g = best_of(forward, repeats), best_of(gradient, repeats)
    frames = config.batch * int(round(config.duration * 30))
    return {"batch": config.batch, "frames_per_run": int(round(config.duration * 30)), "float64": config.float64,
            "forward_s": t_f, "gradient_step_s": t_g, "gradient_over_forward": t_g / t_f,
            "forward_trajectory_steps_per_s": frames / t_f, "gradient_trajectory_steps_per_s": frames / t_g}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default=str(RESULTS / "gradient.json"))
    args = p.parse_args(argv)
    result = {"machine": machine_info(), **bench(args.repeats)}
    write_json(args.out, result)
    print(f"forward {result['forward_s']:.3f} s, gradient step {result['gradient_step_s']:.3f} s "
          f"({result['gradient_over_forward']:.1f}x) for {result['batch']} runs x {result['frames_per_run']} frames; "
          f"wrote {args.out}")


if __name__ == "__main__":
    main()
