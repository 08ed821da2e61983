"""Calibration on MuJoCo-rendered boards: how close ``jaxvs calibrate``'s
OpenCV pipeline gets to the camera the images were rendered with (the
README table).

Run: ``python -m benchmarks.calibrate_rendered [--seeds 6] [--out FILE]``.
The camera: fx 380, fy 376, principal point (327.3, 236.1) px, barrel
distortion k1 -0.28, k2 0.09, p1 1.2e-3, p2 -8e-4, k3 -0.012 at 640 x 480
(the pinhole render remapped through the lens, ``jaxvs.vision.lens_map``),
default sensor noise and blur. Boards: a 9x6 checkerboard of 2 cm squares
(20 views at 30-50 cm, tilts up to 35 deg) and an 8x6 ChArUco board of
3 cm squares (20 views at 28-42 cm, tilts up to 40 deg); poses from
``jaxvs.vision.random_relative_poses`` with the board inside the image.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import jaxvs  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from jaxvs import camera as cam
from jaxvs.vision import CharucoBoard, Checkerboard, SceneRenderer
from jaxvs.vision.camera_calibration import calibrate_camera
from jaxvs.vision.pixel_noise import random_relative_poses

from ._common import RESULTS, machine_info, write_json

TRUE = cam.Camera(fx=380.0, fy=376.0, cx=327.3, cy=236.1, dist_coeffs=np.array([-0.28, 0.09, 1.2e-3, -8e-4, -0.012]))
BOARDS = ((Checkerboard(9, 6, 0.02), 20, (0.3, 0.5), 35), (CharucoBoard(8, 6, 0.03, 0.0225), 20, (0.28, 0.42), 40))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--out", default=str(RESULTS / "calibration_rendered.json"))
    args = parser.parse_args(argv)
    rows = []
    t0 = time.perf_counter()
    for board, n, z_range, tilt in BOARDS:
        for seed in range(args.seeds):
            poses = random_relative_poses(TRUE, board.points_obj, n, seed=seed, z_range=z_range, max_in_plane_deg=20,
                                          max_tilt_deg=tilt, margin_px=15)
            with SceneRenderer(TRUE, target=board, seed=seed) as r:
                images = [r.render_relative(p) for p in poses]
            res = calibrate_camera(images, board)
            c = res.camera
            row = {"board": board.spec(), "seed": seed, "views": len(res.views), "of": n, "rms_px": res.rms_px,
                   "fx_error_pct": 100 * (c.fx / TRUE.fx - 1), "fy_error_pct": 100 * (c.fy / TRUE.fy - 1),
                   "cx_error_px": c.cx - TRUE.cx, "cy_error_px": c.cy - TRUE.cy,
                   "dist_coeffs": np.asarray(c.dist_coeffs).tolist()}
            rows.append(row)
            print(f"{board.kind:12s} seed {seed}: {row['views']}/{n} views, RMS {row['rms_px']:.3f} px, fx {row['fx_error_pct']:+.2f} %, "
                  f"fy {row['fy_error_pct']:+.2f} %, cx {row['cx_error_px']:+.2f} px, cy {row['cy_error_px']:+.2f} px")
    payload = {"benchmark": "calibration_rendered", "true_camera": {"fx": 380.0, "fy": 376.0, "cx": 327.3, "cy": 236.1,
                                                                     "dist_coeffs": np.asarray(TRUE.dist_coeffs).tolist()},
               "rows": rows, "seconds": round(time.perf_counter() - t0, 1), "machine": machine_info()}
    write_json(args.out, payload)
    print("wrote", args.out)
    return payload


if __name__ == "__main__":
    main()
