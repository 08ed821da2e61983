"""FK + IK steps per second on CPU: DH chain vs MuJoCo MJX kinematics, batch 1 and 4096.

Run: ``python -m benchmarks.bench_robot [--batches 1 4096] [--out FILE]``. One
"step" is forward kinematics of the camera plus one resolved-rate IK step
(task Jacobian from the DH model in both cases; the MJX variant computes
the camera pose through ``mjx.kinematics``), 30 steps per timed call in a
``lax.scan``.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from jaxvs.robot import ik_step, rv2aj
from jaxvs.robot.mjx import make_forward_kinematics

from ._common import RESULTS, best_of, machine_info, write_json

DT = 1.0 / 30.0
STEPS = 30


def bench(backend: str, batch: int) -> dict:
    fk = make_forward_kinematics(backend)
    twist = jnp.array([0.01, -0.01, 0.005, 0.02, -0.02])

    def rollout(q0):
        def body(q, _):
            T = fk(q)
            q, _, _ = ik_step(q, twist, DT)
            return q, T[:3, 3]

        return jax.lax.scan(body, q0, None, length=STEPS)[1]

    q0 = jnp.tile(jnp.asarray(rv2aj.HOME, jnp.float32), (batch, 1))
    f = jax.jit(jax.vmap(rollout))
    t0 = time.perf_counter()
    f(q0).block_until_ready()
    first = time.perf_counter() - t0
    t = best_of(lambda: f(q0).block_until_ready(), repeats=3)
    return {"backend": backend, "batch": batch, "seconds": t, "compile_plus_first_run_s": first, "steps_per_s": batch * STEPS / t}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 4096])
    parser.add_argument("--out", default=str(RESULTS / "robot.json"))
    args = parser.parse_args(argv)
    rows = []
    for backend in ("dh", "mjx"):
        for b in args.batches:
            r = bench(backend, b)
            rows.append(r)
            print(f"{backend:>3} batch {b:>5}: {r['steps_per_s']:>12.0f} FK+IK steps/s (compile+first {r['compile_plus_first_run_s']:.1f} s)")
    payload = {"benchmark": "robot", "what": "camera FK + one DLS IK step, float32", "machine": machine_info(), "results": rows}
    write_json(args.out, payload)
    print("wrote", args.out)
    return payload


if __name__ == "__main__":
    main()
