"""The paper's law (eq. 17 with e-dot from eq. 10) on the paper's arm: a
joint servo, a command latency and the stop condition (jaxvs.sim.actuator)."""

import math

import jax
import numpy as np
import pytest

from jaxvs.control import Gains, paper_gains
from jaxvs.control import GainLimits, discrete_rho_max
from jaxvs.control.lyapunov import discrete_loop_gain, discrete_margin
from jaxvs.robot.description import RV2AJ
from jaxvs.sim import Faults, Mismatch, actuator, closed_loop as cl, scenarios as sc
from jaxvs.sim.config import MAX_LATENCY, default_sim_config
from jaxvs.sim.posture import DESIRED_POSE

REPORT = np.array([100.0, 100.0, 100.0, 180 / np.pi, 180 / np.pi])


#: One jitted batch of rollouts for the whole module: calls with the same
#: config and shapes (Exp. I and the target at rest) trace and compile once.
_BATCH = jax.jit(jax.vmap(cl.rollout, in_axes=(None, None, None, 0)))


def _rollouts(config, gains, traj, seeds):
    return _BATCH(gains, config, traj, jax.random.split(jax.random.key(0), seeds))


def test_every_law_runs_on_the_paper_arm_unless_asked():
    for law in ("paper", "implicit", "explicit"):
        cfg = default_sim_config(law=law)
        assert cfg.servo_time_constant == actuator.SERVO_TIME_CONSTANT > 0
        assert cfg.latency == actuator.DEFAULT_LATENCY == 1
        assert cfg.stop_band == actuator.STOP_BAND
    assert default_sim_config(controller="pbvs").stop_band == actuator.STOP_BAND
    # "implicit" and "paper" are the same loop but for the law's name.
    from jaxvs.control.smc import IMPLICIT_LAWS

    a, b = default_sim_config(law="implicit"), default_sim_config(law="paper")
    assert {"implicit", "paper"} <= set(IMPLICIT_LAWS)  # one solver
    fields = ("servo_time_constant", "acceleration_time", "latency", "stop_band", "stop_release", "stop_filter", "ik", "robot")
    assert all(getattr(a, f) == getattr(b, f) for f in fields)
    ca, cb = a.controller.config, b.controller.config
    assert (ca.switch, ca.surface_scale, ca.velocity_limit) == (cb.switch, cb.surface_scale, cb.velocity_limit)
    # The ideal arm on request: SimConfig's own defaults.
    ideal = default_sim_config(law="implicit", arm="ideal")
    assert (ideal.servo_time_constant, ideal.acceleration_time, ideal.latency, ideal.stop_band) == (0.0, 0.0, 0, None)
    # An explicit keyword wins over the arm's value.
    assert default_sim_config(law="paper", latency=2).latency == 2
    with pytest.raises(ValueError, match="arm"):
        default_sim_config(arm="perfect")


@pytest.mark.slow
def test_paper_law_exp1_converges_and_stays():
    """Exp. I, Table-1 sat gains, paper sensing: every axis ends inside
    0.5 cm / 1.5 deg (A) / 2 deg (B) and stays there."""
    cfg = default_sim_config(law="paper", switch="sat", sensing="paper")
    tr = _rollouts(cfg, paper_gains("sat"), sc.exp1(), 2)
    es = np.abs(np.asarray(tr.e_true, np.float64)) * REPORT
    tol = np.array([0.5, 0.5, 0.5, 1.5, 2.0])
    out = es > tol
    settle = [max((np.nonzero(o[:, i])[0].max() + 1) / 30 if o[:, i].any() else 0.0 for o in out) for i in range(5)]
    print("Exp. I settling time [s] (x, y, z, A, B):", np.round(settle, 2), "(the paper: about 0.8 s)")
    assert max(settle) < 4.5  # inside the band well before the 5 s run ends, and stays (no later exit)
    assert not np.asarray(tr.stopped).any()
    assert _least_joint_margin_deg(tr) >= 15.0  # every joint keeps 15 deg from its limits


@pytest.mark.slow
def test_paper_law_exp2_tracks_every_move():
    """Exp. II: no loss (safe stop in <= 3 % of frames) and each move's axis
    back within 1 cm / 3 deg within 5 s of the move's start."""
    cfg = default_sim_config(law="paper", switch="sat", sensing="paper")
    tr = _rollouts(cfg, paper_gains("sat"), sc.exp2(jax.random.key(1)), 2)
    assert float(np.asarray(tr.stopped).mean()) <= 0.03
    es = np.abs(np.asarray(tr.e_true, np.float64)) * REPORT
    starts = [t0 for t0, _ in sc.EXP2_TIMING] + [35.0]
    for m, (axis, tol) in enumerate(zip((0, 1, 2, 3, 3, 4), (1.0, 1.0, 1.0, 3.0, 3.0, 3.0))):
        a, b = int(round(starts[m] * 30)), int(round(starts[m + 1] * 30))
        late = np.abs(es[:, a + 5 * 30:b, axis]) > tol
        assert not late.any(), f"move {m} (axis {axis}) not back within {tol} 5 s after it started"
    assert _least_joint_margin_deg(tr) >= 15.0  # every joint keeps 15 deg from its limits


def _least_joint_margin_deg(trace):
    q = np.asarray(trace.q, np.float64)
    lo, hi = np.asarray(RV2AJ.lower), np.asarray(RV2AJ.upper)
    return float(np.rad2deg(np.minimum(q - lo, hi - q)[..., 1:]).min())


@pytest.mark.slow
@pytest.mark.parametrize("law", ["paper", "explicit", "explicit-relative", "pbvs"])
def test_stop_condition_holds_the_arm_at_rest(law):
    """Target at rest near the desired pose, paper sensing, every law on the
    default (paper's) arm: after the start-up no joint moves faster than
    1 deg/s RMS (without the stop condition the estimate noise moved J4 at
    ~28 deg/s RMS), and no joint comes within 10 deg of a limit. ("implicit"
    is "paper"'s command on the same arm, test_every_law_runs_on_the_paper_arm;
    law2 with Table-1 gains is left out: its B wanders 12 deg at rest on the
    ideal arm too, and no stop condition holds a loop that does not settle.)"""
    if law == "pbvs":
        from jaxvs.control import VISP_ADAPTIVE

        cfg, gains = default_sim_config(controller="pbvs", sensing="paper"), VISP_ADAPTIVE
    else:
        cfg, gains = default_sim_config(law=law, switch="sat", sensing="paper"), paper_gains("sat")
    # 5 s, 2 seeds: Exp. I's program (the trajectory is data), compiled once for both.
    traj = sc.static(DESIRED_POSE + np.array([0.002, 0.001, 0.001, 0.005, 0.005, 0.0]), sc.exp1().n_steps)
    tr = _rollouts(cfg, gains, traj, 2)
    qdot = np.rad2deg(np.asarray(tr.qdot, np.float64)[:, 60:, 1:])
    rms = np.sqrt((qdot**2).mean(axis=1))
    assert rms.max() <= 1.0, rms
    assert np.asarray(tr.held)[:, 60:].mean() > 0.9
    assert _least_joint_margin_deg(tr) >= 10.0
    if law != "paper":
        return
    # The metrics count the holds.
    from jaxvs.sim.metrics import run_metrics

    m = run_metrics(jax.tree_util.tree_map(lambda x: x[0], tr), gains, cfg.dt, controller=cfg.controller)
    assert np.all(np.asarray(m["held_fraction"]) > 0.5)


def test_stop_step_hysteresis():
    band = (0.003,) * 3 + (0.01, 0.01)
    st = actuator.stop_init()
    kw = dict(band=band, release=2.0, filter_time=0.0, dt=1 / 30)
    st, held = actuator.stop_step(st, np.full(5, 0.004), True, **kw)
    assert not np.asarray(held)[:3].any()  # outside the band: no hold
    st, held = actuator.stop_step(st, np.full(5, 0.002), True, **kw)
    assert np.asarray(held).all()  # inside: hold
    st, held = actuator.stop_step(st, np.full(5, 0.005), True, **kw)
    assert np.asarray(held)[:3].all()  # between band and release: still holding
    st, held = actuator.stop_step(st, np.full(5, 0.007), True, **kw)
    assert not np.asarray(held)[:3].any()  # past release x band: resumes


def test_servo_step_is_a_first_order_lag_within_limits():
    tau, dt = 0.05, 1 / 30
    speed = np.full(6, 10.0)
    v = np.zeros(6)
    for k in range(1, 10):
        v = np.asarray(actuator.servo_step(v, np.ones(6), dt, tau, speed, 0.0))
        np.testing.assert_allclose(v, 1.0 - math.exp(-k * dt / tau), rtol=1e-5)
    # Acceleration bound: speed / acceleration_time per second.
    v = np.asarray(actuator.servo_step(np.zeros(6), np.full(6, 5.0), dt, 0.0, speed, 0.2))
    np.testing.assert_allclose(v, dt * 10.0 / 0.2, rtol=1e-6)
    # Speed bound.
    v = np.asarray(actuator.servo_step(np.zeros(6), np.full(6, 50.0), dt, 0.0, speed, 0.0))
    np.testing.assert_allclose(v, 10.0)


@pytest.mark.parametrize("latency", [0, 1, 2])
@pytest.mark.parametrize("servo", [0.0, 0.7, 1.5, 3.0])
def test_rho_max_matches_the_sampled_recursion(latency, servo):
    """discrete_rho_max against the scalar loop it describes, simulated."""
    rho_max = discrete_rho_max(latency, servo)
    a = math.exp(-1.0 / servo) if servo else 0.0

    def final(rho, n=4000):
        e, v, u = [1.0] * (latency + 1), 0.0, [0.0] * (latency + 1)
        for _ in range(n):
            u.append(rho * e[-1])
            v = a * v + (1 - a) * u[-1 - latency]
            e.append(e[-1] - v)
        return abs(e[-1])

    assert final(0.97 * rho_max) < 1e-3
    assert not final(1.03 * rho_max) < 1.0  # grows (to inf or nan)


@pytest.mark.slow
def test_discrete_condition_predicts_the_delayed_servo_loop():
    """The 30 Hz condition with the servo lag, against the closed loop: the
    explicit sat law in its layer (a static target 1.5 mm off, no pixel
    noise) converges at 0.8 x rho_max and keeps oscillating at 1.25 x,
    where rho_max with a 50 ms servo and no latency is 3.1x the ideal arm's 2."""
    tau = 0.05
    cfg = default_sim_config(law="explicit", switch="sat", pixel_sigma=0.0, arm="ideal", servo_time_constant=tau)
    rho_max = discrete_rho_max(0, tau / cfg.dt)
    assert rho_max > 2.0
    eps = 0.2  # cm/s: in the layer for |e| < 2 mm
    gains = []
    for f in (0.8, 1.25):
        beta = f * rho_max * eps / (cfg.dt * 100.0 * 1.0)
        gains.append(Gains.create(lambda_=1.0, beta0=beta - 0.1, eps=eps, phi=0.1))
    margin = [float(np.asarray(discrete_margin(g, cfg.dt, "explicit", latency=0, servo_time_constant=tau))[0]) for g in gains]
    assert margin[0] > 0 > margin[1]
    np.testing.assert_allclose(np.asarray(discrete_loop_gain(gains[0], cfg.dt, "explicit"))[0], 0.8 * rho_max, rtol=1e-6)
    stacked = jax.tree_util.tree_map(lambda *x: np.stack(x), *gains)
    traj = sc.static(DESIRED_POSE + np.array([0.0015, 0, 0, 0, 0, 0]), 150)
    tr = jax.jit(jax.vmap(lambda g: cl.rollout(g, cfg, traj, jax.random.key(0))))(stacked)
    tail = np.abs(np.asarray(tr.e_true, np.float64)[:, -30:, 0]).max(axis=1)
    assert tail[0] < 1e-4, tail  # stable: converged
    assert tail[1] > 5e-4, tail  # unstable: still swinging at the end


def test_gain_limits_allow_for_the_servo():
    lim = GainLimits(beta_max=(0.5,) * 5, dt=1 / 30, law="paper", latency=1, servo_time_constant=0.05)
    assert lim.rho_allowed == pytest.approx(discrete_rho_max(1, 1.5) * 0.5)
    assert lim.as_dict()["servo_time_constant"] == 0.05


def test_servo_lag_is_a_mismatch_range():
    faults, _ = Mismatch(servo_lag=(0.5, 2.0)).sample(jax.random.key(0), 64)
    lag = np.asarray(faults.servo_lag_scale)
    assert lag.shape == (64,) and lag.min() >= 0.5 and lag.max() <= 2.0 and lag.std() > 0.2
    # The other draws are those of the same mismatch without it.
    f0, _ = Mismatch().sample(jax.random.key(0), 8)
    f1, _ = Mismatch(servo_lag=(0.5, 2.0)).sample(jax.random.key(0), 8)
    np.testing.assert_array_equal(np.asarray(f0.latency), np.asarray(f1.latency))


@pytest.mark.parametrize("kwargs, name", [
    (dict(servo_time_constant=-0.01), "servo_time_constant"),
    (dict(servo_time_constant=float("nan")), "servo_time_constant"),
    (dict(acceleration_time=-1.0), "acceleration_time"),
    (dict(stop_band=(-0.001, 0.003, 0.003, 0.01, 0.01)), "stop_band"),
    (dict(stop_band=(0.003, 0.003)), "stop_band"),
    (dict(stop_band=actuator.STOP_BAND, stop_release=0.5), "stop_release"),
    (dict(stop_filter=-0.1), "stop_filter"),
    (dict(latency=MAX_LATENCY + 1), "latency"),
])
def test_bad_arm_settings_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        default_sim_config(**kwargs)


def test_bad_servo_lag_fault_names_the_field():
    with pytest.raises(ValueError, match="servo_lag_scale"):
        Faults(servo_lag_scale=-1.0)
    with pytest.raises(ValueError, match="servo_lag"):
        Mismatch(servo_lag=(2.0, 1.0))


def test_tuning_the_paper_law_keeps_the_condition_of_its_arm():
    """TuneConfig() tunes on the paper's arm (any law), and its gain set
    keeps the 30 Hz condition of that arm's latency and servo lag; with
    arm="ideal" the set is the ideal arm's."""
    from tuning import TuneConfig
    from tuning import gain_limits

    paper, _ = gain_limits(TuneConfig(law="paper", beta_max=(0.5,) * 5))
    assert (paper.latency, paper.servo_time_constant) == (actuator.DEFAULT_LATENCY, actuator.SERVO_TIME_CONSTANT)
    assert paper.rho_allowed == pytest.approx(discrete_rho_max(1, actuator.SERVO_TIME_CONSTANT * 30) * (1 - paper.min_margin))
    implicit, _ = gain_limits(TuneConfig(law="implicit", beta_max=(0.5,) * 5))
    assert implicit.rho_allowed == pytest.approx(paper.rho_allowed)
    ideal, _ = gain_limits(TuneConfig(law="implicit", arm="ideal", beta_max=(0.5,) * 5))
    assert (ideal.latency, ideal.servo_time_constant) == (0, 0.0) and ideal.rho_allowed == pytest.approx(2 * (1 - ideal.min_margin))


def test_the_runtime_runs_the_paper_law_with_its_stop_condition_and_no_simulated_arm(tmp_path):
    """A gains file for law "paper": the runtime's frame step keeps the stop
    condition and simulates no servo and no latency (the real arm has both)."""
    from jaxvs import io
    from jaxvs.runtime import Servo

    from jaxvs.control import make_controller

    path = io.save_gains(tmp_path / "paper.json", paper_gains("sat"), controller=make_controller("smc", law="paper"))
    servo = Servo(path, allow_unlimited=True)
    assert servo.config.controller.config.law == "paper" and servo.config.stop_band == actuator.STOP_BAND
    assert (servo.config.latency, servo.config.servo_time_constant, servo.config.acceleration_time) == (0, 0.0, 0.0)


def test_the_arm_and_a_servo_lag_range_change_the_tune_hash():
    """A tuning run's record names its model: the arm and the servo-lag
    range are in the config hash, and a bad arm name is refused."""
    from tuning import TuneConfig
    from tuning import config_hash

    base = config_hash(TuneConfig())
    assert config_hash(TuneConfig(arm="ideal")) != base
    assert config_hash(TuneConfig(mismatch=Mismatch(servo_lag=(0.5, 2.0)))) != config_hash(TuneConfig(mismatch=Mismatch()))
    with pytest.raises(ValueError, match="TuneConfig.arm"):
        TuneConfig(arm="perfect")
