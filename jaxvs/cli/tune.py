"""``jaxvs tune``, the main job: its flags, the config they make
([`tuning.TuneConfig`][tuning.TuneConfig]), the run ([`run_tune`][jaxvs.cli.tune.run_tune]: tune, compare
with the start on the held-out runs, export) and its printed table."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ._common import CLIError, EXIT_DIVERGED, bounded_int, load_camera_flag, nonnegative_float, seed_arg

if TYPE_CHECKING:
    from tuning import TuneConfig

__all__ = ["add_parser", "cmd_tune", "check_out", "run_tune"]


def add_parser(sub, sensing_flag, camera_flag) -> None:
    """The ``tune`` subcommand's flags (the shared ``--sensing`` / ``--arm`` and
    ``--camera`` come from the parser's own helpers)."""
    p = sub.add_parser("tune", help="tune per-axis lambda, beta0, eps by gradient and export them")
    p.add_argument("--config", help="TuneConfig as JSON (its field names); default: the built-in config")
    p.add_argument("--out", default="runs/tune", help="output folder (tuned_gains.json, loss.png, ...)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz (refused if it is another config's)")
    p.add_argument("--force", action="store_true", help="overwrite a finished run's gains in OUT (default: refuse)")
    p.add_argument("--check", action="store_true", help="validate the config and --out, print the config, and stop")
    from jaxvs.names import CONTROLLERS, DEFAULT_FINAL_REST, MIN_RESTING_DURATION, OBJECTIVES, REST_RAMP, RUN_CAP

    p.add_argument("--controller", choices=CONTROLLERS, default=None,
                   help="tune the sliding-mode gains (default), the adaptive law's or the classical PBVS gains")
    p.add_argument("--steps", type=bounded_int(1, 10**6), default=None,
                   help="training steps (TuneConfig.steps; default the config's, 60)")
    p.add_argument("--seed", type=seed_arg, default=None,
                   help="seed of the training, validation and held-out runs (TuneConfig.seed; default the config's, 0)")
    p.add_argument("--mismatch", choices=("default", "none"), default=None,
                   help="train on model mismatch drawn per run (default: jaxvs.sim.mismatch.TRAIN_MISMATCH, which "
                        "--check prints) or on the nominal model (none)")
    p.add_argument("--objective", choices=OBJECTIVES, default=None,
                   help=f"{OBJECTIVES[0]} (default: each run's terms saturate at {RUN_CAP:g}x Table 1's mean, so a lost or "
                        f"diverged run adds a bounded cost) or {OBJECTIVES[1]} (the plain means, the earlier objective)")
    p.add_argument("--cvar", type=float, default=None, metavar="Q",
                   help="train and validate on the mean of the worst fraction Q of the runs (CVaR, 0 < Q <= 1) "
                        "instead of the mean of all")
    p.add_argument("--final-rest", type=nonnegative_float, default=None, metavar="SECONDS",
                   help=f"seconds at the end of every run with the target at rest (it stops over {REST_RAMP:g} s first), "
                        f"so the success band is judged at rest (default {DEFAULT_FINAL_REST:g} on runs of "
                        f"{MIN_RESTING_DURATION:g} s or more; 0: moving to the end)")
    p.add_argument("--beta-max", type=beta_max_arg, default=None, metavar="X,Y,Z,A,B",
                   help="command limits [m/s, rad/s] beta stays under (default: from the robot's joint speeds and the camera)")
    from jaxvs.names import ESTIMATOR_GRADIENTS

    p.add_argument("--gradient", choices=ESTIMATOR_GRADIENTS, default=None,
                   help="derivatives through the estimator: as the identity on the pose (default, 3x cheaper) or exact")
    p.add_argument("--float64", action="store_true",
                   help="tune in float64 (default float32: the same runs, gradients within 1 %% in direction; "
                        "docs/numerics.md)")
    camera_flag(p)
    p.add_argument("--model", default=None, metavar="FILE",
                   help="an identified model (jaxvs identify): train and hold out on mismatch centred on it, with widths "
                        "from its intervals (default: the mismatch ranges above)")
    p.add_argument("--no-discrete-condition", action="store_true",
                   help="do not keep the 30 Hz sampled-data margin (default: kept >= 0.5 for the sat switch)")
    p.add_argument("--no-compile-cache", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    sensing_flag(p, "the config's, paper")
    p.add_argument("--distributed", action="store_true",
                   help="join a jax.distributed job (python -m jaxvs.launch -n N -- jaxvs tune --distributed ..., or a "
                        "cluster's launcher) and shard each minibatch over every process's devices; process 0 writes "
                        "and prints")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_tune, out_kind="folder")


def beta_max_arg(text: str) -> list:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be 5 comma-separated numbers (x, y, z, A, B), got {text!r}") from None
    from ..files import MAX_GAIN

    if len(values) != 5 or not all(math.isfinite(v) and 0 < v <= MAX_GAIN for v in values):
        raise argparse.ArgumentTypeError(f"must be 5 positive numbers up to {MAX_GAIN:g} (what a gains file holds; m/s on "
                                         f"x, y, z; rad/s on A, B), got {text!r}")
    return values


def cmd_tune(args) -> int:
    import json

    from tuning import TuneConfig, config_hash, load_tune_config

    if args.config:
        try:
            config = load_tune_config(args.config)
        except (FileNotFoundError, ValueError) as exc:
            raise CLIError(f"--config: {exc}") from exc
    else:
        config = TuneConfig()
    if args.controller:
        config = dataclasses.replace(config, controller=args.controller)
    for flag in ("steps", "seed"):
        if getattr(args, flag) is not None:
            try:
                config = dataclasses.replace(config, **{flag: getattr(args, flag)})
            except ValueError as exc:
                raise CLIError(f"--{flag}: {exc}") from exc
    if args.sensing:
        config = dataclasses.replace(config, sensing=args.sensing)
    if args.arm:
        config = dataclasses.replace(config, arm=args.arm)
    from jaxvs.sim.mismatch import NO_MISMATCH

    try:
        if args.mismatch == "none":
            config = dataclasses.replace(config, mismatch=NO_MISMATCH)
        elif args.mismatch == "default":
            from jaxvs.sim.mismatch import TRAIN_MISMATCH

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
        if args.cvar is not None:
            config = dataclasses.replace(config, cvar=args.cvar)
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
    from jaxvs._cli_checks import check_evaluation_fits
    from jaxvs.names import PAPER_FRAME_RATE
    from tuning import gain_limits

    try:  # the run sets fit in memory (they are made before any compile): refused here, before --check says OK
        n_runs = config.train_runs + config.val_runs + 2 * config.test_runs
        # The source trajectories are played faster for the target-speed mismatch: up to twice as many frames.
        check_evaluation_fits(n_runs, 2 * int(round(config.duration * PAPER_FRAME_RATE)), PAPER_FRAME_RATE)
    except ValueError as exc:
        raise CLIError(f"--config: {exc}") from exc
    try:
        limits, cmd = gain_limits(config)  # beta_max from the robot and camera: refused here if phi + beta0 cannot fit
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    from jaxvs.distributed import is_main, on_main

    # In a --distributed job process 0 checks the folder, and every process stops if it refuses.
    plan = on_main(lambda: check_out(args.out, resume=args.resume, force=args.force),
                   "process 0 of the job refused --out (its error says why)")
    main = is_main()
    if args.check and not main:
        return 0
    if args.check:
        print(f"tune config OK (hash {config_hash(config)}); {plan}")
        if limits is not None:
            print("beta_max: " + " ".join(f"{v:.4g}" for v in limits.beta_max)
                  + ("" if cmd is None else "  (" + " ".join(cmd.limiting()) + ")"))
        print(json.dumps(dataclasses.asdict(config), indent=2))
        return 0
    summary = run_tune(config, Path(args.out), resume=args.resume, progress=not args.quiet, force=args.force)
    if summary.get("diverged"):
        if main:
            print(f"jaxvs tune: the objective or its gradient became non-finite at step {summary['steps_run']}; "
                  f"exported the best gains before it ({summary['gains_file']})", file=sys.stderr)
        return EXIT_DIVERGED
    return 0


def _start_label(config, short: bool = False) -> str:
    """What the tables and figures call the start: the registered
    controller's ``initial_label`` ("Table 1", "ViSP adaptive"), with the
    switch it is for unless ``short``."""
    from jaxvs.control import controller_entry

    label = controller_entry(config.controller).initial_label
    switch = config.controller_settings.get("switch")
    return label if short or switch is None else f"{label} ({switch})"


def _table(cols: dict) -> str:
    """The held-out table: one column per (label, aggregate) in ``cols``."""
    axes = ("x", "y", "z", "A", "B")
    names = list(cols)
    width = max(14, *(len(n) + 2 for n in names))
    lines = [f"{'held-out runs':<30}" + "".join(f"{n:>{width}}" for n in names)]

    def row(label, values, fmt):
        lines.append(f"{label:<30}" + "".join(f"{v:>{width}{fmt}}" if v is not None else f"{'-':>{width}}" for v in values))

    row("success rate", [cols[n]["success_rate"] for n in names], ".0%")
    if all("success_interval" in cols[n] for n in names):
        lines.append(f"{'  95 % interval':<30}" + "".join(
            f"{'[{:.0f}, {:.0f}]'.format(*(100 * np.asarray(cols[n]['success_interval']))):>{width}}" for n in names))
    lines.append(f"{'runs target lost / diverged':<30}" + "".join(
        f"{str(cols[n].get('n_target_lost', 0)) + ' / ' + str(cols[n].get('n_diverged', 0)):>{width}}" for n in names))
    for i, a in enumerate(axes):
        unit = "cm" if i < 3 else "deg"
        row(f"tracking RMS {a} [{unit}]", [cols[n]["rms_error"][i] for n in names], ".3f")
    row("settling time, worst axis [s]", [float(np.max(cols[n]["settling_time"])) for n in names], ".2f")
    row("settled runs, worst axis", [min(cols[n]["settled_fraction"]) for n in names], ".0%")
    row("chattering, sum TV(u)", [sum(cols[n]["chattering"]) for n in names], ".3f")
    if all(cols[n].get("lyapunov_violation") is not None for n in names):
        row("Lyapunov violations (mean)", [float(np.mean(cols[n]["lyapunov_violation"])) for n in names], ".3f")
    if all("objective" in cols[n] for n in names):
        row("objective (normalized)", [cols[n]["objective"] for n in names], ".3f")
    if all("objective_interval" in cols[n] for n in names):
        lines.append(f"{'  95 % interval':<30}" + "".join(
            f"{'[{:.2f}, {:.2f}]'.format(*cols[n]['objective_interval']):>{width}}" for n in names))
    return "\n".join(lines)


def _p(p: float) -> str:
    return "p < 0.001" if p < 0.001 else f"p = {p:.3f}"


def _paired_lines(label: str, comparisons: dict) -> list:
    """One line per held-out set: the start against tuned, paired on the same runs."""
    out = [f"paired on the same runs, tuned against {label} (McNemar's exact test on success; "
           f"sign-flip test and bootstrap interval on the objective):"]
    for which, c in comparisons.items():
        ds = c.success_b.value - c.success_a.value
        d = c.value_difference
        out.append(f"  {which:<9} success {ds * 100:+.0f} points (only tuned {c.success_only_b}, only {label} "
                   f"{c.success_only_a} runs), {_p(c.success_p)}; objective {d.value:+.3f} [{d.lo:+.3f}, {d.hi:+.3f}], "
                   f"{_p(c.value_p)}: {c.verdict().replace('B better', 'tuned better').replace('A better', label + ' better')}")
    return out


def check_out(out, *, resume: bool = False, force: bool = False) -> str:
    """What [`run_tune`][jaxvs.cli.tune.run_tune] will do with folder ``out`` (one line, for
    ``jaxvs tune --check``), or ValueError saying why it would refuse it: a
    finished run's gains without ``resume`` or ``force``, an unfinished run's
    checkpoint without either, a folder that cannot be written."""
    import os

    out = Path(out)
    gains, checkpoint = (out / "tuned_gains.json").exists(), (out / "checkpoint.npz").exists()
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    for name in ("tuned_gains.json", "checkpoint.npz", "tune_summary.json", "loss.png", "exp1_before_after.png"):
        if (out / name).is_dir():
            raise ValueError(f"--out {out}: {name} there is a folder, not a file; move it or choose another --out")
    if gains and not (resume or force):
        raise ValueError(f"{out} already holds a tuned run (tuned_gains.json); pass --resume to continue it, "
                         f"--force to overwrite it, or choose another --out")
    if resume and not force and gains and not checkpoint:
        raise ValueError(f"{out} holds a finished run's gains (tuned_gains.json) but no checkpoint.npz to resume; "
                         f"--resume would start afresh over them: pass --force to overwrite them, or choose another --out")
    if checkpoint and not (resume or force):
        raise ValueError(f"{out} holds the checkpoint of an unfinished run; pass --resume to continue it, "
                         f"--force to start afresh, or choose another --out")
    existing = next(p for p in (out, *out.parents) if p.exists())
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out}: {existing} is not writable")
    if resume and checkpoint and not force:
        return f"--out {out}: continues the checkpoint there (a checkpoint of another config is refused when the run starts)"
    if force and (gains or checkpoint):
        return f"--out {out}: the run there is overwritten (--force)"
    return f"--out {out}: a new run" + ("" if out.exists() else " (the folder is created)")


def run_tune(config: TuneConfig, out: Path, *, resume: bool = False, progress: bool = True, force: bool = False) -> dict:
    """Tune, evaluate on held-out runs, export ``OUT/tuned_gains.json`` with
    the loss curve, an Exp. I before/after figure and ``tune_summary.json``;
    returns the summary. A folder that already holds a finished run's gains
    is refused unless ``resume`` (continue its checkpoint) or ``force``
    (start afresh, overwriting). If the objective diverges (``summary["diverged"]``),
    the best gains validated before it are exported."""
    import jax

    from jaxvs import io, plots
    from jaxvs.files import atomic_savefig, atomic_write_json, jsonable, new_figure
    from jaxvs.stats import PairedComparison, bootstrap_interval
    from tuning import TuningWarning, config_hash, exp1_errors, sim_config_for, tune

    from jaxvs.distributed import barrier, is_main, on_main

    out = Path(out)
    main = is_main()  # under jax.distributed every process runs this, process 0 writes and prints

    def prepare():
        check_out(out, resume=resume, force=force)
        out.mkdir(parents=True, exist_ok=True)
        if force and not resume:
            (out / "checkpoint.npz").unlink(missing_ok=True)

    on_main(prepare, f"process 0 of the job refused {out} (its error says why)")  # every process stops, or none
    t0 = time.perf_counter()
    with warnings.catch_warnings():  # printed below in one line, with the table
        warnings.simplefilter("ignore", TuningWarning)
        result = tune(config, checkpoint=out / "checkpoint.npz", resume=resume, progress=progress)
    with jax.enable_x64(config.float64):
        problem = result.problem  # the run's sets and normalization
        cols, objectives, comparisons = {}, {}, {}
        for which in ("nominal", "mismatch"):
            per_run = {}
            for who, g in (("table1", result.initial_gains), ("tuned", result.gains)):
                agg, res, losses = problem.held_out(g, "test" if which == "nominal" else "test_mismatch")
                agg["objective"] = float(np.mean(losses))
                if len(losses) >= 2:  # one run has no spread to resample
                    iv = bootstrap_interval(losses, seed=config.seed)
                    agg["objective_interval"] = [iv.lo, iv.hi]
                cols[(which, who)] = agg
                objectives[f"{who}_{which}"] = agg["objective"]
                per_run[who] = (res.success, losses)
            if config.test_runs >= 2:
                comparisons[which] = PairedComparison.of(per_run["table1"][0], per_run["tuned"][0], per_run["table1"][1],
                                                         per_run["tuned"][1], seed=config.seed)
    before, after = cols[("nominal", "table1")], cols[("nominal", "tuned")]
    obj_before, obj_after = objectives["table1_nominal"], objectives["tuned_nominal"]
    limits = result.limits
    margin = None if limits is None or limits.dt is None else limits.margin(result.gains).tolist()
    limits_record = None
    if limits is not None:
        limits_record = {"u_max": list(limits.beta_max),
                         "source": ({"given": "TuneConfig.beta_max", "robot_name": problem.sim_config.robot.name}
                                    if result.command_limits is None else result.command_limits.as_dict()),
                         "discrete": dict({k: v for k, v in limits.as_dict().items() if k != "beta_max"}, margin=margin,
                                          table1_margin=None if limits.dt is None else limits.margin(result.initial_gains).tolist())}
    metrics = {"held_out_runs": config.test_runs, "objective": {"table1": obj_before, "tuned": obj_after, **objectives},
               "table1": before, "tuned": after, "mismatch": {"table1": cols[("mismatch", "table1")], "tuned": cols[("mismatch", "tuned")],
                                                               "distribution": config.test_mismatch.as_dict()},
               "training_mismatch": config.mismatch.as_dict(), "normalization": result.normalization,
               "objective_form": config.objective, "paired": {k: c.as_dict() for k, c in comparisons.items()},
               "validation_improved": result.improved, "warnings": list(result.warnings)}
    if config.model is not None:  # the cell the gains were tuned for
        from jaxvs.identify import IdentifiedModel

        metrics["model"] = {"file": str(config.model), **IdentifiedModel.load(config.model).as_dict()}
    if not main:  # the same numbers on every process: process 0 writes and prints them
        barrier("jaxvs tune: written")
        return {"steps_run": result.steps_run, "diverged": result.diverged, "gains_file": str(out / "tuned_gains.json")}
    gains_path = io.save_gains(out / "tuned_gains.json", result.gains, controller=problem.sim_config.controller,
                               metrics=jsonable(metrics), config_hash=config_hash(config), limits=jsonable(limits_record),
                               normalization=result.normalization,
                               notes=f"jaxvs tune, {result.steps_run} steps, seed {config.seed}"
                                     + (" (stopped: the objective diverged; best gains before it)" if result.diverged else "")
                                     + "".join(f" WARNING: {w}" for w in result.warnings))
    # Loss curve.
    fig, ax = new_figure(figsize=(7, 4))
    ax.plot(np.arange(1, len(result.history["train"]) + 1), result.history["train"], lw=1, label="training minibatch")
    vs, vl = zip(*result.history["val"])
    ax.plot(vs, vl, "o-", label="validation")
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("objective")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    atomic_savefig(fig, out / "loss.png", dpi=110)
    # Before / after on Exp. I.
    # (the held-out runs' program: the runs' duration, a nominal run's key)
    with jax.enable_x64(config.float64):
        errors = {_start_label(config): exp1_errors(result.initial_gains, config, problem.sets["test"]),
                  "tuned": exp1_errors(result.gains, config, problem.sets["test"])}
    plots.plot_errors(errors, sim_config_for(config).dt, out / "exp1_before_after.png",
                      title=f"Exp. I true error ({config.duration:g} s): {_start_label(config)} vs tuned")
    summary = {"config": dataclasses.asdict(config), "config_hash": config_hash(config), "steps_run": result.steps_run,
               "validation_improved": result.improved, "warnings": list(result.warnings),
               "stopped_early": result.stopped_early, "diverged": result.diverged, "seconds": time.perf_counter() - t0, "metrics": jsonable(metrics),
               "gains_file": str(gains_path)}
    atomic_write_json(out / "tune_summary.json", summary)
    print()
    label = _start_label(config, short=True)
    print(_table({f"{label} nom": before, "tuned nom": after, f"{label} mism": cols[("mismatch", "table1")],
                  "tuned mism": cols[("mismatch", "tuned")]}))
    print(f"(nom: {config.test_runs} held-out runs of the nominal model; mism: {config.test_runs} others with "
          f"{_describe(config.test_mismatch)}; trained on {_describe(config.mismatch)}"
          + (f"; the target comes to rest for the last {config.rest:g} s of each run" if config.rest else "") + ")")
    if comparisons:
        print("\n".join(_paired_lines(label, comparisons)))
    for w in result.warnings:
        print(f"warning: {w}")
    g = result.gains.as_dict()
    print("tuned gains (x, y, z, A, B): " + " | ".join(f"{k} " + " ".join(f"{v:.3g}" for v in g[k])
                                                      for k in g if k not in ("phi", "margin", "beta_max")))
    if limits is not None:
        src = ("TuneConfig.beta_max" if result.command_limits is None else
               f"{result.command_limits.source['robot_name']} joint speeds x {config.robot_margin:g} / "
               f"{config.max_image_motion:g} px per frame: " + " ".join(result.command_limits.limiting()))
        print("beta_max: " + " ".join(f"{v:.3g}" for v in limits.beta_max) + f"  ({src})")
        if margin is not None:
            print("30 Hz sampled-data margin (>= {:.2g} kept): ".format(limits.min_margin) + " ".join(f"{v:.2f}" for v in margin))
    print(f"exported: {gains_path}  ({time.perf_counter() - t0:.0f} s; loss.png, exp1_before_after.png in {out})")
    from jaxvs.compilation import describe_compiles

    if describe_compiles():
        print(describe_compiles())
    barrier("jaxvs tune: written")
    return summary


def _describe(m) -> str:
    return m.describe()
