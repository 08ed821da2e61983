"""What the stop condition costs on a moving target, and on one that comes to rest.

64 random scenarios of 4 s (the held-out runs' length in ``jaxvs tune``),
the paper's sensing, Table-1 sat gains; the targets either move to the end
or come to rest for the last 1.5 s (``jaxvs.sim.come_to_rest``, what
``jaxvs tune`` runs). Arms: the paper's (the default: servo lag, one frame
of latency, the stop condition releasing at ``STOP_RELEASE`` times its
band), the same releasing at 2.5 times the band (the release before it was
brought inside the success band), without the stop condition, and the
ideal arm. For each, the share of runs whose final true error is inside
the success band (0.5 cm / 1.5 deg / 2 deg on every axis), the median final
|e_x|, the tracking RMS of x after the first second and the share of
axis-frames held. Writes ``benchmarks/results/stop_condition.json``.

    python -m benchmarks.stop_condition
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np

from jaxvs.control import paper_gains
from jaxvs.sim import closed_loop as cl, scenarios as sc
from jaxvs.sim.actuator import STOP_RELEASE
from jaxvs.sim.mismatch import come_to_rest
from jaxvs.stats import wilson_interval
from jaxvs.sim.config import default_sim_config

from ._common import RESULTS, write_json

ARMS = {"paper's arm": {}, "paper's arm, release at 2.5 x the band": dict(stop_release=2.5),
        "paper's arm, no stop condition": dict(stop_band=None), "ideal arm": dict(arm="ideal")}
#: Seconds of rest at the end of the "at rest" runs.
REST = 1.5
TOLERANCE = np.array([0.005, 0.005, 0.005, np.deg2rad(1.5), np.deg2rad(2.0)])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=64)
    p.add_argument("--out", default=str(RESULTS / "stop_condition.json"))
    args = p.parse_args(argv)
    moving = sc.random_smooth_batch(jax.random.split(jax.random.key(0), args.runs), 120)
    targets = {"moving": moving, "at rest": come_to_rest(moving, int(round(REST * 30)))}
    keys = jax.random.split(jax.random.key(1), args.runs)
    gains = paper_gains("sat")
    results = {}
    print("| target | arm | final error inside the band [95 % interval] | median final abs(e_x) [mm] | RMS e_x after 1 s [cm] "
          "| held |\n|---|---|---|---|---|---|")
    for tname, trajs in targets.items():
        for name, kwargs in ARMS.items():
            cfg = default_sim_config(**kwargs)
            tr = jax.jit(jax.vmap(lambda t, k: cl.rollout(gains, cfg, t, k)))(trajs, keys)
            e = np.abs(np.asarray(tr.e_true, np.float64))
            ok = np.all(e[:, -1] < TOLERANCE, axis=1)
            iv = wilson_interval(int(ok.sum()), ok.size)
            row = dict(success=iv.value, success_interval=[iv.lo, iv.hi], median_final_x_mm=float(np.median(e[:, -1, 0]) * 1000),
                       rms_x_cm=float(np.sqrt((e[:, 30:, 0] ** 2).mean()) * 100), held=float(np.asarray(tr.held).mean()))
            results[f"{tname}: {name}"] = row
            print(f"| {tname} | {name} | {iv.format(percent=True)} | {row['median_final_x_mm']:.1f} | {row['rms_x_cm']:.2f} "
                  f"| {100 * row['held']:.0f} % |")
    write_json(Path(args.out), {"stop_release": STOP_RELEASE, "rest_seconds": REST, "runs": args.runs, "results": results})


if __name__ == "__main__":
    main()
