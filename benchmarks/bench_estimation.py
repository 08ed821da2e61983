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
import numpy as np

from jaxvs import camera as cam
from jaxvs import estimation as E

from ._common import RESULTS, best_of, machine_info, write_json
from .bench_closed_loop import _euler

DT = 1.0 / 30.0


def _poses(n_frames: int) -> np.ndarray:
    t = np.arange(n_frames) * DT
    return np.array([0, 0, 0.22, 0, 0, 0]) + np.array([0.03, 0.02, 0.02, 0.2, 0.15, 0.1]) * np.sin(0.5 * t[:, None])


def bench_jax(batch: int, n_frames: int, cfg) -> dict:
    poses = jnp.asarray(_poses(n_frames), jnp.float32)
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


def bench_filterpy(n_frames: int) -> dict:
    from filterpy.kalman import KalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

    camera = cam.paper_camera()
    pts = np.asarray(cam.default_target(), np.float64)
    K = np.array([[camera.fx, 0, camera.cx], [0, camera.fy, camera.cy], [0, 0, 1.0]])

    def hx(x):
        R = _euler(x[3:6])
        pc = pts @ R.T + x[:3]
        uv = (K @ (pc / pc[:, 2:3]).T).T[:, :2]
        return uv.reshape(-1)

    def fx(x, dt):
        out = x.copy()
        out[:6] += dt * x[6:]
        return out

    ukf = UnscentedKalmanFilter(dim_x=12, dim_z=8, dt=DT, hx=hx, fx=fx, points=MerweScaledSigmaPoints(12, 1.0, 2.0, 0.0))
    poses = _poses(n_frames)
    ukf.x = np.concatenate([poses[0], np.zeros(6)])
    ukf.P = np.diag([0.01] * 3 + [0.1] * 3 + [0.3] * 6)
    ukf.Q = np.eye(12) * 1e-6
    ukf.R = np.eye(8) * 0.25
    kf = KalmanFilter(dim_x=18, dim_z=6)
    kf.F = np.asarray(E.kf.ca_transition(DT), np.float64)
    kf.H = np.asarray(E.kf.observation_matrix(), np.float64)
    kf.Q = np.asarray(E.kf.ca_process_noise(DT, np.array([0.5] * 3 + [2.0] * 3)), np.float64)
    kf.R = np.eye(6) * 1e-6
    kf.x = np.concatenate([poses[0], np.zeros(12)])[:, None]
    rng = np.random.default_rng(0)
    zs = [hx(np.concatenate([p, np.zeros(6)])) + 0.5 * rng.normal(size=8) for p in poses]
    t0 = time.perf_counter()
    for z in zs[1:]:
        ukf.predict()
        ukf.update(z)
        kf.predict()
        kf.update(ukf.x[:6])
    t = time.perf_counter() - t0
    return {"frames": n_frames - 1, "seconds": t, "frame_updates_per_s": (n_frames - 1) / t, "ms_per_frame": 1000 * t / (n_frames - 1)}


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
