"""float32 numerics of the loop: batch invariance, float32 == float64 on the same noise, dtype-free draws."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvs import _linalg, _random
from jaxvs import control as C
from jaxvs import sim
from jaxvs.sim import scenarios as S
from jaxvs.sim.mismatch import TEST_MISMATCH


def _exp1(x64: bool, batch: bool):
    with jax.enable_x64(x64):
        cfg, traj, gains, key = sim.default_sim_config(), S.exp1(), C.paper_gains("sat"), jax.random.key(0)
        if batch:
            stacked = jax.tree_util.tree_map(lambda x: jnp.stack([jnp.asarray(x)] * 2), gains)
            tr = jax.jit(jax.vmap(lambda g: sim.rollout(g, cfg, traj, key)))(stacked)
            return np.asarray(tr.est_pose, np.float64), np.asarray(tr.u, np.float64)
        tr = jax.jit(lambda: sim.rollout(gains, cfg, traj, key))()
        return np.asarray(tr.est_pose, np.float64)[None], np.asarray(tr.u, np.float64)[None]


@pytest.fixture(scope="module")
def exp1_runs():
    return {"single32": _exp1(False, False), "batch32": _exp1(False, True), "single64": _exp1(True, False)}


def _max_diff(a, b):
    d = np.abs(a - b)
    return d[..., :3].max(), d[..., 3:].max()


@pytest.mark.slow
def test_batch_equals_single_runs_in_float32(exp1_runs):
    """A vmapped batch of two identical gain sets is the single run to 1e-6 m /
    1e-5 rad in est_pose at every frame of Exp. I (before the information-form
    UKO: 5e-5 m / 6e-4 rad, from frame 0 on)."""
    single, _ = exp1_runs["single32"]
    batch, _ = exp1_runs["batch32"]
    assert single.shape[1] == 150
    for run in batch:
        dm, dr = _max_diff(run, single[0])
        print(f"batch vs single: {dm:.1e} m, {dr:.1e} rad")
        assert dm <= 1e-6 and dr <= 1e-5


@pytest.mark.slow
def test_rollout_batch_is_the_vmapped_rollout(exp1_runs):
    """sim.closed_loop.rollout_batch (one scan of the vmapped frame step,
    faults per run) gives each run's rollout: in float64 two copies of the
    Exp. I run equal the single run to 1e-9 (the two programs round
    differently, by ~1e-16 relative per operation; the loop amplifies that
    by about 1e2 over 150 frames, as float32's 1e-7 becomes 1e-5)."""
    p64, u64 = exp1_runs["single64"]
    with jax.enable_x64(True):
        cfg, traj, gains, key = sim.default_sim_config(), S.exp1(), C.paper_gains("sat"), jax.random.key(0)
        two = jax.tree_util.tree_map(lambda x: jnp.stack([jnp.asarray(x)] * 2), traj)
        faults = jax.tree_util.tree_map(lambda x: jnp.stack([jnp.asarray(x)] * 2), sim.Faults())
        tr = jax.jit(lambda t, k, f: sim.closed_loop.rollout_batch(gains, cfg, t, k, f))(two, jnp.stack([key, key]), faults)
        pose, u = np.asarray(tr.est_pose, np.float64), np.asarray(tr.u, np.float64)
    assert pose.shape == (2, 150, 6)
    np.testing.assert_allclose(pose, np.broadcast_to(p64, pose.shape), rtol=0, atol=1e-9)
    np.testing.assert_allclose(u, np.broadcast_to(u64, u.shape), rtol=0, atol=1e-9)


@pytest.mark.slow
def test_float32_is_float64_on_the_same_noise(exp1_runs):
    """float32 and float64 runs of Exp. I (the same draws: the simulator draws
    in float32 in both) agree to 1e-5 m / 1e-4 rad at every frame. (It
    replaces a noise-free comparison to 1e-3 of the errors: with noise the
    float64 draws used to be other numbers.)"""
    (p32, u32), (p64, u64) = exp1_runs["single32"], exp1_runs["single64"]
    dm, dr = _max_diff(p32, p64)
    print(f"float32 vs float64: {dm:.1e} m, {dr:.1e} rad; u {np.abs(u32 - u64).max():.1e}")
    assert dm <= 1e-5 and dr <= 1e-4
    assert np.abs(u32 - u64).max() <= 1e-3 * np.abs(u64).max()


def test_draws_are_the_same_in_every_dtype():
    """Noise, outliers, drops, scenarios and the mismatch set draw the same
    numbers under jax_enable_x64 as in float32 (cast, not redrawn)."""
    key = jax.random.key(7)
    out = {}
    for x64 in (False, True):
        with jax.enable_x64(x64):
            faults, speed = TEST_MISMATCH.sample(key, 16)
            trajs = S.random_smooth_batch(jax.random.split(key, 2), 30)
            out[x64] = (np.asarray(_random.normal(key, (64,)), np.float64), np.asarray(_random.uniform(key, (64,), None, -2.0, 3.0), np.float64),
                        np.asarray(faults.latency), np.asarray(faults.focal_error, np.float64), np.asarray(speed, np.float64),
                        np.asarray(trajs.world_poses, np.float64), np.asarray(S.hand_tremor(key, 30), np.float64))
        assert out[x64][0].dtype == np.float64
    for a, b in zip(out[False], out[True]):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    assert out[True][1].min() >= -2.0 and out[True][1].max() < 3.0


@pytest.mark.parametrize("form", ["looped", "unrolled"])
def test_lstsq_matches_numpy_on_an_ill_conditioned_system(form):
    """Householder QR (both forms) against NumPy's SVD least squares, on a
    float32 system of condition 1e3 (normal equations would square it to
    1e6, where float32 keeps ~1 digit): float32 keeps ~1e-4 relative."""
    rng = np.random.default_rng(0)
    U, _ = np.linalg.qr(rng.standard_normal((10, 10)))
    V, _ = np.linalg.qr(rng.standard_normal((8, 8)))
    A = U[:, :8] @ np.diag(np.logspace(0, -3, 8)) @ V.T
    b = rng.standard_normal(10)
    ref = np.linalg.lstsq(A, b, rcond=None)[0]
    with _linalg.form(form):
        x = np.asarray(jax.jit(_linalg.lstsq)(jnp.asarray(A, jnp.float32), jnp.asarray(b, jnp.float32)), np.float64)
    assert np.linalg.norm(x - ref) / np.linalg.norm(ref) < 1e-3
    with jax.enable_x64(True), _linalg.form(form):
        x64 = np.asarray(_linalg.lstsq(jnp.asarray(A), jnp.asarray(b)))
    np.testing.assert_allclose(x64, ref, rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="lstsq needs A"):
        _linalg.lstsq(jnp.ones((3, 4)), jnp.ones(3))


def test_pivot_floor_is_per_state():
    """A covariance whose states differ by 1e10 in scale (m^2 next to (m/s^2)^2)
    factors exactly: each pivot's floor is relative to its own diagonal (a
    floor from the mean diagonal would lift the small state's pivot)."""
    P = np.diag([1e-9, 4e-8, 10.0, 2.0])
    P[0, 1] = P[1, 0] = 0.5 * np.sqrt(1e-9 * 4e-8)
    L = np.asarray(_linalg.cholesky(jnp.asarray(P, jnp.float32)), np.float64)
    np.testing.assert_allclose(L, np.linalg.cholesky(P), rtol=1e-5)
    floors = np.asarray(_linalg.pivot_floor(jnp.asarray(P, jnp.float32)))
    np.testing.assert_allclose(floors, _linalg.RELATIVE_PIVOT_FLOOR["float32"] * np.diag(P), rtol=1e-6)
