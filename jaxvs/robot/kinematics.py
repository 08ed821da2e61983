"""Forward kinematics, the geometric Jacobian and resolved-rate IK of the RV-2AJ + gantry.

Task axes (the paper's 5): the camera twist in the camera frame,
``[v_x, v_y, v_z, w_z (A), w_y (B)]`` [m/s, rad/s]. Rotation about the
camera x axis is not a task axis; with 6 joints and 5 task axes one degree
of redundancy remains, which the IK spends (in the null space) on keeping
the joints, the arm's in particular, away from their limits.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import _linalg
from .._validate import check_shape, is_concrete
from ..geometry import transform_to_pose
from . import rv2aj

__all__ = [
    "forward_kinematics",
    "link_frames",
    "camera_pose",
    "geometric_jacobian",
    "task_jacobian",
    "IKConfig",
    "IKInfo",
    "ik_step",
    "check_joints",
    "TASK_ROWS",
]

#: Rows of the camera-frame twist [v (3), w (3)] that are task axes: v, w_z, w_y.
TASK_ROWS = (0, 1, 2, 5, 4)


def check_joints(q, name: str = "q") -> None:
    """Shape (6,), finite and within the joint limits (concrete values only)."""
    check_shape(name, q, (rv2aj.N_JOINTS,))
    if is_concrete(q):
        arr = np.asarray(q, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite, got {arr}")
        low = arr < rv2aj.LOWER_LIMITS - 1e-9
        high = arr > rv2aj.UPPER_LIMITS + 1e-9
        if np.any(low | high):
            bad = [
                f"{rv2aj.JOINT_NAMES[i]}={arr[i]:.4g} not in [{rv2aj.LOWER_LIMITS[i]:.4g}, {rv2aj.UPPER_LIMITS[i]:.4g}]"
                for i in np.flatnonzero(low | high)
            ]
            raise ValueError(f"{name} outside the joint limits: " + "; ".join(bad))


def _dh(theta, d, a, alpha):
    ct, st = jnp.cos(theta), jnp.sin(theta)
    ca, sa = jnp.cos(alpha), jnp.sin(alpha)
    z, o = jnp.zeros_like(ct), jnp.ones_like(ct)
    return jnp.stack(
        [
            jnp.stack([ct, -st * ca, st * sa, a * ct]),
            jnp.stack([st, ct * ca, -ct * sa, a * st]),
            jnp.stack([z, sa * o, ca * o, d * o]),
            jnp.stack([z, z, z, o]),
        ]
    )


def link_frames(q):
    """World poses of the base and the 5 DH frames, then the camera: (7, 4, 4).

    Frame 0 is the robot base (on the gantry carriage), frame i (1..5) the DH
    frame after joint i, frame 6 the camera (optical axis +z)."""
    q = jnp.asarray(q)
    dtype = jnp.result_type(q, float)
    base = jnp.eye(4, dtype=dtype).at[0, 3].set(q[0])
    frames = [base]
    T = base
    for i in range(5):
        theta = q[i + 1] + rv2aj.DH_THETA_OFFSET[i]
        T = T @ _dh(theta, rv2aj.DH_D[i], rv2aj.DH_A[i], rv2aj.DH_ALPHA[i]).astype(dtype)
        frames.append(T)
    frames.append(T @ jnp.asarray(rv2aj.T_FLANGE_CAMERA, dtype))
    return jnp.stack(frames)


def forward_kinematics(q):
    """Camera pose in the world frame as a transform (4, 4), for q (6,)."""
    return link_frames(q)[-1]


def camera_pose(q):
    """Camera pose in the world frame as [X, Y, Z, roll, pitch, yaw] (6,)."""
    return transform_to_pose(forward_kinematics(q))


def geometric_jacobian(q):
    """J (6, 6) with [v; w] = J q_dot: camera-origin velocity and angular
    velocity, both in world coordinates."""
    F = link_frames(q)
    p_cam = F[-1, :3, 3]
    cols = [jnp.concatenate([jnp.array([1.0, 0.0, 0.0], F.dtype), jnp.zeros(3, F.dtype)])]  # gantry along x
    for i in range(5):
        z = F[i, :3, 2]  # joint i+1 rotates about z of frame i
        cols.append(jnp.concatenate([jnp.cross(z, p_cam - F[i, :3, 3]), z]))
    return jnp.stack(cols, axis=-1)


def task_jacobian(q):
    """J_task (5, 6): the camera-frame twist rows [v_x, v_y, v_z, w_z, w_y]."""
    F = link_frames(q)
    R = F[-1, :3, :3]
    J = geometric_jacobian(q)
    J_cam = jnp.concatenate([R.T @ J[:3], R.T @ J[3:]], axis=0)
    return J_cam[jnp.array(TASK_ROWS)]


@dataclasses.dataclass(frozen=True)
class IKConfig:
    """Resolved-rate IK settings (static).

    Damped least squares with the damping of Nakamura / Chiaverini:
    lambda^2 = damping_max^2 (1 - (w / w_threshold)^2) for manipulability
    w = sqrt(det(J J^T)) below w_threshold, 0 above. The null space (one
    dimension: 6 joints, 5 task axes) descends the joint-limit barrier
    H = -sum_i weight_i log(4 (q_i - lo_i)(hi_i - q_i) / span_i^2), which is 0
    at mid-range and steep near a limit; the gantry weighs less than the arm
    joints, so the carriage moves to keep the arm away from its limits.
    speed_limit_scale in (0, 1] scales the joint speed limits (a slower
    drive, or a saturation fault)."""

    damping_max: float = 0.05
    manipulability_threshold: float = 0.01
    nullspace_gain: float = 0.5
    joint_weights: tuple = (0.1, 1.0, 1.0, 1.0, 1.0, 1.0)
    limit_margin: float = 1e-4
    speed_limit_scale: float = 1.0

    def __post_init__(self):
        if not (np.isfinite(self.speed_limit_scale) and 0 < self.speed_limit_scale <= 1):
            raise ValueError(f"IKConfig.speed_limit_scale must be in (0, 1], got {self.speed_limit_scale!r}")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class IKInfo:
    """manipulability w; damping lambda^2; speed_scale in (0, 1] (uniform
    scaling applied for the speed limits); at_limit (6,) joints clamped at a
    position limit this step."""

    manipulability: jax.Array
    damping: jax.Array
    speed_scale: jax.Array
    at_limit: jax.Array


def ik_step(q, twist, dt: float, config: IKConfig = IKConfig()):
    """One resolved-rate step: joint rates for a camera-frame task twist (5,).

    q_dot = J^T (J J^T + lambda^2 I)^-1 twist + (I - J# J) q_dot_0, then
    uniformly scaled so no joint exceeds its speed limit, then each joint's
    step clamped so it never leaves its position limits.
    Returns (q_next (6,), q_dot (6,), :class:`IKInfo`)."""
    q = jnp.asarray(q)
    dtype = jnp.result_type(q, float)
    twist = jnp.asarray(twist, dtype)
    J = task_jacobian(q)
    JJt = J @ J.T
    det = jnp.prod(jnp.diagonal(_linalg.cholesky(JJt)) ** 2)
    w = jnp.sqrt(jnp.maximum(det, 0.0) + jnp.finfo(dtype).tiny)
    ratio = jnp.minimum(w / config.manipulability_threshold, 1.0)
    lam2 = config.damping_max**2 * (1.0 - ratio**2)
    A = JJt + lam2 * jnp.eye(5, dtype=dtype)
    L = _linalg.cholesky(A)
    qdot_task = J.T @ _linalg.cho_solve(L, twist)
    # Null space: descend the weighted joint-limit cost.
    lower, upper = jnp.asarray(rv2aj.LOWER_LIMITS, dtype), jnp.asarray(rv2aj.UPPER_LIMITS, dtype)
    mid, span = 0.5 * (lower + upper), upper - lower
    weights = jnp.asarray(config.joint_weights, dtype)
    # H = -sum w log(4 (q - lo)(hi - q) / span^2): 0 at mid-range, steep near a limit.
    d_lo = jnp.maximum(q - lower, 1e-6 * span)
    d_hi = jnp.maximum(upper - q, 1e-6 * span)
    grad_H = weights * (1.0 / d_hi - 1.0 / d_lo)
    qdot0 = -config.nullspace_gain * grad_H * (span / 2.0) ** 2 / 4.0  # rate units per joint
    J_pinv_J = J.T @ _linalg.cho_solve(L, J)
    qdot = qdot_task + qdot0 - J_pinv_J @ qdot0
    # Speed limits: one scale for all joints keeps the direction of motion.
    vmax = jnp.asarray(rv2aj.SPEED_LIMITS, dtype) * config.speed_limit_scale
    scale = jnp.minimum(1.0, jnp.min(vmax / jnp.maximum(jnp.abs(qdot), 1e-12)))
    qdot = qdot * scale
    # Position limits: clamp the step per joint (never past a limit).
    lo = lower + config.limit_margin
    hi = upper - config.limit_margin
    q_next = jnp.clip(q + dt * qdot, jnp.minimum(lo, q), jnp.maximum(hi, q))
    at_limit = jnp.abs(q_next - (q + dt * qdot)) > 0
    qdot = (q_next - q) / dt
    return q_next, qdot, IKInfo(manipulability=w, damping=lam2, speed_scale=scale, at_limit=at_limit)
