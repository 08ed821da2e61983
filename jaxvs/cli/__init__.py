"""The ``jaxvs`` command line: one module per command (``simulate``,
``evaluate``, ``reproduce``, ``tune``, ``servo``, ``identify``,
``calibrate``, ``bench``), the shared argument types in ``_common``; the
parser and ``main`` here."""

from __future__ import annotations

import argparse
import contextlib
import sys

from ..files import OutputLock, check_writable_file, check_writable_folder
from .. import __version__
from .._cli_checks import check_outputs_not_inputs
from ..names import ARM_PRESETS, CAMERA_MOTIONS, CONTROLLERS, LAWS, SCENARIOS, SENSING_PRESETS, SWITCHES, TARGETS
from ._common import (MAX_SEED, CLIError, Parser, fps_arg,
                      bounded_int, duration_arg, exp2_cut_warning, nonnegative_float, resolution_arg, runs_arg,
                      seed_arg)
from .bench import cmd_bench
from .calibrate import cmd_calibrate
from .evaluate import cmd_evaluate
from .reproduce import cmd_reproduce
from .servo import cmd_servo
from .simulate import cmd_simulate


def build_parser() -> argparse.ArgumentParser:
    """The command line's parser. It imports no JAX (its choices come from
    `jaxvs.names`), so that ``--help`` is fast; each command imports what it
    runs."""
    parser = Parser(prog="jaxvs", description="Position-based visual servoing with sliding-mode control, in JAX.")
    parser.add_argument("--version", action="version", version=f"jaxvs {__version__}")
    parser.add_argument("--no-compile-cache", action="store_true",
                        help="do not use JAX's persistent compilation cache (default: on, in $JAXVS_CACHE_DIR or "
                             "~/.cache/jaxvs/xla; JAXVS_COMPILE_CACHE=0 also turns it off)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def sensing_flag(p, default_help="paper"):
        p.add_argument("--sensing", choices=SENSING_PRESETS, default=None,
                       help=f"sensing preset: simulated pixel noise and the estimator's assumed noise (default {default_help})")
        p.add_argument("--arm", choices=ARM_PRESETS, default=None,
                       help=f"the simulated arm: paper (jaxvs.sim.PAPER_ARM: a joint servo lag, a frame of latency, "
                            f"the stop condition), ideal (each frame's joint rates at once) or runtime (the stop "
                            f"condition alone: what jaxvs servo computes, the real arm being the servo) "
                            f"(default {default_help})")

    def law_flags(p):
        p.add_argument("--law", choices=LAWS, default=None,
                       help="the sliding-mode law, the API's law= (default: the gains file's, else implicit; paper: "
                            "eq. 17 on the paper's arm, a servo lag, one frame of latency and the stop condition)")
        p.add_argument("--no-compile-cache", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)

    def camera_flag(p, default="the paper camera"):
        p.add_argument("--camera", default=None, metavar="FILE",
                       help="camera file (jaxvs.camera JSON, from jaxvs calibrate, or OpenCV's calibration YAML / XML, "
                            f"or a ROS camera_info YAML): intrinsics and lens distortion (default {default})")

    def common(p, duration_help, scenario_default="exp1"):
        p.add_argument("--scenario", choices=SCENARIOS, default=None,
                       help=f"target trajectory (default {scenario_default})")
        p.set_defaults(scenario_default=scenario_default)
        law_flags(p)
        p.add_argument("--switch", choices=SWITCHES, default=None,
                       help="switching function with Table-1 gains when no --params (the API's switch=; default sat; "
                            "tanh and rational take sat's gains)")
        p.add_argument("--params", help="gains file (jaxvs.gains JSON); default Table 1")
        p.add_argument("--seed", type=seed_arg, default=0, help=f"random seed, 0 to {MAX_SEED} (default 0)")
        p.add_argument("--duration", type=duration_arg, default=None, help=duration_help)
        sensing_flag(p)

    p = sub.add_parser("simulate", help="one closed-loop run: trace (.npz), metrics and figures")
    common(p, "seconds (default: exp1 5, exp2 35, random 10)")
    p.add_argument("--out", default="runs/simulate", help="output folder")
    p.add_argument("--render", action="store_true",
                   help="close the loop on MuJoCo-rendered camera images and OpenCV features instead of the analytic "
                        "projection (one run, frame by frame); writes a video of the camera view with the features "
                        "(camera.mp4) and the frames as recorded, lossless (camera_raw.mkv: what jaxvs servo replays)")
    p.add_argument("--video", default=None, help="video file for --render (.mp4, .mkv / .avi (lossless FFV1), or .gif for short runs: a GIF keeps every frame in memory; default OUT/camera.mp4)")
    p.add_argument("--resolution", type=resolution_arg, default=None, metavar="WxH",
                   help="image size, same field of view as the paper lens (default 640x480; 320x240 renders 4x faster)")
    camera_flag(p)
    p.add_argument("--mount", default=None, metavar="FILE",
                   help="the camera's mount on the flange (a jaxvs.mount file, from jaxvs calibrate --hand-eye), in the "
                        "simulated arm and the loop's model of it (default the robot's nominal mount)")
    p.add_argument("--target", choices=TARGETS, default=None,
                   help="the rendered target for --render: four colour discs (default), an 8 cm ArUco marker "
                        "(DICT_4X4_50 id 0, its corners the same model points) or an 8 cm AprilTag (DICT_APRILTAG_36h11 id 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_simulate, out_kind="folder")
    p = sub.add_parser("evaluate", help="batched Monte Carlo evaluation in one jit call")
    common(p, "seconds per run (default: exp1 5, exp2 35, random 10)", scenario_default="random")
    p.add_argument("--runs", type=runs_arg, default=64)
    p.add_argument("--out", default="runs/evaluate/metrics.json",
                   help="output JSON; --compare and --faults write a figure beside it (default runs/evaluate/metrics.json)")
    p.add_argument("--compare", action="store_true",
                   help="compare SMC (Table 1, and --params if given) with PBVS (ViSP-like constant and adaptive gains, "
                        "and --pbvs-params) on exp1, exp2 and random runs with the same seeds; writes OUT and a figure")
    p.add_argument("--pbvs-params", help="tuned PBVS gains file for --compare")
    camera_flag(p)
    p.add_argument("--faults", nargs="*", default=None, metavar="FAULT",
                   help="robustness report: Table-1 gains (and --params) under faults at increasing levels "
                        "(outliers frame_drops occlusion_burst one_marker_hidden latency focal_error mount_error "
                        "joint_speed fast_target; none or 'all': every one)")
    p.add_argument("--chunk-size", type=bounded_int(1, 10**6), default=None, metavar="RUNS",
                   help="runs per compiled call (default: as many as fit in a quarter of the device memory; "
                        "on CPU at most 4096); a large evaluation prints its plan and a progress bar")
    p.add_argument("--distributed", action="store_true",
                   help="join a jax.distributed job (python -m jaxvs.launch -n N -- jaxvs evaluate --distributed ..., or a "
                        "cluster's launcher) and shard the runs over every process's devices; process 0 writes and prints")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_evaluate, out_kind="file")
    from . import tune as _tune

    _tune.add_parser(sub, sensing_flag, camera_flag)
    p = sub.add_parser("reproduce", help="the paper's Exp. I (sign, sat) and Exp. II with Table-1 gains")
    p.add_argument("--out", default="runs/reproduce", help="output folder")
    law_flags(p)  # both switches are run
    p.add_argument("--seed", type=seed_arg, default=0, help=f"random seed, 0 to {MAX_SEED} (default 0)")
    p.add_argument("--params", help="tuned SMC gains file to add to the controller comparison")
    p.add_argument("--pbvs-params", help="tuned PBVS gains file to add to the controller comparison")
    p.add_argument("--compare-runs", type=bounded_int(0, 10**5), default=8,
                   help="runs per scenario in the controller comparison (0: no comparison)")
    sensing_flag(p)
    p.set_defaults(func=cmd_reproduce, out_kind="folder")
    p = sub.add_parser("servo", help="run the servo runtime (jaxvs.runtime.Servo) on a recorded video or a live camera: "
                                     "per-frame commands (CSV, JSON) and an annotated video; no robot is driven "
                                     "(a robot program calls Servo.update itself)")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--video", default=None,
                        help="video file (what the camera recorded; e.g. simulate --render's camera_raw.mkv)")
    source.add_argument("--capture", default=None, metavar="DEVICE",
                        help="a live camera: a cv2.VideoCapture device index (0, 1, ...) or a device path; frames are "
                             "timed by the clock as they arrive")
    p.add_argument("--params", required=True, help="gains file (jaxvs.gains JSON)")
    camera_flag(p, "the video's sidecar's, else the paper camera")
    p.add_argument("--joints", default=None, metavar="FILE",
                   help="joint positions per frame: a trace .npz (array q, as jaxvs simulate writes) or a CSV of rows; "
                        "default: the video's sidecar's, else an ideal robot from HOME that runs each frame's joint "
                        "velocities")
    p.add_argument("--mount", default=None, metavar="FILE",
                   help="the camera's mount on the flange (a jaxvs.mount file, from jaxvs calibrate --hand-eye; default "
                        "the robot's nominal mount)")
    p.add_argument("--timestamps", default=None, metavar="FILE",
                   help="per-frame times [s] of --video: one a line (text / CSV, first column) or an .npz array t; "
                        "default: frame k at k / fps")
    p.add_argument("--target", choices=TARGETS, default=None,
                   help="the target in the video: an 8 cm ArUco marker (DICT_4X4_50 id 0), an 8 cm AprilTag "
                        "(DICT_APRILTAG_36h11 id 0) or the colour discs (default: "
                        "the video's sidecar VIDEO.json, which jaxvs simulate --render writes, else aruco)")
    p.add_argument("--controller", choices=CONTROLLERS, default=None, help="refuse a gains file for another controller")
    p.add_argument("--allow-unlimited", action="store_true",
                   help="accept a gains file without command limits (jaxvs tune writes them; default: refuse it)")
    p.add_argument("--latency", type=nonnegative_float, default=0.0, metavar="SECONDS",
                   help="the known latency from exposure to the command running, compensated by predicting the "
                        "estimate to then (default 0; below the command time-out)")
    p.add_argument("--fps", type=fps_arg, default=None,
                   help="frame rate of --video for the timestamps, or asked of --capture (default: the source's)")
    p.add_argument("--camera-motion", choices=CAMERA_MOTIONS, default="measured",
                   help="what the Kalman filter is told of the camera's motion: measured from the joints read back "
                        "(default; the simulator's way) or the command sent (wrong by the lag on a lagging arm)")
    p.add_argument("--max-frames", type=bounded_int(1, 10**9), default=None, metavar="N",
                   help="stop after N frames (a live camera runs until its stream ends or Ctrl-C)")
    p.add_argument("--out", default="runs/servo", help="output folder (refused if it holds another run's files, unless --force)")
    p.add_argument("--force", action="store_true", help="replace the servo run already in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_servo, out_kind="folder")

    from . import identify as _identify
    from . import sample as _sample

    _identify.add_parser(sub)
    _sample.add_parser(sub, _parse_simulate)

    p = sub.add_parser("calibrate", help="calibrate a camera (intrinsics, lens distortion) from images of a board; "
                                         "writes a camera file for --camera")
    p.add_argument("--images", required=True, help="folder of board images (.png, .jpg, ...), all the same size")
    p.add_argument("--board", required=True, metavar="SPEC",
                   help="checkerboard:COLSxROWS:SQUARE_M (inner corners, square side in m) or "
                        "charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT_4X4_50] (squares, square and marker sides in m)")
    p.add_argument("--min-views", type=bounded_int(3, 10**4), default=6, help="fewest images with the board found (default 6)")
    p.add_argument("--fix-k3", action="store_true", help="hold k3 at 0 (views that do not reach the image corners cannot fit it)")
    p.add_argument("--fix-tangential", action="store_true", help="hold the tangential terms p1, p2 at 0")
    p.add_argument("--hand-eye", action="store_true",
                   help="calibrate the camera's mount on the flange instead (cv2.calibrateHandEye): views of a still "
                        "board at several robot poses; needs --camera and --joints; writes a jaxvs.mount file")
    p.add_argument("--camera", default=None, metavar="FILE", help="with --hand-eye: the calibrated camera file")
    p.add_argument("--joints", default=None, metavar="FILE",
                   help="with --hand-eye: the robot's joints at each image (CSV rows or a .npz array q, in file-name order)")
    p.add_argument("--out", default=None, help="output file: the camera file (jaxvs.camera JSON, or OpenCV's YAML / XML by "
                                              "suffix; default camera.json) "
                                              "or, with --hand-eye, the mount file (default mount.json)")
    p.set_defaults(func=cmd_calibrate, out_kind="file")
    p = sub.add_parser("bench", help="throughput of the closed loop, estimator and tuner vs a NumPy + filterpy baseline")
    p.add_argument("--device", choices=("cpu", "gpu"), default="cpu")
    p.add_argument("--out", default="runs/bench/bench.json",
                   help="output JSON (a scaling plot is written next to it, .png; default runs/bench/bench.json)")
    p.add_argument("--batches", type=bounded_int(1, 10**6), nargs="+", default=None,
                   help="closed-loop batch sizes (default cpu: 1 16 256 1024 4096; gpu: 1 ... 100000)")
    p.add_argument("--steps", type=bounded_int(2, 10**5), default=None, help="closed-loop steps per run (default cpu 150, gpu 1050)")
    p.add_argument("--no-baseline", action="store_true", help="skip the NumPy + filterpy baseline")
    p.add_argument("--no-tuning", action="store_true", help="skip the tuner's steps/s")
    p.set_defaults(func=cmd_bench, out_kind="file")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return 2
    kind = getattr(args, "out_kind", None)
    try:
        _resolve_defaults(args)
        if args.command in (*_COMPILING_COMMANDS, "servo", "bench"):
            from .._precision import matmul_precision

            matmul_precision()  # JAXVS_MATMUL_PRECISION, before any work
        if getattr(args, "out", None) is not None:
            check_outputs_not_inputs(args)
    except (CLIError, ValueError) as exc:
        print(f"jaxvs {args.command}: error: {exc}", file=sys.stderr)
        return 2
    if getattr(args, "distributed", False):  # before anything starts JAX's backend
        from ..distributed import initialize

        try:
            initialize()
        except (ValueError, RuntimeError) as exc:
            print(f"jaxvs {args.command}: error: --distributed: {' '.join(str(exc).split())[:500]}", file=sys.stderr)
            return 2
    compiles = args.command in _COMPILING_COMMANDS
    if compiles:
        _compile_setup(args)
    try:
        if kind == "folder":
            with _folder_lock(args):
                return int(args.func(args))
        if kind == "file":
            check_writable_file(args.out, "--out")
        return int(args.func(args))
    except (CLIError, ValueError, OSError, OverflowError, RecursionError) as exc:
        # Bad input, a file that cannot be read or written: one line, exit 2.
        message = " ".join(str(exc).split()) or type(exc).__name__
        print(f"jaxvs {args.command}: error: {message[:2000]}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"jaxvs {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # OpenCV's own error on a bad input (collinear points, ...): one line, exit 2
        if type(exc).__module__.split(".")[0] != "cv2":
            raise
        message = " ".join(str(exc).split())
        print(f"jaxvs {args.command}: error: OpenCV refused the input: {message[-300:]}", file=sys.stderr)
        return 2
    finally:
        if compiles:
            from ..compilation import report_compiles

            report_compiles(False)


@contextlib.contextmanager
def _folder_lock(args):
    """``--out``'s lock around a folder command. In a ``--distributed`` job
    only process 0 checks the folder and takes the lock; the others learn
    whether it did, so that all stop, or none does."""
    if not getattr(args, "distributed", False):
        check_writable_folder(args.out, "--out")
        with OutputLock(args.out, f"jaxvs {args.command}"):
            yield
        return
    from ..distributed import on_main

    def take():
        check_writable_folder(args.out, "--out")
        return OutputLock(args.out, f"jaxvs {args.command} (process 0 of a jax.distributed job)").__enter__()

    lock = on_main(take, "process 0 of the job refused --out (its error says why)")
    try:
        yield
    finally:
        if lock is not None:
            lock.__exit__(None, None, None)


def _parse_simulate(argv: list[str]):
    """``jaxvs simulate ARGV``'s arguments with their defaults resolved (``jaxvs sample video`` renders through it)."""
    args = build_parser().parse_args(["simulate", *argv])
    _resolve_defaults(args)
    return args


def _resolve_defaults(args) -> None:
    """Defaults that depend on other flags, and flags a mode would ignore."""
    if hasattr(args, "scenario_default"):
        given = args.scenario is not None
        if args.command == "evaluate" and (args.compare or args.faults is not None):
            mode = "--compare (exp1, exp2 and random runs)" if args.compare else "--faults (exp1 runs)"
            for flag, value in (("--scenario", args.scenario), ("--switch", args.switch)):
                if value is not None:
                    raise CLIError(f"{flag} is not used by {mode}; leave it out")
            if args.compare:
                exp2_cut_warning(args.duration, " (the --compare scenario)")
        args.scenario = args.scenario if given else args.scenario_default
        if args.scenario == "exp2" and not (args.command == "evaluate" and (args.compare or args.faults is not None)):
            exp2_cut_warning(args.duration, "")
    if args.command == "reproduce":
        args.law = args.law or "implicit"
    if args.command == "calibrate":
        if args.out is None:
            args.out = "mount.json" if args.hand_eye else "camera.json"
        if not args.hand_eye and (args.camera or args.joints):
            raise CLIError("--camera and --joints are used with --hand-eye; leave them out")
        if args.hand_eye and (args.fix_k3 or args.fix_tangential):
            raise CLIError("--fix-k3 / --fix-tangential apply to the camera calibration, not --hand-eye")


#: Commands that compile the loop (bench is left out: it measures compile time).
_COMPILING_COMMANDS = ("simulate", "evaluate", "tune", "reproduce", "identify")


def _compile_setup(args) -> None:
    """The persistent compilation cache (unless --no-compile-cache or
    JAXVS_COMPILE_CACHE=0) and "compiling ..." lines (unless --quiet);
    compiles are counted either way (`jaxvs.compilation.describe_compiles`)."""
    from .. import compilation

    if not (args.no_compile_cache or compilation.cache_disabled_by_env()):
        try:
            compilation.enable_cache()
        except ValueError as exc:  # an unwritable cache folder must not stop the run
            print(f"jaxvs {args.command}: warning: {exc}; running without the compile cache", file=sys.stderr)
    # The lines unless --quiet; the counts always (the main job's summary line).
    lines = not getattr(args, "quiet", False)
    if lines and getattr(args, "distributed", False):  # process 0 prints
        from ..distributed import is_main

        lines = is_main()
    compilation.report_compiles(lines=lines)


from ._common import EXIT_DIVERGED  # noqa: E402  (the exit status of a diverged tune, part of the CLI's contract)

__all__ = ["main", "build_parser", "CLIError", "EXIT_DIVERGED"]
