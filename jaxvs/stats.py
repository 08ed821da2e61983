"""Confidence intervals and paired tests for comparing gain sets on runs.

A success rate on n runs is a binomial proportion: [`wilson_interval`][jaxvs.stats.wilson_interval]
(Wilson's score interval, which keeps its coverage near 0 % and 100 % where
the normal approximation does not). A mean of per-run values (an objective,
an RMS) gets a percentile bootstrap interval ([`bootstrap_interval`][jaxvs.stats.bootstrap_interval]).

Two gain sets evaluated on the *same* runs (the same trajectories and noise
seeds) are compared paired, run by run, which removes the run-to-run
spread both share: [`mcnemar`][jaxvs.stats.mcnemar] for success (an exact binomial test on
the runs where exactly one of the two succeeds) and [`paired_bootstrap`][jaxvs.stats.paired_bootstrap]
for a per-run value (the interval of the mean difference, and a two-sided
p-value from random sign flips of the differences). `compare_paired`
does both for two [`EvalResult`][jaxvs.sim.monte_carlo.EvalResult]-like records.

Everything here is NumPy on host arrays; ``tests/test_stats.py`` checks it
against scipy.stats.
"""

from __future__ import annotations

import dataclasses
import math
import statistics

import numpy as np

__all__ = ["CONFIDENCE", "N_BOOT", "Interval", "wilson_interval", "bootstrap_interval", "mcnemar", "paired_bootstrap",
           "PairedComparison", "runs_for_difference"]

#: Default confidence level of every interval.
CONFIDENCE = 0.95
#: Default bootstrap resamples.
N_BOOT = 4000


@dataclasses.dataclass(frozen=True)
class Interval:
    """A point estimate with its confidence interval [lo, hi]."""

    value: float
    lo: float
    hi: float
    confidence: float = CONFIDENCE

    def as_dict(self) -> dict:
        return {"value": self.value, "lo": self.lo, "hi": self.hi, "confidence": self.confidence}

    def format(self, fmt: str = ".3f", percent: bool = False) -> str:
        """``"0.123 [0.100, 0.150]"`` (``percent``: ``"55% [43, 66]"``)."""
        if percent:
            return f"{self.value:.0%} [{self.lo * 100:.0f}, {self.hi * 100:.0f}]"
        return f"{self.value:{fmt}} [{self.lo:{fmt}}, {self.hi:{fmt}}]"


def _check_confidence(confidence) -> float:
    if isinstance(confidence, bool) or not isinstance(confidence, (int, float)) or not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    return float(confidence)


def _z(confidence: float) -> float:
    """The standard normal's two-sided quantile at ``confidence``."""
    return statistics.NormalDist().inv_cdf(0.5 + confidence / 2)


def wilson_interval(successes, n, confidence: float = CONFIDENCE) -> Interval:
    """Wilson's score interval of a binomial proportion ``successes / n``."""
    confidence = _check_confidence(confidence)
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if isinstance(successes, bool) or int(successes) != successes or not 0 <= successes <= n:
        raise ValueError(f"successes must be an integer in [0, n={n}], got {successes!r}")
    k, n = int(successes), int(n)
    z = _z(confidence)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo, hi = (0.0 if k == 0 else max(0.0, centre - half)), (1.0 if k == n else min(1.0, centre + half))
    return Interval(p, lo, hi, confidence)


def _values(values, name: str) -> np.ndarray:
    v = np.asarray(values, float)
    if v.ndim != 1 or v.size < 2:
        raise ValueError(f"{name} must be a 1-D array of at least 2 per-run values, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} holds {int(np.sum(~np.isfinite(v)))} non-finite values; drop or bound them first")
    return v


def bootstrap_interval(values, confidence: float = CONFIDENCE, *, n_boot: int = N_BOOT, seed: int = 0) -> Interval:
    """The mean of per-run ``values`` with its percentile bootstrap interval
    (``n_boot`` resamples of the runs with replacement, a fixed ``seed``: the
    same numbers give the same interval)."""
    confidence = _check_confidence(confidence)
    v = _values(values, "values")
    idx = np.random.default_rng(seed).integers(0, v.size, (int(n_boot), v.size))
    means = v[idx].mean(1)
    a = (1 - confidence) / 2
    return Interval(float(v.mean()), float(np.quantile(means, a)), float(np.quantile(means, 1 - a)), confidence)


def mcnemar(success_a, success_b) -> dict:
    """Exact McNemar test of two paired success vectors (the same runs): the
    runs where only A succeeds (``only_a``) against those where only B does
    (``only_b``), a two-sided binomial test of ``only_a`` out of ``only_a +
    only_b`` at 1/2. Returns only_a, only_b and p_value (1 with no discordant run)."""
    a, b = np.asarray(success_a, bool), np.asarray(success_b, bool)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"success_a and success_b must be 1-D and of one shape, got {a.shape} and {b.shape}")
    only_a, only_b = int(np.sum(a & ~b)), int(np.sum(b & ~a))
    m, k = only_a + only_b, min(only_a, only_b)
    if m == 0:
        return {"only_a": only_a, "only_b": only_b, "p_value": 1.0}
    # Two-sided exact binomial p at 1/2: twice the smaller tail, capped at 1.
    tail = sum(math.comb(m, i) for i in range(k + 1)) / 2.0 ** m
    return {"only_a": only_a, "only_b": only_b, "p_value": float(min(1.0, 2 * tail))}


def paired_bootstrap(values_a, values_b, confidence: float = CONFIDENCE, *, n_boot: int = N_BOOT, seed: int = 0) -> dict:
    """Paired comparison of per-run values of A and B on the same runs: the
    mean difference B - A with its percentile bootstrap interval, and a
    two-sided p-value of "no difference" from ``n_boot`` random sign flips of
    the per-run differences (a paired permutation test). Returns
    ``{"difference": Interval, "p_value": float}``."""
    a, b = _values(values_a, "values_a"), _values(values_b, "values_b")
    if a.shape != b.shape:
        raise ValueError(f"values_a and values_b must be paired (one value per run each), got {a.shape} and {b.shape}")
    d = b - a
    diff = bootstrap_interval(d, confidence, n_boot=n_boot, seed=seed)
    signs = np.random.default_rng(seed + 1).choice((-1.0, 1.0), (int(n_boot), d.size))
    null = np.abs((signs * d).mean(1))
    observed = abs(d.mean())
    p = (1 + np.sum(null >= observed - 1e-12 * max(1.0, observed))) / (int(n_boot) + 1)
    return {"difference": diff, "p_value": float(min(1.0, p))}


@dataclasses.dataclass(frozen=True)
class PairedComparison:
    """B against A on the same runs: success rates with Wilson intervals, the
    success difference (B - A) with McNemar's exact p-value, and the mean
    per-run value (an objective: lower is better) of each with bootstrap
    intervals, their paired difference B - A and its p-value. ``alpha``:
    the level at which a p-value counts as significant."""

    n: int
    success_a: Interval
    success_b: Interval
    success_only_a: int
    success_only_b: int
    success_p: float
    value_a: Interval | None
    value_b: Interval | None
    value_difference: Interval | None
    value_p: float | None
    alpha: float = 1 - CONFIDENCE

    @classmethod
    def of(cls, success_a, success_b, values_a=None, values_b=None, *, confidence: float = CONFIDENCE,
           n_boot: int = N_BOOT, seed: int = 0) -> "PairedComparison":
        sa, sb = np.asarray(success_a, bool), np.asarray(success_b, bool)
        mc = mcnemar(sa, sb)
        n = int(sa.size)
        va = vb = vd = vp = None
        if values_a is not None:
            va = bootstrap_interval(values_a, confidence, n_boot=n_boot, seed=seed)
            vb = bootstrap_interval(values_b, confidence, n_boot=n_boot, seed=seed)
            pb = paired_bootstrap(values_a, values_b, confidence, n_boot=n_boot, seed=seed)
            vd, vp = pb["difference"], pb["p_value"]
        return cls(n=n, success_a=wilson_interval(int(sa.sum()), n, confidence),
                   success_b=wilson_interval(int(sb.sum()), n, confidence), success_only_a=mc["only_a"],
                   success_only_b=mc["only_b"], success_p=mc["p_value"], value_a=va, value_b=vb, value_difference=vd,
                   value_p=vp, alpha=1 - confidence)

    @property
    def success_significant(self) -> bool:
        """Whether the success rates differ at ``alpha`` (McNemar)."""
        return self.success_p < self.alpha

    @property
    def value_significant(self) -> bool:
        """Whether the mean per-run values differ at ``alpha`` (paired sign-flip test)."""
        return self.value_p is not None and self.value_p < self.alpha

    def verdict(self) -> str:
        """One word per measure: ``"B better"``, ``"A better"`` or ``"n.s."`` (success; value, lower better)."""
        def word(sig, b_better):
            return ("B better" if b_better else "A better") if sig else "n.s."

        out = "success " + word(self.success_significant, self.success_b.value > self.success_a.value)
        if self.value_difference is not None:
            out += ", objective " + word(self.value_significant, self.value_difference.value < 0)
        return out

    def as_dict(self) -> dict:
        d = {"n": self.n, "success_a": self.success_a.as_dict(), "success_b": self.success_b.as_dict(),
             "success_only_a": self.success_only_a, "success_only_b": self.success_only_b, "success_p": self.success_p,
             "success_significant": self.success_significant, "alpha": self.alpha}
        if self.value_difference is not None:
            d.update(value_a=self.value_a.as_dict(), value_b=self.value_b.as_dict(),
                     value_difference=self.value_difference.as_dict(), value_p=self.value_p,
                     value_significant=self.value_significant)
        return d


def runs_for_difference(p_a: float, p_b: float, discordant: float | None = None, *, alpha: float = 1 - CONFIDENCE,
                        power: float = 0.8) -> int:
    """Paired runs needed for McNemar's test to find success rates ``p_a``
    and ``p_b`` different at ``alpha`` with probability ``power`` (Connor's
    normal approximation). ``discordant``: the fraction of runs where exactly
    one succeeds (default: as if independent, p_a (1 - p_b) + p_b (1 - p_a))."""
    for name, v in (("p_a", p_a), ("p_b", p_b)):
        if not 0 <= v <= 1:
            raise ValueError(f"{name} must be in [0, 1], got {v!r}")
    if p_a == p_b:
        raise ValueError("p_a and p_b must differ")
    psi = p_a * (1 - p_b) + p_b * (1 - p_a) if discordant is None else float(discordant)
    delta = abs(p_b - p_a)
    if not delta <= psi <= 1:
        raise ValueError(f"discordant must be in [|p_b - p_a|, 1] = [{delta:g}, 1], got {psi!r}")
    za, zb = _z(1 - alpha), _z(2 * power - 1)
    n = (za * math.sqrt(psi) + zb * math.sqrt(psi - delta * delta)) ** 2 / (delta * delta)
    return int(math.ceil(n))
