"""The paper's loop (Fig. 4) as one pure step and a ``lax.scan`` rollout.

Per frame (T = 1/30 s):

1. true relative pose: the target (world pose from the trajectory) in the
   camera frame of the robot's current joints (forward kinematics);
2. camera: project the markers, add Gaussian pixel noise, visibility mask
   (optionally a dropped frame);
3. estimator: UKO -> KF, told the pose rate the last command caused;
4. controller: error e = (estimated pose - desired) on (x, y, z, A, B), the
   KF's estimate of the target's own motion v_t, SMC command u;
5. camera twist: nu = -u_xyz - omega x p_hat (the camera turns about the
   target, so rotating does not drag x), omega_z = -u_A, omega_y = -u_B;
6. robot: one resolved-rate IK step; the inner controller tracks it exactly.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import camera as camera_mod
from .. import geometry
from .._validate import check_int, check_positive, check_shape, is_concrete
from ..control import Gains, SMCConfig, lyapunov, lyapunov_dot_fd, smc_command
from ..estimation import EstimatorConfig, default_estimator_config
from ..estimation import cascade
from ..robot import IKConfig, geometric_jacobian, ik_step, rv2aj
from ..robot.mjx import make_forward_kinematics
from .scenarios import DESIRED_POSE, Trajectory

__all__ = ["SimConfig", "SimState", "Trace", "rollout", "step", "init", "error_from_pose", "default_sim_config"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Fixed settings of the loop. Data fields: estimator (camera, target,
    filter noise), desired_pose (6,), pixel_sigma [px] (the simulated camera's
    noise), frame_drop_prob. Static: smc, ik, latency (0 or 1 frame),
    fk_backend ("dh" | "mjx")."""

    estimator: EstimatorConfig
    desired_pose: jax.Array = dataclasses.field(default_factory=lambda: DESIRED_POSE.astype(np.float32))
    pixel_sigma: jax.Array | float = camera_mod.DEFAULT_PIXEL_SIGMA
    frame_drop_prob: jax.Array | float = 0.0
    smc: SMCConfig = dataclasses.field(default=SMCConfig(), metadata=dict(static=True))
    ik: IKConfig = dataclasses.field(default=IKConfig(), metadata=dict(static=True))
    latency: int = dataclasses.field(default=0, metadata=dict(static=True))
    fk_backend: str = dataclasses.field(default="dh", metadata=dict(static=True))

    def __post_init__(self):
        if is_concrete(self.desired_pose):
            check_shape("desired_pose", self.desired_pose, (6,))
        if is_concrete(self.pixel_sigma):
            check_positive("pixel_sigma", self.pixel_sigma, allow_zero=True)
        if is_concrete(self.frame_drop_prob) and not 0.0 <= float(np.asarray(self.frame_drop_prob)) < 1.0:
            raise ValueError(f"frame_drop_prob must be in [0, 1), got {self.frame_drop_prob!r}")
        if self.latency not in (0, 1):
            raise ValueError(f"latency must be 0 or 1 frame, got {self.latency!r}")
        if self.fk_backend not in ("dh", "mjx"):
            raise ValueError(f"unknown fk_backend {self.fk_backend!r}; choose 'dh' or 'mjx'")

    @property
    def dt(self) -> float:
        return self.estimator.dt


def default_sim_config(law: str = "implicit", switch: str = "sat", **kwargs) -> SimConfig:
    """Paper camera, 8 cm target, default estimator, the given SMC law / switch."""
    estimator = kwargs.pop("estimator", None) or default_estimator_config()
    smc = kwargs.pop("smc", None) or SMCConfig(law=law, switch=switch)
    return SimConfig(estimator=estimator, smc=smc, **kwargs)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SimState:
    """q (6,) joints; estimator state; pending (5,) command awaiting a frame
    of latency; pose_rate (6,) the relative-pose rate the last camera motion
    caused (told to the KF); key."""

    q: jax.Array
    estimator: cascade.EstimatorState
    pending: jax.Array
    pose_rate: jax.Array
    key: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trace:
    """Per-step records (leading axis N): true_relative, est_pose (6) [m, rad];
    est_velocity (6) the target-motion estimate; e_true, e_est (5) errors on
    (x, y, z, A, B) [m | rad]; S (5) the controller's surface [cm/s | deg/s];
    u (5) command [m/s | rad/s]; limited (5) velocity limit active; V, V_dot
    (5) per-axis Lyapunov function and its finite-difference rate; q, qdot
    (6) joints; visible (n,) markers; measured (bool) KF update used."""

    true_relative: jax.Array
    est_pose: jax.Array
    est_velocity: jax.Array
    e_true: jax.Array
    e_est: jax.Array
    S: jax.Array
    u: jax.Array
    limited: jax.Array
    V: jax.Array
    V_dot: jax.Array
    q: jax.Array
    qdot: jax.Array
    visible: jax.Array
    measured: jax.Array


def error_from_pose(pose, desired_pose):
    """The paper's 5 task errors (5,): position minus desired [m], then A, B of
    R_desired^T R [rad]."""
    pose = jnp.asarray(pose)
    desired_pose = jnp.asarray(desired_pose, pose.dtype)
    R = geometry.euler_to_matrix(pose[3], pose[4], pose[5])
    R_d = geometry.euler_to_matrix(desired_pose[3], desired_pose[4], desired_pose[5])
    return jnp.concatenate([pose[:3] - desired_pose[:3], geometry.orientation_error(R, R_d)])


def _relative_pose(T_wc, world_pose):
    T_wt = geometry.pose_to_transform(world_pose)
    return geometry.transform_to_pose(geometry.invert(T_wc) @ T_wt)


def _camera_twist(u, p_hat):
    """Camera twist (6,) [nu, omega] in the camera frame for the command u (5,)."""
    omega = jnp.stack([jnp.zeros_like(u[0]), -u[4], -u[3]])
    nu = -u[:3] - jnp.cross(omega, p_hat)
    return jnp.concatenate([nu, omega])


def _pose_rate_from_twist(pose_hat, twist):
    """Rate of the target's relative pose (6,) caused by a camera twist (6,):
    p-dot = -nu - omega x p; Euler rates of R-dot = -[omega]x R."""
    p = pose_hat[:3]
    nu, omega = twist[:3], twist[3:]
    R = geometry.euler_to_matrix(pose_hat[3], pose_hat[4], pose_hat[5])
    R_dot = -geometry.skew(omega) @ R
    _, euler_rate = jax.jvp(lambda M: jnp.stack(geometry.matrix_to_euler(M)), (R,), (R_dot,))
    return jnp.concatenate([-nu - jnp.cross(omega, p), euler_rate])


def _observe(config: SimConfig, rel_pose, key):
    k_noise, k_drop = jax.random.split(key)
    pixels, visible = camera_mod.project_points(
        config.estimator.camera,
        geometry.transform_points(geometry.pose_to_transform(rel_pose), config.estimator.points_obj),
    )
    pixels = pixels + config.pixel_sigma * jax.random.normal(k_noise, pixels.shape, pixels.dtype)
    dropped = jax.random.uniform(k_drop) < config.frame_drop_prob
    return pixels, visible & ~dropped


def init(config: SimConfig, trajectory: Trajectory, key, q0=None) -> SimState:
    """Robot at HOME (or q0), estimator cold-started on the first frame."""
    fk = make_forward_kinematics(config.fk_backend)
    dtype = jnp.asarray(trajectory.world_poses).dtype
    q = jnp.asarray(rv2aj.HOME if q0 is None else q0, dtype)
    k_obs, key = jax.random.split(key)
    rel = _relative_pose(fk(q), trajectory.world_poses[0])
    pixels, visible = _observe(config, rel, k_obs)
    est = cascade.init(config.estimator, pixels, visible)
    zeros5 = jnp.zeros(5, dtype)
    return SimState(q=q, estimator=est, pending=zeros5, pose_rate=jnp.zeros(6, dtype), key=key)


def step(gains: Gains, config: SimConfig, state: SimState, world_pose):
    """One frame of the loop. Returns (state, per-step record dict)."""
    fk = make_forward_kinematics(config.fk_backend)
    key, k_obs = jax.random.split(state.key)
    T_wc = fk(state.q)
    rel = _relative_pose(T_wc, world_pose)
    pixels, visible = _observe(config, rel, k_obs)
    est_state, est = cascade.step(config.estimator, state.estimator, pixels, visible, control=state.pose_rate)
    e_est = error_from_pose(est.pose, config.desired_pose)
    v_target = est.velocity[:5]
    out = smc_command(gains, config.smc, e_est, v_target, relative_velocity=v_target + state.pose_rate[:5],
                      target_acceleration=est.acceleration[:5])
    u_now = out.u
    u_apply = state.pending if config.latency == 1 else u_now
    twist = _camera_twist(u_apply, est.pose[:3])
    q_next, qdot, _ = ik_step(state.q, twist[jnp.array([0, 1, 2, 5, 4])], config.dt, config.ik)
    # The camera motion the robot actually made (after speed / joint limits).
    J = geometric_jacobian(state.q)
    R = T_wc[:3, :3]
    realized = jnp.concatenate([R.T @ (J[:3] @ qdot), R.T @ (J[3:] @ qdot)])
    pose_rate = _pose_rate_from_twist(est.pose, realized)
    record = dict(
        true_relative=rel,
        est_pose=est.pose,
        est_velocity=est.velocity,
        e_true=error_from_pose(rel, config.desired_pose),
        e_est=e_est,
        S=out.S,
        u=u_apply,
        limited=out.limited,
        q=state.q,
        qdot=qdot,
        visible=visible,
        measured=est.measured,
    )
    new_state = SimState(q=q_next, estimator=est_state, pending=u_now, pose_rate=pose_rate, key=key)
    return new_state, record


def rollout(params: Gains, config: SimConfig, trajectory: Trajectory, key) -> Trace:
    """Run the loop over the whole trajectory (one ``lax.scan``); pure in
    (params, config, trajectory, key). Batch with ``jax.vmap``."""
    check_shape("trajectory.world_poses", trajectory.world_poses, (None, 6))
    state = init(config, trajectory, key)
    _, rec = jax.lax.scan(lambda s, wp: step(params, config, s, wp), state, trajectory.world_poses)
    V = lyapunov(rec["S"])
    return Trace(V=V, V_dot=lyapunov_dot_fd(rec["S"], config.dt), **rec)
