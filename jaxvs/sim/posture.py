"""The camera's task geometry and where the loop's IK takes the arm.

The paper's task errors of a pose ([`error_from_pose`][jaxvs.sim.posture.error_from_pose]), the target's
pose in a camera frame ([`relative_pose`][jaxvs.sim.posture.relative_pose]), the camera twist a command
makes ([`camera_twist`][jaxvs.sim.posture.camera_twist]), and the posture the loop's IK drives the arm
to from HOME to see a target at the desired pose (`posture`,
[`joint_margin`][jaxvs.sim.workspace.joint_margin]). The closed loop ([`jaxvs.sim.closed_loop`][jaxvs.sim.closed_loop]), the
reach checks ([`jaxvs.sim.workspace`][jaxvs.sim.workspace]) and the scenarios' reach scaling
([`jaxvs.sim.scenarios`][jaxvs.sim.scenarios]) build on it; it builds on none of them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import geometry
from ..robot import IKConfig, ik_step
from ..robot.description import RV2AJ, Robot
from ..robot.kinematics import TASK_ROWS, forward_kinematics

__all__ = ["DESIRED_POSE", "error_from_pose", "relative_pose", "camera_twist", "pose_rate_from_twist", "posture", "solve", "joint_margin",
           "REACH_ITERS", "REACH_DT", "REACH_GAIN"]

#: The desired relative pose: 18 cm straight ahead, aligned (Table 2's discussion).
DESIRED_POSE = np.array([0.0, 0.0, 0.18, 0.0, 0.0, 0.0])
#: The IK drive of `posture`: iterations, seconds per iteration, gain [1/s] (half the error per iteration).
REACH_ITERS = 120
REACH_DT = 0.1
REACH_GAIN = 5.0


def error_from_pose(pose, desired_pose):
    """The paper's 5 task errors (5,): position minus desired [m], then A, B of
    R_desired^T R [rad]."""
    pose = jnp.asarray(pose)
    desired_pose = jnp.asarray(desired_pose, pose.dtype)
    R = geometry.euler_to_matrix(pose[3], pose[4], pose[5])
    R_d = geometry.euler_to_matrix(desired_pose[3], desired_pose[4], desired_pose[5])
    return jnp.concatenate([pose[:3] - desired_pose[:3], geometry.orientation_error(R, R_d)])


def relative_pose(T_wc, world_pose):
    """The target's pose (6,) in the camera frame for the camera pose T_wc (4, 4) and the target's world pose (6,)."""
    T_wt = geometry.pose_to_transform(world_pose)
    return geometry.transform_to_pose(geometry.invert(T_wc) @ T_wt)


def camera_twist(u, p_hat):
    """Camera twist (6,) [nu, omega] in the camera frame for the command u (5,)
    on (x, y, z, A, B) with the target at p_hat (3,) [m] (step 5 of the loop)."""
    omega = jnp.stack([jnp.zeros_like(u[0]), -u[4], -u[3]])
    nu = -u[:3] - jnp.cross(omega, p_hat)
    return jnp.concatenate([nu, omega])


def pose_rate_from_twist(pose_hat, twist):
    """Rate of the target's relative pose (6,) caused by a camera twist (6,):
    p-dot = -nu - omega x p; Euler rates of R-dot = -[omega]x R."""
    p = pose_hat[:3]
    nu, omega = twist[:3], twist[3:]
    R = geometry.euler_to_matrix(pose_hat[3], pose_hat[4], pose_hat[5])
    R_dot = -geometry.skew(omega) @ R
    _, euler_rate = jax.jvp(lambda M: jnp.stack(geometry.matrix_to_euler(M)), (R,), (R_dot,))
    return jnp.concatenate([-nu - jnp.cross(omega, p), euler_rate])


def solve(world_pose, desired_pose, ik: IKConfig, robot: Robot = RV2AJ):
    """Residual error (5,) after driving the IK from HOME towards the camera
    pose that sees ``world_pose`` at ``desired_pose``."""
    return posture(world_pose, desired_pose, ik, robot)[1]


def posture(world_pose, desired_pose, ik: IKConfig, robot: Robot = RV2AJ):
    """(q (6,), residual error (5,)) where the IK, driven from HOME towards
    the camera pose that sees ``world_pose`` at ``desired_pose``, stops."""
    dtype = world_pose.dtype

    def error(q):
        rel = relative_pose(forward_kinematics(q, robot), world_pose)
        return rel, error_from_pose(rel, desired_pose)

    def body(_, q):
        rel, e = error(q)
        twist = camera_twist(-REACH_GAIN * e, rel[:3])  # the loop's sign: e-dot = u
        return ik_step(q, twist[jnp.array(TASK_ROWS)], REACH_DT, ik, robot=robot)[0]

    q = jax.lax.fori_loop(0, REACH_ITERS, body, jnp.asarray(np.asarray(robot.home), dtype))
    return q, error(q)[1]


def joint_margin(relative_poses, desired_pose=DESIRED_POSE, *, robot: Robot = RV2AJ, ik: IKConfig = IKConfig()):
    """For targets at ``relative_poses`` (..., 6) [m, rad] in the frame of
    the camera at HOME: (margin (...,) [rad], residual (..., 5)). The loop's
    IK ([`jaxvs.robot.ik_step`][jaxvs.robot.kinematics.ik_step], with its null space and limits) drives
    the camera from HOME to see each target at ``desired_pose``; margin is
    the least distance of an arm joint (the carriage excluded) to its limits
    where it stops, residual the task error left (non-zero: out of reach).
    Traceable (jit, vmap); a kinematic bound, the closed loop's path between
    poses may come closer."""
    rel = jnp.asarray(relative_poses)
    dtype = jnp.result_type(rel, float)
    T_wc = forward_kinematics(jnp.asarray(np.asarray(robot.home), dtype), robot)
    world = geometry.transform_to_pose(T_wc @ geometry.pose_to_transform(rel.reshape(-1, 6).astype(dtype)))
    q, residual = jax.vmap(lambda wp: posture(wp, jnp.asarray(desired_pose, dtype), ik, robot))(world)
    lo, hi = jnp.asarray(np.asarray(robot.lower), dtype), jnp.asarray(np.asarray(robot.upper), dtype)
    margin = jnp.min(jnp.minimum(q - lo, hi - q)[:, 1:], axis=1)
    return margin.reshape(rel.shape[:-1]), residual.reshape(rel.shape[:-1] + (5,))
