"""Where the loop can go: a desired pose the camera sees, targets the robot reaches."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvs import control as C
from jaxvs import geometry
from jaxvs import sim
from jaxvs.camera import paper_camera
from jaxvs.robot import forward_kinematics, rv2aj
from jaxvs.sim import scenarios as S
from jaxvs.sim import workspace as W
from tuning import TuneConfig
from jaxvs.sim.posture import DESIRED_POSE


@pytest.mark.parametrize("pose, match", [
    ([0.0, 0.0, -0.18, 0.0, 0.0, 0.0], "behind or too close"),  # behind the camera
    ([0.0, 0.0, 0.03, 0.0, 0.0, 0.0], "behind or too close"),  # 3 cm: closer than MIN_DEPTH
    ([0.15, 0.0, 0.18, 0.0, 0.0, 0.0], "outside the 640x480 image"),  # 15 cm aside at 18 cm depth: off the image
    ([0.0, 0.0, 0.06, 0.0, 0.0, 0.0], "outside the 640x480 image"),  # 8 cm target at 6 cm: bigger than the view
    ([0.0, 0.0, np.nan, 0.0, 0.0, 0.0], "finite"),
])
def test_desired_pose_the_camera_cannot_see_is_refused(pose, match):
    with pytest.raises(ValueError, match=r"desired_pose.*" + match if match != "finite" else "desired_pose must be 6 finite"):
        sim.default_sim_config(desired_pose=np.asarray(pose, np.float32))


def test_desired_poses_in_view_are_accepted():
    """The paper's goal, and goals near the image edge but inside the margin."""
    cam = paper_camera()
    pts = np.asarray(sim.default_sim_config().estimator.points_obj)
    for pose in (DESIRED_POSE, [0.05, -0.04, 0.2, 0.2, -0.2, 0.5], [0.0, 0.0, 0.6, 0.0, 0.0, 0.0]):
        W.check_desired_pose(pose, cam, pts)
    # The margin is what decides: move the target right until its last marker crosses it.
    z, margin = 0.18, W.IMAGE_MARGIN * cam.width
    x_edge = (cam.width - margin - cam.cx) * z / abs(cam.fx) - np.max(pts[:, 0])
    W.check_desired_pose([-(x_edge - 1e-3), 0, z, 0, 0, 0], cam, pts)  # fx < 0: image u grows with -x
    with pytest.raises(ValueError, match="outside"):
        W.check_desired_pose([-(x_edge + 1e-3), 0, z, 0, 0, 0], cam, pts)


def test_built_in_scenarios_are_reachable():
    for traj in (S.exp1(2.0), S.exp2(), S.random_smooth_batch(jax.random.split(jax.random.key(3), 6), 120)):
        W.check_reachable(traj)
        _, residual = W.reach(traj)
        assert np.all(np.abs(residual) < 1e-4)


def test_a_target_placed_by_reachable_joints_is_reached():
    """Invariant: put the camera at random joints within +-15 deg (and +-0.2 m
    of carriage) of HOME, place the target where that camera sees it at the
    desired pose: the reach check must find it reachable (joints exist)."""
    rng = np.random.default_rng(0)
    rel = []
    T_home = np.asarray(forward_kinematics(jnp.asarray(rv2aj.HOME, jnp.float32)), np.float64)
    for _ in range(12):
        q = rv2aj.HOME + np.concatenate([[rng.uniform(-0.2, 0.2)], np.deg2rad(rng.uniform(-15, 15, 5))])
        q = np.clip(q, rv2aj.LOWER_LIMITS + 0.05, rv2aj.UPPER_LIMITS - 0.05)
        T_wc = np.asarray(forward_kinematics(jnp.asarray(q, jnp.float32)), np.float64)
        T_wt = T_wc @ np.asarray(geometry.pose_to_transform(DESIRED_POSE), np.float64)
        rel.append(np.asarray(geometry.transform_to_pose(np.linalg.inv(T_home) @ T_wt), np.float64))
    traj = S.from_relative(np.stack(rel))
    _, residual = W.reach(traj)
    assert np.all(np.abs(residual[:, :3]) < 1e-3) and np.all(np.abs(residual[:, 3:]) < np.deg2rad(0.2))


@pytest.mark.parametrize("pose", [
    [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],  # 1 m below the camera: through the table
    [0.0, 0.8, 0.28, 0.0, 0.0, 0.0],  # 80 cm along the carriage: past its 50 cm travel
    [0.0, 0.0, 0.28, 0.0, 1.2, 0.0],  # tilted 69 deg: beyond the pitch joints
])
def test_unreachable_trajectory_is_refused_naming_the_argument(pose):
    traj = S.static(pose, 30)
    with pytest.raises(ValueError, match="trajectory: the robot cannot reach .* frame 0"):
        W.check_reachable(traj)
    with pytest.raises(ValueError, match="trajectories: the robot cannot reach"):
        sim.evaluate(C.paper_gains(), sim.default_sim_config(), traj, jax.random.split(jax.random.key(0), 2))


def test_sensing_preset_is_a_tune_config_field():
    assert TuneConfig().sensing == sim.DEFAULT_SENSING
    with pytest.raises(ValueError, match="TuneConfig.sensing"):
        TuneConfig(sensing="webcam")
