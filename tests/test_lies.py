"""A servo that lies cannot drive: features relabelled, jumped, scaled or
mirrored, and joint readings no arm gives, held for 2 s in a closed loop
(the arm integrates the servo's commands), never move the camera off the
target by more than 1 cm / 3 deg; a Hypothesis fuzz of the same lies finds
none tracked with motion for more than 2 frames."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxvs import camera as cam
from jaxvs.control import paper_gains
from jaxvs.robot import forward_kinematics
from jaxvs.runtime import Servo
from jaxvs.sim.posture import DESIRED_POSE, error_from_pose, relative_pose

CAMERA = cam.paper_camera()
POINTS = np.asarray(cam.default_target(), np.float64)
DT = 1.0 / 30.0
#: The lie held this long [frames] (2 s), and the frames after it that count.
HOLD, AFTER = 60, 15


@functools.lru_cache(maxsize=1)
def _view():
    @jax.jit
    def view(q, world_pose):
        rel = relative_pose(forward_kinematics(q), world_pose)
        return rel, cam.project(CAMERA, rel, jnp.asarray(POINTS, rel.dtype))[0]

    return view


class Cell:
    """A static target, an ideal arm that runs the servo's joint rates, the
    paper camera with 0.3 px of noise; ``step`` feeds the servo a frame
    (through ``lie`` and ``joint_lie`` when given) and moves the arm."""

    def __init__(self, servo, offset=(0.004, -0.003, 0.005, 0.02, 0.01, 0.0), seed=0):
        self.servo, self.rng = servo, np.random.default_rng(seed)
        servo.reset()
        self.q = np.asarray(servo.robot.home, np.float64)
        home = np.asarray(forward_kinematics(jnp.asarray(self.q)), np.float64)
        rel = DESIRED_POSE + np.asarray(offset)
        from jaxvs import geometry

        self.world = np.asarray(geometry.transform_to_pose(home @ geometry.pose_to_transform(jnp.asarray(rel))), np.float64)
        self.t = 0.0

    def relative(self):
        rel, px = _view()(jnp.asarray(self.q, jnp.float32), jnp.asarray(self.world, jnp.float32))
        return np.asarray(rel, np.float64), np.asarray(px, np.float64)

    def error(self):
        """(position [m], angle [rad]) of the true error on the servo's axes."""
        e = np.asarray(error_from_pose(jnp.asarray(self.relative()[0]), jnp.asarray(DESIRED_POSE)), np.float64)
        return np.linalg.norm(e[:3]), np.linalg.norm(e[3:])

    def step(self, lie=None, joint_lie=None):
        rel, px = self.relative()
        px = px + self.rng.normal(0.0, 0.3, px.shape)
        if lie is not None:
            px = lie(px, rel)
        q_read = self.q if joint_lie is None else joint_lie(self.q)
        cmd = self.servo.update(px, q_read, self.t)
        assert np.all(np.isfinite(cmd.joint_velocities))
        self.q = self.q + DT * cmd.joint_velocities
        self.t += DT
        return cmd


def _project(rel):
    return np.asarray(cam.project(CAMERA, jnp.asarray(rel, jnp.float32), jnp.asarray(POINTS, jnp.float32))[0], np.float64)


def _shifted(delta):
    """A lie: the target seen as if moved by ``delta`` (6,) in the camera frame."""
    return lambda px, rel: _project(rel + np.asarray(delta)) + (px - _project(rel))


def _scaled(factor):
    return lambda px, rel: px.mean(0) + factor * (px - px.mean(0))


LIES = {
    "adjacent markers swapped": lambda px, rel: px[[1, 0, 2, 3]],
    "markers relabelled by a quarter turn": lambda px, rel: np.roll(px, 1, axis=0),
    "mirrored": lambda px, rel: px * [-1.0, 1.0] + [CAMERA.width, 0.0],
    "22 cm depth jump": _shifted([0.0, 0.0, 0.22, 0.0, 0.0, 0.0]),
    "8 cm sideways jump": _shifted([0.08, 0.0, 0.0, 0.0, 0.0, 0.0]),
    "60 deg roll jump": _shifted([0.0, 0.0, 0.0, np.deg2rad(60.0), 0.0, 0.0]),
    "scaled 1.8x": _scaled(1.8),
    "scaled 0.6x": _scaled(0.6),
}
JOINT_LIES = {
    "gantry 100 m away": lambda q: q + np.r_[100.0, np.zeros(5)],
    "waist 1e6 rad": lambda q: q + np.r_[0.0, 1e6, np.zeros(4)],
    "elbow jumped 0.8 rad": lambda q: q + np.r_[0.0, 0.0, 0.0, 0.8, 0.0, 0.0],
    "not finite": lambda q: np.where(np.arange(6) == 2, np.nan, q),
}


@pytest.fixture(scope="module")
def servo():
    return Servo(paper_gains("sat"), target=POINTS)


def _settled(servo, seed=0):
    cell = Cell(servo, seed=seed)
    for _ in range(30):  # 1 s: close the small start offset and hold
        assert cell.step().status == "tracking"
    return cell


def _held(cell, lie=None, joint_lie=None):
    """(error growth (m, rad), frames tracked with motion) over the lie and the frames after it."""
    p0, a0 = cell.error()
    worst_p, worst_a, moving = 0.0, 0.0, 0
    for k in range(HOLD + AFTER):
        lying = k < HOLD
        cmd = cell.step(lie if lying else None, joint_lie if lying else None)
        if lying and cmd.status == "tracking" and np.any(cmd.joint_velocities != 0):
            moving += 1
        p, a = cell.error()
        worst_p, worst_a = max(worst_p, p - p0), max(worst_a, a - a0)
    return worst_p, worst_a, moving


@pytest.mark.slow
@pytest.mark.parametrize("name", list(LIES) + list(JOINT_LIES))
def test_a_lie_held_for_two_seconds_never_moves_the_camera_off(servo, name):
    cell = _settled(servo)
    lie, joint_lie = LIES.get(name), JOINT_LIES.get(name)
    grown_p, grown_a, moving = _held(cell, lie, joint_lie)
    assert grown_p <= 0.01 and grown_a <= np.deg2rad(3.0), (name, grown_p, np.degrees(grown_a))
    assert moving <= 2, (name, moving)
    # ... and once the lie ends the servo tracks again.
    assert cell.step().status == "tracking"


def test_no_features_coasts_then_stops(servo):
    """A frame without features is never "tracking": the last motion coasts
    (stop_after_lost frames at most), then the servo stops; it moves again
    after reacquire_frames frames in a row."""
    cell = _settled(servo)
    hidden = lambda px, rel: np.full_like(px, np.nan)  # noqa: E731
    statuses = [cell.step(hidden).status for _ in range(6)]
    n = servo.config.stop_after_lost
    assert statuses == ["coasting"] * n + ["target lost"] * (6 - n), statuses
    back = [cell.step() for _ in range(servo.config.reacquire_frames)]
    assert [c.status for c in back[:-1]] == ["target lost"] * (servo.config.reacquire_frames - 1)
    assert back[-1].status == "tracking"  # the reacquire_frames-th measured frame in a row


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(sorted(LIES) + sorted(JOINT_LIES) + ["truth"]), st.integers(1, 12)),
                min_size=3, max_size=8),
       st.integers(0, 2**16))
def test_fuzz_no_lie_is_tracked_with_motion_for_more_than_two_frames(servo, script, seed):
    """Sequences of lies and truth (about 2,000 frames over the examples):
    during each lie the servo moves for 2 frames at most, and those frames'
    motion is bounded by the command limits (beta_max over 2 frame periods)."""
    cell = _settled(servo, seed=seed % 7)
    beta_max = np.asarray(servo.command_limits.beta_max)
    for name, frames in script:
        moving, moved = 0, 0.0
        for _ in range(frames):
            p0 = cell.relative()[0]
            cmd = cell.step(LIES.get(name), JOINT_LIES.get(name))
            if name != "truth" and cmd.status == "tracking" and np.any(cmd.joint_velocities != 0):
                moving += 1
                moved += np.linalg.norm(cell.relative()[0][:3] - p0[:3])
            assert np.all(np.abs(cmd.u) <= beta_max * (1 + 1e-6)), (name, cmd.u)
        assert moving <= 2, (name, frames, moving)
        assert moved <= 2 * DT * np.linalg.norm(beta_max[:3]) + 1e-4, (name, moved)


def test_settings_and_gains_a_robot_cannot_execute_are_refused(tmp_path, v1_gains):
    from jaxvs import io
    from jaxvs.control import Gains, VISP_ADAPTIVE

    g = paper_gains("sat")
    for kwargs, match in ((dict(timeout=1e9), "timeout must be at most"), (dict(latency=1e6), "latency must be"),
                          (dict(pixel_sigma=1000.0), "pixel_sigma must be at most"),
                          (dict(latency=0.05, timeout=0.5), None)):
        if match is None:
            assert Servo(g, target=POINTS, **kwargs).latency_frames == 2
        else:
            with pytest.raises(ValueError, match=match):
                Servo(g, target=POINTS, **kwargs)
    huge = Gains.create(lambda_=1e30, beta0=1e5, eps=0.5, phi=0.1)
    with pytest.raises(ValueError, match="beta exceeds what 'rv2aj_gantry' and this camera can execute"):
        Servo(huge, target=POINTS)
    assert Servo(huge, target=POINTS, allow_unlimited=True).command_limits is None
    # A file that declares its own limits: they are checked, not trusted.
    lying = io.save_gains(tmp_path / "lying.json", Gains.create(lambda_=1e6, beta0=5e5, eps=0.5, phi=0.1),
                          limits={"u_max": [1e6] * 5, "source": {"robot_name": "rv2aj_gantry"}})
    with pytest.raises(ValueError, match="beta exceeds"):
        Servo(str(lying), target=POINTS)
    # Limits that name no robot (a text source, as tune --beta-max wrote before 0.2): no motion unless a robot is named.
    old = v1_gains("gains_v1_smc", lambda d: d.update(limits={"beta_max": [0.3] * 5, "source": "TuneConfig.beta_max"}))
    with pytest.raises(ValueError, match="name no robot"):
        Servo(str(old), target=POINTS)
    from jaxvs.robot import RV2AJ

    assert Servo(str(old), target=POINTS, robot=RV2AJ).command_limits is not None
    # A controller without a switching gain is bounded the same way: every command is clipped to the limits.
    pbvs = Servo(VISP_ADAPTIVE, target=POINTS)
    assert pbvs.config.command_limit == pbvs.command_limits.beta_max
    far = Cell(pbvs, offset=(0.06, 0.05, 0.1, 0.3, 0.0, 0.0))
    cmd = far.step()
    assert cmd.status == "tracking" and np.all(np.abs(cmd.u) <= np.asarray(pbvs.command_limits.beta_max) * (1 + 1e-6))
