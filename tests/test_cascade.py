"""The UKO -> KF cascade over whole runs: convergence, float32 covariance
consistency over 10,000 steps, hidden features, gradients against finite
differences and where the cold-start guess has none."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvs import camera as cam
from jaxvs import estimation as E

DT = 1.0 / 30.0


def _trajectory(n, dtype=np.float32):
    t = np.arange(n) * DT
    w = np.array([1.0, 0.7, 0.5, 0.8, 0.6, 0.4])
    amp = np.array([0.03, 0.02, 0.03, 0.2, 0.15, 0.05])
    off = np.array([0.0, 0.0, 0.25, 0.0, 0.0, 0.0])
    pose = off + amp * np.sin(w * t[:, None])
    vel = amp * w * np.cos(w * t[:, None])
    acc = -amp * w**2 * np.sin(w * t[:, None])
    return pose.astype(dtype), vel.astype(dtype), acc.astype(dtype)


def _run_cascade(cfg, pose, key, sigma, hide=None):
    n = pose.shape[0]
    keys = jax.random.split(key, n)
    pix, vis = jax.vmap(lambda p: cam.project(cfg.camera, p, cfg.points_obj))(jnp.asarray(pose))
    pix = jax.vmap(lambda px, k: cam.add_pixel_noise(k, px, sigma))(pix, keys)
    if hide is not None:
        vis = vis & ~jnp.asarray(hide)
        pix = jnp.where(vis[..., None], pix, jnp.nan)  # hidden markers have no pixels at all
    s0 = E.init(cfg, pix[0], vis[0])

    def body(s, inp):
        s, est = E.step(cfg, s, *inp)
        return s, est

    _, ests = jax.lax.scan(body, s0, (pix[1:], vis[1:]))
    return ests


def test_cascade_velocity_and_acceleration_converge():
    cfg = E.default_estimator_config()
    pose, vel, acc = _trajectory(240)
    run = jax.jit(_run_cascade, static_argnums=3)
    # Noise-free pixels: the filter itself must converge (no bias or lag beyond the bound).
    ests = run(cfg, pose, jax.random.key(0), 0.0)
    sl = slice(90, None)  # after 3 s
    vel_err = np.abs(np.asarray(ests.velocity)[sl] - vel[1:][sl]).max(0)
    acc_err = np.abs(np.asarray(ests.acceleration)[sl] - acc[1:][sl]).max(0)
    vel_scale = np.abs(vel).max(0)
    acc_scale = np.abs(acc).max(0)
    print("noise-free max vel err / scale:", np.round(vel_err / vel_scale, 3), "acc:", np.round(acc_err / acc_scale, 3))
    # Measured (noise-free, deterministic): velocity <= 1.4 % of its scale,
    # acceleration 5-7 % on x, y, z and 10 / 16 / 25 % on roll / pitch / yaw
    # (a constant-acceleration model lagging sinusoidal motion); bounds 1.4-1.7x that.
    assert np.all(vel_err <= 0.02 * vel_scale + 1e-4)
    assert np.all(acc_err <= np.array([0.12, 0.12, 0.12, 0.15, 0.25, 0.35]) * acc_scale + 1e-3)
    # With 0.5 px noise (the estimator's assumed default): bounded velocity error on the translations.
    ests = run(cfg, pose, jax.random.key(1), 0.5)
    vel_rms = np.sqrt(np.mean((np.asarray(ests.velocity)[sl] - vel[1:][sl]) ** 2, 0))
    pose_rms = np.sqrt(np.mean((np.asarray(ests.pose)[sl] - pose[1:][sl]) ** 2, 0))
    uko_rms = np.sqrt(np.mean((np.asarray(ests.uko_pose)[sl] - pose[1:][sl]) ** 2, 0))
    print("0.5 px: pose rms", pose_rms, "uko rms", uko_rms, "vel rms", vel_rms)
    assert np.all(vel_rms[:2] < 5e-3) and vel_rms[2] < 1.5e-2  # m/s; depth is the noisiest
    assert np.all(pose_rms <= uko_rms)  # the KF smooths the single-frame poses


def test_cascade_covariance_stays_psd_float32_10000_steps():
    cfg = E.default_estimator_config()
    n = 10_000
    t = np.arange(n) * DT
    pose = (np.array([0, 0, 0.22, 0, 0, 0]) + np.array([0.03, 0.02, 0.02, 0.3, 0.2, 0.1]) * np.sin(0.3 * t[:, None])).astype(np.float32)

    def run(key):
        ests = _run_cascade(cfg, pose, key, 0.5)
        cov = ests.cov
        min_eig = jnp.min(jax.vmap(lambda P: jnp.linalg.eigvalsh(P)[0] / jnp.max(jnp.diagonal(P)))(cov[::50]))
        return min_eig, ests.pose, cov[:, :6, :6], jnp.all(jnp.isfinite(ests.pose)), jnp.all(ests.measured)

    min_eig, est_pose, pose_cov, finite, measured = jax.jit(run)(jax.random.key(0))
    assert float(min_eig) > -1e-6  # positive semidefinite to float32 rounding, relative to its largest variance
    assert bool(finite) and bool(measured)
    # Consistent over the whole run, not only PSD: the pose errors are as
    # large as the filter's covariance says (NEES; chi-square with 6 dof: mean
    # 6, slightly below with the R floor; 4.7 measured), also in the last 1000
    # frames (no drift). In NumPy on the host (a batched LAPACK solve inside
    # XLA can deadlock on CPU, jaxvs._linalg).
    err = np.asarray(est_pose, np.float64) - pose[1:]
    nees = np.einsum("ni,ni->n", err, np.linalg.solve(np.asarray(pose_cov, np.float64), err[..., None])[..., 0])
    assert 3.0 < nees.mean() < 9.0 and 3.0 < nees[-1000:].mean() < 9.0, (nees.mean(), nees[-1000:].mean())
    assert np.percentile(nees, 99) < 22.5  # chi-square(6)'s 0.999 quantile


def test_cascade_survives_hidden_features():
    cfg = E.default_estimator_config()
    pose, _, _ = _trajectory(120)
    hide = np.zeros((120, 4), bool)
    hide[30:60, 1] = True  # one marker hidden for 30 frames
    hide[70:100, 2:] = True  # two markers hidden for 30 frames: 2 visible < 3 -> predict only
    ests = jax.jit(_run_cascade, static_argnums=3)(cfg, pose, jax.random.key(0), 0.5, hide)
    assert np.all(np.isfinite(np.asarray(ests.pose))) and np.all(np.isfinite(np.asarray(ests.cov)))
    measured = np.asarray(ests.measured)
    assert measured[30:59].all()  # 3 of 4 still measure
    assert not measured[70:99].any()  # predict only
    assert measured[101:].all()
    err = np.abs(np.asarray(ests.pose) - pose[1:])
    assert err[105:, :3].max() < 0.005  # recovers within 5 mm once the markers return


@pytest.mark.slow
def test_cascade_gradient_wrt_noise_parameters_matches_finite_differences():
    """d(final pose error)/d(pixel_sigma, jerk_std, r_floor_std), float64, 15 frames."""
    with jax.enable_x64(True):
        cfg = E.default_estimator_config(points_obj=np.asarray(cam.default_target(), np.float64), init_iters=8)
        pose, _, _ = _trajectory(15, np.float64)
        pix, vis = jax.vmap(lambda p: cam.project(cfg.camera, p, cfg.points_obj))(jnp.asarray(pose))
        pix = pix + 0.5 * jax.random.normal(jax.random.key(0), pix.shape, jnp.float64)
        jerk0, floor0 = jnp.asarray(cfg.jerk_std, jnp.float64), jnp.asarray(cfg.r_floor_std, jnp.float64) * 5

        def loss(theta):
            c = E.default_estimator_config(
                points_obj=cfg.points_obj, init_iters=8, pixel_sigma=theta[0],
                jerk_std=jerk0.at[0].set(theta[1]).at[3].set(theta[2]),
                r_floor_std=floor0.at[2].set(theta[3]).at[4].set(theta[4]),
            )
            s = E.init(c, pix[0], vis[0])
            s, _ = jax.lax.scan(lambda s, inp: E.step(c, s, *inp), s, (pix[1:], vis[1:]))
            d = s.kf.mean[:6] - pose[-1]
            return jnp.sum(d[:3] ** 2) * 1e4 + jnp.sum(d[3:] ** 2)

        theta = jnp.array([0.5, jerk0[0], jerk0[3], floor0[2], floor0[4]])
        g = np.asarray(jax.jit(jax.grad(loss))(theta))
        f = jax.jit(loss)
        # Central differences with a relative step of 1e-4: smaller steps hit
        # the ~1e-13 round-off of the iterated filter (measured: the estimate
        # is stable from 1e-4 to 1e-5 and drifts below 1e-6).
        h = 1e-4 * np.abs(np.asarray(theta))
        fd = np.array([(float(f(theta.at[i].add(h[i]))) - float(f(theta.at[i].add(-h[i])))) / (2 * h[i]) for i in range(theta.size)])
    print("grad", g, "fd", fd)
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, fd, rtol=2e-3, atol=1e-6 * np.abs(fd).max())


@pytest.mark.slow
def test_exact_gradient_is_finite_where_the_cold_start_guess_has_none():
    """The frame gate's cold-start guess is computed every frame (used only
    after a refused one). At this view its homography has no finite
    derivative; the cascade's pose must still differentiate finitely in the
    pixels (the guess is a starting point, not differentiated), as the exact
    tuning gradient needs (it was NaN on 6 of 12 default training runs)."""
    from jaxvs.estimation.uko import initial_guess

    with jax.enable_x64(True):
        cfg = E.default_estimator_config()
        pose = jnp.asarray([-0.09035827, -0.0412576, 0.14670781, 0.41305464, -0.46743794, -0.43213198])
        pix, vis = cam.project(cfg.camera, pose, cfg.points_obj)
        guess_jac = jax.jit(jax.jacrev(lambda p: initial_guess(cfg.camera, cfg.points_obj, p, vis, planar=True)))(pix)
        assert not np.all(np.isfinite(np.asarray(guess_jac)))  # the view that exposes it
        s0 = E.init(cfg, pix, vis, init_pose=pose)
        grad = jax.jit(jax.grad(lambda p: jnp.sum(E.step(cfg, s0, p, vis)[1].pose)))(pix)
        assert np.all(np.isfinite(np.asarray(grad)))
