"""The table kinds of a report (:mod:`drivelab.commands.report` documents their columns):
each builder takes the study's results and a table's spec and returns its DataFrame; the
paired records (reference column, contrasts) ride along in ``df.attrs``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pandas as pd

from drivelab import registry, stats
from drivelab.commands.reporting.jobs import (
    key,
    label_of,
    matches,
    restrict,
    select,
    value,
)
from drivelab.commands.reporting.paired import (
    BOOTSTRAP,
    contrasts,
    paired_columns,
    paired_ds,
)
from drivelab.errors import DrivelabError
from drivelab.sim.base import ABILITIES

METRICS = {"ds": "driving_score", "sr": "success_rate", "ma": "multi_ability"}
PERCENT = {"sr", "ma"}  # rates are fractions in result.json; the paper prints percent


def metric_values(rows: list[dict[str, Any]], short: str) -> list[float]:
    """DS / SR / MA (percent for the rates) of each run whose ``overall`` has it."""
    scale = 100.0 if short in PERCENT else 1.0
    values = [(r.get("overall") or {}).get(METRICS[short]) for r in rows]
    return [scale * float(v) for v in values if v is not None]


def summary(
    values: Sequence[float], mean_key: str, base: str, row: dict[str, Any], extra: dict[str, Any]
) -> None:
    """``row[mean_key]``, ``row[<base>_std]`` (as before) and the t interval into ``extra``."""
    mean, std, lo, hi = stats.mean_ci(values)
    row[mean_key], row[f"{base}_std"] = mean, std
    extra[f"{base}_ci_low"], extra[f"{base}_ci_high"] = lo, hi


def wilson(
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


def count(table: dict[str, Any] | None) -> tuple[float, int] | None:
    """``(success_rate, episodes)`` of an overall / per-ability table, None if either lacks."""
    if not table or table.get("success_rate") is None or table.get("episodes") is None:
        return None
    return float(table["success_rate"]), int(table["episodes"])


def metrics(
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
            summary(metric_values(runs, short), f"{short}_mean", short, row, extra)
        extra["n_episodes"] = wilson([count(r.get("overall")) for r in runs], "sr", extra)
    for m in more:
        values = [value(r, m) for r in runs]
        scale = float(m.get("scale", 1.0))
        summary(
            [scale * v for v in values if v is not None],
            f"{m['column']}_mean",
            m["column"],
            row,
            extra,
        )


INT_COLUMNS = ("n_episodes", "ds_diff_n_pairs", "ds_diff_n_seeds")
OBJECT_COLUMNS = ("ds_diff_significant", "ds_diff_verdict")


def frame(rows: list[dict[str, Any]], extras: list[dict[str, Any]]) -> pd.DataFrame:
    """The table's columns first (as they always were), then the statistics columns."""
    cols = list(dict.fromkeys(k for r in rows for k in r))
    more = [k for k in dict.fromkeys(k for e in extras for k in e) if k not in cols]
    df = pd.DataFrame([{**r, **e} for r, e in zip(rows, extras, strict=True)], columns=cols + more)
    for col in INT_COLUMNS:
        if col in df:  # integers, blank where unknown
            df[col] = pd.array(
                [None if v is None or pd.isna(v) else int(v) for v in df[col]], dtype="Int64"
            )
    for col in OBJECT_COLUMNS:
        if col in df:
            df[col] = df[col].astype(object)
    return df


def add_paired(
    spec: dict,
    groups: list[list[dict]],
    ref_index: int | None,
    ref_runs: list[dict],
    extras: list[dict[str, Any]],
) -> None:
    """The paired columns of every row into ``extras`` (blank on the reference row)."""
    for i, runs in enumerate(groups):
        res = None if i == ref_index else paired_ds(ref_runs, runs, spec.get("bootstrap"))
        extras[i].update(paired_columns(res))


def paired_attrs(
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


def scoped(results: list[dict], spec: dict) -> list[dict]:
    """The results as the table sees them: with ``scenarios: [...]`` each job narrowed to
    those scenarios (:func:`drivelab.commands.reporting.jobs.restrict`)."""
    scenarios = spec.get("scenarios")
    return [restrict(r, scenarios) for r in results] if scenarios else results


def ablation_table(results: list[dict], spec: dict) -> pd.DataFrame:
    """Table 4: the spec's rows in order, mean +- std over seeds, the paper's numbers beside;
    then the statistics columns (module docstring)."""
    results = scoped(results, spec)
    rows, extras, groups = [], [], []
    for entry in spec["rows"]:
        runs = select(results, entry)
        row = {k: entry[k] for k in spec.get("label_columns", []) if k in entry}
        extra: dict[str, Any] = {}
        metrics(runs, row, extra, spec.get("metrics", ()), spec.get("closed_loop", True))
        row["n_seeds"] = len(runs)
        for short, v in (entry.get("paper") or {}).items():
            row[f"paper_{short}"] = v
        rows.append(row)
        extras.append(extra)
        groups.append(runs)
    ref = spec.get("reference")
    if ref is None or not spec.get("closed_loop", True):  # paired on closed-loop episodes
        df = frame(rows, extras)
        df.attrs["contrasts"] = contrasts(results, spec)
        return df
    labels = [label_of(e, spec) for e in spec["rows"]]
    want = key(ref)
    ref_index = next((i for i, e in enumerate(spec["rows"]) if key(e) == want), None)
    ref_runs = select(results, ref)
    ref_label = labels[ref_index] if ref_index is not None else label_of(ref, spec)
    add_paired(spec, groups, ref_index, ref_runs, extras)
    df = frame(rows, extras)
    paired_attrs(df, spec, labels, ref_label, ref_index, bool(ref_runs))
    df.attrs["contrasts"] = contrasts(results, spec)
    return df


def abilities_table(results: list[dict], spec: dict) -> pd.DataFrame:
    """Table 2: success rate (percent) per ability and their mean, mean over seeds, the
    paper's numbers beside (a row's ``paper: {<ability>: .., mean: ..}``); then the t
    intervals over seeds and each ability's Wilson interval over its pooled episodes."""
    rows, extras = [], []
    for entry in spec["rows"]:
        runs = select(results, entry)
        row = {k: entry[k] for k in spec.get("label_columns", []) if k in entry}
        extra: dict[str, Any] = {}
        for ability in ABILITIES:
            have = [r for r in runs if ability in r.get("per_ability", {})]
            summary(
                [100 * r["per_ability"][ability]["success_rate"] for r in have],
                ability,
                ability,
                row,
                extra,
            )
            wilson([count(r["per_ability"][ability]) for r in have], ability, extra)
        summary(metric_values(runs, "ma"), "mean", "mean", row, extra)
        row["n_seeds"] = len(runs)
        paper = entry.get("paper") or {}
        unknown = sorted(set(paper) - {*ABILITIES, "mean"})
        if unknown:
            raise DrivelabError(
                f"abilities table row {label_of(entry, spec)!r}: paper keys {unknown} are not "
                f"abilities ({', '.join(ABILITIES)}) or `mean`."
            )
        if any(spec_row.get("paper") for spec_row in spec["rows"]):
            for k in (*ABILITIES, "mean"):  # every row the same columns, in ability order
                row[f"paper_{k}"] = paper.get(k)
        rows.append(row)
        extras.append(extra)
    return frame(rows, extras)


def specialization_table(results: list[dict], spec: dict) -> pd.DataFrame:
    """Table 3: the numbers of an over-the-evaluation ``drivelab.metrics`` plugin (routing
    entropy, temporal persistence, utilisation entropy, top-1 experts; mean over seeds, then
    their t intervals), found through the registry by ``spec["metric"]``."""
    name = str(spec.get("metric", "specialization"))
    columns = registry.get(registry.METRICS, name).names
    rows, extras = [], []
    for entry in spec["rows"]:
        runs = [r for r in select(results, entry) if r.get(name)]
        row = {k: entry[k] for k in spec.get("label_columns", []) if k in entry}
        extra: dict[str, Any] = {}
        for k in columns:
            # older result.json files have no top1_experts: averaged over the runs that do
            summary([r[name][k] for r in runs if k in r[name]], f"{k}_mean", k, row, extra)
        row["n_seeds"] = len(runs)
        for k, v in (entry.get("paper") or {}).items():
            row[f"paper_{k}"] = v
        rows.append(row)
        extras.append(extra)
    return frame(rows, extras)


def curve_runs(results: list[dict], spec: dict) -> list[dict]:
    """The jobs of a curve: those of ``select`` that swept ``param``, and the ``baseline``
    jobs (the shared point of two curves, run once by the other sweep) at its value."""
    param = spec["param"]
    runs = []
    for r in select(results, spec):
        if param in r.get("overrides", {}):
            runs.append(r)
        elif "baseline" in spec and matches(r, spec["baseline"]["select"]):
            runs.append(
                {**r, "overrides": {**r["overrides"], param: str(spec["baseline"]["value"])}}
            )
    return runs


def curve_table(results: list[dict], spec: dict) -> pd.DataFrame:
    """One row per value of the swept ``param``, the same metric columns as Table 4; with
    ``reference: {value: V}`` the paired DS differences against the point ``param = V``."""
    param = spec["param"]
    runs = curve_runs(scoped(results, spec), spec)
    values = sorted({r["overrides"][param] for r in runs}, key=lambda v: float(v))
    column = spec.get("column", param)
    rows, extras, groups = [], [], []
    for v in values:
        group = [r for r in runs if r["overrides"].get(param) == v]
        row = {column: float(v) if "." in v else int(v)}
        extra: dict[str, Any] = {}
        metrics(group, row, extra)
        row["n_seeds"] = len(group)
        rows.append(row)
        extras.append(extra)
        groups.append(group)
    ref = spec.get("reference")
    if ref is None:
        return frame(rows, extras)
    ref_value = float(ref["value"])
    ref_index = next((i for i, v in enumerate(values) if float(v) == ref_value), None)
    labels = [f"{column} = {row[column]}" for row in rows]
    ref_runs = groups[ref_index] if ref_index is not None else []
    add_paired(spec, groups, ref_index, ref_runs, extras)
    df = frame(rows, extras)
    paired_attrs(df, spec, labels, f"{column} = {ref['value']}", ref_index, bool(ref_runs))
    return df


def reference_pairs(
    results: list[dict[str, Any]], spec: dict, refs: dict[str, dict[str, Any]]
) -> dict[str, dict[str, Any]] | None:
    """The table's reference row against each reference agent (constant velocity, the
    expert): DS of the row minus the agent's on the same evaluation episodes, every training
    seed of the row paired with the agent's one run (:func:`paired_ds`); with the table's
    ``scenarios:``, on those scenarios' episodes."""
    ref = spec.get("reference")
    if not ref or not refs:
        return None
    if spec.get("kind") == "curve":  # the point param = value (not a selection of jobs)
        param, at = spec["param"], float(ref["value"])
        row = [
            r for r in curve_runs(scoped(results, spec), spec) if float(r["overrides"][param]) == at
        ]
    else:
        row = select(scoped(results, spec), ref)
    seeds = {str(r.get("seed")) for r in row}
    out = {}
    for agent, rep in scoped_refs(refs, spec).items():
        episodes = rep.get("episodes") or []
        if episodes:
            runs = [{"seed": s, "episodes": episodes} for s in sorted(seeds)]
            out[agent] = paired_ds(row, runs, spec.get("bootstrap"))
    return out or None


def scoped_refs(refs: dict[str, dict[str, Any]], spec: dict) -> dict[str, dict[str, Any]]:
    """The reference rows as the table sees them (``scenarios:``, as :func:`scoped`)."""
    scenarios = spec.get("scenarios")
    return {a: restrict(r, scenarios) for a, r in refs.items()} if scenarios else refs


BUILDERS = {
    "ablation": ablation_table,
    "abilities": abilities_table,
    "specialization": specialization_table,
    "curve": curve_table,
}
