"""Joint margins of the closed loop: HOME and the IK's redundancy, before and now.

The paper's law with Table-1 sat gains, the paper sensing and the paper's
arm, on Exp. I and II (4 seeds each), 64 random scenarios and two circling
targets (16 s each) and a target at rest near the desired pose (2 seeds).
Two set-ups:

* before: HOME with the arm's reach across the gantry (J1 = 0; J2, J3, J4 =
  80, 115, -15 deg), the IK's w_x = 0 condition from 0.006 on and the wrist
  roll pulled home with weight 100, random scenarios as drawn;
* HOME only: this HOME and reachable random scenarios with the earlier IK
  settings (w_x = 0 from 0.006, wrist weight 100);
* now: the defaults (``rv2aj.HOME``, ``IKConfig()``, random scenarios
  scaled into reach with a 10 deg margin).

For each: the least distance of any arm joint to its limits [deg] per
scenario, how many random runs come within 2 deg, the worst tracking error
on the circles, the RMS joint speed at rest. Writes
``benchmarks/results/joint_margins.json``.

    python -m benchmarks.joint_margins
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import jax
import numpy as np

from jaxvs.control import paper_gains
from jaxvs.robot import IKConfig
from jaxvs.robot.description import RV2AJ
from jaxvs.sim import closed_loop as cl, scenarios as sc
from jaxvs.sim.config import default_sim_config
from jaxvs.sim.posture import DESIRED_POSE

from ._common import RESULTS, write_json

OLD_HOME = tuple(np.concatenate([[0.0], np.deg2rad([0.0, 80.0, 115.0, -15.0, 0.0])]))
SETUPS = {
    "before": (dataclasses.replace(RV2AJ, home=OLD_HOME), IKConfig(alignment_weight=100.0, decouple_threshold=0.006), None),
    "HOME only": (RV2AJ, IKConfig(alignment_weight=100.0, decouple_threshold=0.006), sc.REACH_MARGIN),
    "now": (RV2AJ, IKConfig(), sc.REACH_MARGIN),
}
REST = DESIRED_POSE + np.array([0.003, -0.002, 0.003, 0.01, -0.01, 0.0])


def _margin_deg(q, robot):
    q = np.asarray(q, np.float64)
    lo, hi = np.asarray(robot.lower), np.asarray(robot.upper)
    return np.rad2deg(np.minimum(q - lo, hi - q)[..., 1:]).min(axis=(-1, -2))  # per run


def measure(name: str, n_random: int = 64) -> dict:
    robot, ik, reach = SETUPS[name]
    cfg = default_sim_config(law="paper", switch="sat", sensing="paper", robot=robot, ik=ik)
    run = jax.jit(jax.vmap(lambda t, k: cl.rollout(paper_gains("sat"), cfg, t, k)))

    def batch(trajs, seed):
        trajs = sc.for_robot(trajs, robot)
        n = np.shape(trajs.world_poses)[0]
        return run(trajs, jax.random.split(jax.random.key(seed), n))

    out = {}
    for scen, trajs in (("exp1", sc.stack([sc.exp1()] * 4)), ("exp2", sc.stack([sc.exp2(jax.random.key(i)) for i in range(4)]))):
        out[scen + "_least_margin_deg"] = float(_margin_deg(batch(trajs, 0).q, robot).min())
    n = sc.circle().n_steps
    rnd = sc.random_smooth_batch(jax.random.split(jax.random.key(0), n_random), n, reach_margin=reach)
    tr = batch(rnd, 1)
    m = _margin_deg(tr.q, robot)
    out.update(random_runs=n_random, random_within_2deg=int((m < 2.0).sum()), random_median_margin_deg=float(np.median(m)),
               random_least_margin_deg=float(m.min()))
    tr = batch(sc.stack([sc.circle(radius=0.025), sc.circle(radius=0.03)]), 2)
    e = np.abs(np.asarray(tr.e_true, np.float64))[:, 60:]
    out.update(circle_least_margin_deg=float(_margin_deg(tr.q, robot).min()),
               circle_worst_error_cm=float(e[..., :3].max() * 100), circle_worst_error_deg=float(np.rad2deg(e[..., 3:].max())),
               circle_stopped_fraction=float(np.asarray(tr.stopped).mean()))
    tr = batch(sc.stack([sc.static(REST, sc.exp1().n_steps)] * 2), 3)
    qdot = np.rad2deg(np.asarray(tr.qdot, np.float64)[:, 60:, 1:])
    out["rest_worst_joint_rms_deg_s"] = float(np.sqrt((qdot**2).mean(axis=1)).max())
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(RESULTS / "joint_margins.json"))
    args = p.parse_args(argv)
    results = {name: measure(name) for name in SETUPS}
    rows = [("Exp. I, least joint margin [deg]", "exp1_least_margin_deg", "{:.1f}"),
            ("Exp. II, least joint margin [deg]", "exp2_least_margin_deg", "{:.1f}"),
            ("random runs within 2 deg of a limit (of 64)", "random_within_2deg", "{}"),
            ("random runs, median least margin [deg]", "random_median_margin_deg", "{:.1f}"),
            ("circles, least joint margin [deg]", "circle_least_margin_deg", "{:.1f}"),
            ("circles, worst error after 2 s [cm / deg]", None, None),
            ("at rest, worst joint RMS speed [deg/s]", "rest_worst_joint_rms_deg_s", "{:.2f}")]
    print("| | " + " | ".join(results) + " |\n|" + " --- |" * (len(results) + 1))
    for label, key, fmt in rows:
        if key is None:
            cells = [f"{r['circle_worst_error_cm']:.2f} / {r['circle_worst_error_deg']:.2f}" for r in results.values()]
        else:
            cells = [fmt.format(r[key]) for r in results.values()]
        print(f"| {label} | " + " | ".join(cells) + " |")
    write_json(Path(args.out), results)


if __name__ == "__main__":
    main()
