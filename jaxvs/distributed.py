"""Several processes, on one machine or several hosts, through JAX's
multi-process runtime (``jax.distributed``).

[`initialize`][jaxvs.distributed.initialize] starts it from what the
launcher set (``python -m jaxvs.launch -n N -- COMMAND``, which starts N
local processes) or, without it, from JAX's own cluster detection (SLURM,
...). On CPU the collectives run over gloo, set before the backend starts.
Then ``jax.devices()`` lists every process's devices, and
[`jaxvs.sim.evaluate`][jaxvs.sim.monte_carlo.evaluate] /
[`evaluate_indexed`][jaxvs.sim.scale_out.evaluate_indexed] with
``devices=jax.devices()`` shard the runs across them (docs/scale-out.md)."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["initialize", "is_main", "on_main", "from_main", "each_process", "barrier", "COORDINATOR_ENV", "NUM_PROCESSES_ENV",
           "PROCESS_ID_ENV"]

#: The job's environment outside a cluster JAX detects (the launcher sets all three): the coordinator's
#: host:port (JAX's own variable, which JAX 0.10 reads by itself), the process count and this process's id.
COORDINATOR_ENV, NUM_PROCESSES_ENV, PROCESS_ID_ENV = "JAX_COORDINATOR_ADDRESS", "JAXVS_NUM_PROCESSES", "JAXVS_PROCESS_ID"


def initialize() -> tuple[int, int]:
    """Start JAX's multi-process runtime once per process; returns (this
    process's index, the process count). With ``JAXVS_NUM_PROCESSES`` and
    ``JAXVS_PROCESS_ID`` set (beside ``JAX_COORDINATOR_ADDRESS``) they are
    passed in; else JAX detects the cluster (SLURM, Open MPI, ...). On CPU
    the collectives run over gloo. ValueError naming the variable when
    that environment is malformed."""
    import jax

    if jax.distributed.is_initialized():
        return jax.process_index(), jax.process_count()
    launched = None
    if NUM_PROCESSES_ENV in os.environ or PROCESS_ID_ENV in os.environ:  # checked before anything is set
        try:
            n, i = int(os.environ[NUM_PROCESSES_ENV]), int(os.environ[PROCESS_ID_ENV])
        except (KeyError, ValueError):
            raise ValueError(f"{NUM_PROCESSES_ENV} and {PROCESS_ID_ENV} must both be integers "
                             f"(python -m jaxvs.launch sets them)") from None
        if not (n >= 1 and 0 <= i < n):
            raise ValueError(f"{PROCESS_ID_ENV}={i} must be in [0, {NUM_PROCESSES_ENV}={n})")
        if not os.environ.get(COORDINATOR_ENV):
            raise ValueError(f"{NUM_PROCESSES_ENV} and {PROCESS_ID_ENV} need {COORDINATOR_ENV} (the coordinator's "
                             f"host:port) beside them")
        launched = dict(coordinator_address=os.environ[COORDINATOR_ENV], num_processes=n, process_id=i)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU collectives across processes
    # The launcher's job, else JAX's cluster detection (SLURM, Open MPI, ...).
    jax.distributed.initialize(**(launched or {}))
    return jax.process_index(), jax.process_count()


def is_main() -> bool:
    """Whether this process is process 0, the one that writes and prints."""
    import jax

    return jax.process_index() == 0


def _processes() -> int:
    import jax

    return jax.process_count() if jax.distributed.is_initialized() else 1


def from_main(value):
    """Process 0's ``value`` (a number or a float array, the same shape and
    dtype on every process) on every process, bit for bit (it travels as its
    float64 bits, so float32 mode rounds nothing; an array keeps its dtype);
    ``value`` itself in one process.
    A host-side decision that every process of one program must take alike
    (validation's best, a refusal) is taken by process 0 and sent."""
    if _processes() == 1:
        return value
    from jax.experimental import multihost_utils

    bits = np.atleast_1d(np.asarray(value, np.float64)).view(np.uint32)
    out = np.asarray(multihost_utils.broadcast_one_to_all(bits), np.uint32).view(np.float64)
    return float(out[0]) if np.ndim(value) == 0 else out.reshape(np.shape(value)).astype(np.asarray(value).dtype)


def on_main(fn, refused: str):
    """Run ``fn()`` on process 0 only (a check, a lock, a folder made) and
    let every process learn whether it raised: process 0 re-raises its
    ValueError or OSError, the others raise ValueError(``refused``), so all
    stop or none does. Returns ``fn()``'s result on process 0, None on the
    others; in one process it is ``fn()``."""
    result, error = None, None
    if is_main():
        try:
            result = fn()
        except (ValueError, OSError) as exc:
            error = exc
    if not from_main(float(error is None)):
        raise error or ValueError(refused)
    return result


def each_process(value: float) -> np.ndarray:
    """Every process's number ``value``, by process index, on every process
    (``[value]`` in one process): a check whose verdict every process must
    reach alike (all raise, or none)."""
    if _processes() == 1:
        return np.asarray([value], np.float64)
    from jax.experimental import multihost_utils

    bits = np.asarray([value], np.float64).view(np.uint32)
    return np.asarray(multihost_utils.process_allgather(bits), np.uint32).reshape(-1, 2).view(np.float64)[:, 0]


def barrier(name: str) -> None:
    """Wait until every process reaches ``barrier(name)`` (no-op in one process)."""
    if _processes() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)
