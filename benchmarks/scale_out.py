"""Evaluation throughput and the tuner's step time over 1, 2 and 4 local
processes at a fixed global batch (``jax.distributed`` over gloo, one CPU
device per process), on this machine, in one run.

Run: ``python -m benchmarks.scale_out [--runs 512] [--steps 150] [--processes 1 2 4] [--out FILE]``.

Each job is ``python -m jaxvs.launch -n P -- python -m benchmarks.scale_out
--worker ...``: every process builds only its own runs
(`jaxvs.sim.evaluate_indexed`), the first call compiles, the next three are
timed (the median is reported); then the tuner's optimizer step on the
default minibatch (12 runs of 4 s) sharded over the processes, as
``jaxvs tune --distributed`` runs it (the median of 5 steps after the
compiling one). The overhead per frame is what the job
spends beyond one process's time divided by the processes it could run in
parallel (``min(P, cores)``), per frame of the horizon: the collectives,
the gather of the results and the processes' contention; the overhead per
step is the same for the tuner's step (its gradient's all-reduce
included).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time


def worker(runs: int, steps: int, out: str) -> None:
    import jax
    import numpy as np

    from jaxvs import distributed

    distributed.initialize()
    from jaxvs import control as C, sim
    from jaxvs.sim import scenarios as S
    from jaxvs.sim.posture import DESIRED_POSE

    def make(index):
        index = np.asarray(index)
        return (S.random_smooth_batch(jax.random.split(jax.random.key(1), runs)[index], steps),
                jax.random.split(jax.random.key(0), runs)[index])

    g, cfg = C.paper_gains("sat"), sim.default_sim_config(desired_pose=DESIRED_POSE)
    t0 = time.perf_counter()
    sim.evaluate_indexed(g, cfg, make, runs)
    first = time.perf_counter() - t0
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        sim.evaluate_indexed(g, cfg, make, runs)
        times.append(time.perf_counter() - t0)
    step_first, step_s = tune_steps()
    if jax.process_index() == 0:
        with open(out, "w") as f:
            json.dump({"processes": jax.process_count(), "first_s": first, "seconds": statistics.median(times),
                       "tune_step_first_s": step_first, "tune_step_s": step_s}, f)


def tune_steps(repeats: int = 5) -> tuple:
    """The tuner's optimizer step (``jaxvs tune``'s default config: a
    minibatch of 12 runs of 4 s, float32) with the minibatch sharded over
    every process's devices, as `tuning.tune` runs it in a job: (the first
    step, compile included; the median of ``repeats`` later steps) [s]."""
    import jax

    from jaxvs.sim.monte_carlo import batch_mesh, shard_batch
    from tuning import TuneConfig, make_train_step

    config = TuneConfig(train_runs=12, batch=12)
    step, raw, opt_state, train, keys = make_train_step(config)
    batch = shard_batch((train, keys), batch_mesh(jax.devices()))
    times = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        raw, opt_state, loss = jax.device_get(step(raw, opt_state, *batch))
        times.append(time.perf_counter() - t0)
    return times[0], statistics.median(times[1:])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.scale_out")
    p.add_argument("--runs", type=int, default=512)
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--processes", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--out", default="benchmarks/results/scale_out_cpu.json")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--result", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        worker(args.runs, args.steps, args.result)
        return 0
    cores = os.cpu_count() or 1
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.processes:
            result = os.path.join(tmp, f"{n}.json")
            cmd = [sys.executable, "-m", "jaxvs.launch", "-n", str(n), "--", sys.executable, "-m", "benchmarks.scale_out",
                   "--worker", "--runs", str(args.runs), "--steps", str(args.steps), "--result", result]
            subprocess.run(cmd, check=True, env=env)
            with open(result) as f:
                rows.append(json.load(f))
    base = rows[0]["seconds"] * rows[0]["processes"]
    for r in rows:
        r["trajectory_steps_per_s"] = args.runs * args.steps / r["seconds"]
        r["overhead_per_frame_ms"] = 1e3 * (r["seconds"] - base / min(r["processes"], cores)) / args.steps
        r["tune_overhead_per_step_ms"] = 1e3 * (r["tune_step_s"] - rows[0]["tune_step_s"] / min(r["processes"], cores))
    payload = {"benchmark": "benchmarks.scale_out", "runs": args.runs, "steps": args.steps, "cores": cores, "rows": rows}
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(payload, f, indent=2)
    print("| processes | trajectory-steps/s | call [s] | first call (compile) [s] | overhead per frame [ms] | "
          "tuner step [s] | first step (compile) [s] | overhead per step [ms] |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['processes']} | {r['trajectory_steps_per_s']:,.0f} | {r['seconds']:.2f} | {r['first_s']:.1f} | "
              f"{r['overhead_per_frame_ms']:+.2f} | {r['tune_step_s']:.3f} | {r['tune_step_first_s']:.1f} | "
              f"{r['tune_overhead_per_step_ms']:+.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
