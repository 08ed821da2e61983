"""The frame gate and the last check before motion: features or a pose the
target cannot produce never move the arm, in the simulated loop and in the
servo runtime; every command is finite."""

import dataclasses

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from jaxvs import camera as cam
from jaxvs.control import paper_gains
from jaxvs.estimation import default_estimator_config
from jaxvs.estimation import gate as G
from jaxvs.runtime import Servo
from jaxvs.servo_log import STATUSES
from jaxvs.sim import closed_loop as cl
from jaxvs.sim import scenarios
from jaxvs.sim.sensor import Faults
from jaxvs.sim.config import SENSING, default_sim_config

GATE = G.FrameGate()
CAMERA = cam.paper_camera()
SQUARE = np.asarray(cam.square_target(0.08), np.float32)
DESIRED = np.array([0.0, 0.0, 0.18, 0.0, 0.0, 0.0])


def _pixels(pose, points=SQUARE, camera=CAMERA):
    return np.asarray(cam.project(camera, np.asarray(pose, np.float32), points)[0], np.float32)


def _feature_code(pixels, visible=None, planar=True, points=SQUARE):
    vis = np.ones(len(pixels), bool) if visible is None else visible
    return int(G.feature_code(GATE, CAMERA, points, np.asarray(pixels, np.float32), vis, planar))


# -- the gate's parts against geometry worked out by hand -----------------------

def test_feature_gate_accepts_real_views_and_refuses_impossible_layouts():
    # Real views: straight on, tilted up to 80 deg (a square's half-triangles
    # then keep cos 80 = 0.17 of their shape), far and off-centre, 3 markers.
    for pose in (DESIRED, [0.02, -0.03, 0.25, 0.3, 1.3962, 0.0], [0.0, 0.0, 0.3, 0.0, 0.0, 1.3962],
                 [0.1, 0.05, 0.9, -2.0, 0.2, 0.1]):
        assert _feature_code(_pixels(pose)) == G.ACCEPTED, pose
    good = _pixels(DESIRED)
    assert _feature_code(good, np.array([True, True, False, True])) == G.ACCEPTED
    # Impossible: one pixel, a line (with sub-pixel scatter), a sliver, two
    # markers swapped, the target mirrored, all three left of four on a line.
    line = np.c_[np.linspace(100, 400, 4), 200 + np.array([0.0, 0.4, -0.3, 0.2])]
    cases = {"one pixel": np.tile([[320.0, 240.0]], (4, 1)), "line": line,
             "sliver": np.array([[100.0, 100.0], [300.0, 104.0], [500.0, 100.0], [300.0, 96.0]]),
             "swapped": good[[1, 0, 2, 3]], "mirrored": good * [-1, 1] + [640, 0]}
    for name, px in cases.items():
        want = G.WRONG_LAYOUT if name in ("swapped", "mirrored") else G.DEGENERATE
        assert _feature_code(px) == want, name
    assert _feature_code(line, np.array([True, True, True, False])) == G.DEGENERATE
    # A 3-D target: three markers may line up in a view; all of them on one pixel may not.
    cube = np.array([[0, 0, 0], [0.04, 0, 0], [0, 0.04, 0], [0, 0, 0.04]], np.float32)
    px = _pixels([0.0, 0.0, 0.3, 0.0, 0.0, 0.0], cube)
    assert _feature_code(px, planar=False, points=cube) == G.ACCEPTED
    assert _feature_code(np.tile(px[:1], (4, 1)), planar=False, points=cube) == G.DEGENERATE


def test_pose_gate_refuses_poses_behind_the_camera_wrong_layouts_and_jumps():
    sigma, dt = 1.3, 1.0 / 30

    def code(pixels, pose, predicted=None, check_jump=False, **kw):
        pose = np.asarray(pose, np.float32)
        pred = pose if predicted is None else np.asarray(predicted, np.float32)
        return int(G.pose_code(GATE, CAMERA, SQUARE, np.asarray(pixels, np.float32), np.ones(4, bool), pose, sigma,
                               pred, check_jump, dt, **kw))

    good = _pixels(DESIRED)
    assert code(good, DESIRED) == G.ACCEPTED
    # Noise at 1.3 px is far inside max(25 sigma, 5 px) of residual RMS.
    noisy = good + np.random.default_rng(0).normal(0, 3 * sigma, good.shape)
    assert code(noisy, DESIRED) == G.ACCEPTED
    # A 3:1 rectangle is no view of the square: the best fit's residual (here
    # the desired pose's) is tens of pixels.
    rect = np.array([[260.0, 220.0], [380.0, 220.0], [380.0, 260.0], [260.0, 260.0]])
    assert code(rect, DESIRED) == G.RESIDUAL
    # The pose the UKO would need for a marker set behind the lens.
    assert code(good, [0.0, 0.0, -0.18, 0.0, 0.0, 0.0]) == G.BEHIND_CAMERA
    assert code(good, [0.0, 0.0, np.nan, 0.0, 0.0, 0.0]) == G.NON_FINITE_ESTIMATE
    # Jumps: 1.2 m/s x 1/30 s + 2 cm = 6 cm and 2 pi rad/s x 1/30 s + 0.2 rad = 0.41 rad (23.5 deg).
    for off, want in (([0.055, 0, 0, 0, 0, 0], G.ACCEPTED), ([0.065, 0, 0, 0, 0, 0], G.JUMP),
                      ([0, 0, 0, 0.4, 0, 0], G.ACCEPTED), ([0, 0, 0, 0, 0.42, 0], G.JUMP)):
        assert code(good, DESIRED, DESIRED + np.array(off), check_jump=True) == want, off
    assert code(good, DESIRED, DESIRED + np.array([0.5, 0, 0, 0, 0, 0]), check_jump=False) == G.ACCEPTED
    # Frames since the last accepted one: unseen ones allow the target's top speed each (it may have moved),
    # refused ones 0.5 cm/s and 2.5 deg/s (it was seen where it cannot be: a lie that holds stays refused).
    far = DESIRED + np.array([0.13, 0, 0, 0, 0, 0])
    assert code(good, DESIRED, far, check_jump=True, unseen=1) == G.JUMP  # 2 x 4 cm + 2 cm
    assert code(good, DESIRED, far, check_jump=True, unseen=2) == G.ACCEPTED  # 3 x 4 cm + 2 cm
    assert code(good, DESIRED, far, check_jump=True, refused=400) == G.JUMP  # 13.3 s refused: 6.7 + 4 + 2 cm
    assert code(good, DESIRED, far, check_jump=True, refused=500) == G.ACCEPTED  # 8.3 + 4 + 2 cm
    assert code(good, DESIRED, DESIRED + np.array([0, 0, 0, 0.7, 0, 0]), check_jump=True,
                consistency=np.float32(40.0)) == G.PARTIAL_INCONSISTENT


def test_frame_gate_settings_are_checked():
    for bad in (dict(image_margin=-0.1), dict(max_speed=float("nan")), dict(jump_slack=(0.1,)), dict(min_depth=True)):
        with pytest.raises(ValueError, match="frame_gate"):
            G.FrameGate(**bad)
    with pytest.raises(ValueError, match="frame_gate must be"):
        default_estimator_config(frame_gate={"enabled": False})


# -- the simulated loop ---------------------------------------------------------

@pytest.fixture(scope="module")
def loop():
    """One compiled batch rollout, gains and faults as data."""
    run = jax.jit(jax.vmap(cl.rollout, in_axes=(None, 0, 0, 0)))
    keys = jax.random.split(jax.random.key(5), 4)
    traj = scenarios.random_smooth_batch(keys, 90)
    return run, traj, keys


def _configs(faults, gate=GATE, **kw):
    est = default_estimator_config(pixel_sigma=SENSING["paper"].assumed_pixel_sigma, frame_gate=gate)
    one = default_sim_config(estimator=est, **kw)
    return jax.tree_util.tree_map(lambda *x: np.stack(x), *[cl.with_faults(one, f) for f in faults])


@pytest.mark.slow
def test_gated_loop_is_the_ungated_loop_bit_for_bit_on_real_views(loop):
    """Clean, calibration-mismatched, occluded and dropped-frame runs: the
    gate refuses nothing, so the gated loop's trace is the ungated one's, bit
    for bit (the gate only ever turns a measured frame into a lost one)."""
    run, traj, keys = loop
    g = paper_gains("sat")
    faults = [Faults(), Faults(focal_error=0.015, mount_error=np.array([1.5e-3, -1.5e-3, 1e-3, 0.013, -0.013, 0.01], np.float32),
                               pixel_noise_scale=1.5),
              Faults(occlusion_start=20, occlusion_length=15, occluded_markers=4), Faults(occluded_markers=1, occlusion_length=90)]
    on = run(g, _configs(faults, frame_drop_prob=0.1), traj, keys)
    off = run(g, _configs(faults, G.FrameGate(enabled=False), frame_drop_prob=0.1), traj, keys)
    rejected = np.asarray(on.rejected)
    assert not np.isin(rejected, G.REFUSED).any()
    assert np.any(rejected == G.TOO_FEW_FEATURES)  # the occlusion and the drops are there
    for field in dataclasses.fields(on):
        a, b = getattr(on, field.name), getattr(off, field.name)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=field.name)


def test_the_loop_never_executes_a_non_finite_command(loop):
    """NaN gains (as a pytree operation makes them) give NaN laws: the loop
    zeroes the command, holds the joints and flags the frame."""
    run, traj, keys = loop
    nan = jax.tree_util.tree_map(lambda x: np.full_like(np.asarray(x), np.nan), paper_gains("sat"))
    tr = run(nan, _configs([Faults()] * 4), traj, keys)
    rejected, u, qdot, q = (np.asarray(v) for v in (tr.rejected, tr.u, tr.qdot, tr.q))
    assert np.all(rejected == G.NON_FINITE_COMMAND)
    assert np.all(u == 0) and np.all(qdot == 0) and np.all(q == q[:, :1])


# -- the runtime ----------------------------------------------------------------

@pytest.fixture(scope="module")
def servo():
    return Servo(paper_gains("sat"))


def _after_a_good_frame(servo, features, t0=10.0):
    """``features`` as the frame after a well-seen one (the servo tracking)."""
    servo.reset()
    q = np.asarray(servo.robot.home, np.float64)
    good = _pixels(DESIRED + np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0]))
    first = servo.update(good.astype(np.float64), q, t0)
    assert first.status == "tracking", first
    return servo.update(features, q, t0 + float(servo.config.dt))


def _assert_no_motion(cmd):
    assert cmd.status != "tracking", cmd
    assert np.all(cmd.joint_velocities == 0) and np.all(cmd.twist == 0) and np.all(cmd.u == 0)


def test_runtime_refuses_the_features_no_target_produces(servo):
    """The probes that moved the arm at 1.6-2.4 rad/s: each is now a zero
    command whose status says why."""
    good = _pixels(DESIRED).astype(np.float64)
    probes = {
        "one pixel": (np.tile([[320.0, 240.0]], (4, 1)), "coincident"),
        "collinear": (np.c_[np.linspace(200, 440, 4), np.full(4, 240.0)], "coincident"),
        "outside": (good + np.array([[5e4, -5e4]] * 4), "outside the image"),
        "negative": (-np.abs(good), "outside the image"),
        "huge": (np.full((4, 2), 1e30), "outside the image"),
        "rectangle": (np.array([[260.0, 220.0], [380.0, 220.0], [380.0, 260.0], [260.0, 260.0]]), "residual"),
    }
    for name, (px, reason) in probes.items():
        cmd = _after_a_good_frame(servo, px)
        _assert_no_motion(cmd)
        assert cmd.status == "rejected" and reason in cmd.reason, (name, cmd.reason)
    # A cold start on impossible features is undone: no tracking begins on
    # it. (Mid-run, the per-marker outlier gate drops the markers farthest
    # from the prediction first: two swapped markers then leave three in a
    # possible layout.)
    q = np.asarray(servo.robot.home, np.float64)
    for px, reason in ((np.tile([[320.0, 240.0]], (4, 1)), "coincident"), (good[[1, 0, 2, 3]], "layout")):
        servo.reset()
        cold = servo.update(px, q, 0.0)
        _assert_no_motion(cold)
        assert cold.status == "rejected" and reason in cold.reason and servo._state is None
        assert servo.update(good, q, 1 / 30).status == "tracking"  # the next real frame starts it


def test_runtime_refuses_untrusted_gains_cameras_and_times(tmp_path, servo):
    from jaxvs import io

    nan = jax.tree_util.tree_map(lambda x: np.full_like(np.asarray(x), np.nan), paper_gains("sat"))
    with pytest.raises(ValueError, match="params: the gains hold non-finite"):
        Servo(nan)
    for bad in (cam.Camera(fx=1e-300, fy=1e-300, cx=320.0, cy=240.0), cam.Camera(fx=-0.0036, fy=-0.0036, cx=320.0, cy=240.0)):
        with pytest.raises(ValueError, match="implausible camera"):
            Servo(paper_gains("sat"), camera=bad)
    # A gains file without command limits drives nothing unless asked to.
    path = io.save_gains(tmp_path / "table1.json", paper_gains("sat"))
    with pytest.raises(ValueError, match="no command limits"):
        Servo(str(path))
    assert Servo(str(path), allow_unlimited=True).gains is not None
    for t in (float("nan"), None, "soon", float("inf")):
        with pytest.raises(ValueError, match="must be a finite number of seconds"):
            servo.command_at(t)
        with pytest.raises(ValueError, match="timestamp must be a finite number"):
            servo.update(_pixels(DESIRED).astype(np.float64), np.asarray(servo.robot.home, float), t)


finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                          st.floats(-1e4, 1e4), st.floats(-50.0, 700.0))


@settings(max_examples=150)
@given(hnp.arrays(np.float64, (4, 2), elements=finite_or_not))
def test_runtime_fuzz_every_command_is_finite_and_non_tracking_never_moves(servo, pixels):
    cmd = _after_a_good_frame(servo, pixels)
    assert cmd.status in STATUSES
    for v in (cmd.twist, cmd.joint_velocities, cmd.u):
        assert np.all(np.isfinite(v))
    if cmd.status != "tracking":
        assert np.all(cmd.joint_velocities == 0) and np.all(cmd.twist == 0)
    finite = np.all(np.isfinite(pixels), -1)
    if np.any(finite & np.any(np.abs(pixels) > 1e4, -1)):  # a marker far off the image: the frame is refused
        _assert_no_motion(cmd)
        assert cmd.status == "rejected"


@settings(max_examples=60)
@given(st.sampled_from(["point", "line", "outside"]), st.floats(0.0, 2 * np.pi), st.floats(-300.0, 300.0),
       st.floats(-200.0, 200.0), st.floats(1.0, 400.0))
def test_runtime_fuzz_impossible_feature_sets_never_move(servo, kind, angle, x0, y0, length):
    c = np.array([320.0 + x0, 240.0 + y0])
    d = np.array([np.cos(angle), np.sin(angle)])
    if kind == "point":
        px = np.tile(c, (4, 1)) + np.random.default_rng(0).uniform(-0.2, 0.2, (4, 2))
    elif kind == "line":
        px = c + np.linspace(-0.5, 0.5, 4)[:, None] * length * d
    else:
        px = _pixels(DESIRED).astype(np.float64) + (2000.0 + length) * d
    _assert_no_motion(_after_a_good_frame(servo, px))
