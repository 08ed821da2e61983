"""``jaxvs sample calib|video|log``: sample data for the camera workflow
(``jaxvs.vision.samples``), each with its truth and the next command."""

from __future__ import annotations

from pathlib import Path

KINDS = ("calib", "video", "log")


def add_parser(sub, parse_simulate) -> None:
    """``parse_simulate(argv) -> args``: ``jaxvs simulate``'s arguments parsed
    with their defaults resolved (the CLI's own parser, passed in so that this
    module does not import the package that imports it)."""
    p = sub.add_parser("sample", help="sample data to try the camera workflow on: board images through a known lens "
                                      "(calib), a rendered ArUco servo video with its sidecar (video), a servo log of a "
                                      "known cell (log)")
    p.add_argument("kind", choices=KINDS, help="calib: images for jaxvs calibrate; video: a video for jaxvs servo; "
                                               "log: a servo log for jaxvs identify")
    p.add_argument("--out", required=True, help="output folder (refused if it holds another run's files, unless --force)")
    p.add_argument("--views", type=int, default=14, help="calib: the number of board images (default 14)")
    p.add_argument("--duration", type=float, default=None,
                   help="video: seconds of Exp. I (default 2); log: seconds of the identification moves (default 20)")
    p.add_argument("--seed", type=int, default=0, help="the noise seed (default 0)")
    p.add_argument("--force", action="store_true", help="replace the sample already in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run, out_kind="folder", parse_simulate=parse_simulate)


def run(args) -> int:
    from ..files import atomic_write_json

    out = Path(args.out)
    made = {"calib": _calib, "video": _video, "log": _log}[args.kind](args, out)
    atomic_write_json(out / "sample.json", {"schema": "jaxvs.sample", "kind": args.kind, "files": made[0], "next": made[1]})
    print(f"wrote {out}/: {', '.join(made[0])}")
    print(f"next: {made[1]}")
    return 0


def _calib(args, out: Path):
    import cv2

    from .. import camera_file
    from ..vision.samples import SAMPLE_BOARD, SAMPLE_LENS, board_views
    from ._common import CLIError

    if not 3 <= args.views <= 200:
        raise CLIError(f"--views must be from 3 to 200, got {args.views}")
    images = out / "images"
    images.mkdir(parents=True, exist_ok=True)
    names = []
    for i, image in enumerate(board_views(args.views, seed=2 + args.seed)):
        name = f"view{i:02d}.png"
        if not cv2.imwrite(str(images / name), image[:, :, ::-1]):
            raise OSError(f"cannot write {images / name}")
        names.append(f"images/{name}")
    camera_file.save_camera(out / "true_camera.json", SAMPLE_LENS, notes="the lens jaxvs sample calib rendered the images through")
    board = SAMPLE_BOARD.spec()
    return (names[:1] + [f"... ({len(names)} images)", "true_camera.json"],
            f"jaxvs calibrate --images {images} --board {board} --out {out.parent / 'camera.json'}")


def _video(args, out: Path):
    from ._common import CLIError

    duration = 2.0 if args.duration is None else args.duration
    if not 0.5 <= duration <= 60.0:
        raise CLIError(f"--duration must be from 0.5 to 60 s for a video, got {duration}")
    sim_args = args.parse_simulate(["--render", "--target", "aruco", "--duration", f"{duration:g}", "--seed", str(args.seed),
                                    "--out", str(out)] + (["--quiet"] if args.quiet else []))
    status = sim_args.func(sim_args)  # this command holds --out's lock
    if status != 0:
        raise CLIError(f"the render failed (jaxvs simulate --render exited {status})")
    from .. import io
    from ..control import paper_gains
    from ..sim.task_limits import command_limits

    limits = command_limits()
    io.save_gains(out / "table1_gains.json", paper_gains("sat"), notes="Table 1 (jaxvs sample video)",
                  limits={"u_max": list(limits.beta_max), "source": limits.as_dict()})
    return (["camera_raw.mkv", "camera_raw.json (its sidecar)", "camera.json", "table1_gains.json", "trace.npz", "camera.mp4"],
            f"jaxvs servo --video {out / 'camera_raw.mkv'} --params {out / 'table1_gains.json'} "
            f"--out {out.parent / 'servo'}")


def _log(args, out: Path):
    import dataclasses

    from ..vision.samples import SAMPLE_CELL, sample_log
    from ._common import CLIError

    duration = 20.0 if args.duration is None else args.duration
    if not 5.0 <= duration <= 600.0:
        raise CLIError(f"--duration must be from 5 to 600 s for a log, got {duration}")
    log = dataclasses.replace(sample_log(duration, seed=args.seed), source="jaxvs sample log")
    log.save(out / "servo_log.npz")
    from ..files import atomic_write_json
    from ..sim.actuator import DEFAULT_LATENCY, SERVO_TIME_CONSTANT

    atomic_write_json(out / "true_cell.json", {"schema": "jaxvs.sample_cell", **SAMPLE_CELL, "arm_latency": DEFAULT_LATENCY,
                                               "servo_time_constant": SERVO_TIME_CONSTANT * SAMPLE_CELL["servo_lag_scale"]})
    return (["servo_log.npz", "true_cell.json"], f"jaxvs identify {out / 'servo_log.npz'} --out {out.parent / 'model.json'}")
