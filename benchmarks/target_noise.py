"""Single-frame pose noise of the UKO vs marker-square size and distance (the default-target choice).

Run: ``python -m benchmarks.target_noise [--out FILE]``. For a fronto-parallel
square target straight ahead, 2000 noise seeds of 0.5 px pixel noise, the
std of the UKO's maximum-likelihood pose per axis (mm, deg). This is what
set ``jaxvs.camera.DEFAULT_TARGET_SIDE`` = 8 cm.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from jaxvs import camera as cam
from jaxvs.estimation import uko_estimate

from ._common import RESULTS, machine_info, write_json


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2000)
    parser.add_argument("--out", default=str(RESULTS / "target_noise.json"))
    args = parser.parse_args(argv)
    c = cam.paper_camera()
    rows = []
    for side in (0.04, 0.06, 0.08):
        for z in (0.18, 0.28):
            pts = np.asarray(cam.square_target(side))
            pose = jnp.array([0.0, 0.0, z, 0.0, 0.0, 0.0])
            pix0 = cam.project(c, pose, pts)[0]
            keys = jax.random.split(jax.random.key(0), args.seeds)
            est = jax.jit(jax.vmap(lambda k: uko_estimate(c, pts, cam.add_pixel_noise(k, pix0, 0.5), init_pose=pose).pose))(keys)
            err = np.asarray(est) - np.asarray(pose)
            row = {
                "side_m": side, "distance_m": z,
                "std_mm": [round(float(v), 3) for v in 1000 * err[:, :3].std(0)],
                "std_deg": [round(float(v), 3) for v in np.degrees(err[:, 3:].std(0))],
            }
            rows.append(row)
            print(f"side {side * 100:.0f} cm at {z * 100:.0f} cm: std x y z {row['std_mm']} mm, roll (A) pitch (B) yaw {row['std_deg']} deg")
    payload = {"benchmark": "target_noise", "pixel_sigma_px": 0.5, "seeds": args.seeds, "machine": machine_info(), "results": rows}
    write_json(args.out, payload)
    print("wrote", args.out)
    return payload


if __name__ == "__main__":
    main()
