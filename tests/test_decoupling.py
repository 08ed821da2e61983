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
from jaxvs.sim.posture import DESIRED_POSE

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
    (With the paper's sensing the noisy B estimates tilt the camera with the
    wrist roll turned, where a B command does rotate about camera x: the arm
    has no joint for it; docs/paper-law.md, "Joint margins".)"""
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
    np.testing.assert_allclose(np.abs(rv2aj.GANTRY_AXIS @ R[:, 0]), 1.0, atol=1e-12)  # the gantry is along the reach
    # At HOME no joint can rotate the camera about its x axis: that row is 0.
    np.testing.assert_allclose(J[K.UNCONTROLLED_ROW], 0.0, atol=1e-12)
    # The task Jacobian is well conditioned there.
    s = np.linalg.svd(J[list(K.TASK_ROWS)], compute_uv=False)
    assert s[0] / s[-1] < 25


@pytest.mark.slow
def test_unit_commands_move_one_axis_at_home_and_along_the_experiments(experiment_configurations):
    """Each unit task command moves its axis alone (to 1e-2) at HOME and at
    every pose Exp. I and II visit. The rotation about camera x it adds (the
    one the 5-DOF arm cannot make) is 0 at HOME. Elsewhere it is the price
    of the redundancy spent on the joint limits: with the camera tilted, the
    waist's sideways turn has a component about camera x (sin(tilt) per
    radian of waist, 1 / 0.28 rad per metre); with the wrist rolled, a B
    command adds tan(roll). Looking straight down B's is exactly tan(roll)."""
    with jax.enable_x64(True):
        configs = [rv2aj.HOME] + list(experiment_configurations)
        worst_cross, worst_wx = 0.0, np.zeros(5)
        for i, q in enumerate(configs):
            twists = _realized(q)
            for axis in range(5):
                xi = twists[axis]
                np.testing.assert_allclose(xi[axis], 1.0, atol=1e-3)
                worst_cross = max(worst_cross, np.delete(np.abs(xi[:5]), axis).max())
                worst_wx[axis] = max(worst_wx[axis], abs(xi[5]))
                if i == 0:
                    assert abs(xi[5]) * COMMAND < 1e-9, "HOME: no command may rotate about camera x"
                if axis == 4 and _tilt(q) < np.deg2rad(0.5):
                    assert abs(abs(xi[5]) - abs(np.tan(q[5] - rv2aj.HOME[5]))) < 0.02
        tilts = np.degrees([_tilt(q) for q in configs])
    print(f"tilts visited {tilts.min():.2f}-{tilts.max():.2f} deg; worst cross-coupling {worst_cross:.2e}, "
          f"worst w_x per unit command (x, y, z, A, B) {np.round(worst_wx, 3)}")
    assert tilts.max() > 15.0  # Exp. II's B move was visited
    assert worst_cross < 0.01
    # y: sin(21 deg) / 0.28 m = 1.3 at Exp. II's largest tilt; B: tan(24 deg) = 0.45 at its largest roll.
    assert worst_wx[1] < np.sin(np.deg2rad(tilts.max())) / 0.25 and worst_wx[4] < 0.5
    assert max(worst_wx[0], worst_wx[2], worst_wx[3]) < 0.25


def test_sideways_motion_turns_the_waist_and_the_wrist_roll_takes_its_turn_back():
    """At HOME the reach is along the gantry, so a sideways command (camera
    y) turns the waist, and the wrist roll turns back by as much so that A
    does not move (to the null-space drift that a zero command makes)."""
    with jax.enable_x64(True):
        _, qdot, _ = ik_step(jnp.asarray(rv2aj.HOME), jnp.array([0.0, COMMAND, 0.0, 0.0, 0.0]), DT)
        _, drift, _ = ik_step(jnp.asarray(rv2aj.HOME), jnp.zeros(5), DT)
    qdot = np.asarray(qdot) - np.asarray(drift)
    T = np.asarray(forward_kinematics(jnp.asarray(rv2aj.HOME, jnp.float32)), np.float64)
    reach = float(np.linalg.norm(T[:2, 3] - rv2aj.HOME[0] * rv2aj.GANTRY_AXIS[:2]))  # [m] waist axis to camera
    assert abs(abs(qdot[1]) - COMMAND / reach) < 0.05 * COMMAND / reach  # the waist makes it
    # The wrist roll cancels the waist's turn about the optical axis (J5's
    # axis points down, the waist's up: the same rate).
    np.testing.assert_allclose(qdot[5], qdot[1], rtol=1e-6)
    np.testing.assert_allclose(qdot[[0, 2, 3, 4]], 0.0, atol=1e-3 * COMMAND)


def test_a_rotation_looking_down_turns_the_wrist_roll():
    """Looking straight down, an A command is the wrist roll J5 (the waist
    would move the camera sideways): the waist, the carriage and the pitch
    joints stay. A B command afterwards still moves B alone on the five task
    axes, and turns the camera about its x axis by tan(roll) per unit: with
    the wrist rolled, camera y is off the pitch axis and the arm has no
    joint for the rest (the one rotation a 5-DOF arm cannot make)."""
    with jax.enable_x64(True):
        step = jax.jit(lambda q, tw: ik_step(q, tw, DT)[0])
        q = jnp.asarray(rv2aj.HOME)
        for _ in range(30):  # 1 s at 0.4 rad/s
            q = step(q, jnp.array([0.0, 0.0, 0.0, 0.4, 0.0]))
        q = np.asarray(q)
        assert abs(abs(q[5] - rv2aj.HOME[5]) - 0.4) < 0.01  # the wrist roll turned by A
        assert abs(q[1] - rv2aj.HOME[1]) < 0.01  # the waist did not
        xi = _realized(q)[4]  # now a B command
        roll = float(q[5] - rv2aj.HOME[5])
    assert np.delete(np.abs(xi), 4)[:4].max() < 0.01
    np.testing.assert_allclose(abs(xi[5]), abs(np.tan(roll)), rtol=1e-3)


def test_circling_target_is_tracked_as_well_on_y_as_on_x():
    """A target circling in the image plane (3 cm, 0.6 rad/s, starting at the
    desired pose) with a slow A ramp: y is tracked as well as x, and the
    camera's rotation about its x axis (seen as the target's relative yaw)
    stays below 1 deg."""
    n = 300
    t = np.arange(n) * DT
    rel = np.tile(DESIRED_POSE, (n, 1))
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
