"""Per-run metrics of a closed-loop :class:`~jaxvs.sim.closed_loop.Trace` (jit/vmap-safe).

Errors are reported in the paper's units: cm on x, y, z and degrees on A, B.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..control import Gains, PBVSGains, check_lyapunov, total_variation
from ..robot import rv2aj

__all__ = ["MetricsConfig", "run_metrics", "REPORT_SCALE", "METRIC_NAMES"]

#: SI -> report units per axis: cm on x, y, z; degrees on A, B.
REPORT_SCALE = np.array([100.0, 100.0, 100.0, 180.0 / np.pi, 180.0 / np.pi])


@dataclasses.dataclass(frozen=True)
class MetricsConfig:
    """Static metric settings.

    settle_tolerance (5,) [cm | deg]: band the true error must stay in for the
    rest of the run to count as settled (default 0.5 cm, 1.5 deg on A, 2 deg
    on B: the Exp. I acceptance bounds); final_window [s]: the final error is
    the mean |e| over this last window; diverge_threshold [m | rad]: a run
    whose true error exceeds it is flagged as diverged; max_lost_fraction: a
    run whose estimator had no measurement in more than this fraction of
    its frames (a target never measured: all of them) is flagged as
    target_lost: its numbers say nothing about the servo."""

    settle_tolerance: tuple = (0.5, 0.5, 0.5, 1.5, 2.0)
    final_window: float = 0.5
    diverge_threshold: float = 1.0
    max_lost_fraction: float = 0.5

    def __post_init__(self):
        if isinstance(self.max_lost_fraction, bool) or not 0.0 <= float(self.max_lost_fraction) <= 1.0:
            raise ValueError(f"MetricsConfig.max_lost_fraction must be in [0, 1], got {self.max_lost_fraction!r}")


METRIC_NAMES = (
    "settling_time",
    "rms_error",
    "final_error",
    "reaching_time",
    "chattering",
    "lyapunov_violation",
    "peak_velocity",
    "frames_lost",
    "joint_limit_margin",
)


def _first_true_time(mask, dt):
    """Time of the first True along axis 0 (per column); inf if none."""
    n = mask.shape[0]
    idx = jnp.argmax(mask, axis=0)
    return jnp.where(jnp.any(mask, axis=0), idx * dt, jnp.inf)


def run_metrics(trace, gains: Gains, dt: float, surface_scale, config: MetricsConfig = MetricsConfig()) -> dict:
    """A dict of per-run metrics (each (5,) per axis unless noted).

    settling_time [s] (inf if never settled), rms_error and final_error
    [cm | deg], reaching_time [s] of |S| <= eps (inf if never), chattering
    (total variation of u [m/s | rad/s]), lyapunov_violation (fraction of
    samples outside the layer violating eq. 15), peak_velocity |u| max,
    frames_lost (scalar), joint_limit_margin (scalar, min distance of any
    joint to a limit [m | rad]), finite / diverged / target_lost (scalar
    bools; target_lost: frames_lost > max_lost_fraction of the run). For
    PBVS gains (no sliding surface) reaching_time and lyapunov_violation are NaN."""
    scale = jnp.asarray(REPORT_SCALE, trace.e_true.dtype)
    err = jnp.abs(trace.e_true) * scale
    n = err.shape[0]
    tol = jnp.asarray(config.settle_tolerance, err.dtype)
    outside = err > tol
    # Settled at k if no sample from k on is outside: last outside index + 1.
    any_out = jnp.any(outside, axis=0)
    last_out = n - 1 - jnp.argmax(outside[::-1], axis=0)
    settle_idx = jnp.where(any_out, last_out + 1, 0)
    settling = jnp.where(settle_idx >= n, jnp.inf, settle_idx * dt)
    window = max(1, int(round(config.final_window / dt)))
    if isinstance(gains, PBVSGains):  # no sliding surface: these do not apply
        reach = jnp.full((5,), jnp.nan, err.dtype)
        lyap_fraction = jnp.full((5,), jnp.nan, err.dtype)
    else:
        reach = _first_true_time(jnp.abs(trace.S) <= gains.eps, dt)
        lyap_fraction = check_lyapunov(trace.S, trace.V_dot, gains, surface_scale).fraction
    lo, hi = jnp.asarray(rv2aj.LOWER_LIMITS, trace.q.dtype), jnp.asarray(rv2aj.UPPER_LIMITS, trace.q.dtype)
    margin = jnp.min(jnp.minimum(trace.q - lo, hi - trace.q))
    finite = jnp.all(jnp.isfinite(trace.e_true)) & jnp.all(jnp.isfinite(trace.u)) & jnp.all(jnp.isfinite(trace.q))
    diverged = jnp.any(jnp.abs(trace.e_true) > config.diverge_threshold)
    return dict(
        settling_time=settling,
        rms_error=jnp.sqrt(jnp.mean(err**2, axis=0)),
        final_error=jnp.mean(err[-window:], axis=0),
        reaching_time=reach,
        chattering=total_variation(trace.u),
        lyapunov_violation=lyap_fraction,
        peak_velocity=jnp.max(jnp.abs(trace.u), axis=0),
        frames_lost=jnp.sum(~trace.measured),
        joint_limit_margin=margin,
        finite=finite,
        diverged=diverged,
        target_lost=jnp.sum(~trace.measured) > config.max_lost_fraction * n,
    )
