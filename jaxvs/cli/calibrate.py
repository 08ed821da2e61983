"""``jaxvs calibrate``: camera intrinsics and distortion, or the hand-eye mount."""

from __future__ import annotations

import sys

from ._common import CLIError, load_camera_flag
from .servo import read_joints


def cmd_calibrate(args) -> int:
    from .. import camera_file
    from ..vision.camera_calibration import calibrate_camera, read_images
    from ..vision.targets import parse_board

    board = parse_board(args.board)
    named = read_images(args.images)
    if args.hand_eye:
        return _hand_eye(args, board, named)
    try:
        result = calibrate_camera([im for _, im in named], board, min_views=args.min_views, names=[n for n, _ in named],
                                  fix_k3=args.fix_k3, fix_tangential=args.fix_tangential)
    except ValueError as exc:
        raise CLIError(f"--images {args.images}: {str(exc).removeprefix('images: ')}") from exc
    c = result.camera
    camera_file.save_camera(args.out, c, calibration={**result.report(), "images": str(args.images)},
                   notes=f"jaxvs calibrate --board {board.spec()}")
    d = ", ".join(f"{v:+.5f}" for v in c.dist_coeffs)
    print(f"{len(result.views)} of {len(named)} images with the board ({board.spec()}); RMS reprojection error "
          f"{result.rms_px:.3f} px")
    print(f"  {c.width}x{c.height}: fx {c.fx:.3f} fy {c.fy:.3f} cx {c.cx:.3f} cy {c.cy:.3f} px (continuous pixels: "
          f"OpenCV's cx, cy + 0.5); k1, k2, p1, p2, k3 = {d}")
    sd = result.std
    print("  std: " + " ".join(f"{k} {sd[k]:.3g}" for k in ("fx", "fy", "cx", "cy") if k in sd) + " px; at the corners "
          + " ".join(f"{k} {v:.2g}" for k, v in result.corner_std_px().items()) + " px"
          + (f" ({', '.join(result.fixed)} fixed at 0)" if result.fixed else ""))
    print(f"  coverage {100 * result.coverage:.0f} % of the image; board tilt {result.tilt_deg[0]:.0f}-{result.tilt_deg[1]:.0f} "
          f"deg, orientations spanning {result.tilt_spread_deg:.0f} deg")
    for w in result.warnings():
        print(f"jaxvs calibrate: warning: {w}", file=sys.stderr)
    if result.rejected:
        print(f"  board not found in: {', '.join(result.rejected)}")
    print(f"wrote {args.out}")
    return 0


def _hand_eye(args, board, named) -> int:
    import numpy as np

    from .. import mount_file
    from ..robot.description import RV2AJ
    from ..vision.handeye import calibrate_hand_eye

    if not args.camera or not args.joints:
        raise CLIError("--hand-eye needs --camera (the calibrated camera file) and --joints (one row per image)")
    camera = load_camera_flag(args.camera)
    joints = read_joints(args.joints, len(named), RV2AJ.n_joints)
    if joints.shape[0] != len(named):
        raise CLIError(f"--joints: {joints.shape[0]} rows for {len(named)} images (one row per image, in file-name order)")
    try:
        result = calibrate_hand_eye([im for _, im in named], board, camera, joints, names=[n for n, _ in named])
    except ValueError as exc:
        text = str(exc)
        raise CLIError(f"--{text}" if text.startswith(("joints", "images")) else text) from exc
    err = result.mount_error(RV2AJ)
    mount_file.save_mount(args.out, result.flange_camera, robot_name=RV2AJ.name, mount_error=err,
                  calibration={**result.report(), "images": str(args.images)},
                  notes=f"jaxvs calibrate --hand-eye --board {board.spec()}")
    print(f"{len(result.views)} of {len(named)} views ({result.method}): the board's pose in the base spreads "
          f"{result.board_spread_mm:.2f} mm / {result.board_spread_deg:.2f} deg over them")
    print(f"  mount error against {RV2AJ.name}'s nominal mount: x {err[0] * 1e3:+.2f} y {err[1] * 1e3:+.2f} "
          f"z {err[2] * 1e3:+.2f} mm, roll {np.degrees(err[3]):+.3f} pitch {np.degrees(err[4]):+.3f} "
          f"yaw {np.degrees(err[5]):+.3f} deg")
    print(f"wrote {args.out}")
    return 0
