"""``jaxvs tune``: flags to a ``tuning.TuneConfig``, then ``tuning.run_tune``."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ._common import CLIError, EXIT_DIVERGED, load_camera_flag


def beta_max_arg(text: str) -> list:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be 5 comma-separated numbers (x, y, z, A, B), got {text!r}") from None
    from ..io import MAX_GAIN

    if len(values) != 5 or not all(math.isfinite(v) and 0 < v <= MAX_GAIN for v in values):
        raise argparse.ArgumentTypeError(f"must be 5 positive numbers up to {MAX_GAIN:g} (what a gains file holds; m/s on "
                                         f"x, y, z; rad/s on A, B), got {text!r}")
    return values


def cmd_tune(args) -> int:
    import json

    from tuning import TuneConfig, config_hash, load_tune_config, run_tune

    if args.config:
        try:
            config = load_tune_config(args.config)
        except (FileNotFoundError, ValueError) as exc:
            raise CLIError(f"--config: {exc}") from exc
    else:
        config = TuneConfig()
    import dataclasses

    if args.controller:
        config = dataclasses.replace(config, controller=args.controller)
    if args.sensing:
        config = dataclasses.replace(config, sensing=args.sensing)
    from jaxvs.sim.mismatch import NO_MISMATCH

    try:
        if args.mismatch == "none":
            config = dataclasses.replace(config, mismatch=NO_MISMATCH)
        elif args.mismatch == "default":
            from tuning import TRAIN_MISMATCH

            config = dataclasses.replace(config, mismatch=TRAIN_MISMATCH)
        if args.beta_max is not None:
            config = dataclasses.replace(config, beta_max=tuple(args.beta_max))
        if args.no_discrete_condition:
            config = dataclasses.replace(config, discrete_condition=False)
        if args.gradient:
            config = dataclasses.replace(config, gradient=args.gradient)
        if args.float64:
            config = dataclasses.replace(config, float64=True)
        if args.objective:
            config = dataclasses.replace(config, objective=args.objective)
        if args.final_rest is not None:
            config = dataclasses.replace(config, final_rest=args.final_rest)
        if args.camera:
            load_camera_flag(args.camera)
            config = dataclasses.replace(config, camera=str(args.camera))
        if args.model:
            if not Path(args.model).is_file():
                raise CLIError(f"--model: no such file {args.model}")
            try:
                config = dataclasses.replace(config, model=str(args.model))
            except ValueError as exc:
                raise CLIError(f"--model: {exc}") from exc
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    from tuning import gain_limits

    try:
        limits, cmd = gain_limits(config)  # beta_max from the robot and camera: refused here if phi + beta0 cannot fit
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    from tuning import check_out

    try:
        plan = check_out(args.out, resume=args.resume, force=args.force)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    if args.check:
        print(f"tune config OK (hash {config_hash(config)}); {plan}")
        if limits is not None:
            print("beta_max: " + " ".join(f"{v:.4g}" for v in limits.beta_max)
                  + ("" if cmd is None else "  (" + " ".join(cmd.limiting()) + ")"))
        print(json.dumps(dataclasses.asdict(config), indent=2))
        return 0
    summary = run_tune(config, Path(args.out), resume=args.resume, progress=not args.quiet, force=args.force)
    if summary.get("diverged"):
        print(f"jaxvs tune: the objective or its gradient became non-finite at step {summary['steps_run']}; "
              f"exported the best gains before it ({summary['gains_file']})", file=sys.stderr)
        return EXIT_DIVERGED
    return 0
