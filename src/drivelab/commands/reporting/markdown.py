"""The Markdown view of a report table: ``mean ± std [CI]`` cells, then under the table the
paired differences with their seed-level verdicts, the contrasts, and the reference rows."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import pandas as pd

from drivelab.commands.reporting.paired import PAIRED
from drivelab.stats import MIN_SEEDS, UNDECIDED

HEADERS = {
    "ds": "DS",
    "sr": "SR %",
    "ma": "MA %",
    "mean": "mean %",
    "fde": "FDE m",
    "tr": "TR score",
}

LEGEND = (
    "Cells: mean ± std over training seeds [95% Student-t CI over seeds]; the mean "
    "alone where one seed ran."
)
LEGEND_WILSON = (
    " Wilson: 95% interval of the rate pooled over every episode of every seed (`n_episodes`)."
)
LEGEND_PAIRED = (
    " ΔDS: the reference row's DS minus this row's on the same training seeds and "
    "evaluation episodes [two-stage bootstrap 95% CI: a description, it decides nothing]; "
    "seed t: Student-t 95% CI over the per-seed mean differences, which decides "
    f"(* = it excludes 0 with at least {MIN_SEEDS} paired seeds); verdict: `ref > row`, "
    "`ref < row` or `undecided`."
)
RULE = (
    f"The verdict is the seed level's: the paired Student-t 95% CI over the per-seed mean "
    f"differences decides where it excludes 0 with at least {MIN_SEEDS} paired training "
    f"seeds (p: its two-sided p); with fewer seeds, or an interval that includes 0, the "
    f"difference is undecided."
)


def missing(value: Any) -> bool:
    return value is None or value is pd.NA or (isinstance(value, float) and math.isnan(value))


def fmt(value: Any) -> str:
    if missing(value):
        return "–"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


def frame_table(df: pd.DataFrame) -> list[str]:
    """A plain Markdown table of ``df`` (:func:`fmt` per cell): pandas' own ``to_markdown``
    needs tabulate, which drivelab does not depend on for one table format."""
    lines = ["| " + " | ".join(str(c) for c in df.columns) + " |", "|" + "---|" * len(df.columns)]
    for row in df.itertuples(index=False):
        lines.append("| " + " | ".join(fmt(v) for v in row) + " |")
    return lines


def num(value: Any, digits: int, sign: bool = False) -> str:
    return "–" if missing(value) else f"{float(value):{'+' if sign else ''}.{digits}f}"


def interval(lo: Any, hi: Any, digits: int, sign: bool = False) -> str:
    if missing(lo) or missing(hi):
        return ""
    return f"[{num(lo, digits, sign)}, {num(hi, digits, sign)}]"


def cell(mean: Any, std: Any, lo: Any, hi: Any, digits: int) -> str:
    """``mean ± std [ci_low, ci_high]``; the mean alone where the std is undefined."""
    if missing(mean):
        return "–"
    if missing(std):
        return num(mean, digits)
    ci = interval(lo, hi, digits)
    return f"{num(mean, digits)} ± {num(std, digits)}" + (f" {ci}" if ci else "")


def p_text(p: Any) -> str:
    if missing(p):
        return "p –"
    return "p < 0.001" if float(p) < 0.001 else f"p = {float(p):.3f}"


def verdict_text(verdict: Any, n_seeds: Any, a: str = "a", b: str = "b") -> str:
    """``a > b`` / ``a < b`` (with the names given), or why it is undecided."""
    n = 0 if missing(n_seeds) else int(n_seeds)
    if verdict in ("a > b", "a < b"):
        return f"{a} {verdict[2]} {b}"
    if n < MIN_SEEDS:
        return f"{UNDECIDED} ({n} seed{'s' if n != 1 else ''} < {MIN_SEEDS})"
    return f"{UNDECIDED} (the seed t CI includes 0)"


def md_columns(df: pd.DataFrame, digits: int) -> list[tuple[str, Any]]:
    """``(header, cell(row))`` for the Markdown view: mean, std and t interval in one cell,
    the Wilson interval beside it, the paired difference in its own cells."""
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
                    lambda r, c=c, s=std, lo=lo, hi=hi: cell(r[c], r[s], r[lo], r[hi], digits),
                )
            )
            wlo, whi = f"{base}_wilson_low", f"{base}_wilson_high"
            if wlo in cols and whi in cols:
                used |= {wlo, whi}
                view.append(
                    (
                        f"{HEADERS.get(base, base)} Wilson",
                        lambda r, lo=wlo, hi=whi: interval(r[lo], r[hi], digits) or "–",
                    )
                )
            continue
        used.add(c)
        view.append((c, lambda r, c=c: fmt(r[c])))
        if c == "n_seeds" and "n_episodes" in cols:  # the pooled count beside the seeds
            used.add("n_episodes")
            view.append(("n_episodes", lambda r: fmt(r["n_episodes"])))
    if "ds_diff_mean" in cols:

        def diff(r: dict[str, Any]) -> str:
            if missing(r["ds_diff_mean"]):
                return "–"
            ci = interval(r["ds_diff_ci_low"], r["ds_diff_ci_high"], digits)
            return f"{num(r['ds_diff_mean'], digits, sign=True)} {ci}".rstrip()

        def seed_t(r: dict[str, Any]) -> str:
            ci = interval(r["ds_diff_seed_ci_low"], r["ds_diff_seed_ci_high"], digits)
            return (ci + (" *" if r["ds_diff_significant"] is True else "")) if ci else "–"

        def verdict(r: dict[str, Any]) -> str:
            if missing(r["ds_diff_mean"]):
                return "–"
            v = r["ds_diff_verdict"]
            return v.replace("a ", "ref ").replace(" b", " row") if v != UNDECIDED else v

        view += [
            ("ΔDS ref − row [bootstrap]", diff),
            ("ΔDS seed t", seed_t),
            ("verdict", verdict),
            ("pairs", lambda r: fmt(r["ds_diff_n_pairs"])),
        ]
    return view


def diff_text(r: dict[str, Any], digits: int = 1) -> str:
    """``"+3.4 DS, seed t [1.4, 5.6], p = 0.010; bootstrap [2.0, 4.9]"`` of a paired
    record (``ds_diff_*`` keys)."""
    seed_ci = interval(r["ds_diff_seed_ci_low"], r["ds_diff_seed_ci_high"], digits)
    boot = interval(r["ds_diff_ci_low"], r["ds_diff_ci_high"], digits)
    return (
        f"{num(r['ds_diff_mean'], digits, sign=True)} DS, seed t {seed_ci or '– (one seed)'}, "
        f"{p_text(r['ds_diff_seed_p'])}; bootstrap {boot or '–'}"
    )


def _pairs(r: dict[str, Any]) -> str:
    seeds = 0 if missing(r["ds_diff_n_seeds"]) else int(r["ds_diff_n_seeds"])
    return f"{r['ds_diff_n_pairs']} pairs, {seeds} seed{'s' if seeds != 1 else ''}"


def paired_lines(df: pd.DataFrame) -> list[str]:
    """Under an ablation / curve table: each decided difference, then the undecided ones."""
    info = df.attrs.get("paired")
    if not info:
        return []
    ref, labels, boot = info["reference"], info["labels"], info["bootstrap"]
    records = df.to_dict("records")
    lines = [
        "",
        f"Paired DS differences, {ref} minus each row, on the training seeds and "
        f"evaluation episodes both have (mean of the per-seed mean differences). {RULE} "
        f"The two-stage bootstrap 95% CI (training seeds, then episodes, "
        f"{boot['resamples']} resamples, rng seed {boot['seed']}) describes the spread and "
        f"decides nothing:",
        "",
    ]
    if not info["ref_found"]:
        return lines + [f"- No finished job of the reference {ref}: nothing to compare."]
    decided, undecided, unpaired = [], [], []
    for i, (label, r) in enumerate(zip(labels, records, strict=True)):
        if i == info["ref_index"]:
            continue
        if missing(r["ds_diff_mean"]):
            unpaired.append(label)
            continue
        if r["ds_diff_significant"] is True:
            decided.append(
                f"- {verdict_text(r['ds_diff_verdict'], r['ds_diff_n_seeds'], ref, label)}: "
                f"{ref} − {label} = {diff_text(r)} ({_pairs(r)})"
            )
        else:
            why = verdict_text(r["ds_diff_verdict"], r["ds_diff_n_seeds"])
            undecided.append(f"{ref} vs {label} ({diff_text(r)}; {why})")
    lines += decided or ["- No difference is decided."]
    if undecided:
        lines.append("- Undecided (no ordering is established): " + "; ".join(undecided) + ".")
    if unpaired:
        lines.append(
            "- Not compared (no training seed and evaluation episode in common with "
            "the reference, or no per-episode `episodes` in result.json / eval.json): "
            + ", ".join(unpaired)
            + "."
        )
    return lines


def metric_diff_text(r: dict[str, Any], col: str) -> str:
    """A ``metrics:`` column's paired difference: ``fde +0.50 [+0.45, +0.55] p = 0.001
    (6 seeds) → a > b``."""
    mean, lo, hi = (r[f"{col}_diff_{k}"] for k in ("mean", "ci_low", "ci_high"))
    if missing(mean):
        return f"{col} not compared (no seed in common)"
    n = r[f"{col}_diff_n_seeds"]
    ci = interval(lo, hi, 2, sign=True)
    star = " *" if r[f"{col}_diff_significant"] is True else ""
    return (
        f"{col} {num(mean, 2, True)}{' ' + ci if ci else ''}{star} "
        f"{p_text(r[f'{col}_diff_seed_p'])} ({n} seeds) → "
        f"{verdict_text(r[f'{col}_diff_verdict'], n)}"
    )


def contrast_lines(df: pd.DataFrame) -> list[str]:
    records = df.attrs.get("contrasts") or []
    if not records:
        return []
    metric_cols = [
        k[: -len("_diff_mean")]
        for k in records[0]
        if k.endswith("_diff_mean") and k != "ds_diff_mean"
    ]
    closed = "ds_diff_mean" in records[0]
    what = "DS differences paired the same way" if closed else "paired by training seed"
    lines = [
        "",
        f"Contrasts (a − b, {what}; "
        + ("metric columns paired by training seed: " if closed and metric_cols else "")
        + ("mean of the per-seed differences [95% t CI]; " if metric_cols else "")
        + f"* = decided: the seed-level t CI excludes 0 with at least {MIN_SEEDS} seeds):",
        "",
    ]
    for r in records:
        cells = [metric_diff_text(r, col) for col in metric_cols]
        if not closed:
            lines.append(f"- {r['contrast']}: {'; '.join(cells) or 'no metrics'}")
            continue
        if missing(r["ds_diff_mean"]):
            ds = (
                f"{'DS ' if metric_cols else ''}not compared (no training seed and "
                f"evaluation episode in common; seeds {r['n_seeds_a']} and {r['n_seeds_b']})"
            )
        else:
            star = " *" if r["ds_diff_significant"] is True else ""
            ds = (
                f"{diff_text(r)}{star} ({_pairs(r)}) → "
                f"{verdict_text(r['ds_diff_verdict'], r['ds_diff_n_seeds'])}"
            )
        lines.append(f"- {r['contrast']}: " + "; ".join([ds, *cells]))
    return lines


def to_markdown(
    df: pd.DataFrame,
    title: str,
    notes: Sequence[str],
    command: str,
    refs: dict[str, dict[str, Any]] | None = None,
    digits: int = 1,
    ref_pairs: dict[str, dict[str, Any]] | None = None,
    added: Sequence[dict[str, Any]] = (),
) -> str:
    lines = [f"# {title}", "", f"Made by `{command}`.", ""]
    for a in added:  # later runs merged into the record (python -m drivelab.report --with-records)
        lines += [f"Then {a['jobs']} jobs added from `{a['runs']}` (`--with-records`).", ""]
    view = md_columns(df, digits)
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
        lines.append("| " + " | ".join(c(row) for _, c in view) + " |")
    lines += paired_lines(df)
    lines += contrast_lines(df)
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
                f"| {agent} | {num(o.get('driving_score'), 2)} "
                f"| {num(_pct(o.get('success_rate')), 1)} "
                f"| {num(_pct(o.get('multi_ability')), 1)} "
                f"| {num(_pct(o.get('crash_rate')), 1)} | {fmt(o.get('episodes'))} |"
            )
        if ref_pairs:
            lines += [
                "",
                "The reference row against each reference agent, on the same episodes "
                "(the agent's one run paired with every training seed of the row):",
                "",
            ]
            for agent, p in ref_pairs.items():
                r = {f"ds_diff_{k}": p[k] for k in PAIRED}
                lines.append(
                    f"- DS − {agent}: {diff_text(r)} ({p['n_pairs']} pairs) → "
                    f"{verdict_text(p['verdict'], p['n_seeds'], 'row', agent)}"
                )
    if notes:
        lines += [
            "",
            f"Skipped jobs (failed or unfinished; `{command}` runs only these again):",
            "",
        ] + [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def _pct(v: Any) -> float | None:
    return None if v is None else 100 * float(v)
