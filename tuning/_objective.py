"""The tuner's objective: each run's six terms from its trace, their
normalization, the bounded (saturating) and mean-square forms, and the
batch objective the optimizer differentiates."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxvs import control as C
from jaxvs import sim
from jaxvs.sim.metrics import REPORT_SCALE
from jaxvs.names import OBJECTIVES, RUN_CAP


@dataclasses.dataclass(frozen=True)
class ObjectiveWeights:
    """Weights of the objective terms. [`tune`][tuning.tune] divides each term by its
    value at the starting (Table-1) gains on the training set
    (``TuneResult.normalization``, stored in the exported file), so each
    normalized term is 1 there and a weight says what a change of that term
    relative to Table 1 is worth; Table 1's own objective on the training set
    is the sum of the weights.

    Attributes:
        tracking: mean squared true error / tolerance^2 (0.5 cm, 1.5 deg A, 2 deg B).
        settling: the same weighted by t / horizon (a smooth settling-time surrogate).
        chattering: total variation of u per second.
        effort: mean u^2.
        lyapunov: mean positive part of V-dot - bound outside the layer.
        failure: a smooth failure indicator per run, sigmoid((max over axes of
            the RMS error of the last 0.5 s in tolerances - 1) / 0.2), whose mean
            is a differentiable stand-in for 1 - success rate.
    """

    tracking: float = 1.0
    settling: float = 0.5
    chattering: float = 0.5
    effort: float = 0.1
    lyapunov: float = 0.1
    failure: float = 1.0


#: The objective's forms (``TuneConfig.objective``).
#: The objective's terms, in the order of `objective_terms`.
TERMS = ("tracking", "settling", "chattering", "effort", "lyapunov", "failure")
#: Smallest normalization per term (a term that is ~0 at Table 1, e.g. no
#: failure on the training set, is then counted in these units).
NORM_FLOOR = (1e-9, 1e-9, 1e-9, 1e-9, 1e-9, 0.02)

#: The tolerances the error terms are counted in [cm | deg]: the metrics' settling band.
_TOL = np.asarray(sim.MetricsConfig().settle_tolerance, float)
U_REF = 0.23  # [m/s | rad/s]: fixed units of the command terms (unnormalized objective)
#: Frames at the end of a run (at 30 fps) whose RMS error decides the
#: failure term: the metrics' final window (0.5 s).
FAILURE_WINDOW = int(round(sim.MetricsConfig().final_window * 30))


def _run_terms(trace, gains, dt, controller):
    """The six objective terms (`TERMS`) of one run's trace. ``controller``:
    the run's law (its boundary layer and V-dot bound give the Lyapunov
    term; none for a law without a surface)."""
    e = trace.e_true * jnp.asarray(REPORT_SCALE / _TOL, trace.e_true.dtype)  # in tolerances
    n = e.shape[0]
    t = jnp.arange(n, dtype=e.dtype) / n
    tracking = jnp.mean(jnp.sum(e**2, -1))
    settling = jnp.mean(t * jnp.sum(e**2, -1))
    tv = C.total_variation(trace.u, axis=0) / (n * dt)  # per second
    chattering = jnp.sum(tv) / U_REF
    effort = jnp.mean(jnp.sum((trace.u / U_REF) ** 2, -1))
    if not C.controller_has_surface(controller):
        lyap = jnp.zeros((), e.dtype)  # no sliding surface, no Lyapunov bound to violate
    else:
        bound = C.controller_lyapunov_bound(controller, gains, trace.S)
        layer = C.controller_boundary_layer(controller, gains)
        outside = jax.nn.sigmoid((jnp.abs(trace.S) - layer) / (0.1 * layer))
        lyap = jnp.mean(jnp.sum(outside * jax.nn.relu(trace.V_dot - bound), -1)) / 1e3
    tail = e[-min(FAILURE_WINDOW, n):]
    worst = jnp.max(jnp.sqrt(jnp.mean(tail**2, 0) + 1e-12))
    failure = jax.nn.sigmoid((worst - 1.0) / 0.2)
    return jnp.stack([tracking, settling, chattering, effort, lyap, failure])


# The bounded objective counts a run's normalized term x (1 at Table 1's
# training mean) as x / (1 + x / RUN_CAP); defined in jaxvs.names, which the
# command line's help reads without JAX.
_FAILURE = TERMS.index("failure")


def saturate(terms, norm=None, form: str = "bounded"):
    """Per-run terms in raw units as the objective of ``form`` counts them.

    For "bounded" every term but the failure indicator (already in [0, 1])
    becomes ``n * s(t / n)`` with ``s(x) = x / (1 + x / RUN_CAP)`` and ``n``
    the normalization (1 without one), and a run with a non-finite term
    counts at the caps (``n * RUN_CAP``, failure 1). Works on traced and
    NumPy arrays alike.

    Args:
        terms: per-run terms (..., 6), in the order of `TERMS`.
        norm: the terms' normalization (6,), or None.
        form: "bounded" or "mean-square" (the terms unchanged).

    Returns:
        The counted terms, the shape of ``terms``.

    Raises:
        ValueError: an unknown ``form``.
    """
    if form not in OBJECTIVES:
        raise ValueError(f"objective form must be one of {OBJECTIVES}, got {form!r}")
    if form == "mean-square":
        return terms
    dtype = jnp.result_type(terms)
    n = jnp.ones(len(TERMS), dtype) if norm is None else jnp.asarray(norm, dtype)
    x = terms / n
    finite = jnp.isfinite(x)
    safe = jnp.where(finite, x, 0.0)
    bounded = jnp.where(finite, safe / (1.0 + safe / RUN_CAP), RUN_CAP)
    failure = jnp.where(finite[..., _FAILURE], safe[..., _FAILURE], 1.0 / n[_FAILURE])
    return bounded.at[..., _FAILURE].set(failure) * n


def run_cost_bound(weights: "ObjectiveWeights", norm=None) -> float:
    """The most one run can add to the bounded objective's sum over runs (its
    mean moves by at most this / n when one run is lost or diverges).

    Args:
        weights: the [`ObjectiveWeights`][tuning.ObjectiveWeights].
        norm: the terms' normalization (6,), or None.

    Returns:
        RUN_CAP times each weight, the failure weight over its normalization, summed.
    """
    n = np.ones(len(TERMS)) if norm is None else np.asarray(norm, float)
    w = np.asarray([getattr(weights, k) for k in TERMS], float)
    caps = np.full(len(TERMS), RUN_CAP)
    caps[_FAILURE] = 1.0 / n[_FAILURE]
    return float(np.sum(w * caps))


def weighted(terms, weights: ObjectiveWeights, norm=None):
    """The weighted sum of terms, ``sum_k w_k terms_k / norm_k``; works on
    arrays (jit) and NumPy alike.

    Args:
        terms: terms (..., 6), in the order of `TERMS`.
        weights: the [`ObjectiveWeights`][tuning.ObjectiveWeights].
        norm: the terms' normalization (6,); None: unnormalized.

    Returns:
        The objective (...,).
    """
    w = jnp.asarray([getattr(weights, k) for k in TERMS], jnp.result_type(terms))
    if norm is not None:
        terms = terms / jnp.asarray(norm, jnp.result_type(terms))
    return jnp.sum(w * terms, -1)


def physical(raw, phi: float, controller=None, limits=None):
    """Physical gains from raw ones: ``limits.from_raw`` (a
    [`GainLimits`][jaxvs.control.gain_limits.GainLimits]: executable, sampled-data stable),
    ``controller.from_raw(raw, phi=phi)``, or without either Gains for
    RawGains, PBVSGains for RawPBVSGains."""
    if limits is not None:
        return limits.from_raw(raw, phi)
    if controller is not None:
        return controller.from_raw(raw, phi=phi)
    if isinstance(raw, C.RawPBVSGains):
        return C.PBVSGains.from_raw(raw)
    return C.Gains.from_raw(raw, phi=phi)


def _one_run(sim_config, gains, traj, key, f, fn):
    """``fn(trace, config)`` of one run with faults ``f`` (None: the config's)."""
    cfg = sim.closed_loop.with_faults(sim_config, f)
    return fn(sim.rollout(gains, cfg, traj, key), cfg)


def _per_run(gains, keys):
    """``gains`` broadcast to one copy per run (a leading axis of
    ``keys``' length). Mapped over as a batched argument, their gradient
    is summed over the runs once, after the scan: closed over, it was
    summed inside every step of the backward scan, which a batch sharded
    over devices or processes turned into one all-reduce per frame."""
    n = keys.shape[0]
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), gains)


def objective_run_terms(raw, sim_config, trajectories, keys, phi: float, *, faults=None, limits=None):
    """Each run's raw objective terms (`TERMS`, before [`saturate`][tuning.saturate]) for raw gains.

    Args:
        raw: the optimizer's raw gains.
        sim_config: the loop ([`SimConfig`][jaxvs.sim.config.SimConfig]).
        trajectories: a batched [`Trajectory`][jaxvs.sim.scenarios.Trajectory] (B runs).
        keys: (B,) PRNG keys, one per run.
        phi: the bound on the target's motion the laws assume.
        faults: one [`Faults`][jaxvs.sim.sensor.Faults] per run (model mismatch); None: the config's.
        limits: the parametrization ([`GainLimits`][jaxvs.control.gain_limits.GainLimits]), or None.

    Returns:
        The terms (B, 6).
    """
    controller = sim_config.controller
    gains = physical(raw, phi, controller, limits)

    def one(g, traj, key, f):
        return _one_run(sim_config, g, traj, key, f, lambda trace, cfg: _run_terms(trace, g, cfg.dt, controller))

    return jax.vmap(one)(_per_run(gains, keys), trajectories, keys, faults)


def run_outcomes(gains, sim_config, trajectories, keys, faults, metrics_config=sim.MetricsConfig()):
    """What one rollout per run gives the tuner for physical gains.

    Validation, the normalization, the held-out table and the Exp. I figure
    all read it, so a tuning run compiles one forward program
    (`run_outcomes_jit`) for them.

    Args:
        gains: physical gains, one set for every run.
        sim_config: the loop ([`SimConfig`][jaxvs.sim.config.SimConfig]).
        trajectories: a batched [`Trajectory`][jaxvs.sim.scenarios.Trajectory] (B runs).
        keys: (B,) PRNG keys.
        faults: one [`Faults`][jaxvs.sim.sensor.Faults] per run.
        metrics_config: the metric settings ([`MetricsConfig`][jaxvs.sim.metrics.MetricsConfig]).

    Returns:
        A dict: ``"terms"`` (B, 6), each run's objective terms (`TERMS`,
            before [`saturate`][tuning.saturate]); ``"metrics"``, metric -> (B, ...)
            ([`run_metrics`][jaxvs.sim.metrics.run_metrics] of the trace); and
            ``"e_true"`` (B, N, 5), the true error.
    """
    controller, dt = sim_config.controller, sim_config.dt

    def one(trace):
        return {"terms": _run_terms(trace, gains, dt, controller),
                "metrics": sim.run_metrics(trace, gains, dt, config=metrics_config, robot=sim_config.robot, controller=controller),
                "e_true": trace.e_true}

    # One scan of the vmapped frame step (sim.closed_loop.rollout_batch): this forward program compiled in 15.3 s
    # against 18.3 s as a vmap of rollouts (2 cores). The gradient programs keep the vmap of rollouts: their
    # trace and compile did not shrink.
    return jax.vmap(one)(sim.closed_loop.rollout_batch(gains, sim_config, trajectories, keys, faults))


def objective_terms(raw, sim_config, trajectories, keys, phi: float, *, faults=None, limits=None, norm=None,
                    form: str = "mean-square"):
    """The mean over runs of each objective term, each run's terms counted as
    the objective ``form`` counts them ([`saturate`][tuning.saturate] with ``norm``).

    Args:
        raw: the optimizer's raw gains.
        sim_config: the loop ([`SimConfig`][jaxvs.sim.config.SimConfig]).
        trajectories: a batched [`Trajectory`][jaxvs.sim.scenarios.Trajectory] (B runs).
        keys: (B,) PRNG keys.
        phi: the bound on the target's motion the laws assume.
        faults: one [`Faults`][jaxvs.sim.sensor.Faults] per run, or None.
        limits: the parametrization, or None.
        norm: the terms' normalization (6,), or None.
        form: "mean-square" (default: the plain terms) or "bounded".

    Returns:
        The mean terms (6,), in the order of `TERMS`.
    """
    return jnp.mean(saturate(objective_run_terms(raw, sim_config, trajectories, keys, phi, faults=faults, limits=limits),
                             norm, form), 0)


def objective(raw, sim_config, trajectories, keys, weights: ObjectiveWeights, phi: float, run_objective=None, *,
              faults=None, limits=None, norm=None, form: str = "bounded", cvar: float | None = None):
    """Mean objective over a batch of (trajectory, key) runs for raw gains.

    Args:
        raw: [`RawGains`][jaxvs.control.smc.RawGains], or RawPBVSGains with a PBVS ``sim_config``.
        sim_config: the loop ([`SimConfig`][jaxvs.sim.config.SimConfig]).
        trajectories: a batched [`Trajectory`][jaxvs.sim.scenarios.Trajectory] (B runs).
        keys: (B,) PRNG keys.
        weights: the [`ObjectiveWeights`][tuning.ObjectiveWeights].
        phi: the bound on the target's motion the laws assume.
        run_objective: ``run_objective(trace, gains, sim_config) -> scalar``
            replaces the weighted default for each run (``weights``, ``norm``
            and ``form`` are then unused).
        faults: one [`Faults`][jaxvs.sim.sensor.Faults] per run, or None.
        limits: the [`GainLimits`][jaxvs.control.gain_limits.GainLimits] the raw values map through, or None.
        norm: the terms' normalization (6,); None: raw terms.
        form: "bounded" (each run's terms saturate, [`saturate`][tuning.saturate]) or
            "mean-square" (the plain means).
        cvar: a fraction q of the runs: the objective is then the mean of the
            worst q of the batch's runs ([`tail_mean`][tuning.tail_mean]).

    Returns:
        The objective, a scalar.
    """
    if run_objective is None and cvar is not None:
        terms = saturate(objective_run_terms(raw, sim_config, trajectories, keys, phi, faults=faults, limits=limits), norm, form)
        return tail_mean(weighted(terms, weights, norm), cvar)
    if run_objective is None:
        return weighted(objective_terms(raw, sim_config, trajectories, keys, phi, faults=faults, limits=limits, norm=norm,
                                        form=form), weights, norm)
    controller = sim_config.controller
    gains = physical(raw, phi, controller, limits)

    def one(g, traj, key, f):
        return _one_run(sim_config, g, traj, key, f, lambda trace, cfg: jnp.asarray(run_objective(trace, g, cfg)).reshape(()))

    return tail_mean(jax.vmap(one)(_per_run(gains, keys), trajectories, keys, faults), cvar)


def tail_mean(losses, q: float | None):
    """CVaR_q of per-run losses: the mean of the worst ceil(q n). Differentiable
    wherever two runs do not tie (the gradient reaches the runs in the tail,
    like a relu's).

    Args:
        losses: per-run losses (..., n).
        q: the fraction of the worst runs; None or 1: the mean of all.

    Returns:
        The tail mean (...,).
    """
    losses = jnp.asarray(losses)
    if q is None:
        return jnp.mean(losses, -1)
    k = max(1, int(math.ceil(q * losses.shape[-1])))
    return jnp.mean(jax.lax.top_k(losses, k)[0], -1)


objective_jit = jax.jit(objective, static_argnames=("weights", "phi", "run_objective", "limits", "form", "cvar"))
objective_terms_jit = jax.jit(objective_terms, static_argnames=("phi", "limits", "form"))
objective_run_terms_jit = jax.jit(objective_run_terms, static_argnames=("phi", "limits"))
run_outcomes_jit = jax.jit(run_outcomes, static_argnames=("metrics_config",))
