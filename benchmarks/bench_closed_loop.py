"""Closed-loop trajectory-steps per second on CPU: jaxvs (jit + vmap + scan) vs a
per-trajectory NumPy + filterpy implementation of the same loop, same run.

Run: ``python -m benchmarks.bench_closed_loop [--batches 1 64 1024] [--out FILE]``.
The baseline is what a user would write without jaxvs: per frame, NumPy
projection + noise, filterpy ``UnscentedKalmanFilter`` (12 states, one
pass) and ``KalmanFilter`` (18 states), the implicit sat law and a NumPy DLS
IK step on the DH model, one Python call per trajectory and frame. It is
timed on a few trajectories and reported per trajectory-step.
"""

from __future__ import annotations

import argparse
import time

import jax

from jaxvs import control as C
from jaxvs import sim
from jaxvs.sim import scenarios as S

from jaxvs.bench._baseline import closed_loop_baseline as baseline

from ._common import RESULTS, best_of, machine_info, write_json

DT = 1.0 / 30.0


def bench_jax(batch: int, steps: int) -> dict:
    cfg = sim.default_sim_config()
    gains = C.paper_gains("sat")
    trajs = S.random_smooth_batch(jax.random.split(jax.random.key(0), batch), steps)
    keys = jax.random.split(jax.random.key(1), batch)
    f = jax.jit(jax.vmap(lambda t, k: sim.rollout(gains, cfg, t, k).e_true[-1]))
    t0 = time.perf_counter()
    f(trajs, keys).block_until_ready()
    first = time.perf_counter() - t0
    t = best_of(lambda: f(trajs, keys).block_until_ready(), repeats=3)
    return {"batch": batch, "steps": steps, "seconds": t, "compile_plus_first_run_s": first, "trajectory_steps_per_s": batch * steps / t}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--out", default=str(RESULTS / "closed_loop.json"))
    args = parser.parse_args(argv)
    base = baseline(4, args.steps)
    print(f"NumPy + filterpy baseline: {base['trajectory_steps_per_s']:.0f} trajectory-steps/s")
    rows = []
    for b in args.batches:
        r = bench_jax(b, args.steps)
        r["speedup_vs_baseline"] = r["trajectory_steps_per_s"] / base["trajectory_steps_per_s"]
        rows.append(r)
        print(f"jaxvs batch {b:>5}: {r['trajectory_steps_per_s']:>10.0f} trajectory-steps/s ({r['speedup_vs_baseline']:.0f}x), compile+first run {r['compile_plus_first_run_s']:.1f} s")
    payload = {
        "benchmark": "closed_loop",
        "what": "closed-loop trajectory-steps/s, random smooth trajectories, default SimConfig (UKO 3 iterations, implicit sat law), float32, full traces kept",
        "machine": machine_info(),
        "jaxvs": rows,
        "numpy_filterpy_baseline": base,
    }
    write_json(args.out, payload)
    print("wrote", args.out)
    return payload


if __name__ == "__main__":
    main()
