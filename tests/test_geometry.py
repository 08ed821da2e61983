import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from jaxvs import geometry as g

angle = st.floats(-np.pi, np.pi, allow_nan=False)
half = st.floats(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, allow_nan=False)


@given(angle, angle, angle)
def test_euler_matrix_is_rotation_and_matches_scipy(roll, pitch, yaw):
    with jax.enable_x64(True):
        R = np.asarray(g.euler_to_matrix(roll, pitch, yaw))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    # Intrinsic Z-Y'-X'' in scipy is Rz(roll) Ry(pitch) Rx(yaw).
    ref = Rotation.from_euler("ZYX", [roll, pitch, yaw]).as_matrix()
    np.testing.assert_allclose(R, ref, atol=1e-12)


@given(angle, half, angle)
def test_matrix_to_euler_round_trip_and_scipy(roll, pitch, yaw):
    with jax.enable_x64(True):
        R = g.euler_to_matrix(roll, pitch, yaw)
        out = np.array([float(a) for a in g.matrix_to_euler(R)])
        R_back = np.asarray(g.euler_to_matrix(*out))
    np.testing.assert_allclose(R_back, np.asarray(R), atol=1e-10)
    ref = Rotation.from_matrix(np.asarray(R)).as_euler("ZYX")
    # Same branch as scipy away from the lock: pitch in [-pi/2, pi/2].
    diff = np.angle(np.exp(1j * (out - ref)))
    np.testing.assert_allclose(diff, 0.0, atol=1e-8)
    assert -np.pi / 2 <= out[1] <= np.pi / 2


@pytest.mark.parametrize("pitch", [np.pi / 2, -np.pi / 2])
def test_gimbal_lock_puts_rotation_in_roll(pitch):
    with jax.enable_x64(True):
        R = g.euler_to_matrix(0.3, pitch, -0.4)
        roll, p, yaw = (float(a) for a in g.matrix_to_euler(R))
        assert yaw == 0.0
        assert p == pytest.approx(pitch, abs=1e-6)
        np.testing.assert_allclose(np.asarray(g.euler_to_matrix(roll, p, yaw)), np.asarray(R), atol=1e-9)
        grads = jax.jacfwd(lambda M: jnp.stack(g.matrix_to_euler(M)))(R)
    assert np.all(np.isfinite(np.asarray(grads)))


def test_gradients_at_identity_are_finite_and_correct():
    """At the identity (where arccos, the rotation angle's norm and x / |x|
    are singular without the double-where) the derivatives along every
    rotation direction equal central differences through the exponential
    map, in float64: d euler = (w_z, w_y, w_x) (roll about z), d rotvec = w,
    d orientation_error = the rotation vector's rate."""
    with jax.enable_x64(True):
        eye = jnp.eye(3)
        fns = {"euler": lambda M: jnp.stack(g.matrix_to_euler(M)), "rotvec": g.matrix_to_rotvec,
               "orientation_error": g.orientation_error}
        rng = np.random.default_rng(0)
        for name, fn in fns.items():
            jac = np.asarray(jax.jit(jax.jacrev(fn))(eye))
            assert np.all(np.isfinite(jac)), name
            for w in list(np.eye(3)) + list(rng.normal(size=(3, 3))):
                tangent = np.asarray(g.skew(jnp.asarray(w)))  # d/dt exp(t [w]x) at t = 0
                h = 1e-6
                fd = (np.asarray(fn(g.rotvec_to_matrix(jnp.asarray(h * w)))) - np.asarray(fn(g.rotvec_to_matrix(jnp.asarray(-h * w))))) / (2 * h)
                np.testing.assert_allclose(np.tensordot(jac, tangent, axes=2), fd, atol=1e-8, err_msg=name)
            if name == "euler":  # the paper's names: roll about z, pitch about y, yaw about x
                np.testing.assert_allclose(np.tensordot(jac, np.asarray(g.skew(jnp.array([0.1, 0.2, 0.3]))), axes=2),
                                           [0.3, 0.2, 0.1], atol=1e-12)
        jac = jax.jacfwd(g.rotvec_to_matrix)(jnp.zeros(3))
        np.testing.assert_allclose(np.asarray(jac), np.asarray(jax.jacfwd(g.skew)(jnp.zeros(3))), atol=1e-12)
        pose_grad = jax.grad(lambda p: jnp.sum(g.transform_to_pose(g.pose_to_transform(p)) ** 2))(jnp.zeros(6))
        np.testing.assert_allclose(np.asarray(pose_grad), 0.0, atol=1e-12)


@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_rotvec_matches_opencv_rodrigues(v):
    v = np.asarray(v, dtype=np.float64)
    with jax.enable_x64(True):
        R = np.asarray(g.rotvec_to_matrix(v))
        back = np.asarray(g.matrix_to_rotvec(R))
    ref, _ = cv2.Rodrigues(v)
    np.testing.assert_allclose(R, ref, atol=1e-10)
    np.testing.assert_allclose(g.rotvec_to_matrix(back), R, atol=1e-6)
    ref_log, _ = cv2.Rodrigues(ref)
    # OpenCV's log map returns 0 where sin(theta) < 1e-5 (its own cut-off), so
    # it is a reference to 1e-5 only; ours is checked to 1e-6 above through R.
    np.testing.assert_allclose(back, ref_log[:, 0], atol=1e-5)


def test_rotvec_near_pi():
    with jax.enable_x64(True):
        for axis in np.eye(3):
            R = g.rotvec_to_matrix(np.pi * axis * (1 - 1e-9))
            back = np.asarray(g.matrix_to_rotvec(R))
            np.testing.assert_allclose(np.asarray(g.rotvec_to_matrix(back)), np.asarray(R), atol=1e-6)


def _random_poses(rng, n):
    return np.concatenate([rng.uniform(-0.5, 0.5, (n, 3)), rng.uniform(-3, 3, (n, 3)) * [1, 0.5, 1]], -1)


def test_pose_compose_invert_against_matrices():
    rng = np.random.default_rng(0)
    a, b = _random_poses(rng, 50), _random_poses(rng, 50)
    with jax.enable_x64(True):
        Ta, Tb = np.asarray(g.pose_to_transform(a)), np.asarray(g.pose_to_transform(b))
        np.testing.assert_allclose(np.asarray(g.compose(Ta, Tb)), Ta @ Tb, atol=1e-12)
        np.testing.assert_allclose(np.asarray(g.invert(Ta)), np.linalg.inv(Ta), atol=1e-10)
        ab = g.compose_poses(a, b)
        np.testing.assert_allclose(np.asarray(g.pose_to_transform(ab)), Ta @ Tb, atol=1e-10)
        ident = g.compose_poses(a, g.invert_pose(a))
        np.testing.assert_allclose(np.asarray(ident), 0.0, atol=1e-10)
        np.testing.assert_allclose(np.asarray(g.transform_to_pose(Ta)), a, atol=1e-10)
        pts = rng.normal(size=(7, 3))
        np.testing.assert_allclose(
            np.asarray(g.transform_points(Ta[0], pts)), pts @ Ta[0, :3, :3].T + Ta[0, :3, 3], atol=1e-12
        )


def test_orientation_error_axes():
    with jax.enable_x64(True):
        np.testing.assert_allclose(np.asarray(g.orientation_error(g.rot_z(0.3))), [0.3, 0.0], atol=1e-12)
        np.testing.assert_allclose(np.asarray(g.orientation_error(g.rot_y(-0.2))), [0.0, -0.2], atol=1e-12)
        R_des = g.euler_to_matrix(0.1, 0.2, 0.0)
        R = R_des @ g.rot_z(0.05)
        np.testing.assert_allclose(np.asarray(g.orientation_error(R, R_des)), [0.05, 0.0], atol=1e-12)
        np.testing.assert_allclose(np.asarray(g.orientation_error(R_des, R_des)), [0.0, 0.0], atol=1e-12)


def test_wrap_angle():
    x = np.array([0.0, np.pi - 1e-3, np.pi + 1e-3, -3 * np.pi + 0.1, 7.0])
    w = np.asarray(g.wrap_angle(x))
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(np.exp(1j * w), np.exp(1j * x), atol=1e-6)


def test_vmap_and_jit_match_single_calls():
    rng = np.random.default_rng(1)
    poses = jnp.asarray(_random_poses(rng, 64), dtype=jnp.float32)
    batched = jax.jit(jax.vmap(lambda p: g.transform_to_pose(g.pose_to_transform(p))))(poses)
    for i in range(0, 64, 9):
        single = g.transform_to_pose(g.pose_to_transform(poses[i]))
        np.testing.assert_allclose(np.asarray(batched[i]), np.asarray(single), atol=1e-6)
    # and the round trip is the identity (away from the gimbal lock the poses are drawn off)
    np.testing.assert_allclose(np.asarray(batched), np.asarray(poses), atol=2e-5)
