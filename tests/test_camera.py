import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxvs import camera as cam


def _random_poses(rng, n):
    """Object poses in the camera frame: 15-60 cm ahead, +-40 deg."""
    xyz = np.stack([rng.uniform(-0.1, 0.1, n), rng.uniform(-0.08, 0.08, n), rng.uniform(0.15, 0.6, n)], -1)
    ang = rng.uniform(-0.7, 0.7, (n, 3))
    return np.concatenate([xyz, ang], -1)


def test_paper_camera():
    c = cam.paper_camera()
    assert c.fx == pytest.approx(-375.0) and c.fy == pytest.approx(-375.0)
    assert (c.cx, c.cy, c.width, c.height) == (320.0, 240.0, 640, 480)


def test_project_matches_opencv_projectpoints():
    rng = np.random.default_rng(0)
    c = cam.paper_camera()
    K = np.array([[c.fx, 0, c.cx], [0, c.fy, c.cy], [0, 0, 1.0]])
    points = np.asarray(cam.square_target(), dtype=np.float64)
    poses = _random_poses(rng, 1000)
    with jax.enable_x64(True):
        pix, vis = jax.jit(jax.vmap(lambda p: cam.project(c, p, points)))(jnp.asarray(poses))
        np.testing.assert_allclose(np.asarray(cam.camera_matrix(c)), K)
    pix = np.asarray(pix)
    assert pix.dtype == np.float64
    worst = 0.0
    for i, pose in enumerate(poses):
        # Independent rotation: scipy's intrinsic ZYX = Rz(roll) Ry(pitch) Rx(yaw).
        R = Rotation.from_euler("ZYX", pose[3:]).as_matrix()
        rvec, _ = cv2.Rodrigues(R)
        ref, _ = cv2.projectPoints(points, rvec, pose[:3].copy(), K, None)
        worst = max(worst, np.max(np.abs(ref[:, 0, :] - pix[i])))
    assert worst < 1e-6
    assert np.asarray(vis).mean() > 0.5  # most of these poses are in view


def test_visibility_behind_and_outside():
    c = cam.paper_camera()
    pts = jnp.array(
        [
            [0.0, 0.0, 0.3],  # centre, visible
            [0.0, 0.0, -0.3],  # behind
            [0.0, 0.0, 0.005],  # closer than z_min
            [1.0, 0.0, 0.3],  # far left/right: |u - cx| = 1250 px
            [0.0, 0.5, 0.3],  # off the bottom/top
            [0.255, 0.19, 0.3],  # just inside: u = 1.25, v = 2.5
        ]
    )
    pix, vis = cam.project_points(c, pts)
    assert np.asarray(vis).tolist() == [True, False, False, False, False, True]
    assert np.all(np.isfinite(np.asarray(pix)))
    # Through project(): a target behind the camera is invisible.
    _, vis_behind = cam.project(c, jnp.array([0, 0, -0.3, 0, 0, 0.0]), cam.square_target())
    assert not np.any(np.asarray(vis_behind))


def test_project_gradient_matches_finite_differences():
    c = cam.paper_camera()
    pose = np.array([0.03, -0.02, 0.25, 0.2, -0.3, 0.1])
    with jax.enable_x64(True):
        pts = jnp.asarray(cam.square_target(), dtype=jnp.float64)
        fn = lambda p: cam.project(c, p, pts)[0].ravel()
        jac = np.asarray(jax.jacfwd(fn)(jnp.asarray(pose)))
        h = 1e-6
        fd = np.stack(
            [(np.asarray(fn(pose + h * e)) - np.asarray(fn(pose - h * e))) / (2 * h) for e in np.eye(6)], -1
        )
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-5)


def test_vmap_10000_equals_loop_and_float32_close_to_float64():
    rng = np.random.default_rng(1)
    c = cam.paper_camera()
    poses = _random_poses(rng, 10_000)
    pts = cam.square_target()
    f = jax.jit(jax.vmap(lambda p: cam.project(c, p, pts)[0]))
    pix32 = np.asarray(f(jnp.asarray(poses, dtype=jnp.float32)))
    assert pix32.dtype == np.float32
    for i in rng.choice(10_000, 25, replace=False):
        single = np.asarray(cam.project(c, jnp.asarray(poses[i], dtype=jnp.float32), pts)[0])
        np.testing.assert_allclose(pix32[i], single, atol=1e-4)
    with jax.enable_x64(True):
        f64 = jax.jit(jax.vmap(lambda p: cam.project(c, p, jnp.asarray(pts, jnp.float64))[0]))
        pix64 = np.asarray(f64(jnp.asarray(poses, dtype=jnp.float64)))
    assert np.max(np.abs(pix32 - pix64)) < 1e-3


def test_pixel_noise_is_seeded_and_has_sigma():
    pix = jnp.zeros((20_000, 2))
    a = cam.add_pixel_noise(jax.random.key(0), pix, 0.5)
    b = cam.add_pixel_noise(jax.random.key(0), pix, 0.5)
    c = cam.add_pixel_noise(jax.random.key(1), pix, 0.5)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.allclose(np.asarray(a), np.asarray(c))
    assert np.std(np.asarray(a)) == pytest.approx(0.5, rel=0.03)
    assert abs(np.mean(np.asarray(a))) < 0.02


def test_targets():
    sq = np.asarray(cam.square_target(0.04))
    assert sq.shape == (4, 3) and np.all(sq[:, 2] == 0)
    np.testing.assert_allclose(np.linalg.norm(sq[0] - sq[1]), 0.04)
    assert np.asarray(cam.default_target()).shape == (4, 3)
    circ = np.asarray(cam.circle_target(7, 0.03))
    assert circ.shape == (7, 3)
    np.testing.assert_allclose(np.linalg.norm(circ[:, :2], axis=1), 0.03)
    # Non-collinear: the centred points span a plane (rank 2).
    assert np.linalg.matrix_rank(circ - circ.mean(0), tol=1e-9) == 2


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(fx=np.nan, fy=-375.0, cx=320.0, cy=240.0), "Camera.fx"),
        (dict(fx=-375.0, fy=0.0, cx=320.0, cy=240.0), "Camera.fy"),
        (dict(fx=-375.0, fy=-375.0, cx=np.inf, cy=240.0), "Camera.cx"),
        (dict(fx=-375.0, fy=-375.0, cx=320.0, cy=240.0, width=0), "Camera.width"),
        (dict(fx=np.ones(2), fy=-375.0, cx=320.0, cy=240.0), "Camera.fx"),
    ],
)
def test_bad_intrinsics_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        cam.Camera(**kwargs)


def test_bad_shapes_raise():
    c = cam.paper_camera()
    with pytest.raises(ValueError, match="pose6"):
        cam.project(c, jnp.zeros(5), cam.square_target())
    with pytest.raises(ValueError, match="points_obj"):
        cam.project(c, jnp.array([0, 0, 0.3, 0, 0, 0.0]), jnp.zeros((4, 2)))
    with pytest.raises(ValueError, match="pose6"):
        cam.project(c, jnp.array([0, 0, np.nan, 0, 0, 0.0]), cam.square_target())
    with pytest.raises(ValueError, match="pixel_pitch"):
        cam.paper_camera(pixel_pitch=-1.0)
    with pytest.raises(ValueError, match="sigma"):
        cam.add_pixel_noise(jax.random.key(0), jnp.zeros((4, 2)), -0.1)
    with pytest.raises(ValueError, match="n must be >= 3"):
        cam.circle_target(2)


def test_camera_is_a_pytree_through_jit():
    c = cam.paper_camera()
    leaves = jax.tree_util.tree_leaves(c)
    assert len(leaves) == 4
    f = jax.jit(lambda cc, p: cam.project(cc, p, cam.square_target())[0])
    out = f(c, jnp.array([0, 0, 0.3, 0, 0, 0.0]))
    assert out.shape == (4, 2)
