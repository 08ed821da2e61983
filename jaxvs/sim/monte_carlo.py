"""Batched Monte Carlo evaluation: many trajectories x noise seeds in one jit call."""

from __future__ import annotations

import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

from .._carry import tie
from ..control import Gains, PBVSGains
from .closed_loop import init, rollout, step, with_faults
from .config import SimConfig
from .sensor import Faults
from .metrics import METRIC_NAMES, MetricsConfig, metrics_finalize, metrics_init, metrics_update, run_metrics
from .scenarios import Trajectory
from .workspace import check_reachable
from .._validate import is_concrete
from .._precision import as_default_float, full_precision

__all__ = ["EvalResult", "evaluate", "trace_count", "rollout_metrics", "batch_mesh", "shard_batch", "gather_runs", "run_placed", "chunk_runs",
           "run_memory_bytes", "lower_evaluate"]

#: Instrumentation, not a cache: how often the batched evaluation was traced
#: (jit's own ``_cache_size()`` counts dispatch entries, which differ by an
#: argument's placement without a new compile).
_TRACES = {"evaluate": 0}


def trace_count() -> int:
    """How many times the batched evaluation has been traced (compiled) so far."""
    return _TRACES["evaluate"]


@dataclasses.dataclass(frozen=True)
class EvalResult:
    """per_run: metric -> array (B, ...); valid (B,) bool: finite, not
    diverged and the target not lost (``MetricsConfig.max_lost_fraction``);
    aggregate: metric -> mean over valid runs (per axis), with ``n_runs``,
    ``n_valid``, ``n_invalid`` (= ``n_diverged``: non-finite or diverged,
    plus ``n_target_lost``: too few measured frames) and the settled fraction.
    metrics_config: the [`MetricsConfig`][jaxvs.sim.metrics.MetricsConfig] the metrics were computed
    with (its ``settle_tolerance`` decides [`success`][jaxvs.sim.monte_carlo.EvalResult.success])."""

    per_run: dict
    valid: np.ndarray
    aggregate: dict
    metrics_config: MetricsConfig = MetricsConfig()

    @classmethod
    def of_runs(cls, per_run: dict, metrics_config: MetricsConfig = MetricsConfig()) -> "EvalResult":
        """The result of per-run metrics (``metric -> (B, ...)``, as
        [`run_metrics`][jaxvs.sim.metrics.run_metrics] gives them, batched):
        which runs are valid, and the aggregate over those."""
        diverged = ~np.asarray(per_run["finite"]) | np.asarray(per_run["diverged"])
        lost = np.asarray(per_run["target_lost"]) & ~diverged
        valid = ~diverged & ~lost
        aggregate = {"n_runs": int(valid.size), "n_valid": int(valid.sum()), "n_invalid": int((~valid).sum()),
                     "n_diverged": int(diverged.sum()), "n_target_lost": int(lost.sum())}
        for name in METRIC_NAMES:
            values = np.asarray(per_run[name], dtype=float)[valid]
            if values.size and np.all(np.isnan(values)):  # a metric that does not apply (PBVS: no surface)
                aggregate[name] = None
                if name == "reaching_time":
                    aggregate["reached_fraction"] = None
                continue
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
        return cls(per_run={k: np.asarray(v) for k, v in per_run.items()}, valid=valid, aggregate=aggregate,
                   metrics_config=metrics_config)

    @property
    def success(self) -> np.ndarray:
        """(B,) bool: the run is valid and its final error is inside the
        settle tolerance on every axis (the success rate's runs)."""
        tol = np.asarray(self.metrics_config.settle_tolerance, float)
        return np.asarray(self.valid, bool) & np.all(np.asarray(self.per_run["final_error"], float) <= tol, axis=-1)

    @property
    def success_rate(self) -> float:
        """The fraction of runs that succeed ([`success`][jaxvs.sim.monte_carlo.EvalResult.success])."""
        return float(np.mean(self.success))

    def success_interval(self, confidence: float = 0.95):
        """The success rate with its Wilson interval ([`jaxvs.stats.Interval`][jaxvs.stats.Interval])."""
        from ..stats import wilson_interval

        return wilson_interval(int(np.sum(self.success)), int(np.size(self.success)), confidence)

    def summary(self) -> dict:
        """The held-out table's rows for this result: success_rate and its
        95 % Wilson interval (``success_interval``: [lo, hi]), runs lost /
        diverged, RMS error per axis [cm | deg], worst-axis settling time
        [s] and settled fraction, chattering (sum over axes of TV(u)),
        Lyapunov violations (mean over axes; None without a surface)."""
        agg = self.aggregate
        iv = self.success_interval()
        lyap = agg.get("lyapunov_violation")
        settle = agg.get("settling_time")
        return {"success_rate": iv.value, "success_interval": [iv.lo, iv.hi], "n_runs": agg["n_runs"],
                "n_target_lost": agg.get("n_target_lost", 0), "n_diverged": agg.get("n_diverged", 0),
                "rms_error": agg.get("rms_error"),
                "settling_time_worst": None if settle is None else float(np.max(settle)),
                "settled_fraction_worst": None if agg.get("settled_fraction") is None else float(min(agg["settled_fraction"])),
                "chattering": None if agg.get("chattering") is None else float(np.sum(agg["chattering"])),
                "lyapunov_violation": None if lyap is None else float(np.mean(lyap))}


@full_precision
def rollout_metrics(params: Gains | PBVSGains, config: SimConfig, trajectory: Trajectory, key,
                    metrics_config: MetricsConfig = MetricsConfig()) -> dict:
    """``run_metrics(rollout(...))`` without storing the trace.

    The metrics are accumulated in the scan's carry (the accumulator of
    [`jaxvs.sim.metrics`][jaxvs.sim.metrics]: [`metrics_update`][jaxvs.sim.metrics.metrics_update] per
    frame, the one definition [`run_metrics`][jaxvs.sim.metrics.run_metrics] also
    runs over a stored trace), so memory per run is O(1) in the horizon
    instead of ~80 floats per step; this is what makes 10^5 x 10^3-step
    batches fit on one GPU."""
    n = int(np.shape(trajectory.world_poses)[0])
    if n < 2:
        raise ValueError(f"trajectory must have at least 2 steps for the metrics, got {n}")
    params, config, trajectory = as_default_float((params, config, trajectory))
    state = init(params, config, trajectory, key)
    kw = dict(n_steps=n, dt=config.dt, config=metrics_config, robot=config.robot, controller=config.controller)

    def body(carry, world_pose):
        st, acc = carry
        st, rec = step(params, config, st, world_pose)
        return (st, metrics_update(acc, rec, params, **kw)), None

    acc0 = tie(metrics_init(n, state.q.dtype), params, trajectory.world_poses)  # see jaxvs._carry
    (_, acc), _ = jax.lax.scan(body, (state, acc0), trajectory.world_poses)
    return metrics_finalize(acc, params, **kw)


def _evaluate_chunk(params, config, trajectories, keys, metrics_config, streaming=True, params_batched=False, faults=None):
    _TRACES["evaluate"] += 1  # runs at trace time only
    def one(p, traj, key, f):
        config_f = with_faults(config, f)
        return _one(p, config_f, traj, key)

    def _one(p, config, traj, key):
        if streaming:
            return rollout_metrics(p, config, traj, key, metrics_config)
        trace = rollout(p, config, traj, key)
        return run_metrics(trace, p, config.dt, config=metrics_config, robot=config.robot, controller=config.controller)

    shared = jnp.ndim(trajectories.world_poses) == 2  # one trajectory, many seeds
    return jax.vmap(one, in_axes=(0 if params_batched else None, None if shared else 0, 0, 0))(params, trajectories, keys, faults)


_batched_jit = jax.jit(_evaluate_chunk, static_argnames=("metrics_config", "streaming", "params_batched"))


def lower_evaluate(params, config: SimConfig, trajectories: Trajectory, keys, *,
                   metrics_config: MetricsConfig = MetricsConfig(), streaming: bool = True, params_batched: bool = False):
    """The program [`evaluate`][jaxvs.sim.monte_carlo.evaluate] runs on one chunk, lowered for these
    arguments' shapes (a ``jax.stages.Lowered``: ``.compile()`` it, then call
    it with ``(params, config, trajectories, keys)``; its ``cost_analysis`` and
    ``memory_analysis`` are XLA's). For benchmarks and profiling."""
    return _batched_jit.lower(params, config, trajectories, keys, metrics_config=metrics_config,
                              streaming=bool(streaming), params_batched=bool(params_batched))


def batch_mesh(devices=None):
    """A 1-D ``jax.sharding.Mesh`` with axis "batch" over ``devices``: an int
    (the first n devices), a sequence of devices, or a Mesh (returned as
    is). Several processes or hosts: call `jaxvs.distributed.initialize`
    (or ``jax.distributed.initialize()``) first and pass ``jax.devices()``;
    every process then runs the same call (docs/scale-out.md)."""
    from jax.sharding import Mesh

    if isinstance(devices, Mesh):
        return devices
    if isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        available = jax.devices()
        if not 1 <= devices <= len(available):
            raise ValueError(f"devices must be between 1 and {len(available)} (the devices JAX sees), got {devices}")
        devices = available[:devices]
    devices = list(devices)
    if not devices:
        raise ValueError("devices must not be empty")
    return Mesh(np.asarray(devices), ("batch",))


def shard_batch(tree, mesh):
    """Place every leaf's leading (batch) axis across the mesh's "batch" axis.
    On a mesh that spans processes (``jax.distributed``) every process
    passes the same whole arrays and places only the shards of its own
    devices."""
    from jax.sharding import NamedSharding, PartitionSpec

    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    if all(d.process_index == jax.process_index() for d in mesh.devices.flat):
        return jax.tree_util.tree_map(lambda x: jax.device_put(x, sharding), tree)

    def place(x):
        if jax.dtypes.issubdtype(getattr(x, "dtype", None), jax.dtypes.prng_key):  # keys: their data, wrapped again
            return jax.random.wrap_key_data(place(jax.random.key_data(x)), impl=jax.random.key_impl(x))
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree_util.tree_map(place, tree)


def run_placed(params, config: SimConfig, trajectories: Trajectory, keys, *, metrics_config: MetricsConfig = MetricsConfig(),
               streaming: bool = True) -> dict:
    """The per-run metrics (numpy, on every process) of one batch of runs
    already placed on its devices (global arrays under ``jax.distributed``):
    the program [`evaluate`][jaxvs.sim.monte_carlo.evaluate] runs on a chunk,
    one set of parameters for every run, no faults."""
    return gather_runs(_batched_jit(params, config, trajectories, keys, metrics_config=metrics_config,
                                    streaming=bool(streaming), params_batched=False, faults=None))


def gather_runs(out) -> dict:
    """The per-run outputs of a batched call as numpy arrays on this host: the
    whole batch on every process when the batch was sharded across processes
    (``jax.experimental.multihost_utils.process_allgather``)."""
    leaves = jax.tree_util.tree_leaves(out)
    if all(getattr(x, "is_fully_addressable", True) for x in leaves):
        return jax.device_get(out)
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(out, tiled=True)


def _run_chunk(params, config, trajectories, keys, batched, size, mesh, metrics_config, streaming, params_batched=False,
               faults=None):
    """Metrics (numpy, one row per run) of up to ``size`` runs, padded to
    ``size`` with copies of the last run (dropped again), on ``mesh``."""
    n = keys.shape[0]
    pad = size - n
    if pad:
        padder = lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)])  # noqa: E731
        keys = padder(keys)
        if batched:
            trajectories = jax.tree_util.tree_map(padder, trajectories)
        if params_batched:
            params = jax.tree_util.tree_map(padder, params)
        if faults is not None:
            faults = jax.tree_util.tree_map(padder, faults)
    if mesh is not None:
        keys = shard_batch(keys, mesh)
        if batched:
            trajectories = shard_batch(trajectories, mesh)
        if params_batched:
            params = shard_batch(params, mesh)
        if faults is not None:
            faults = shard_batch(faults, mesh)
    out = gather_runs(_batched_jit(params, config, trajectories, keys, metrics_config=metrics_config,
                                   streaming=bool(streaming), params_batched=bool(params_batched), faults=faults))
    return {k: np.asarray(v)[:n] for k, v in out.items()}


#: Device memory of one run, measured from XLA's memory analysis of the
#: compiled batch (temporaries + arguments + outputs, float32, 2 CPU cores):
#: about 10 KiB plus, per frame, 24 B of trajectory and 24 B of streaming
#: state (or 184 B of stored trace with ``streaming=False``). The chunk rule
#: budgets twice that.
_RUN_BYTES_FIXED = 16 * 1024
_FRAME_BYTES = {True: 48, False: 208}
#: On CPU throughput is flat from batch ~64 up, so chunks stay small enough
#: for a progress bar that moves.
_CPU_MAX_CHUNK = 4096


def run_memory_bytes(n_steps: int, streaming: bool = True) -> int:
    """Estimated device memory [bytes] of one run of ``n_steps`` frames in a batch (twice the measured size)."""
    return 2 * (_RUN_BYTES_FIXED + _FRAME_BYTES[bool(streaming)] * int(n_steps))


def chunk_runs(n_runs: int, n_steps: int, *, streaming: bool = True, devices=None, chunk_size: int | None = None,
               memory_fraction: float = 0.25) -> int:
    """Runs per compiled call of [`evaluate`][jaxvs.sim.monte_carlo.evaluate]: ``chunk_size`` if given,
    else as many as fit in ``memory_fraction`` of the smallest device's
    memory (``memory_stats()["bytes_limit"]`` on a GPU; the host's physical
    memory on CPU, where chunks are also capped at 4096 runs) by
    [`run_memory_bytes`][jaxvs.sim.monte_carlo.run_memory_bytes]; a multiple of the device count, at most the
    batch (rounded up to that multiple)."""
    devices = list(jax.devices()[:1] if devices is None else devices)
    n_dev = len(devices)
    whole = -(-int(n_runs) // n_dev) * n_dev
    if chunk_size is not None:
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
            raise ValueError(f"chunk_size must be a positive integer number of runs, got {chunk_size!r}")
        if chunk_size % n_dev:
            raise ValueError(f"chunk_size must be a multiple of the {n_dev} devices, got {chunk_size}")
        return int(min(chunk_size, whole))
    limits = []
    for d in devices:
        stats = None
        try:
            stats = d.memory_stats()
        except Exception:  # noqa: BLE001 - backends without memory stats
            stats = None
        if stats and stats.get("bytes_limit"):
            limits.append(int(stats["bytes_limit"]))
    cpu = not limits
    if cpu:
        import os

        limits = [os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")]
    per_device = max(1, int(memory_fraction * min(limits)) // run_memory_bytes(n_steps, streaming))
    if cpu:
        per_device = min(per_device, _CPU_MAX_CHUNK)
    return int(min(per_device * n_dev, whole))


def _check_faults(faults, config, n_runs):
    """A per-run Faults batch checked against the B runs and the queue, or None."""
    if faults is None:
        return None
    if not isinstance(faults, Faults):
        raise ValueError(f"faults must be a jaxvs.sim.Faults with one value per run, got {type(faults).__name__}")
    sizes = {np.shape(x)[0] if np.ndim(x) else None for x in jax.tree_util.tree_leaves(faults)}
    if sizes != {n_runs} or np.ndim(faults.mount_error) != 2:
        raise ValueError(f"faults: one fault set per run needs a leading axis of {n_runs} on every field "
                         f"(mount_error ({n_runs}, 6)), got leading sizes {sorted(sizes, key=str)}")
    lat = np.asarray(faults.latency)
    if np.any(lat > config.max_fault_latency):
        raise ValueError(f"faults.latency reaches {int(lat.max())} frames but config.max_fault_latency is "
                         f"{config.max_fault_latency}; raise SimConfig.max_fault_latency")
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.int32) if np.issubdtype(np.asarray(x).dtype, np.integer)
                                  else jnp.asarray(x, jnp.result_type(float)), faults)


def _params_batched(params, params_batched, n_runs) -> bool:
    """Whether ``params`` holds one parameter set per run (checked against the B runs)."""
    leaves = jax.tree_util.tree_leaves(params)
    if params_batched is None:
        params_batched = isinstance(params, (Gains, PBVSGains)) and bool(leaves) and all(np.ndim(x) == 2 for x in leaves)
    if params_batched:
        sizes = {np.shape(x)[0] if np.ndim(x) else None for x in leaves}
        if sizes != {n_runs}:
            raise ValueError(f"params: a batch of parameter sets needs a leading axis of {n_runs} (one per run) on every leaf, "
                             f"got leading sizes {sorted(sizes, key=str)}")
    return bool(params_batched)


@full_precision
def evaluate(params: Gains | PBVSGains, config: SimConfig, trajectories: Trajectory, keys, *,
             metrics_config: MetricsConfig = MetricsConfig(), streaming: bool = True, devices=None,
             check_reach: bool = True, chunk_size: int | None = None, progress: bool = False,
             params_batched: bool | None = None, faults: Faults | None = None) -> EvalResult:
    """Roll out every (trajectory, key) pair in one jit-compiled, vmapped call.

    Nothing is shared across the batch: a run with non-finite values, an
    error above the divergence threshold or too few measured frames is
    flagged in ``valid`` and left out of the aggregate, and cannot affect
    another run. Compiles once per (batch, horizon) shape. Large batches run
    in chunks of equal shape (one compile; the last chunk padded); the
    results equal one call's (tested).

    Args:
        params: one parameter set for every run, or a batch of them (every
            leaf with a leading axis B, e.g. ``Gains`` with (B, 5) leaves
            stacked by ``jax.tree_util.tree_map(lambda *x: jnp.stack(x), *gains_list)``):
            run b then uses ``params[b]``.
        config: the loop's [`SimConfig`][jaxvs.sim.config.SimConfig].
        trajectories: a batched [`Trajectory`][jaxvs.sim.scenarios.Trajectory]
            (world_poses (B, N, 6)), or one unbatched trajectory (N, 6) run
            once per key (seeds only, no copy of the trajectory per run).
        keys: (B,) PRNG keys, one noise seed per run (repeat trajectories to
            cross them with several seeds).
        metrics_config: the metric settings ([`MetricsConfig`][jaxvs.sim.metrics.MetricsConfig]).
        streaming: accumulate the metrics inside the scan (default,
            [`rollout_metrics`][jaxvs.sim.monte_carlo.rollout_metrics]: memory
            O(1) in the horizon); ``False`` stores each run's trace and computes
            [`run_metrics`][jaxvs.sim.metrics.run_metrics] on it (the reference).
        devices: an int, a device list or a [`batch_mesh`][jaxvs.sim.monte_carlo.batch_mesh]:
            shard the batch over several devices with ``NamedSharding``
            (results equal the one-device run; a batch that does not divide
            evenly is padded with copies of the last run, dropped from the result).
        check_reach: first check that the robot can bring the target of each
            run's first frame to ``config.desired_pose``
            ([`check_reachable`][jaxvs.sim.workspace.check_reachable] on the
            starts; call it on the whole trajectory for the frames that bound it).
        chunk_size: runs per call; by default as many as fit in a quarter of
            the device memory ([`chunk_runs`][jaxvs.sim.monte_carlo.chunk_runs];
            on CPU at most 4096).
        progress: print the chunk plan and its memory estimate, then a
            progress bar with the time left, and a line when a compile
            takes more than 2 s (`jaxvs.compilation.compiles_reported`).
        params_batched: whether ``params`` is a batch; by default a ``Gains`` /
            ``PBVSGains`` with 2-D leaves is.
        faults: one [`Faults`][jaxvs.sim.sensor.Faults] per run (every leaf
            with a leading axis B, e.g. from
            [`Mismatch.sample`][jaxvs.sim.mismatch.Mismatch.sample]): run b uses
            ``faults[b]`` in place of ``config.faults`` (model mismatch drawn
            per run); its latencies must fit ``config.max_fault_latency``.

    Returns:
        An [`EvalResult`][jaxvs.sim.monte_carlo.EvalResult]: ``per_run``
            metrics (B, ...), ``valid`` (B,) and the ``aggregate`` over the
            valid runs.

    Raises:
        ValueError: a trajectory or key batch of the wrong shape, no runs, a
            start the robot cannot reach (naming ``trajectories``), or
            faults that do not match the batch.
    """
    wp = np.shape(trajectories.world_poses)
    if len(wp) not in (2, 3) or wp[-1] != 6:
        raise ValueError(f"trajectories.world_poses must have shape (B, N, 6) or (N, 6) (one trajectory for every key), got {wp}")
    keys = jnp.asarray(keys)
    if keys.ndim == 2 and keys.dtype == jnp.uint32 and keys.shape[-1] == 2:  # raw jax.random.PRNGKey keys
        keys = jax.random.wrap_key_data(keys)
    if keys.ndim != 1 or (len(wp) == 3 and keys.shape[0] != wp[0]):
        raise ValueError(f"keys must be a (B,) array with one key per trajectory: got shape {keys.shape} for batch {wp[:1]}")
    n_runs = keys.shape[0]
    if n_runs == 0:
        raise ValueError("keys must hold at least one run (one PRNG key per run), got 0")
    params_batched = _params_batched(params, params_batched, n_runs)
    faults = _check_faults(faults, config, n_runs)
    params, config, trajectories = as_default_float((params, config, trajectories))
    if check_reach and is_concrete(trajectories.world_poses) and is_concrete(config.desired_pose):
        # Each run's start: a target the robot cannot bring to the desired
        # pose at all is bad input. (Later frames of a random trajectory may
        # pass the edge of the workspace; that is a run the metrics judge.)
        starts = np.asarray(trajectories.world_poses)[..., :1, :]
        check_reachable(Trajectory(world_poses=starts, initial_relative=trajectories.initial_relative), config.desired_pose,
                        name="trajectories", robot=config.robot)
    mesh = None if devices is None else batch_mesh(devices)
    chunk = chunk_runs(n_runs, wp[-2], streaming=streaming, devices=None if mesh is None else list(mesh.devices.flat),
                       chunk_size=chunk_size)
    batched = len(wp) == 3
    chunk_starts = range(0, n_runs, chunk)
    if progress and (len(chunk_starts) > 1 or n_runs >= 1000):
        mb = run_memory_bytes(wp[-2], streaming) * chunk / 2**20
        print(f"evaluate: {n_runs} runs x {wp[-2]} frames in {len(chunk_starts)} chunk(s) of {chunk} runs "
              f"(about {mb:.0f} MiB of device memory each); the first chunk compiles, then the bar shows the time left",
              file=sys.stderr, flush=True)
    from ..compilation import compiles_reported
    from ..progress import progress_bar as tqdm

    parts = []
    with compiles_reported(progress), tqdm(total=n_runs, disable=not (progress and len(chunk_starts) > 1),
                                           desc="evaluate", unit="run") as bar:
        for start in chunk_starts:
            stop = min(start + chunk, n_runs)
            sub_keys = keys[start:stop]
            sub_trajs = jax.tree_util.tree_map(lambda x: x[start:stop], trajectories) if batched else trajectories
            sub_params = jax.tree_util.tree_map(lambda x: x[start:stop], params) if params_batched else params
            sub_faults = None if faults is None else jax.tree_util.tree_map(lambda x: x[start:stop], faults)
            # Every chunk has the same shape (the last padded, as is a single
            # chunk to the device count, by chunk_runs): one compile.
            parts.append(_run_chunk(sub_params, config, sub_trajs, sub_keys, batched, chunk, mesh, metrics_config, streaming,
                                    params_batched, sub_faults))
            bar.update(stop - start)
    return EvalResult.of_runs({k: np.concatenate([p[k] for p in parts]) for k in parts[0]}, metrics_config)
