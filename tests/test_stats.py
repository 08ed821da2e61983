"""jaxvs.stats against scipy.stats (the independent reference)."""

import numpy as np
import pytest
from scipy import stats as sps

from jaxvs import stats


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (35, 64), (1, 200), (150, 256)])
@pytest.mark.parametrize("confidence", [0.9, 0.95, 0.99])
def test_wilson_matches_scipy(k, n, confidence):
    ref = sps.binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    got = stats.wilson_interval(k, n, confidence)
    assert got.value == k / n
    np.testing.assert_allclose([got.lo, got.hi], [ref.low, ref.high], atol=1e-12)


def test_wilson_coverage_near_nominal():
    # The point of Wilson's interval: coverage close to 95 % even at p = 0.1, n = 64.
    rng = np.random.default_rng(0)
    p, n = 0.1, 64
    hits = [(lambda i: i.lo <= p <= i.hi)(stats.wilson_interval(int(k), n)) for k in rng.binomial(n, p, 4000)]
    assert 0.92 <= np.mean(hits) <= 0.98


def test_mcnemar_is_scipys_exact_binomial_test():
    rng = np.random.default_rng(1)
    for _ in range(20):
        a, b = rng.random(64) < rng.random(), rng.random(64) < rng.random()
        got = stats.mcnemar(a, b)
        m = got["only_a"] + got["only_b"]
        ref = 1.0 if m == 0 else sps.binomtest(got["only_a"], m, 0.5).pvalue
        assert got["only_a"] == np.sum(a & ~b) and got["only_b"] == np.sum(b & ~a)
        np.testing.assert_allclose(got["p_value"], ref, rtol=1e-12)


def test_bootstrap_matches_scipy_percentile_bootstrap():
    v = np.random.default_rng(2).gamma(2.0, 1.5, 64)
    got = stats.bootstrap_interval(v, n_boot=20000, seed=3)
    ref = sps.bootstrap((v,), np.mean, n_resamples=20000, method="percentile", random_state=4).confidence_interval
    assert got.value == pytest.approx(v.mean())
    # Two independent Monte Carlo bootstraps of one sample: their ends agree to a few percent of the width.
    width = ref.high - ref.low
    assert abs(got.lo - ref.low) < 0.05 * width and abs(got.hi - ref.high) < 0.05 * width


def test_paired_bootstrap_sees_a_shift_the_unpaired_intervals_cannot():
    rng = np.random.default_rng(5)
    base = rng.gamma(2.0, 1.0, 64)  # a large run-to-run spread that both share
    a, b = base, base - 0.1 + 0.02 * rng.standard_normal(64)
    ia, ib = stats.bootstrap_interval(a), stats.bootstrap_interval(b)
    assert ia.lo < ib.hi  # the unpaired intervals overlap
    pb = stats.paired_bootstrap(a, b)
    assert pb["difference"].hi < 0 and pb["p_value"] < 0.01
    # The sign-flip p-value against scipy's paired permutation test.
    ref = sps.permutation_test((a, b), lambda x, y: np.mean(y - x), permutation_type="samples", n_resamples=4000,
                               random_state=0).pvalue
    assert pb["p_value"] == pytest.approx(ref, abs=0.01)
    same = stats.paired_bootstrap(a, a + 0.02 * rng.standard_normal(64))
    assert same["p_value"] > 0.05 and same["difference"].lo < 0 < same["difference"].hi


def test_paired_comparison_verdict_and_record():
    sa = np.r_[np.ones(10, bool), np.zeros(54, bool)]
    sb = np.r_[np.ones(30, bool), np.zeros(34, bool)]
    c = stats.PairedComparison.of(sa, sb, np.ones(64) * 2.0 + np.linspace(0, 1, 64), np.ones(64) + np.linspace(0, 1, 64))
    assert c.success_only_b == 20 and c.success_only_a == 0 and c.success_significant
    assert c.value_significant and c.value_difference.value == pytest.approx(-1.0)
    assert c.verdict() == "success B better, objective B better"
    d = c.as_dict()
    assert d["success_b"]["value"] == pytest.approx(30 / 64) and d["value_significant"] is True


def test_runs_for_difference_reaches_its_power():
    # Simulate the design the formula gives: McNemar at that n finds the difference ~80 % of the time.
    p_a, p_b = 0.3, 0.5
    n = stats.runs_for_difference(p_a, p_b)
    rng = np.random.default_rng(6)
    found = 0
    for _ in range(400):
        a, b = rng.random(n) < p_a, rng.random(n) < p_b
        found += stats.mcnemar(a, b)["p_value"] < 0.05
    assert 0.7 <= found / 400 <= 0.9


@pytest.mark.parametrize("call,match", [
    (lambda: stats.wilson_interval(5, 0), "n must be"),
    (lambda: stats.wilson_interval(11, 10), "successes"),
    (lambda: stats.wilson_interval(1, 10, confidence=1.5), "confidence"),
    (lambda: stats.bootstrap_interval([1.0, np.nan]), "non-finite"),
    (lambda: stats.bootstrap_interval([1.0]), "at least 2"),
    (lambda: stats.paired_bootstrap([1.0, 2.0], [1.0, 2.0, 3.0]), "paired"),
    (lambda: stats.mcnemar([True, False], [True]), "one shape"),
    (lambda: stats.runs_for_difference(0.3, 0.3), "differ"),
])
def test_bad_input_is_named(call, match):
    with pytest.raises(ValueError, match=match):
        call()
