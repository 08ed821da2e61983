"""Estimator: UKF vs filterpy, UKF == KF on linear models, UKO vs cv2.solvePnP; the cascade over runs: tests/test_cascade.py."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.spatial.transform import Rotation

from jaxvs import camera as cam
from jaxvs import estimation as E
from jaxvs import _linalg
from jaxvs.estimation import kf, ukf

DT = 1.0 / 30.0


# ---------------------------------------------------------------- UKF pieces


def _fx_np(x, dt):
    # A nonlinear transition: a turning point mass (x, y, speed, heading).
    return np.array([x[0] + dt * x[2] * np.cos(x[3]), x[1] + dt * x[2] * np.sin(x[3]), x[2], x[3] + dt * 0.3 * np.sin(x[2])])


def _hx_np(x):
    return np.array([np.hypot(x[0], x[1]), np.arctan2(x[1], x[0])])


def _fx_jnp(x):
    return jnp.array([x[0] + DT * x[2] * jnp.cos(x[3]), x[1] + DT * x[2] * jnp.sin(x[3]), x[2], x[3] + DT * 0.3 * jnp.sin(x[2])])


def _hx_jnp(x):
    return jnp.array([jnp.hypot(x[0], x[1]), jnp.arctan2(x[1], x[0])])


@pytest.mark.parametrize("alpha, beta, kappa", [(1.0, 2.0, 0.0), (0.5, 2.0, 1.0), (0.3, 1.0, -1.0)])
def test_ukf_step_equals_filterpy(alpha, beta, kappa):
    rng = np.random.default_rng(0)
    x0 = np.array([3.0, 1.0, 2.0, 0.4])
    A = rng.normal(size=(4, 4))
    P0 = A @ A.T * 0.05 + np.eye(4) * 0.1
    Q = np.diag([1e-3, 1e-3, 1e-2, 1e-3])
    R = np.diag([0.05**2, 0.01**2])
    z = np.array([3.3, 0.35])
    points = MerweScaledSigmaPoints(4, alpha=alpha, beta=beta, kappa=kappa)
    f = UnscentedKalmanFilter(dim_x=4, dim_z=2, dt=DT, hx=_hx_np, fx=_fx_np, points=points)
    f.x, f.P, f.Q, f.R = x0.copy(), P0.copy(), Q, R
    f.predict()
    x_pred_ref, P_pred_ref = f.x.copy(), f.P.copy()
    f.update(z)
    params = ukf.UKFParams(alpha, beta, kappa)
    with jax.enable_x64(True):
        m, P, sig_f = ukf.predict(jnp.asarray(x0), jnp.asarray(P0), _fx_jnp, jnp.asarray(Q), params)
        np.testing.assert_allclose(np.asarray(m), x_pred_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(np.asarray(P), P_pred_ref, rtol=0, atol=1e-10)
        # filterpy redraws the sigma points from the predicted (x, P) after
        # predict ("update sigma points to reflect the new variance"), which
        # is what update() does when no sigmas are passed.
        res = ukf.update(m, P, jnp.asarray(z), _hx_jnp, jnp.asarray(R), params)
        np.testing.assert_allclose(np.asarray(ukf.sigma_points(m, P, params)), f.sigmas_f, atol=1e-10)
    np.testing.assert_allclose(np.asarray(res.mean), f.x, rtol=0, atol=1e-8)
    np.testing.assert_allclose(np.asarray(res.cov), f.P, rtol=0, atol=1e-8)


def test_ukf_equals_kf_on_linear_gaussian_model():
    """Independent reference: the textbook KF equations in NumPy."""
    rng = np.random.default_rng(1)
    n, m = 6, 3
    F = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    H = rng.normal(size=(m, n))
    A = rng.normal(size=(n, n))
    P0 = A @ A.T + np.eye(n)
    Q = np.diag(rng.uniform(0.01, 0.1, n))
    R = np.diag(rng.uniform(0.1, 0.5, m))
    x0, z = rng.normal(size=n), rng.normal(size=m)
    xp = F @ x0
    Pp = F @ P0 @ F.T + Q
    S = H @ Pp @ H.T + R
    K = Pp @ H.T @ np.linalg.inv(S)
    x_ref = xp + K @ (z - H @ xp)
    P_ref = (np.eye(n) - K @ H) @ Pp
    with jax.enable_x64(True):
        Fj, Hj = jnp.asarray(F), jnp.asarray(H)
        mp, Pp_u, _ = ukf.predict(jnp.asarray(x0), jnp.asarray(P0), lambda x: Fj @ x, jnp.asarray(Q))
        res = ukf.update(mp, Pp_u, jnp.asarray(z), lambda x: Hj @ x, jnp.asarray(R))
    np.testing.assert_allclose(np.asarray(mp), xp, atol=1e-9)
    np.testing.assert_allclose(np.asarray(Pp_u), Pp, atol=1e-9)
    np.testing.assert_allclose(np.asarray(res.mean), x_ref, atol=1e-9)
    np.testing.assert_allclose(np.asarray(res.cov), P_ref, atol=1e-9)


def test_mask_removes_measurements_instead_of_zeroing():
    with jax.enable_x64(True):
        m = jnp.array([1.0, 2.0])
        P = jnp.eye(2)
        def h(x):
            return jnp.array([x[0], x[1], x[0] + x[1]])

        R = jnp.eye(3) * 0.1
        z = jnp.array([1.5, 2.5, 0.0])  # third entry is garbage (e.g. an invisible feature at 0 px)
        masked = ukf.update(m, P, z, h, R, mask=jnp.array([True, True, False]))
        def h2(x):
            return jnp.array([x[0], x[1]])

        ref = ukf.update(m, P, z[:2], h2, R[:2, :2])
    np.testing.assert_allclose(np.asarray(masked.mean), np.asarray(ref.mean), atol=1e-12)
    np.testing.assert_allclose(np.asarray(masked.cov), np.asarray(ref.cov), atol=1e-12)


def test_cholesky_never_nan_and_exact_on_pd():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(12, 12))
    P = A @ A.T + 1e-3 * np.eye(12)
    with jax.enable_x64(True):
        L = np.asarray(jax.jit(ukf.safe_cholesky)(jnp.asarray(P)))
        np.testing.assert_allclose(L, np.linalg.cholesky(P), atol=1e-10)
        B = rng.normal(size=(12, 3))
        np.testing.assert_allclose(np.asarray(jax.jit(_linalg.cho_solve)(jnp.asarray(L), jnp.asarray(B))), np.linalg.solve(P, B), atol=1e-8)
    chol6 = jax.jit(ukf.safe_cholesky)
    for bad in (np.zeros((6, 6)), -np.eye(6), np.ones((6, 6)), np.diag([1.0, 1e-30, -1e-12, 1.0, 0.0, 2.0])):
        L = np.asarray(chol6(jnp.asarray(bad, jnp.float32)))
        assert np.all(np.isfinite(L))
    # Rank-deficient float32 covariances still give finite sigma points, and
    # L L^T reproduces the matrix up to the tiny lift.
    sig = jax.jit(ukf.sigma_points)
    for rank in (1, 3, 11):
        v = rng.normal(size=(12, rank))
        P_sing = jnp.asarray(v @ v.T, jnp.float32)
        assert np.all(np.isfinite(np.asarray(sig(jnp.zeros(12, jnp.float32), P_sing))))
        L = np.asarray(jax.jit(ukf.safe_cholesky)(P_sing), np.float64)
        np.testing.assert_allclose(L @ L.T, np.asarray(P_sing), atol=2e-4 * np.abs(np.asarray(P_sing)).max())


@pytest.mark.slow
@pytest.mark.parametrize("n", [1, 2, 5, 6, 8, 12])
def test_unrolled_factorizations_equal_the_loops(n):
    """The GPU form of the small factorizations (straight-line columns) is
    the CPU form's algorithm: the same factor and solves (to rounding: they
    sum in another order), the same lifted pivots on singular and
    indefinite matrices, and LAPACK's factor on positive definite ones."""
    rng = np.random.default_rng(n)
    M = rng.normal(size=(n, n))
    P = M @ M.T + 1e-2 * np.eye(n)
    B = rng.normal(size=(n, 3))
    bad = [np.zeros((n, n)), -np.eye(n), np.ones((n, n)), np.diag(np.linspace(1.0, -1e-12, n))]
    out = {}
    with jax.enable_x64(True):
        for form in ("looped", "unrolled"):
            with _linalg.form(form):
                f = jax.jit(lambda A, B: (_linalg.cholesky(A), _linalg.cho_solve(_linalg.cholesky(A), B),
                                          _linalg.solve_lower(_linalg.cholesky(A), B[:, 0])))
                out[form] = [f(jnp.asarray(A), jnp.asarray(B)) for A in [P] + bad]
                out[form + "32"] = jax.jit(jax.vmap(lambda A: _linalg.cholesky(A)))(jnp.asarray(np.stack([P, P + np.eye(n)]), jnp.float32))
    L, X, x = out["unrolled"][0]
    np.testing.assert_allclose(np.asarray(L), np.linalg.cholesky(P), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(X), np.linalg.solve(P, B), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.asarray(x), np.linalg.solve(np.linalg.cholesky(P), B[:, 0]), rtol=1e-10, atol=1e-12)
    for looped, unrolled in zip(out["looped"], out["unrolled"]):
        for a, b in zip(looped, unrolled):
            assert np.all(np.isfinite(np.asarray(b)))
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(out["unrolled32"]), np.asarray(out["looped32"]), rtol=2e-6, atol=2e-6)
    assert out["unrolled32"].dtype == jnp.float32


def test_unrolled_form_runs_the_estimator_and_ik_as_the_loops_do():
    """Every factorization of the frame step in the GPU form (forced on the
    CPU): the cascade (cold start, gate, UKO, KF) over 20 noisy frames and
    the IK's steps give what the CPU form gives, in float64."""
    from jaxvs.robot import RV2AJ, ik_step

    cfg = E.default_estimator_config()
    rng = np.random.default_rng(7)
    poses = np.array([[0.01 * np.sin(0.3 * k), 0.005 * k / 20, 0.25, 0.1, -0.05, 0.02 * k / 20] for k in range(20)])
    pix = np.stack([np.asarray(cam.project(cfg.camera, jnp.asarray(p), cfg.points_obj)[0]) for p in poses])
    pix = pix + 0.5 * rng.normal(size=pix.shape)
    q0 = np.asarray(RV2AJ.home) + rng.normal(scale=0.1, size=(5, 6))
    twists = rng.normal(scale=0.05, size=(5, 5))

    def run(pix, q0, twists):
        s = E.init(cfg, pix[0])
        s, est = jax.lax.scan(lambda s, p: E.step(cfg, s, p), s, pix[1:])
        q_next, qdot, _ = jax.vmap(lambda q, t: ik_step(q, t, 1 / 30))(q0, twists)
        return est.pose, est.cov, est.uko_cov, q_next, qdot

    out = {}
    with jax.enable_x64(True):
        for form in ("looped", "unrolled"):
            with _linalg.form(form):
                out[form] = jax.jit(run)(jnp.asarray(pix), jnp.asarray(q0), jnp.asarray(twists))
    for name, a, b in zip(("pose", "cov", "uko_cov", "q_next", "qdot"), out["looped"], out["unrolled"]):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-8, atol=1e-12, err_msg=name)
    err = np.abs(np.asarray(out["unrolled"][0]) - poses[1:])  # and it tracks the target
    assert err[:, :3].max() < 5e-3 and err[:, 3:].max() < 0.1, err.max(0)


def test_kf_matches_paper_matrices():
    F = np.asarray(kf.ca_transition(DT))
    Fp = F[np.ix_(kf.PAPER_ORDER, kf.PAPER_ORDER)]
    block = np.array([[1, DT, DT**2 / 2], [0, 1, DT], [0, 0, 1]])
    np.testing.assert_allclose(Fp, np.kron(np.eye(6), block), atol=1e-7)
    C = np.asarray(kf.observation_matrix())
    np.testing.assert_array_equal(C[:, kf.PAPER_ORDER], kf.paper_observation_matrix())
    # The paper's printed j = 4i - 3 would select states 1, 5, 9, ..., 21 of 18.
    # With the typo fixed, the paper's C on the paper-ordered state and
    # jaxvs' C on its own order both read the pose and nothing else.
    x = np.arange(1.0, 19.0)  # pose 1..6, velocity 7..12, acceleration 13..18 (jaxvs order)
    np.testing.assert_array_equal(kf.paper_observation_matrix() @ x[kf.PAPER_ORDER], x[:6])
    np.testing.assert_array_equal(C @ x, x[:6])


def test_kf_wraps_angle_innovation():
    with jax.enable_x64(True):
        s = kf.KFState(mean=jnp.zeros(18).at[3].set(np.pi - 0.01), cov=jnp.eye(18) * 0.01)
        z = jnp.zeros(6).at[3].set(-np.pi + 0.01)  # 0.02 rad away across the branch cut
        post, y = kf.kf_update(s, z, jnp.eye(6) * 0.01)
    assert abs(float(y[3]) - 0.02) < 1e-9
    assert abs(abs(float(post.mean[3])) - np.pi) < 0.02


# ---------------------------------------------------------------- UKO vs OpenCV PnP


def _angle_error_deg(euler_a, euler_b):
    Ra = Rotation.from_euler("ZYX", euler_a).as_matrix()
    Rb = Rotation.from_euler("ZYX", euler_b).as_matrix()
    return np.degrees(np.linalg.norm(Rotation.from_matrix(Ra @ np.swapaxes(Rb, -1, -2)).as_rotvec(), axis=-1))


def test_uko_at_least_as_accurate_as_solvepnp():
    c = cam.paper_camera()
    pts = np.asarray(cam.square_target(0.04), dtype=np.float64)  # the paper-like 4 cm square
    rng = np.random.default_rng(0)
    N = 500
    poses = np.concatenate(
        [rng.uniform(-0.05, 0.05, (N, 2)), rng.uniform(0.15, 0.35, (N, 1)), rng.uniform(-np.pi / 6, np.pi / 6, (N, 3))], 1
    )
    keys = jax.random.split(jax.random.key(0), N)
    with jax.enable_x64(True):
        noisy = jax.vmap(lambda p, k: cam.add_pixel_noise(k, cam.project(c, p, pts)[0], 0.5))(jnp.asarray(poses), keys)
        # Cold start (no init_pose): homography guess, then the UKO's while_loop.
        res = jax.jit(jax.vmap(lambda px: E.uko_estimate(c, pts, px, max_iters=30)))(noisy)
    noisy, est = np.asarray(noisy), np.asarray(res.pose)
    K = np.asarray(cam.camera_matrix(c), dtype=np.float64)
    pnp = []
    for i in range(N):
        ok, rvec, tvec = cv2.solvePnP(pts, noisy[i].reshape(-1, 1, 2), K, None, flags=cv2.SOLVEPNP_ITERATIVE)
        assert ok
        pnp.append(np.concatenate([tvec[:, 0], Rotation.from_matrix(cv2.Rodrigues(rvec)[0]).as_euler("ZYX")]))
    pnp = np.array(pnp)
    pos_u = 1000 * np.linalg.norm(est[:, :3] - poses[:, :3], axis=1)
    pos_c = 1000 * np.linalg.norm(pnp[:, :3] - poses[:, :3], axis=1)
    ang_u = _angle_error_deg(est[:, 3:], poses[:, 3:])
    ang_c = _angle_error_deg(pnp[:, 3:], poses[:, 3:])
    table = {
        name: (np.median(v), np.percentile(v, 95))
        for name, v in dict(uko_mm=pos_u, pnp_mm=pos_c, uko_deg=ang_u, pnp_deg=ang_c).items()
    }
    print("median / p95:", {k: tuple(round(float(x), 3) for x in v) for k, v in table.items()})
    # Both are ML estimators: "at least as accurate" within 2 % (statistical tie).
    for a, b in (("uko_mm", "pnp_mm"), ("uko_deg", "pnp_deg")):
        assert table[a][0] <= 1.02 * table[b][0]
        assert table[a][1] <= 1.02 * table[b][1]
    assert np.all(np.isfinite(np.asarray(res.cov)))


def test_uko_fixed_iterations_equal_while_loop_at_convergence():
    c = cam.paper_camera()
    pts = cam.default_target()
    pose = jnp.array([0.02, -0.01, 0.22, 0.3, -0.2, 0.1])
    pix = cam.add_pixel_noise(jax.random.key(3), cam.project(c, pose, pts)[0], 0.5)
    with jax.enable_x64(True):
        pix64 = jnp.asarray(pix, jnp.float64)
        a = jax.jit(lambda p: E.uko_estimate(c, pts, p, tol=1e-10, max_iters=50))(pix64)
        n = int(a.iterations) + 2
        b = jax.jit(lambda p: E.uko_estimate(c, pts, p, tol=None, max_iters=n))(pix64)
    np.testing.assert_allclose(np.asarray(a.pose), np.asarray(b.pose), atol=1e-9)
    assert 1 < int(a.iterations) < 50


@pytest.mark.slow
@pytest.mark.parametrize("params", [ukf.UKFParams(), ukf.UKFParams(alpha=0.7, beta=2.0, kappa=1.0)])
def test_pose_uko_equals_the_12_state_uko(params):
    """The 6-state UKO (13 sigma points) against the 12-state form (25) on
    priors that do not correlate pose and velocity: broad and informed,
    all markers or one hidden, fixed iterations and the while loop (float64)."""
    c = cam.paper_camera()
    pts = cam.default_target()
    rng = np.random.default_rng(4)
    converged = 0

    def jitted(fn, tol, iters):  # one compile per form and mode
        return jax.jit(lambda pix, vis, prior, P: fn(c, pts, pix, prior, P, init=prior, visible=vis, pixel_sigma=1.0,
                                                     max_iters=iters, tol=tol, params=params))

    forms = {(tol, it): (jitted(E.uko_iterate, tol, it), jitted(E.uko_iterate_pose, tol, it)) for tol, it in ((None, 5), (1e-10, 30))}
    with jax.enable_x64(True):
        for trial in range(4):
            pose = np.array([0.03, -0.02, 0.22, 0.2, -0.15, 0.1]) * rng.uniform(-1, 1, 6) + [0, 0, 0.2, 0, 0, 0]
            pix = np.asarray(cam.project(c, jnp.asarray(pose), pts)[0], np.float64) + rng.normal(0, 1.0, (4, 2))
            vis = np.array([True, True, True, trial % 2 == 0])
            prior_pose = pose + rng.normal(0, [0.01, 0.01, 0.01, 0.05, 0.05, 0.05])
            A = rng.normal(size=(6, 6))
            P6 = (A @ A.T) * 1e-4 + np.diag([1e-4] * 3 + [1e-2] * 3) if trial >= 2 else np.asarray(E.broad_prior(dtype=jnp.float64))[:6, :6]
            P12 = np.zeros((12, 12))
            P12[:6, :6], P12[6:, 6:] = P6, np.diag(rng.uniform(0.1, 2.0, 6))
            prior12 = np.concatenate([prior_pose, rng.normal(0, 0.1, 6)])
            for (tol, iters), (f12, f6) in forms.items():
                x12, cov12, it12 = f12(pix, vis, prior12, P12)
                x6, cov6, it6 = f6(pix, vis, prior_pose, P6)
                if tol is not None and int(it12) == iters:
                    # 3 markers and a broad prior: the mirror ambiguity keeps the
                    # iterate wandering, and 30 iterations amplify rounding
                    # (measured 6e-8 apart); compare runs that converged.
                    continue
                converged += tol is not None
                np.testing.assert_allclose(np.asarray(x6), np.asarray(x12[:6]), atol=1e-10)
                np.testing.assert_allclose(np.asarray(cov6), np.asarray(cov12[:6, :6]), rtol=1e-7, atol=1e-14)
                np.testing.assert_allclose(np.asarray(x12[6:]), prior12[6:], atol=1e-12)  # velocity: its prior
                np.testing.assert_allclose(np.asarray(cov12[6:, 6:]), P12[6:, 6:], atol=1e-12)
                assert int(it6) == int(it12)
    assert converged == 3
    with pytest.raises(ValueError, match="prior_cov"):
        E.uko_iterate_pose(c, pts, pix, prior_pose, P12)


def test_uko_bad_input():
    c = cam.paper_camera()
    with pytest.raises(ValueError, match="pixels"):
        E.uko_estimate(c, cam.default_target(), jnp.zeros((3, 2)))
    with pytest.raises(ValueError, match="init_pose"):
        E.uko_estimate(c, cam.default_target(), jnp.ones((4, 2)), init_pose=jnp.zeros(5))
    with pytest.raises(ValueError, match="max_iters"):
        E.uko_estimate(c, cam.default_target(), jnp.ones((4, 2)), max_iters=0)
    with pytest.raises(ValueError, match="jerk_std"):
        E.default_estimator_config(jerk_std=np.array([1.0, -1, 1, 1, 1, 1]))


def _uko_reference(x_prior, P_prior, z, R, K_cam, points, n_iter, params, spread):
    """The UKO's iterated statistical-linearization update written out in
    NumPy, with filterpy's sigma points and OpenCV's projection as h."""
    def h(pose):
        R_co = Rotation.from_euler("ZYX", pose[3:6]).as_matrix()  # R = Rz(roll) Ry(pitch) Rx(yaw)
        px, _ = cv2.projectPoints(points, cv2.Rodrigues(R_co)[0], pose[:3], K_cam, None)
        return px.reshape(-1)

    gen = MerweScaledSigmaPoints(6, alpha=params.alpha, beta=params.beta, kappa=params.kappa + 6)  # the 6-state form
    x_i, P_i = x_prior.copy(), P_prior.copy()
    for _ in range(n_iter):
        P_lin = spread**2 * P_i
        sig = gen.sigma_points(x_i, P_lin)
        Z = np.stack([h(s) for s in sig])
        z_bar = gen.Wm @ Z
        dz, dx = Z - z_bar, sig - x_i
        Pzz, Pxz = (gen.Wc[:, None] * dz).T @ dz, (gen.Wc[:, None] * dx).T @ dz
        H = np.linalg.solve(P_lin, Pxz).T
        omega = Pzz - H @ P_lin @ H.T
        S = H @ P_prior @ H.T + omega + R
        K = P_prior @ H.T @ np.linalg.inv(S)
        x_next = x_prior + K @ (z - z_bar - H @ (x_prior - x_i))
        I_KH = np.eye(6) - K @ H
        P_i = I_KH @ P_prior @ I_KH.T + K @ (omega + R) @ K.T
        x_i = x_next
    return x_i, P_i


@pytest.mark.parametrize("n_iter", [1, 2])
def test_uko_iteration_equals_its_equations_written_out(n_iter):
    """Step-level reference of the UKO: each iteration of uko_iterate_pose
    against the same equations in NumPy (filterpy sigma points, OpenCV
    projection), float64, from a prior near the truth (no step clipping)."""
    from jaxvs.estimation import uko

    cam_model = cam.paper_camera()
    points = np.asarray(cam.default_target(), float)
    truth = np.array([0.02, -0.01, 0.22, 0.1, -0.05, 0.2])
    K_cam = np.asarray(cam.camera_matrix(cam_model), float)
    rng = np.random.default_rng(7)
    with jax.enable_x64(True):
        pix, _ = cam.project(cam_model, jnp.asarray(truth), jnp.asarray(points))
        z = np.asarray(pix).reshape(-1) + 0.5 * rng.normal(size=2 * len(points))
        x_prior = truth + np.array([0.004, -0.003, 0.005, 0.02, -0.03, 0.015])
        P_prior = np.diag([0.006**2] * 3 + [0.03**2] * 3)  # under the first-iteration spread cap
        params = ukf.UKFParams()
        mean, cov, iters = uko.uko_iterate_pose(cam_model, jnp.asarray(points), jnp.asarray(z.reshape(-1, 2)),
                                                jnp.asarray(x_prior), jnp.asarray(P_prior), pixel_sigma=0.5,
                                                max_iters=n_iter, tol=None, params=params, spread=uko.DEFAULT_SPREAD)
    ref_mean, ref_cov = _uko_reference(x_prior, P_prior, z, np.eye(z.size) * 0.25, K_cam, points, n_iter, params,
                                       uko.DEFAULT_SPREAD)
    assert int(iters) == n_iter
    np.testing.assert_allclose(np.asarray(mean), ref_mean, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(cov), ref_cov, rtol=1e-7, atol=1e-16)
    assert np.linalg.norm(ref_mean[:3] - truth[:3]) < np.linalg.norm(x_prior[:3] - truth[:3])  # the update moved toward the truth
