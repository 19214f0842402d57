"""Paired differences of a report and their verdicts (:mod:`drivelab.stats`).

A DS difference pairs two row's jobs on every (training seed, evaluation episode) both have
(:func:`paired_ds`); a ``metrics:`` column's difference pairs them by training seed
(:func:`paired_metric`). Either way the verdict is the seed level's: the paired Student-t
interval over the per-seed mean differences (:func:`drivelab.stats.paired_t`) decides, with
at least :data:`drivelab.stats.MIN_SEEDS` seeds (:func:`drivelab.stats.seed_verdict`); the
two-stage bootstrap of the DS difference is kept beside it as a description.
"""

from __future__ import annotations

import math
from typing import Any

from drivelab import stats
from drivelab.commands.reporting.jobs import label_of, select, value
from drivelab.errors import DrivelabError

BOOTSTRAP = {"resamples": 10_000, "seed": 0}

#: a paired DS record's keys, ``ds_diff_<key>`` in the tables (in this order)
PAIRED = (
    "mean",
    "ci_low",
    "ci_high",
    "seed_ci_low",
    "seed_ci_high",
    "n_pairs",
    "n_seeds",
    "significant",
    "seed_p",
    "verdict",
)


def episode_ds(runs: list[dict[str, Any]]) -> dict[str, dict[tuple[str, str], float]]:
    """``{training seed: {(scenario, eval seed): DS}}`` of the runs that carry episodes."""
    out: dict[str, dict[tuple[str, str], float]] = {}
    for r in runs:
        episodes = r.get("episodes")
        if isinstance(episodes, list) and episodes:
            out.setdefault(
                str(r.get("seed")),
                {(str(e["scenario"]), str(e["seed"])): float(e["driving_score"]) for e in episodes},
            )
    return out


def episode_diffs(
    reference: list[dict[str, Any]], other: list[dict[str, Any]]
) -> dict[str, list[float]]:
    """``{training seed: [DS_reference - DS_other per evaluation episode both drove]}``, over
    the training seeds both sides have (what every paired DS statistic is computed from)."""
    a, b = episode_ds(reference), episode_ds(other)
    return {
        seed: [a[seed][k] - b[seed][k] for k in sorted(set(a[seed]) & set(b[seed]))]
        for seed in sorted(set(a) & set(b))
    }


def decide(test: dict[str, Any]) -> dict[str, Any]:
    """``significant`` (True / False; None without a seed), ``seed_p`` and ``verdict`` of a
    :func:`drivelab.stats.paired_t` result."""
    verdict = stats.seed_verdict(test)
    return {
        "significant": None if not test["n"] else verdict != stats.UNDECIDED,
        "seed_p": test["p"],
        "verdict": verdict,
    }


def paired_ds(
    reference: list[dict[str, Any]],
    other: list[dict[str, Any]],
    bootstrap: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """DS of ``reference`` minus DS of ``other`` on every (training seed, evaluation episode)
    both have: :func:`drivelab.stats.paired_bootstrap` over them (``mean``, ``ci_low``,
    ``ci_high``: the description), then the seed-level test of the per-seed mean
    differences (``seed_ci_low``, ``seed_ci_high``, ``seed_p``) and its ``verdict``;
    ``significant`` is the verdict's (module docstring), not the bootstrap's."""
    opts = {**BOOTSTRAP, **(bootstrap or {})}
    diffs = episode_diffs(reference, other)
    out = stats.paired_bootstrap(diffs, int(opts["resamples"]), int(opts["seed"]))
    per_seed = [sum(d) / len(d) for _, d in sorted(diffs.items()) if d]
    return {**out, **decide(stats.paired_t(per_seed))}


def paired_columns(res: dict[str, Any] | None, prefix: str = "ds_diff") -> dict[str, Any]:
    """A paired DS record as table columns; blank (the reference row) for None."""
    if res is None:
        blank = {"significant": None, "verdict": None}
        return {f"{prefix}_{k}": blank.get(k, float("nan")) for k in PAIRED}
    return {f"{prefix}_{k}": res[k] for k in PAIRED}


def paired_metric(a: list[dict], b: list[dict], metric: dict) -> dict[str, Any]:
    """A ``metrics:`` column's ``a - b`` paired by training seed (these are one number per
    job): the mean of the per-seed differences, its Student-t 95% interval, the two-sided
    p, the seeds, and the seed-level verdict (``<column>_diff_*``)."""
    by_seed = {str(r.get("seed")): value(r, metric) for r in b}
    scale = float(metric.get("scale", 1.0))
    diffs = [
        scale * (va - by_seed[str(r.get("seed"))])
        for r in a
        if (va := value(r, metric)) is not None and by_seed.get(str(r.get("seed"))) is not None
    ]
    test = stats.paired_t(diffs)
    verdict = decide(test)
    col = metric["column"]
    return {
        f"{col}_diff_mean": test["mean"],
        f"{col}_diff_ci_low": test["ci_low"],
        f"{col}_diff_ci_high": test["ci_high"],
        f"{col}_diff_n_seeds": test["n"],
        f"{col}_diff_significant": verdict["significant"],
        f"{col}_diff_seed_p": verdict["seed_p"],
        f"{col}_diff_verdict": verdict["verdict"],
    }


def contrast_metrics(spec: dict) -> list[dict[str, Any]]:
    """The ``metrics:`` entries a table's contrasts pair: those ``contrast_metrics:`` names
    (columns), else all of them."""
    metrics = list(spec.get("metrics", ()))
    names = spec.get("contrast_metrics")
    if names is None:
        return metrics
    by_column = {m["column"]: m for m in metrics}
    unknown = [n for n in names if n not in by_column]
    if unknown:
        raise DrivelabError(
            f"report contrast_metrics {unknown} are not columns of the table's `metrics:` "
            f"({sorted(by_column)})."
        )
    return [by_column[n] for n in names]


def contrasts(results: list[dict], spec: dict) -> list[dict[str, Any]]:
    """``spec['contrasts']``: ``DS_a - DS_b`` of two selections, paired as the reference
    column (:func:`paired_ds`), and each of :func:`contrast_metrics` paired by seed
    (:func:`paired_metric`); one record per contrast, in order."""
    out = []
    for i, c in enumerate(spec.get("contrasts") or ()):
        if not isinstance(c, dict) or not {"a", "b"} <= set(c):
            raise DrivelabError(
                f"report contrast {i} needs `a` and `b` (row selections, e.g. "
                f"{{experiment: tex_table4/ktp_single}}), got {c!r}."
            )
        a, b = select(results, c["a"]), select(results, c["b"])
        label = str(c.get("label") or f"{label_of(c['a'], spec)} − {label_of(c['b'], spec)}")
        record = {"contrast": label, "n_seeds_a": len(a), "n_seeds_b": len(b)}
        if spec.get("closed_loop", True):
            record.update(paired_columns(paired_ds(a, b, spec.get("bootstrap"))))
        for m in contrast_metrics(spec):
            record.update(paired_metric(a, b, m))
        new = [k for k in record if k.endswith(("_seed_p", "_verdict"))]  # appended last
        out.append(
            {**{k: v for k, v in record.items() if k not in new}, **{k: record[k] for k in new}}
        )
    return out


def is_missing(v: Any) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))
