"""The estimator's float32 numerics: conditioning, batch invariance, float32 vs float64.

Measured on Exp. I with Table 1's sat gains, the paper sensing and the
paper's arm (one seed):

* conditioning: the KF covariance after 60 frames (its condition number,
  and that of its correlation matrix: what is left once the units are
  scaled out); the matrix the UKO's update solves at Exp. I's start, in
  the covariance form (innovation covariance H P0 H^T + Omega + R, 2n x 2n
  [px^2], with the broad prior) and in the information form the UKO uses
  (P0^-1 + H^T W H, 6 x 6, raw and Jacobi-scaled);
* batch invariance: a vmapped batch of two identical gain sets against the
  single run, the largest difference of ``est_pose`` over every frame
  [m, rad] and of the command (relative to its largest value);
* float32 against float64 on the same noise (the simulator draws in float32
  in both), the same differences.

Writes ``benchmarks/results/numerics.json``.

    python -m benchmarks.numerics
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from jaxvs import camera as camera_mod
from jaxvs import control as C
from jaxvs import sim
from jaxvs.estimation import cascade, uko
from jaxvs.sim import scenarios as S

from ._common import RESULTS, machine_info, write_json


def _cond(M):
    w = np.linalg.eigvalsh(np.asarray(M, np.float64))
    return float(w.max() / w.min())


def _scaled(M):
    d = 1.0 / np.sqrt(np.diag(np.asarray(M, np.float64)))
    return np.asarray(M, np.float64) * d[:, None] * d[None, :]


def rollouts(x64: bool, batch: bool, seconds: float = 5.0):
    """Exp. I traces (NumPy float64) in float32 or float64, single or as a batch of two."""
    with jax.enable_x64(x64):
        cfg, traj, gains, key = sim.default_sim_config(), S.exp1(seconds), C.paper_gains("sat"), jax.random.key(0)
        if batch:
            stacked = jax.tree_util.tree_map(lambda x: jnp.stack([jnp.asarray(x)] * 2), gains)
            tr = jax.jit(jax.vmap(lambda g: sim.rollout(g, cfg, traj, key)))(stacked)
            tr = jax.tree_util.tree_map(lambda x: x[0], tr)
        else:
            tr = jax.jit(lambda: sim.rollout(gains, cfg, traj, key))()
        return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), tr)


def difference(a, b) -> dict:
    d = np.abs(a.est_pose - b.est_pose)
    return {"est_pose_m": float(d[:, :3].max()), "est_pose_rad": float(d[:, 3:].max()),
            "u_relative": float(np.abs(a.u - b.u).max() / np.abs(b.u).max())}


def kf_conditioning(frames: int = 60) -> dict:
    """The KF covariance after ``frames`` frames at rest (float64 reference)."""
    with jax.enable_x64(True):
        cfg = sim.default_sim_config().estimator
        pose = jnp.asarray(S.EXP1_INITIAL, jnp.float64)
        pix, vis = camera_mod.project(cfg.camera, pose, cfg.points_obj)
        keys = jax.random.split(jax.random.key(0), frames)
        noisy = jax.vmap(lambda k: camera_mod.add_pixel_noise(k, pix, float(cfg.pixel_sigma)))(keys)
        state = cascade.init(cfg, noisy[0], vis)
        state, _ = jax.lax.scan(lambda s, p: cascade.step(cfg, s, p, vis), state, noisy[1:])
        P = np.asarray(state.kf.cov)
    return {"frames": frames, "condition": _cond(P), "correlation_condition": _cond(_scaled(P)),
            "diagonal_span": float(np.diag(P).max() / np.diag(P).min())}


def uko_conditioning() -> dict:
    """The UKO update's matrix at Exp. I's start, covariance vs information form (float64)."""
    with jax.enable_x64(True):
        cfg = sim.default_sim_config().estimator
        pose = jnp.asarray(S.EXP1_INITIAL, jnp.float64)
        pix, _ = camera_mod.project(cfg.camera, pose, cfg.points_obj)
        P0 = uko.broad_prior(dtype=jnp.float64)[:6, :6]
        h = uko.measurement_function(cfg.camera, jnp.asarray(cfg.points_obj, jnp.float64))
        H = np.asarray(jax.jacfwd(h)(pose), np.float64)  # the statistical linearization's limit (spread -> 0)
        R = float(cfg.pixel_sigma) ** 2 * np.eye(H.shape[0])
        S_cov = H @ np.asarray(P0) @ H.T + R
        J = np.linalg.inv(np.asarray(P0)) + H.T @ np.linalg.inv(R) @ H
    return {"covariance_form": _cond(S_cov), "information_form": _cond(J), "information_form_scaled": _cond(_scaled(J)),
            "posterior_over_prior": float(np.min(np.diag(np.linalg.inv(J)) / np.diag(np.asarray(P0))))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(RESULTS / "numerics.json"))
    args = ap.parse_args(argv)
    single32, batch32, single64 = rollouts(False, False), rollouts(False, True), rollouts(True, False)
    out = {"machine": machine_info(), "float32_eps": float(np.finfo(np.float32).eps),
           "kf": kf_conditioning(), "uko": uko_conditioning(),
           "batch_vs_single_float32": difference(batch32, single32), "float32_vs_float64": difference(single32, single64)}
    write_json(args.out, out)
    kf, uk = out["kf"], out["uko"]
    print(f"KF covariance after {kf['frames']} frames: condition {kf['condition']:.2e}, correlation {kf['correlation_condition']:.1f}")
    print(f"UKO update at Exp. I's start: covariance form {uk['covariance_form']:.2e}, information form "
          f"{uk['information_form']:.2e} ({uk['information_form_scaled']:.1f} scaled); posterior/prior "
          f"{uk['posterior_over_prior']:.1e}")
    for name in ("batch_vs_single_float32", "float32_vs_float64"):
        d = out[name]
        print(f"{name}: est_pose {d['est_pose_m']:.1e} m / {d['est_pose_rad']:.1e} rad, u {d['u_relative']:.1e} (relative)")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
