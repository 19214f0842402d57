"""Interval statistics for the study reports (:mod:`drivelab.commands.report`), without scipy.

- :func:`t_quantile` / :func:`mean_ci`: Student-t interval of a mean over training seeds,
  ``mean +- t_{1-a/2, n-1} * s / sqrt(n)`` with ``s`` the ddof-1 std; NaN below two values.
  The t quantile inverts the t CDF (a regularized incomplete beta, evaluated by its continued
  fraction, Numerical Recipes 6.4) by bisection, so any ``df > 0`` works; closed forms check
  it: df = 1 gives ``tan(pi (p - 1/2))``, df = 2 gives ``(2p - 1) / sqrt(2 p (1 - p))``
  (t_{0.975, 2} = 4.3027).
- :func:`wilson_interval`: Wilson score interval of a rate pooled over episodes (Wilson
  1927); unlike the normal (Wald) interval it stays in [0, 1] and is not empty at 0 or n
  successes (5 of 10: [0.2366, 0.7634]).
- :func:`paired_bootstrap`: CI of a mean paired difference with two levels of noise, the
  training seed and the evaluation episode: each resample draws training seeds with
  replacement, then, within every drawn seed, that seed's episode differences with
  replacement; the statistic is the mean over the drawn seeds of their resampled episode
  means (each training seed weighs the same), the interval the 2.5 / 97.5 percentiles of
  ``resamples`` such statistics. A fixed ``rng_seed`` makes it reproducible. It describes
  the difference; it does not decide it: with few training seeds the first stage has only
  that many values to draw from, so its interval is too narrow when the seeds disagree
  (``tests/test_stats.py`` measures its coverage against the t interval's).
- :func:`paired_t`: the paired Student-t test over per-seed mean differences, ``{mean,
  ci_low, ci_high, p, n}`` (two-sided ``p`` of ``t = mean / (s / sqrt(n))`` on ``n - 1``
  degrees of freedom); :func:`seed_verdict` turns it into the reports' verdict: ``"a > b"``
  or ``"a < b"`` where the t interval excludes 0 with at least :data:`MIN_SEEDS` paired
  seeds, else ``"undecided"``.
- :func:`t_test_from_interval`: the same t test recovered from a committed table's mean,
  interval and seeds (the claims ledger, :mod:`drivelab.commands.claims`, reads tables, not
  jobs); :func:`seeds_for_power`: the paired seeds a t test needs to find a given effect at
  a given spread (the ledger's cost of deciding a row).
- :func:`holm`: Holm-Bonferroni step-down adjusted p-values of a family of tests (Holm
  1979): the ``i``-th smallest of ``m`` becomes ``max_{j <= i} min(1, (m - j + 1) p_(j))``,
  so the adjusted values keep the order of the raw ones and never exceed 1.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from statistics import NormalDist
from typing import Any

import numpy as np

NAN = float("nan")

#: paired training seeds a verdict needs: fewer leave a difference "undecided"
MIN_SEEDS = 5
UNDECIDED = "undecided"


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    tiny, eps = 1e-300, 1e-15
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 1000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < eps:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """Regularized incomplete beta function ``I_x(a, b)`` for ``a, b > 0``, ``x`` in [0, 1]."""
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"betainc needs 0 <= x <= 1, got {x}")
    if x in (0.0, 1.0):
        return x
    front = math.exp(
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    )
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """CDF of Student's t distribution with ``df`` degrees of freedom."""
    if df <= 0:
        raise ValueError(f"t_cdf needs df > 0, got {df}")
    tail = 0.5 * betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t > 0 else tail


def t_quantile(p: float, df: float) -> float:
    """Quantile of Student's t: the ``t`` with ``t_cdf(t, df) = p`` (bisection, 1e-12)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"t_quantile needs 0 < p < 1, got {p}")
    if df <= 0 or math.isnan(df):
        raise ValueError(f"t_quantile needs df > 0, got {df}")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    if p == 0.5:
        return 0.0
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


def mean_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float, float, float]:
    """``(mean, std, ci_low, ci_high)`` of ``values``: the ddof-1 std and the Student-t
    interval of the mean; std and interval are NaN with fewer than two values, all four
    with none. NaN values are dropped."""
    x = np.asarray([v for v in values if v is not None], dtype=float)
    x = x[~np.isnan(x)]
    n = len(x)
    if n == 0:
        return NAN, NAN, NAN, NAN
    mean = float(x.mean())
    if n < 2:
        return mean, NAN, NAN, NAN
    std = float(x.std(ddof=1))
    half = t_quantile(0.5 + level / 2.0, n - 1) * std / math.sqrt(n)
    return mean, std, mean - half, mean + half


def wilson_interval(successes: float, n: float, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval ``(low, high)`` of a rate of ``successes`` in ``n`` trials
    (fractions in [0, 1]); NaN for ``n = 0``."""
    if n <= 0:
        return NAN, NAN
    if not 0 <= successes <= n:
        raise ValueError(f"wilson_interval needs 0 <= successes <= n, got {successes}, {n}")
    z = NormalDist().inv_cdf(0.5 + level / 2.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def paired_bootstrap(
    diffs: Mapping[Any, Sequence[float]],
    resamples: int = 10_000,
    rng_seed: int = 0,
    level: float = 0.95,
) -> dict[str, Any]:
    """Two-stage bootstrap CI of a mean paired difference (module docstring).

    Args:
        diffs: ``{training seed: [per-episode differences]}``; seeds without any are ignored.
        resamples: number of bootstrap resamples.
        rng_seed: seed of the generator (``numpy.random.default_rng``): same inputs, same
            interval.

    Returns:
        ``mean`` (mean over seeds of the per-seed mean differences), ``ci_low``,
        ``ci_high`` (percentile interval), ``seed_ci_low``, ``seed_ci_high`` (Student-t
        interval over the per-seed means; NaN with one seed), ``n_pairs``, ``n_seeds`` and
        ``significant`` (the bootstrap interval excludes 0; None without pairs).
    """
    groups = [
        np.asarray(v, dtype=float)
        for _, v in sorted(diffs.items(), key=lambda kv: str(kv[0]))
        if len(v)
    ]
    n_pairs = int(sum(len(g) for g in groups))
    out: dict[str, Any] = {
        "mean": NAN,
        "ci_low": NAN,
        "ci_high": NAN,
        "seed_ci_low": NAN,
        "seed_ci_high": NAN,
        "n_pairs": n_pairs,
        "n_seeds": len(groups),
        "significant": None,
    }
    if not groups:
        return out
    seed_means = [float(g.mean()) for g in groups]
    mean, _, out["seed_ci_low"], out["seed_ci_high"] = mean_ci(seed_means, level)
    out["mean"] = mean
    rng = np.random.default_rng(rng_seed)
    s = len(groups)
    picked = rng.integers(0, s, size=(resamples, s))  # stage 1: training seeds
    means = np.empty((resamples, s))
    for k, g in enumerate(groups):  # stage 2: episodes within every drawn copy of seed k
        where = picked == k
        draws = rng.integers(0, len(g), size=(int(where.sum()), len(g)))
        means[where] = g[draws].mean(axis=1)
    stats = means.mean(axis=1)
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(stats, [alpha, 1.0 - alpha])
    out["ci_low"], out["ci_high"] = float(lo), float(hi)
    out["significant"] = bool(lo > 0 or hi < 0)
    return out


def t_test_from_interval(
    mean: float, ci_low: float, ci_high: float, n: int, level: float = 0.95
) -> dict[str, float]:
    """A Student-t interval's own test, recovered from what a table keeps: the mean over
    ``n`` per-seed values and its ``level`` interval give ``se = (hi - lo) / (2 t)``,
    ``sd = se sqrt(n)`` and the two-sided ``p`` of ``mean / se`` on ``n - 1`` degrees of
    freedom (NaN below two seeds or without an interval)."""
    out = {"se": NAN, "sd": NAN, "p": NAN}
    if n < 2 or any(math.isnan(float(v)) for v in (mean, ci_low, ci_high)):
        return out
    se = (ci_high - ci_low) / (2.0 * t_quantile(0.5 + level / 2.0, n - 1))
    if se <= 0:
        return {"se": 0.0, "sd": 0.0, "p": 0.0 if mean != 0 else 1.0}
    tail = 1.0 - t_cdf(abs(mean) / se, n - 1)
    return {"se": se, "sd": se * math.sqrt(n), "p": min(1.0, 2.0 * tail)}


def seeds_for_power(
    effect: float,
    sd: float,
    alpha: float = 0.05,
    power: float = 0.8,
    min_n: int = 5,
    max_n: int = 10_000,
) -> int | None:
    """The fewest paired seeds ``n >= min_n`` whose two-sided t test at ``alpha`` finds a
    mean difference ``effect`` with probability ``power``, when per-seed differences spread
    with ``sd``: the first ``n`` with ``|effect| sqrt(n) / sd >= t_{1-alpha/2, n-1} +
    t_{power, n-1}`` (the usual bound with t quantiles; at 80% power and 0.05 it gives the
    noncentral-t answer for effects of 1 and 0.5 sd, 10 and 34 seeds). None when ``effect``
    is 0 or ``max_n`` does not suffice."""
    if effect == 0 or math.isnan(effect) or math.isnan(sd):
        return None
    if sd <= 0:
        return min_n
    # t quantiles exceed the normal ones, so the normal answer is a lower bound to start at
    z = NormalDist().inv_cdf(1.0 - alpha / 2.0) + NormalDist().inv_cdf(power)
    start = max(2, min_n, int((z * sd / abs(effect)) ** 2))
    if start > max_n:
        return None
    for n in range(start, max_n + 1):
        need = t_quantile(1.0 - alpha / 2.0, n - 1) + t_quantile(power, n - 1)
        if abs(effect) * math.sqrt(n) / sd >= need:
            return n
    return None


def paired_t(seed_diffs: Sequence[float], level: float = 0.95) -> dict[str, Any]:
    """Paired Student-t test of per-seed mean differences (``a - b`` per training seed).

    Returns ``mean``, ``ci_low``, ``ci_high`` (the Student-t ``level`` interval of the mean,
    :func:`mean_ci`), ``p`` (two-sided, of ``mean = 0``) and ``n`` (the seeds; NaN and None
    values dropped). Interval and ``p`` are NaN below two seeds; with no spread at all the
    interval is the mean itself and ``p`` is 0 (1 where the mean is 0 too).
    """
    x = [float(v) for v in seed_diffs if v is not None and not math.isnan(float(v))]
    n = len(x)
    mean, std, lo, hi = mean_ci(x, level)
    p = NAN
    if n >= 2:
        if std == 0.0:
            p = 1.0 if mean == 0.0 else 0.0
        else:
            t = mean / (std / math.sqrt(n))
            p = min(1.0, 2.0 * t_cdf(-abs(t), n - 1))
    return {"mean": mean, "ci_low": lo, "ci_high": hi, "p": p, "n": n}


def seed_verdict(test: Mapping[str, Any], min_seeds: int = MIN_SEEDS) -> str:
    """``"a > b"`` / ``"a < b"`` where the seed-level t interval of :func:`paired_t`
    (``ci_low``, ``ci_high``, ``n``) excludes 0 with at least ``min_seeds`` seeds, else
    ``"undecided"``."""
    n, lo, hi = test.get("n") or 0, test.get("ci_low"), test.get("ci_high")
    if n < min_seeds or lo is None or hi is None or math.isnan(lo) or math.isnan(hi):
        return UNDECIDED
    if lo > 0:
        return "a > b"
    if hi < 0:
        return "a < b"
    return UNDECIDED


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values, in the input's order (module docstring). NaN
    entries stay NaN and do not count in the family size."""
    known = sorted(
        (float(p), i) for i, p in enumerate(pvalues) if p is not None and not math.isnan(p)
    )
    out = [NAN] * len(pvalues)
    m, running = len(known), 0.0
    for rank, (p, i) in enumerate(known):
        running = max(running, min(1.0, (m - rank) * p))
        out[i] = running
    return out
