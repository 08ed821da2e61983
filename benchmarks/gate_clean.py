"""What the frame gate refuses on real views: nothing, measured.

Run: ``python -m benchmarks.gate_clean [--runs 64] [--duration 10] [--out FILE]``.
Random smooth runs and the four Exp. II runs (one per tremor seed), Table-1
sat gains, each with the paper sensing, the ideal sensing, a calibration
mismatch (1.5 % focal, 1.5 mm / 0.75 deg mount, 1.5x pixel noise) and 20 %
dropped frames. For each set, the loop with the gate (the default) and with
``FrameGate(enabled=False)``: the frames the gate refused (by reason), the
runs where it refused any, and whether the two traces are equal bit for bit
(the gate only ever turns a measured frame into a lost one, so equal traces
mean it refused nothing that mattered).
"""

from __future__ import annotations

import argparse
import dataclasses

import jax
import numpy as np

from jaxvs.control import paper_gains
from jaxvs.estimation import default_estimator_config
from jaxvs.estimation import gate as G
from jaxvs.sim import closed_loop as cl
from jaxvs.sim import scenarios
from jaxvs.sim.config import SENSING, default_sim_config
from jaxvs.sim.sensor import Faults

from ._common import RESULTS, machine_info, write_json

MISMATCH = Faults(focal_error=0.015, mount_error=np.array([1.5e-3, -1.5e-3, 1e-3, 0.013, -0.013, 0.01], np.float32),
                  pixel_noise_scale=1.5)
SETS = {  # name: (sensing, faults, frame drop probability)
    "paper": ("paper", Faults(), 0.0),
    "ideal": ("ideal", Faults(), 0.0),
    "mismatch": ("paper", MISMATCH, 0.0),
    "20 % drops": ("paper", Faults(), 0.2),
}


def _config(sensing, faults, drop, gated):
    s = SENSING[sensing]
    est = default_estimator_config(pixel_sigma=s.assumed_pixel_sigma, frame_gate=G.FrameGate(enabled=gated))
    return cl.with_faults(default_sim_config(estimator=est, sensing=sensing, frame_drop_prob=drop), faults)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=64)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(RESULTS / "gate_clean.json"))
    args = parser.parse_args(argv)
    keys = jax.random.split(jax.random.key(args.seed), args.runs)
    random_runs = scenarios.random_smooth_batch(keys, int(round(args.duration * 30)))
    exp2 = [scenarios.exp2(jax.random.key(i)) for i in range(4)]
    exp2 = jax.tree_util.tree_map(lambda *x: np.stack(x), *exp2)
    exp2_keys = jax.random.split(jax.random.key(args.seed + 1), 4)
    run = jax.jit(jax.vmap(cl.rollout, in_axes=(None, None, 0, 0)))
    gains = paper_gains("sat")
    rows = []
    for scenario, traj, k in (("random", random_runs, keys), ("exp2", exp2, exp2_keys)):
        for name, (sensing, faults, drop) in SETS.items():
            on, off = (jax.device_get(run(gains, _config(sensing, faults, drop, g), traj, k)) for g in (True, False))
            rejected = np.asarray(on.rejected)
            refused = np.isin(rejected, G.REFUSED)
            equal = all(np.array_equal(np.asarray(getattr(on, f.name)), np.asarray(getattr(off, f.name)), equal_nan=True)
                        for f in dataclasses.fields(on))
            lost = np.mean(~np.asarray(on.measured), 1) > 0.5
            rows.append({"scenario": scenario, "set": name, "runs": int(rejected.shape[0]), "frames": int(rejected.size),
                         "refused_frames": int(refused.sum()), "runs_with_refusals": int(refused.any(1).sum()),
                         "refused_in_lost_runs": int(refused[lost].sum()),
                         "reasons": {G.REASONS[c]: int(np.sum(rejected == c)) for c in np.unique(rejected[refused])},
                         "bit_for_bit": bool(equal)})
    print(f"{args.runs} random runs of {args.duration:g} s and 4 Exp. II runs, Table 1 (sat), gate on against off")
    print("| runs | sensing | frames | refused frames | runs with a refusal | traces bit for bit |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        why = ", ".join(f"{k}: {v}" for k, v in r["reasons"].items())
        print(f"| {r['scenario']} ({r['runs']}) | {r['set']} | {r['frames']} | {r['refused_frames']}{f' ({why})' if why else ''} | "
              f"{r['runs_with_refusals']} | {'yes' if r['bit_for_bit'] else 'no'} |")
    payload = {"machine": machine_info(), "runs": args.runs, "duration_s": args.duration, "seed": args.seed, "rows": rows}
    write_json(args.out, payload)
    print(f"wrote {args.out}")
    return payload


if __name__ == "__main__":
    main()
