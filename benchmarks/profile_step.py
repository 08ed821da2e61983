"""Where a frame step's time goes: per block (sensing, gate, UKO, KF, control,
IK + records) and per kind of compiled operation (fusions, loops, dots,
custom calls), on the device JAX picks.

Run: ``python -m benchmarks.profile_step [--batches 1 1024] [--steps 150] [--out FILE]``.

Each block is timed as its own jitted, vmapped ``lax.scan`` over the inputs
that block saw in a real Exp. II run (the states recorded frame by frame,
so no work is loop-invariant and hoisted away); the full step is the
streaming evaluation ``jaxvs bench`` times. The blocks' times add up to a
little more than the step's (each block pays its own loop and memory
traffic). The operation counts are from the optimized HLO of the whole
evaluation (``compiled.as_text()``): top-level operations of the frame
step's loop body, and every while loop in the program (the scan over frames
is one of them).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import re
import time

import jax
import jax.numpy as jnp

from jaxvs import control as C
from jaxvs import sim
from jaxvs.estimation import cascade
from jaxvs.estimation.kf import ca_process_noise, ca_transition, kf_predict, kf_update, pose_residual
from jaxvs.estimation.ukf import symmetrize
from jaxvs.estimation.uko import broad_prior, uko_iterate_pose
from jaxvs.sim import closed_loop as cl
from jaxvs.sim import monte_carlo as mc
from jaxvs.sim import scenarios as S
from jaxvs.names import PAPER_FRAME_RATE

from ._common import RESULTS, best_of, machine_info, write_json


def _record_inputs(gains, cfg, traj, keys):
    """Per frame and run: the loop state and the block outputs (leading axes (B, N))."""

    def one(key):
        state = cl.init(gains, cfg, traj, key)

        def body(s, wp):
            sensed = cl.sense(cfg, s, wp)
            estimated = cl.estimate(cfg, s, sensed)
            commanded = cl.control(gains, cfg, s, estimated)
            s_next, _ = cl.actuate(gains, cfg, s, sensed, estimated, commanded)
            return s_next, (s, wp, sensed, estimated, commanded)

        return jax.lax.scan(body, state, traj.world_poses)[1]

    return jax.jit(jax.vmap(one))(keys)


def _blocks(gains, cfg):
    """name -> f(state, world_pose, sensed, estimated, commanded) -> pytree (one frame's block)."""
    ecfg = cfg.estimator

    def sense(s, wp, se, es, co):
        return cl.sense(cfg, s, wp)

    def predict(s, wp, se, es, co):
        dtype = s.q.dtype
        F = ca_transition(ecfg.dt, dtype)
        Q = ca_process_noise(ecfg.dt, jnp.asarray(ecfg.jerk_std, dtype))
        return kf_predict(s.estimator.kf, F, Q, ecfg.dt, s.pose_rate)

    def gate(s, wp, se, es, co):
        pred = predict(s, wp, se, es, co)
        return cascade.gate_features(ecfg, se.pixels, se.visible, pred.mean[:6], pred.cov[:6, :6])

    def uko(s, wp, se, es, co):
        pred = predict(s, wp, se, es, co)
        dtype = pred.mean.dtype
        pixels = jnp.where(se.visible[:, None], se.pixels, 0.0)
        return uko_iterate_pose(ecfg.camera, ecfg.points_obj, pixels, pred.mean[:6], broad_prior(dtype=dtype)[:6, :6],
                                visible=se.visible, pixel_sigma=ecfg.pixel_sigma, init=pred.mean[:6],
                                max_iters=ecfg.uko_iters, tol=ecfg.uko_tol, params=ecfg.ukf_params, spread=ecfg.uko_spread)

    def kf(s, wp, se, es, co):
        pred = predict(s, wp, se, es, co)
        dtype = pred.mean.dtype
        x, P = es.output.uko_pose, es.output.uko_cov
        z = pred.mean[:6] + pose_residual(x, pred.mean[:6])
        R = symmetrize(P) + jnp.diag(jnp.square(jnp.asarray(ecfg.r_floor_std, dtype)))
        return kf_update(pred, z, R, valid=es.output.measured)

    def estimate(s, wp, se, es, co):
        return cl.estimate(cfg, s, se)

    def control(s, wp, se, es, co):
        return cl.control(gains, cfg, s, es)

    def actuate(s, wp, se, es, co):
        return cl.actuate(gains, cfg, s, se, es, co)

    def step(s, wp, se, es, co):
        return cl.step(gains, cfg, s, wp)

    return {"sense (FK, projection, noise)": sense, "KF predict": predict, "gate (incl. predict)": gate,
            "UKO, 2 iterations (incl. predict)": uko, "KF update (incl. predict)": kf,
            "estimate (predict, gate, UKO, KF)": estimate, "control (error, SMC, stop, queue)": control,
            "actuate (IK, pose rate, records)": actuate, "whole step (same harness)": step}


def _time_block(fn, inputs, repeats):
    def one(inp):
        def body(acc, x):
            out = fn(*x)
            leaves = [jnp.sum(jnp.asarray(leaf, jnp.float32)) for leaf in jax.tree_util.tree_leaves(out)
                      if jnp.issubdtype(jnp.asarray(leaf).dtype, jnp.number) or jnp.asarray(leaf).dtype == bool]
            return acc + sum(leaves), None

        return jax.lax.scan(body, jnp.float32(0), inp)[0]

    f = jax.jit(jax.vmap(one))
    t0 = time.perf_counter()
    compiled = f.lower(inputs).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(inputs))
    return best_of(lambda: jax.block_until_ready(compiled(inputs)), repeats), compile_s


_OP = re.compile(r"^\s*(?:ROOT\s+)?%?[\w.\-]+\s*=\s[^=]*?\s([a-z][a-z0-9\-]*)\(")


def _computations(text):
    comps, name, body = {}, None, []
    for line in text.splitlines():
        m = re.match(r"^(?:ENTRY\s+)?(%?[\w.\-]+)\s.*\{\s*$", line)
        if m and not line.startswith(" "):
            name, body = m.group(1).lstrip("%"), []
            comps[name] = body
        elif name is not None:
            body.append(line)
    return comps


def hlo_counts(compiled) -> dict:
    """Operation counts of the optimized program: per kind in the frame loop's body and in the whole module."""
    text = compiled.as_text()
    comps = _computations(text)

    def kinds(lines):
        c = collections.Counter()
        for line in lines:
            m = _OP.match(line)
            if m:
                c[m.group(1)] += 1
        return c

    whole = kinds(text.splitlines())
    # The frame loop: the while body with the most top-level operations.
    bodies = {}
    for lines in comps.values():
        for line in lines:
            if " while(" in line:
                m = re.search(r"body=%?([\w.\-]+)", line)
                if m:
                    bodies[m.group(1)] = kinds(comps.get(m.group(1), []))
    frame = max(bodies.values(), key=lambda c: sum(c.values())) if bodies else collections.Counter()
    skip = {"parameter", "get-tuple-element", "tuple", "constant", "bitcast"}
    return {"frame_body_top_level_ops": sum(v for k, v in frame.items() if k not in skip),
            "frame_body_by_kind": dict(sorted(((k, v) for k, v in frame.items() if k not in skip), key=lambda kv: -kv[1])),
            "while_loops_in_module": whole.get("while", 0), "fusions_in_module": whole.get("fusion", 0),
            "custom_calls_in_module": whole.get("custom-call", 0), "dots_outside_fusions": whole.get("dot", 0)}


def memory_per_trajectory(horizons=(150, 1500), batch: int = 64) -> dict:
    """Bytes per trajectory of the streaming evaluation's compiled program
    (XLA's memory analysis: arguments + outputs + temporaries) per horizon."""
    from jaxvs.bench import compiled_memory_bytes

    cfg, gains = sim.default_sim_config(), C.paper_gains("sat")
    keys = jax.random.split(jax.random.key(1), batch)
    out = {}
    for n in horizons:
        traj = S.exp2(duration=n / PAPER_FRAME_RATE)
        traj = dataclasses.replace(traj, world_poses=jnp.asarray(traj.world_poses[:n]))
        mem = compiled_memory_bytes(mc.lower_evaluate(gains, cfg, traj, keys).compile())
        out[str(n)] = None if mem is None else mem / batch
    return out


def profile(batch: int, steps: int, repeats: int = 3, blocks: bool = True) -> dict:
    cfg = sim.default_sim_config()
    gains = C.paper_gains("sat")
    traj = S.exp2(duration=steps / PAPER_FRAME_RATE)
    traj = dataclasses.replace(traj, world_poses=jnp.asarray(traj.world_poses[:steps]))
    keys = jax.random.split(jax.random.key(1), batch)
    t0 = time.perf_counter()
    compiled = mc.lower_evaluate(gains, cfg, traj, keys).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(gains, cfg, traj, keys))
    whole = best_of(lambda: jax.block_until_ready(compiled(gains, cfg, traj, keys)), repeats)
    counts = hlo_counts(compiled)
    timed = {}
    if blocks:
        inputs = _record_inputs(gains, cfg, traj, keys)
        for name, fn in _blocks(gains, cfg).items():
            t, c = _time_block(fn, inputs, repeats)
            timed[name] = {"us_per_trajectory_step": 1e6 * t / (batch * steps), "compile_s": c}
    return {"batch": batch, "steps": steps, "evaluate_us_per_trajectory_step": 1e6 * whole / (batch * steps),
            "evaluate_trajectory_steps_per_s": batch * steps / whole, "evaluate_compile_s": compile_s, "blocks": timed, "hlo": counts}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 1024])
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--linalg-form", choices=("auto", "looped", "unrolled"), default="auto",
                        help="the small factorizations' form (jaxvs._linalg.form; auto: loops on CPU, unrolled elsewhere)")
    parser.add_argument("--no-blocks", action="store_true", help="only the whole step and its operation counts")
    parser.add_argument("--out", default=None, help="default benchmarks/results/profile_step_<backend>.json")
    args = parser.parse_args(argv)
    from jaxvs import _linalg

    with _linalg.form(None if args.linalg_form == "auto" else args.linalg_form):
        rows = []
        for b in args.batches:
            r = profile(b, args.steps, blocks=not args.no_blocks)
            rows.append(r)
            print(f"batch {b}: evaluate {r['evaluate_us_per_trajectory_step']:.2f} us per trajectory-step "
                  f"({r['evaluate_trajectory_steps_per_s']:,.0f}/s), compile {r['evaluate_compile_s']:.1f} s")
            for name, v in r["blocks"].items():
                print(f"  {name:<38} {v['us_per_trajectory_step']:8.2f} us")
            h = r["hlo"]
            print(f"  frame body: {h['frame_body_top_level_ops']} top-level ops {h['frame_body_by_kind']}")
            print(f"  module: {h['while_loops_in_module']} while loops, {h['fusions_in_module']} fusions, "
                  f"{h['custom_calls_in_module']} custom calls, {h['dots_outside_fusions']} unfused dots")
        mem = memory_per_trajectory()
        print("streaming evaluation, memory per trajectory by horizon [KiB]:",
              {k: None if v is None else round(v / 1024, 2) for k, v in mem.items()})
        out = args.out or RESULTS / f"profile_step_{jax.default_backend()}.json"
        write_json(out, {"benchmark": "profile_step", "what": __doc__.strip().splitlines()[0], "machine": machine_info(),
                         "linalg_form": args.linalg_form, "rows": rows, "memory_bytes_per_trajectory_by_horizon": mem})
        print("wrote", out)
    return {"rows": rows, "memory_bytes_per_trajectory_by_horizon": mem}


if __name__ == "__main__":
    main()
