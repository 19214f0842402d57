"""``python -m drivelab.report sweeps/<study>.yaml [--scale small]``: a study's tables and figures.

The report step only reads: every job of a sweep wrote its own ``result.json``
(:mod:`drivelab.commands.pipeline`); this collects them (and the reference rows under
``<sweep dir>/references/<agent>/eval.json``), and writes what the study's ``report:`` section
asks for into its ``out`` folder. Failed or unfinished jobs are skipped with a visible note,
and running it again rewrites the same files, so it can follow a study while it runs.

``report.tables`` entries (one CSV + Markdown each):

- ``kind: ablation`` -- one row per entry of ``rows`` in that order, mean +- std over seeds
  of DS, SR and Multi-Ability (TEX-Drive Table 4), the paper's numbers beside them, and of
  any ``metrics: [{column, path, scale}]`` read from result.json (e.g. ``val.val/ade``;
  ``file: probe.json`` reads that JSON of the job's folder instead);
- ``kind: abilities`` -- success per ability and their mean (Table 2);
- ``kind: specialization`` -- routing entropy, temporal persistence, utilisation entropy
  (Table 3): the numbers of the ``drivelab.metrics`` plugin ``metric`` (default
  ``specialization``, plugin drivelab-tex) that each job's result.json holds by its name;
- ``kind: curve`` -- one row per value of ``param`` (a swept override), a CSV and a PNG
  with one curve per entry of ``curves`` (TEX-Drive Fig. 3).

``report.routing_figures`` draws Fig. 4 (:mod:`drivelab.eval.figures`). Any table: ``digits``
(decimals of the Markdown cells). Ablation tables: ``closed_loop: false`` for open-loop jobs
(only the ``metrics`` columns, no paired DS), and a row's ``variant: <name>`` selects that
inference variant of its jobs (``result.json`` ``variants``, ``eval.variants``).

Statistics (:mod:`drivelab.stats`), appended after those columns so that nothing reading the
old ones changes: every mean over training seeds ``<m>_mean`` (``<ability>``, ``mean`` in
Table 2) has its ddof-1 std ``<m>_std`` and a Student-t 95% interval over the seeds
``<m>_ci_low``, ``<m>_ci_high`` (NaN with one seed). A rate pooled over episodes (SR; each
ability's success in Table 2) also gets the Wilson 95% interval over all episodes of all
seeds, ``<m>_wilson_low``, ``<m>_wilson_high`` (percent, like the means; ``n_episodes``
counts them). Ablation and curve tables with a ``reference:`` (a row's selection, e.g.
``{experiment: tex_table4/ktp_emoe}``; for a curve ``{value: 3}``) compare the reference
with every other row on the same training seeds and evaluation episodes (``episodes`` of
``result.json``; for an older job, its ``eval.json``): per pair ``d = DS_ref - DS_row``,
``ds_diff_mean`` (mean over seeds of the per-seed mean d), ``ds_diff_ci_low/high`` (a
two-stage bootstrap: training seeds resampled with replacement, then episodes within each
drawn seed; ``bootstrap: {resamples: 10000, seed: 0}`` by default, so the report is
reproducible), ``ds_diff_seed_ci_low/high`` (Student-t over the per-seed mean differences),
``ds_diff_n_pairs``, ``ds_diff_n_seeds`` and ``ds_diff_significant`` (the bootstrap interval
excludes 0); blank on the reference row. The Markdown shows ``mean ± std [CI]`` cells and,
under the table, one line per significant difference and the list of the ones that are not.
An ablation table's ``contrasts:`` (a list of ``{label, a: <selection>, b: <selection>}``)
adds the same paired comparison between two other rows, ``DS_a - DS_b`` (one component
against another with the rest fixed, e.g. KTP against TP), under the table and in
``<file>_contrasts.csv``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd
from omegaconf import OmegaConf

from drivelab import registry, stats
from drivelab.config import read_yaml
from drivelab.errors import DrivelabError
from drivelab.eval.metrics import episode_driving_score, episode_outcome
from drivelab.sim.base import ABILITIES

METRICS = {"ds": "driving_score", "sr": "success_rate", "ma": "multi_ability"}
PERCENT = {"sr", "ma"}  # rates are fractions in result.json; the paper prints percent
BOOTSTRAP = {"resamples": 10_000, "seed": 0}
HEADERS = {
    "ds": "DS",
    "sr": "SR %",
    "ma": "MA %",
    "mean": "mean %",
    "fde": "FDE m",
    "tr": "TR score",
}


def episode_records(summaries: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The compact per-episode list of ``result.json``: ``scenario``, ``seed`` (evaluation
    seed), ``driving_score`` (:func:`drivelab.eval.metrics.episode_driving_score`),
    ``success``, ``route_completion`` (clipped to [0, 1]) and ``crashed`` (the episode's
    outcome is a crash, :func:`drivelab.eval.metrics.episode_outcome`: its mean is
    ``crash_rate``), from the evaluator's episode summaries."""
    out = []
    for s in summaries:
        seed = s.get("seed")
        out.append(
            {
                "scenario": str(s["scenario"]),
                "seed": int(seed) if seed is not None else None,
                "driving_score": round(episode_driving_score(s), 4),
                "success": bool(s["success"]),
                "route_completion": round(min(1.0, max(0.0, float(s["route_completion"]))), 4),
                "crashed": episode_outcome(s) == "crash",
            }
        )
    return out


def _episodes_from_eval(job: Path) -> list[dict[str, Any]] | None:
    """Per-episode records rebuilt from a job's ``eval.json`` (jobs that wrote their
    ``result.json`` before it carried ``episodes``); None when there is none."""
    try:
        summaries = json.loads((job / "eval.json").read_text()).get("episodes")
        return episode_records(summaries) if isinstance(summaries, list) else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _job_dirs(runs: Path) -> list[Path]:
    """The sweep's job folders under ``runs``: each folder with a ``status.json`` or with
    Hydra's ``.hydra/`` (a job stopped before it wrote its status), except the reference rows
    and the training stages inside a job."""
    found = {p.parent for p in runs.rglob("status.json")}
    found |= {p.parent.parent for p in runs.rglob("overrides.yaml") if p.parent.name == ".hydra"}
    found.discard(runs)
    return sorted(
        job
        for job in found
        if "references" not in job.relative_to(runs).parts
        and not any(parent in found for parent in job.parents)
    )


def _failure(job: Path) -> str | None:
    """Why ``job`` counts as failing (its status.json says failed, or it has no result.json),
    None when it has a result."""
    status = job / "status.json"
    try:
        state = json.loads(status.read_text()) if status.is_file() else None
    except json.JSONDecodeError:
        state = {"status": "unreadable status.json"}
    has_result = (job / "result.json").is_file()
    if state is not None and state.get("status") == "failed":
        why = state.get("error") or "no error recorded"
        return f"failed ({why}{'; its result.json is from an earlier run' if has_result else ''})"
    if has_result:
        return None
    if state is None:
        return "no result.json (no status.json: it stopped before training started)"
    why = {
        "running": "running, or killed while it ran",
        "succeeded": "trained: evaluating, or stopped while it evaluated",
    }
    return f"no result.json ({why.get(state.get('status'), state.get('status', '?'))})"


def load_results(runs: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """All ``result.json`` under ``runs``, and one note per job folder still failing: its
    ``status.json`` says failed, or it has no ``result.json`` (running, killed, or stopped
    before it wrote a status)."""
    results, notes = [], []
    for job in _job_dirs(runs):
        failure = _failure(job)
        if failure is not None:
            notes.append(f"{job}: {failure}; skipped")
            continue
        try:
            loaded = {**json.loads((job / "result.json").read_text()), "_dir": str(job)}
        except json.JSONDecodeError as exc:
            notes.append(f"{job}: unreadable result.json ({exc}); skipped")
            continue
        if not isinstance(loaded.get("episodes"), list):
            episodes = _episodes_from_eval(job)
            if episodes is not None:
                loaded["episodes"] = episodes
        results.append(loaded)
    return results, notes


def _matches(result: dict[str, Any], select: dict[str, Any]) -> bool:
    for key, want in select.items():
        have = (
            result.get(key)
            if key in ("experiment", "temporal", "planner")
            else result.get("overrides", {}).get(key)
        )
        if str(have) != str(want):
            return False
    return True


def _metric_values(rows: list[dict[str, Any]], short: str) -> list[float]:
    scale = 100.0 if short in PERCENT else 1.0
    return [scale * float(r["overall"][METRICS[short]]) for r in rows]


def _summary(
    values: Sequence[float], mean_key: str, base: str, row: dict[str, Any], extra: dict[str, Any]
) -> None:
    """``row[mean_key]``, ``row[<base>_std]`` (as before) and the t interval into ``extra``."""
    mean, std, lo, hi = stats.mean_ci(values)
    row[mean_key], row[f"{base}_std"] = mean, std
    extra[f"{base}_ci_low"], extra[f"{base}_ci_high"] = lo, hi


def _wilson(
    counts: Sequence[tuple[float, int] | None], base: str, extra: dict[str, Any]
) -> int | None:
    """Wilson interval (percent) of ``(rate, episodes)`` pooled over the runs into
    ``extra``; NaN when a run does not say how many episodes it drove. Returns the total."""
    known = [c for c in counts if c is not None]
    if not known or len(known) < len(counts):
        extra[f"{base}_wilson_low"] = extra[f"{base}_wilson_high"] = float("nan")
        return None
    wins = sum(round(rate * n) for rate, n in known)
    total = sum(n for _, n in known)
    lo, hi = stats.wilson_interval(wins, total)
    extra[f"{base}_wilson_low"], extra[f"{base}_wilson_high"] = 100 * lo, 100 * hi
    return int(total)


def _count(table: dict[str, Any] | None) -> tuple[float, int] | None:
    """``(success_rate, episodes)`` of an overall / per-ability table, None if either lacks."""
    if not table or table.get("success_rate") is None or table.get("episodes") is None:
        return None
    return float(table["success_rate"]), int(table["episodes"])


def _lookup(result: dict[str, Any], path: str) -> float | None:
    """A number in ``result.json`` by dotted path; keys may hold dots themselves
    (``val.val/ade``: the ``val`` table's ``val/ade``): the longest matching key wins."""
    node: Any = result
    rest = path
    while rest:
        if not isinstance(node, dict):
            return None
        key = next(
            (
                k
                for k in sorted(node, key=len, reverse=True)
                if rest == k or rest.startswith(f"{k}.")
            ),
            None,
        )
        if key is None:
            return None
        node, rest = node[key], rest[len(key) + 1 :]
    return float(node) if isinstance(node, (int, float)) else None


def _value(result: dict[str, Any], metric: dict[str, Any]) -> float | None:
    """A ``metrics:`` entry's number for one job: ``path`` in its result.json, or in another
    JSON file of the job's folder when the entry names one (``file: probe.json``, written
    by a step after the job, e.g. BYOL-Drive's linear probe); None where it is missing."""
    name = metric.get("file")
    if not name:
        return _lookup(result, metric["path"])
    path = Path(result.get("_dir", ".")) / str(name)
    try:
        side = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return _lookup(side, metric["path"]) if isinstance(side, dict) else None


def _metrics(
    runs: list[dict[str, Any]],
    row: dict[str, Any],
    extra: dict[str, Any],
    more: Sequence[dict[str, Any]] = (),
    closed_loop: bool = True,
) -> None:
    """DS, SR, MA mean and std into ``row``; their t intervals and SR's Wilson into ``extra``;
    then each of ``more`` (``{column, path[, scale, file]}``: a number of result.json, e.g.
    the validation ADE ``val.val/ade``, or of the job folder's ``file``) the same way.
    ``closed_loop=False`` (a table of open-loop jobs, ``closed_loop: false``): only
    ``more``."""
    if closed_loop:
        for short in METRICS:
            _summary(_metric_values(runs, short), f"{short}_mean", short, row, extra)
        extra["n_episodes"] = _wilson([_count(r.get("overall")) for r in runs], "sr", extra)
    for m in more:
        values = [_value(r, m) for r in runs]
        scale = float(m.get("scale", 1.0))
        _summary(
            [scale * v for v in values if v is not None],
            f"{m['column']}_mean",
            m["column"],
            row,
            extra,
        )


def _selection(entry: dict) -> dict[str, str]:
    select = {k: str(v) for k, v in entry.get("select", {}).items()}
    if "experiment" in entry and "experiment" not in select:
        select["experiment"] = str(entry["experiment"])
    return select


def _select(results: list[dict], entry: dict) -> list[dict]:
    """The results ``entry`` selects; with ``variant: <name>`` each one's evaluation of that
    inference variant (``result.json`` ``variants.<name>``, the pipeline's ``eval.variants``: the
    same checkpoint with other planner arguments) in place of its own."""
    select = _selection(entry)
    picked = [r for r in results if _matches(r, select)]
    variant = entry.get("variant")
    if variant is None:
        return picked
    return [
        {**r, **r["variants"][str(variant)], "variant": str(variant)}
        for r in picked
        if str(variant) in (r.get("variants") or {})
    ]


def _key(entry: dict) -> tuple[dict[str, str], Any]:
    """What identifies a row: its selection and its inference variant."""
    return _selection(entry), entry.get("variant")


def _episode_ds(runs: list[dict[str, Any]]) -> dict[str, dict[tuple[str, str], float]]:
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


def paired_ds(
    reference: list[dict[str, Any]],
    other: list[dict[str, Any]],
    bootstrap: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """DS of ``reference`` minus DS of ``other`` on every (training seed, evaluation episode)
    both have, :func:`drivelab.stats.paired_bootstrap` over them."""
    opts = {**BOOTSTRAP, **(bootstrap or {})}
    a, b = _episode_ds(reference), _episode_ds(other)
    diffs = {}
    for seed in sorted(set(a) & set(b)):
        keys = sorted(set(a[seed]) & set(b[seed]))
        diffs[seed] = [a[seed][k] - b[seed][k] for k in keys]
    return stats.paired_bootstrap(diffs, int(opts["resamples"]), int(opts["seed"]))


PAIRED = (
    "mean",
    "ci_low",
    "ci_high",
    "seed_ci_low",
    "seed_ci_high",
    "n_pairs",
    "n_seeds",
    "significant",
)


def _paired_columns(res: dict[str, Any] | None) -> dict[str, Any]:
    if res is None:  # the reference row
        return {f"ds_diff_{k}": (None if k == "significant" else float("nan")) for k in PAIRED}
    return {f"ds_diff_{k}": res[k] for k in PAIRED}


def _frame(rows: list[dict[str, Any]], extras: list[dict[str, Any]]) -> pd.DataFrame:
    """The table's columns first (as they always were), then the statistics columns."""
    cols = list(dict.fromkeys(k for r in rows for k in r))
    more = [k for k in dict.fromkeys(k for e in extras for k in e) if k not in cols]
    df = pd.DataFrame([{**r, **e} for r, e in zip(rows, extras, strict=True)], columns=cols + more)
    for col in ("n_episodes", "ds_diff_n_pairs", "ds_diff_n_seeds"):
        if col in df:  # integers, blank where unknown
            df[col] = pd.array(
                [None if v is None or pd.isna(v) else int(v) for v in df[col]], dtype="Int64"
            )
    if "ds_diff_significant" in df:
        df["ds_diff_significant"] = df["ds_diff_significant"].astype(object)
    return df


def _add_paired(
    spec: dict,
    groups: list[list[dict]],
    ref_index: int | None,
    ref_runs: list[dict],
    extras: list[dict[str, Any]],
) -> None:
    """The paired columns of every row into ``extras`` (blank on the reference row)."""
    for i, runs in enumerate(groups):
        res = None if i == ref_index else paired_ds(ref_runs, runs, spec.get("bootstrap"))
        extras[i].update(_paired_columns(res))


def _paired_attrs(
    df: pd.DataFrame,
    spec: dict,
    labels: list[str],
    ref_label: str,
    ref_index: int | None,
    ref_found: bool,
) -> None:
    df.attrs["paired"] = {
        "labels": labels,
        "reference": ref_label,
        "ref_index": ref_index,
        "ref_found": ref_found,
        "bootstrap": {**BOOTSTRAP, **(spec.get("bootstrap") or {})},
    }


def _label(entry: dict, spec: dict) -> str:
    if entry.get("label"):
        return str(entry["label"])
    cols = [str(entry[k]) for k in spec.get("label_columns", []) if k in entry]
    return " / ".join(cols) if cols else str(entry.get("experiment", _selection(entry)))


def ablation_table(results: list[dict], spec: dict) -> pd.DataFrame:
    """Table 4: the spec's rows in order, mean +- std over seeds, the paper's numbers beside;
    then the statistics columns (module docstring)."""
    rows, extras, groups = [], [], []
    for entry in spec["rows"]:
        runs = _select(results, entry)
        row = {k: entry[k] for k in spec.get("label_columns", []) if k in entry}
        extra: dict[str, Any] = {}
        _metrics(runs, row, extra, spec.get("metrics", ()), spec.get("closed_loop", True))
        row["n_seeds"] = len(runs)
        for short, value in (entry.get("paper") or {}).items():
            row[f"paper_{short}"] = value
        rows.append(row)
        extras.append(extra)
        groups.append(runs)
    ref = spec.get("reference")
    if ref is None or not spec.get("closed_loop", True):  # paired on closed-loop episodes
        df = _frame(rows, extras)
        df.attrs["contrasts"] = contrasts(results, spec)
        return df
    labels = [_label(e, spec) for e in spec["rows"]]
    want = _key(ref)
    ref_index = next((i for i, e in enumerate(spec["rows"]) if _key(e) == want), None)
    ref_runs = _select(results, ref)
    ref_label = labels[ref_index] if ref_index is not None else _label(ref, spec)
    _add_paired(spec, groups, ref_index, ref_runs, extras)
    df = _frame(rows, extras)
    _paired_attrs(df, spec, labels, ref_label, ref_index, bool(ref_runs))
    df.attrs["contrasts"] = contrasts(results, spec)
    return df


def contrasts(results: list[dict], spec: dict) -> list[dict[str, Any]]:
    """``spec['contrasts']``: ``DS_a - DS_b`` of two selections, paired as the reference
    column (:func:`paired_ds`); one record per contrast, in order."""
    out = []
    for i, c in enumerate(spec.get("contrasts") or ()):
        if not isinstance(c, dict) or not {"a", "b"} <= set(c):
            raise DrivelabError(
                f"report contrast {i} needs `a` and `b` (row selections, e.g. "
                f"{{experiment: tex_table4/ktp_single}}), got {c!r}."
            )
        a, b = _select(results, c["a"]), _select(results, c["b"])
        label = str(c.get("label") or f"{_label(c['a'], spec)} − {_label(c['b'], spec)}")
        record = {"contrast": label, "n_seeds_a": len(a), "n_seeds_b": len(b)}
        if spec.get("closed_loop", True):
            record.update(_paired_columns(paired_ds(a, b, spec.get("bootstrap"))))
        for m in spec.get("metrics", ()):
            record.update(_paired_metric(a, b, m))
        out.append(record)
    return out


def _paired_metric(a: list[dict], b: list[dict], metric: dict) -> dict[str, Any]:
    """A ``metrics:`` column's ``a - b`` paired by training seed: the mean of the per-seed
    differences and its Student-t 95% interval (``<column>_diff_*``); significant where the
    interval excludes 0 (two seeds or more)."""
    by_seed = {str(r.get("seed")): _value(r, metric) for r in b}
    scale = float(metric.get("scale", 1.0))
    diffs = [
        scale * (va - by_seed[str(r.get("seed"))])
        for r in a
        if (va := _value(r, metric)) is not None and by_seed.get(str(r.get("seed"))) is not None
    ]
    mean, _, low, high = stats.mean_ci(diffs)
    col = metric["column"]
    significant = None if math.isnan(low) else bool(low > 0 or high < 0)
    return {
        f"{col}_diff_mean": mean,
        f"{col}_diff_ci_low": low,
        f"{col}_diff_ci_high": high,
        f"{col}_diff_n_seeds": len(diffs),
        f"{col}_diff_significant": significant,
    }


def _contrast_lines(df: pd.DataFrame) -> list[str]:
    records = df.attrs.get("contrasts") or []
    if not records:
        return []
    lines = [
        "",
        "Contrasts (a − b: DS differences paired the same way; * = the bootstrap 95% "
        "CI excludes 0):",
        "",
    ]
    metric_cols = [
        k[: -len("_diff_mean")]
        for k in records[0]
        if k.endswith("_diff_mean") and k != "ds_diff_mean"
    ]
    if "ds_diff_mean" not in records[0]:  # open-loop table: the metrics' paired differences
        lines[1] = (
            "Contrasts (a − b, paired by training seed: mean of the per-seed "
            "differences [95% t CI]; * = the CI excludes 0):"
        )
        for r in records:
            cells = []
            for col in metric_cols:
                mean, lo, hi = (r[f"{col}_diff_{k}"] for k in ("mean", "ci_low", "ci_high"))
                if _missing(mean):
                    cells.append(f"{col} not compared (no seed in common)")
                    continue
                ci = "" if _missing(lo) else f" [{_num(lo, 2, True)}, {_num(hi, 2, True)}]"
                star = " *" if r[f"{col}_diff_significant"] is True else ""
                cells.append(f"{col} {_num(mean, 2, True)}{ci}{star}")
            seeds = f" ({r[f'{metric_cols[0]}_diff_n_seeds']} seeds)" if metric_cols else ""
            lines.append(f"- {r['contrast']}: {'; '.join(cells) or 'no metrics'}{seeds}")
        return lines
    for r in records:
        if _missing(r["ds_diff_mean"]):
            lines.append(
                f"- {r['contrast']}: not compared (no training seed and evaluation "
                f"episode in common; seeds {r['n_seeds_a']} and {r['n_seeds_b']})."
            )
            continue
        star = " *" if r["ds_diff_significant"] is True else ""
        text, seed_ci = _diff_text(r)
        lines.append(
            f"- {r['contrast']}: {text}{star} "
            f"({r['ds_diff_n_pairs']} pairs, {r['ds_diff_n_seeds']} seeds; per-seed t "
            f"{seed_ci or '– (one seed)'})"
        )
    return lines


def abilities_table(results: list[dict], spec: dict) -> pd.DataFrame:
    """Table 2: success rate (percent) per ability and their mean, mean over seeds; then the
    t intervals over seeds and each ability's Wilson interval over its pooled episodes."""
    rows, extras = [], []
    for entry in spec["rows"]:
        runs = _select(results, entry)
        row = {k: entry[k] for k in spec.get("label_columns", []) if k in entry}
        extra: dict[str, Any] = {}
        for ability in ABILITIES:
            have = [r for r in runs if ability in r.get("per_ability", {})]
            _summary(
                [100 * r["per_ability"][ability]["success_rate"] for r in have],
                ability,
                ability,
                row,
                extra,
            )
            _wilson([_count(r["per_ability"][ability]) for r in have], ability, extra)
        _summary(_metric_values(runs, "ma"), "mean", "mean", row, extra)
        row["n_seeds"] = len(runs)
        rows.append(row)
        extras.append(extra)
    return _frame(rows, extras)


def specialization_table(results: list[dict], spec: dict) -> pd.DataFrame:
    """Table 3: the numbers of an over-the-evaluation ``drivelab.metrics`` plugin (routing
    entropy, temporal persistence, utilisation entropy, top-1 experts; mean over seeds, then
    their t intervals), found through the registry by ``spec["metric"]``."""
    name = str(spec.get("metric", "specialization"))
    columns = registry.get(registry.METRICS, name).names
    rows, extras = [], []
    for entry in spec["rows"]:
        runs = [r for r in _select(results, entry) if r.get(name)]
        row = {k: entry[k] for k in spec.get("label_columns", []) if k in entry}
        extra: dict[str, Any] = {}
        for key in columns:
            # older result.json files have no top1_experts: averaged over the runs that do
            _summary([r[name][key] for r in runs if key in r[name]], f"{key}_mean", key, row, extra)
        row["n_seeds"] = len(runs)
        for key, value in (entry.get("paper") or {}).items():
            row[f"paper_{key}"] = value
        rows.append(row)
        extras.append(extra)
    return _frame(rows, extras)


def curve_table(results: list[dict], spec: dict) -> pd.DataFrame:
    """One row per value of the swept ``param``, the same metric columns as Table 4; with
    ``reference: {value: V}`` the paired DS differences against the point ``param = V``."""
    param = spec["param"]
    runs = []
    for r in _select(results, spec):
        if param in r.get("overrides", {}):
            runs.append(r)
        elif "baseline" in spec and _matches(r, spec["baseline"]["select"]):
            # the shared point of both curves (e.g. K2 = 3, K3 = 2) was run once, by the other
            # sweep: count it at the baseline value
            runs.append(
                {**r, "overrides": {**r["overrides"], param: str(spec["baseline"]["value"])}}
            )
    values = sorted({r["overrides"][param] for r in runs}, key=lambda v: float(v))
    column = spec.get("column", param)
    rows, extras, groups = [], [], []
    for value in values:
        group = [r for r in runs if r["overrides"].get(param) == value]
        row = {column: float(value) if "." in value else int(value)}
        extra: dict[str, Any] = {}
        _metrics(group, row, extra)
        row["n_seeds"] = len(group)
        rows.append(row)
        extras.append(extra)
        groups.append(group)
    ref = spec.get("reference")
    if ref is None:
        return _frame(rows, extras)
    ref_value = float(ref["value"])
    ref_index = next((i for i, v in enumerate(values) if float(v) == ref_value), None)
    labels = [f"{column} = {row[column]}" for row in rows]
    ref_runs = groups[ref_index] if ref_index is not None else []
    _add_paired(spec, groups, ref_index, ref_runs, extras)
    df = _frame(rows, extras)
    _paired_attrs(df, spec, labels, f"{column} = {ref['value']}", ref_index, bool(ref_runs))
    return df


def _missing(value: Any) -> bool:
    return value is None or value is pd.NA or (isinstance(value, float) and math.isnan(value))


def _fmt(value: Any) -> str:
    if _missing(value):
        return "–"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


def _num(value: Any, digits: int, sign: bool = False) -> str:
    return "–" if _missing(value) else f"{float(value):{'+' if sign else ''}.{digits}f}"


def _interval(lo: Any, hi: Any, digits: int) -> str:
    return "" if _missing(lo) or _missing(hi) else f"[{_num(lo, digits)}, {_num(hi, digits)}]"


def _cell(mean: Any, std: Any, lo: Any, hi: Any, digits: int) -> str:
    """``mean ± std [ci_low, ci_high]``; the mean alone where the std is undefined."""
    if _missing(mean):
        return "–"
    if _missing(std):
        return _num(mean, digits)
    ci = _interval(lo, hi, digits)
    return f"{_num(mean, digits)} ± {_num(std, digits)}" + (f" {ci}" if ci else "")


def _md_columns(df: pd.DataFrame, digits: int) -> list[tuple[str, Any]]:
    """``(header, cell(row))`` for the Markdown view: mean, std and t interval in one cell,
    the Wilson interval beside it, the paired difference in two cells."""
    cols, used, view = list(df.columns), set(), []
    for c in cols:
        if c in used or c.startswith("ds_diff_"):
            continue
        base = c[:-5] if c.endswith("_mean") else c
        std, lo, hi = f"{base}_std", f"{base}_ci_low", f"{base}_ci_high"
        if std in cols and lo in cols and hi in cols:
            used |= {c, std, lo, hi}
            view.append(
                (
                    HEADERS.get(base, base),
                    lambda r, c=c, s=std, lo=lo, hi=hi: _cell(r[c], r[s], r[lo], r[hi], digits),
                )
            )
            wlo, whi = f"{base}_wilson_low", f"{base}_wilson_high"
            if wlo in cols and whi in cols:
                used |= {wlo, whi}
                view.append(
                    (
                        f"{HEADERS.get(base, base)} Wilson",
                        lambda r, lo=wlo, hi=whi: _interval(r[lo], r[hi], digits) or "–",
                    )
                )
            continue
        used.add(c)
        view.append((c, lambda r, c=c: _fmt(r[c])))
        if c == "n_seeds" and "n_episodes" in cols:  # the pooled count beside the seeds
            used.add("n_episodes")
            view.append(("n_episodes", lambda r: _fmt(r["n_episodes"])))
    if "ds_diff_mean" in cols:

        def diff(r: dict[str, Any]) -> str:
            if _missing(r["ds_diff_mean"]):
                return "–"
            mark = " *" if r["ds_diff_significant"] is True else ""
            return (
                f"{_num(r['ds_diff_mean'], digits, sign=True)} "
                f"{_interval(r['ds_diff_ci_low'], r['ds_diff_ci_high'], digits)}{mark}"
            )

        view += [
            ("ΔDS ref − row [bootstrap]", diff),
            (
                "ΔDS seed t",
                lambda r: (
                    _interval(r["ds_diff_seed_ci_low"], r["ds_diff_seed_ci_high"], digits) or "–"
                ),
            ),
            ("pairs", lambda r: _fmt(r["ds_diff_n_pairs"])),
        ]
    return view


def _diff_text(r: dict[str, Any]) -> tuple[str, str]:
    """``"+3.4 DS [1.4, 5.6]"`` (bootstrap CI) and the per-seed t interval of a paired record."""
    text = (
        f"{_num(r['ds_diff_mean'], 1, sign=True)} DS "
        f"{_interval(r['ds_diff_ci_low'], r['ds_diff_ci_high'], 1)}"
    )
    return text, _interval(r["ds_diff_seed_ci_low"], r["ds_diff_seed_ci_high"], 1)


def _paired_lines(df: pd.DataFrame) -> list[str]:
    """Under an ablation / curve table: each significant difference, then the others."""
    info = df.attrs.get("paired")
    if not info:
        return []
    ref, labels, boot = info["reference"], info["labels"], info["bootstrap"]
    records = df.to_dict("records")
    lines = [
        "",
        f"Paired DS differences, {ref} minus each row, on the training seeds and "
        f"evaluation episodes both have (mean of the per-seed mean differences; "
        f"95% CI of a two-stage bootstrap over training seeds, then episodes, "
        f"{boot['resamples']} resamples, rng seed {boot['seed']}; the per-seed "
        f"Student-t 95% CI beside it):",
        "",
    ]
    if not info["ref_found"]:
        return lines + [f"- No finished job of the reference {ref}: nothing to compare."]
    significant, not_significant, unpaired = [], [], []
    for i, (label, r) in enumerate(zip(labels, records, strict=True)):
        if i == info["ref_index"]:
            continue
        if _missing(r["ds_diff_mean"]):
            unpaired.append(label)
            continue
        text, seed_ci = _diff_text(r)
        if r["ds_diff_significant"] is True:
            seeds = int(r["ds_diff_n_seeds"])
            significant.append(
                f"- {ref} − {label}: {text} ({r['ds_diff_n_pairs']} pairs, "
                f"{seeds} seed{'s' if seeds != 1 else ''}; per-seed t "
                f"{seed_ci or '– (one seed)'})"
            )
        else:
            not_significant.append(f"{ref} vs {label} ({text})")
    lines += significant or ["- No difference is significant."]
    if not_significant:
        lines.append(
            "- Not significant (the 95% CI includes 0, so these orderings are not "
            "established): " + "; ".join(not_significant) + "."
        )
    if unpaired:
        lines.append(
            "- Not compared (no training seed and evaluation episode in common with "
            "the reference, or no per-episode `episodes` in result.json / eval.json): "
            + ", ".join(unpaired)
            + "."
        )
    return lines


def load_references(runs: Path) -> dict[str, dict[str, Any]]:
    """``{agent: eval.json}`` of the study's reference rows (``<runs>/references/<agent>/``)."""
    refs = {}
    for path in sorted((runs / "references").glob("*/eval.json")):
        try:
            refs[path.parent.name] = json.loads(path.read_text())
        except json.JSONDecodeError:
            continue
    return refs


LEGEND = (
    "Cells: mean ± std over training seeds [95% Student-t CI over seeds]; the mean "
    "alone where one seed ran."
)
LEGEND_WILSON = (
    " Wilson: 95% interval of the rate pooled over every episode of every seed (`n_episodes`)."
)
LEGEND_PAIRED = (
    " ΔDS: the reference row's DS minus this row's on the same training seeds and "
    "evaluation episodes [two-stage bootstrap 95% CI; * = excludes 0]; seed t: "
    "Student-t 95% CI over the per-seed mean differences."
)


def reference_pairs(
    results: list[dict[str, Any]], spec: dict, refs: dict[str, dict[str, Any]]
) -> dict[str, dict[str, Any]] | None:
    """The table's reference row against each reference agent (constant velocity, the
    expert): DS of the row minus the agent's on the same evaluation episodes, every training
    seed of the row paired with the agent's one run (:func:`paired_ds`)."""
    ref = spec.get("reference")
    if not ref or not refs:
        return None
    row = _select(results, ref)
    seeds = {str(r.get("seed")) for r in row}
    out = {}
    for agent, rep in refs.items():
        episodes = episode_records(rep.get("episodes") or [])
        if episodes:
            runs = [{"seed": s, "episodes": episodes} for s in sorted(seeds)]
            out[agent] = paired_ds(row, runs, spec.get("bootstrap"))
    return out or None


def to_markdown(
    df: pd.DataFrame,
    title: str,
    notes: Sequence[str],
    command: str,
    refs: dict[str, dict[str, Any]] | None = None,
    digits: int = 1,
    ref_pairs: dict[str, dict[str, Any]] | None = None,
) -> str:
    lines = [f"# {title}", "", f"Made by `{command}`.", ""]
    view = _md_columns(df, digits)
    if any(c.endswith("_ci_low") for c in df.columns):
        legend = LEGEND
        if any(c.endswith("_wilson_low") for c in df.columns):
            legend += LEGEND_WILSON
        if "ds_diff_mean" in df.columns:
            legend += LEGEND_PAIRED
        lines += [legend, ""]
    lines.append("| " + " | ".join(h for h, _ in view) + " |")
    lines.append("|" + "---|" * len(view))
    for row in df.to_dict("records"):
        lines.append("| " + " | ".join(cell(row) for _, cell in view) + " |")
    lines += _paired_lines(df)
    lines += _contrast_lines(df)
    if refs:
        lines += [
            "",
            "Reference rows (same evaluation seeds, one run each):",
            "",
            "| agent | DS | SR % | Multi-Ability % | crash % | episodes |",
            "|---|---|---|---|---|---|",
        ]
        for agent, r in refs.items():
            o = r["overall"]
            lines.append(
                f"| {agent} | {o['driving_score']:.2f} | {100 * o['success_rate']:.1f} "
                f"| {100 * o['multi_ability']:.1f} | {100 * o['crash_rate']:.1f} "
                f"| {o['episodes']} |"
            )
        if ref_pairs:
            lines += [
                "",
                "The reference row against each reference agent, on the same episodes:",
                "",
            ]
            for agent, p in ref_pairs.items():
                text, _ = _diff_text({f"ds_diff_{k}": p[k] for k in PAIRED})
                lines.append(f"- DS − {agent}: {text} ({p['n_pairs']} pairs)")
    if notes:
        lines += [
            "",
            f"Skipped jobs (failed or unfinished; `{command}` runs only these again):",
            "",
        ] + [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def plot_curves(tables: dict[str, pd.DataFrame], spec: dict, path: Path) -> None:
    """Fig. 3: DS against each swept hyper-parameter: the mean over seeds with its 95% t
    interval as error bars (none where one seed ran)."""
    # local: the Agg backend is chosen before pyplot loads, and matplotlib (half a second)
    # only when a study draws its figure, not for `--help` or the tables alone
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for name, style in zip(spec["curves"], ("o-", "s-", "^-"), strict=False):
        df = tables[name]
        if df.empty:
            continue
        x = df.columns[0]
        if "ds_ci_low" in df.columns:
            low = (df["ds_mean"] - df["ds_ci_low"]).fillna(0)
            high = (df["ds_ci_high"] - df["ds_mean"]).fillna(0)
            yerr = [low.to_numpy(), high.to_numpy()]
        else:
            yerr = df["ds_std"].fillna(0)
        ax.errorbar(
            df[x], df["ds_mean"], yerr=yerr, fmt=style, capsize=3, label=spec["curves"][name]
        )
    ax.set_xlabel(spec.get("xlabel", "value"))
    ax.set_ylabel("Driving Score (mean, 95% CI over seeds)")
    ax.set_title(spec.get("title", ""))
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _folder(name: str, out: Path | None, root: Path) -> Path:
    """``root/<name>``, or ``out/<last part of name>`` when the caller redirects the output."""
    return out / Path(name).name if out is not None else root / name


BUILDERS = {
    "ablation": ablation_table,
    "abilities": abilities_table,
    "specialization": specialization_table,
    "curve": curve_table,
}


def report(
    study: Path,
    scale: str,
    runs: Path | None = None,
    out: Path | None = None,
    root: Path = Path("."),
) -> dict[str, Path]:
    """Build every table and figure ``study``'s ``report:`` section lists; return the paths."""
    if not study.is_file():
        raise DrivelabError(f"{study} does not exist: pass a sweep file from sweeps/.")
    node = read_yaml(study, "Study file").get("report")
    spec = OmegaConf.to_container(node, resolve=False) if node is not None else {}
    if not spec:
        raise DrivelabError(f"{study} has no `report:` section, so there is nothing to report.")
    runs = runs or root / str(spec["runs"]).replace("{scale}", scale)
    if not runs.is_dir():
        raise DrivelabError(
            f"No runs at {runs}: run the study first (its make target), or pass --runs DIR."
        )
    results, notes = load_results(runs)
    refs = load_references(runs)
    written: dict[str, Path] = {}
    command = spec.get("command", f"python -m drivelab.report {study}").replace("{scale}", scale)
    tables: dict[str, pd.DataFrame] = {}
    for name, tspec in spec.get("tables", {}).items():
        df = BUILDERS[tspec["kind"]](results, tspec)
        tables[name] = df
        folder = _folder(tspec["out"], out, root)
        folder.mkdir(parents=True, exist_ok=True)
        csv = folder / f"{tspec.get('file', 'table')}.csv"
        df.to_csv(csv, index=False, float_format="%.4f")
        md = csv.with_suffix(".md")
        title = f"{tspec.get('title', name)} (scale={scale})"
        with_refs = refs if tspec["kind"] in ("ablation", "curve") else None
        digits = int(tspec.get("digits", 2 if tspec["kind"] == "specialization" else 1))
        ref_pairs = reference_pairs(results, tspec, refs) if with_refs else None
        md.write_text(to_markdown(df, title, notes, command, with_refs, digits, ref_pairs))
        if ref_pairs:
            extra = csv.with_name(f"{csv.stem}_references.csv")
            rows = [
                {"agent": a, **{f"ds_diff_{k}": v[k] for k in PAIRED}} for a, v in ref_pairs.items()
            ]
            pd.DataFrame(rows).to_csv(extra, index=False, float_format="%.4f")
            written[f"{name}_references"] = extra
        written[name] = csv
        if df.attrs.get("contrasts"):
            extra = csv.with_name(f"{csv.stem}_contrasts.csv")
            pd.DataFrame(df.attrs["contrasts"]).to_csv(extra, index=False, float_format="%.4f")
            written[f"{name}_contrasts"] = extra
    if "figure" in spec:
        fspec = spec["figure"]
        folder = _folder(fspec["out"], out, root)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / fspec.get("file", "curves.png")
        plot_curves(tables, fspec, path)
        written["figure"] = path
    if "routing_figures" in spec:
        # local (import cost): matplotlib's pyplot, as in plot_curves
        from drivelab.eval.figures import routing_figures

        fspec = spec["routing_figures"]
        folder = _folder(fspec["out"], out, root)
        written.update(routing_figures(results, fspec, folder))
    for note in notes:
        print(f"drivelab.report: {note}", file=sys.stderr)
    if notes:
        print(
            f"drivelab.report: {len(notes)} job(s) without a result (above). Running the "
            f"study again (`{command}`) runs only these: finished jobs are skipped.",
            file=sys.stderr,
        )
    return written


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m drivelab.report",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("study", type=Path, help="a sweep file with a report: section")
    parser.add_argument("--scale", default="small", help="smoke | small | paper")
    parser.add_argument("--runs", type=Path, default=None, help="the sweep's run folder")
    parser.add_argument("--out", type=Path, default=None, help="write here instead")
    args = parser.parse_args(argv)
    try:
        written = report(args.study, args.scale, args.runs, args.out)
    except DrivelabError as exc:
        print(f"\ndrivelab: {type(exc).__name__}: {exc}\n", file=sys.stderr)
        return 2
    for name, path in written.items():
        print(f"{name}: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
