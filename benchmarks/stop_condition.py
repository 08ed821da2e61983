"""What the stop condition costs on a moving target.

64 random scenarios of 4 s (the held-out runs' length in ``jaxvs tune``),
the paper's sensing, Table-1 sat gains, three arms: the paper's (the
default: servo lag, one frame of latency, the stop condition), the same
without the stop condition, and the ideal arm. For each, the share of runs
whose final true error is inside the success band (0.5 cm / 1.5 deg / 2 deg
on every axis), the median final |e_x|, the tracking RMS of x after the
first second and the share of axis-frames held. Writes
``benchmarks/results/stop_condition.json``.

    python -m benchmarks.stop_condition
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np

from jaxvs.control import paper_gains
from jaxvs.sim import closed_loop as cl, scenarios as sc

from ._common import RESULTS, write_json

ARMS = {"paper's arm": {}, "paper's arm, no stop condition": dict(stop_band=None), "ideal arm": dict(arm="ideal")}
TOLERANCE = np.array([0.005, 0.005, 0.005, np.deg2rad(1.5), np.deg2rad(2.0)])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=64)
    p.add_argument("--out", default=str(RESULTS / "stop_condition.json"))
    args = p.parse_args(argv)
    trajs = sc.random_smooth_batch(jax.random.split(jax.random.key(0), args.runs), 120)
    keys = jax.random.split(jax.random.key(1), args.runs)
    gains = paper_gains("sat")
    results = {}
    print("| arm | final error inside the band | median final abs(e_x) [mm] | RMS e_x after 1 s [cm] | held |\n|---|---|---|---|---|")
    for name, kwargs in ARMS.items():
        cfg = cl.default_sim_config(**kwargs)
        tr = jax.jit(jax.vmap(lambda t, k: cl.rollout(gains, cfg, t, k)))(trajs, keys)
        e = np.abs(np.asarray(tr.e_true, np.float64))
        inside = float(np.all(e[:, -1] < TOLERANCE, axis=1).mean())
        row = dict(success=inside, median_final_x_mm=float(np.median(e[:, -1, 0]) * 1000),
                   rms_x_cm=float(np.sqrt((e[:, 30:, 0] ** 2).mean()) * 100), held=float(np.asarray(tr.held).mean()))
        results[name] = row
        print(f"| {name} | {100 * inside:.0f} % | {row['median_final_x_mm']:.1f} | {row['rms_x_cm']:.2f} | {100 * row['held']:.0f} % |")
    write_json(Path(args.out), results)


if __name__ == "__main__":
    main()
