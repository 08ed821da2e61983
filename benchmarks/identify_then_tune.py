"""Identify, then tune: do gains re-tuned on the identified model beat
nominally tuned gains on the cell they were identified on?

1. A 20 s servo log of Table 1's gains (:func:`jaxvs.sim.record_log`,
   :func:`jaxvs.sim.scenarios.identification`) through a cell of
   :data:`CELLS`: "near" (focal +2 %, hand-eye 2 / -1 / 1.5 mm and
   0.8 / -0.5 / 1 deg, two frames of latency beyond the arm's own, a servo
   2x slower: at the edge of the default training mismatch and inside the
   held-out one), "slow" (focal +1 %, hand-eye 1 / -0.5 / 0.8 mm and
   0.4 / -0.3 / 0.5 deg, four extra frames of latency, 5 in all, and a servo
   3x slower, 150 ms: an arm well outside the training spread).
2. :func:`jaxvs.identify.identify` on it.
3. Two tunes with the default budget, both on the "ideal" sensing (the
   cell's 0.12 px): nominal (``TuneConfig(sensing="ideal")``, the default
   training mismatch) and on the model (``TuneConfig(model=...)``, what
   ``jaxvs tune --model`` runs).
4. Both, and Table 1, on held-out runs of the true cell (``--runs`` random
   targets of the held-out kind at 0.9-1.2 phi, seeds never trained on):
   success and the bounded objective, paired (McNemar; sign-flip test).

Writes ``benchmarks/results/identify_then_tune.json``.

    python -m benchmarks.identify_then_tune [--runs 128]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

import jaxvs.sim as sim
from jaxvs.control import paper_gains
from jaxvs.identify import identify
from jaxvs.sim.mismatch import TEST_MISMATCH, Mismatch
from jaxvs.stats import PairedComparison
from tuning import TuneConfig, held_out, make_problem, tune

from ._common import RESULTS, machine_info, write_json

CELLS = {
    "near": dict(focal_error=0.02, mount_error=(0.002, -0.001, 0.0015, math.radians(0.8), math.radians(-0.5), math.radians(1.0)),
                 latency=2, servo_lag_scale=2.0),
    "slow": dict(focal_error=0.01, mount_error=(0.001, -0.0005, 0.0008, math.radians(0.4), math.radians(-0.3), math.radians(0.5)),
                 latency=4, servo_lag_scale=3.0),
}


def cell_mismatch(cell: dict) -> Mismatch:
    """The true cell as a mismatch of zero widths (targets at the held-out speeds)."""
    m = cell["mount_error"]
    return Mismatch(focal_centre=cell["focal_error"], mount_centre=(*m[:3], *np.degrees(m[3:])),
                    latency=(cell["latency"],) * 2, servo_lag=(cell["servo_lag_scale"],) * 2,
                    target_speed=TEST_MISMATCH.target_speed)


def run_cell(name: str, runs: int, seed: int) -> dict:
    cell = CELLS[name]
    t0 = time.perf_counter()
    config = sim.default_sim_config(sensing="ideal", max_fault_latency=cell["latency"])
    faults = sim.Faults(focal_error=np.float32(cell["focal_error"]), mount_error=np.asarray(cell["mount_error"], np.float32),
                        latency=np.int32(cell["latency"]), servo_lag_scale=np.float32(cell["servo_lag_scale"]))
    log = sim.record_log(paper_gains(), config, sim.scenarios.identification(), jax.random.key(seed), faults=faults)
    model = identify(log)
    print(f"\ncell {name!r}:\n" + model.table())
    timings = {"log_and_identify_s": time.perf_counter() - t0}
    with tempfile.TemporaryDirectory() as tmp:
        path = str(model.save(Path(tmp) / "model.json"))
        nominal_cfg = TuneConfig(sensing="ideal", seed=seed)
        model_cfg = TuneConfig(sensing="ideal", seed=seed, model=path)
        print("trained on, nominal:", nominal_cfg.mismatch.describe())
        print("trained on, model:  ", model_cfg.mismatch.describe())
        gains = {}
        for who, cfg in (("nominal", nominal_cfg), ("model", model_cfg)):
            t = time.perf_counter()
            gains[who] = tune(cfg, progress=False).gains
            timings[f"tune_{who}_s"] = time.perf_counter() - t
    judge = dataclasses.replace(TuneConfig(sensing="ideal", seed=seed + 50), test_runs=runs, test_mismatch=cell_mismatch(cell))
    problem = make_problem(judge)
    data = problem.sets["test_mismatch"]
    per = {}
    for who, g in (("table1", problem.initial), *gains.items()):
        _, res = held_out(g, judge, data, result=True)
        per[who] = (np.asarray(res.success), np.asarray(problem.gains_run_losses(g, "test_mismatch")))
    rows = {}
    for a, b in (("nominal", "model"), ("table1", "model"), ("table1", "nominal")):
        c = PairedComparison.of(per[a][0], per[b][0], per[a][1], per[b][1], seed=seed)
        rows[f"{b} vs {a}"] = c.as_dict()
        print(f"{b} vs {a} ({c.n} runs of the cell): success {100 * c.success_a.value:.0f} % -> {100 * c.success_b.value:.0f} % "
              f"({c.success_only_a} vs {c.success_only_b} runs, McNemar p = {c.success_p:.3g}); objective "
              f"{c.value_a.value:.3f} -> {c.value_b.value:.3f}, difference {c.value_difference.value:+.3f} "
              f"[{c.value_difference.lo:+.3f}, {c.value_difference.hi:+.3f}], p = {c.value_p:.3g}: {c.verdict()}")
    return {"cell": cell, "model": model.as_dict(), "runs": runs, "comparisons": rows, "timings": timings,
            "gains": {k: {f: np.asarray(getattr(g, f)).tolist() for f in ("lambda_", "beta0", "eps")} for k, g in gains.items()}}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cells", nargs="+", choices=tuple(CELLS), default=list(CELLS))
    p.add_argument("--out", default=str(RESULTS / "identify_then_tune.json"))
    args = p.parse_args(argv)
    cells = {name: run_cell(name, args.runs, args.seed) for name in args.cells}
    write_json(args.out, {"machine": machine_info(), "cells": cells, "command": "python -m benchmarks.identify_then_tune"})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
