"""UKO + KF frame updates per second: jaxvs (jit + vmap) vs filterpy per filter.

Run: ``python -m benchmarks.bench_estimation [--batches 1 10000] [--out FILE]``.
The baseline is what a user would write without jaxvs: filterpy's
``UnscentedKalmanFilter`` (12 states, Merwe points, 8 pixel measurements,
one pass per frame) followed by filterpy's ``KalmanFilter`` (18 states), one
Python call per filter and frame, measured in the same run.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from jaxvs import camera as cam
from jaxvs import estimation as E

from ._common import RESULTS, best_of, machine_info, write_json
from jaxvs.bench._baseline import baseline_poses, estimation_baseline as bench_filterpy

DT = 1.0 / 30.0


def bench_jax(batch: int, n_frames: int, cfg) -> dict:
    poses = jnp.asarray(baseline_poses(n_frames), jnp.float32)
    pix, vis = jax.vmap(lambda p: cam.project(cfg.camera, p, cfg.points_obj))(poses)
    keys = jax.random.split(jax.random.key(0), batch)
    noisy = jax.vmap(lambda k: pix + 0.5 * jax.random.normal(k, pix.shape))(keys)  # (B, N, 4, 2)

    def run(px):
        s0 = E.init(cfg, px[0], vis[0])
        s, ests = jax.lax.scan(lambda s, inp: E.step(cfg, s, *inp), s0, (px[1:], vis[1:]))
        return s.kf.mean

    f = jax.jit(jax.vmap(run))
    t0 = time.perf_counter()
    f(noisy).block_until_ready()
    first = time.perf_counter() - t0
    t = best_of(lambda: f(noisy).block_until_ready(), repeats=3)
    updates = batch * (n_frames - 1)
    return {"batch": batch, "frames": n_frames, "seconds": t, "compile_plus_first_run_s": first, "frame_updates_per_s": updates / t}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 10_000])
    parser.add_argument("--frames", type=int, default=31)
    parser.add_argument("--out", default=str(RESULTS / "estimation.json"))
    args = parser.parse_args(argv)
    cfg = E.default_estimator_config()
    baseline = bench_filterpy(200)
    rows = []
    for b in args.batches:
        r = bench_jax(b, args.frames, cfg)
        r["speedup_vs_filterpy"] = r["frame_updates_per_s"] / baseline["frame_updates_per_s"]
        rows.append(r)
        print(f"batch {b:>6}: {r['frame_updates_per_s']:>12.0f} frame updates/s  ({r['speedup_vs_filterpy']:.0f}x filterpy)")
    print(f"filterpy UKF+KF: {baseline['frame_updates_per_s']:.0f} frame updates/s ({baseline['ms_per_frame']:.2f} ms/frame)")
    payload = {
        "benchmark": "estimation",
        "what": "UKO (3 iterations/frame) + KF frame updates per second, float32, default estimator config",
        "machine": machine_info(),
        "jaxvs": rows,
        "filterpy_baseline": {**baseline, "what": "filterpy UKF (12 states, 1 pass) + KF (18 states), per filter"},
    }
    write_json(args.out, payload)
    print("wrote", args.out)
    return payload


if __name__ == "__main__":
    main()
