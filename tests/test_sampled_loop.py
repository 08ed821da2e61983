"""The sliding-mode law in the sampled 30 Hz loop on exact or noisy estimates: chattering, limit cycles,
tracking, the stop condition's deadband, the discrete condition that predicts which gains cycle, and
gradients of a closed-loop cost against finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from jaxvs import control as C

T = 1.0 / 30.0
SI = C.SI_SURFACE_SCALE


# ---------------------------------------------------------------- discrete time, 30 Hz


def _sampled_loop(gains, cfg, e0, key, n=150, noise_e=5e-4, noise_v=5e-3, v_target=None, deadband=None):
    """Velocity-commanded error e_{k+1} = e_k + T (u_k + v_t,k), noisy estimates of e and v_t.

    The estimator is "told" the command, so v_t is estimated directly;
    'explicit-relative' sees last frame's relative velocity u_{k-1} + v_t."""
    e0 = jnp.asarray(e0, dtype=jnp.result_type(float))
    if v_target is None:
        t = jnp.arange(n) * T
        v_target = 0.03 * jnp.sin(2 * jnp.pi * 0.3 * t)[:, None] * jnp.array([1, 1, 1, 0.5, 0.5])
    keys = jax.random.split(key, n)

    def step(carry, inp):
        e, u_prev, db = carry
        vt, k = inp
        ke, kv = jax.random.split(k)
        e_hat = e + noise_e * jax.random.normal(ke, (5,), e.dtype)
        v_hat = vt + noise_v * jax.random.normal(kv, (5,), e.dtype)
        out = C.smc_command(gains, cfg, e_hat, v_hat, relative_velocity=u_prev + v_hat)
        u = out.u
        if deadband is not None:
            db, gate = C.deadband_step(db, e_hat, *deadband)
            u = u * gate
        return (e + T * (u + vt), u, db), (e, u)

    (_, _, _), (es, us) = jax.lax.scan(step, (e0, jnp.zeros(5, e0.dtype), C.deadband_init()), (v_target, keys))
    return es, us


E0 = np.array([0.09, 0.065, 0.1, -0.436, 0.0])


def _tv_table():
    table = {}
    for law in ("explicit", "implicit"):
        for sw in ("sign", "sat", "tanh"):
            gains = C.paper_gains("sign" if sw == "sign" else "sat")
            es, us = jax.jit(_sampled_loop, static_argnums=1)(gains, C.SMCConfig(law=law, switch=sw), E0, jax.random.key(0))
            table[(law, sw)] = np.asarray(C.total_variation(us))
    return table


def test_chattering_implicit_is_least_and_explicit_sat_can_exceed_sign():
    table = _tv_table()
    for (law, sw), tv in table.items():
        print(f"TV {law:9s} {sw:5s}", np.round(tv, 3))
    explicit_min = np.min([table[("explicit", s)] for s in ("sign", "sat", "tanh")], axis=0)
    implicit_max = np.max([table[("implicit", s)] for s in ("sign", "sat", "tanh")], axis=0)
    assert np.all(implicit_max < explicit_min / 5)  # measured: 25-40x less
    # In-layer loop gain per sample of the explicit sat law, T beta c lambda / eps:
    g = C.paper_gains("sat")
    loop_gain = T * np.asarray(g.beta) * np.asarray(C.PAPER_SURFACE_SCALE) * np.asarray(g.lambda_) / np.asarray(g.eps)
    np.testing.assert_allclose(loop_gain, [1.5333, 1.5333, 1.5333, 1.1560, 1.1560], rtol=1e-4)
    # Above 1 the sampled sat law overshoots every frame and (with estimate
    # noise) chatters more than sign on the translation axes.
    assert np.all(table[("explicit", "sat")][:3] > table[("explicit", "sign")][:3])


def test_explicit_relative_limit_cycles_while_target_surface_and_implicit_converge():
    n = 150
    key = jax.random.key(1)
    run = jax.jit(_sampled_loop, static_argnums=(1, 4, 5, 6))
    es, us = run(C.paper_gains("sat"), C.SMCConfig(law="explicit-relative", switch="sat"), E0, key, n, 0.0, 0.0)
    es, us = np.asarray(es), np.asarray(us)
    # Period-2 limit cycle at +-beta: the command flips every frame, the error never closes.
    last = us[-30:, 0]
    assert np.all(np.abs(np.abs(last) - 0.23) < 1e-6)
    assert np.all(np.sign(last[1:]) != np.sign(last[:-1]))
    assert abs(es[-1, 0]) > 0.5 * 0.09
    # Regulation (static target, Exp. I-like): the target-motion surface and
    # the implicit law converge. (On a moving target the explicit law's
    # in-layer gain beta c / eps != 1 leaves a tracking lag; the implicit law
    # has none, see test_implicit_tracks_moving_target.)
    static = jnp.zeros((300, 5))
    for law, sw in (("explicit", "sat"), ("explicit", "sign"), ("implicit", "sat")):
        gains = C.paper_gains(sw)
        es, _ = run(gains, C.SMCConfig(law=law, switch=sw), E0, key, 300, 0.0, 0.0, static)
        # Worst error over the last second; the sign law chatters in the band beta T.
        final = np.abs(np.asarray(es)[-30:]).max(axis=0)
        band = float(gains.beta[0]) * T * 1.05 if sw == "sign" else 0.0
        assert np.all(final[:3] < band + 1e-3), (law, sw, final)
        assert np.all(final[3:] < band + np.deg2rad(0.5)), (law, sw, final)


def test_implicit_tracks_moving_target():
    t = jnp.arange(300) * T
    v_target = 0.03 * jnp.sin(2 * jnp.pi * 0.3 * t)[:, None] * jnp.array([1, 1, 1, 0.5, 0.5])
    run = jax.jit(_sampled_loop, static_argnums=(1, 4))
    es, _ = run(C.paper_gains("sat"), C.SMCConfig(), E0, jax.random.key(0), 300, 0.0, 0.0, v_target)
    lag_implicit = np.abs(np.asarray(es)[-30:]).max(axis=0)
    es, _ = run(C.paper_gains("sat"), C.SMCConfig(law="explicit"), E0, jax.random.key(0), 300, 0.0, 0.0, v_target)
    lag_explicit = np.abs(np.asarray(es)[-30:]).max(axis=0)
    print("moving-target lag implicit / explicit [m|rad]:", np.round(lag_implicit, 4), np.round(lag_explicit, 4))
    assert np.all(lag_implicit[:3] < 1e-3) and np.all(lag_implicit[:3] < 0.1 * lag_explicit[:3])


def test_deadband_reduces_chattering_and_bounds_final_error():
    g = C.paper_gains("sign")
    cfg = C.SMCConfig(law="explicit", switch="sign")
    enter = jnp.array([0.003, 0.003, 0.003, np.deg2rad(1.0), np.deg2rad(1.0)])
    v0 = jnp.zeros((150, 5))
    run = jax.jit(_sampled_loop, static_argnums=(1, 4))
    es, us = run(g, cfg, E0, jax.random.key(2), 150, 5e-4, 5e-3, v0, None)
    es_db, us_db = run(g, cfg, E0, jax.random.key(2), 150, 5e-4, 5e-3, v0, (enter, 2 * enter))
    tv, tv_db = np.asarray(C.total_variation(us)), np.asarray(C.total_variation(us_db))
    print("deadband TV without/with:", np.round(tv, 3), np.round(tv_db, 3))
    print("final |e| without/with:", np.round(np.abs(np.asarray(es)[-1]), 4), np.round(np.abs(np.asarray(es_db)[-1]), 4))
    assert np.all(tv_db < 0.2 * tv)
    assert np.all(np.abs(np.asarray(es_db)[-1]) <= 2 * np.asarray(enter) + 3e-3)


def test_deadband_hysteresis_does_not_toggle_on_noise():
    rng = np.random.default_rng(0)
    e = np.linspace(0.01, 0.0015, 10)  # approach from 10 mm
    e = np.concatenate([e, 0.0015 + 0.0004 * rng.standard_normal(200)])  # then noise about 1.5 mm
    assert e[10:].max() < 0.004 < e[0] and (e[10:] > 0.002).any()  # noise crosses 'enter' often
    state = C.deadband_init(1)
    gates = []
    for x in e:
        state, gate = C.deadband_step(state, jnp.array([x]), 0.002, 0.004)
        gates.append(float(gate[0]))
    gates = np.array(gates)
    assert np.sum(np.abs(np.diff(gates))) == 1.0  # enters once, never leaves
    g = C.smooth_deadband(jnp.array([0.0, 0.002, 0.02]), 0.002)
    assert float(g[0]) < 0.02 and float(g[1]) == pytest.approx(0.5) and float(g[2]) > 0.99


def test_chattering_metrics_on_known_signal():
    u = jnp.array([[1.0], [-1.0], [1.0], [-1.0], [0.0], [0.0], [1.0]])
    np.testing.assert_allclose(C.total_variation(u), [8.0])  # 2 + 2 + 2 + 1 + 0 + 1
    np.testing.assert_allclose(C.mean_abs_rate(u, 0.5), [8.0 / 6 / 0.5])
    # Sign changes: + - + - (hold) + -> 4 changes over 3 s.
    np.testing.assert_allclose(C.sign_change_frequency(u, 0.5), [4 / 3.0])


# ---------------------------------------------------------------- gradients


def _cost(raw, cfg, phi, e0, v_target):
    gains = C.Gains.from_raw(raw, phi=phi)
    es, us = _sampled_loop(gains, cfg, e0, jax.random.key(5), v_target.shape[0], 5e-4, 5e-3, v_target)
    scale = jnp.asarray(C.PAPER_SURFACE_SCALE)
    return jnp.mean(jnp.sum((scale * es) ** 2, -1)) + 10.0 * jnp.mean(jnp.sum(us**2, -1))


@pytest.mark.parametrize(
    "cfg",
    [
        C.SMCConfig(law="implicit", switch="sat", velocity_limit=(0.05, 1.0, 1.0, 1.0, 1.0)),
        C.SMCConfig(law="explicit", switch="sat"),
        C.SMCConfig(law="implicit", switch="tanh"),
    ],
    ids=["implicit-sat-vlimit", "explicit-sat", "implicit-tanh"],
)
def test_closed_loop_cost_gradient_matches_finite_differences(cfg):
    with jax.enable_x64(True):
        raw = C.Gains.create(lambda_=[1.0, 1.5, 0.8, 1.2, 1.0], beta0=0.13, eps=[0.5, 0.6, 0.4, 0.38, 0.3], phi=0.1).to_raw()
        t = jnp.arange(60) * T
        v_target = 0.02 * jnp.sin(2 * jnp.pi * 0.5 * t)[:, None] * jnp.ones(5)
        f = jax.jit(lambda r: _cost(r, cfg, 0.1, E0, v_target))
        grad = jax.grad(lambda r: _cost(r, cfg, 0.1, E0, v_target))(raw)
        flat, unravel = ravel_pytree(raw)
        gflat, _ = ravel_pytree(grad)
        assert np.all(np.isfinite(np.asarray(gflat)))
        h = 1e-6
        fd = np.array([(float(f(unravel(flat + h * e))) - float(f(unravel(flat - h * e)))) / (2 * h) for e in np.eye(flat.size)])
    np.testing.assert_allclose(np.asarray(gflat), fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())



def _static_sampled_loop(gains, law, switch, e0, n=300):
    """The 30 Hz loop on a static target with exact estimates: e_{k+1} = e_k + T u_k."""
    es, _ = _sampled_loop(gains, C.SMCConfig(law=law, switch=switch), e0, jax.random.key(0), n, 0.0, 0.0, jnp.zeros((n, 5)))
    return np.asarray(es)


@pytest.mark.parametrize("law", ["explicit", "implicit"])
def test_discrete_condition_predicts_which_gain_sets_cycle_at_30_hz(law):
    """The sampled-data condition rho = T beta c lambda / eps < 2 (explicit
    sat) decides between convergence and a +-beta period-2 cycle; the
    implicit law converges for any beta, eps (rho < T lambda)."""
    dt = 1.0 / 30.0
    with jax.enable_x64(True):
        e0 = np.array([0.02, -0.02, 0.01, 0.05, -0.05])
        for eps in (2.0, 0.5, 0.3, 0.1):  # rho (explicit) on x: 0.38, 1.53, 2.56, 7.67
            g = C.Gains.create(lambda_=1.0, beta0=0.13, eps=eps, phi=0.1)
            margin = np.asarray(C.discrete_margin(g, dt, law))
            es = _static_sampled_loop(g, law, "sat", e0)
            tail = np.abs(es[-60:]).max(axis=0)
            converged = tail < 1e-2 * np.abs(e0)
            # a cycle: the command alternates at +-beta, the error by T beta around 0
            cycling = (tail > 0.2 * dt * np.asarray(g.beta)) & (tail < dt * np.asarray(g.beta))
            assert np.all(converged == (margin > 0)), (law, eps, margin, tail)
            assert np.all(cycling == (margin < 0)), (law, eps, margin, tail)
    rho = np.asarray(C.discrete_loop_gain(C.paper_gains("sat"), dt, "explicit"))
    np.testing.assert_allclose(rho[0], dt * 0.23 * 100 / 0.5)  # README: 1.53 on x with Table-1 eps


def test_sign_law_ends_in_the_discrete_chatter_band():
    dt = 1.0 / 30.0
    with jax.enable_x64(True):
        g = C.paper_gains("sign")
        es = _static_sampled_loop(g, "explicit", "sign", np.array([0.05, -0.03, 0.02, 0.3, -0.2]))
        band = np.asarray(C.discrete_chatter_band(g, dt))
    tail = np.abs(es[-60:]).max(axis=0)
    assert np.all(tail <= 2 * band + 1e-12) and np.all(tail > 0.1 * band)
