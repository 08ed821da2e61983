"""What the frame gate catches: the closed loop with corrupted detections, gated and not.

Run: ``python -m benchmarks.gate_faults [--runs 32] [--duration 6] [--out FILE]``.
Random smooth runs with the paper sensing and Table-1 sat gains; in a
fraction ``--rate`` of the frames after the first second the detector's
output is replaced by one of the corruptions a real detector produces
(and, for reference, none):

- outlier: one marker 40-150 px off (a wrong blob; ``Faults.outlier_prob``'s kind);
- swapped: two adjacent markers exchanged (a mislabelled blob);
- mirrored: the markers' image reflected about the image centre's column;
- collapsed: every marker on one pixel (a detector that returned its seed);
- off-image: one marker 5,000 px off (a corrupt coordinate).

For each, the loop with the gate (the default) and with
``FrameGate(enabled=False)``: the fraction of corrupted frames the gate (or
the per-marker outlier gate before it) kept out of the filter, the refusal
reasons, the true-error RMS over the run, its largest value, and the runs
that failed (target lost in more than half the frames or diverged).
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from jaxvs.control import paper_gains
from jaxvs.estimation import default_estimator_config
from jaxvs.estimation import gate as G
from jaxvs.sim import closed_loop as cl
from jaxvs.sim import scenarios
from jaxvs.sim.config import SENSING, default_sim_config
from jaxvs.sim.records import Sensed

from ._common import RESULTS, machine_info, write_json

KINDS = ("none", "outlier", "swapped", "mirrored", "collapsed", "off-image")


def _corrupt(kind: int, pixels, key, width):
    """The detection ``pixels`` (n, 2) replaced by corruption ``kind`` (an index into KINDS)."""
    k1, k2 = jax.random.split(key)
    n = pixels.shape[0]
    i = jax.random.randint(k1, (), 0, n)
    ang = jax.random.uniform(k2, (), pixels.dtype, 0.0, 2 * np.pi)
    mag = jax.random.uniform(k2, (), pixels.dtype, 40.0, 150.0)
    one = jnp.arange(n) == i
    outlier = pixels + jnp.where(one[:, None], mag * jnp.stack([jnp.cos(ang), jnp.sin(ang)]), 0.0)
    swapped = pixels.at[i].set(pixels[(i + 1) % n]).at[(i + 1) % n].set(pixels[i])
    mirrored = pixels.at[:, 0].set(width - pixels[:, 0])
    collapsed = jnp.broadcast_to(jnp.mean(pixels, 0), pixels.shape)
    off = pixels + jnp.where(one[:, None], 5000.0, 0.0)
    return jnp.stack([pixels, outlier, swapped, mirrored, collapsed, off])[kind]


def rollout_corrupted(params, config, trajectory, key, kind, rate, start):
    """The loop (sense, estimate, control, actuate) with a fraction ``rate``
    of the frames from ``start`` on corrupted by ``kind``; returns the trace
    and the per-frame corruption flags."""
    state = cl.init(params, config, trajectory, key)
    width = config.estimator.camera.width

    def body(s, world_pose):
        sensed = cl.sense(config, s, world_pose)
        k_hit, k_how = jax.random.split(jax.random.fold_in(sensed.key, 0xBAD))
        hit = (s.k >= start) & (jax.random.uniform(k_hit) < rate) & (kind > 0)
        pixels = jnp.where(hit, _corrupt(kind, sensed.pixels, k_how, width), sensed.pixels)
        sensed = Sensed(pixels=pixels, visible=sensed.visible, true_relative=sensed.true_relative,
                           camera_jacobian=sensed.camera_jacobian, key=sensed.key)
        estimated = cl.estimate(config, s, sensed)
        commanded = cl.control(params, config, s, estimated)
        s, rec = cl.actuate(params, config, s, sensed, estimated, commanded)
        return s, (rec, hit)

    _, (rec, hit) = jax.lax.scan(body, state, trajectory.world_poses)
    return cl.trace_from_records(config, rec), hit


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=32)
    parser.add_argument("--duration", type=float, default=6.0)
    parser.add_argument("--rate", type=float, default=0.1, help="fraction of frames corrupted (after the first second)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(RESULTS / "gate_faults.json"))
    args = parser.parse_args(argv)
    n_steps = int(round(args.duration * 30))
    keys = jax.random.split(jax.random.key(args.seed), args.runs)
    traj = scenarios.random_smooth_batch(keys, n_steps)
    gains = paper_gains("sat")
    run = jax.jit(jax.vmap(rollout_corrupted, in_axes=(None, None, 0, 0, None, None, None)), static_argnums=(6,))
    rows = []
    for gated in (True, False):
        est = default_estimator_config(pixel_sigma=SENSING["paper"].assumed_pixel_sigma,
                                       frame_gate=G.FrameGate(enabled=gated))
        cfg = default_sim_config(estimator=est)
        for kind, name in enumerate(KINDS):
            tr, hit = jax.device_get(run(gains, cfg, traj, keys, kind, args.rate, 30))
            hit = np.asarray(hit)
            e = np.asarray(tr.e_true)
            scale = np.array([1000.0, 1000.0, 1000.0, np.degrees(1), np.degrees(1)])
            finite = np.all(np.isfinite(e), axis=(1, 2))
            lost = np.mean(~np.asarray(tr.measured), 1) > 0.5
            rejected = np.asarray(tr.rejected)
            kept_out = hit & ~np.asarray(tr.measured)
            reasons = {G.REASONS[c]: int(np.sum(hit & (rejected == c))) for c in np.unique(rejected[hit])}
            ok = finite & ~lost
            e_ok = np.where(ok[:, None, None], e, np.nan) * scale
            rows.append({
                "corruption": name, "gated": gated, "corrupted_frames": int(hit.sum()),
                "kept_out": float(kept_out.sum() / hit.sum()) if hit.sum() else None, "reasons": reasons,
                "rms": np.sqrt(np.nanmean(e_ok**2, axis=(0, 1))).tolist(),
                "max": np.nanmax(np.abs(e_ok), axis=(0, 1)).tolist(),
                "failed_runs": int((~ok).sum()), "nonfinite_runs": int((~finite).sum()),
            })
    print(f"{args.runs} random runs of {args.duration:g} s, paper sensing, Table 1 (sat); {args.rate:.0%} of the frames "
          f"after the first second corrupted")
    print("| corruption | gate | refused (not measured) | true-error RMS x, y, z [mm] | A, B [deg] | largest x, y, z [mm] | failed runs |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        rms, mx = r["rms"], r["max"]
        refused = "-" if r["kept_out"] is None else f"{r['kept_out']:.0%}"
        print(f"| {r['corruption']} | {'on' if r['gated'] else 'off'} | {refused} | "
              f"{rms[0]:.2f}, {rms[1]:.2f}, {rms[2]:.2f} | {rms[3]:.2f}, {rms[4]:.2f} | {mx[0]:.1f}, {mx[1]:.1f}, {mx[2]:.1f} | "
              f"{r['failed_runs']} of {args.runs} |")
    payload = {"machine": machine_info(), "runs": args.runs, "duration_s": args.duration, "rate": args.rate,
               "seed": args.seed, "rows": rows}
    write_json(args.out, payload)
    print(f"wrote {args.out}")
    return payload


if __name__ == "__main__":
    main()
