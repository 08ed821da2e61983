"""Sliding-mode control: gains, Lyapunov properties, discrete-time behaviour, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from jax.flatten_util import ravel_pytree
from hypothesis import strategies as st

from jaxvs import control as C

T = 1.0 / 30.0
SI = C.SI_SURFACE_SCALE


# ---------------------------------------------------------------- gains


def test_paper_gains_table1():
    sat, sign = C.paper_gains("sat"), C.paper_gains("sign")
    np.testing.assert_array_equal(sat.beta0, 0.13)
    np.testing.assert_array_equal(sat.phi, 0.1)
    np.testing.assert_array_equal(sat.lambda_, 1.0)
    np.testing.assert_array_equal(sat.eps, [0.5, 0.5, 0.5, 0.38, 0.38])
    np.testing.assert_allclose(sat.beta, 0.23, rtol=1e-15)
    np.testing.assert_allclose(sign.beta, 0.15, rtol=1e-15)
    with pytest.raises(ValueError, match="switch"):
        C.paper_gains("tanhh")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(lambda_=1.0, beta0=0.1, eps=0.5, phi=0.1, beta=0.15), "beta >= phi \\+ beta0"),
        (dict(lambda_=-1.0, beta0=0.1, eps=0.5, phi=0.1), "lambda_"),
        (dict(lambda_=1.0, beta0=0.1, eps=0.0, phi=0.1), "eps"),
        (dict(lambda_=1.0, beta0=-0.1, eps=0.5, phi=0.1), "beta0"),
        (dict(lambda_=1.0, beta0=0.1, eps=0.5, phi=np.nan), "phi"),
        (dict(lambda_=np.ones(4), beta0=0.1, eps=0.5, phi=0.1), "lambda_"),
    ],
)
def test_invalid_gains_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        C.Gains.create(**kwargs)


def test_beta_sets_margin():
    g = C.Gains.create(lambda_=1.0, beta0=0.1, eps=0.5, phi=0.1, beta=0.3)
    np.testing.assert_allclose(g.margin, 0.1)
    np.testing.assert_allclose(g.beta, 0.3)


raw_arrays = st.lists(st.floats(-30.0, 30.0, allow_nan=False), min_size=5, max_size=5)


@given(raw_arrays, raw_arrays, raw_arrays, st.floats(0.0, 2.0), st.floats(0.0, 1.0))
def test_any_raw_gives_valid_gains(raw_l, raw_b, raw_e, phi, margin):
    with jax.enable_x64(True):
        raw = C.RawGains(jnp.asarray(raw_l), jnp.asarray(raw_b), jnp.asarray(raw_e))
        g = C.Gains.from_raw(raw, phi=phi, margin=margin)
        beta, phi_a, beta0 = (np.asarray(x) for x in (g.beta, g.phi, g.beta0))
    assert np.all(beta >= phi_a + beta0)  # exact, no tolerance
    assert np.all(beta0 >= C.BETA0_MIN)
    assert np.all(np.asarray(g.lambda_) >= 0) and np.all(np.asarray(g.eps) >= 0)


@given(
    st.lists(st.floats(0.01, 20.0), min_size=5, max_size=5),
    st.lists(st.floats(0.002, 5.0), min_size=5, max_size=5),
    st.lists(st.floats(1e-3, 10.0), min_size=5, max_size=5),
)
def test_physical_raw_physical_round_trip(lam, beta0, eps):
    with jax.enable_x64(True):
        g = C.Gains.create(lambda_=lam, beta0=beta0, eps=eps, phi=0.1, margin=0.02)
        back = C.Gains.from_raw(g.to_raw(), phi=g.phi, margin=g.margin)
        for name in ("lambda_", "beta0", "eps", "phi", "margin"):
            np.testing.assert_allclose(np.asarray(getattr(back, name)), np.asarray(getattr(g, name)), rtol=1e-12)


def test_gains_are_pytrees_under_jit_and_grad():
    """Gains are data under jit (another value, the same program) and their
    derived beta = phi + beta0 + margin differentiates as that sum."""
    g = C.paper_gains("sat")
    f = jax.jit(lambda gg: gg.beta * 2.0)
    np.testing.assert_allclose(np.asarray(f(g)), 0.46, rtol=1e-6)
    other = C.Gains.create(lambda_=2.0, beta0=[0.1, 0.2, 0.3, 0.4, 0.5], eps=0.5, phi=0.05)
    np.testing.assert_allclose(np.asarray(f(other)), 2 * (0.05 + np.array([0.1, 0.2, 0.3, 0.4, 0.5])), rtol=1e-6)
    assert f._cache_size() == 1
    d = jax.grad(lambda gg: jnp.sum(gg.beta * jnp.arange(1.0, 6.0)))(g)
    for name in ("beta0", "phi", "margin"):
        np.testing.assert_allclose(np.asarray(getattr(d, name)), np.arange(1.0, 6.0), err_msg=name)
    np.testing.assert_allclose(np.asarray(d.lambda_), 0.0)
    leaves, tree = jax.tree_util.tree_flatten(g)
    back = jax.tree_util.tree_unflatten(tree, leaves)
    np.testing.assert_array_equal(np.asarray(back.beta), np.asarray(g.beta))


# ---------------------------------------------------------------- surface, switches


def test_surface_and_switches():
    S = C.sliding_surface(jnp.full(5, 0.09), jnp.zeros(5), 1.0)
    np.testing.assert_allclose(np.asarray(S)[:3], 9.0, rtol=1e-6)  # 9 cm error -> 9 cm/s
    np.testing.assert_allclose(np.asarray(S)[3:], 0.09 * 180 / np.pi, rtol=1e-6)
    x = jnp.array([-3.0, -0.5, 0.0, 0.5, 3.0])
    np.testing.assert_allclose(C.switch("sign", x), [-1, -1, 0, 1, 1])
    np.testing.assert_allclose(C.switch("sat", x), [-1, -0.5, 0, 0.5, 1])
    np.testing.assert_allclose(C.switch("tanh", x), np.tanh(np.asarray(x)), rtol=1e-6)
    np.testing.assert_allclose(C.switch("rational", x), np.asarray(x) / (np.abs(np.asarray(x)) + 1), rtol=1e-6)
    with pytest.raises(ValueError, match="switch"):
        C.switch("relay", x)
    with pytest.raises(ValueError, match="law"):
        C.SMCConfig(law="pid")
    with pytest.raises(ValueError, match="velocity_limit"):
        C.SMCConfig(velocity_limit=-1.0)


@pytest.mark.parametrize("switch_name", ["sat", "sign", "tanh", "rational"])
def test_implicit_law_solves_its_equation(switch_name):
    with jax.enable_x64(True):
        rng = np.random.default_rng(0)
        a = jnp.asarray(rng.uniform(-0.5, 0.5, (200, 5)))
        g = C.paper_gains("sat")
        c = jnp.asarray(C.PAPER_SURFACE_SCALE)
        u = C.implicit_law(a, g.beta, g.eps, c, switch_name)
        S = c * (u + a)
        if switch_name == "sign":
            # u = -beta sign(S) where S != 0, |u| <= beta where S = 0 (set-valued).
            ok = np.where(np.abs(np.asarray(S)) > 1e-12, np.isclose(np.asarray(u), -np.asarray(g.beta) * np.sign(np.asarray(S))), np.abs(np.asarray(u)) <= np.asarray(g.beta) + 1e-12)
            assert np.all(ok)
        else:
            np.testing.assert_allclose(np.asarray(u), np.asarray(-g.beta * C.switch(switch_name, S / g.eps)), atol=1e-10)


def test_velocity_limit_is_recorded():
    cfg = C.SMCConfig(law="explicit", switch="sign", velocity_limit=(0.1, 0.1, 0.1, 1.0, 1.0))
    out = C.smc_command(C.paper_gains("sign"), cfg, jnp.full(5, 0.05), jnp.zeros(5))
    np.testing.assert_allclose(np.asarray(out.u), [-0.1, -0.1, -0.1, -0.15, -0.15], rtol=1e-6)
    assert np.asarray(out.limited).tolist() == [True, True, True, False, False]


# ---------------------------------------------------------------- Lyapunov, continuous time


def _disturbance(params, t, lam, phi):
    """A random smooth signal with |d / lambda| <= phi."""
    amps, freqs, phases = params
    amps = amps / jnp.maximum(jnp.sum(jnp.abs(amps)), 1e-12)
    return lam * phi * jnp.sum(amps * jnp.sin(2 * jnp.pi * freqs * t + phases))


def _integrate_sliding(gains, switch_name, S0, d_params, dt=1e-3, n=3000):
    """Integrate S-dot = d + lambda u (SI surface) with law 1, exact per-sample V-dot."""
    lam = gains.lambda_[0]
    phi = gains.phi[0]

    def step(S, k):
        t = k * dt
        u = C.law1(S, gains.beta[0], gains.eps[0], switch_name)
        d = _disturbance(d_params, t, lam, phi)
        S_dot = d + lam * u
        return S + dt * S_dot, (S, C.lyapunov_dot(S, S_dot))

    _, (S, Vdot) = jax.lax.scan(step, S0, jnp.arange(n))
    return S, Vdot


disturbance_params = st.tuples(
    st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    st.lists(st.floats(0.1, 5.0), min_size=3, max_size=3),
    st.lists(st.floats(0, 6.3), min_size=3, max_size=3),
)


@given(disturbance_params, st.floats(-3.0, 3.0).filter(lambda s: abs(s) > 0.2))
def test_sign_law_lyapunov_decrease_and_reaching_time(d_params, S0):
    with jax.enable_x64(True):
        g = C.Gains.create(lambda_=2.0, beta0=0.3, eps=0.1, phi=0.5)
        params = tuple(jnp.asarray(p) for p in d_params)
        # Horizon 6 s > the largest reaching-time bound here, 3 / (2 * 0.3) = 5 s.
        S, Vdot = jax.jit(_integrate_sliding, static_argnums=(1, 4, 5))(g, "sign", jnp.asarray(S0), params, 1e-3, 6000)
        S, Vdot = np.asarray(S), np.asarray(Vdot)
        bound = np.asarray(C.lyapunov_bound(S, g.lambda_[0], g.beta0[0], 1.0))
        t_reach_bound = float(C.reaching_time_bound(S0, g, SI)[0])
    dt = 1e-3
    before = np.abs(S) > g.lambda_[0] * g.beta[0] * dt * 2  # outside the Euler chattering band
    assert np.all(Vdot[before] <= bound[before] + 1e-12)
    first_small = np.argmax(~before)
    assert (~before).any() and first_small * dt <= t_reach_bound + dt
    # The finite-difference V-dot agrees with the analytic one before reaching.
    fd = np.asarray(C.lyapunov_dot_fd(S[:, None], dt))[:, 0]
    sl = slice(1, max(first_small - 2, 2))
    np.testing.assert_allclose(fd[sl], Vdot[sl], atol=0.02 * np.abs(Vdot[sl]).max() + 1e-9)


def test_check_lyapunov_flags_a_target_faster_than_phi():
    """jaxvs' law 1 against the worst-case disturbance d = lambda * D * sign(S):
    within the gains' bound (D = 0.8 phi) V decreases at the eq.-15 rate and
    check_lyapunov finds no violation; a target faster than the law's beta
    (D = 0.5 > beta = 0.3) makes |S| grow and check_lyapunov flags every
    sample outside the layer."""
    g = C.Gains.create(lambda_=2.0, beta0=0.2, eps=0.1, phi=0.1)
    dt, n = 1e-3, 3000
    with jax.enable_x64(True):
        def run(D):
            def step(S, _):
                S_dot = g.lambda_ * D * jnp.sign(S) + g.lambda_ * C.law1(S, g.beta, g.eps, "sign")
                return S + dt * S_dot, S

            _, S = jax.lax.scan(step, jnp.full(5, 1.0), None, length=n)
            return S, C.lyapunov_dot_fd(S, dt)

        S_ok, Vd_ok = run(0.8 * g.phi[0])
        S_bad, Vd_bad = run(0.5)
        ok = C.check_lyapunov(S_ok, Vd_ok, g, SI, layer=False)
        bad = C.check_lyapunov(S_bad, Vd_bad, g, SI, layer=False)
    before = np.abs(np.asarray(S_ok)) > 2 * float(g.lambda_[0] * g.beta[0]) * dt  # outside the Euler chattering band
    assert np.asarray(ok.violated)[before].sum() == 0
    assert float(np.abs(np.asarray(S_ok)[-1, 0])) < 0.01  # S = 0 reached within the bound |S0| / (lambda beta0) = 2.5 s
    assert np.all(np.asarray(bad.fraction) > 0.99) and np.all(np.asarray(bad.first_index) <= 1)
    np.testing.assert_allclose(np.asarray(S_bad)[-1], 1.0 + 2.0 * (0.5 - 0.3) * (n - 1) * dt, rtol=1e-9)  # S-dot = lambda (D - beta)


@given(disturbance_params)
def test_sat_law_stays_in_layer_and_ultimate_bound(d_params):
    with jax.enable_x64(True):
        g = C.Gains.create(lambda_=2.0, beta0=0.3, eps=0.2, phi=0.5)
        params = tuple(jnp.asarray(p) for p in d_params)
        S, Vdot = jax.jit(_integrate_sliding, static_argnums=(1, 4, 5))(g, "sat", jnp.asarray(2.0), params, 1e-3, 6000)
        S = np.asarray(S)
        eps = float(g.eps[0])
        inside = np.abs(S) <= eps
        entered = int(np.argmax(inside))
        assert inside.any()
        assert entered * 1e-3 <= float(C.reaching_time_bound(2.0, g, SI, to_layer=True)[0]) + 1e-3
        assert np.all(np.abs(S[entered:]) <= eps * (1 + 1e-9))
        # Ultimate bound eps phi / beta (after the in-layer transient, rate lambda beta / eps).
        ult = float(C.ultimate_bound(g)[0])
        settle = entered + int(5 * eps / (g.lambda_[0] * g.beta[0]) / 1e-3)
        assert np.all(np.abs(S[settle:]) <= ult * 1.02)
        report = C.check_lyapunov(np.tile(S[:, None], 5), np.tile(np.asarray(Vdot)[:, None], 5), g, SI, tol=1e-12)
        np.testing.assert_array_equal(np.asarray(report.fraction), 0.0)
        assert np.all(np.asarray(report.first_index) == -1)


def test_law2_exact_model_gives_minus_k_lambda_abs_s():
    with jax.enable_x64(True):
        rng = np.random.default_rng(3)
        lam, k = 1.5, 0.2
        S = rng.uniform(-2, 2, 500)
        e_ddot, v_des = rng.normal(size=500), rng.normal(size=500)
        d = e_ddot - lam * v_des  # the exact model of the sliding dynamics
        u = np.asarray(C.law2(S, e_ddot, v_des, lam, k, 1.0, "sign"))
        Vdot = np.asarray(C.lyapunov_dot(S, d + lam * u))
    np.testing.assert_allclose(Vdot, -k * lam * np.abs(S), rtol=1e-12, atol=1e-12)


def test_check_lyapunov_reports_where():
    g = C.paper_gains("sat")
    S = jnp.ones((10, 5)) * 5.0
    Vdot = jnp.full((10, 5), -1e3).at[4, 2].set(1.0)
    rep = C.check_lyapunov(S, Vdot, g)
    assert np.asarray(rep.first_index).tolist() == [-1, -1, 4, -1, -1]
    np.testing.assert_allclose(np.asarray(rep.fraction), [0, 0, 0.1, 0, 0])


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


# ---------------------------------------------------------------- classical PBVS baseline


def test_adaptive_gain_matches_visp_formula_at_zero_infinity_and_slope():
    g = C.PBVSGains.adaptive(4.0, 0.4, 30.0)
    lam = lambda x: np.asarray(C.adaptive_gain(g, x))  # noqa: E731
    np.testing.assert_allclose(lam(0.0), 4.0, rtol=1e-6)
    np.testing.assert_allclose(lam(1e3), 0.4, rtol=1e-6)
    h = 1e-4
    np.testing.assert_allclose((lam(h) - lam(0.0)) / h, -30.0, rtol=2e-3)  # lambda'(0) = -lambda_slope
    x = 0.05  # the closed form of vpAdaptiveGain: a exp(-b x) + c, a = l0 - linf, b = l'0 / a, c = linf
    np.testing.assert_allclose(lam(x), 3.6 * np.exp(-30.0 / 3.6 * x) + 0.4, rtol=1e-6)
    # A constant gain is lambda_0 == lambda_inf (no division by zero).
    np.testing.assert_allclose(np.asarray(C.adaptive_gain(C.PBVSGains.constant(0.5), 0.3)), 0.5)
    with pytest.raises(ValueError, match="lambda_0"):
        C.PBVSGains.adaptive(0.1, 0.4, 30.0)
    with pytest.raises(ValueError, match="PBVSGains.lambda_0 must be finite and >= 0"):
        C.PBVSGains.constant(-1.0)


def test_pbvs_law_and_raw_parametrization():
    g = C.PBVSGains.constant(0.5)
    e = np.array([0.01, -0.02, 0.03, 0.1, -0.2])
    out = C.pbvs_command(g, C.PBVSConfig(), e, np.zeros(5))
    np.testing.assert_allclose(np.asarray(out.u), -0.5 * e, rtol=1e-6)
    v = np.full(5, 0.01)
    ff = C.pbvs_command(g, C.PBVSConfig(feedforward=True, velocity_limit=0.01), e, v)
    assert np.all(np.abs(np.asarray(ff.u)) <= 0.01 + 1e-9) and np.asarray(ff.limited).any()
    back = C.PBVSGains.from_raw(C.VISP_ADAPTIVE.to_raw())
    for k in ("lambda_0", "lambda_inf", "lambda_slope"):
        np.testing.assert_allclose(np.asarray(getattr(back, k)), np.asarray(getattr(C.VISP_ADAPTIVE, k)), rtol=1e-6)
    raw = C.RawPBVSGains(*(np.linspace(-30, 30, 5),) * 3)
    g2 = C.PBVSGains.from_raw(raw)
    assert np.all(np.asarray(g2.lambda_0) >= np.asarray(g2.lambda_inf)) and np.all(np.asarray(g2.lambda_inf) >= 0)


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
