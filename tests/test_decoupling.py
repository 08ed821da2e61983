"""The paper's geometry: camera looking down, task axes decoupled, the
uncontrolled rotation (about camera x) never excited by a task command."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvs import control as C
from jaxvs import sim
from jaxvs.robot import IKConfig, forward_kinematics, ik_step, rv2aj
from jaxvs.robot import kinematics as K
from jaxvs.sim import scenarios as S

DT = 1.0 / 30.0
#: Unit command per task axis, scaled below the joint speed limits [m/s | rad/s].
COMMAND = 0.02


def _tilt(q):
    """Angle of the optical axis from straight down [rad]."""
    T = np.asarray(forward_kinematics(jnp.asarray(q, jnp.float64)))
    return float(np.arccos(np.clip(-T[2, 2], -1.0, 1.0)))


@jax.jit
def _twists(q):
    """Camera-frame twists (5, 6) for a unit command on each task axis, and the IK's speed scales (5,)."""
    def one(twist):
        _, qdot, info = ik_step(q, twist, DT)
        return K.camera_jacobian(q) @ qdot, info.speed_scale
    return jax.vmap(one)(COMMAND * jnp.eye(5, dtype=q.dtype))


def _realized(q):
    """Camera-frame twists (5, 6) [v_x, v_y, v_z, w_z, w_y, w_x], row i per unit command on task axis i (call under x64)."""
    xi, scale = _twists(jnp.asarray(q, jnp.float64))
    assert np.all(np.asarray(scale) == 1.0)
    xi = np.asarray(xi)
    return np.concatenate([xi[:, list(K.TASK_ROWS)], xi[:, [K.UNCONTROLLED_ROW]]], axis=1) / COMMAND


@pytest.fixture(scope="module")
def experiment_configurations():
    """Joint configurations visited by Exp. I and Exp. II (Table-1 sat gains,
    ideal sensing: the path the kinematics is asked to follow), every 0.5 s.
    (With the paper's sensing the noisy B estimates make the camera wobble
    through the 0.5 deg cone around straight down with the wrist roll turned,
    where a B command does rotate about camera x: the arm has no joint for it;
    README, "The robot".)"""
    gains, config = C.paper_gains("sat"), sim.default_sim_config(sensing="ideal")
    run = jax.jit(sim.rollout)
    qs = []
    for traj in (S.exp1(5.0), S.exp2()):
        q = np.asarray(run(gains, config, traj, jax.random.key(0)).q, np.float64)
        qs.append(q[::15])
    return np.concatenate(qs)


def test_home_looks_down_with_camera_y_on_the_pitch_axis():
    with jax.enable_x64(True):
        F = np.asarray(K.link_frames(jnp.asarray(rv2aj.HOME, jnp.float64)))
        J = np.asarray(K.camera_jacobian(jnp.asarray(rv2aj.HOME, jnp.float64)))
    R = F[-1, :3, :3]
    np.testing.assert_allclose(R[:, 2], [0.0, 0.0, -1.0], atol=1e-12)  # optical axis along base -z
    np.testing.assert_allclose(np.abs(R[:, 1]), np.abs(F[2, :3, 2]), atol=1e-12)  # camera y = J2-J4 axis
    np.testing.assert_allclose(np.abs(rv2aj.GANTRY_AXIS @ R[:, 1]), 1.0, atol=1e-12)  # the gantry is lateral
    # At HOME no joint can rotate the camera about its x axis: that row is 0.
    np.testing.assert_allclose(J[K.UNCONTROLLED_ROW], 0.0, atol=1e-12)
    # The task Jacobian is well conditioned there.
    s = np.linalg.svd(J[list(K.TASK_ROWS)], compute_uv=False)
    assert s[0] / s[-1] < 25


def test_unit_commands_move_one_axis_at_home_and_along_the_experiments(experiment_configurations):
    with jax.enable_x64(True):
        configs = [rv2aj.HOME] + list(experiment_configurations)
        tilt_threshold = None
        worst_cross, worst_wx_tilted, worst_wx = 0.0, 0.0, 0.0
        for i, q in enumerate(configs):
            tilt = _tilt(q)
            twists = _realized(q)
            for axis in range(5):
                xi = twists[axis]
                np.testing.assert_allclose(xi[axis], 1.0, atol=1e-3)
                cross = np.delete(np.abs(xi[:5]), axis).max()
                worst_cross = max(worst_cross, cross)
                worst_wx = max(worst_wx, abs(xi[5]))
                if i == 0:
                    assert abs(xi[5]) * COMMAND < 1e-9, "HOME: no command may rotate about camera x"
                if tilt > np.deg2rad(1.0):  # past the decoupling threshold: w_x solved to 0
                    worst_wx_tilted = max(worst_wx_tilted, abs(xi[5]) * COMMAND)
        tilts = np.degrees([_tilt(q) for q in configs])
    print(f"tilts visited {tilts.min():.2f}-{tilts.max():.2f} deg; worst cross-coupling {worst_cross:.2e}, "
          f"w_x per unit command {worst_wx:.2e} (tilted > 1 deg: {worst_wx_tilted:.2e} rad/s)")
    assert tilts.max() > 15.0  # Exp. II's B move was visited
    assert worst_cross < 0.01
    assert worst_wx < 0.01  # within 0.5 deg of straight down: w_x <= sin(tilt) * A rate
    assert worst_wx_tilted < 1e-6


def test_lateral_motion_is_the_gantry_alone():
    """At HOME a lateral command adds a carriage motion and nothing else
    (to the null-space drift that a zero command makes)."""
    with jax.enable_x64(True):
        _, qdot, _ = ik_step(jnp.asarray(rv2aj.HOME), jnp.array([0.0, COMMAND, 0.0, 0.0, 0.0]), DT)
        _, drift, _ = ik_step(jnp.asarray(rv2aj.HOME), jnp.zeros(5), DT)
    qdot = np.asarray(qdot) - np.asarray(drift)
    assert abs(abs(qdot[0]) - COMMAND) < 1e-3 * COMMAND
    np.testing.assert_allclose(qdot[1:], 0.0, atol=1e-3 * COMMAND)


def test_a_rotation_looking_down_turns_the_waist_and_keeps_the_wrist_aligned():
    """Looking straight down, an A command is the waist (carriage and pitch
    joints holding the camera still), not the wrist roll: J5 stays at home so
    a later B command is still the pitch joints alone."""
    with jax.enable_x64(True):
        step = jax.jit(lambda q, tw: ik_step(q, tw, DT)[0])
        q = jnp.asarray(rv2aj.HOME)
        for _ in range(30):  # 1 s at 0.4 rad/s
            q = step(q, jnp.array([0.0, 0.0, 0.0, 0.4, 0.0]))
        q = np.asarray(q)
        assert abs(q[1] - rv2aj.HOME[1]) > 0.3  # the waist turned
        assert abs(q[5] - rv2aj.HOME[5]) < 0.01  # the wrist roll did not (0.6 deg of 23)
        xi = _realized(q)[4]  # now a B command
    assert np.delete(np.abs(xi), 4).max() < 0.01


def test_circling_target_is_tracked_as_well_on_y_as_on_x():
    """A target circling in the image plane (3 cm, 0.6 rad/s, starting at the
    desired pose) with a slow A ramp: y is tracked as well as x, and the
    camera's rotation about its x axis (seen as the target's relative yaw)
    stays below 1 deg."""
    n = 300
    t = np.arange(n) * DT
    rel = np.tile(S.DESIRED_POSE, (n, 1))
    rel[:, 0] += 0.03 * (np.cos(0.6 * t) - 1.0)
    rel[:, 1] += 0.03 * np.sin(0.6 * t)
    rel[:, 3] += 0.05 * t
    traj = S.from_relative(rel)
    trace = jax.jit(sim.rollout)(C.paper_gains("sat"), sim.default_sim_config(), traj, jax.random.key(1))
    e = np.asarray(trace.e_true)[60:] * 100.0
    rms_x, rms_y = np.sqrt(np.mean(e[:, 0] ** 2)), np.sqrt(np.mean(e[:, 1] ** 2))
    yaw = np.degrees(np.asarray(trace.true_relative)[:, 5])
    print(f"RMS x {rms_x:.3f} cm, y {rms_y:.3f} cm; relative yaw range {np.ptp(yaw):.3f} deg")
    assert rms_y < 1.5 * rms_x + 0.05 and rms_x < 1.5 * rms_y + 0.05
    assert np.abs(yaw - yaw[0]).max() < 1.0


def test_ik_config_rejects_bad_redundancy_settings():
    for field, value in (("alignment_gain", -1.0), ("alignment_weight", float("nan")), ("decouple_threshold", 0.0)):
        with pytest.raises(ValueError, match=field):
            IKConfig(**{field: value})
