"""A controller written outside jaxvs (a PD law with target-motion feedforward,
in the ~20 lines below) runs through rollout, evaluate, tune and the
comparison through the controller protocol alone."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvs import control as C
from jaxvs import sim
from jaxvs.sim import compare as K
from jaxvs.sim import scenarios as S
from tuning import TuneConfig, tune


# ---- the user's code: parameters and the law --------------------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PDParams:
    kp: jax.Array  # (5,) proportional gain [1/s]
    kd: jax.Array  # (5,) derivative gain [-]


@dataclasses.dataclass(frozen=True)
class PDFeedforward:
    """u = -kp e - kd e_dot_hat - v_t_hat, clipped to +-u_max."""

    u_max: float = 0.25
    name = "pd-ff"
    has_surface = False

    def init(self, params):
        return ()

    def command(self, params, state, e, target_velocity, *, relative_velocity, target_acceleration):
        u = -params.kp * e - params.kd * relative_velocity - target_velocity
        clipped = jnp.clip(u, -self.u_max, self.u_max)
        return state, C.ControlOutput(u=clipped, S=clipped + target_velocity, limited=clipped != u)

    def initial_params(self):
        return PDParams(kp=jnp.full(5, 1.5), kd=jnp.full(5, 0.05))

    def to_raw(self, params):
        return jax.tree_util.tree_map(C.softplus_inverse, params)

    def from_raw(self, raw, *, phi):
        return jax.tree_util.tree_map(jax.nn.softplus, raw)


# ---- a second user's law, with its own sliding surface -----------------------
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LayerParams:
    k: jax.Array  # (5,) surface slope [1/s]
    eta: jax.Array  # (5,) reaching speed [m/s | rad/s]
    width: jax.Array  # (5,) boundary layer [m/s | rad/s]


@dataclasses.dataclass(frozen=True)
class BoundaryLayerSMC:
    """S = e_dot + k e in SI units (no surface scale); u = -v_t - k e - eta sat(S / width)."""

    name = "boundary-layer-smc"

    def init(self, params):
        return ()

    def command(self, params, state, e, target_velocity, *, relative_velocity, target_acceleration):
        S = self.surface(params, e, relative_velocity)
        u = -target_velocity - params.k * e - params.eta * jnp.clip(S / params.width, -1.0, 1.0)
        return state, C.ControlOutput(u=u, S=S, limited=jnp.zeros(5, bool))

    def surface(self, params, e, e_dot):
        return e_dot + params.k * e

    def boundary_layer(self, params):
        return params.width

    def lyapunov_bound(self, params, S):
        return -0.5 * params.eta * jnp.abs(S)

    def initial_params(self):
        return LayerParams(k=jnp.full(5, 1.5), eta=jnp.full(5, 0.05), width=jnp.full(5, 0.01))

    def to_raw(self, params):
        return jax.tree_util.tree_map(C.softplus_inverse, params)

    def from_raw(self, raw, *, phi):
        return jax.tree_util.tree_map(jax.nn.softplus, raw)
# -----------------------------------------------------------------------------


@pytest.mark.slow
def test_a_users_controller_runs_through_rollout_evaluate_and_compare():
    pd = PDFeedforward()
    cfg = sim.default_sim_config(controller=pd)
    params = pd.initial_params()
    trace = jax.jit(sim.rollout)(params, cfg, S.exp1(3.0), jax.random.key(0))
    e = np.abs(np.asarray(trace.e_true))
    # Exp. I's error (9, 6.5, 10 cm, 25 deg) closed to within 0.5 cm / 1.5 deg in 3 s.
    assert np.all(e[-15:].mean(0) < [0.005, 0.005, 0.005, 0.026, 0.026])
    # The law really is the user's: the first command is -kp e - kd e_dot - v_t on the first
    # estimate, where e_dot = v_t (no command has moved the camera yet); the
    # arm's latency runs it cfg.latency frames later (trace.u is what ran), and
    # the stop condition holds an axis already inside its band (B starts at 0).
    u0 = -1.5 * np.asarray(trace.e_est[0]) - 1.05 * np.asarray(trace.est_velocity[0, :5])
    expected = np.where(np.asarray(trace.held[0]), 0.0, np.clip(u0, -0.25, 0.25))
    assert np.asarray(trace.held[0]).sum() <= 1
    np.testing.assert_allclose(np.asarray(trace.u[cfg.latency]), expected, atol=1e-6)
    assert cfg.latency == 1 and np.all(np.asarray(trace.u[0]) == 0.0)
    trajs = S.random_smooth_batch(jax.random.split(jax.random.key(1), 4), 30)
    keys = jax.random.split(jax.random.key(2), 4)
    res = sim.evaluate(params, cfg, trajs, keys)
    assert res.aggregate["n_valid"] == 4 and res.aggregate["reaching_time"] is None  # no sliding surface
    out = K.compare_controllers({"PD + feedforward": (params, cfg), "SMC (Table 1)": (C.paper_gains("sat"), sim.default_sim_config())},
                                {"random": (trajs, keys)})
    row = out["random"]["PD + feedforward"]
    assert row["n_runs"] == 4 and row["rms_position_cm"] == pytest.approx(
        float(np.mean(np.linalg.norm(res.per_run["rms_error"][:, :3], axis=-1))))
    assert out["random"]["SMC (Table 1)"]["rms_position_cm"] != row["rms_position_cm"]


@pytest.mark.slow
def test_a_users_controller_is_tuned_by_gradient_on_the_second_robot():
    """tune with the user's controller on the UR5e (one compile for both: the
    tuner with a controller object and with another robot)."""
    from jaxvs.robot import UR5E

    import optax
    from jax.flatten_util import ravel_pytree

    pd = PDFeedforward()
    # One fixed minibatch (train_runs = batch), so the training loss is comparable step to step.
    config = TuneConfig(train_runs=2, val_runs=2, test_runs=2, duration=1.0, batch=2, steps=3, validate_every=1,
                        learning_rate=0.05, float64=False)
    lr = 0.02
    steps = []
    res = tune(config, controller=pd, robot=UR5E, progress=False, optimizer=optax.sgd(lr), callbacks=[steps.append])
    assert isinstance(res.gains, PDParams) and res.steps_run == 3
    assert np.all(np.isnan([m for _, m in res.history["condition"]]))  # no beta >= phi + beta0 condition here
    assert np.all(np.isfinite([v for _, v in res.history["val"]]))
    # Each step moves the user's raw parameters by -lr times the gradient of
    # the objective the tuner reports: to first order the loss then falls by
    # |step|^2 / lr (the descent lemma; a wrong gradient, sign or objective
    # breaks it). steps[s].loss is the loss before step s + 1, .raw after it.
    theta = [np.asarray(ravel_pytree(pd.to_raw(pd.initial_params()))[0], np.float64)]
    theta += [np.asarray(ravel_pytree(st.raw)[0], np.float64) for st in steps]
    losses = [st.loss for st in steps]
    for k in (0, 1):
        predicted = -np.sum((theta[k + 1] - theta[k]) ** 2) / lr
        actual = losses[k + 1] - losses[k]
        print(f"step {k + 1}: loss change {actual:.5f}, first-order prediction {predicted:.5f}")
        assert predicted < 0 and actual == pytest.approx(predicted, rel=0.1)
    assert not np.allclose(res.gains.kp, 1.5)


def test_objects_that_are_not_controllers_are_refused():
    @dataclasses.dataclass(frozen=True)
    class NoLaw:
        name = "no-law"
        has_surface = False

    with pytest.raises(ValueError, match="controller must implement the jaxvs controller protocol.*NoLaw lacks init, command"):
        sim.default_sim_config(controller=NoLaw())
    with pytest.raises(ValueError, match="unknown controller 'pid'"):
        sim.default_sim_config(controller="pid")
    with pytest.raises(ValueError, match="controller 'smc' needs Gains params, got PDParams"):
        jax.jit(sim.rollout)(PDFeedforward().initial_params(), sim.default_sim_config(), S.exp1(0.2), jax.random.key(0))
    with pytest.raises(ValueError, match="controller must implement"):
        tune(TuneConfig(train_runs=2, batch=2, steps=1), controller=NoLaw(), progress=False)
    assert isinstance(C.SMC(), C.Controller) and isinstance(PDFeedforward(), C.Controller)

    @dataclasses.dataclass(frozen=True)
    class SurfaceOnly(PDFeedforward):
        name = "surface-only"
        has_surface = True

        def surface(self, params, e, e_dot):
            return e_dot + e

    with pytest.raises(ValueError, match="has a sliding surface but does not define boundary_layer, lyapunov_bound"):
        sim.default_sim_config(controller=SurfaceOnly())

    @dataclasses.dataclass(frozen=True)
    class Pre(PDFeedforward):  # has_surface without surface: no longer given the paper's surface
        name = "pre-surface"
        has_surface = True

    with pytest.raises(ValueError, match="does not define surface, boundary_layer, lyapunov_bound"):
        sim.default_sim_config(controller=Pre())
    @dataclasses.dataclass(frozen=True)
    class Stateless01(PDFeedforward):  # jaxvs 0.1's command, without the state argument
        name = "stateless-0.1"

        def command(self, params, e, target_velocity, *, relative_velocity, target_acceleration):
            raise AssertionError("never called")

    with pytest.raises(ValueError, match=r"command\(params, e, target_velocity.*takes no state: since jaxvs 0.2"):
        sim.default_sim_config(controller=Stateless01())
    with pytest.raises(ValueError, match="must be a controller object.*default_sim_config.controller=name"):
        sim.SimConfig(estimator=sim.default_sim_config().estimator, controller="pbvs")


@pytest.mark.slow
def test_a_users_sliding_surface_drives_the_trace_metrics_summaries_and_tuning():
    """The surface, layer and V-dot bound a user's law defines are what the
    trace records and what reaching_time, lyapunov_violation, the evaluation's
    summaries and the tuner's Lyapunov term use (recomputed here in NumPy from
    the trace, with the user's definitions)."""
    law = BoundaryLayerSMC()
    assert C.controller_has_surface(law) and not C.controller_has_surface(PDFeedforward())
    # In float64: the trace, the evaluation and the objective are three
    # compiled programs of the same loop, and the Lyapunov term takes the
    # positive part of V-dot, a central difference of S^2 / 2 that cancels
    # where V changes little. In float32 the programs' ulp-level differences
    # (XLA fuses and orders each differently, by CPU) become 1e-3 of the
    # term there; in float64 the loop's rounding is 1e-16, and what is left is
    # the draws' float32 rounding (made in float32 and cast: an ulp, 6e-8, if
    # a program evaluates a transcendental differently), below 1e-6 after
    # that cancellation on these runs. Hence rel=1e-5 below.
    with jax.enable_x64(True):
        _check_a_users_surface(law)


def _check_a_users_surface(law):
    from tuning import objective_run_terms

    cfg = sim.default_sim_config(controller=law)
    params = law.initial_params()
    trajs = S.random_smooth_batch(jax.random.split(jax.random.key(1), 4), 30)
    keys = jax.random.split(jax.random.key(2), 4)
    traces = jax.jit(jax.vmap(sim.rollout, in_axes=(None, None, 0, 0)))(params, cfg, trajs, keys)
    k, eta, width = (np.asarray(v) for v in (params.k, params.eta, params.width))
    res = sim.evaluate(params, cfg, trajs, keys)
    for i in range(4):
        tr = jax.tree_util.tree_map(lambda x: np.asarray(x[i], float), traces)
        # The trace's surface is the user's, not the paper's c (e_dot + lambda e).
        np.testing.assert_allclose(tr.S, tr.S_control, atol=1e-6)
        e_dot = np.vstack([np.zeros((1, 5)), np.diff(tr.e_true, axis=0) / cfg.dt])
        np.testing.assert_allclose(tr.S_true, e_dot + k * tr.e_true, rtol=1e-4, atol=1e-5)
        # reaching: the first frame inside the user's layer; violation: outside it, V-dot above the user's bound.
        inside = np.abs(tr.S) <= width
        first = np.where(inside.any(0), inside.argmax(0) * cfg.dt, np.inf)
        np.testing.assert_allclose(res.per_run["reaching_time"][i], first, rtol=1e-6)
        V = 0.5 * tr.S**2
        V_dot = np.gradient(V, cfg.dt, axis=0)
        outside = np.abs(tr.S) >= width
        violated = outside & (V_dot > -0.5 * eta * np.abs(tr.S))
        fraction = np.where(outside.sum(0) > 0, violated.sum(0) / np.maximum(outside.sum(0), 1), 0.0)
        np.testing.assert_allclose(res.per_run["lyapunov_violation"][i], fraction, atol=1e-6)
    assert res.aggregate["reaching_time"] is not None and res.aggregate["lyapunov_violation"] is not None
    assert 0.0 < float(np.max(res.per_run["lyapunov_violation"])) <= 1.0
    summary = K.summarize(res)
    assert summary["n_runs"] == 4 and summary["rms_position_cm"] == pytest.approx(
        float(np.mean(np.linalg.norm(res.per_run["rms_error"][:, :3], axis=-1))))
    # The tuner's Lyapunov term: the user's layer and bound on the same traces.
    raw = law.to_raw(params)
    terms = np.asarray(objective_run_terms(raw, cfg, trajs, keys, 0.2))
    for i in range(4):
        tr = jax.tree_util.tree_map(lambda x: np.asarray(x[i], float), traces)
        soft_outside = 1.0 / (1.0 + np.exp(-(np.abs(tr.S) - width) / (0.1 * width)))
        lyap = np.mean(np.sum(soft_outside * np.maximum(np.asarray(tr.V_dot) + 0.5 * eta * np.abs(tr.S), 0.0), -1)) / 1e3
        assert terms[i, 4] == pytest.approx(lyap, rel=1e-5, abs=1e-12)
    assert np.all(terms[:, 4] > 0)
