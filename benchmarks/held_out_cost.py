"""What the held-out comparison of ``jaxvs tune`` costs, by held-out set size.

For 64 and 256 runs per set: the time to evaluate Table 1 and the tuned
gains (``runs/tune/tuned_gains.json`` if present, else Table 1 twice) on
the nominal and the mismatch held-out sets (metrics and per-run objectives
from one pass, ``TuningProblem.held_out``, what ``jaxvs tune`` prints), first with its compiles, then compiled. Writes
``benchmarks/results/held_out_cost.json``.

    python -m benchmarks.held_out_cost
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from jaxvs import io
from tuning import TuneConfig
from tuning import make_problem

from ._common import RESULTS, machine_info, write_json


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gains", default="runs/tune/tuned_gains.json")
    p.add_argument("--out", default=str(RESULTS / "held_out_cost.json"))
    args = p.parse_args(argv)
    rows = {}
    for n in (64, 256):
        config = dataclasses.replace(TuneConfig(), test_runs=n)
        problem = make_problem(config)
        tuned = io.load_gains(args.gains) if Path(args.gains).is_file() else problem.initial
        times = []
        for _ in range(2):
            t = time.perf_counter()
            for name in ("test", "test_mismatch"):
                for gains in (problem.initial, tuned):
                    problem.held_out(gains, name)
            times.append(time.perf_counter() - t)
        rows[n] = {"first_s": times[0], "compiled_s": times[1]}
        print(f"{n} runs per set: {times[0]:.1f} s with compiles, {times[1]:.1f} s compiled")
    write_json(Path(args.out), {"machine": machine_info(), "runs_per_set": rows})


if __name__ == "__main__":
    main()
