"""``jaxvs identify``: a servo log -> the identified model's table and file."""

from __future__ import annotations

import dataclasses
from pathlib import Path


def add_parser(sub, out_help: str = "the identified model (JSON)") -> None:
    p = sub.add_parser("identify", help="identify the real camera and arm (focal and hand-eye error, latency, servo lag, "
                                        "pixel noise) from a servo log (jaxvs servo's servo_log.npz, jaxvs.sim.record_log)")
    p.add_argument("log", help="the servo log (.npz)")
    p.add_argument("--out", default="runs/identify/model.json", help=out_help + " (default runs/identify/model.json); "
                   "jaxvs tune --model takes it")
    p.add_argument("--camera", default=None, help="the model camera the pixels are in (default: the log's; "
                   "one that differs from the log's header is refused)")
    p.add_argument("--camera-override", action="store_true",
                   help="take --camera even where it differs from the log's header (a header known to be wrong)")
    p.add_argument("--target", default=None, metavar="X,Y,Z,ROLL,PITCH,YAW",
                   help="the target's world pose [m, rad] when it is known and at rest for the whole log "
                        "(default: unknown, estimated per stretch at rest)")
    p.set_defaults(func=run, out_kind="file")


def run(args) -> int:
    import numpy as np

    from .. import camera_file
    from ._common import CLIError
    from ..identify import IdentificationError, identify
    from ..servo_log import ServoLog

    try:
        log = ServoLog.load(args.log)
    except (FileNotFoundError, ValueError) as exc:
        raise CLIError(f"LOG: {exc}") from exc
    camera = None
    if args.camera:
        try:
            camera = camera_file.load_camera(args.camera)
        except (FileNotFoundError, ValueError) as exc:
            raise CLIError(f"--camera: {exc}") from exc
    target = None
    if args.target is not None:
        try:
            target = np.array([float(v) for v in args.target.split(",")])
        except ValueError:
            raise CLIError(f"--target: expected 6 numbers separated by commas, got {args.target!r}") from None
        if target.shape != (6,) or not np.all(np.isfinite(target)):
            raise CLIError(f"--target: expected 6 finite numbers (x, y, z [m], roll, pitch, yaw [rad]), got {args.target!r}")
    try:
        model = identify(log, camera=camera, target=target, camera_override=args.camera_override)
    except IdentificationError as exc:
        raise CLIError(str(exc)) from exc
    model = dataclasses.replace(model, source=str(args.log))
    print(model.table())
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    print(f"wrote {out} (jaxvs tune --model {out})")
    return 0
