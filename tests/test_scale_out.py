"""Past one machine: evaluation across processes (jax.distributed over gloo,
on one machine) gives what one process on as many devices gives, and that
gives what one device gives (the evaluation and the tuner's sharded step).

JAX fixes the device count when it starts, so the runs happen in
subprocesses with forced host (CPU) devices."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from jaxvs import launch

# The runs: 5 random 0.5 s trajectories (padded to 6 over 2 devices, cut back), each a function of its global
# index (so that any process builds the same run for the same index), evaluated in float64: the whole arrays on
# every process (sim.evaluate), each process building only its own runs (sim.evaluate_indexed), and, in the
# one-process job, on one device; the CLI's float32 evaluation; and a tiny float64 jaxvs tune on one device, sharded
# over the 2 devices and across the 2 processes, and resumed by the 2 processes from the one process's killed run.
SCRIPT = textwrap.dedent(
    """
    import json, os, sys
    import jax, numpy as np
    from jaxvs import distributed
    if distributed.PROCESS_ID_ENV in os.environ:
        distributed.initialize()
    jax.config.update("jax_enable_x64", True)
    from jaxvs import control as C, sim
    from jaxvs.sim import scenarios as S

    N = 5
    def runs(index):
        built.extend(int(i) for i in index)
        keys = jax.random.split(jax.random.key(0), N)[np.asarray(index)]
        trajs = S.random_smooth_batch(jax.random.split(jax.random.key(1), N)[np.asarray(index)], 15)
        return trajs, keys

    g, cfg = C.paper_gains("sat"), sim.default_sim_config(desired_pose=S.DESIRED_POSE)
    built = []
    trajs, keys = runs(np.arange(N))
    trajs = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), trajs)
    built.clear()
    whole = sim.evaluate(g, cfg, trajs, keys, devices=jax.devices())
    indexed = sim.evaluate_indexed(g, cfg, runs, N, devices=jax.devices())
    out = {"process": jax.process_index(), "processes": jax.process_count(), "devices": len(jax.devices()),
           "built": sorted(set(built)), "whole": {k: np.asarray(v).tolist() for k, v in whole.per_run.items()},
           "indexed": {k: np.asarray(v).tolist() for k, v in indexed.per_run.items()},
           "valid": np.asarray(whole.valid).tolist()}
    import contextlib, io
    if jax.process_count() == 2:  # and the command line in the same job: jaxvs evaluate --distributed (float32)
        from jaxvs import cli
        jax.config.update("jax_enable_x64", False)
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            out["cli_status"] = cli.main(["evaluate", "--distributed", "--runs", "4", "--duration", "0.5", "--quiet",
                                          "--out", sys.argv[1] + ".metrics.json"])
        out["cli_printed"] = printed.getvalue()
    # jaxvs tune on a tiny float64 config: 3 steps of a minibatch of 4 (normalized, validated every step).
    TUNE = dict(train_runs=4, val_runs=2, test_runs=2, duration=0.3, batch=4, steps=3, float64=True, validate_every=1,
                checkpoint_every=1)
    from tuning import TuneConfig, tune
    from jaxvs import cli
    from jaxvs.io import load_gains
    base = sys.argv[1]
    if jax.process_count() == 1:  # one device, then the minibatch sharded over 2 (devices=2), and a run killed at step 2
        single = sim.evaluate(g, cfg, trajs, keys)
        out["single"] = {k: np.asarray(v).tolist() for k, v in single.per_run.items()}
        out["tune_one_device"] = [np.asarray(x).tolist() for x in jax.tree_util.tree_leaves(tune(TuneConfig(**TUNE), progress=False).gains)]
        with open(base + ".tune.json", "w") as f:
            json.dump(dict(TUNE, devices=2), f)
        out["tune_status"] = cli.main(["tune", "--config", base + ".tune.json", "--out", base + ".tune", "--quiet"])
        def killed(info):
            if info.step == 2:
                raise KeyboardInterrupt  # after step 1's checkpoint, before step 2's
        os.makedirs(base + ".killed")
        try:
            tune(TuneConfig(**TUNE, devices=2), checkpoint=base + ".killed/checkpoint.npz", progress=False, callbacks=[killed])
        except KeyboardInterrupt:
            pass
    else:  # jaxvs tune --distributed: a fresh run, and the one process's killed run resumed (its folder given as argv[2])
        with open(base + ".tune.json", "w") as f:
            json.dump(TUNE, f)
        for key, args in (("tune", []), ("resumed", ["--resume"])):
            printed = io.StringIO()
            with contextlib.redirect_stdout(printed):
                folder = base + ".tune" if key == "tune" else sys.argv[2]
                out[key + "_status"] = cli.main(["tune", "--distributed", "--config", base + ".tune.json", "--out", folder,
                                                 "--quiet", *args])
            out[key + "_printed"] = printed.getvalue()
    if jax.process_count() == 1:  # the CLI's float32 evaluation, for the 2-process jaxvs evaluate
        from jaxvs.cli._common import sim_config_of, trajectories_of
        jax.config.update("jax_enable_x64", False)
        t32 = trajectories_of("random", 4, 0, 0.5)
        cfg32 = sim_config_of("smc", {"law": "implicit", "switch": "sat"}, None, None)
        r32 = sim.evaluate(g, cfg32, t32, jax.random.split(jax.random.key(1), 4), devices=jax.devices())
        out["float32"] = {k: np.asarray(v).tolist() for k, v in r32.per_run.items()}
        out["float32_valid"] = np.asarray(r32.valid).tolist()
    with open(sys.argv[1] + f".{jax.process_index()}.json", "w") as f:
        json.dump(out, f)
    """
)


def _env(**extra):
    env = dict(os.environ, JAX_PLATFORMS="cpu", **extra)
    for key in ("JAX_COORDINATOR_ADDRESS", "JAXVS_NUM_PROCESSES", "JAXVS_PROCESS_ID"):
        env.pop(key, None)
    return env


@pytest.mark.slow
@pytest.mark.jobs
def test_two_processes_give_what_one_process_on_two_devices_gives(tmp_path):
    script = tmp_path / "job.py"
    script.write_text(SCRIPT)
    flags = os.environ.get("XLA_FLAGS", "")
    # One process on 2 host devices; then 2 processes of one device each (the same per-device programs).
    one = subprocess.run([sys.executable, str(script), str(tmp_path / "one")], capture_output=True, text=True, timeout=900,
                         env=_env(XLA_FLAGS=f"{flags} --xla_force_host_platform_device_count=2".strip()))
    assert one.returncode == 0, one.stderr[-3000:]
    # 2 processes through the launcher (python -m jaxvs.launch -n 2 -- python job.py), the CLI's run among them.
    killed = tmp_path / "one.killed"
    with np.load(killed / "checkpoint.npz") as ckpt:  # killed in step 2: step 1's checkpoint
        assert int(ckpt["step"]) == 1 and not bool(ckpt["stopped"])
    proc = subprocess.run([sys.executable, "-m", "jaxvs.launch", "-n", "2", "--", sys.executable, str(script),
                           str(tmp_path / "two"), str(killed)], capture_output=True, text=True, timeout=900, env=_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp_path / "two.metrics.json"

    ref = json.loads((tmp_path / "one.0.json").read_text())
    assert ref["processes"] == 1 and ref["devices"] == 2
    for i in (0, 1):
        got = json.loads((tmp_path / f"two.{i}.json").read_text())
        assert got["process"] == i and got["processes"] == 2 and got["devices"] == 2 and got["cli_status"] == 0
        # jaxvs evaluate --distributed: process 0 prints (and writes), the other is silent.
        assert got["cli_printed"].count("4 runs of random") == (1 if i == 0 else 0), got["cli_printed"]
        # float64: every run's metrics exactly equal, on every process, both ways.
        assert got["valid"] == ref["valid"]
        for way in ("whole", "indexed"):
            for k, v in ref["whole"].items():
                np.testing.assert_array_equal(np.asarray(got[way][k], float), np.asarray(v, float), err_msg=f"{way} {k}")
        # Each process built only the runs its own device holds (5 runs padded to 6 over 2 devices, the pad
        # repeating the last run), and run 0 once for the arrays' shapes.
        assert got["built"] == sorted({0, 3 * i, 3 * i + 1, min(3 * i + 2, 4)})
    assert ref["built"] == list(range(5))
    # One process: 2 devices give the one-device metrics, and the tuner's step sharded over them (the gradients
    # all-reduced by XLA) the unsharded step, exactly in float64 (in float32 the sharded and one-device programs
    # round differently and the closed loop amplifies it, ~1 % apart after 30 frames).
    for k, v in ref["single"].items():
        np.testing.assert_array_equal(np.asarray(ref["whole"][k], float), np.asarray(v, float), err_msg=f"one device {k}")
    # jaxvs tune: the minibatch on one device, sharded over 2 devices, across 2 processes, and a killed one-process
    # run resumed by 2 processes give the same gains (float64; the sharded sum rounds unlike the one-device one).
    from jaxvs.io import load_gains

    assert ref["tune_status"] == 0
    want = np.concatenate([np.ravel(x) for x in ref["tune_one_device"]])
    for folder in (tmp_path / "one.tune", tmp_path / "two.tune", killed):
        got = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(load_gains(folder / "tuned_gains.json"))])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10, err_msg=str(folder))
        # One writer: the run's files and nothing else (no lock left, no second process's files).
        assert sorted(p.name for p in folder.iterdir()) == ["checkpoint.npz", "exp1_before_after.png", "loss.png",
                                                           "tune_summary.json", "tuned_gains.json"], folder
    for i in (0, 1):  # process 0 prints the table, the other nothing
        got = json.loads((tmp_path / f"two.{i}.json").read_text())
        assert got["tune_status"] == 0 and got["resumed_status"] == 0
        for key in ("tune", "resumed"):
            assert got[key + "_printed"].count("tuned gains (x, y, z, A, B)") == (1 if i == 0 else 0), got[key + "_printed"]
    summary = json.loads((killed / "tune_summary.json").read_text())
    assert summary["steps_run"] == 3
    # float32 (the CLI): the same validity and success, and metrics within 1e-5 relative.
    data = json.loads(out.read_text())
    assert data["processes"] == 2 and data["devices"] == 2 and data["valid"] == ref["float32_valid"]
    from jaxvs.sim import MetricsConfig

    tol = np.asarray(MetricsConfig().settle_tolerance, float)
    success = [np.asarray(v, bool) & np.all(np.asarray(f, float) <= tol, axis=-1)
               for v, f in ((data["valid"], data["per_run"]["final_error"]), (ref["float32_valid"], ref["float32"]["final_error"]))]
    np.testing.assert_array_equal(success[0], success[1])
    for k in ("rms_error", "final_error", "settling_time", "chattering"):
        got, want = np.asarray(data["per_run"][k], float), np.asarray(ref["float32"][k], float)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-12, err_msg=k)


def test_the_launcher_and_the_environment_are_checked(monkeypatch, capsys):
    assert launch.main(["-n", "0", "--", "true"]) == 2
    assert "-n must be at least 1" in capsys.readouterr().err
    assert launch.main(["-n", "2"]) == 2
    assert "give the command" in capsys.readouterr().err
    # A process that fails stops the job with its status (the other is stopped, not waited for).
    assert launch.launch([sys.executable, "-c", "import os, sys, time; i = os.environ['JAXVS_PROCESS_ID']; "
                          "sys.exit(3) if i == '1' else time.sleep(60)"], 2, env=_env(), timeout=30) == 3
    from jaxvs import distributed

    monkeypatch.setenv(distributed.COORDINATOR_ENV, "127.0.0.1:1")
    monkeypatch.setenv(distributed.NUM_PROCESSES_ENV, "2")
    monkeypatch.setenv(distributed.PROCESS_ID_ENV, "two")
    with pytest.raises(ValueError, match="must both be integers"):
        distributed.initialize()
    monkeypatch.setenv(distributed.PROCESS_ID_ENV, "5")
    with pytest.raises(ValueError, match=r"JAXVS_PROCESS_ID=5 must be in \[0, JAXVS_NUM_PROCESSES=2\)"):
        distributed.initialize()
    monkeypatch.setenv(distributed.PROCESS_ID_ENV, "1")
    monkeypatch.delenv(distributed.COORDINATOR_ENV)
    with pytest.raises(ValueError, match="need JAX_COORDINATOR_ADDRESS"):
        distributed.initialize()


def test_bad_device_arguments():
    import jax

    from jaxvs import control as C
    from jaxvs import sim
    from jaxvs.sim import scenarios as S
    from tuning import TuneConfig

    trajs = S.stack([S.exp1(0.2)] * 2)
    with pytest.raises(ValueError, match="devices"):
        sim.evaluate(C.paper_gains(), sim.default_sim_config(), trajs, jax.random.split(jax.random.key(0), 2),
                     devices=len(jax.devices()) + 1)
    with pytest.raises(ValueError, match="multiple of devices"):
        TuneConfig(batch=12, devices=5)


def test_the_job_helpers_in_one_process_give_this_processs_values():
    from jaxvs import distributed

    norm = np.asarray([0.5, 1e-9, 3.0], np.float32)
    assert distributed.from_main(norm) is norm and distributed.from_main(2.5) == 2.5
    np.testing.assert_array_equal(distributed.each_process(1.0), [1.0])
    distributed.barrier("one process: returns at once")
    assert distributed.is_main()
