"""``python -m drivelab.report sweeps/<study>.yaml [--scale small]``: a study's tables and figures.

The report step only reads: every job of a sweep wrote its own ``result.json``
(:mod:`drivelab.pipeline`); this collects them (and the reference rows under
``<sweep dir>/references/<agent>/eval.json``), and writes what the study's ``report:`` section
asks for into its ``out`` folder. Failed or unfinished jobs are skipped with a visible note,
and running it again rewrites the same files, so it can follow a study while it runs.

``report.tables`` entries (one CSV + Markdown each):

- ``kind: ablation`` -- one row per entry of ``rows`` in that order, mean +- std over seeds
  of DS, SR and Multi-Ability (TEX-Drive Table 4), the paper's numbers beside them;
- ``kind: abilities`` -- success per ability and their mean (Table 2);
- ``kind: specialization`` -- routing entropy, temporal persistence, utilisation entropy
  (Table 3, :mod:`drivelab.eval.routing`);
- ``kind: curve`` -- one row per value of ``param`` (a swept override), a CSV and a PNG
  with one curve per entry of ``curves`` (TEX-Drive Fig. 3).

``report.routing_figures`` draws Fig. 4 (:mod:`drivelab.eval.figures`).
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

from drivelab.errors import DrivelabError

METRICS = {"ds": "driving_score", "sr": "success_rate", "ma": "multi_ability"}
PERCENT = {"sr", "ma"}  # rates are fractions in result.json; the paper prints percent


def load_results(runs: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """All ``result.json`` under ``runs``, and one note per job folder that has none."""
    results, notes = [], []
    for status in sorted(runs.rglob("status.json")):
        job = status.parent
        if "references" in job.relative_to(runs).parts:
            continue
        result = job / "result.json"
        if result.is_file():
            try:
                results.append({**json.loads(result.read_text()), "_dir": str(job)})
            except json.JSONDecodeError as exc:
                notes.append(f"{job}: unreadable result.json ({exc}); skipped")
            continue
        try:
            state = json.loads(status.read_text())
        except json.JSONDecodeError:
            state = {"status": "unreadable status.json"}
        why = state.get("error") or state.get("status", "?")
        notes.append(f"{job}: no result.json ({why}); skipped")
    return results, notes


def _matches(result: dict[str, Any], select: dict[str, Any]) -> bool:
    for key, want in select.items():
        have = (result.get(key) if key in ("experiment", "temporal", "planner")
                else result.get("overrides", {}).get(key))
        if str(have) != str(want):
            return False
    return True


def _metric_values(rows: list[dict[str, Any]], short: str) -> list[float]:
    scale = 100.0 if short in PERCENT else 1.0
    return [scale * float(r["overall"][METRICS[short]]) for r in rows]


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    s = pd.Series(list(values), dtype=float)
    std = float(s.std(ddof=1)) if len(s) > 1 else float("nan")
    return float(s.mean()) if len(s) else float("nan"), std


def _select(results: list[dict], entry: dict) -> list[dict]:
    select = dict(entry.get("select", {}))
    if "experiment" in entry and "experiment" not in select:
        select["experiment"] = entry["experiment"]
    return [r for r in results if _matches(r, select)]


def ablation_table(results: list[dict], spec: dict) -> pd.DataFrame:
    """Table 4: the spec's rows in order, mean +- std over seeds, the paper's numbers beside."""
    out = []
    for entry in spec["rows"]:
        runs = _select(results, entry)
        row = {k: entry[k] for k in spec.get("label_columns", []) if k in entry}
        for short in METRICS:
            row[f"{short}_mean"], row[f"{short}_std"] = _mean_std(_metric_values(runs, short))
        row["n_seeds"] = len(runs)
        for short, value in (entry.get("paper") or {}).items():
            row[f"paper_{short}"] = value
        out.append(row)
    return pd.DataFrame(out)


def abilities_table(results: list[dict], spec: dict) -> pd.DataFrame:
    """Table 2: success rate (percent) per ability and their mean, mean over seeds."""
    from drivelab.sim.base import ABILITIES

    out = []
    for entry in spec["rows"]:
        runs = _select(results, entry)
        row = {k: entry[k] for k in spec.get("label_columns", []) if k in entry}
        for ability in ABILITIES:
            vals = [100 * r["per_ability"][ability]["success_rate"] for r in runs
                    if ability in r.get("per_ability", {})]
            row[ability], row[f"{ability}_std"] = _mean_std(vals)
        row["mean"], row["mean_std"] = _mean_std(_metric_values(runs, "ma"))
        row["n_seeds"] = len(runs)
        out.append(row)
    return pd.DataFrame(out)


def specialization_table(results: list[dict], spec: dict) -> pd.DataFrame:
    """Table 3: routing entropy, temporal persistence, utilisation entropy (mean over seeds)."""
    out = []
    for entry in spec["rows"]:
        runs = [r for r in _select(results, entry) if r.get("specialization")]
        row = {k: entry[k] for k in spec.get("label_columns", []) if k in entry}
        for key in ("routing_entropy", "temporal_persistence", "utilization_entropy"):
            row[f"{key}_mean"], row[f"{key}_std"] = _mean_std(
                [r["specialization"][key] for r in runs])
        row["n_seeds"] = len(runs)
        for key, value in (entry.get("paper") or {}).items():
            row[f"paper_{key}"] = value
        out.append(row)
    return pd.DataFrame(out)


def curve_table(results: list[dict], spec: dict) -> pd.DataFrame:
    """One row per value of the swept ``param``, the same metric columns as Table 4."""
    param = spec["param"]
    runs = []
    for r in _select(results, spec):
        if param in r.get("overrides", {}):
            runs.append(r)
        elif "baseline" in spec and _matches(r, spec["baseline"]["select"]):
            # the shared point of both curves (e.g. K2 = 3, K3 = 2) was run once, by the other
            # sweep: count it at the baseline value
            runs.append({**r, "overrides": {**r["overrides"],
                                            param: str(spec["baseline"]["value"])}})
    values = sorted({r["overrides"][param] for r in runs}, key=lambda v: float(v))
    out = []
    for value in values:
        group = [r for r in runs if r["overrides"].get(param) == value]
        row = {spec.get("column", param): float(value) if "." in value else int(value)}
        for short in METRICS:
            row[f"{short}_mean"], row[f"{short}_std"] = _mean_std(_metric_values(group, short))
        row["n_seeds"] = len(group)
        out.append(row)
    return pd.DataFrame(out)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return "–" if math.isnan(value) else f"{value:.2f}"
    return str(value)


def load_references(runs: Path) -> dict[str, dict[str, Any]]:
    """``{agent: eval.json}`` of the study's reference rows (``<runs>/references/<agent>/``)."""
    refs = {}
    for path in sorted((runs / "references").glob("*/eval.json")):
        try:
            refs[path.parent.name] = json.loads(path.read_text())
        except json.JSONDecodeError:
            continue
    return refs


def to_markdown(df: pd.DataFrame, title: str, notes: Sequence[str], command: str,
                refs: dict[str, dict[str, Any]] | None = None) -> str:
    lines = [f"# {title}", "", f"Made by `{command}`.", ""]
    lines.append("| " + " | ".join(df.columns) + " |")
    lines.append("|" + "---|" * len(df.columns))
    for _, row in df.iterrows():
        lines.append("| " + " | ".join(_fmt(v) for v in row.tolist()) + " |")
    if refs:
        lines += ["", "Reference rows (same evaluation seeds, one run each):", "",
                  "| agent | DS | SR % | Multi-Ability % | crash % | episodes |",
                  "|---|---|---|---|---|---|"]
        for agent, r in refs.items():
            o = r["overall"]
            lines.append(f"| {agent} | {o['driving_score']:.2f} | {100 * o['success_rate']:.1f} "
                         f"| {100 * o['multi_ability']:.1f} | {100 * o['crash_rate']:.1f} "
                         f"| {o['episodes']} |")
    if notes:
        lines += ["", "Skipped jobs:", ""] + [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def plot_curves(tables: dict[str, pd.DataFrame], spec: dict, path: Path) -> None:
    """Fig. 3: DS (mean +- std over seeds) against each swept hyper-parameter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for name, style in zip(spec["curves"], ("o-", "s-", "^-"), strict=False):
        df = tables[name]
        if df.empty:
            continue
        x = df.columns[0]
        ax.errorbar(df[x], df["ds_mean"], yerr=df["ds_std"].fillna(0), fmt=style,
                    capsize=3, label=spec["curves"][name])
    ax.set_xlabel(spec.get("xlabel", "value"))
    ax.set_ylabel("Driving Score")
    ax.set_title(spec.get("title", ""))
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _folder(name: str, out: Path | None, root: Path) -> Path:
    """``root/<name>``, or ``out/<last part of name>`` when the caller redirects the output."""
    return out / Path(name).name if out is not None else root / name


BUILDERS = {"ablation": ablation_table, "abilities": abilities_table,
            "specialization": specialization_table, "curve": curve_table}


def report(study: Path, scale: str, runs: Path | None = None, out: Path | None = None,
           root: Path = Path(".")) -> dict[str, Path]:
    """Build every table and figure ``study``'s ``report:`` section lists; return the paths."""
    if not study.is_file():
        raise DrivelabError(f"{study} does not exist: pass a sweep file from sweeps/.")
    node = OmegaConf.load(study).get("report")
    spec = OmegaConf.to_container(node, resolve=False) if node is not None else {}
    if not spec:
        raise DrivelabError(f"{study} has no `report:` section, so there is nothing to report.")
    runs = runs or root / str(spec["runs"]).replace("{scale}", scale)
    if not runs.is_dir():
        raise DrivelabError(f"No runs at {runs}: run the study first (its make target), "
                            f"or pass --runs DIR.")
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
        md.write_text(to_markdown(df, title, notes, command, with_refs))
        written[name] = csv
    if "figure" in spec:
        fspec = spec["figure"]
        folder = _folder(fspec["out"], out, root)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / fspec.get("file", "curves.png")
        plot_curves(tables, fspec, path)
        written["figure"] = path
    if "routing_figures" in spec:
        from drivelab.eval.figures import routing_figures

        fspec = spec["routing_figures"]
        folder = _folder(fspec["out"], out, root)
        written.update(routing_figures(results, fspec, folder))
    for note in notes:
        print(f"drivelab.report: {note}", file=sys.stderr)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m drivelab.report", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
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
