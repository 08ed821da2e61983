"""Scenario generators: the vectorized random trajectories against an
independent float64 NumPy build of the same definition (the generator that
built them one trajectory at a time until the batch replaced it)."""

import jax
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxvs.robot import forward_kinematics, rv2aj
from jaxvs.sim import scenarios as S
from jaxvs.sim.posture import DESIRED_POSE


def _reference(key, n_steps, frame_rate=30.0, phi=0.1, segment=2.0, initial_offset=(0.06, 0.05, 0.06, 0.35, 0.2, 0.05),
               excursion=(0.04, 0.04, 0.04, 0.25, 0.2, 0.0), tremor=True):
    """random_smooth as it was written before the batch: host float64
    arithmetic, one trajectory per call (the same random draws)."""
    k_off, k_way, k_trem = jax.random.split(key, 3)
    t = np.arange(n_steps) / frame_rate
    n_seg = int(np.ceil(t[-1] / segment)) + 1
    offset = np.asarray(jax.random.uniform(k_off, (6,), minval=-1.0, maxval=1.0), np.float64) * np.asarray(initial_offset)
    offset[2] = offset[2] + initial_offset[2]
    way = np.asarray(jax.random.uniform(k_way, (n_seg, 6), minval=-1.0, maxval=1.0), np.float64) * np.asarray(excursion)
    max_step = 0.8 * phi * segment / 1.875
    rel = np.tile(DESIRED_POSE + offset, (n_steps, 1))
    prev = np.zeros(6)
    for i in range(n_seg):
        step = np.clip(way[i] - prev, -max_step, max_step)
        rel += step * S.minimum_jerk(t, (i + 0.5) * segment, segment)[:, None]
        prev = prev + step
    if tremor:
        rel = rel + np.asarray(S.hand_tremor(k_trem, n_steps, frame_rate), np.float64)
    T_wc = np.asarray(forward_kinematics(np.asarray(rv2aj.HOME, np.float32)), np.float64)
    R = Rotation.from_euler("ZYX", rel[:, 3:]).as_matrix()  # jaxvs's Rz(roll) Ry(pitch) Rx(yaw)
    world_R = T_wc[:3, :3] @ R
    world_p = rel[:, :3] @ T_wc[:3, :3].T + T_wc[:3, 3]
    return world_p, world_R, rel


@pytest.mark.parametrize("kwargs", [{}, dict(phi=0.3, segment=0.7, tremor=False)])
def test_batch_equals_the_one_by_one_definition(kwargs):
    keys = jax.random.split(jax.random.key(11), 12)
    batch = S.random_smooth_batch(keys, 95, reach_margin=None, **kwargs)  # the motion as drawn (the reach scaling: test_joint_margins.py)
    assert batch.world_poses.shape == (12, 95, 6) and batch.initial_relative.shape == (12, 6)
    for i, k in enumerate(keys):
        p, R, rel = _reference(k, 95, **kwargs)
        got = batch.world_poses[i]
        np.testing.assert_allclose(got[:, :3], p, atol=1e-6)
        got_R = Rotation.from_euler("ZYX", np.asarray(got[:, 3:], np.float64)).as_matrix()
        np.testing.assert_allclose(got_R, R, atol=2e-6)
        np.testing.assert_allclose(batch.initial_relative[i], rel[0], atol=1e-6)
        one = S.random_smooth(k, 95, reach_margin=None, **kwargs)  # a batch of one: the same trajectory
        np.testing.assert_allclose(one.world_poses, got, atol=1e-6)


def test_batch_target_never_outruns_the_lyapunov_bound():
    """Without tremor the relative pose moves at most 0.8 phi per axis (m/s, rad/s)."""
    phi = 0.1
    keys = jax.random.split(jax.random.key(5), 64)
    batch = S.random_smooth_batch(keys, 300, phi=phi, tremor=False)
    rels = np.stack([_reference(k, 300, phi=phi, tremor=False)[2] for k in keys[:4]])
    speed = np.abs(np.diff(rels, axis=1)) * 30.0
    assert speed.max() <= 0.8 * phi + 1e-9
    # the world poses follow the same motion: camera fixed at HOME, so world speed = relative speed on position
    world_speed = np.linalg.norm(np.diff(batch.world_poses[:, :, :3], axis=1), axis=-1) * 30.0
    assert world_speed.max() <= np.sqrt(3) * 0.8 * phi + 1e-4
    assert world_speed.max() > 0.1 * phi  # they do move


def test_bad_batch_arguments_are_refused():
    keys = jax.random.split(jax.random.key(0), 2)
    with pytest.raises(ValueError, match="keys"):
        S.random_smooth_batch(np.zeros((2, 2), np.uint32), 30)
    with pytest.raises(ValueError, match="n_steps"):
        S.random_smooth_batch(keys, 1)
    with pytest.raises(ValueError, match="phi"):
        S.random_smooth_batch(keys, 30, phi=-1.0)
    with pytest.raises(ValueError, match="excursion"):
        S.random_smooth_batch(keys, 30, excursion=(np.nan,) * 6)
