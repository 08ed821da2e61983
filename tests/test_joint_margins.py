"""The arm stays off its joint limits: HOME with the reach along the gantry,
the IK's null space on the joint-limit barrier, random scenarios drawn within
reach (jaxvs.sim.scenarios.random_smooth_batch's reach_margin)."""

import jax
import numpy as np
import pytest

from jaxvs.control import paper_gains
from jaxvs.robot import forward_kinematics, rv2aj
from jaxvs.robot.description import RV2AJ
from jaxvs.sim import closed_loop as cl, scenarios as sc, workspace
from jaxvs.sim.config import default_sim_config
from jaxvs.sim.posture import DESIRED_POSE, joint_margin

LO, HI = np.asarray(RV2AJ.lower), np.asarray(RV2AJ.upper)


def _arm_margin_deg(q):
    """Least distance [deg] of each arm joint (J1-J5) to its limits, per run and joint."""
    q = np.asarray(q, np.float64)
    return np.rad2deg(np.minimum(q - LO, HI - q)[..., 1:]).min(axis=-2)


@pytest.fixture(scope="module")
def long_runs():
    """64 random scenarios and 2 circling targets, 16 s each, the paper's law
    with Table-1 sat gains on the paper's arm: one batch, one compile."""
    n = sc.circle().n_steps
    random = sc.random_smooth_batch(jax.random.split(jax.random.key(0), 64), n)
    circles = sc.stack([sc.circle(radius=0.025), sc.circle(radius=0.03)])
    trajs = sc.stack([jax.tree_util.tree_map(lambda x: x[i], random) for i in range(64)]
                     + [jax.tree_util.tree_map(lambda x: x[i], circles) for i in range(2)])
    cfg = default_sim_config(law="paper", switch="sat", sensing="paper")
    run = jax.jit(jax.vmap(lambda t, k: cl.rollout(paper_gains("sat"), cfg, t, k)))
    return run(trajs, jax.random.split(jax.random.key(1), 66))


def test_home_looks_straight_down_with_the_reach_along_the_gantry():
    T = np.asarray(forward_kinematics(np.asarray(rv2aj.HOME, np.float32)), np.float64)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-6)  # optical axis down
    np.testing.assert_allclose(T[:3, 0], -rv2aj.GANTRY_AXIS, atol=1e-6)  # camera x along the reach = the gantry
    assert np.isclose(np.rad2deg(rv2aj.HOME[2:5].sum()), 180.0)
    assert np.isclose(T[2, 3] - 0.28, rv2aj.TABLE_HEIGHT, atol=1e-3)  # Exp. I's target lies on the table
    assert _arm_margin_deg(rv2aj.HOME[None]).min() >= 15.0


@pytest.mark.slow
def test_random_scenarios_keep_off_the_joint_limits(long_runs):
    """At most 5 % of 64 random_smooth_batch runs come within 2 deg of a
    joint limit (with HOME across the gantry and the w_x = 0 null space,
    28 of 64 did)."""
    margin = _arm_margin_deg(long_runs.q[:64]).min(axis=1)
    print("random runs: least joint margin [deg] min %.1f, median %.1f" % (margin.min(), np.median(margin)))
    assert (margin < 2.0).sum() <= 3
    assert np.median(margin) >= 10.0


@pytest.mark.slow
def test_a_circling_target_with_an_a_ramp_is_tracked_off_the_limits(long_runs):
    """A target circling in the image plane (2.5 and 3 cm, 0.5 rad/s) while
    A ramps at 0.04 rad/s for 16 s: tracked (no safe stop; within 2 cm and
    5 deg after the first 2 s) with every joint >= 10 deg from its limits."""
    q, e = np.asarray(long_runs.q[64:]), np.abs(np.asarray(long_runs.e_true[64:], np.float64))
    assert _arm_margin_deg(q).min() >= 10.0
    assert not np.asarray(long_runs.stopped[64:]).any()
    assert e[:, 60:, :3].max() < 0.02 and e[:, 60:, 3:].max() < np.deg2rad(5.0)
    # A really winds up: J5 (the wrist roll) turns with it.
    assert np.rad2deg(np.ptp(q[:, :, 5], axis=1)).min() > 25.0


@pytest.mark.slow
def test_random_scenarios_are_scaled_into_reach_with_the_margin():
    """reach_margin: each trajectory is its unchecked motion scaled towards
    the desired pose by the largest factor whose start and waypoints keep the
    margin (checked here from the trajectories alone), else 0."""
    keys = jax.random.split(jax.random.key(3), 24)
    n = 150
    wide = dict(initial_offset=(0.08, 0.06, 0.08, 0.4, 0.3, 0.05), excursion=(0.06, 0.06, 0.06, 0.3, 0.3, 0.0), tremor=False)
    free = sc.random_smooth_batch(keys, n, reach_margin=None, **wide)
    kept = sc.random_smooth_batch(keys, n, **wide)

    def rel(traj):
        T_wc = np.asarray(forward_kinematics(np.asarray(rv2aj.HOME, np.float32)), np.float64)
        from jaxvs import geometry

        T = np.asarray(geometry.pose_to_transform(np.asarray(traj.world_poses, np.float64).reshape(-1, 6)))
        return np.asarray(geometry.transform_to_pose(np.linalg.inv(T_wc) @ T)).reshape(len(keys), n, 6) - DESIRED_POSE

    m_free, m_kept = rel(free), rel(kept)
    big = np.abs(m_free).max(axis=(1, 2)) > 1e-3
    scale = np.where(big, np.abs(m_kept).max(axis=(1, 2)) / np.maximum(np.abs(m_free).max(axis=(1, 2)), 1e-12), 1.0)
    assert np.all(np.isin(np.round(scale, 3), (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)))
    np.testing.assert_allclose(m_kept, scale[:, None, None] * m_free, atol=2e-5)
    assert (scale < 1).sum() >= 2  # this wider box leaves some starts or waypoints out of reach
    # The chosen scale keeps the margin at the frames where segments end (the
    # waypoints), and the next larger one does not.
    seg_end = np.array([0, 90])  # the start, and waypoint 0 (reached at (0 + 1.5) * 2 s); later ones fall after the run
    for i in np.flatnonzero(scale < 1)[:3]:
        margin, _ = joint_margin(DESIRED_POSE + m_kept[i, seg_end])
        assert np.asarray(margin).min() >= workspace.REACH_MARGIN - np.deg2rad(1.0)
    with pytest.raises(ValueError, match="reach_margin"):
        sc.random_smooth_batch(keys, n, reach_margin=-0.1)


def test_circle_scenario_is_named_and_checked():
    tr = sc.make("circle", duration=2.0, radius=0.02)
    assert tr.n_steps == 60
    np.testing.assert_allclose(tr.initial_relative[:2], [0.02, 0.0], atol=1e-6)
    with pytest.raises(ValueError, match="radius"):
        sc.circle(radius=-0.01)
