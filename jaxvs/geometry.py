"""Rotations and rigid-body poses, in the paper's convention.

A pose is a 6-vector ``[X, Y, Z, roll, pitch, yaw]`` in [m, m, m, rad, rad,
rad] whose rotation is ``R = Rz(roll) @ Ry(pitch) @ Rx(yaw)`` (the paper's
eq. 1 and 3: ``R[0, 0] = cos(roll) cos(pitch)``). In the camera frame the
optical axis is z, so ``roll`` is the paper's A (about z) and ``pitch`` its B
(about y); rotation about x (``yaw``) is not a task axis of the 5-DOF robot.

!!! warning "roll is about z"
    The names are the paper's: ``roll`` turns about z and ``yaw`` about x.
    SciPy (``Rotation.from_euler("ZYX", [roll, pitch, yaw])`` gives the same
    matrix), jaxlie and ROS call the rotation about x "roll". Convert by the
    axes, not by the names.

Every function is pure JAX and safe under ``jit``, ``vmap`` and ``grad``:
square roots, ``arctan2`` and ``x / |x|`` use the "double where" so gradients
stay finite at identity and at the gimbal lock.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = [
    "rot_x",
    "rot_y",
    "rot_z",
    "euler_to_matrix",
    "matrix_to_euler",
    "pose_to_transform",
    "transform_to_pose",
    "compose",
    "invert",
    "compose_poses",
    "invert_pose",
    "transform_points",
    "skew",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "orientation_error",
    "wrap_angle",
    "GIMBAL_TOL",
]

#: |cos(pitch)| below which `matrix_to_euler` treats R as gimbal-locked.
GIMBAL_TOL = 1e-6


def _safe_norm(x, axis=-1):
    """Euclidean norm with a zero (not NaN) gradient at x = 0."""
    sq = jnp.sum(x * x, axis=axis)
    nonzero = sq > 0.0
    safe_sq = jnp.where(nonzero, sq, 1.0)
    return jnp.where(nonzero, jnp.sqrt(safe_sq), 0.0)


def _safe_arctan2(y, x):
    """arctan2 with finite gradients at (0, 0) (returns 0 there)."""
    zero = (x == 0.0) & (y == 0.0)
    safe_x = jnp.where(zero, 1.0, x)
    safe_y = jnp.where(zero, 0.0, y)
    return jnp.where(zero, 0.0, jnp.arctan2(safe_y, safe_x))


def rot_x(angle):
    """Rotation about x by ``angle`` [rad]: (..., 3, 3)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack(
        [jnp.stack([o, z, z], -1), jnp.stack([z, c, -s], -1), jnp.stack([z, s, c], -1)], -2
    )


def rot_y(angle):
    """Rotation about y by ``angle`` [rad]: (..., 3, 3)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack(
        [jnp.stack([c, z, s], -1), jnp.stack([z, o, z], -1), jnp.stack([-s, z, c], -1)], -2
    )


def rot_z(angle):
    """Rotation about z by ``angle`` [rad]: (..., 3, 3)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack(
        [jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1), jnp.stack([z, z, o], -1)], -2
    )


def euler_to_matrix(roll, pitch, yaw):
    """R = Rz(roll) Ry(pitch) Rx(yaw); angles [rad], broadcastable -> (..., 3, 3)."""
    roll, pitch, yaw = jnp.broadcast_arrays(
        jnp.asarray(roll), jnp.asarray(pitch), jnp.asarray(yaw)
    )
    return rot_z(roll) @ rot_y(pitch) @ rot_x(yaw)


def matrix_to_euler(R):
    """Inverse of [`euler_to_matrix`][jaxvs.geometry.euler_to_matrix]: (..., 3, 3) -> (roll, pitch, yaw) [rad].

    Branch: pitch in [-pi/2, pi/2] (cos(pitch) >= 0), roll and yaw in
    (-pi, pi]. Pitch is computed as ``atan2(-R20, hypot(R00, R10))``, which is
    well conditioned near +-pi/2, unlike ``asin``.

    Gimbal lock (|cos(pitch)| < `GIMBAL_TOL`): only roll - yaw (pitch =
    +pi/2) or roll + yaw (pitch = -pi/2) is defined; we return yaw = 0 and put
    the whole rotation about z into roll, ``roll = atan2(-R01, R11)``, which is
    exact for either sign of pitch.
    """
    R = jnp.asarray(R)
    cos_pitch = _safe_norm(jnp.stack([R[..., 0, 0], R[..., 1, 0]], -1))
    pitch = jnp.arctan2(-R[..., 2, 0], cos_pitch)
    locked = cos_pitch < GIMBAL_TOL
    # Double where: the regular-branch atan2 arguments are (0, 0) in the lock.
    roll_regular = _safe_arctan2(
        jnp.where(locked, 0.0, R[..., 1, 0]), jnp.where(locked, 1.0, R[..., 0, 0])
    )
    yaw_regular = _safe_arctan2(
        jnp.where(locked, 0.0, R[..., 2, 1]), jnp.where(locked, 1.0, R[..., 2, 2])
    )
    roll_locked = _safe_arctan2(-R[..., 0, 1], R[..., 1, 1])
    roll = jnp.where(locked, roll_locked, roll_regular)
    yaw = jnp.where(locked, 0.0, yaw_regular)
    return roll, pitch, yaw


def pose_to_transform(pose):
    """Pose (..., 6) [m, rad] -> homogeneous transform (..., 4, 4)."""
    pose = jnp.asarray(pose)
    R = euler_to_matrix(pose[..., 3], pose[..., 4], pose[..., 5])
    top = jnp.concatenate([R, pose[..., :3, None]], axis=-1)
    bottom = jnp.broadcast_to(
        jnp.array([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), top.shape[:-2] + (1, 4)
    )
    return jnp.concatenate([top, bottom], axis=-2)


def transform_to_pose(T):
    """Homogeneous transform (..., 4, 4) -> pose (..., 6) [m, rad]."""
    T = jnp.asarray(T)
    roll, pitch, yaw = matrix_to_euler(T[..., :3, :3])
    return jnp.concatenate([T[..., :3, 3], jnp.stack([roll, pitch, yaw], -1)], axis=-1)


def compose(T_ab, T_bc):
    """T_ac = T_ab @ T_bc for (..., 4, 4) transforms."""
    return jnp.asarray(T_ab) @ jnp.asarray(T_bc)


def invert(T):
    """Inverse of a rigid transform (..., 4, 4), using R^T (no general inverse)."""
    T = jnp.asarray(T)
    Rt = jnp.swapaxes(T[..., :3, :3], -1, -2)
    t = -(Rt @ T[..., :3, 3:4])
    top = jnp.concatenate([Rt, t], axis=-1)
    return jnp.concatenate([top, T[..., 3:4, :]], axis=-2)


def compose_poses(pose_ab, pose_bc):
    """Pose of c in a, given pose of b in a and pose of c in b (all (..., 6))."""
    return transform_to_pose(compose(pose_to_transform(pose_ab), pose_to_transform(pose_bc)))


def invert_pose(pose_ab):
    """Pose of a in b, given pose of b in a: (..., 6)."""
    return transform_to_pose(invert(pose_to_transform(pose_ab)))


def transform_points(T, points):
    """Apply T (4, 4) to points (n, 3): R p + t -> (n, 3)."""
    T = jnp.asarray(T)
    return jnp.asarray(points) @ jnp.swapaxes(T[..., :3, :3], -1, -2) + T[..., None, :3, 3]


def skew(w):
    """Cross-product matrix [w]x of w (..., 3) -> (..., 3, 3)."""
    w = jnp.asarray(w)
    z = jnp.zeros_like(w[..., 0])
    return jnp.stack(
        [
            jnp.stack([z, -w[..., 2], w[..., 1]], -1),
            jnp.stack([w[..., 2], z, -w[..., 0]], -1),
            jnp.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def rotvec_to_matrix(rotvec):
    """Rodrigues: axis-angle theta*u (..., 3) -> R (..., 3, 3); exact gradient at 0."""
    rotvec = jnp.asarray(rotvec)
    theta_sq = jnp.sum(rotvec * rotvec, axis=-1)
    small = theta_sq < 1e-8
    safe_sq = jnp.where(small, 1.0, theta_sq)
    theta = jnp.sqrt(safe_sq)
    # Taylor series near 0: sin(t)/t = 1 - t^2/6, (1 - cos t)/t^2 = 1/2 - t^2/24.
    a = jnp.where(small, 1.0 - theta_sq / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta_sq / 24.0, (1.0 - jnp.cos(theta)) / safe_sq)
    K = skew(rotvec)
    eye = jnp.eye(3, dtype=K.dtype)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def matrix_to_rotvec(R):
    """Log map: R (..., 3, 3) -> theta*u (..., 3), theta in [0, pi]; finite gradient at I.

    Near theta = pi the antisymmetric part vanishes; the axis is then taken
    from the symmetric part (largest diagonal column of R + I), so the result
    stays accurate there too.
    """
    R = jnp.asarray(R)
    trace = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cos_t = jnp.clip((trace - 1.0) / 2.0, -1.0, 1.0)
    vee = 0.5 * jnp.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    sin_t = _safe_norm(vee)
    theta = _safe_arctan2(sin_t, cos_t)
    small = sin_t < 1e-6
    near_pi = small & (cos_t < 0.0)
    # Regular branch: theta / sin(theta) * vee.
    safe_sin = jnp.where(small, 1.0, sin_t)
    regular = (theta / safe_sin)[..., None] * vee
    # theta ~ 0: theta/sin(theta) ~ 1 + theta^2/6.
    near_zero = (1.0 + (1.0 - cos_t)[..., None] / 3.0) * vee
    # theta ~ pi: R + I = 2 u u^T; take the column with the largest diagonal.
    eye = jnp.eye(3, dtype=R.dtype)
    B = R + eye
    diag = jnp.stack([B[..., 0, 0], B[..., 1, 1], B[..., 2, 2]], -1)
    k = jnp.argmax(diag, axis=-1)
    col = jnp.take_along_axis(B, k[..., None, None], axis=-1)[..., 0]
    col_norm = _safe_norm(col)
    axis = col / jnp.where(col_norm > 0, col_norm, 1.0)[..., None]
    # Choose the sign that agrees with the (tiny) antisymmetric part.
    sign = jnp.where(jnp.sum(axis * vee, -1) < 0.0, -1.0, 1.0)
    at_pi = (sign * theta)[..., None] * axis
    return jnp.where(near_pi[..., None], at_pi, jnp.where(small[..., None], near_zero, regular))


def wrap_angle(angle):
    """Wrap angles [rad] to [-pi, pi)."""
    return jnp.mod(jnp.asarray(angle) + jnp.pi, 2.0 * jnp.pi) - jnp.pi


def orientation_error(R, R_desired=None):
    """The paper's 2 rotational task errors (A about z, B about y) [rad]: (..., 2).

    The error rotation is ``R_e = R_desired^T R`` (identity when the target
    frame has the desired orientation in the camera frame) read in the paper's
    Euler convention: A = roll (about the optical axis z), B = pitch (about
    y). Rotation about x is not a task axis of the 5-DOF robot and is dropped.
    Equals ``[roll, pitch]`` of the relative pose when ``R_desired`` is None.
    """
    R = jnp.asarray(R)
    if R_desired is not None:
        R = jnp.swapaxes(jnp.asarray(R_desired), -1, -2) @ R
    roll, pitch, _ = matrix_to_euler(R)
    return jnp.stack([roll, pitch], -1)
