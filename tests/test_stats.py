"""drivelab.stats: t and Wilson intervals against hand-computed values, the paired bootstrap."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivelab.stats import (
    MIN_SEEDS,
    betainc,
    holm,
    mean_ci,
    paired_bootstrap,
    paired_t,
    seed_verdict,
    t_cdf,
    t_quantile,
    wilson_interval,
)


def test_t_quantile_matches_closed_forms_and_table_values():
    for p in (0.6, 0.9, 0.975, 0.995):
        # df = 1 (Cauchy): tan(pi (p - 1/2)); df = 2: (2p - 1) / sqrt(2 p (1 - p))
        assert t_quantile(p, 1) == pytest.approx(math.tan(math.pi * (p - 0.5)), rel=1e-9)
        assert t_quantile(p, 2) == pytest.approx((2 * p - 1) / math.sqrt(2 * p * (1 - p)), rel=1e-9)
    assert t_quantile(0.975, 2) == pytest.approx(4.3027, abs=5e-5)
    # printed t tables (two-sided 95%)
    for df, ref in (
        (3, 3.1824),
        (4, 2.7764),
        (5, 2.5706),
        (10, 2.2281),
        (29, 2.0452),
        (30, 2.0423),
        (100, 1.9840),
    ):
        assert t_quantile(0.975, df) == pytest.approx(ref, abs=5e-5), df
    assert t_quantile(0.975, 1e7) == pytest.approx(1.959964, abs=1e-5)  # -> the normal
    assert t_quantile(0.025, 5) == pytest.approx(-t_quantile(0.975, 5))
    assert t_quantile(0.5, 3) == 0.0
    assert t_cdf(t_quantile(0.9, 7.5), 7.5) == pytest.approx(0.9, abs=1e-10)  # any df > 0
    with pytest.raises(ValueError):
        t_quantile(1.0, 3)
    with pytest.raises(ValueError):
        t_quantile(0.975, 0)


def test_incomplete_beta_identities():
    for x in (0.01, 0.3, 0.5, 0.9):
        assert betainc(1.0, 1.0, x) == pytest.approx(x)
        assert betainc(3.0, 1.0, x) == pytest.approx(x**3)
        assert betainc(2.5, 0.5, x) == pytest.approx(1 - betainc(0.5, 2.5, 1 - x))
    assert betainc(2.0, 3.0, 0.0) == 0.0 and betainc(2.0, 3.0, 1.0) == 1.0


def test_mean_ci_is_the_student_t_interval_and_nan_below_two_values():
    mean, std, lo, hi = mean_ci([60.0, 70.0])
    half = 12.7062047 * 7.0710678 / math.sqrt(2)  # t_{0.975,1} * s / sqrt(n)
    assert (mean, std) == pytest.approx((65.0, 7.0710678))
    assert (lo, hi) == pytest.approx((65.0 - half, 65.0 + half), abs=1e-4)
    mean, std, lo, hi = mean_ci([1.0, 2.0, 3.0])
    assert (lo, hi) == pytest.approx((2 - 4.302653 / math.sqrt(3), 2 + 4.302653 / math.sqrt(3)))
    one = mean_ci([55.5])
    assert one[0] == 55.5 and all(math.isnan(v) for v in one[1:])
    assert all(math.isnan(v) for v in mean_ci([]))


def test_wilson_interval_known_values():
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(15, 30) == pytest.approx((0.3315, 0.6685), abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)  # not empty at 0 successes
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(1 - 0.2775, abs=1e-4)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(ValueError):
        wilson_interval(11, 10)


def _diffs(
    true: float, seed_offsets: list[float], noise: float, episodes: int = 30, rng_seed: int = 1
) -> dict[int, np.ndarray]:
    """Per-seed differences whose sample mean is exactly ``true``: symmetric episode noise
    (each draw and its negation) around ``true + offset``, offsets summing to 0."""
    assert abs(sum(seed_offsets)) < 1e-12
    rng = np.random.default_rng(rng_seed)
    out = {}
    for k, off in enumerate(seed_offsets):
        e = rng.normal(0.0, noise, episodes // 2)
        out[k] = true + off + np.concatenate([e, -e])
    return out


def test_paired_bootstrap_is_reproducible():
    d = _diffs(2.0, [-1.0, 0.0, 1.0], 4.0)
    a, b = paired_bootstrap(d, 2000, rng_seed=7), paired_bootstrap(d, 2000, rng_seed=7)
    assert a == b
    c = paired_bootstrap(d, 2000, rng_seed=8)
    assert c["mean"] == a["mean"] and c["ci_low"] != a["ci_low"]
    # the seeds' order in the mapping does not matter
    assert paired_bootstrap(dict(reversed(list(d.items()))), 2000, rng_seed=7) == a


def test_paired_bootstrap_covers_the_true_difference_and_tells_clear_from_none():
    clear = paired_bootstrap(_diffs(4.0, [-1.0, 0.0, 1.0], 3.0))
    assert clear["mean"] == pytest.approx(4.0)
    assert clear["ci_low"] < 4.0 < clear["ci_high"]
    assert clear["ci_low"] > 0 and clear["significant"] is True
    assert clear["n_pairs"] == 90 and clear["n_seeds"] == 3
    assert clear["seed_ci_low"] < 4.0 < clear["seed_ci_high"]
    none = paired_bootstrap(_diffs(0.0, [-1.0, 0.0, 1.0], 3.0))
    assert none["ci_low"] < 0 < none["ci_high"] and none["significant"] is False
    negative = paired_bootstrap(_diffs(-4.0, [-1.0, 0.0, 1.0], 3.0))
    assert negative["ci_high"] < 0 and negative["significant"] is True


def test_paired_bootstrap_resamples_training_seeds_too():
    # no episode noise at all, but the seeds disagree: an episode-only bootstrap would call
    # +2 certain; resampling the seeds keeps their spread in the interval
    spread = paired_bootstrap(
        {k: np.full(20, 2.0 + off) for k, off in enumerate([-10.0, 0.0, 10.0])}
    )
    assert spread["mean"] == pytest.approx(2.0)
    assert spread["ci_low"] < -5 and spread["ci_high"] > 9 and spread["significant"] is False
    assert spread["ci_low"] >= -8.0 - 1e-9 and spread["ci_high"] <= 12.0 + 1e-9
    # one seed: only the episodes vary; no interval over seeds
    one = paired_bootstrap({0: np.array([1.0, 2.0, 3.0, 4.0])})
    assert one["n_seeds"] == 1 and math.isnan(one["seed_ci_low"])
    rng = np.random.default_rng(0)  # the same two stages by hand: seeds, then episodes
    rng.integers(0, 1, size=(10_000, 1))
    means = np.array([1.0, 2.0, 3.0, 4.0])[rng.integers(0, 4, size=(10_000, 4))].mean(axis=1)
    expected = tuple(np.quantile(means, [0.025, 0.975]))
    assert (one["ci_low"], one["ci_high"]) == pytest.approx(expected)
    empty = paired_bootstrap({0: [], 1: []})
    assert empty["n_pairs"] == 0 and math.isnan(empty["mean"]) and empty["significant"] is None


def test_paired_t_is_the_one_sample_t_test_of_the_seed_differences():
    from scipy import stats as sps  # a dependency of the dev tools; the reference values

    d = [9.0, 10.0, 11.0]
    res = paired_t(d)
    t = 10.0 / (1.0 / math.sqrt(3))
    assert res["n"] == 3 and res["mean"] == pytest.approx(10.0)
    assert res["p"] == pytest.approx(1 - t / math.sqrt(2 + t * t), rel=1e-8)  # df = 2 closed form
    half = 4.302653 / math.sqrt(3)
    assert (res["ci_low"], res["ci_high"]) == pytest.approx((10 - half, 10 + half), abs=1e-5)
    rng = np.random.default_rng(3)
    for n in (2, 5, 9):
        x = list(rng.normal(0.4, 1.0, n))
        ref = sps.ttest_1samp(x, 0.0)
        got = paired_t(x)
        assert got["p"] == pytest.approx(ref.pvalue, rel=1e-7)
        lo, hi = ref.confidence_interval(0.95)
        assert (got["ci_low"], got["ci_high"]) == pytest.approx((lo, hi), rel=1e-7)
    one = paired_t([3.0])
    assert one["n"] == 1 and one["mean"] == 3.0 and math.isnan(one["p"])
    assert math.isnan(one["ci_low"])
    assert paired_t([2.0, 2.0, 2.0])["p"] == 0.0 and paired_t([0.0, 0.0])["p"] == 1.0
    assert paired_t([1.0, float("nan"), None, 3.0])["n"] == 2  # NaN / None dropped
    assert math.isnan(paired_t([])["mean"])


def test_seed_verdict_needs_min_seeds_and_an_interval_off_zero():
    assert MIN_SEEDS == 5
    clear = [4.0, 4.5, 5.0, 5.5]
    assert seed_verdict(paired_t(clear)) == "undecided"  # 4 seeds: too few
    assert seed_verdict(paired_t([*clear, 4.2])) == "a > b"
    assert seed_verdict(paired_t([-v for v in [*clear, 4.2]])) == "a < b"
    assert seed_verdict(paired_t([-1.0, 1.0, -2.0, 2.0, 0.5])) == "undecided"  # includes 0
    assert seed_verdict(paired_t(clear), min_seeds=4) == "a > b"
    assert seed_verdict({"n": 0, "ci_low": float("nan"), "ci_high": float("nan")}) == "undecided"


def test_holm_step_down_is_monotone_and_capped():
    got = holm([0.01, 0.04, 0.03, 0.005])
    # sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1: 0.02, 0.03, 0.06, 0.04 -> running max
    assert got == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, 0.6]) == [1.0, 1.0]
    assert holm([0.2]) == [0.2] and holm([]) == []
    mixed = holm([0.01, float("nan"), 0.02])  # NaN: not a test of the family
    assert mixed[0] == pytest.approx(0.02) and math.isnan(mixed[1]) and mixed[2] == 0.02
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 0.2, 12)
    adj = np.array(holm(list(p)))
    order = np.argsort(p)
    assert (np.diff(adj[order]) >= 0).all() and (adj >= p).all() and (adj <= 1).all()


def _coverage(n_seeds: int, studies: int = 300, resamples: int = 500) -> tuple[float, float]:
    """How often the two-stage bootstrap CI and the seed-level t CI cover the true mean
    difference, over ``studies`` simulated studies: per training seed an effect drawn
    from N(2, 4^2) (the seed spread dominates), 20 episodes around it with N(0, 2^2)."""
    true, seed_sd, episode_sd, episodes = 2.0, 4.0, 2.0, 20
    rng = np.random.default_rng(0)
    boot = t = 0
    for i in range(studies):
        effect = true + rng.normal(0.0, seed_sd, n_seeds)
        diffs = {k: effect[k] + rng.normal(0.0, episode_sd, episodes) for k in range(n_seeds)}
        b = paired_bootstrap(diffs, resamples, rng_seed=i)
        s = paired_t([float(d.mean()) for d in diffs.values()])
        boot += b["ci_low"] <= true <= b["ci_high"]
        t += s["ci_low"] <= true <= s["ci_high"]
    return boot / studies, t / studies


def test_coverage_the_t_interval_holds_95_the_bootstrap_does_not_with_3_seeds():
    """Measured (this test, 300 studies, 500 resamples): 3 seeds: bootstrap 0.69, t 0.95;
    5 seeds: bootstrap 0.85, t 0.95. With 3 seeds the first stage of the bootstrap has
    three values to draw from, so its interval is too narrow; the t interval is exact for
    normal seed effects, so it decides (drivelab.stats.seed_verdict)."""
    tolerance = 3 * math.sqrt(0.95 * 0.05 / 300)  # 3 binomial standard errors: 0.038
    boot3, t3 = _coverage(3)
    boot5, t5 = _coverage(5)
    assert abs(t3 - 0.95) <= tolerance and abs(t5 - 0.95) <= tolerance
    assert boot3 < 0.95 - 2 * tolerance  # clearly below: 0.69 measured
    assert boot3 < t3 - 0.15 and boot5 < t5
