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
import numpy as np

from jaxvs import camera as cam
from jaxvs import control as C
from jaxvs import sim
from jaxvs.estimation import kf as kfm
from jaxvs.robot import rv2aj
from jaxvs.sim import scenarios as S

from ._common import RESULTS, best_of, machine_info, write_json

DT = 1.0 / 30.0


def bench_jax(batch: int, steps: int) -> dict:
    cfg = sim.default_sim_config()
    gains = C.paper_gains("sat")
    trajs = S.stack([S.random_smooth(k, steps) for k in jax.random.split(jax.random.key(0), batch)])
    keys = jax.random.split(jax.random.key(1), batch)
    f = jax.jit(jax.vmap(lambda t, k: sim.rollout(gains, cfg, t, k).e_true[-1]))
    t0 = time.perf_counter()
    f(trajs, keys).block_until_ready()
    first = time.perf_counter() - t0
    t = best_of(lambda: f(trajs, keys).block_until_ready(), repeats=3)
    return {"batch": batch, "steps": steps, "seconds": t, "compile_plus_first_run_s": first, "trajectory_steps_per_s": batch * steps / t}


# ----------------------------------------------------------------- NumPy + filterpy baseline


def _euler(a):
    cr, sr, cp, sp, cy, sy = np.cos(a[0]), np.sin(a[0]), np.cos(a[1]), np.sin(a[1]), np.cos(a[2]), np.sin(a[2])
    return np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]]) @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]]) @ np.array([[1, 0, 0], [0, cy, -sy], [0, sy, cy]])


def _to_euler(R):
    return np.array([np.arctan2(R[1, 0], R[0, 0]), np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0])), np.arctan2(R[2, 1], R[2, 2])])


def _T(pose):
    T = np.eye(4)
    T[:3, :3] = _euler(pose[3:])
    T[:3, 3] = pose[:3]
    return T


def _frames(q):
    T = np.eye(4)
    T[0, 3] = q[0]
    out = [T]
    for i in range(5):
        th = q[i + 1] + rv2aj.DH_THETA_OFFSET[i]
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(rv2aj.DH_ALPHA[i]), np.sin(rv2aj.DH_ALPHA[i])
        A = np.array([[ct, -st * ca, st * sa, rv2aj.DH_A[i] * ct], [st, ct * ca, -ct * sa, rv2aj.DH_A[i] * st], [0, sa, ca, rv2aj.DH_D[i]], [0, 0, 0, 1]])
        T = T @ A
        out.append(T)
    out.append(T @ rv2aj.T_FLANGE_CAMERA)
    return out


def _task_jacobian(q):
    F = _frames(q)
    p = F[-1][:3, 3]
    cols = [np.array([1.0, 0, 0, 0, 0, 0])]
    for i in range(5):
        z = F[i][:3, 2]
        cols.append(np.concatenate([np.cross(z, p - F[i][:3, 3]), z]))
    J = np.stack(cols, 1)
    R = F[-1][:3, :3]
    Jc = np.concatenate([R.T @ J[:3], R.T @ J[3:]])
    return Jc[[0, 1, 2, 5, 4]], F[-1], J


def baseline(n_traj: int, steps: int) -> dict:
    from filterpy.kalman import KalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

    camera = cam.paper_camera()
    pts = np.asarray(cam.default_target(), np.float64)
    K = np.array([[camera.fx, 0, camera.cx], [0, camera.fy, camera.cy], [0, 0, 1.0]])
    g = C.paper_gains("sat")
    beta, eps, lam = np.asarray(g.beta), np.asarray(g.eps), np.asarray(g.lambda_)
    c = np.asarray(C.PAPER_SURFACE_SCALE)
    desired = S.DESIRED_POSE
    rng = np.random.default_rng(0)

    def hx(x):
        pc = pts @ _euler(x[3:6]).T + x[:3]
        return (K @ (pc / np.maximum(pc[:, 2:3], 0.01)).T).T[:, :2].reshape(-1)

    def fx(x, dt):
        y = x.copy()
        y[:6] += dt * x[6:]
        return y

    total = 0.0
    for j in range(n_traj):
        traj = S.random_smooth(jax.random.key(j), steps)
        world = np.asarray(traj.world_poses, np.float64)
        q = rv2aj.HOME.copy()
        ukf = UnscentedKalmanFilter(dim_x=12, dim_z=8, dt=DT, hx=hx, fx=fx, points=MerweScaledSigmaPoints(12, 1.0, 2.0, 0.0))
        rel0 = np.asarray(traj.initial_relative, np.float64)
        ukf.x = np.concatenate([rel0, np.zeros(6)])
        ukf.P = np.diag([1e-4] * 3 + [1e-2] * 3 + [0.1] * 6)
        ukf.Q = np.eye(12) * 1e-6
        ukf.R = np.eye(8) * 0.25
        kf = KalmanFilter(dim_x=18, dim_z=6)
        kf.F = np.asarray(kfm.ca_transition(DT), np.float64)
        kf.H = np.asarray(kfm.observation_matrix(), np.float64)
        kf.Q = np.asarray(kfm.ca_process_noise(DT, np.array([0.5] * 3 + [2.0] * 3)), np.float64)
        kf.R = np.eye(6) * 1e-6
        kf.x = np.concatenate([rel0, np.zeros(12)])[:, None]
        kf.P = np.eye(18) * 0.01
        t0 = time.perf_counter()
        for k in range(steps):
            Jt, T_wc, _ = _task_jacobian(q)
            rel_T = np.linalg.inv(T_wc) @ _T(world[k])
            z = hx(np.concatenate([rel_T[:3, 3], _to_euler(rel_T[:3, :3]), np.zeros(6)])) + 0.5 * rng.normal(size=8)
            ukf.predict()
            ukf.update(z)
            kf.predict()
            kf.update(ukf.x[:6])
            pose = kf.x[:6, 0]
            e = np.concatenate([pose[:3] - desired[:3], pose[3:5]])
            a = kf.x[6:11, 0] + lam * e
            u = -beta * np.clip(a / (beta + eps / c), -1, 1)
            omega = np.array([0.0, -u[4], -u[3]])
            nu = -u[:3] - np.cross(omega, pose[:3])
            twist = np.concatenate([nu, [omega[2], omega[1]]])
            qdot = Jt.T @ np.linalg.solve(Jt @ Jt.T + 1e-6 * np.eye(5), twist)
            qdot *= min(1.0, np.min(rv2aj.SPEED_LIMITS / np.maximum(np.abs(qdot), 1e-12)))
            q = np.clip(q + DT * qdot, rv2aj.LOWER_LIMITS, rv2aj.UPPER_LIMITS)
        total += time.perf_counter() - t0
    return {"trajectories": n_traj, "steps": steps, "seconds": total, "trajectory_steps_per_s": n_traj * steps / total}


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
