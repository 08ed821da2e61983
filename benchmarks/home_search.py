"""Joint margins of candidate HOME postures over Exp. I and II (kinematic).

For each candidate HOME (gantry 0, the waist J1 given, J2 and J3 on a grid,
J4 = 180 deg - J2 - J3 so the camera looks straight down, J5 = 0), the
paper's experiments are placed relative to that HOME's camera as the
scenarios place them (``jaxvs.sim.scenarios``), and the loop's own IK
(``jaxvs.robot.ik_step``, with its null space) drives the camera from HOME
to each pose the servo would reach: Exp. I's end pose, and Exp. II's
schedule every 0.5 s, each from the last. The score is the least distance
of any arm joint to its limit over those poses. HOME itself is not scored:
the IK's null space moves the arm off a candidate within the first poses,
so a candidate stands for the posture the null space leads it to. Prints
the best candidates.

    python benchmarks/home_search.py --j1 0     # the arm's plane across the gantry (the HOME before this one)
    python benchmarks/home_search.py --j1 90    # the reach along the gantry (rv2aj.HOME's waist)

This is a kinematic bound, not the closed loop: the servo's path between
the poses can come closer to a limit.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from jaxvs import geometry
from jaxvs.robot import IKConfig, forward_kinematics, ik_step, rv2aj
from jaxvs.robot.kinematics import TASK_ROWS
from jaxvs.sim import scenarios as sc
from jaxvs.sim.posture import camera_twist, error_from_pose, relative_pose
from jaxvs.sim.posture import DESIRED_POSE

DESIRED = jnp.asarray(DESIRED_POSE, jnp.float32)
IK_DT, IK_GAIN = 0.1, 5.0  # [s] per iteration, [1/s]: half the error per iteration


def _drive(q, world_pose, iters):
    def body(_, q):
        rel = relative_pose(forward_kinematics(q), world_pose)
        twist = camera_twist(-IK_GAIN * error_from_pose(rel, DESIRED), rel[:3])
        return ik_step(q, twist[jnp.array(TASK_ROWS)], IK_DT, IKConfig())[0]

    q = jax.lax.fori_loop(0, iters, body, q)
    return q, error_from_pose(relative_pose(forward_kinematics(q), world_pose), DESIRED)


def _poses():
    exp1_start = np.asarray(sc.exp1().initial_relative)[None]
    return np.concatenate([exp1_start, sc.exp2_schedule()[::15]]).astype(np.float32)


@jax.jit
def _solve(home, rel):
    T_home = forward_kinematics(home)
    world = jax.vmap(lambda r: geometry.transform_to_pose(T_home @ geometry.pose_to_transform(r)))(rel)
    q1, e1 = _drive(home, world[0], 120)  # Exp. I: from HOME to its end pose

    def follow(q, wp):  # Exp. II: each pose from the last
        q, e = _drive(q, wp, 60)
        return q, (q, e)

    _, (q2, e2) = jax.lax.scan(follow, home, world[1:])
    return jnp.concatenate([q1[None], q2]), jnp.concatenate([e1[None], e2])


def search(j1_deg: float, step: int = 4):
    cands = [[0.0, j1_deg, j2, j3, 180 - j2 - j3, 0.0] for j2 in range(-56, 121, step) for j3 in range(-108, 121, step)
             if -85 <= 180 - j2 - j3 <= 85]
    C = np.asarray(cands, float)
    homes = np.concatenate([C[:, :1], np.deg2rad(C[:, 1:])], 1).astype(np.float32)
    Q, E = jax.vmap(_solve, in_axes=(0, None))(jnp.asarray(homes), jnp.asarray(_poses()))
    Q, E = np.asarray(Q, np.float64), np.asarray(E, np.float64)
    margin = np.rad2deg(np.minimum(Q - rv2aj.LOWER_LIMITS, rv2aj.UPPER_LIMITS - Q)[..., 1:])  # arm joints
    reached = (np.abs(E).max(-1) < 2e-3).all(-1)
    worst = np.where(reached, margin.min((-1, -2)), -np.inf)
    return C, worst, margin.min(-2), reached


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--j1", type=float, default=0.0, help="the waist J1 at HOME [deg] (default 0)")
    p.add_argument("--top", type=int, default=5)
    args = p.parse_args(argv)
    C, worst, per_joint, reached = search(args.j1)
    print(f"{int(reached.sum())} of {len(C)} candidates reach every pose; the best (J1 {args.j1:g} deg):")
    print("| J2, J3, J4 at HOME [deg] | least margin [deg] | per joint J1..J5 [deg] |")
    print("|---|---|---|")
    for i in np.argsort(-worst)[:args.top]:
        print(f"| {C[i, 2]:.0f}, {C[i, 3]:.0f}, {C[i, 4]:.0f} | {worst[i]:.1f} | {', '.join(f'{v:.1f}' for v in per_joint[i])} |")


if __name__ == "__main__":
    main()
