"""Sharding the batch over several devices gives the one-device results.

JAX fixes the device count when it starts, so the multi-device runs happen in
a subprocess with 4 forced host (CPU) devices."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax, numpy as np
    assert len(jax.devices()) == 4, jax.devices()
    from jaxvs import control as C, sim
    from jaxvs.sim import scenarios as S
    from tuning import TuneConfig

    jax.config.update("jax_enable_x64", True)
    trajs = S.random_smooth_batch(jax.random.split(jax.random.key(0), 10), 15)
    trajs = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), trajs)
    keys = jax.random.split(jax.random.key(1), 10)
    g, cfg = C.paper_gains("sat"), sim.default_sim_config(desired_pose=S.DESIRED_POSE)
    one = sim.evaluate(g, cfg, trajs, keys)
    four = sim.evaluate(g, cfg, trajs, keys, devices=4)  # 10 runs over 4 devices: padded to 12, cut back
    out = {"n": int(four.valid.size), "max_diff": max(float(np.max(np.abs(np.asarray(one.per_run[k], float)
                                                     - np.asarray(four.per_run[k], float))))
                                                    for k in ("rms_error", "chattering", "final_error"))}
    # One optimizer step of the tuner with the minibatch sharded over 4 devices
    # (the code path tune() takes with devices=4): gradients all-reduced by XLA.
    from tuning import make_train_step
    from jaxvs.sim.monte_carlo import batch_mesh, shard_batch
    config = TuneConfig(train_runs=4, val_runs=2, test_runs=2, duration=0.3, batch=4, steps=2, normalize=False, float64=True)
    step, raw, opt, train, tkeys = make_train_step(config)
    r1, _, l1 = step(raw, opt, train, tkeys)
    r4, _, l4 = step(raw, opt, *shard_batch((train, tkeys), batch_mesh(4)))
    out["tune_diff"] = float(max(abs(float(l1) - float(l4)), *(float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
                                                              for a, b in zip(jax.tree_util.tree_leaves(r1), jax.tree_util.tree_leaves(r4)))))
    print(json.dumps(out))
    """
)


@pytest.mark.slow
def test_four_host_devices_match_one_device():
    # The session's XLA flags (conftest: the faster-compiling CPU emitters) plus the 4 devices.
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4".strip()
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["n"] == 10
    # float64: identical (measured 0.0). In float32 the sharded and one-device
    # programs round differently and the closed loop amplifies it (metrics
    # ~1 % apart after 30 steps), so equality is checked in float64.
    assert out["max_diff"] < 1e-10
    assert out["tune_diff"] < 1e-9  # float64 gradients all-reduced across the 4 shards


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
