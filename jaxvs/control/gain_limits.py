"""Gains the robot can execute and the sampled loop keeps stable, by construction.

[`GainLimits`][jaxvs.control.gain_limits.GainLimits] is a parametrization of [`Gains`][jaxvs.control.smc.Gains]
for optimizers: any real raw values map to gains with

* ``phi + beta0 <= beta <= beta_max`` per axis (the continuous Lyapunov
  condition of eq. 13-15 and the command limit: ``|u| <= beta`` for law 1,
  so the command never asks for more than the robot and the camera can
  follow; ``beta_max`` comes from [`jaxvs.sim.command_limits`][jaxvs.sim.task_limits.command_limits]), and
* with ``dt`` set, the sampled-data condition of `.lyapunov` with at
  least ``min_margin``: ``discrete_margin(gains, dt, law, latency=latency)
  >= min_margin`` on every axis. For the implicit sat law the in-layer
  gain is below lambda_, so lambda_ is capped at ``rho_allowed / dt``; for
  the explicit sat law eps is kept above ``dt beta c lambda_ / rho_allowed``;
  for law 2 lambda_ is capped. The sign switch has no linear region (its
  error ends in a band ``dt beta / 2``, [`discrete_chatter_band`][jaxvs.control.lyapunov.discrete_chatter_band]), so
  no discrete cap applies (``dt=None``).

The raw values are [`RawGains`][jaxvs.control.smc.RawGains] (the same pytree as
[`Gains.to_raw`][jaxvs.control.smc.Gains.to_raw], other maps): ``beta0 = beta0_min + (beta_max - phi
- beta0_min) sigmoid(r_beta0)``, ``lambda_ = lambda_max sigmoid(r_lambda)``
where capped (else softplus), ``eps = eps_min(beta, lambda_) +
softplus(r_eps)``. [`GainLimits.to_raw`][jaxvs.control.gain_limits.GainLimits.to_raw] inverts it for gains inside
the set; [`GainLimits.project`][jaxvs.control.gain_limits.GainLimits.project] brings gains from outside (Table 1's
explicit-law eps, say) just inside first.

The adaptive law's [`AdaptiveGains`][jaxvs.control.adaptive.AdaptiveGains] go through the same
maps: its fixed gains (beta_min = phi + beta0) as above, gamma and leak
through softplus, and beta_max set just inside this set's ``beta_max`` (the
most the adapted gain may reach); its sampled-data margin is the one at beta_max.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .lyapunov import discrete_margin, discrete_rho_max
from .adaptive import AdaptiveGains, RawAdaptiveGains
from .smc import AXES, BETA0_MIN, N_AXES, PAPER_SURFACE_SCALE, Gains, RawGains, softplus_inverse

__all__ = ["GainLimits", "DISCRETE_LAWS"]

#: Laws with a linear in-layer region, to which the sampled-data condition applies.
DISCRETE_LAWS = ("implicit", "explicit", "explicit-relative", "law2", "paper")

#: How far inside the set the bounded maps stay (relative), so that a
#: round trip and float32 rounding never land on a bound.
_INSIDE = 1e-6


def _axes_tuple(name, value, positive=True):
    arr = np.broadcast_to(np.asarray(value, dtype=float), (N_AXES,)).copy() if np.ndim(value) == 0 else np.asarray(value, float)
    if arr.shape != (N_AXES,) or not np.all(np.isfinite(arr)) or (positive and np.any(arr <= 0)):
        raise ValueError(f"GainLimits.{name} must be 5 finite numbers > 0 (axes {AXES}), got {value!r}")
    return tuple(float(v) for v in arr)


@dataclasses.dataclass(frozen=True)
class GainLimits:
    """Bounds the tuner's gains stay inside for any raw values (hashable: a
    static argument of jitted code).

    beta_max (5,) [m/s | rad/s]: the largest switching gain (command
    magnitude) per axis; dt [s] (None: no sampled-data cap), law (the SMC
    law, `DISCRETE_LAWS`), latency [frames] (the delay the discrete
    condition allows for), min_margin in [0, 1): the least
    ``discrete_margin`` kept (0.5: rho <= rho_max / 2, e.g. monotone
    in-layer convergence without delay); surface_scale c; beta0_min;
    servo_time_constant [s] (the arm's servo lag the condition allows for,
    with dt; 0: the ideal arm)."""

    beta_max: tuple
    dt: float | None = None
    law: str = "implicit"
    latency: int = 0
    min_margin: float = 0.5
    servo_time_constant: float = 0.0
    surface_scale: tuple = PAPER_SURFACE_SCALE
    beta0_min: float = BETA0_MIN

    def __post_init__(self):
        object.__setattr__(self, "beta_max", _axes_tuple("beta_max", self.beta_max))
        object.__setattr__(self, "surface_scale", _axes_tuple("surface_scale", self.surface_scale))
        if self.dt is not None and (isinstance(self.dt, bool) or not np.isfinite(self.dt) or self.dt <= 0):
            raise ValueError(f"GainLimits.dt must be None or a positive number of seconds, got {self.dt!r}")
        if self.law not in DISCRETE_LAWS:
            raise ValueError(f"GainLimits.law must be one of {DISCRETE_LAWS}, got {self.law!r}")
        if isinstance(self.servo_time_constant, bool) or not np.isfinite(self.servo_time_constant) or self.servo_time_constant < 0:
            raise ValueError(f"GainLimits.servo_time_constant must be >= 0 [s], got {self.servo_time_constant!r}")
        discrete_rho_max(self.latency)  # validates latency
        if isinstance(self.min_margin, bool) or not np.isfinite(self.min_margin) or not 0 <= self.min_margin < 1:
            raise ValueError(f"GainLimits.min_margin must be in [0, 1), got {self.min_margin!r}")
        if not np.isfinite(self.beta0_min) or self.beta0_min < 0:
            raise ValueError(f"GainLimits.beta0_min must be >= 0, got {self.beta0_min!r}")

    # -- the set ---------------------------------------------------------
    @property
    def rho_allowed(self) -> float:
        """Largest per-sample in-layer loop gain kept: rho_max(latency) (1 - min_margin)."""
        servo = self.servo_time_constant / self.dt if self.dt else 0.0
        return discrete_rho_max(self.latency, servo) * (1.0 - self.min_margin)

    @property
    def lambda_max(self):
        """Cap on lambda_ [1/s] (5,), or None where lambda_ is not capped
        (no dt, or the explicit law, which keeps the condition through eps)."""
        if self.dt is None or self.law not in ("implicit", "law2", "paper"):
            return None
        return np.full(N_AXES, self.rho_allowed / self.dt)

    def check(self, phi, name: str = "beta_max") -> None:
        """ValueError naming the axis where phi + beta0_min >= beta_max (no
        gains satisfy both the Lyapunov condition and the command limit)."""
        phi = np.broadcast_to(np.asarray(phi, float), (N_AXES,))
        bad = [AXES[i] for i in range(N_AXES) if phi[i] + self.beta0_min >= self.beta_max[i]]
        if bad:
            raise ValueError(f"{name} below phi + beta0 on axes {bad}: beta_max = {list(np.round(self.beta_max, 4))}, "
                             f"phi + beta0_min = {list(np.round(phi + self.beta0_min, 4))}; no gains satisfy "
                             f"beta >= phi + beta0 (Lyapunov) and beta <= beta_max (executable); lower phi or raise beta_max")

    def _eps_min(self, beta, lambda_):
        if self.dt is None or self.law not in ("explicit", "explicit-relative"):
            return 0.0
        c = jnp.asarray(self.surface_scale, jnp.result_type(beta))
        return self.dt * beta * c * lambda_ / self.rho_allowed

    def from_raw(self, raw: RawGains, phi, margin=0.0) -> Gains:
        """Gains inside the set from any real raw values (jit- and grad-safe).
        ``margin`` must be 0 (beta is bounded through beta0)."""
        if isinstance(raw, RawAdaptiveGains):
            g = self.from_raw(raw.gains, phi)
            return AdaptiveGains(gains=g, gamma=jax.nn.softplus(raw.gamma), leak=jax.nn.softplus(raw.leak),
                                 beta_max=jnp.broadcast_to(jnp.asarray(self.beta_max, g.beta0.dtype) * (1.0 - _INSIDE),
                                                           g.beta0.shape))
        dtype = jnp.result_type(raw.lambda_)
        phi = jnp.broadcast_to(jnp.asarray(phi, dtype), jnp.shape(raw.lambda_))
        bmax = jnp.asarray(self.beta_max, dtype)
        span = jnp.maximum(bmax - phi - self.beta0_min, 0.0)
        s = _INSIDE + (1.0 - 2 * _INSIDE) * jax.nn.sigmoid(raw.beta0)
        beta0 = self.beta0_min + span * s
        lmax = self.lambda_max
        if lmax is None:
            lambda_ = jax.nn.softplus(raw.lambda_)
        else:
            lambda_ = jnp.asarray(lmax, dtype) * (_INSIDE + (1.0 - 2 * _INSIDE) * jax.nn.sigmoid(raw.lambda_))
        beta = phi + beta0
        eps = self._eps_min(beta, lambda_) * (1.0 + _INSIDE) + jax.nn.softplus(raw.eps)
        return Gains(lambda_=lambda_, beta0=beta0, eps=eps, phi=phi, margin=jnp.zeros_like(beta0))

    def project(self, gains: Gains) -> Gains:
        """The nearest gains inside the set (per value: beta0 and lambda_
        clipped below their caps, eps raised to its floor, margin dropped);
        gains already inside come back unchanged but for a zero margin."""
        if isinstance(gains, AdaptiveGains):
            return AdaptiveGains(gains=self.project(gains.gains), gamma=np.asarray(gains.gamma, float),
                                 leak=np.asarray(gains.leak, float), beta_max=np.asarray(self.beta_max) * (1.0 - _INSIDE))
        phi = np.asarray(gains.phi, float)
        bmax = np.asarray(self.beta_max)
        lo = self.beta0_min
        beta0 = np.asarray(gains.beta0, float) + np.asarray(gains.margin, float)  # keep beta where it fits
        span = np.maximum(bmax - phi - lo, 0.0)
        beta0 = np.clip(beta0, lo + 2e-3 * span, lo + (1 - 2e-3) * span)
        lambda_ = np.asarray(gains.lambda_, float)
        lmax = self.lambda_max
        if lmax is not None:
            lambda_ = np.minimum(lambda_, (1 - 2e-3) * lmax)
        eps = np.asarray(gains.eps, float)
        eps = np.maximum(eps, np.asarray(self._eps_min(phi + beta0, lambda_)) * (1 + 2e-3) + 1e-9)
        return Gains(lambda_=lambda_, beta0=beta0, eps=eps, phi=phi, margin=np.zeros_like(beta0))

    def contains(self, gains: Gains, tol: float = 1e-9) -> np.ndarray:
        """Per axis (5,): whether the gains satisfy every bound (to ``tol`` relative)."""
        if isinstance(gains, AdaptiveGains):
            top = np.asarray(gains.beta_max, float) <= np.asarray(self.beta_max) * (1 + tol)
            return self.contains(gains.gains, tol) & top & (self.margin(gains) >= self.min_margin - tol if self.dt else True)
        g = jax.tree_util.tree_map(lambda x: np.asarray(x, float), gains)
        beta = g.phi + g.beta0 + g.margin
        ok = (beta >= (g.phi + g.beta0) * (1 - tol)) & (beta <= np.asarray(self.beta_max) * (1 + tol))
        ok &= g.beta0 >= self.beta0_min * (1 - tol)
        if self.dt is not None:
            ok &= self.margin(g) >= self.min_margin - tol
        return ok

    def margin(self, gains: Gains):
        """The sampled-data margin of ``gains`` (5,) with this set's dt, law
        and latency (adaptive gains: at beta_max, the least margin they reach)."""
        if isinstance(gains, AdaptiveGains):
            g = gains.gains
            gains = Gains(lambda_=g.lambda_, beta0=g.beta0, eps=g.eps, phi=g.phi,
                          margin=np.maximum(np.asarray(gains.beta_max, float) - np.asarray(g.phi, float) - np.asarray(g.beta0, float), 0.0))
        if self.dt is None:
            return np.full(N_AXES, np.nan)
        return np.asarray(discrete_margin(gains, self.dt, self.law, np.asarray(self.surface_scale), latency=self.latency,
                                          servo_time_constant=self.servo_time_constant))

    def to_raw(self, gains: Gains) -> RawGains:
        """The raw values that map to ``gains`` (inside the set; ValueError
        naming the bound otherwise: [`project`][jaxvs.control.gain_limits.GainLimits.project] first)."""
        if isinstance(gains, AdaptiveGains):
            return RawAdaptiveGains(gains=self.to_raw(gains.gains), gamma=np.asarray(softplus_inverse(np.asarray(gains.gamma, np.float64))),
                                    leak=np.asarray(softplus_inverse(np.asarray(gains.leak, np.float64))))
        g = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), gains)
        if np.any(g.margin > 1e-12):
            raise ValueError("GainLimits.to_raw: gains with margin > 0 are outside the parametrization (beta = phi + beta0); "
                             "use GainLimits.project")
        span = np.asarray(self.beta_max) - g.phi - self.beta0_min
        s = (g.beta0 - self.beta0_min) / np.where(span > 0, span, np.nan)
        s = (s - _INSIDE) / (1 - 2 * _INSIDE)
        if not np.all((s > 0) & (s < 1)):
            raise ValueError(f"GainLimits.to_raw: beta = phi + beta0 must lie in (phi + beta0_min, beta_max) on every axis; "
                             f"beta = {list(np.round(g.phi + g.beta0, 4))}, beta_max = {list(np.round(self.beta_max, 4))}")
        r_beta0 = np.log(s) - np.log1p(-s)
        lmax = self.lambda_max
        if lmax is None:
            r_lambda = np.asarray(softplus_inverse(g.lambda_))
        else:
            t = (g.lambda_ / lmax - _INSIDE) / (1 - 2 * _INSIDE)
            if not np.all((t > 0) & (t < 1)):
                raise ValueError(f"GainLimits.to_raw: lambda_ must lie below lambda_max = {lmax[0]:.4g} 1/s (the sampled-data "
                                 f"condition at dt = {self.dt:.4g} s), got {list(np.round(g.lambda_, 4))}")
            r_lambda = np.log(t) - np.log1p(-t)
        floor = np.asarray(self._eps_min(g.phi + g.beta0, g.lambda_)) * (1 + _INSIDE)
        if not np.all(g.eps > floor):
            raise ValueError(f"GainLimits.to_raw: eps below its sampled-data floor {list(np.round(floor, 4))} "
                             f"(explicit law at dt = {self.dt}), got {list(np.round(g.eps, 4))}")
        r_eps = np.asarray(softplus_inverse(g.eps - floor))
        return RawGains(lambda_=r_lambda, beta0=r_beta0, eps=r_eps)

    def as_dict(self) -> dict:
        """JSON-ready record (for the exported gains file)."""
        return {"beta_max": list(self.beta_max), "dt": self.dt, "law": self.law, "latency": self.latency,
                "min_margin": self.min_margin, "servo_time_constant": self.servo_time_constant, "rho_allowed": self.rho_allowed if self.dt is not None else None,
                "lambda_max": None if self.lambda_max is None else float(self.lambda_max[0])}
