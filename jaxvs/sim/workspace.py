"""Where the loop can go: a desired pose the camera can see, targets the robot can reach.

Both are checked where values enter (``SimConfig``; [`jaxvs.sim.evaluate`][jaxvs.sim.monte_carlo.evaluate]
on each run's start), so a goal the servo could never meet is an error naming the
argument, not a run that silently fails.

* [`check_desired_pose`][jaxvs.sim.workspace.check_desired_pose]: at ``desired_pose`` every marker lies at least
  `MIN_DEPTH` in front of the camera and projects inside the image
  with `IMAGE_MARGIN` of its size to spare (the servo converges to
  that view, so a goal outside the image ends with the target lost).
* [`reach`][jaxvs.sim.workspace.reach] / [`check_reachable`][jaxvs.sim.workspace.check_reachable]: for target world poses, whether
  joints within their limits put the camera where it sees the target at
  ``desired_pose`` on the five controlled axes. It runs the loop's own
  resolved-rate IK ([`jaxvs.robot.ik_step`][jaxvs.robot.kinematics.ik_step], joint and speed limits
  included) on the true error from HOME until it stops moving, so "reachable"
  means "the loop's robot gets there", not a looser analytic bound.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .. import camera as camera_mod
from .. import geometry
from ..robot import IKConfig
from ..robot.description import RV2AJ, Robot
from .posture import DESIRED_POSE, joint_margin, solve
from . import scenarios as scenarios_mod
from .scenarios import Trajectory

__all__ = ["MIN_DEPTH", "IMAGE_MARGIN", "REACH_TOLERANCE", "REACH_MARGIN", "check_desired_pose", "reach", "check_reachable",
           "joint_margin"]

#: Closest the markers may be to the camera at the desired pose [m].
MIN_DEPTH = 0.05
#: Margin to the image border at the desired pose, as a fraction of the image size.
IMAGE_MARGIN = 0.05
#: Largest residual error on (x, y, z) [m] and (A, B) [rad] that still counts
#: as within reach: beyond 10 cm / 20 deg the trajectory is out of the
#: robot's reach and refused as bad input. A frame the loop's IK gets to
#: within that (a joint at its limit near the edge of the workspace) makes a
#: run that may miss its tolerance, which the metrics report. Reachable
#: frames are reached to < 1e-4; jaxvs's own random trajectories are scaled
#: into reach with a joint margin (scenarios.random_smooth_batch's reach_margin).
REACH_TOLERANCE = (0.10, 0.10, 0.10, np.deg2rad(20.0), np.deg2rad(20.0))
#: Least distance [rad] of every arm joint to its limits that the random
#: scenarios keep at their start and waypoints (`joint_margin`;
#: `jaxvs.sim.scenarios.random_smooth_batch`'s ``reach_margin``).
REACH_MARGIN = scenarios_mod.REACH_MARGIN
#: Frames of a batch the reach check solves (the first frames and the
#: extremes of each world coordinate over the batch): one compile.
_REACH_FRAMES = 16


def check_desired_pose(desired_pose, camera, points_obj, *, name: str = "desired_pose") -> None:
    """Raise ValueError (naming ``name``) unless, with the target at
    ``desired_pose`` (6,) [m, rad] in the camera frame, every marker of
    ``points_obj`` (n, 3) is at least `MIN_DEPTH` in front of
    ``camera`` and inside its image with `IMAGE_MARGIN` to spare."""
    pose = np.asarray(desired_pose, dtype=float)
    if pose.shape != (6,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"{name} must be 6 finite numbers [x, y, z (m), roll, pitch, yaw (rad)], got {desired_pose!r}")
    pts = np.asarray(geometry.transform_points(geometry.pose_to_transform(pose), np.asarray(points_obj, float)))
    depth = pts[:, 2]
    if np.min(depth) < MIN_DEPTH:
        raise ValueError(f"{name} puts the target behind or too close to the camera: the nearest marker is at depth "
                         f"{np.min(depth):.3f} m (at least {MIN_DEPTH} m in front, +z is the optical axis)")
    u, v = np.asarray(camera_mod.project_points(camera, pts)[0]).T
    mu, mv = IMAGE_MARGIN * camera.width, IMAGE_MARGIN * camera.height
    outside = (u < mu) | (u > camera.width - mu) | (v < mv) | (v > camera.height - mv)
    if np.any(outside):
        i = int(np.argmax(outside))
        raise ValueError(f"{name} puts marker {i} at pixel ({u[i]:.0f}, {v[i]:.0f}), outside the {camera.width}x{camera.height} "
                         f"image less a {IMAGE_MARGIN:.0%} margin: the camera could not see the target there")


@functools.partial(jax.jit, static_argnames="robot")
def _solve_batch(world_poses, desired_pose, robot: Robot = RV2AJ):
    return jax.vmap(lambda wp: solve(wp, desired_pose, IKConfig(), robot))(world_poses)


def _frames(world_poses: np.ndarray) -> np.ndarray:
    """Indices (into the flattened (B * N, 6) frames) of the finite frames to
    check (none if no frame is finite: such runs are flagged by the loop)."""
    flat = world_poses.reshape(-1, 6)
    ok = np.flatnonzero(np.all(np.isfinite(flat), axis=1))
    if ok.size == 0:
        return ok
    n_steps = world_poses.shape[-2]
    pos = flat[ok, :3]
    starts = ok[np.isin(ok, np.arange(0, flat.shape[0], n_steps))][:4]
    extremes = ok[np.concatenate([np.argmin(pos, 0), np.argmax(pos, 0)])]
    # The frame farthest from the first (the largest move), then evenly spaced frames.
    far = ok[[int(np.argmax(np.linalg.norm(pos - pos[0], axis=1)))]]
    idx = list(dict.fromkeys([*starts.tolist(), *extremes.tolist(), *far.tolist()]))
    for i in ok[np.linspace(0, ok.size - 1, _REACH_FRAMES).round().astype(int)].tolist():
        if len(idx) >= _REACH_FRAMES:
            break
        if i not in idx:
            idx.append(i)
    return np.asarray((idx + [idx[-1]] * _REACH_FRAMES)[:_REACH_FRAMES])


def reach(trajectory: Trajectory, desired_pose=DESIRED_POSE, *, robot: Robot = RV2AJ):
    """For the frames of ``trajectory`` (batched or not) that bound it (its
    first frames and the extremes of each world coordinate over the batch,
    `_REACH_FRAMES` in all; non-finite frames are skipped), the residual task error (k, 5) [m, rad]
    the loop's IK is left with when it drives the camera from HOME to see
    the target at ``desired_pose``. Returns (frame indices into the
    flattened (B * N) frames, residuals). One compile for any batch."""
    wp = np.asarray(trajectory.world_poses, np.float32)
    if wp.ndim not in (2, 3) or wp.shape[-1] != 6 or wp.shape[-2] < 1:
        raise ValueError(f"trajectory.world_poses must have shape (N, 6) or (B, N, 6), got {wp.shape}")
    idx = _frames(wp)
    if idx.size == 0:
        return idx, np.zeros((0, 5), np.float32)
    residual = np.asarray(_solve_batch(jnp.asarray(wp.reshape(-1, 6)[idx]), jnp.asarray(desired_pose, jnp.float32), robot=robot))
    return idx, residual


def check_reachable(trajectory: Trajectory, desired_pose=DESIRED_POSE, *, name: str = "trajectory",
                    robot: Robot = RV2AJ) -> None:
    """Raise ValueError naming ``name`` when ``robot`` cannot bring the
    target of some frame of ``trajectory`` to ``desired_pose`` (see [`reach`][jaxvs.sim.workspace.reach])."""
    idx, residual = reach(trajectory, desired_pose, robot=robot)
    bad = np.any(np.abs(residual) > np.asarray(REACH_TOLERANCE), axis=1)
    if np.any(bad):
        j = int(np.argmax(bad))
        n_steps = np.shape(trajectory.world_poses)[-2]
        run, frame = divmod(int(idx[j]), n_steps)
        where = f"frame {frame}" + (f" of run {run}" if np.ndim(trajectory.world_poses) == 3 else "")
        e = residual[j]
        raise ValueError(
            f"{name}: the robot cannot reach the camera pose that sees the target of {where} at the desired pose "
            f"(joint limits leave an error of x {e[0] * 100:.1f}, y {e[1] * 100:.1f}, z {e[2] * 100:.1f} cm, "
            f"A {np.rad2deg(e[3]):.1f}, B {np.rad2deg(e[4]):.1f} deg); world target "
            f"{np.round(np.asarray(trajectory.world_poses).reshape(-1, 6)[idx[j]], 3).tolist()}")

