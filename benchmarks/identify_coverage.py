"""Does identification recover a cell's camera and arm, and do its 95 %
intervals cover the truth? 20 noise seeds of a 20 s servo log.

Each seed logs Table 1's gains on the paper's arm tracking
:func:`jaxvs.sim.scenarios.identification` (Exp. II's six moves, 3 s apart)
through a camera and arm with the mismatch :data:`CELL` (focal +2 %,
hand-eye 2 / -1 / 1.5 mm and 0.8 / -0.5 / 1 deg, one frame of latency beyond
the arm's own, a servo 1.6x slower), with the seed's pixel noise, and runs
:func:`jaxvs.identify.identify` on it. Per parameter: the largest error
over the seeds and the fraction of seeds whose interval covers the truth.
Rows: the "ideal" sensing (0.12 px, what the rendered discs measure), the
same with hand tremor on the target, and the paper's sensing (1.3 px, at
which 20 s identifies less: the count of seeds that found each parameter
identifiable). Writes ``benchmarks/results/identify_coverage.json``.

    python -m benchmarks.identify_coverage [--seeds 20]
"""

from __future__ import annotations

import argparse
import math
import time

import jax
import numpy as np

import jaxvs.sim as sim
from jaxvs.control import paper_gains
from jaxvs.identify import PARAMETERS, IdentificationError, identify

from ._common import RESULTS, machine_info, write_json

#: The cell identified (sim.Faults fields; the arm's own latency is 1 frame, its servo 50 ms).
CELL = dict(focal_error=0.02, mount_error=(0.002, -0.001, 0.0015, math.radians(0.8), math.radians(-0.5), math.radians(1.0)),
            latency=1, servo_lag_scale=1.6)


def cell_faults(pixel_noise_scale: float = 1.0):
    return sim.Faults(focal_error=np.float32(CELL["focal_error"]), mount_error=np.asarray(CELL["mount_error"], np.float32),
                      latency=np.int32(CELL["latency"]), servo_lag_scale=np.float32(CELL["servo_lag_scale"]),
                      pixel_noise_scale=np.float32(pixel_noise_scale))


def truth(config) -> dict:
    """The identified parameters' true values [SI] for ``config``'s loop (pixel_sigma aside)."""
    m = CELL["mount_error"]
    return {"focal_error": CELL["focal_error"], "mount_x": m[0], "mount_y": m[1], "mount_z": m[2], "mount_roll": m[3],
            "mount_pitch": m[4], "mount_yaw": m[5], "latency": config.latency + CELL["latency"],
            "servo_time_constant": config.servo_time_constant * CELL["servo_lag_scale"],
            "pixel_sigma": float(config.pixel_sigma)}


def log_of(seed: int, sensing: str = "ideal", tremor: bool = False, duration: float = 20.0):
    config = sim.default_sim_config(sensing=sensing, max_fault_latency=CELL["latency"])
    traj = sim.scenarios.identification(duration, tremor=tremor, key=jax.random.key(1000 + seed))
    return sim.record_log(paper_gains(), config, traj, jax.random.key(seed), faults=cell_faults()), config


def run_row(seeds: int, sensing: str, tremor: bool) -> dict:
    errors = {k: [] for k in PARAMETERS}
    covered = {k: 0 for k in PARAMETERS}
    found = {k: 0 for k in PARAMETERS}
    failed, t0 = 0, time.perf_counter()
    for seed in range(seeds):
        log, config = log_of(seed, sensing, tremor)
        true = truth(config)
        try:
            model = identify(log)
        except IdentificationError:
            failed += 1
            continue
        for k, p in model.parameters.items():
            if not p.identifiable:
                continue
            found[k] += 1
            errors[k].append(abs(p.value - true[k]))
            covered[k] += int(p.low <= true[k] <= p.high)
    scale = {k: v[2] for k, v in PARAMETERS.items()}
    return {"sensing": sensing, "tremor": tremor, "seeds": seeds, "failed": failed, "seconds": time.perf_counter() - t0,
            "identifiable": found,
            "coverage": {k: (covered[k] / found[k] if found[k] else None) for k in PARAMETERS},
            "max_error_shown_units": {k: (max(errors[k]) * scale[k] if errors[k] else None) for k in PARAMETERS},
            "units": {k: v[1] for k, v in PARAMETERS.items()}}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--out", default=str(RESULTS / "identify_coverage.json"))
    args = p.parse_args(argv)
    rows = [run_row(args.seeds, "ideal", False), run_row(args.seeds, "ideal", True), run_row(args.seeds, "paper", False)]
    for r in rows:
        print(f"\n{r['sensing']} sensing{' + tremor' if r['tremor'] else ''}: {r['seeds']} seeds, {r['failed']} failed, "
              f"{r['seconds']:.0f} s")
        print(f"{'parameter':26s} {'identifiable':>12s} {'coverage':>9s} {'max error':>10s}")
        for k in PARAMETERS:
            cov, err = r["coverage"][k], r["max_error_shown_units"][k]
            print(f"{k + ' [' + r['units'][k] + ']':26s} {r['identifiable'][k]:>12d} "
                  f"{'-' if cov is None else f'{100 * cov:.0f} %':>9s} {'-' if err is None else f'{err:.3g}':>10s}")
    write_json(args.out, {"machine": machine_info(), "cell": CELL, "rows": rows,
                          "command": "python -m benchmarks.identify_coverage"})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
