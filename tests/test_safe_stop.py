"""The safe stop: no motion on a pose that was never measured or is too old,
and runs whose target was lost flagged, not averaged in."""

import jax
import numpy as np
import pytest

from jaxvs import control as C
from jaxvs import sim
from jaxvs.robot import rv2aj
from jaxvs.sim import metrics as M
from jaxvs.sim import scenarios as S

N = 60  # frames (2 s)
DT = 1.0 / 30.0


@pytest.fixture(scope="module")
def run():
    return jax.jit(sim.rollout)


def _burst(length, start=10):
    return sim.Faults(occlusion_start=start, occlusion_length=length, occluded_markers=4)


@pytest.mark.slow
def test_target_never_seen_never_moves_the_robot(run):
    """The target behind the camera: no frame has a marker. Before, the
    estimator's all-zero pose drove u_z = 0.18 m/s on no data."""
    traj = S.static([0.0, 0.0, -0.28, 0.0, 0.0, 0.0], N)
    tr = run(C.paper_gains("sat"), sim.default_sim_config(), traj, jax.random.key(0))
    assert not np.any(np.asarray(tr.measured))
    assert np.all(np.asarray(tr.stopped))
    assert np.all(np.asarray(tr.u) == 0.0) and np.all(np.asarray(tr.qdot) == 0.0)
    np.testing.assert_array_equal(np.asarray(tr.q), np.tile(np.asarray(rv2aj.HOME, np.float32), (N, 1)))
    res = sim.evaluate(C.paper_gains("sat"), sim.default_sim_config(), traj, jax.random.split(jax.random.key(1), 3),
                       check_reach=False)  # (the reach check would refuse it first: the robot cannot turn round)
    assert not np.any(res.valid)
    assert res.aggregate["n_target_lost"] == 3 and res.aggregate["n_diverged"] == 0 and res.aggregate["n_valid"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("latency", [0, 2])
def test_lost_target_stops_after_the_configured_frames_and_resumes(run, latency):
    """All markers hidden for frames 10-29: the command is zero and the
    joints hold from the 4th lost frame (stop_after_lost = 3) until
    reacquire_frames (3) frames in a row are seen again: the servo moves on
    the third; before and after, it moves. With latency the queued commands
    are dropped too."""
    cfg = sim.default_sim_config(faults=_burst(20), latency=latency)
    tr = run(C.paper_gains("sat"), cfg, S.exp1(N / 30.0), jax.random.key(0))
    measured, stopped = np.asarray(tr.measured), np.asarray(tr.stopped)
    assert not np.any(measured[10:30]) and np.all(measured[30:])
    expected = np.zeros(N, bool)
    expected[10 + sim.config.STOP_AFTER_LOST:30 + sim.config.REACQUIRE_FRAMES - 1] = True
    np.testing.assert_array_equal(stopped, expected)
    u, q = np.asarray(tr.u), np.asarray(tr.q)
    # Stopped, nothing is commanded; the arm's servo (50 ms lag) brings the
    # joints to rest from the speed they had: each frame slower, and still
    # within 0.3 s (q[k] is the joints at the start of frame k).
    assert np.all(u[stopped] == 0.0) and np.all(np.asarray(tr.qdot_command)[stopped] == 0.0)
    speed = np.abs(np.asarray(tr.qdot, np.float64))[stopped]
    assert np.all(speed[1:] <= speed[:-1] + 1e-9)
    np.testing.assert_allclose(q[23:31], np.tile(q[22], (8, 1)), atol=1e-4)  # [rad]: what is left of the coast
    assert np.all(np.abs(u[:10 + latency]).sum(-1)[latency:] > 0)  # moving before the loss
    assert np.abs(u[30 + latency:]).sum() > 0  # and after it
    # A shorter gap than the threshold does not stop the servo.
    tr2 = run(C.paper_gains("sat"), sim.default_sim_config(faults=_burst(3)), S.exp1(N / 30.0), jax.random.key(0))
    assert not np.any(np.asarray(tr2.stopped))


@pytest.mark.slow
def test_runs_lost_for_more_than_half_the_frames_are_flagged(run):
    g, traj, keys = C.paper_gains("sat"), S.exp1(N / 30.0), jax.random.split(jax.random.key(2), 2)
    short = sim.evaluate(g, sim.default_sim_config(faults=_burst(20)), traj, keys)  # 20 of 60 frames lost
    assert short.aggregate["n_valid"] == 2 and np.all(short.per_run["frames_lost"] == 20)
    long = sim.evaluate(g, sim.default_sim_config(faults=_burst(45, start=5)), traj, keys)  # 45 of 60
    assert long.aggregate["n_valid"] == 0 and long.aggregate["n_target_lost"] == 2
    assert not np.any(long.valid)
    # The stored-trace metrics apply the same rule, with the fraction configurable.
    tr = run(g, sim.default_sim_config(faults=_burst(20)), traj, keys[0])
    assert not bool(M.run_metrics(tr, g, DT, controller=C.SMC())["target_lost"])
    assert bool(M.run_metrics(tr, g, DT, controller=C.SMC(), config=M.MetricsConfig(max_lost_fraction=0.25))["target_lost"])


def test_bad_stop_settings_are_refused():
    with pytest.raises(ValueError, match="stop_after_lost"):
        sim.default_sim_config(stop_after_lost=-1)
    with pytest.raises(ValueError, match="max_lost_fraction"):
        sim.MetricsConfig(max_lost_fraction=1.5)
