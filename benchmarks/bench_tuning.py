"""Gradient tuner vs CMA-ES at equal wall time, over several seeds.

CMA-ES (``tuning.gradient_free("cma")``, the ``cmaes`` package; population
12, each candidate on a minibatch of 12 runs) runs 4x its budget of
training trajectories (default budget 1,440: 10 generations, twice the
default ``jaxvs tune``'s 60 steps x 12); the wall times at which it had spent
1x, 2x and 4x the budget are the checkpoints. The gradient tuner then runs (Adam
on the default schedule over 4x the budget in trajectories, validating every
2 steps, no early stop) until it has used CMA-ES's 4x wall time or its
steps. At each checkpoint each method's best-validated gains so far are
scored on the held-out nominal and mismatch sets of the main job. Every
method's wall time starts at its call and includes its set-up and compiles
(``jax.clear_caches()`` before each). Each seed is another ``TuneConfig.seed``:
other training, validation and held-out runs and noise.

Reported per checkpoint and method: the held-out objective and success
rate (mean over seeds, with the seeds' range), and the paired difference
gradient - CMA-ES on the same held-out runs of every seed pooled (bootstrap
interval and sign-flip p-value; McNemar on success).

    python -m benchmarks.bench_tuning [--seeds 3] [--budget 1440] [--out FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np

from jaxvs import sim
from jaxvs.stats import PairedComparison
from tuning import TuneConfig, gradient_free, tune
from tuning import sim_config_for

from ._common import RESULTS, machine_info, write_json

MULTIPLES = (1, 2, 4)
#: CMA-ES's population (candidates per generation, each on a minibatch of TuneConfig.batch runs).
POPULATION = 12
SETS = ("test", "test_mismatch")


class _Recorder:
    """A tune / gradient_free callback: the best-validated gains so far at
    each validation, with the wall time since ``t0``; stops the run once
    ``limit`` seconds have passed."""

    def __init__(self, t0, limit=None):
        self.t0, self.limit, self.best, self.points = t0, limit, np.inf, []

    def __call__(self, info):
        now = time.perf_counter() - self.t0
        if info.val_loss is not None and info.val_loss < self.best:
            self.best = info.val_loss
            self.points.append((now, info.step, info.val_loss, info.gains))
        return self.limit is not None and now >= self.limit

    def best_by(self, seconds, start, start_val):
        """The best gains validated by ``seconds``: the start unless some
        iterate validated below its ``start_val``."""
        found = [g for t, _, v, g in self.points if t <= seconds and v < start_val]
        return found[-1] if found else start


def _held_out(problem, config, gains):
    """Per held-out set: (per-run objective, per-run success)."""
    cfg = sim_config_for(config)
    out = {}
    for name in SETS:
        trajs, keys, faults = problem.sets[name]
        res = sim.evaluate(gains, cfg, trajs, keys, faults=faults)  # float32 sets (the default config)
        out[name] = (problem.gains_run_losses(gains, name), res.success)
    return out


def run_seed(seed: int, budget: int) -> dict:
    base = dataclasses.replace(TuneConfig(), seed=seed)
    jax.clear_caches()
    t0 = time.perf_counter()
    cma_rec = _Recorder(t0)
    spent = []  # (trajectories, seconds) after each round

    def cma_clock(info):
        spent.append((info.step * POPULATION * base.batch, time.perf_counter() - t0))

    cma = gradient_free("cma", base, budget=MULTIPLES[-1] * budget, population=POPULATION, progress=True,
                        callbacks=[cma_rec, cma_clock])
    checkpoints = [next(t for n, t in spent if n >= m * budget) if any(n >= m * budget for n, _ in spent) else spent[-1][1]
                   for m in MULTIPLES]
    grad_cfg = dataclasses.replace(base, steps=MULTIPLES[-1] * budget // base.batch, validate_every=2, patience=10**6,
                                   checkpoint_every=10**6)
    jax.clear_caches()
    t0 = time.perf_counter()
    grad_rec = _Recorder(t0, limit=checkpoints[-1])
    grad = tune(grad_cfg, progress=True, callbacks=[grad_rec])
    grad_seconds = time.perf_counter() - t0
    problem = grad.problem
    out = {"seed": seed, "checkpoint_seconds": checkpoints, "gradient_steps": grad.steps_run, "gradient_seconds": grad_seconds,
           "cma_rounds": cma.steps_run, "population": POPULATION, "table1": {}, "at": {}}
    start = grad.initial_gains
    table1 = _held_out(problem, base, start)
    out["table1"] = {k: {"objective": float(np.mean(v[0])), "success": float(np.mean(v[1]))} for k, v in table1.items()}
    runs = {}
    for m, t in zip(MULTIPLES, checkpoints):
        row = {}
        for method, rec, res in (("gradient", grad_rec, grad), ("cma", cma_rec, cma)):
            g = rec.best_by(t, start, res.history["val"][0][1])
            h = _held_out(problem, base, g)
            row[method] = {k: {"objective": float(np.mean(v[0])), "success": float(np.mean(v[1]))} for k, v in h.items()}
            row[method]["gains"] = g.as_dict()
            runs[(m, method)] = h
        out["at"][str(m)] = row
    return out, runs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(RESULTS / "tuning.json"))
    ap.add_argument("--budget", type=int, default=1440, help="CMA-ES's 1x budget in training trajectories (default 1440)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds per method (default 3)")
    args = ap.parse_args(argv)
    results, pooled = [], {}
    for seed in range(args.seeds):
        r, runs = run_seed(seed, args.budget)
        results.append(r)
        for key, h in runs.items():
            for name, (loss, ok) in h.items():
                pooled.setdefault((*key, name), []).append((loss, ok))
    summary = {}
    print("| multiple of CMA-ES's budget | wall time [s] | held-out set | CMA-ES objective | gradient objective | "
          "gradient - CMA-ES [95 %] | p | CMA-ES success | gradient success | McNemar p |\n|---|---|---|---|---|---|---|---|---|---|")
    for m in MULTIPLES:
        seconds = [r["checkpoint_seconds"][MULTIPLES.index(m)] for r in results]
        for name in SETS:
            per = {meth: [r["at"][str(m)][meth][name] for r in results] for meth in ("cma", "gradient")}
            loss = {meth: np.concatenate([x[0] for x in pooled[(m, meth, name)]]) for meth in ("cma", "gradient")}
            ok = {meth: np.concatenate([x[1] for x in pooled[(m, meth, name)]]) for meth in ("cma", "gradient")}
            c = PairedComparison.of(ok["cma"], ok["gradient"], loss["cma"], loss["gradient"])
            d = c.value_difference

            def obj(meth):
                v = [p["objective"] for p in per[meth]]
                return f"{np.mean(v):.3f} ({min(v):.3f}-{max(v):.3f})"

            def succ(meth):
                v = [p["success"] for p in per[meth]]
                return f"{np.mean(v):.0%} ({min(v):.0%}-{max(v):.0%})"

            print(f"| {m}x | {np.mean(seconds):.0f} | {'nominal' if name == 'test' else 'mismatch'} | {obj('cma')} | "
                  f"{obj('gradient')} | {d.value:+.3f} [{d.lo:+.3f}, {d.hi:+.3f}] | {c.value_p:.3g} | {succ('cma')} | "
                  f"{succ('gradient')} | {c.success_p:.3g} |")
            summary[f"{m}x {name}"] = {"seconds": seconds, "paired": c.as_dict(), "cma": per["cma"], "gradient": per["gradient"]}
    t1 = {name: [r["table1"][name] for r in results] for name in SETS}
    for name in SETS:
        print(f"Table 1 ({name}): objective {np.mean([x['objective'] for x in t1[name]]):.3f}, "
              f"success {np.mean([x['success'] for x in t1[name]]):.0%} (mean over seeds)")
    path = write_json(args.out, {"machine": machine_info(), "budget_trajectories": args.budget, "multiples": list(MULTIPLES),
                                 "seeds": results, "summary": summary, "config": dataclasses.asdict(TuneConfig())})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
