"""Gradient tuning of per-axis (lambda, beta0, eps) through the batched closed loop.

The optimizer sees only [`jaxvs.control.RawGains`][jaxvs.control.smc.RawGains] (softplus), so every
iterate satisfies beta = phi + beta0 + margin >= phi + beta0; phi is fixed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import warnings
from pathlib import Path

import jax
import numpy as np

from jaxvs import control as C
from jaxvs.distributed import each_process, from_main
from jaxvs.sim.monte_carlo import batch_mesh, shard_batch

from ._checkpoint import checkpoint_identity, load_checkpoint, save_checkpoint
from ._config import TuneConfig
from ._data import concrete_gains, make_problem, resolve_tuned, take_runs
from ._objective import TERMS, physical
from ._train import CompiledStep, compile_in_background, make_train_step, minibatch_like, optimizer_for, train_step_for

__all__ = ["tune", "TuneResult", "TuneStep", "TuningWarning"]


class TuningWarning(UserWarning):
    """Tuning ran but did not do what it is for: validation never improved
    on the start, so the result is the starting gains.

    Attributes:
        args: the message, as for any warning (what happened and what to try).
    """


@dataclasses.dataclass
class TuneResult:
    """What [`tune`][tuning.tune] returns.

    Attributes:
        gains: the best physical gains by validation objective.
        initial_gains: the gains the run started from.
        history: ``"train"``: the training minibatch's loss per step;
            ``"val"``: (step, validation loss) pairs; ``"condition"``: (step,
            min over axes of beta - phi - beta0) at each validation, the
            Lyapunov condition's slack (>= 0 throughout); ``"discrete"``:
            (step, the 30 Hz sampled-data margin).
        steps_run: optimizer steps taken in all, resumed ones included.
        stopped_early: patience ran out (or a callback returned True).
        diverged: the loss or the updated raw gains became non-finite; the
            run stopped there, that step was discarded, and ``gains`` are the
            best validated before it.
        normalization: each term's value at the starting gains on the
            training set (what the objective divides by; None without
            ``normalize``).
        limits: the [`GainLimits`][jaxvs.control.gain_limits.GainLimits]
            the gains were kept in (None for PBVS).
        command_limits: the robot's and camera's
            [`CommandLimits`][jaxvs.sim.task_limits.CommandLimits] they came
            from (None if ``beta_max`` was given).
        problem: the run's [`TuningProblem`][tuning.TuningProblem] (its sets
            and normalization, for the held-out evaluation).
        improved: whether any validation beat the start's (False: ``gains``
            are the starting gains, ``warnings`` says so and a
            [`TuningWarning`][tuning.TuningWarning] was issued).
        warnings: the run's warnings, one line each.
    """

    gains: C.Gains
    initial_gains: C.Gains
    history: dict
    steps_run: int
    stopped_early: bool
    diverged: bool = False
    normalization: dict | None = None
    limits: object = None
    command_limits: object = None
    problem: object = dataclasses.field(default=None, repr=False)
    improved: bool = True
    warnings: tuple = ()


def _finite(raw, phi, controller=None, limits=None) -> bool:
    """Whether raw gains and the physical gains they map to are all finite."""
    leaves = jax.tree_util.tree_leaves(raw)
    if not all(np.all(np.isfinite(np.asarray(x))) for x in leaves):
        return False
    try:
        g = physical(jax.tree_util.tree_map(np.asarray, raw), phi, controller, limits)
    except ValueError:  # the gains' own validation: a value overflowed
        return False
    return all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(g))


def _condition_margin(raw, phi, controller=None, limits=None) -> float:
    """min over axes of beta - (phi + beta0) for the current iterate (>= 0 by
    construction; NaN for gains without that condition, PBVS's)."""
    g = physical(raw, phi, controller, limits)
    if not isinstance(g, C.Gains):
        return float("nan")
    return float(np.min(np.asarray(g.beta) - (np.asarray(g.phi) + np.asarray(g.beta0))))


def _discrete_margin(raw, phi, limits) -> float:
    """min over axes of the sampled-data margin of the iterate (NaN without a discrete cap)."""
    if limits is None or limits.dt is None:
        return float("nan")
    return float(np.min(limits.margin(physical(jax.tree_util.tree_map(np.asarray, raw), phi, None, limits))))


@dataclasses.dataclass(frozen=True)
class TuneStep:
    """What a [`tune`][tuning.tune] callback sees after each optimizer step.

    Attributes:
        step: the step just taken (1, 2, ...).
        loss: the training minibatch's objective before the step.
        val_loss: the validation objective after it, on validation steps; else None.
        best_val: the best validation objective so far.
        gains: the physical gains after the step (NumPy).
        raw: the optimizer's parameters after the step.
    """

    step: int
    loss: float
    val_loss: float | None
    best_val: float
    gains: object
    raw: object


def _check_hooks(optimizer, run_objective, callbacks):
    if optimizer is not None and not (callable(getattr(optimizer, "init", None)) and callable(getattr(optimizer, "update", None))):
        raise ValueError(f"optimizer must be an optax.GradientTransformation (with init and update), got {type(optimizer).__name__}")
    if run_objective is not None and not callable(run_objective):
        raise ValueError(f"run_objective must be a function (trace, gains, sim_config) -> scalar, got {type(run_objective).__name__}")
    callbacks = tuple(callbacks or ())
    for i, cb in enumerate(callbacks):
        if not callable(cb):
            raise ValueError(f"callbacks[{i}] must be callable (called with a TuneStep; return True to stop), got {type(cb).__name__}")
    return callbacks


def _mesh_of(config: TuneConfig):
    """The minibatch's mesh (None: one device) and the process count. Under
    ``jax.distributed`` the mesh is every process's devices, in
    ``jax.devices()`` order; ``config.devices`` may only name all of them."""
    processes = jax.process_count()
    if processes == 1:
        return (None if config.devices is None else batch_mesh(config.devices)), 1
    n = jax.device_count()
    if config.devices not in (None, n):
        raise ValueError(f"TuneConfig.devices is {config.devices}, but a tune of a jax.distributed job runs on every "
                         f"process's devices ({n} over {processes} processes): leave it None or give {n}")
    if config.batch % n:
        raise ValueError(f"TuneConfig.batch ({config.batch}) must be a multiple of the job's {n} devices")
    return batch_mesh(jax.devices()), processes


def _hook_name(fn) -> str | None:
    return None if fn is None else f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', type(fn).__name__)}"


def tune(config: TuneConfig = TuneConfig(), *, checkpoint: str | Path | None = None, resume: bool = False,
         progress: bool = True, initial: C.Gains | None = None, optimizer=None, run_objective=None,
         callbacks=(), controller=None, robot=None) -> TuneResult:
    """Run the gradient tuner; returns the best gains by validation objective.

    Args:
        config: the run's [`TuneConfig`][tuning.TuneConfig] (data sets,
            objective, optimizer settings, gain limits, mismatch).
        checkpoint: a file to save the optimizer state to as the run goes
            (atomically), so that a killed run can resume.
        resume: continue from ``checkpoint`` (refused if it was written by
            another config).
        progress: show a progress bar with the objective and the time left,
            and a line when a compile takes more than 2 s
            (`jaxvs.compilation.compiles_reported`).
        initial: the gains to start from (default Table 1, or the
            controller's ``initial_params()``).
        optimizer: any ``optax.GradientTransformation`` updating the raw
            parameters (default: the config's Adam with global-norm
            clipping and a cosine schedule).
        run_objective: ``run_objective(trace, gains, sim_config) -> scalar``
            replaces the weighted objective of one run (the batch mean is
            minimized, on training and validation runs; it must be
            differentiable in the gains and hashable, e.g. a module-level function).
        callbacks: each is called with a [`TuneStep`][tuning.TuneStep] after
            every step (logging, plotting, early stop: a callback that
            returns True ends the run, as patience does).
        controller: an object implementing
            [`jaxvs.control.Controller`][jaxvs.control.protocol.Controller];
            replaces ``config.controller`` (the tuner moves its ``to_raw``
            parameters).
        robot: a [`jaxvs.robot.Robot`][jaxvs.robot.description.Robot]: tune
            the loop of another robot (its trajectories placed for its
            camera at HOME).

    Returns:
        A [`TuneResult`][tuning.TuneResult]: the best gains, the history, the
            held-out evaluation and the normalization.

    In a ``jax.distributed`` job every process calls ``tune`` alike: each
    minibatch is sharded over every process's devices, the gradient's mean
    is all-reduced, process 0's validation decides for all, and only
    process 0 writes ``checkpoint`` (docs/scale-out.md).

    Raises:
        ValueError: a controller that does not implement the protocol, a
            hook that is not callable, a checkpoint of another config, or in
            a job, ``config.devices`` other than every device of the job or
            a checkpoint that only some processes see.
    """
    from jaxvs.progress import progress_bar as tqdm

    callbacks = _check_hooks(optimizer, run_objective, callbacks)
    if controller is not None:
        C.check_controller(controller)
    controller = resolve_tuned(config, controller)
    mesh, processes = _mesh_of(config)  # fails before any compile
    main = jax.process_index() == 0
    from jaxvs.compilation import compiles_reported

    ctx = contextlib.ExitStack()
    ctx.enter_context(jax.enable_x64(bool(config.float64)))
    ctx.enter_context(compiles_reported(progress and main))  # "compiling ..." lines with the bar, unless a reporter is on
    with ctx:
        problem = make_problem(config, initial, controller=controller, robot=robot, run_objective=run_objective,
                               normalize=False)
        initial, limits, phi = problem.initial, problem.limits, config.phi
        raw = problem.raw0()
        opt_state = (optimizer_for(config) if optimizer is None else optimizer).init(raw)

        def val_loss_fn(r):
            return problem.loss(r, "val")
        identity = checkpoint_identity(config, (raw, opt_state, raw))
        if optimizer is not None or run_objective is not None or controller is not None or robot is not None:  # a resume must use the same hooks
            identity["config"] = dict(identity["config"], optimizer=None if optimizer is None else "custom",
                                      run_objective=_hook_name(run_objective))
            if controller is not None:
                identity["controller"] = identity["config"]["controller"] = controller.name
            if robot is not None:
                identity["config"] = dict(identity["config"], robot=robot.name)
        start, stopped, diverged = 0, False, False
        resuming = resume and checkpoint is not None and Path(checkpoint).is_file()
        if processes > 1 and len(set(each_process(float(resuming)))) > 1:  # every process raises, or none does
            raise ValueError(f"checkpoint {checkpoint} is a file on some processes of the job and not on others: "
                             f"resuming needs it on a folder every process reads")
        if resuming:  # refused before any compile if it is another run's
            start, raw, opt_state, best_raw, best_val, history, bad, stopped, diverged = load_checkpoint(
                checkpoint, (raw, opt_state, raw), identity)  # a diverged run stays diverged on resume
        # The optimizer step compiles in a thread (for a minibatch's shapes,
        # before the run sets exist) while the sets are built and the
        # normalization and the first validation compile and run here (XLA
        # compiles outside the GIL: on 2 cores the compiles overlap).
        pending = None if (mesh is not None or stopped) else compile_in_background(
            train_step_for(config, optimizer, run_objective, controller, robot, limits), raw, opt_state,
            minibatch_like(config, problem.dtype), None if not problem.normalized else np.ones(len(TERMS), problem.dtype),
            config.float64)
        train_step, _, _, train, train_keys = make_train_step(config, initial, optimizer=optimizer, run_objective=run_objective,
                                                              controller=controller, robot=robot, problem=problem)
        train_faults = problem.sets["train"][2]
        train_step.norm = problem.normalize()
        if processes > 1 and problem.norm is not None:  # one normalization for the one program every process runs
            problem.norm = train_step.norm = np.asarray(from_main(problem.norm))
        if not resuming:
            best_raw, best_val, bad = raw, from_main(float(val_loss_fn(raw))), 0
            history = {"train": [], "val": [(0, best_val)], "condition": [(0, _condition_margin(raw, phi, controller, limits))],
                       "discrete": [(0, _discrete_margin(raw, phi, limits))]}
            if not np.isfinite(best_val):
                raise ValueError(f"the objective of the starting gains is not finite ({best_val}); check the config")
        rng = np.random.default_rng(config.seed)
        batches = [rng.choice(config.train_runs, config.batch, replace=False) for _ in range(config.steps)]
        done = start  # optimizer steps taken
        todo = range(start, config.steps) if not stopped else range(0)  # a finished run stays finished
        bar = tqdm(todo, initial=start, total=config.steps, disable=not (progress and main), desc="jaxvs tune", unit="step")
        for step in bar:
            idx = batches[step]
            sub, sub_keys, sub_faults = take_runs(train, idx), train_keys[idx], take_runs(train_faults, idx)
            if mesh is not None:
                sub, sub_keys, sub_faults = shard_batch((sub, sub_keys, sub_faults), mesh)
            if pending is not None:  # the normalization is set by now: CompiledStep takes it from train_step
                train_step, pending = CompiledStep(train_step, pending.result()), None
            new_raw, new_opt_state, loss = train_step(raw, opt_state, sub, sub_keys, sub_faults)
            if mesh is not None:  # replicated over the mesh: host copies, so that the step and validation take
                new_raw, new_opt_state = jax.device_get((new_raw, new_opt_state))  # the arguments they compiled for
            loss = float(loss)
            if not (np.isfinite(loss) and _finite(new_raw, phi, controller, limits)):
                diverged = True  # discard the step; keep the last finite iterate and the best validated gains
                break
            raw, opt_state, done = new_raw, new_opt_state, step + 1
            history["train"].append(loss)
            v = None
            if (step + 1) % config.validate_every == 0 or step + 1 == config.steps:
                v = from_main(float(val_loss_fn(raw)))
                history["val"].append((step + 1, v))
                history["condition"].append((step + 1, _condition_margin(raw, phi, controller, limits)))
                history.setdefault("discrete", []).append((step + 1, _discrete_margin(raw, phi, limits)))
                if np.isfinite(v) and v < best_val:
                    best_val, best_raw, bad = v, raw, 0
                else:
                    bad += 1
                bar.set_postfix(loss=f"{loss:.3f}", val=f"{v:.3f}", best=f"{best_val:.3f}")
                if bad >= config.patience:
                    stopped = True
            else:
                bar.set_postfix(loss=f"{loss:.3f}", best=f"{best_val:.3f}")
            if callbacks:
                info = TuneStep(step=step + 1, loss=loss, val_loss=v, best_val=best_val,
                                gains=concrete_gains(physical(jax.tree_util.tree_map(np.asarray, raw), phi, controller, limits)),
                                raw=raw)
                if any([cb(info) is True for cb in callbacks]):  # every callback sees the step
                    stopped = True
            if main and checkpoint is not None and ((step + 1) % config.checkpoint_every == 0 or stopped or step + 1 == config.steps):
                save_checkpoint(checkpoint, identity, step + 1, raw, opt_state, best_raw, best_val, history, bad, stopped)
            if stopped:
                break
        bar.close()
        if main and diverged and checkpoint is not None:  # the last finite state, so a resume does not redo the bad step blindly
            save_checkpoint(checkpoint, identity, done, raw, opt_state, best_raw, best_val, history, bad, True, diverged=True)
        best = concrete_gains(physical(jax.tree_util.tree_map(np.asarray, best_raw), phi, controller, limits))
        improved, notes = True, []
        if all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(jax.tree_util.tree_leaves(best_raw),
                                                                          jax.tree_util.tree_leaves(problem.raw0()))):
            best = concrete_gains(problem.start)  # no improvement: the start itself, not its float32 round trip
            improved = False
            vals = [v for _, v in history["val"][1:]]
            notes.append(f"validation never improved on the start ({history['val'][0][1]:.3f}; "
                         + (f"{len(vals)} later validations, best {min(vals):.3f}" if vals else "no later validation")
                         + "): the result is the starting gains; try fewer steps or a smaller learning_rate, "
                         "more train_runs, or other weights")
            warnings.warn(notes[-1], TuningWarning, stacklevel=2)
        normalization = None if problem.norm is None else dict(zip(TERMS, (float(v) for v in problem.norm)))
        return TuneResult(gains=best, initial_gains=initial, history=history, steps_run=done, stopped_early=stopped and not diverged,
                          diverged=diverged, normalization=normalization, limits=limits, command_limits=problem.command_limits,
                          problem=problem, improved=improved, warnings=tuple(notes))
