"""A user's stateful controller, a PID with an integral, goes the whole way a
built-in law goes: registered, tuned by gradient, saved to a gains file
(schema 2), loaded in a process that registered it, and run by `Servo` on
camera frames, with its integral carried across frames and reset with the
estimator."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvs import camera as cam
from jaxvs import control as C
from jaxvs import geometry, io
from jaxvs.robot import forward_kinematics
from jaxvs.runtime import Servo
from jaxvs.sim.posture import DESIRED_POSE, relative_pose
from tuning import TuneConfig, tune

DT = 1.0 / 30.0


# ---- the user's controller: 25 lines ------------------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PIDParams:
    kp: jax.Array  # (5,) [1/s]
    ki: jax.Array  # (5,) [1/s^2]
    kd: jax.Array  # (5,) [-]


@dataclasses.dataclass(frozen=True)
class PID:
    """u = -kp e - ki integral(e) - kd e_dot_hat - v_t_hat, clipped; the integral is the state."""

    u_max: float = 0.2
    name = "pid-test"
    has_surface = False

    def init(self, params):
        return jnp.zeros_like(params.ki)  # the integral of e [m s | rad s]

    def command(self, params, state, e, target_velocity, *, relative_velocity, target_acceleration):
        integral = state + DT * e
        u = -params.kp * e - params.ki * integral - params.kd * relative_velocity - target_velocity
        clipped = jnp.clip(u, -self.u_max, self.u_max)
        return integral, C.ControlOutput(u=clipped, S=clipped + target_velocity, limited=clipped != u)

    def initial_params(self):
        return PIDParams(kp=jnp.full(5, 1.5), ki=jnp.full(5, 0.3), kd=jnp.full(5, 0.05))

    def to_raw(self, params):
        return jax.tree_util.tree_map(C.softplus_inverse, params)

    def from_raw(self, raw, *, phi):
        return jax.tree_util.tree_map(jax.nn.softplus, raw)
# ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def registered():
    entry = C.register_controller("pid-test", lambda u_max=0.2: PID(u_max=u_max), params=PIDParams, initial_label="kp 1.5")
    yield entry
    C.registry._REGISTRY.pop("pid-test")


def _frames(servo, offset, n, seed=0):
    """Run ``servo`` on ``n`` frames of a static target at ``offset`` from the
    desired pose, the arm integrating its joint rates; returns the commands."""
    rng, q = np.random.default_rng(seed), np.asarray(servo.robot.home, np.float64)
    world = geometry.transform_to_pose(forward_kinematics(jnp.asarray(q)) @ geometry.pose_to_transform(
        jnp.asarray(DESIRED_POSE + np.asarray(offset))))
    points, camera = jnp.asarray(cam.default_target()), cam.paper_camera()
    out = []
    for k in range(n):
        rel = relative_pose(forward_kinematics(jnp.asarray(q, jnp.float32)), jnp.asarray(world, jnp.float32))
        px = np.asarray(cam.project(camera, rel, points.astype(jnp.float32))[0], np.float64) + rng.normal(0, 0.3, (4, 2))
        cmd = servo.update(px, q, k * DT)
        q = q + DT * cmd.joint_velocities
        out.append(cmd)
    return out


@pytest.mark.slow
def test_a_users_pid_is_tuned_saved_loaded_and_run_by_servo(tmp_path, registered):
    config = TuneConfig(controller="pid-test", train_runs=2, val_runs=2, test_runs=2, duration=1.0, batch=2, steps=2,
                        validate_every=1)
    result = tune(config, progress=False)
    assert isinstance(result.gains, PIDParams)
    assert any(not np.allclose(np.asarray(a), np.asarray(b))  # the gradient moved the user's parameters
               for a, b in zip(jax.tree_util.tree_leaves(result.gains), jax.tree_util.tree_leaves(PID().initial_params())))
    path = io.save_gains(tmp_path / "pid.json", result.gains, controller=PID(u_max=0.15))
    data = io.read_gains_file(path)
    assert data["controller"] == {"name": "pid-test", "settings": {"u_max": 0.15}} and set(data["params"]) == {"kp", "ki", "kd"}
    back = io.load_gains(path)
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(result.gains)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b, np.float64))

    servo = Servo(path, target=np.asarray(cam.default_target()))
    assert servo.config.controller == PID(u_max=0.15)
    cmds = _frames(servo, (0.006, -0.004, 0.008, 0.03, -0.02, 0.0), 60)
    tracked = [c for c in cmds if c.status == "tracking"]
    assert len(tracked) >= 50 and all(np.all(np.abs(c.u) <= 0.15 + 1e-6) for c in tracked)
    first, last = np.abs(tracked[0].error), np.abs(tracked[-1].error)
    assert np.all(last[:3] < 0.6 * first[:3])  # the PID closes the position error
    integral = np.asarray(servo._state.controller, np.float64)
    assert integral.shape == (5,) and np.all(np.isfinite(integral)) and np.any(integral != 0.0)
    # The integral only sums measured errors: at most the sum of |e| dt over the tracked frames.
    assert np.all(np.abs(integral) <= DT * np.sum([np.abs(c.error) for c in tracked], 0) + 1e-6)
    servo.reset()  # a reset restarts the integral with the estimator
    _frames(servo, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 1)
    assert np.all(np.abs(np.asarray(servo._state.controller)) <= DT * 0.01)


def test_a_gains_file_naming_a_controller_this_process_has_not_registered_is_refused(tmp_path, registered):
    path = io.save_gains(tmp_path / "pid.json", PID().initial_params())
    data = io.read_gains_file(path)
    data["controller"]["name"] = "pid-elsewhere"
    (tmp_path / "other.json").write_text(__import__("json").dumps(data))
    with pytest.raises(ValueError, match="unknown controller 'pid-elsewhere'.*register_controller"):
        io.load_gains(tmp_path / "other.json")
    with pytest.raises(ValueError, match="unknown controller 'pid-elsewhere'"):
        Servo(tmp_path / "other.json", target=np.asarray(cam.default_target()))
