"""Pixel-noise calibration: features extracted from MuJoCo-rendered images vs
the analytic projection, over random poses (the figure in the README).

Run: ``python -m benchmarks.pixel_noise [--poses N] [--out FILE]``. The paper
camera (640 x 480, |f| = 375 px) and the 8 cm target, rendered with the
default sensor noise and blur of ``jaxvs.vision.SceneRenderer``, poses from
``jaxvs.vision.random_relative_poses`` (depth 12-60 cm, tilts up to 35 deg).
This measurement set ``jaxvs.camera.DEFAULT_PIXEL_SIGMA``. ``--target aruco``:
the same for the corners of an 8 cm ArUco marker (``jaxvs.vision.ArucoTarget``,
OpenCV's detector with sub-pixel refinement), written to
``pixel_noise_aruco.json``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


import jaxvs  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from jaxvs import camera as cam
from jaxvs.vision import (DEFAULT_BLUR, DEFAULT_SENSOR_NOISE, ArucoTarget, SceneRenderer, measure_pixel_error, plot_pixel_error,
                          summarize_pixel_error)

from ._common import RESULTS, machine_info, write_json


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--target", choices=("discs", "aruco"), default="discs")
    parser.add_argument("--out", default=None, help="default benchmarks/results/pixel_noise[_aruco].json")
    args = parser.parse_args(argv)
    args.out = args.out or str(RESULTS / ("pixel_noise.json" if args.target == "discs" else "pixel_noise_aruco.json"))
    target = ArucoTarget() if args.target == "aruco" else None
    camera = cam.paper_camera()
    rows = {}
    t0 = time.perf_counter()
    for label, noise, blur in (("ideal image", 0.0, 0.0), ("default camera", DEFAULT_SENSOR_NOISE, DEFAULT_BLUR),
                               ("noisy camera", 3 * DEFAULT_SENSOR_NOISE, 2 * DEFAULT_BLUR)):
        with SceneRenderer(camera, target=target, sensor_noise=noise, blur=blur, seed=args.seed) as renderer:
            result = measure_pixel_error(camera, n_poses=args.poses, seed=args.seed, renderer=renderer, target=target)
        summary = summarize_pixel_error(result)
        rows[label] = {"sensor_noise_dn": noise, "blur_px": blur, **summary}
        print(f"{label:15s} (noise {noise:g} DN, blur {blur:g} px): RMS {summary['rms_px']:.3f} px, "
              f"bias ({summary['bias_px'][0]:+.3f}, {summary['bias_px'][1]:+.3f}) px, "
              f"working range {summary['working_rms_px']:.3f} px, p95 |e| {summary['radial_p50_p95_p99_px'][1]:.3f} px, detected {100 * summary['detected_fraction']:.1f} %; "
              "RMS by depth " + ", ".join(f"{100 * b['depth_m'][0]:.0f}-{100 * b['depth_m'][1]:.0f} cm {b['rms_px']:.3f}" for b in summary["by_depth"]))
        if label == "default camera":
            figure = plot_pixel_error(result, Path(args.out).with_suffix(".png"), sigma_model=cam.DEFAULT_PIXEL_SIGMA,
                                      title=f"{args.target}: rendered + extracted vs projected, {args.poses} poses, paper camera 640x480")
    payload = {"benchmark": "pixel_noise", "target": args.target, "poses": args.poses, "seed": args.seed, "camera": "paper 640x480",
               "default_pixel_sigma_px": cam.DEFAULT_PIXEL_SIGMA, "seconds": round(time.perf_counter() - t0, 1),
               "machine": machine_info(), "results": rows}
    write_json(args.out, payload)
    print("wrote", args.out, "and", figure)
    return payload


if __name__ == "__main__":
    main()
