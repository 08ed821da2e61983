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

    def command(self, params, e, target_velocity, *, relative_velocity, target_acceleration):
        u = -params.kp * e - params.kd * relative_velocity - target_velocity
        clipped = jnp.clip(u, -self.u_max, self.u_max)
        return C.ControlOutput(u=clipped, S=clipped + target_velocity, limited=clipped != u)

    def initial_params(self):
        return PDParams(kp=jnp.full(5, 1.5), kd=jnp.full(5, 0.05))

    def to_raw(self, params):
        return jax.tree_util.tree_map(C.softplus_inverse, params)

    def from_raw(self, raw, *, phi):
        return jax.tree_util.tree_map(jax.nn.softplus, raw)
# -----------------------------------------------------------------------------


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


def test_a_users_controller_is_tuned_by_gradient_on_the_second_robot():
    """tune with the user's controller on the UR5e (one compile for both: the
    tuner with a controller object and with another robot)."""
    from jaxvs.robot import UR5E

    pd = PDFeedforward()
    # One fixed minibatch (train_runs = batch), so the training loss is comparable step to step.
    config = TuneConfig(train_runs=2, val_runs=2, test_runs=2, duration=1.0, batch=2, steps=3, validate_every=1,
                        learning_rate=0.05, float64=False)
    res = tune(config, controller=pd, robot=UR5E, progress=False)
    assert isinstance(res.gains, PDParams) and res.steps_run == 3
    assert np.all(np.isnan([m for _, m in res.history["condition"]]))  # no beta >= phi + beta0 condition here
    assert np.all(np.isfinite([v for _, v in res.history["val"]]))
    train = res.history["train"]
    assert train[-1] < train[0], train  # descending the user's law's objective
    assert not np.allclose(res.gains.kp, 1.5)


def test_objects_that_are_not_controllers_are_refused():
    @dataclasses.dataclass(frozen=True)
    class NoLaw:
        name = "no-law"
        has_surface = False

    with pytest.raises(ValueError, match="controller must implement the jaxvs controller protocol.*NoLaw lacks command"):
        sim.default_sim_config(controller=NoLaw())
    with pytest.raises(ValueError, match="unknown controller 'pid'"):
        sim.default_sim_config(controller="pid")
    with pytest.raises(ValueError, match="controller 'smc' needs Gains params, got PDParams"):
        jax.jit(sim.rollout)(PDFeedforward().initial_params(), sim.default_sim_config(), S.exp1(0.2), jax.random.key(0))
    with pytest.raises(ValueError, match="controller must implement"):
        tune(TuneConfig(train_runs=2, batch=2, steps=1), controller=NoLaw(), progress=False)
    assert isinstance(C.SMC(), C.Controller) and isinstance(PDFeedforward(), C.Controller)
