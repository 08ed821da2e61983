"""Robust vs nominal tuning: Table 1, nominal-tuned and robust-tuned gains on
the nominal held-out set and on a held-out mismatch set never trained on.

The nominal tuner trains on the model (``mismatch=NO_MISMATCH``); the robust
one (``jaxvs tune``'s default) on :data:`~jaxvs.sim.mismatch.TRAIN_MISMATCH`
drawn per training run. Both are evaluated on the same held-out runs: the
nominal set (seed + 2000) and the mismatch set (seed + 3000, drawn from
:data:`~jaxvs.sim.mismatch.TEST_MISMATCH`, wider and shifted). Same seeds,
budget and objective for both; the table lists success rate (valid and the
final error inside 0.5 cm / 1.5 deg / 2 deg) with its Wilson interval, RMS
position and angle, chattering, the Lyapunov-violation fraction and the
objective (the robust run's normalization) with its bootstrap interval;
then robust-tuned against nominal-tuned paired on the same runs (McNemar's
exact test on success, a sign-flip test on the per-run objective).

    python -m benchmarks.bench_robust [--test-runs 128] [--out FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np

from jaxvs import control as C
from jaxvs import sim
from jaxvs.sim.compare import summarize
from jaxvs.stats import PairedComparison, bootstrap_interval
from jaxvs.sim.mismatch import NO_MISMATCH
from tuning import TuneConfig, tune
from tuning import sim_config_for

from ._common import RESULTS, machine_info, write_json


def _summary(gains, config, data, problem, set_name):
    trajs, keys, faults = data
    f32 = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32) if np.issubdtype(np.asarray(x).dtype, np.floating)
                                 else np.asarray(x), (trajs, faults))
    res = sim.evaluate(gains, sim_config_for(config), f32[0], keys, faults=f32[1])
    out = summarize(res)
    lyap = np.asarray(res.per_run["lyapunov_violation"], float)[res.valid]
    out["lyapunov_violation"] = float(np.nanmean(lyap)) if lyap.size else float("nan")
    iv = res.success_interval()
    out["success_interval"] = [iv.lo, iv.hi]
    losses = problem.gains_run_losses(gains, set_name)
    obj = bootstrap_interval(losses)
    out["objective"], out["objective_interval"] = obj.value, [obj.lo, obj.hi]
    return out, (res.success, losses)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--test-runs", type=int, default=128, help="runs in each held-out set (default 128)")
    ap.add_argument("--out", default=str(RESULTS / "robust.json"))
    args = ap.parse_args(argv)
    robust_cfg = dataclasses.replace(TuneConfig(), test_runs=args.test_runs)
    nominal_cfg = dataclasses.replace(robust_cfg, mismatch=NO_MISMATCH)
    out = {"machine": machine_info(), "config": dataclasses.asdict(robust_cfg), "gains": {}, "seconds": {}, "table": {}}
    results = {}
    for name, cfg in (("nominal-tuned", nominal_cfg), ("robust-tuned", robust_cfg)):
        t0 = time.perf_counter()
        results[name] = tune(cfg, progress=True)
        out["seconds"][name] = time.perf_counter() - t0
        out["gains"][name] = results[name].gains.as_dict()
    sets = results["robust-tuned"].problem.sets
    # The held-out sets do not depend on the training mismatch: the same runs for every gain set.
    assert np.array_equal(np.asarray(sets["test"][0].world_poses), np.asarray(results["nominal-tuned"].problem.sets["test"][0].world_poses))
    gains = {"Table 1": C.paper_gains("sat"), "nominal-tuned": results["nominal-tuned"].gains,
             "robust-tuned": results["robust-tuned"].gains}
    problem = results["robust-tuned"].problem
    per_run, out["paired"] = {}, {}
    for set_name in ("test", "test_mismatch"):
        out["table"][set_name] = {}
        for g, v in gains.items():
            out["table"][set_name][g], per_run[(set_name, g)] = _summary(v, robust_cfg, sets[set_name], problem, set_name)
    print("| gains | held-out set | success [95 %] | RMS position [cm] | RMS angle [deg] | chattering | Lyapunov violations "
          "| objective [95 %] |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for g in gains:
        for set_name, label in (("test", "nominal"), ("test_mismatch", "mismatch")):
            m = out["table"][set_name][g]
            lo, hi = m["success_interval"]
            olo, ohi = m["objective_interval"]
            print(f"| {g} | {label} | {m['success_rate']:.0%} [{lo:.0%}, {hi:.0%}] | {m['rms_position_cm']:.3f} | "
                  f"{m['rms_angle_deg']:.3f} | {m['chattering']:.2f} | {m['lyapunov_violation']:.3f} | "
                  f"{m['objective']:.3f} [{olo:.3f}, {ohi:.3f}] |")
    print("\n| held-out set | success, robust - nominal-tuned | McNemar p | objective, robust - nominal-tuned [95 %] | p |")
    print("| --- | --- | --- | --- | --- |")
    for set_name, label in (("test", "nominal"), ("test_mismatch", "mismatch")):
        (sa, la), (sb, lb) = per_run[(set_name, "nominal-tuned")], per_run[(set_name, "robust-tuned")]
        c = PairedComparison.of(sa, sb, la, lb)
        out["paired"][set_name] = c.as_dict()
        d = c.value_difference
        print(f"| {label} | {100 * (c.success_b.value - c.success_a.value):+.1f} points ({c.success_only_b} vs "
              f"{c.success_only_a} runs) | {c.success_p:.3g} | {d.value:+.3f} [{d.lo:+.3f}, {d.hi:+.3f}] | {c.value_p:.3g} |")
    for name in ("nominal-tuned", "robust-tuned"):
        print(name, "beta", np.round(out["gains"][name]["beta"], 3), f"({out['seconds'][name]:.0f} s)")
    path = write_json(args.out, out)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
