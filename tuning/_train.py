"""The tuner's optimizer step: the optimizer a config implies, the jitted (and optionally sharded) train step, its background compile."""

from __future__ import annotations

import collections
import contextvars

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxvs import control as C
from jaxvs.names import PAPER_FRAME_RATE
from jaxvs.sim import scenarios as S
from jaxvs.sim.mismatch import NO_MISMATCH

from ._objective import objective

from ._config import TuneConfig
from ._data import TuningProblem, fault_capacity, make_problem, resolve_tuned, sim_config_for

__all__ = ["make_train_step", "TrainStep", "optimizer_for", "hyper_of", "train_step_for", "CompiledStep", "minibatch_like",
           "compile_in_background"]


def make_train_step(config: TuneConfig, initial: C.Gains | None = None, *, optimizer=None, run_objective=None,
                    controller=None, robot=None, problem: TuningProblem | None = None):
    """The jitted optimizer step and its starting point. Call inside
    ``jax.enable_x64(config.float64)``.

    Args:
        config: the [`TuneConfig`][tuning.TuneConfig].
        initial: the gains to start from (default: the controller's initial ones).
        optimizer: an ``optax.GradientTransformation`` replacing the config's Adam.
        run_objective: a per-run objective replacing the weighted one (see [`tune`][tuning.tune]).
        controller: a controller object replacing the config's.
        robot: a [`Robot`][jaxvs.robot.description.Robot] replacing the paper's arm.
        problem: the config's [`TuningProblem`][tuning.TuningProblem], if already made.

    Returns:
        ``(train_step, raw, opt_state, train, train_keys)``, where
            ``train_step(raw, opt_state, trajs, keys[, faults]) -> (raw,
            opt_state, loss)`` (``faults`` defaults to the training set's per-run
            mismatch, indexed like ``trajs`` when ``trajs`` is ``train`` or a
            subset taken with ``train_step.subset``) and ``train``, ``train_keys``
            are the training set.
    """
    controller = resolve_tuned(config, controller)
    if problem is None:
        problem = make_problem(config, initial, controller=controller, robot=robot, run_objective=run_objective)
    train, train_keys, faults = problem.sets["train"]
    raw = problem.raw0()
    opt = optimizer_for(config) if optimizer is None else optimizer
    opt_state = opt.init(raw)
    step = train_step_for(config, optimizer, run_objective, controller, robot, problem.limits)
    return TrainStep(step.jitted, step.hyper, problem.norm, faults), raw, opt_state, train, train_keys


def optimizer_for(config: TuneConfig, hyper=None):
    """Adam on a cosine-decayed learning rate (to 0.1 of ``learning_rate`` at
    ``steps``; optax's ``cosine_decay_schedule``, written out so that the
    rate, the step count and ``clip_norm`` can be traced values: ``hyper``,
    from `hyper_of`) after clipping the gradient's global norm."""
    lr, clip, steps = hyper_of(config) if hyper is None else hyper

    def schedule(count):
        t = jnp.minimum(count, steps)
        return lr * (0.9 * (0.5 * (1.0 + jnp.cos(jnp.pi * t / steps))) + 0.1)

    return optax.chain(optax.clip_by_global_norm(clip), optax.adam(schedule))


def hyper_of(config: TuneConfig):
    """The optimizer's settings as arrays (data of the jitted step, not constants of it)."""
    dtype = np.float64 if config.float64 else np.float32
    return (np.asarray(config.learning_rate, dtype), np.asarray(config.clip_norm, dtype), np.asarray(config.steps, dtype))


#: How many jitted optimizer steps (and, separately, compiled programs) are
#: kept: the least recently used beyond this are dropped (with their compiles).
CACHE_SIZE = 16


class _LRU(collections.OrderedDict):
    """A dict that keeps its ``maxsize`` most recently used entries."""

    def __init__(self, maxsize: int):
        super().__init__()
        self.maxsize = maxsize

    def get_or_set(self, key, make):
        if key in self:
            self.move_to_end(key)
            return self[key]
        value = self[key] = make()
        while len(self) > self.maxsize:
            self.popitem(last=False)
        return value


#: One jitted optimizer step per distinct (simulation, objective) setting;
#: the optimizer's learning rate, clip norm and step count, the per-run
#: mismatch and the terms' normalization are arguments, so another seed,
#: dataset, start, mismatch or optimizer setting reuses the compile
#: (a learning-rate sweep, nominal and robust tuning compile once).
_TRAIN_STEPS = _LRU(CACHE_SIZE)


def train_step_for(config: TuneConfig, optimizer=None, run_objective=None, controller=None, robot=None, limits=None):
    dtype = np.float64 if config.float64 else np.float32
    key = (config.law, config.switch, config.controller if controller is None else controller, config.sensing,
           config.float64, config.weights, config.phi, optimizer, run_objective, robot, limits, fault_capacity(config),
           config.gradient, config.objective, config.cvar)

    def make():
        sim_config, w, phi = sim_config_for(config, dtype, controller, robot), config.weights, config.phi
        form, cvar = config.objective, config.cvar

        @jax.jit
        def train_step(raw, opt_state, trajs, keys, faults, norm, hyper):
            loss, grads = jax.value_and_grad(objective)(raw, sim_config, trajs, keys, w, phi, run_objective,
                                                        faults=faults, limits=limits, norm=norm, form=form, cvar=cvar)
            opt = optimizer_for(config, hyper) if optimizer is None else optimizer
            updates, opt_state = opt.update(grads, opt_state, raw)
            return optax.apply_updates(raw, updates), opt_state, loss

        return train_step

    return TrainStep(_TRAIN_STEPS.get_or_set(key, make), hyper_of(config))


class TrainStep:
    """``step(raw, opt_state, trajs, keys, faults=None) -> (raw, opt_state,
    loss)``: the jitted optimizer step (``jitted``, shared by every config of
    the same simulation setting) with this config's optimizer settings
    (``hyper``: learning rate, clip norm, step count) and normalization
    bound; ``faults`` one Faults per run of ``trajs`` (default: the training
    set's, when ``trajs`` is the whole training set; else no mismatch).
    ``lower(...)`` lowers the shared program."""

    def __init__(self, jitted, hyper, norm=None, faults=None):
        self.jitted, self.hyper, self.norm, self.faults = jitted, hyper, norm, faults

    def _faults(self, keys, faults):
        if faults is not None:
            return faults
        if self.faults is not None and np.shape(self.faults.latency)[0] == keys.shape[0]:
            return self.faults
        n = keys.shape[0]
        return NO_MISMATCH.sample(jax.random.key(0), n, jnp.result_type(float))[0]

    def __call__(self, raw, opt_state, trajs, keys, faults=None):
        return self.jitted(raw, opt_state, trajs, keys, self._faults(keys, faults), self.norm, self.hyper)

    def extra_args(self, keys, faults=None) -> tuple:
        """What the lowered program takes after ``(raw, opt_state, trajs,
        keys)``: ``(faults, norm, hyper)``."""
        return self._faults(keys, faults), self.norm, self.hyper

    def lower(self, raw, opt_state, trajs, keys, faults=None):
        """The shared program lowered; its compiled form is called with
        ``(raw, opt_state, trajs, keys, *step.extra_args(keys))``."""
        return self.jitted.lower(raw, opt_state, trajs, keys, *self.extra_args(keys, faults))


class CompiledStep(TrainStep):
    """A TrainStep whose program was compiled ahead of time (same call)."""

    def __init__(self, step: TrainStep, compiled):
        super().__init__(step.jitted, step.hyper, step.norm, step.faults)
        self.compiled = compiled

    def __call__(self, raw, opt_state, trajs, keys, faults=None):
        return self.compiled(raw, opt_state, trajs, keys, *self.extra_args(keys, faults))


def minibatch_like(config: TuneConfig, dtype):
    """A training minibatch's (trajectories, keys, faults) with the shapes
    and dtypes of the real ones ([`make_sets`][tuning.make_sets]), zeros for values: what
    the optimizer step's program is compiled for before the sets are built."""
    n_steps, b = int(round(config.duration * PAPER_FRAME_RATE)), config.batch
    trajs = S.Trajectory(world_poses=np.zeros((b, n_steps, 6), dtype), initial_relative=np.zeros((b, 6), dtype))
    return trajs, jax.random.split(jax.random.key(0), b), config.mismatch.sample(jax.random.key(0), b, dtype)[0]


#: Ahead-of-time compiled optimizer steps, per (jitted step, argument shapes).
_COMPILED = _LRU(CACHE_SIZE)


def compile_in_background(step: TrainStep, raw, opt_state, batch, norm_like, float64: bool):
    """A future of ``step``'s program compiled for one minibatch's shapes (in a
    thread; from `_COMPILED` when these shapes compiled before)."""
    from concurrent.futures import Future, ThreadPoolExecutor

    trajs, keys, faults = batch
    args = (raw, opt_state, trajs, keys, faults, norm_like, step.hyper)
    shapes = tuple((np.shape(x), str(getattr(x, "dtype", None))) for x in jax.tree_util.tree_leaves(args))
    # The jitted step itself (not its id: the key keeps it alive, so no later
    # function can reuse the id while the entry is cached).
    key = (step.jitted, jax.tree_util.tree_structure(args), shapes)
    if key in _COMPILED:
        done = Future()
        done.set_result(_COMPILED.get_or_set(key, None))
        return done

    # Traced and lowered here, compiled in the thread: XLA's compile runs
    # outside the GIL and overlaps the caller's work, tracing would not
    # (Python holds the GIL).
    with jax.enable_x64(float64):
        lowered = step.jitted.lower(*args)

    def work():
        compiled = lowered.compile()
        return _COMPILED.get_or_set(key, lambda: compiled)

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="jaxvs-compile")
    future = pool.submit(contextvars.copy_context().run, work)
    pool.shutdown(wait=False)
    return future




