"""The closed loop: the paper's experiments, batched evaluation, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvs import control as C
from jaxvs import sim
from jaxvs.sim import metrics as M
from jaxvs.sim import scenarios as S
from jaxvs.sim.posture import DESIRED_POSE
from jaxvs import tables

SCALE = M.REPORT_SCALE
DT = 1.0 / 30.0


@pytest.fixture(scope="module")
def run():
    return jax.jit(sim.rollout)


def _final(trace, seconds=0.5):
    k = int(seconds / DT)
    return np.abs(np.asarray(trace.e_true)[-k:]).mean(0) * SCALE


def _numpy_metrics(tr, g, dt, c, cfg=M.MetricsConfig()):
    """The metrics of a stored trace, written out in NumPy from their definitions."""
    from jaxvs.robot import rv2aj

    err = np.abs(np.asarray(tr.e_true, float)) * SCALE
    n = err.shape[0]
    outside = err > np.asarray(cfg.settle_tolerance)
    last_out = np.array([np.flatnonzero(col).max() if col.any() else -1 for col in outside.T])
    settle = np.where(last_out + 1 >= n, np.inf, (last_out + 1) * dt)
    S, u, q = (np.asarray(x, float) for x in (tr.S, tr.u, tr.q))
    inside = np.abs(S) <= np.asarray(g.eps)
    reach = np.array([np.argmax(col) * dt if col.any() else np.inf for col in inside.T])
    V_dot = np.gradient(0.5 * S**2, dt, axis=0)
    layer_out = np.abs(S) >= np.asarray(g.eps)
    viol = layer_out & (V_dot > -np.asarray(c) * np.asarray(g.lambda_) * np.asarray(g.beta0) * np.abs(S))
    window = max(1, int(round(cfg.final_window / dt)))
    return dict(settling_time=settle, rms_error=np.sqrt((err**2).mean(0)), final_error=err[-window:].mean(0),
                reaching_time=reach, chattering=np.abs(np.diff(u, axis=0)).sum(0),
                lyapunov_violation=np.where(layer_out.sum(0) > 0, viol.sum(0) / np.maximum(layer_out.sum(0), 1), 0.0),
                peak_velocity=np.abs(u).max(0), frames_lost=(~np.asarray(tr.measured)).sum(),
                joint_limit_margin=np.minimum(q - rv2aj.LOWER_LIMITS, rv2aj.UPPER_LIMITS - q).min())


@pytest.mark.slow
def test_metrics_match_their_numpy_definitions(run):
    """run_metrics (the accumulator that the streaming evaluation also runs)
    against the metrics written out in NumPy on the same stored traces: the
    implicit law, and the explicit one (chattering, V-dot violations)."""
    g = C.paper_gains("sat")
    for law in ("implicit", "explicit"):
        tr = run(g, sim.default_sim_config(law=law), S.exp1(5.0), jax.random.key(0))
        ours = jax.device_get(M.run_metrics(tr, g, DT, controller=C.SMC()))
        ref = _numpy_metrics(tr, g, DT, C.PAPER_SURFACE_SCALE)
        for name, value in ref.items():
            np.testing.assert_allclose(ours[name], value, rtol=2e-5, atol=1e-6, err_msg=f"{law} {name}")
        if law == "explicit":
            assert np.asarray(ref["lyapunov_violation"]).max() > 0 and np.isfinite(ref["reaching_time"]).any()


def test_exp1_sat_converges_and_reports_settling(run):
    traj = S.exp1(5.0)
    g = C.paper_gains("sat")
    tr = run(g, sim.default_sim_config(), traj, jax.random.key(0))
    final = _final(tr)
    m = M.run_metrics(tr, g, DT, controller=C.SMC())
    print("Exp. I sat (implicit): final |e| [cm, deg]", np.round(final, 3), "settling [s]", np.round(np.asarray(m["settling_time"]), 2))
    assert np.all(final[:3] < 0.5) and final[3] < 1.5 and final[4] < 2.0
    assert np.all(np.asarray(tr.measured))
    # The paper-like explicit law: the paper's S_x = c (e_dot_hat + lambda e)
    # enters the boundary layer within 2 s (paper: about 0.2 s, on cleaner
    # velocity estimates than Table 2's sensing gives ours). On the ideal
    # arm: with the paper arm's frame of latency Table 1's explicit sat
    # gains are outside the 30 Hz condition (rho 1.53 > 1; docs/paper-law.md).
    tr_exp = run(g, sim.default_sim_config(law="explicit", arm="ideal"), traj, jax.random.key(0))
    S_x = np.abs(np.asarray(tr_exp.S)[:, 0])
    t_reach = np.argmax(S_x <= 0.5) * DT
    print("explicit sat: |S_x| <= eps at", round(t_reach, 3), "s; final |e|", np.round(_final(tr_exp), 3))
    assert S_x[0] > 0.5 and t_reach < 2.0
    # Reaching is measured on the paper's S, not on the implicit law's
    # post-command S(u), which sits in the layer from the first frame whenever
    # the command is unsaturated (the old artefact: reaching time 0 on x).
    assert abs(float(np.asarray(tr.S_control)[0, 0])) <= float(g.eps[0])
    assert abs(float(np.asarray(tr.S)[0, 0])) > 10 * float(g.eps[0])  # c lambda e_x = 9 cm/s
    assert float(m["reaching_time"][0]) > 0.0
    # One shared beta in m/s and rad/s caps rotation at beta rad/s (13 deg/s):
    # the 25 deg A move cannot close in the paper's 0.8 s.
    u_A = np.abs(np.asarray(tr.u)[:15, 3])
    assert np.all(u_A <= 0.23 + 1e-6) and u_A.max() > 0.22
    assert float(m["settling_time"][3]) > 0.8


@pytest.mark.slow
@pytest.mark.parametrize("law", ["explicit", "implicit"])
def test_exp1_sign_law_converges(run, law):
    tr = run(C.paper_gains("sign"), sim.default_sim_config(law=law, switch="sign"), S.exp1(5.0), jax.random.key(1))
    final = _final(tr)
    print(f"Exp. I sign ({law}): final |e| [cm, deg]", np.round(final, 3))
    # The explicit sign law never settles on the paper's arm: it chatters in a
    # band, measured (mean |e| over the last 0.5 s, 16 seeds) at up to 1.22 cm
    # and 2.48 deg; the implicit one settles.
    if law == "explicit":
        assert np.all(final[:3] < 1.5) and final[3] < 2.0 and final[4] < 3.0
    else:
        assert np.all(final[:3] < 0.5) and final[3] < 2.0 and final[4] < 2.5


def test_exp2_every_move_tracked_within_5_s(run):
    traj = S.exp2()
    tr = run(C.paper_gains("sat"), sim.default_sim_config(), traj, jax.random.key(0))
    # Table 3's definition of "tracked" (jaxvs.paper, what jaxvs reproduce reports).
    from jaxvs.paper import TRACKED_TOLERANCE, smoothed_error, tracked_at

    smooth = smoothed_error(tr, DT)
    last_start = {axis: t for (axis, _, _, _), (t, _) in zip(S.EXP2_MOVES, S.EXP2_TIMING)}  # A moves twice
    for axis, t0, t_paper, _ in S.EXP2_MOVES:
        i = "xyzAB".index(axis)
        t0 = last_start[axis]
        tracked = tracked_at(smooth, DT, axis, t0, 6.0)
        print(f"{axis}: moves at {t0} s, tracked at {tracked:.2f} s (paper: {t_paper} s)")
        assert tracked <= t0 + 5.0
        k5 = int((t0 + 5.0) / DT)
        assert np.all(np.abs(smooth[k5:k5 + 30, i]) <= TRACKED_TOLERANCE[i])


def test_frame_drops_and_latency_still_converge(run):
    cfg = sim.default_sim_config(frame_drop_prob=0.3, latency=1)
    tr = run(C.paper_gains("sat"), cfg, S.exp1(5.0), jax.random.key(2))
    measured = np.asarray(tr.measured).mean()
    assert 0.6 < measured < 0.8
    final = _final(tr)
    assert np.all(final[:3] < 1.0) and final[3] < 2.0 and final[4] < 3.0


def _random_batch(n, steps, seed=0):
    return S.random_smooth_batch(jax.random.split(jax.random.key(seed), n), steps)


@pytest.mark.slow
def test_evaluate_batch_equals_single_rollouts_and_compiles_once():
    """In float64 so that "equal" can be tight (measured: 4e-10 apart). This
    test found a real bug: the planar cold start was decided by whether the
    target points were traced, so jit-argument configs started differently.
    (32 runs: each run is its own program lane, so batch size adds nothing
    but time.)"""
    n = 32
    with jax.enable_x64(True):
        trajs = _random_batch(n, 45)
        trajs = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), trajs)
        keys = jax.random.split(jax.random.key(3), n)
        g = C.paper_gains("sat")
        cfg = sim.default_sim_config(desired_pose=DESIRED_POSE)
        before = sim.monte_carlo.trace_count()
        res = sim.evaluate(g, cfg, trajs, keys)
        res2 = sim.evaluate(g, cfg, trajs, jax.random.split(jax.random.key(4), n))
        assert sim.monte_carlo.trace_count() - before == 1  # one compile for the shape
        assert res.aggregate["n_valid"] == n
        # In chunks of 12 (12 + 12 + 8, the last padded): one more compile,
        # for the chunk shape, and the one-call results (float64: batch sizes
        # round differently in float32 and the loop amplifies it, ~0.5 %).
        chunked = sim.evaluate(g, cfg, trajs, keys, chunk_size=12, progress=True)
        assert sim.monte_carlo.trace_count() - before == 2
        assert chunked.valid.tolist() == res.valid.tolist() and chunked.aggregate["n_runs"] == n
        for name in M.METRIC_NAMES + ("finite", "diverged", "target_lost", "frames_lost"):
            np.testing.assert_allclose(chunked.per_run[name], res.per_run[name], rtol=1e-7, atol=1e-9, err_msg=name)
        assert not np.allclose(res.per_run["rms_error"], res2.per_run["rms_error"])  # other seeds, other noise
        single = jax.jit(lambda t, k: M.run_metrics(sim.rollout(g, cfg, t, k), g, DT, controller=cfg.controller))
        for i in range(0, n, 5):
            one = single(jax.tree_util.tree_map(lambda x: x[i], trajs), keys[i])
            # evaluate accumulates the metrics in the scan; run_metrics works on
            # the stored trace: the two must agree on every metric.
            for name in M.METRIC_NAMES + ("finite", "diverged", "target_lost"):
                np.testing.assert_allclose(res.per_run[name][i], np.asarray(one[name]), rtol=1e-7, atol=1e-9, err_msg=name)


@pytest.mark.slow
def test_divergent_run_is_flagged_and_does_not_poison_the_batch():
    trajs = _random_batch(8, 30, seed=5)
    keys = jax.random.split(jax.random.key(6), 8)
    g = C.paper_gains("sat")
    cfg = sim.default_sim_config()
    clean = sim.evaluate(g, cfg, trajs, keys)
    bad_world = np.array(trajs.world_poses)
    bad_world[3, 10:] = np.nan  # the target pose of run 3 becomes NaN mid-run
    poisoned = sim.evaluate(g, cfg, S.Trajectory(world_poses=bad_world, initial_relative=trajs.initial_relative), keys)
    assert poisoned.valid.tolist() == [True] * 3 + [False] + [True] * 4
    assert poisoned.aggregate["n_invalid"] == 1
    others = np.arange(8) != 3
    for name in ("rms_error", "chattering", "final_error"):
        np.testing.assert_array_equal(poisoned.per_run[name][others], clean.per_run[name][others])


def test_chunk_rule_follows_device_memory_and_refuses_bad_sizes():
    class FakeGPU:
        def memory_stats(self):
            return {"bytes_limit": 80 * 2**30}

    MC = sim.monte_carlo
    per_run = MC.run_memory_bytes(300)
    assert per_run == 2 * (16 * 1024 + 48 * 300)
    assert MC.chunk_runs(10**6, 300, devices=[FakeGPU()]) == (80 * 2**30 // 4) // per_run  # a quarter of 80 GiB
    assert MC.chunk_runs(10**8, 300, devices=[FakeGPU()] * 4) == 4 * ((80 * 2**30 // 4) // per_run)
    assert MC.chunk_runs(10, 300, devices=[FakeGPU()] * 4) == 12  # the batch, padded to the devices
    assert MC.chunk_runs(10**6, 300) <= 4096  # CPU: small chunks, a progress bar that moves
    assert MC.chunk_runs(10**6, 300, streaming=False, devices=[FakeGPU()]) < MC.chunk_runs(10**6, 300, devices=[FakeGPU()])
    assert MC.chunk_runs(100, 300, chunk_size=7) == 7
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="chunk_size"):
            MC.chunk_runs(100, 300, chunk_size=bad)
    with pytest.raises(ValueError, match="multiple of the 4 devices"):
        MC.chunk_runs(100, 300, devices=[FakeGPU()] * 4, chunk_size=6)
    with pytest.raises(ValueError, match="at least one run"):
        sim.evaluate(C.paper_gains(), sim.default_sim_config(), S.exp1(1.0), jax.random.split(jax.random.key(0), 0))


def test_bad_input():
    with pytest.raises(ValueError, match="scenario"):
        S.make("exp3")
    with pytest.raises(ValueError, match="at least one frame"):  # was an IndexError from inside init
        sim.rollout(C.paper_gains(), sim.default_sim_config(),
                    S.Trajectory(world_poses=np.zeros((0, 6), np.float32), initial_relative=S.EXP1_INITIAL), jax.random.key(0))
    with pytest.raises(ValueError, match="latency"):
        sim.default_sim_config(latency=11)
    with pytest.raises(ValueError, match="frame_drop_prob"):
        sim.default_sim_config(frame_drop_prob=1.5)
    with pytest.raises(ValueError, match="keys"):
        sim.evaluate(C.paper_gains("sat"), sim.default_sim_config(), _random_batch(2, 10), jax.random.split(jax.random.key(0), 3))
    with pytest.raises(ValueError, match="equal lengths"):
        S.stack([S.exp1(1.0), S.exp1(2.0)])


# ---------------------------------------------------------------- classical PBVS baseline


def test_pbvs_converges_exponentially_at_rate_lambda():
    """Noise-free static target (Exp. I start), constant gain 0.5: |e| decays
    as (1 - lambda T)^k at 30 Hz, i.e. at rate -ln(1 - lambda T) / T = 0.504 /s.
    Measured slopes of log |e| over 1-6 s: x 0.504, z 0.503, A 0.505; y decays
    faster (0.62) and B starts at 0, so those two are not checked."""
    cfg = sim.default_sim_config(controller="pbvs", pixel_sigma=0.0)
    tr = jax.jit(sim.rollout)(C.PBVSGains.constant(0.5), cfg, S.exp1(8.0), jax.random.key(0))
    e = np.abs(np.asarray(tr.e_true))
    t = np.arange(e.shape[0]) * DT
    expected = -np.log(1 - 0.5 * DT) / DT
    for i in (0, 2, 3):
        m = (t > 1) & (t < 6)
        slope = -np.polyfit(t[m], np.log(e[m, i]), 1)[0]
        assert abs(slope - expected) < 0.05 * expected, (i, slope)


def test_controller_must_match_params_type():
    with pytest.raises(ValueError, match="PBVSGains"):
        jax.jit(sim.rollout)(C.paper_gains(), sim.default_sim_config(controller="pbvs"), S.exp1(0.2), jax.random.key(0))
    with pytest.raises(ValueError, match="controller"):
        sim.default_sim_config(controller="ibvs")


@pytest.mark.slow
def test_comparison_comes_from_runs_with_the_same_seeds():
    from jaxvs.sim import compare as K

    trajs = _random_batch(3, 45, seed=2)
    keys = jax.random.split(jax.random.key(9), 3)
    controllers = K.default_controllers()
    res = K.compare_controllers(controllers, {"random": (trajs, keys)})["random"]
    assert list(res) == ["SMC (Table 1)", "PBVS (0.5)", "PBVS (4/0.4/30)"]
    # Each row is the runs' own traces with the same keys (recomputed here in
    # NumPy from stored rollouts, not from the evaluation's accumulator).
    for name, (params, cfg) in controllers.items():
        traces = jax.jit(jax.vmap(sim.rollout, in_axes=(None, None, 0, 0)))(params, cfg, trajs, keys)
        e_cm = np.asarray(traces.e_true, float) * SCALE
        rms = np.sqrt(np.mean(e_cm**2, axis=1))  # (runs, 5) over the frames
        u = np.asarray(traces.u, float)
        assert res[name]["rms_position_cm"] == pytest.approx(np.mean(np.linalg.norm(rms[:, :3], axis=-1)), rel=1e-4)
        assert res[name]["chattering"] == pytest.approx(np.mean(np.abs(np.diff(u, axis=1)).sum((1, 2))), rel=1e-4)
    assert res["SMC (Table 1)"]["rms_position_cm"] != res["PBVS (0.5)"]["rms_position_cm"]
    text = tables.format_comparison({"random": res})
    assert "PBVS (4/0.4/30)" in text and "same seeds" in text and "end with the target still moving" in text
    assert "still moving" not in tables.format_comparison({"exp1": res})  # Exp. I's target is at rest


@pytest.mark.slow
def test_frame_drops_never_poison_the_cold_start():
    """Regression: with 10 % frame drops, 3 of 64 runs went NaN in the first
    frames because the cold-start frame itself could be dropped (no markers,
    no pose). The loop now starts on a detected frame."""
    keys = jax.random.split(jax.random.key(6), 64)
    cfg = sim.default_sim_config(frame_drop_prob=0.1)
    res = sim.evaluate(C.paper_gains("sat"), cfg, S.stack([S.exp1(1.0)] * 64), keys)
    assert res.aggregate["n_valid"] == 64
    assert np.all(np.isfinite(res.per_run["rms_error"]))
    assert res.aggregate["frames_lost"] > 0  # frames were dropped after the start


# ---------------------------------------------------------------- faults and robustness


@pytest.mark.slow
def test_outlier_gating_keeps_pose_error_within_2x_of_clean():
    """5 % of marker detections jump 20-100 px. Measured (32 random runs, 5 s,
    0.12 px noise): true-error RMS x/y/z/A/B clean 1.00/0.70/1.77 cm
    3.29/1.90 deg; gated with outliers within 2x of it. Without the
    per-marker gate the frame gate alone refuses most outlier frames
    (1.01/0.72/1.82/3.39/2.66: B 1.4x); with neither, the filter fuses them."""
    from jaxvs import estimation as E
    from jaxvs.estimation.gate import FrameGate

    trajs = _random_batch(32, 150, seed=5)
    keys = jax.random.split(jax.random.key(6), 32)
    g = C.paper_gains("sat")

    def rms(gate, p):
        # The ideal arm passes the estimate's errors straight to the camera
        # (the paper arm's lag and stop condition smooth part of them away).
        est = E.default_estimator_config(gate=gate, frame_gate=FrameGate(enabled=gate is not None))
        cfg = sim.default_sim_config(sensing="ideal", arm="ideal", estimator=est, faults=sim.Faults(outlier_prob=p))
        res = sim.evaluate(g, cfg, trajs, keys)
        # A random corner of the new (camera-down) workspace can take the
        # target out of view or a joint to its limit: allow 2 of 32 flagged.
        assert res.aggregate["n_valid"] >= 30
        return np.asarray(res.aggregate["rms_error"])

    clean, gated, ungated = rms(E.cascade.GATE_CHI2_2DOF_999, 0.0), rms(E.cascade.GATE_CHI2_2DOF_999, 0.05), rms(None, 0.05)
    assert np.all(gated <= 2.0 * clean), (gated, clean)
    assert np.any(ungated > 2.0 * clean), (ungated, clean)  # with neither gate the filter fails


@pytest.mark.slow
def test_fault_options_change_what_the_camera_sees():
    tr = S.exp1(1.0)
    run = jax.jit(sim.rollout)
    g = C.paper_gains("sat")
    key = jax.random.key(0)
    base = run(g, sim.default_sim_config(), tr, key)
    occl = run(g, sim.default_sim_config(faults=sim.Faults(occlusion_start=5, occlusion_length=10, occluded_markers=4)), tr, key)
    measured = np.asarray(occl.measured)
    assert not measured[5:15].any() and measured[:5].all() and measured[15:].all()  # a 10-frame burst, then back
    # Calibration and hand-eye errors bias the estimate, not the true pose: final est - true error grows.
    mis = run(g, sim.default_sim_config(faults=sim.Faults(focal_error=0.05, mount_error=np.array([0.005, 0, 0, 0, 0, 0.02], np.float32))), tr, key)
    bias = lambda t: np.abs(np.asarray(t.e_est - t.e_true)[-10:]).mean(0)  # noqa: E731
    assert bias(mis)[0] > 3 * bias(base)[0]
    for bad, match in ((dict(outlier_prob=1.5), "outlier_prob"), (dict(focal_error=np.nan), "focal_error"),
                       (dict(mount_error=np.zeros(5)), "mount_error"), (dict(outlier_min_px=50.0, outlier_max_px=10.0), "outlier_max_px")):
        with pytest.raises(ValueError, match=match):
            sim.Faults(**bad)


@pytest.mark.slow
def test_multi_frame_latency_delays_the_command_by_that_many_frames():
    tr = S.exp1(1.0)
    run = jax.jit(sim.rollout)
    g = C.paper_gains("sat")
    base = run(g, sim.default_sim_config(pixel_sigma=0.0, latency=0), tr, jax.random.key(0))
    late = run(g, sim.default_sim_config(pixel_sigma=0.0, latency=3), tr, jax.random.key(0))
    u0, u3 = np.asarray(base.u), np.asarray(late.u)
    assert np.all(u3[:3] == 0.0)  # nothing executes before the first command arrives
    np.testing.assert_allclose(u3[3], u0[0], rtol=1e-5, atol=1e-7)  # the first command, 3 frames late


@pytest.mark.slow
def test_robustness_report_runs_each_level_on_the_same_runs():
    from jaxvs.sim import robustness as R

    rep = R.robustness_report({"Table 1": C.paper_gains("sat")}, sim.default_sim_config(), runs=2, duration=1.0,
                              faults=["outliers"], progress=False)
    levels = rep["outliers"]
    assert list(levels) == [label for label, _ in R.FAULT_LEVELS["outliers"]]
    for row in levels.values():
        r = row["Table 1"]
        assert r["n_runs"] == 2 and 0.0 <= r["success_rate"] <= 1.0 and np.isfinite(r["rms_position_cm"])
        assert 0.0 <= r["lyapunov_violation"] <= 1.0
    assert levels["10%"]["Table 1"]["rms_position_cm"] != levels["0%"]["Table 1"]["rms_position_cm"]
    assert "outliers" in tables.format_robustness(rep)
    with pytest.raises(ValueError, match="unknown faults"):
        R.robustness_report({"Table 1": C.paper_gains("sat")}, sim.default_sim_config(), faults=["gremlins"])


def test_the_robustness_table_never_cuts_a_gains_sets_name():
    row = {"success_rate": 0.5, "rms_position_cm": 1.25, "lyapunov_violation": 0.125}
    names = ("Table 1 (sat)", "tuned (a_long_folder_name/tuned_gains.json)")
    text = tables.format_robustness({"outliers": {"0%": {n: row for n in names}, "10%": {n: row for n in names}}})
    head, first = text.splitlines()[1:3]
    assert all(n in head for n in names) and len(head) == len(first.rstrip()) + 2
    assert first.split() == ["outliers", "0%"] + ["50%", "1.25", "0.125"] * 2


def _dot_precisions(closed_jaxpr) -> list:
    """The precision parameter of every dot_general in a jaxpr, walking into
    every sub-jaxpr (scan / while / cond bodies, pjit, custom_jvp / vjp)."""
    found = []

    def walk(jaxpr):
        for eqn in jaxpr.eqns:
            if eqn.primitive.name == "dot_general":
                found.append(eqn.params["precision"])
            for value in eqn.params.values():
                for sub in value if isinstance(value, (tuple, list)) else (value,):
                    if hasattr(sub, "eqns"):  # a Jaxpr
                        walk(sub)
                    elif hasattr(sub, "jaxpr") and hasattr(sub.jaxpr, "eqns"):  # a ClosedJaxpr
                        walk(sub.jaxpr)

    walk(closed_jaxpr.jaxpr)
    return found


@pytest.mark.slow
def test_loop_and_estimator_trace_every_matmul_at_full_float32_precision():
    """On GPUs XLA's default would run float32 products in TF32 (the UKO/KF
    diverges there: 31 cm vs 0.67 cm tracking RMS on an H100). The jaxpr of
    the loop, traced under the default config, must ask for HIGHEST on every
    dot_general -- checkable on CPU."""
    from jax.lax import Precision

    cfg = sim.default_sim_config()
    traj = S.exp1(0.2)
    highest = (Precision.HIGHEST, Precision.HIGHEST)
    dots = _dot_precisions(jax.make_jaxpr(lambda k: sim.rollout(C.paper_gains("sat"), cfg, traj, k))(jax.random.key(0)))
    assert len(dots) > 20
    assert all(d == highest for d in dots), sorted({str(d) for d in dots})
    from jaxvs.estimation import cascade

    ecfg = cfg.estimator
    from jaxvs import camera

    pix, vis = camera.project(ecfg.camera, jnp.asarray(S.EXP1_INITIAL, jnp.float32), ecfg.points_obj)
    state = cascade.init(ecfg, pix, vis)
    dots = _dot_precisions(jax.make_jaxpr(lambda s: cascade.step(ecfg, s, pix, vis))(state))
    assert dots and all(d == highest for d in dots)
    # Without the wrapper the same products carry no precision (XLA's default).
    from jaxvs import _precision

    unwrapped = _dot_precisions(jax.make_jaxpr(lambda s: cascade.step.__wrapped__(ecfg, s, pix, vis))(state))
    assert _precision.matmul_precision() == "highest"
    assert len(unwrapped) == len(dots) and any(d != highest for d in unwrapped)


@pytest.mark.slow
@pytest.mark.reference
def test_filter_told_the_measured_small_pixel_noise_stays_finite_in_float32():
    """An estimator told 0.12 px (the measured extraction error) in float32:
    the UKO posterior is ~1e-7 of its broad prior. The covariance form's
    subtraction update lost all 4 of these runs to NaN; its Joseph form kept
    them finite under XLA's default CPU code only (with the legacy emitters
    run 3 jumped 22 mm / 14 deg at frame 27 and was NaN from frame 35). The
    information-form update (jaxvs.estimation.uko) keeps every run finite
    under either: CI runs it under both CPU emitters (.ci/run). A
    UKO pass this confident sometimes ends unconverged: the frame gate
    refuses such a pass instead of fusing it."""
    from jaxvs.estimation import default_estimator_config
    from jaxvs.estimation.gate import RESIDUAL

    cfg = sim.default_sim_config(estimator=default_estimator_config(pixel_sigma=0.12), pixel_sigma=0.12)
    trajs = S.random_smooth_batch(jax.random.split(jax.random.key(0), 4), 60)
    keys = jax.random.split(jax.random.key(1), 4)
    traces = jax.jit(jax.vmap(lambda t, k: sim.rollout(C.paper_gains("sat"), cfg, t, k)))(trajs, keys)
    assert traces.est_pose.dtype == jnp.float32
    rejected = np.asarray(traces.rejected)
    assert np.isfinite(np.asarray(traces.est_pose)).all()
    assert np.all(np.asarray(traces.measured) | (rejected == RESIDUAL)) and (rejected == RESIDUAL).sum() <= 8
    # After the start-up (a filter this confident has a transient: 2 cm in
    # one of these runs at frame 5, one more reason the default assumes 0.5 px).
    err = np.asarray(traces.est_pose)[:, 15:, :3] - np.asarray(traces.true_relative)[:, 15:, :3]
    assert np.abs(err).max() < 5e-3  # m


@pytest.mark.slow
def test_paper_sensing_matches_table_2():
    """The default sensing preset gives first-frame estimate errors at Exp.
    I's start (RMS over 300 seeds) within 2x of the paper's Table 2 (Z
    0.22 cm, A 1.09 deg, B 2.02 deg); the "ideal" preset is 5x cleaner or more."""
    traj = S.exp1(1.0)
    paper = np.array([0.22, 1.09, 2.02])
    keys = jax.random.split(jax.random.key(3), 300)
    rms = {}
    for name in ("paper", "ideal"):
        cfg = sim.default_sim_config(sensing=name)
        est = jax.jit(jax.vmap(lambda k: sim.init(C.paper_gains("sat"), cfg, traj, k).estimator.kf.mean[:6]))(keys)
        err = np.asarray(est) - np.asarray(traj.initial_relative)
        r = np.sqrt(np.mean(err**2, axis=0))
        rms[name] = np.array([r[2] * 100, np.degrees(r[3]), np.degrees(r[4])])
    print("first-frame RMS error Z [cm], A, B [deg]:", {k: np.round(v, 3) for k, v in rms.items()}, "paper", paper)
    ratio = rms["paper"] / paper
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    assert np.all(rms["ideal"] < rms["paper"] / 5)
    assert sim.default_sim_config().pixel_sigma == sim.SENSING["paper"].pixel_sigma
    assert float(sim.default_sim_config().estimator.pixel_sigma) == sim.SENSING["paper"].assumed_pixel_sigma


def test_unknown_sensing_preset_is_refused():
    with pytest.raises(ValueError, match="sensing preset 'webcam'"):
        sim.default_sim_config(sensing="webcam")
