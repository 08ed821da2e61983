"""Sliding-mode control and the PBVS baseline: gains, surface and switches, continuous-time Lyapunov properties
(the sampled 30 Hz loop is tests/test_sampled_loop.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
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
