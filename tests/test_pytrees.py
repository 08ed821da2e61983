"""Parameter and config containers are plain pytrees (issue 20): grad, tree_map,
stacked batches and vmap work on them; their checks run where user code builds
one; float64 runs under jax_enable_x64 without dtype errors."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvs import control as C
from jaxvs import sim
from jaxvs.sim import metrics as M
from jaxvs.sim import scenarios as S

G2 = dict(lambda_=2.0, beta0=0.2, eps=1.0, phi=0.1)


def _stack(*trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *trees)


def test_tree_operations_on_gains_and_faults():
    g = C.paper_gains("sat")
    zeros = jax.tree_util.tree_map(jnp.zeros_like, g)  # used to raise "Gains.lambda_ must be > 0"
    assert isinstance(zeros, C.Gains) and float(jnp.sum(zeros.beta)) == 0.0
    batch = _stack(g, C.Gains.create(**G2))
    assert batch.lambda_.shape == (2, 5) and isinstance(batch, C.Gains)
    np.testing.assert_allclose(batch.beta[1], [0.3] * 5, rtol=1e-6)
    # Built by the constructor, a (B, 5) batch is checked like one set.
    C.Gains.create(lambda_=np.ones((3, 5)), beta0=0.1, eps=0.5, phi=0.1)
    with pytest.raises(ValueError, match="Gains.eps must be > 0"):
        C.Gains(lambda_=np.ones(5), beta0=np.ones(5), eps=np.zeros(5), phi=np.ones(5), margin=np.zeros(5))
    faults = _stack(sim.Faults(), sim.Faults(focal_error=0.05, outlier_prob=0.1))
    assert faults.focal_error.shape == (2,) and faults.mount_error.shape == (2, 6)
    with pytest.raises(ValueError, match="Faults.outlier_prob"):
        sim.Faults(outlier_prob=np.array([0.1, 1.5]))
    with pytest.raises(ValueError, match="Faults.mount_error"):
        sim.Faults(mount_error=np.zeros((2, 5)))


def test_grad_with_respect_to_gains_matches_finite_differences():
    """d/dGains of the SMC command (the sat law in its boundary layer, and
    saturated on one axis) against central differences, in float64."""
    cfg = C.SMCConfig(law="explicit", switch="sat")
    e = np.array([0.002, -0.001, 0.003, 0.01, -0.004])
    v = np.array([0.001, 0.0005, -0.002, 0.0, 0.3])

    def f(g):
        return jnp.sum(jnp.sin(3.0 * C.smc_command(g, cfg, e, v).u))

    with jax.enable_x64(True):
        g = C.Gains.create(lambda_=1.5, beta0=0.13, eps=[0.5, 0.6, 0.7, 0.38, 0.4], phi=0.1, margin=0.02)
        grad = jax.grad(f)(g)  # used to raise "Gains.eps must be > 0" on the cotangent
        assert isinstance(grad, C.Gains)
        h = 1e-6
        for name in ("lambda_", "beta0", "eps", "phi", "margin"):
            for axis in range(5):
                d = np.zeros(5)
                d[axis] = h
                plus = dataclasses.replace(g, **{name: getattr(g, name) + d})
                minus = dataclasses.replace(g, **{name: getattr(g, name) - d})
                fd = (f(plus) - f(minus)) / (2 * h)
                np.testing.assert_allclose(getattr(grad, name)[axis], fd, rtol=1e-6, atol=1e-9, err_msg=f"{name}[{axis}]")
        assert float(jnp.abs(grad.lambda_[4])) == 0.0  # the saturated axis: no gradient through lambda


@pytest.fixture(scope="module")
def x64_runs():
    """A batch of (Gains, Faults) vmapped through the loop, and each run on its own, in float64."""
    with jax.enable_x64(True):
        cfg = sim.default_sim_config()
        tr = S.exp1(0.5)  # float32 world poses: the loop casts them to float64
        keys = jax.random.split(jax.random.key(0), 2)
        gains = [C.paper_gains("sat"), C.Gains.create(**G2)]
        faults = [sim.Faults(), sim.Faults(focal_error=0.05, mount_error=np.array([0.003, 0, 0, 0, 0, 0.01]))]

        def run(g, f, key):
            return sim.rollout(g, dataclasses.replace(cfg, faults=f), tr, key)

        batch = jax.jit(jax.vmap(run))(_stack(*gains), _stack(*faults), keys)
        single = [jax.jit(run)(g, f, k) for g, f, k in zip(gains, faults, keys)]
        ev_batch = sim.evaluate(_stack(*gains), cfg, tr, keys)
        # The stored traces' metrics of the runs one by one (the no-faults config: runs 0 and 1 of the batch).
        plain = [jax.jit(sim.rollout)(g, cfg, tr, k) for g, k in zip(gains, keys)]
        ev_single = [jax.device_get(M.run_metrics(t, g, cfg.dt, controller=cfg.controller)) for t, g in zip(plain, gains)]
    return dict(cfg=cfg, tr=tr, keys=keys, gains=gains, batch=batch, single=single, ev_batch=ev_batch, ev_single=ev_single)


@pytest.mark.slow
def test_vmap_over_a_batch_of_gains_and_faults_equals_single_runs(x64_runs):
    batch, single = x64_runs["batch"], x64_runs["single"]
    assert batch.u.dtype == jnp.float64 and batch.est_pose.dtype == jnp.float64
    for i, t in enumerate(single):
        for field in ("e_true", "e_est", "u", "q"):
            np.testing.assert_allclose(np.asarray(getattr(batch, field))[i], np.asarray(getattr(t, field)), rtol=1e-9, atol=1e-11,
                                       err_msg=f"run {i} {field}")
    # The two runs differ (different gains and faults): the batch is not one run twice.
    assert np.abs(np.asarray(batch.u[0] - batch.u[1])).max() > 1e-3


@pytest.mark.slow
def test_evaluate_takes_a_batch_of_parameter_sets(x64_runs):
    """evaluate over a batch of two gain sets (streaming metrics, vmapped)
    equals the stored-trace metrics of each set's run on its own."""
    ev, single = x64_runs["ev_batch"], x64_runs["ev_single"]
    for name in ("rms_error", "chattering", "final_error", "peak_velocity", "settling_time"):
        for i in range(2):
            np.testing.assert_allclose(ev.per_run[name][i], single[i][name], rtol=1e-9, atol=1e-12, err_msg=name)
    with pytest.raises(ValueError, match="params: a batch of parameter sets needs a leading axis of 3"):
        sim.evaluate(_stack(*x64_runs["gains"]), x64_runs["cfg"], x64_runs["tr"], jax.random.split(jax.random.key(1), 3))


def test_short_horizons_are_refused_clearly():
    one = S.Trajectory(world_poses=np.asarray(S.exp1(1.0).world_poses)[:1], initial_relative=S.EXP1_INITIAL)
    with pytest.raises(ValueError, match="trajectory.world_poses must hold .* 2 .* got 1"):
        sim.rollout(C.paper_gains(), sim.default_sim_config(), one, jax.random.key(0))


def test_a_tied_carry_keeps_its_values_and_takes_the_anchors_batch_axis_and_tangent():
    from jaxvs._carry import tie

    state = {"q": jnp.arange(3.0), "k": jnp.int32(4), "flag": jnp.asarray(True), "key": jax.random.key(0)}
    for anchor in ({"g": jnp.asarray([np.nan, 1.0])}, {"empty": jnp.zeros((0,)), "g": jnp.asarray([np.inf])}):
        out = tie(state, anchor)  # the anchor is never selected: NaN or inf change nothing
        np.testing.assert_array_equal(np.asarray(out["q"]), [0.0, 1.0, 2.0])
        assert int(out["k"]) == 4 and bool(out["flag"]) and out["key"].dtype == state["key"].dtype
    # Under vmap over the anchor, the float leaves are batched, the integer and boolean ones are not (out_axes
    # None refuses a batched output).
    unbatched = {"q": None, "k": None, "flag": None, "key": None}
    with pytest.raises(ValueError, match="out_axes"):
        jax.vmap(lambda a: tie(state, a), out_axes=unbatched)(jnp.ones((5, 2)))
    batched = jax.vmap(lambda a: tie(state, a), out_axes={**unbatched, "q": 0})(jnp.ones((5, 2)))
    assert batched["q"].shape == (5, 3) and batched["k"].shape == () and batched["flag"].shape == ()
    # Differentiated through the anchor: a tangent that is exactly zero (the values never depend on it).
    grad = jax.grad(lambda a: jnp.sum(tie({"x": jnp.ones(2)}, a)["x"] ** 2))(jnp.asarray([0.5, 2.0]))
    np.testing.assert_array_equal(np.asarray(grad), [0.0, 0.0])
    assert tie(state) is state  # no anchor: nothing to tie to
