"""Gradient-free baselines for the tuner: random search and CMA-ES.

Both search the same raw parametrization as the gradient tuner (the
config's [`GainLimits`][jaxvs.control.gain_limits.GainLimits]), on the same run sets,
mismatch and normalized objective (`make_problem`),
so every candidate satisfies phi + beta0 <= beta <= beta_max and the 30 Hz
condition, and both are charged in
the same currency: simulated training trajectories. A round draws one
minibatch of ``config.batch`` training runs (common random numbers) and
evaluates the whole population on it in one jit call; after each round the
round's pick (random search: the best candidate; CMA-ES: the distribution
mean) is scored on the validation set and the best by validation is kept,
as the gradient tuner keeps its best validated iterate.

CMA-ES is the ``cmaes`` package (CyberAgent's maintained implementation,
the one Optuna uses); only the population's evaluation is ours.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from jaxvs import control as C

from ._config import TuneConfig
from ._data import concrete_gains, make_problem, take_runs
from ._objective import TERMS, objective
from ._tune import TuneResult, TuneStep

__all__ = ["gradient_free", "BASELINE_METHODS"]

BASELINE_METHODS = ("random", "cma")


def _flat(raw) -> np.ndarray:
    return np.asarray(ravel_pytree(raw)[0], np.float64)


@functools.lru_cache(maxsize=16)
def _unflattener(raw_type: type):
    """A hashable x (15,) -> raw gains map (one per raw type: jit reuses its compile)."""
    names = [f.name for f in dataclasses.fields(raw_type)]

    def unflat(x):
        return raw_type(**{n: x[..., 5 * i:5 * i + 5] for i, n in enumerate(names)})

    return unflat


@functools.partial(jax.jit, static_argnames=("weights", "phi", "unflat", "limits", "form"))
def _population_loss(xs, sim_config, trajs, keys, weights, phi, unflat, faults=None, limits=None, norm=None, form="bounded"):
    # Module-level jit: one compile per shape, shared by both methods and calls.
    return jax.vmap(lambda x: objective(unflat(x), sim_config, trajs, keys, weights, phi, faults=faults, limits=limits,
                                        norm=norm, form=form))(xs)


def gradient_free(method: str, config: TuneConfig = TuneConfig(), *, budget: int | None = None,
                  population: int = 12, sigma: float = 0.5, progress: bool = True,
                  initial: C.Gains | None = None, callbacks=()) -> TuneResult:
    """Tune the gains without gradients at a budget of simulated trajectories.

    Args:
        method: ``"random"`` (Gaussian samples around the initial raw gains
            with standard deviation ``sigma``; multiplicative for small gains
            since softplus ~ exp there) or ``"cma"`` (CMA-ES started at the
            initial gains with step size ``sigma``).
        config: the [`TuneConfig`][tuning.TuneConfig] (run sets, objective, limits).
        budget: training trajectories in all (default ``config.steps *
            config.batch``, the gradient tuner's); each round costs
            ``population * config.batch``.
        population: candidates per round.
        sigma: the search's step size in raw units.
        progress: show a progress bar.
        initial: the gains to start from (default: the controller's initial ones).
        callbacks: each is called with a [`TuneStep`][tuning.TuneStep] after
            every round (its ``gains``: the round's pick, the CMA-ES mean or the
            best random candidate; its ``val_loss``: their validation
            objective); one that returns True ends the search.

    Returns:
        A [`TuneResult`][tuning.TuneResult] whose history has ``"train"`` (best
            minibatch objective per round), ``"val"`` as (training trajectories
            used, validation objective) pairs and ``"seconds"`` (wall time since
            the start at each of them, compiles included); ``steps_run`` counts rounds.

    Raises:
        ValueError: an unknown ``method``, a ``budget`` below one round, a
            ``population`` below 2 for CMA-ES or a ``sigma`` that is not positive.
    """
    import time

    from jaxvs.progress import progress_bar as tqdm

    t_start = time.perf_counter()  # history["seconds"] counts from here: set-up and compiles included
    if method not in BASELINE_METHODS:
        raise ValueError(f"method must be one of {BASELINE_METHODS}, got {method!r}")
    budget = config.steps * config.batch if budget is None else budget
    for name, v in (("budget", budget), ("population", population)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    if method == "cma" and population < 2:
        raise ValueError(f"population must be >= 2 for CMA-ES, got {population}")
    if not np.isfinite(sigma) or sigma <= 0:
        raise ValueError(f"sigma must be a positive finite number, got {sigma!r}")
    rounds = budget // (population * config.batch)
    if rounds < 1:
        raise ValueError(f"budget {budget} is below one round ({population} candidates x {config.batch} runs)")

    with jax.enable_x64(config.float64):
        problem = make_problem(config, initial)
        dtype, sim_config, limits, norm = problem.dtype, problem.sim_config, problem.limits, problem.norm
        train, train_keys, train_faults = problem.sets["train"]
        initial = problem.initial
        raw0 = problem.raw0()
        x0 = _flat(raw0)
        unflat = _unflattener(type(raw0))
        w, phi = config.weights, config.phi

        def population_loss(xs, trajs, keys, faults):
            return _population_loss(jnp.asarray(xs, dtype), sim_config, trajs, keys, w, phi, unflat, faults, limits, norm,
                                    config.objective)

        def val_loss(x):
            return problem.loss(unflat(jnp.asarray(x, dtype)), "val")
        best_x, best_val = x0, float(val_loss(x0))
        history = {"train": [], "val": [(0, best_val)], "seconds": [time.perf_counter() - t_start]}
        rng = np.random.default_rng(config.seed)
        if method == "cma":
            from cmaes import CMA

            opt = CMA(mean=x0.copy(), sigma=sigma, seed=config.seed, population_size=population)
        bar = tqdm(range(rounds), disable=not progress, desc=f"jaxvs tune ({method})", unit="round")
        for r in bar:
            idx = rng.choice(config.train_runs, config.batch, replace=False)
            sub = jax.tree_util.tree_map(lambda x: x[idx], train)
            if method == "cma":
                xs = np.stack([opt.ask() for _ in range(population)])
            else:
                xs = x0 + sigma * rng.standard_normal((population, x0.size))
            losses = np.asarray(population_loss(xs, sub, train_keys[idx], take_runs(train_faults, idx)), np.float64)
            # A diverged candidate (NaN) ranks last instead of poisoning the search.
            losses = np.where(np.isfinite(losses), losses, np.inf)
            if method == "cma":
                opt.tell([(x, float(min(v, 1e30))) for x, v in zip(xs, losses)])
                pick = np.asarray(opt.mean, np.float64)
            else:
                pick = xs[int(np.argmin(losses))]
            history["train"].append(float(np.min(losses)))
            v = float(val_loss(pick))
            history["val"].append(((r + 1) * population * config.batch, v))
            history["seconds"].append(time.perf_counter() - t_start)
            if v < best_val:
                best_val, best_x = v, pick
            bar.set_postfix(round_best=f"{np.min(losses):.3f}", val=f"{v:.3f}", best=f"{best_val:.3f}")
            if callbacks:
                info = TuneStep(step=r + 1, loss=float(np.min(losses)), val_loss=v, best_val=best_val,
                                gains=concrete_gains(problem.physical(unflat(jnp.asarray(pick, dtype)))), raw=unflat(pick))
                if any([cb(info) is True for cb in callbacks]):
                    rounds = r + 1
                    break
        bar.close()
        best = concrete_gains(problem.physical(unflat(jnp.asarray(best_x, dtype))))
    return TuneResult(gains=best, initial_gains=initial, history=history, steps_run=rounds, stopped_early=False,
                      normalization=None if norm is None else dict(zip(TERMS, (float(v) for v in norm))), limits=limits,
                      command_limits=problem.command_limits, problem=problem)
