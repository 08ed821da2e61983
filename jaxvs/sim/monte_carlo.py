"""Batched Monte Carlo evaluation: many trajectories x noise seeds in one jit call."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..control import Gains
from .closed_loop import SimConfig, rollout
from .metrics import METRIC_NAMES, MetricsConfig, run_metrics
from .scenarios import Trajectory

__all__ = ["EvalResult", "evaluate", "trace_count"]

_TRACES = {"evaluate": 0}


def trace_count() -> int:
    """How many times the batched evaluation has been traced (compiled) so far."""
    return _TRACES["evaluate"]


@dataclasses.dataclass(frozen=True)
class EvalResult:
    """per_run: metric -> array (B, ...); valid (B,) bool: finite and not
    diverged; aggregate: metric -> mean over valid runs (per axis), with
    ``n_runs``, ``n_valid``, ``n_invalid`` and the settled fraction."""

    per_run: dict
    valid: np.ndarray
    aggregate: dict


def _batched(params, config, trajectories, keys, metrics_config):
    _TRACES["evaluate"] += 1  # runs at trace time only

    def one(traj, key):
        trace = rollout(params, config, traj, key)
        return run_metrics(trace, params, config.dt, config.smc.surface_scale, metrics_config)

    return jax.vmap(one)(trajectories, keys)


_batched_jit = jax.jit(_batched, static_argnames=("metrics_config",))


def evaluate(params: Gains, config: SimConfig, trajectories: Trajectory, keys, *,
             metrics_config: MetricsConfig = MetricsConfig()) -> EvalResult:
    """Roll out every (trajectory, key) pair in one jit-compiled, vmapped call.

    trajectories: a batched :class:`Trajectory` (world_poses (B, N, 6)); keys
    (B,) PRNG keys (one noise seed per run; repeat trajectories to cross them
    with several seeds). Runs with non-finite values or an error above the
    divergence threshold are flagged in ``valid`` and left out of the
    aggregate (they cannot affect other runs: nothing is shared across the
    batch). Compiles once per (batch, horizon) shape."""
    wp = np.shape(trajectories.world_poses)
    if len(wp) != 3 or wp[-1] != 6:
        raise ValueError(f"trajectories.world_poses must have shape (B, N, 6), got {wp}")
    keys = jnp.asarray(keys)
    if keys.shape[:1] != wp[:1]:
        raise ValueError(f"keys must have one key per trajectory: got {keys.shape[:1]} for batch {wp[0]}")
    per_run = jax.device_get(_batched_jit(params, config, trajectories, keys, metrics_config=metrics_config))
    valid = np.asarray(per_run["finite"]) & ~np.asarray(per_run["diverged"])
    aggregate = {"n_runs": int(valid.size), "n_valid": int(valid.sum()), "n_invalid": int((~valid).sum())}
    for name in METRIC_NAMES:
        values = np.asarray(per_run[name], dtype=float)[valid]
        if name in ("settling_time", "reaching_time"):
            # Mean over the runs that settled / reached (inf where none did),
            # and the fraction that did.
            finite = np.isfinite(values)
            count = finite.sum(0)
            total = np.where(finite, values, 0.0).sum(0)
            mean = np.where(count > 0, total / np.maximum(count, 1), np.inf)
            aggregate[name] = mean.tolist() if values.size else None
            fraction = {"settling_time": "settled_fraction", "reaching_time": "reached_fraction"}[name]
            aggregate[fraction] = finite.mean(0).tolist() if values.size else None
        else:
            aggregate[name] = values.mean(0).tolist() if values.size else None
    return EvalResult(per_run={k: np.asarray(v) for k, v in per_run.items()}, valid=valid, aggregate=aggregate)
