"""``python -m drivelab.report sweeps/<study>.yaml [--scale small]``: a study's tables and figures.

The report step only reads: every job of a sweep wrote its own ``result.json``
(:mod:`drivelab.commands.pipeline`); this collects them (and the reference rows under
``<sweep dir>/references/<agent>/eval.json``), and writes what the study's ``report:`` section
asks for into its ``out`` folder. Failed or unfinished jobs are skipped with a visible note,
and running it again rewrites the same files, so it can follow a study while it runs.

``report.tables`` entries (one CSV + Markdown + job record each):

- ``kind: ablation`` -- one row per entry of ``rows`` in that order, mean +- std over seeds
  of DS, SR and Multi-Ability (TEX-Drive Table 4), the paper's numbers beside them, and of
  any ``metrics: [{column, path, scale}]`` read from result.json (e.g. ``val.val/ade``;
  ``file: probe.json`` reads that JSON of the job's folder instead);
- ``kind: abilities`` -- success per ability and their mean (Table 2); a row's
  ``paper: {<ability>: .., mean: ..}`` adds ``paper_<ability>`` (in the order of
  :data:`drivelab.sim.base.ABILITIES`) and ``paper_mean`` after ``n_seeds``;
- ``kind: specialization`` -- routing entropy, temporal persistence, utilisation entropy
  (Table 3): the numbers of the ``drivelab.metrics`` plugin ``metric`` (default
  ``specialization``, plugin drivelab-tex) that each job's result.json holds by its name;
- ``kind: curve`` -- one row per value of ``param`` (a swept override), a CSV and a PNG
  with one curve per entry of ``curves`` (TEX-Drive Fig. 3).

``report.routing_figures`` draws Fig. 4 (:mod:`drivelab.eval.figures`). Any table: ``digits``
(decimals of the Markdown cells). Ablation tables: ``closed_loop: false`` for open-loop jobs
(only the ``metrics`` columns, no paired DS), and a row's ``variant: <name>`` selects that
inference variant of its jobs (``result.json`` ``variants``, ``eval.variants``). Ablation and
curve tables: ``scenarios: [<scenario>, ...]`` computes the table from those scenarios alone
(jobs that drove several setups in one evaluation, e.g. STF-SAC's obstacle setups): DS, SR,
crash rate and episodes from the jobs' ``per_scenario`` tables (episode-weighted), MA the
mean over those scenarios' abilities of their success, and every paired difference (the
reference column, the contrasts, the reference agents) on those scenarios' episodes only.

Statistics (:mod:`drivelab.stats`), appended after those columns so that nothing reading the
old ones changes: every mean over training seeds ``<m>_mean`` (``<ability>``, ``mean`` in
Table 2) has its ddof-1 std ``<m>_std`` and a Student-t 95% interval over the seeds
``<m>_ci_low``, ``<m>_ci_high`` (NaN with one seed). A rate pooled over episodes (SR; each
ability's success in Table 2) also gets the Wilson 95% interval over all episodes of all
seeds, ``<m>_wilson_low``, ``<m>_wilson_high`` (percent, like the means; ``n_episodes``
counts them).

Paired differences. Ablation and curve tables with a ``reference:`` (a row's selection, e.g.
``{experiment: tex_table4/ktp_emoe}``; for a curve ``{value: 3}``) compare the reference
with every other row on the same training seeds and evaluation episodes (``episodes`` of
``result.json``; for an older job, its ``eval.json``): per pair ``d = DS_ref - DS_row``,
``ds_diff_mean`` (mean over seeds of the per-seed mean d), ``ds_diff_ci_low/high`` (a
two-stage bootstrap: training seeds resampled with replacement, then episodes within each
drawn seed; ``bootstrap: {resamples: 10000, seed: 0}`` by default, so the report is
reproducible; a description of the spread, it decides nothing), ``ds_diff_seed_ci_low/high``
(the paired Student-t 95% interval over the per-seed mean differences,
:func:`drivelab.stats.paired_t`), ``ds_diff_n_pairs``, ``ds_diff_n_seeds``,
``ds_diff_significant``, then ``ds_diff_seed_p`` (the t test's two-sided p) and
``ds_diff_verdict``; blank on the reference row. The verdict rule
(:func:`drivelab.stats.seed_verdict`): ``a > b`` (here: reference > row) where the seed-level
t interval lies above 0, ``a < b`` where it lies below, with at least
:data:`drivelab.stats.MIN_SEEDS` (5) paired seeds; otherwise ``undecided`` (the Markdown says
why: "undecided (3 seeds < 5)", or the interval includes 0). ``ds_diff_significant`` is True
exactly where the verdict is not ``undecided``. The Markdown shows ``mean ± std [CI]`` cells,
the paired cells (bootstrap, seed t, verdict) and, under the table, one line per decided
difference and the list of the undecided ones. An ablation table's ``contrasts:`` (a list of
``{label, a: <selection>, b: <selection>}``) adds the same paired comparison between two
other rows, ``DS_a - DS_b`` (one component against another with the rest fixed, e.g. KTP
against TP), under the table and in ``<file>_contrasts.csv`` (columns ``contrast``,
``n_seeds_a``, ``n_seeds_b``, the ``ds_diff_*`` above), and pairs the table's ``metrics:``
columns (only those named in ``contrast_metrics: [fde, tr]`` where given) by training seed:
``<m>_diff_mean``, ``<m>_diff_ci_low/high`` (Student-t over the per-seed differences: these
are one number per job), ``<m>_diff_n_seeds``, ``<m>_diff_significant`` (the same rule),
and, last, ``<m>_diff_seed_p`` and ``<m>_diff_verdict`` for every paired column. Where the
study has reference rows, ``<file>_references.csv`` holds the reference row minus each
agent (``agent`` and the ``ds_diff_*`` columns; the agent's one run paired with each seed).

Job records. Beside every table ``<file>_jobs.json`` records what it was computed from: per
job its folder, selection keys and seed, the ``overall`` numbers, the per-episode records,
and every other field the table reads, plus the reference rows and the skipped-job notes
(:mod:`drivelab.commands.reporting.records` gives the format). ``--from-records DIR`` makes
the tables again from the records alone, no runs needed: the record of each table is read
from ``DIR/<last part of its out>/<file>_jobs.json`` (``docs/results`` holds the committed
ones), the tables are written where ``--out`` says (default: their ``out``), e.g.
``python -m drivelab.report sweeps/tex_table4.yaml --from-records docs/results --out /tmp/t``;
the scale in titles and commands is the record's (``--scale`` is not read); tables without
a record are skipped with a note, and the routing figures need the runs.

More seeds or rows later. ``--runs NEW --with-records DIR`` makes each table from its
committed record under ``DIR`` plus the jobs of ``NEW`` (a run folder of the same study with
only new jobs, e.g. ``python -m drivelab.pipeline ... 'seed=5,6,7'`` into a fresh
``hydra.sweep.dir``), so a study grows by the seeds a claim needs without re-running what is
recorded. A job folder in both is refused (a seed counted twice); the merged record lists
what was added (``"added"``) and the Markdown says so under its "Made by" line. Tables
without a record under ``DIR`` are not made, nor are the routing figures (a note says so).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd
from omegaconf import OmegaConf

from drivelab.commands.reporting import records
from drivelab.commands.reporting.jobs import (  # noqa: F401 -- the module's public names
    episode_records,
    load_references,
    load_results,
)
from drivelab.commands.reporting.markdown import to_markdown
from drivelab.commands.reporting.paired import (  # noqa: F401 -- the module's public names
    PAIRED,
    contrasts,
    paired_ds,
)
from drivelab.commands.reporting.tables import BUILDERS, reference_pairs, scoped_refs
from drivelab.config import read_yaml
from drivelab.config.cli import report_and_exit
from drivelab.errors import ConfigFileError, DrivelabError
from drivelab.files import expect_file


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


def _record_of(tspec: dict, folder: Path, root: Path) -> Path | None:
    """The job record of table ``tspec`` under ``folder`` (like docs/results), None without."""
    return records.find_records(
        _folder(tspec["out"], folder, root) / f"{tspec.get('file', 'table')}.csv"
    )


def _write_table(
    name: str,
    tspec: dict,
    source: dict[str, Any],
    folder: Path,
    command: str,
    sweep: str,
) -> tuple[pd.DataFrame, dict[str, Path]]:
    """One table's CSV, Markdown, companions (references, contrasts) and job record, from
    ``source`` (``results``, ``references``, ``notes``, ``scale``)."""
    results, refs, notes, scale = (source[k] for k in ("results", "references", "notes", "scale"))
    df = BUILDERS[tspec["kind"]](results, tspec)
    folder.mkdir(parents=True, exist_ok=True)
    csv = folder / f"{tspec.get('file', 'table')}.csv"
    df.to_csv(csv, index=False, float_format="%.4f")
    written = {name: csv}
    added = source.get("added") or []
    title = f"{tspec.get('title', name)} (scale={scale})"
    with_refs = refs if tspec["kind"] in ("ablation", "curve") and refs else None
    digits = int(tspec.get("digits", 2 if tspec["kind"] == "specialization" else 1))
    ref_pairs = reference_pairs(results, tspec, with_refs) if with_refs else None
    shown = scoped_refs(with_refs, tspec) if with_refs else None
    csv.with_suffix(".md").write_text(
        to_markdown(df, title, notes, command, shown, digits, ref_pairs, added)
    )
    if ref_pairs:
        extra = csv.with_name(f"{csv.stem}_references.csv")
        rows = [
            {"agent": a, **{f"ds_diff_{k}": v[k] for k in PAIRED}} for a, v in ref_pairs.items()
        ]
        pd.DataFrame(rows).to_csv(extra, index=False, float_format="%.4f")
        written[f"{name}_references"] = extra
    if df.attrs.get("contrasts"):
        extra = csv.with_name(f"{csv.stem}_contrasts.csv")
        pd.DataFrame(df.attrs["contrasts"]).to_csv(extra, index=False, float_format="%.4f")
        written[f"{name}_contrasts"] = extra
    written[f"{name}_jobs"] = records.write_records(
        csv, sweep, name, tspec, scale, results, with_refs, notes, added
    )
    return df, written


def report(
    study: Path,
    scale: str,
    runs: Path | None = None,
    out: Path | None = None,
    root: Path = Path("."),
    from_records: Path | None = None,
    with_records: Path | None = None,
) -> dict[str, Path]:
    """Build every table and figure ``study``'s ``report:`` section lists; return the paths.
    With ``from_records`` (a folder like ``docs/results``), from the tables' job records
    instead of the runs; with ``with_records``, from those records plus the runs' new jobs
    (module docstring)."""
    if from_records is not None and with_records is not None:
        raise DrivelabError(
            "--from-records makes the tables from the records alone and --with-records adds "
            "runs to them: pass one of the two."
        )
    expect_file(study, "Study file", "pass a sweep file from sweeps/.", ConfigFileError)
    node = read_yaml(study, "Study file").get("report")
    spec = OmegaConf.to_container(node, resolve=False) if node is not None else {}
    if not spec:
        raise DrivelabError(f"{study} has no `report:` section, so there is nothing to report.")
    skipped: list[str] = []
    if from_records is None:
        runs = runs or root / str(spec["runs"]).replace("{scale}", scale)
        if not runs.is_dir():
            raise DrivelabError(
                f"No runs at {runs}: run the study first (its make target), or pass --runs DIR."
            )
        results, notes = load_results(runs)
        study_source = {
            "results": results,
            "references": load_references(runs),
            "notes": notes,
            "scale": scale,
        }
    written: dict[str, Path] = {}
    tables: dict[str, pd.DataFrame] = {}
    for name, tspec in spec.get("tables", {}).items():
        if from_records is None:
            source = study_source
            if with_records is not None:
                found = _record_of(tspec, with_records, root)
                if found is None:  # from the new runs alone it would pass for the study's
                    skipped.append(f"table {name}: no job record under {with_records}; not made")
                    continue
                recorded = records.read_records(found)
                source = records.merge(recorded, study_source, runs.as_posix(), found, tspec)
        else:
            found = _record_of(tspec, from_records, root)
            if found is None:
                skipped.append(f"table {name}: no job record under {from_records}; not made")
                continue
            source = records.read_records(found)
        command = spec.get("command", f"python -m drivelab.report {study}")
        command = command.replace("{scale}", source["scale"])
        df, files = _write_table(
            name, tspec, source, _folder(tspec["out"], out, root), command, study.name
        )
        tables[name] = df
        written.update(files)
    recorded = from_records if from_records is not None else with_records
    if recorded is not None and not tables:
        raise DrivelabError(
            f"No job record of any table of {study} under {recorded} "
            f"(<folder>/<file>_jobs.json): run the study's report from its runs first."
        )
    if "figure" in spec:
        fspec = spec["figure"]
        if all(c in tables for c in fspec["curves"]):
            folder = _folder(fspec["out"], out, root)
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / fspec.get("file", "curves.png")
            plot_curves(tables, fspec, path)
            written["figure"] = path
        else:
            skipped.append("figure: not every curve's table was made; not drawn")
    if "routing_figures" in spec:
        if with_records is not None:
            skipped.append("routing_figures: drawn from a study's runs, not added runs; not drawn")
        elif from_records is None:
            # local (import cost): matplotlib's pyplot, as in plot_curves
            from drivelab.eval.figures import routing_figures

            fspec = spec["routing_figures"]
            folder = _folder(fspec["out"], out, root)
            written.update(routing_figures(results, fspec, folder))
        else:
            skipped.append("routing_figures: they need the runs (routing traces); not drawn")
    if from_records is None:
        _print_notes(study_source["notes"], spec, scale, study, runs)
    for note in skipped:
        print(f"drivelab.report: {note}", file=sys.stderr)
    return written


def _print_notes(notes: list[str], spec: dict, scale: str, study: Path, runs: Path) -> None:
    """The skipped jobs on stderr, each under ``runs`` (the tables name them relative to it)."""
    command = spec.get("command", f"python -m drivelab.report {study}").replace("{scale}", scale)
    for note in notes:
        print(f"drivelab.report: {runs}/{note}", file=sys.stderr)
    if notes:
        print(
            f"drivelab.report: {len(notes)} job(s) without a result (above). Running the "
            f"study again (`{command}`) runs only these: finished jobs are skipped.",
            file=sys.stderr,
        )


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
    parser.add_argument(
        "--from-records",
        type=Path,
        default=None,
        metavar="DIR",
        help="make the tables from their job records under DIR (e.g. docs/results), not the runs",
    )
    parser.add_argument(
        "--with-records",
        type=Path,
        default=None,
        metavar="DIR",
        help="the job records under DIR plus the new jobs of --runs (more seeds or rows)",
    )
    args = parser.parse_args(argv)
    try:
        written = report(
            args.study,
            args.scale,
            args.runs,
            args.out,
            from_records=args.from_records,
            with_records=args.with_records,
        )
    except DrivelabError as exc:
        report_and_exit(exc)
    for name, path in written.items():
        print(f"{name}: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
