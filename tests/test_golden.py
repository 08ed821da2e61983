"""The loop's numbers on a fixed-seed golden set: a restructuring commit
(a rename, a split, a registry, a new protocol) must leave them as its
parent had them.

The set is Exp. I and five random runs with the held-out mismatch drawn
per run, under Table 1's sat law and ViSP's adaptive PBVS, in float64.
The tolerance: the loop runs in float64, but its random draws are made in
float32 and cast (so that a float64 run is the float32 run in more
digits), and float32 transcendentals (the normal draws' log, sqrt, cos)
round differently by CPU, JAX version and XLA emitter, by an ulp, 2^-24 =
6e-8 relative. The loop carries such a perturbation as an absolute error
of the size of what it moves, so a metric is compared at ``RTOL`` times
its scale on the set (the largest magnitude of that metric and axis over
the six runs), not at ``RTOL`` times each entry: a final error that
settles near zero on one run is the difference of numbers of the set's
size. Measured: 1.2e-7 of the scale between XLA's default and the legacy
emitters at optimization level 0 (one CPU, JAX 0.10), 1.1e-6 of the scale
(1.4e-5 of the entry: the PBVS's final B error on Exp. I) on another CPU
with JAX 0.11. ``RTOL = 1e-5`` leaves 9x that, while a change of
behaviour (a default, a law, the order of a frame's steps) moves them by
1e-4 or more. The metrics are smooth in the draws on these runs (no stop
condition or gate decision near its threshold). ``JAXVS_UPDATE_GOLDEN=1 pytest tests/test_golden.py``
rewrites ``tests/golden/loop.json`` (only for a change that is meant to
move the numbers; say so in the commit).
"""

import dataclasses
import json
import os
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxvs import control as C
from jaxvs import sim
from jaxvs.sim import scenarios as S
from jaxvs.sim.mismatch import TEST_MISMATCH
from jaxvs.names import PAPER_FRAME_RATE

GOLDEN = Path(__file__).parent / "golden" / "loop.json"
METRICS = ("rms_error", "final_error", "settling_time", "chattering", "peak_velocity", "frames_lost",
           "joint_limit_margin", "lyapunov_violation", "reaching_time")
DURATION = 2.5


def _golden_runs():
    n = int(round(DURATION * PAPER_FRAME_RATE))
    random = S.random_smooth_batch(jax.random.split(jax.random.key(11), 5), n)
    exp1 = S.exp1(DURATION)
    trajs = jax.tree_util.tree_map(lambda a, b: np.concatenate([np.asarray(a)[None], np.asarray(b)]), exp1, random)
    keys = jax.random.split(jax.random.key(12), 6)
    faults = TEST_MISMATCH.sample(jax.random.key(13), 6, np.float64)[0]
    return trajs, keys, faults


def _numbers():
    with jax.enable_x64(True):
        trajs, keys, faults = _golden_runs()
        out = {"trajectory_sum": float(np.sum(np.asarray(trajs.world_poses, np.float64)))}
        for name, params, cfg in (("smc", C.paper_gains("sat"), sim.default_sim_config()),
                                  ("pbvs", C.VISP_ADAPTIVE, sim.default_sim_config(controller="pbvs"))):
            cfg = dataclasses.replace(cfg, max_fault_latency=TEST_MISMATCH.max_latency)
            res = sim.evaluate(params, cfg, trajs, keys, faults=faults)
            out[name] = {k: np.asarray(res.per_run[k], np.float64).tolist() for k in METRICS if res.per_run.get(k) is not None}
            out[name]["valid"] = np.asarray(res.valid).tolist()
    return out


RTOL = 1e-5


def _compare(actual, expected, path="", bad=None):
    """Every entry within ``RTOL`` of its metric's scale on the set (see
    the module's docstring); returns the list of the entries that are not."""
    bad = [] if bad is None else bad
    if isinstance(expected, dict):
        assert set(actual) == set(expected), f"{path}: keys {sorted(actual)} != {sorted(expected)}"
        for k in expected:
            _compare(actual[k], expected[k], f"{path}.{k}", bad)
        return bad
    a, e = np.atleast_1d(np.asarray(actual, float)), np.atleast_1d(np.asarray(expected, float))
    assert a.shape == e.shape, f"{path}: shape {a.shape} != {e.shape}"
    finite = np.isfinite(e)
    scale = np.max(np.where(finite, np.abs(e), 0.0), axis=0, keepdims=True)  # per axis over the runs
    ok = np.where(finite, np.abs(a - e) <= RTOL * scale + 1e-8, (a == e) | (np.isnan(a) & np.isnan(e)))
    for i in zip(*np.nonzero(~ok)):
        bad.append(f"{path}{[int(j) for j in i]}: {a[i]!r} against {e[i]!r} (scale {np.broadcast_to(scale, e.shape)[i]:.3g})")
    return bad


def test_the_comparison_tells_a_moved_number_from_rounding():
    expected = {"m": [[0.2, 2.5], [2.0, 0.001]], "k": [1.0, float("inf")]}
    rounded = {"m": [[0.2 + 2e-6, 2.5], [2.0, 0.001 + 2e-5]], "k": [1.0, float("inf")]}
    assert _compare(rounded, expected) == []  # 8e-7 and 8e-6 of their columns' scales
    moved = {"m": [[0.2 + 5e-5, 2.5], [2.0, 0.001]], "k": [1.0, 3.0]}
    assert [b.split(":")[0] for b in _compare(moved, expected)] == [".m[0, 0]", ".k[1]"]


def test_the_loop_gives_the_golden_numbers():
    numbers = json.loads(json.dumps(_numbers()))  # as stored: inf and nan through JSON
    if os.environ.get("JAXVS_UPDATE_GOLDEN") == "1":
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps(numbers, indent=1) + "\n")
        pytest.skip(f"wrote {GOLDEN}")
    expected = json.loads(GOLDEN.read_text())
    assert all(expected["smc"]["valid"]) and all(expected["pbvs"]["valid"])
    bad = _compare(numbers, expected)
    assert not bad, f"{len(bad)} numbers moved:\n" + "\n".join(bad)
