import dataclasses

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
        def fn(p):
            return cam.project(c, p, pts)[0].ravel()

        jac = np.asarray(jax.jacfwd(fn)(jnp.asarray(pose)))
        h = 1e-6
        fd = np.stack(
            [(np.asarray(fn(pose + h * e)) - np.asarray(fn(pose - h * e))) / (2 * h) for e in np.eye(6)], -1
        )
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-5)


def test_vmap_equals_single_calls_and_float32_is_close_to_opencv():
    """A small batch (16: a vmap's correctness does not depend on its size)
    equals the calls one by one, and float32 pixels are within 1e-3 px of
    OpenCV's float64 projectPoints (the independent reference)."""
    rng = np.random.default_rng(1)
    c = cam.paper_camera()
    poses = _random_poses(rng, 16)
    pts = cam.square_target()
    f = jax.jit(jax.vmap(lambda p: cam.project(c, p, pts)[0]))
    pix32 = np.asarray(f(jnp.asarray(poses, dtype=jnp.float32)))
    assert pix32.dtype == np.float32
    K = np.asarray(cam.camera_matrix(c), np.float64)
    for i in range(16):
        single = np.asarray(cam.project(c, jnp.asarray(poses[i], dtype=jnp.float32), pts)[0])
        np.testing.assert_allclose(pix32[i], single, atol=1e-4)
        rvec, _ = cv2.Rodrigues(Rotation.from_euler("ZYX", poses[i, 3:]).as_matrix())
        ref, _ = cv2.projectPoints(np.asarray(pts, np.float64), rvec, poses[i, :3].copy(), K, None)
        np.testing.assert_allclose(pix32[i], ref[:, 0, :], atol=1e-3)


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
    pose = jnp.array([0.01, -0.02, 0.3, 0.1, 0.0, 0.0])
    out = np.asarray(f(c, pose))
    np.testing.assert_allclose(out, np.asarray(cam.project(c, pose, cam.square_target())[0]), atol=1e-4)
    # The intrinsics are data: another focal length runs the same program, and
    # scales every offset from the principal point by the same factor.
    longer = dataclasses.replace(c, fx=c.fx * 1.1, fy=c.fy * 1.1)
    out2 = np.asarray(f(longer, pose))
    centre = np.array([float(c.cx), float(c.cy)])
    np.testing.assert_allclose(out2 - centre, 1.1 * (out - centre), rtol=1e-5)
    assert f._cache_size() == 1


# A wide-angle lens like the paper's (|f| = 375 px at 640 x 480) calibrated by
# OpenCV typically has k1 ~ -0.3, k2 ~ 0.1: barrel distortion of ~20 px at the corners.
DIST = np.array([-0.28, 0.09, 1.2e-3, -8e-4, -0.012])


@pytest.mark.parametrize("fx, fy", [(-375.0, -375.0), (412.0, 405.5)])
def test_distorted_projection_matches_opencv_projectpoints(fx, fy):
    rng = np.random.default_rng(1)
    c = cam.Camera(fx=fx, fy=fy, cx=318.2, cy=243.9, dist_coeffs=DIST)
    K = np.array([[fx, 0, c.cx], [0, fy, c.cy], [0, 0, 1.0]])
    points = np.asarray(cam.square_target(), dtype=np.float64)
    poses = _random_poses(rng, 500)
    with jax.enable_x64(True):
        pix, _ = jax.jit(jax.vmap(lambda p: cam.project(c, p, points)))(jnp.asarray(poses))
    pix = np.asarray(pix)
    assert pix.dtype == np.float64
    worst, moved = 0.0, 0.0
    for i, pose in enumerate(poses):
        rvec, _ = cv2.Rodrigues(Rotation.from_euler("ZYX", pose[3:]).as_matrix())
        ref, _ = cv2.projectPoints(points, rvec, pose[:3].copy(), K, DIST)
        pin, _ = cv2.projectPoints(points, rvec, pose[:3].copy(), K, None)
        worst = max(worst, np.max(np.abs(ref[:, 0, :] - pix[i])))
        moved = max(moved, np.max(np.abs(ref - pin)))
    assert worst < 1e-6
    assert moved > 10.0  # the distortion is not negligible on these poses


def test_undistortion_inverts_distortion_and_matches_opencv():
    rng = np.random.default_rng(2)
    c = cam.Camera(fx=412.0, fy=405.5, cx=318.2, cy=243.9, dist_coeffs=DIST)
    K = np.array([[412.0, 0, 318.2], [0, 405.5, 243.9], [0, 0, 1.0]])
    # Rays inside the field of view; their distorted pixels.
    xy = np.stack([rng.uniform(-0.75, 0.75, 400), rng.uniform(-0.58, 0.58, 400)], -1)
    with jax.enable_x64(True):
        xy_d = np.asarray(cam.distort_normalized(DIST, jnp.asarray(xy)))
        back = np.asarray(cam.undistort_normalized(DIST, jnp.asarray(xy_d)))
        px = xy_d * [412.0, 405.5] + [318.2, 243.9]
        ideal = np.asarray(cam.undistort_pixels(c, jnp.asarray(px)))
        same = np.asarray(cam.undistort_pixels(c.pinhole(), jnp.asarray(px)))
    np.testing.assert_allclose(back, xy, atol=1e-9)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4; OpenCV 5 folded it into undistortPoints
        ref = cv2.undistortPointsIter(px[:, None, :], K, DIST, None, K, criteria)
    else:
        ref = cv2.undistortPoints(px[:, None, :], K, DIST, None, None, K, criteria)
    np.testing.assert_allclose(ideal, ref[:, 0, :], atol=1e-6)
    np.testing.assert_array_equal(same, px)


def test_zero_distortion_is_the_pinhole_camera_and_bad_coefficients_raise():
    rng = np.random.default_rng(3)
    poses = jnp.asarray(_random_poses(rng, 64), jnp.float32)
    pinhole = cam.paper_camera()
    zero = dataclasses.replace(pinhole, dist_coeffs=np.zeros(5))
    f = jax.jit(jax.vmap(lambda c, p: cam.project(c, p, cam.square_target())[0], in_axes=(None, 0)))
    np.testing.assert_array_equal(np.asarray(f(zero, poses)), np.asarray(f(pinhole, poses)))
    assert len(jax.tree_util.tree_leaves(zero)) == 5 and not pinhole.distorted and zero.distorted
    np.testing.assert_array_equal(cam.Camera(1.0, 1.0, 0.0, 0.0, dist_coeffs=[0.1, 0, 0, 0]).dist_coeffs, [0.1, 0, 0, 0, 0])
    for bad in ([0.1, 0.2, 0.3], [[0.1] * 5], [np.nan, 0, 0, 0, 0]):
        with pytest.raises(ValueError, match="Camera.dist_coeffs"):
            cam.Camera(fx=-375.0, fy=-375.0, cx=320.0, cy=240.0, dist_coeffs=bad)


def test_the_estimator_fits_the_distorted_model():
    """The UKO's measurement model is the camera's projection, distortion
    included; its cold start undistorts the pixels for the homography."""
    from jaxvs.estimation import uko_estimate

    c = cam.Camera(fx=-375.0, fy=-375.0, cx=320.0, cy=240.0, dist_coeffs=DIST)
    pts = np.asarray(cam.square_target(), np.float64)
    pose = np.array([0.06, -0.04, 0.22, 0.3, 0.15, -0.1])  # off-axis: the markers ~0.3 of the way to the corner
    with jax.enable_x64(True):
        pix, vis = cam.project(c, jnp.asarray(pose), jnp.asarray(pts))
        est = uko_estimate(c, pts, pix, max_iters=30, tol=1e-12)
        blind = uko_estimate(c.pinhole(), pts, pix, max_iters=30, tol=1e-12)
    assert bool(np.all(vis))
    np.testing.assert_allclose(np.asarray(est.pose), pose, atol=2e-6)  # the broad prior pulls by ~3e-7
    assert np.max(np.abs(np.asarray(blind.pose[:3]) - pose[:3])) > 2e-3  # ignoring the lens costs millimetres
