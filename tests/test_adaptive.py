"""The adaptive sliding-mode controller ("adaptive-smc"): its gain update
against a NumPy recomputation, the premises of its Lyapunov argument on
closed-loop traces (beta_min <= beta <= beta_max every frame, frozen where
the command does not run), and what the adaptation buys on Exp. II."""

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxvs import control as C
from jaxvs import sim
from jaxvs.sim import scenarios as S

DT = 1.0 / 30.0
_C = np.asarray(C.PAPER_SURFACE_SCALE)


def _rule(beta, S, g, gamma, leak, beta_max):
    """The update of jaxvs/control/adaptive.py's docstring, in NumPy (float64)."""
    beta_min = g["phi"] + g["beta0"] + g["margin"]
    rate = np.where(np.abs(S) >= g["eps"], gamma * np.abs(S) / _C, -leak * (beta - beta_min))
    return np.clip(beta + DT * rate, beta_min, np.maximum(beta_max, beta_min))


_pos = st.lists(st.floats(1e-3, 3.0), min_size=5, max_size=5).map(np.asarray)


@settings(max_examples=60, deadline=None)
@given(_pos, _pos, _pos, _pos, st.lists(st.floats(-200, 200), min_size=5, max_size=5).map(np.asarray),
       st.floats(0.0, 1.0))
def test_the_gain_update_is_the_documented_rule(lam, beta0, eps, gamma, S, where):
    g = C.Gains.create(lambda_=lam, beta0=beta0, eps=eps, phi=0.1)
    params = C.AdaptiveGains.create(g, gamma=gamma, leak=0.7 * gamma, beta_max=2.5 * np.asarray(g.beta))
    beta = np.asarray(g.beta) + where * (np.asarray(params.beta_max) - np.asarray(g.beta))
    with jax.enable_x64(True):
        got = np.asarray(C.adaptive.adapt(params, beta, S, C.PAPER_SURFACE_SCALE, DT))
    want = _rule(beta, S, {k: np.asarray(getattr(g, k)) for k in ("phi", "beta0", "margin", "eps")}, gamma, 0.7 * gamma,
                 np.asarray(params.beta_max))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    assert np.all(got >= np.asarray(g.beta) - 1e-15) and np.all(got <= np.asarray(params.beta_max) + 1e-15)


@pytest.fixture(scope="module")
def runs():
    """Exp. II, 10 s, four noise seeds: the adaptive law (gamma 2 /s, leak
    1 /s, beta_max 3 beta_min from Table 1) and the fixed law at beta_min,
    with the paper's sensing and arm (servo lag, latency, stop condition)
    and 10 % dropped frames."""
    law = C.make_controller("adaptive-smc")
    params = law.initial_params()
    base = dict(frame_drop_prob=0.1)
    traj = S.exp2(duration=10.0)
    keys = jax.random.split(jax.random.key(11), 4)
    adaptive = jax.jit(jax.vmap(sim.rollout, in_axes=(None, None, None, 0)))(
        params, sim.default_sim_config(controller=law, **base), traj, keys)
    fixed = jax.jit(jax.vmap(sim.rollout, in_axes=(None, None, None, 0)))(
        C.paper_gains("sat"), sim.default_sim_config(**base), traj, keys)
    return law, params, jax.device_get(adaptive), jax.device_get(fixed)


def test_on_traces_beta_stays_in_its_bounds_and_follows_the_rule_where_the_command_runs(runs):
    law, params, tr, _ = runs
    g = params.gains
    beta_min, beta_max = np.asarray(g.beta), np.asarray(params.beta_max)
    after = np.asarray(tr.controller_state.beta, np.float64)  # (runs, N, 5): the gain after each frame
    f32 = {k: np.asarray(getattr(g, k), np.float32) for k in ("phi", "beta0", "margin")}
    start = (f32["phi"] + f32["beta0"] + f32["margin"]).astype(np.float64)  # init(params): beta_min in the loop's float32
    before = np.concatenate([np.broadcast_to(start, after[:, :1].shape), after[:, :-1]], 1)
    tol = 4 * np.finfo(np.float32).eps * beta_max  # float32 rounding of the clip's bounds
    # The premise of the Lyapunov argument: beta >= phi + beta0 on every frame, and the command executable.
    assert np.all(after >= np.asarray(g.phi + g.beta0) - tol) and np.all(after <= beta_max + tol)
    lag = sim.default_sim_config().latency  # the command recorded at frame k was computed at frame k - lag
    u = np.abs(np.asarray(tr.u, np.float64))[:, lag:]
    assert lag >= 1 and np.all(u <= before[:, :u.shape[1]] + tol)  # |u| <= the gain the command used
    # Frozen on frames whose command does not run: unmeasured (10 % dropped), safe stop, held axes.
    frozen = ~np.asarray(tr.measured) | np.asarray(tr.stopped)
    keep = frozen[..., None] | np.asarray(tr.held)
    assert frozen.any() and np.asarray(tr.held).any() and (~keep).any()
    np.testing.assert_array_equal(after[keep], before[keep])
    # Elsewhere: the documented rule from the surface the law left (S_control), in float64.
    values = {k: np.asarray(getattr(g, k), np.float64) for k in ("phi", "beta0", "margin", "eps")}
    want = _rule(before, np.asarray(tr.S_control, np.float64), values, np.asarray(params.gamma), np.asarray(params.leak), beta_max)
    np.testing.assert_allclose(after[~keep], want[~keep], rtol=1e-5, atol=1e-6)
    # It adapts: Exp. II's x motion needs more than beta_min at times.
    assert after[..., 0].max() > 1.2 * beta_min[0]


def test_the_lyapunov_metric_uses_the_fixed_laws_bound_at_beta_min(runs):
    law, params, tr, _ = runs
    one = jax.tree_util.tree_map(lambda x: x[0], tr)
    m = sim.run_metrics(one, params, DT, controller=law)
    S_true, V_dot = np.asarray(one.S_true, np.float64), np.asarray(one.V_dot, np.float64)
    g = params.gains
    bound = -_C * np.asarray(g.lambda_) * np.asarray(g.beta0) * np.abs(S_true)
    assert m["lyapunov_violation"] is not None and np.all(np.isfinite(np.asarray(m["lyapunov_violation"])))
    np.testing.assert_allclose(np.asarray(law.lyapunov_bound(params, S_true)), bound, rtol=1e-6)
    assert V_dot.shape == S_true.shape


def test_adapting_the_gain_tracks_exp2_better_than_the_fixed_law_at_beta_min(runs):
    """Exp. II's target outruns beta_min = 0.23 on x and B at times; the
    adapted gain follows (these runs: x RMS 1.14 against 1.28 cm, B 0.30
    against 0.33 deg after 2 s; one seed without drops: 0.52 against 0.62 cm,
    0.22 against 0.58 deg)."""
    _, _, tr, fixed = runs
    late = slice(60, None)  # after the first 2 s

    def rms(t):
        return np.sqrt(np.mean(np.asarray(t.e_true, np.float64)[:, late] ** 2, axis=(0, 1)))

    assert rms(tr)[0] < 0.95 * rms(fixed)[0] and rms(tr)[4] < 0.95 * rms(fixed)[4]  # 4 seeds, 10 % drops: 0.90x, 0.91x
    assert np.all(rms(tr) <= 1.02 * rms(fixed))  # no axis worse


def test_the_adaptive_law_refuses_explicit_forms_and_wrong_params():
    with pytest.raises(ValueError, match="adaptive-smc's law must be one of"):
        C.make_controller("adaptive-smc", law="explicit")
    with pytest.raises(ValueError, match="beta_max .* must be >= beta_min"):
        C.AdaptiveGains.create(C.paper_gains("sat"), beta_max=0.1)
    with pytest.raises(ValueError, match="gamma must be"):
        C.AdaptiveGains.create(C.paper_gains("sat"), gamma=-1.0)
    with pytest.raises(ValueError, match="needs AdaptiveGains params"):
        C.make_controller("adaptive-smc").init(C.paper_gains("sat"))


def test_gain_limits_parametrize_the_adaptive_law_inside_the_command_limits():
    limits = C.GainLimits(beta_max=(0.5, 0.5, 0.6, 1.0, 1.0), dt=DT, law="implicit", latency=1)
    start = limits.project(C.make_controller("adaptive-smc").initial_params())
    np.testing.assert_allclose(np.asarray(start.beta_max), np.asarray(limits.beta_max), rtol=2e-6)
    assert limits.contains(start).all()
    with jax.enable_x64(True):  # the round trip in float64 (the export's)
        raw = limits.to_raw(start)
        back = limits.from_raw(raw, 0.1)
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(start)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9)
    rng = np.random.default_rng(0)
    for _ in range(20):  # any raw values map inside the limits
        r = jax.tree_util.tree_map(lambda x: rng.normal(0, 4, np.shape(x)), raw)
        p = limits.from_raw(r, 0.1)
        assert limits.contains(p).all()


def test_hold_state_keeps_the_old_state_where_frozen_held_or_not_finite():
    import jax.numpy as jnp

    old = {"axis": jnp.arange(5.0), "scalar": jnp.float32(1.0)}
    new = {"axis": jnp.array([10.0, np.nan, 12.0, 13.0, 14.0]), "scalar": jnp.float32(2.0)}
    held = jnp.array([False, False, True, False, False])
    out = C.hold_state(old, new, jnp.bool_(False), held)
    np.testing.assert_array_equal(np.asarray(out["axis"]), [10.0, 1.0, 2.0, 13.0, 14.0])  # NaN and the held axis kept
    assert float(out["scalar"]) == 2.0  # a leaf without the 5 axes moves unless every axis holds
    assert float(C.hold_state(old, new, jnp.bool_(False), jnp.ones(5, bool))["scalar"]) == 1.0
    frozen = C.hold_state(old, new, jnp.bool_(True), jnp.zeros(5, bool))
    np.testing.assert_array_equal(np.asarray(frozen["axis"]), np.arange(5.0))
    with pytest.raises(ValueError, match="keeps its structure"):
        C.hold_state(old, {"axis": new["axis"]}, jnp.bool_(False), held)
    with pytest.raises(ValueError, match="state leaf of shape"):
        C.hold_state(old, {"axis": jnp.zeros(4), "scalar": new["scalar"]}, jnp.bool_(False), held)
