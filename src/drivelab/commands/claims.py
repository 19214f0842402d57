"""``python -m drivelab.claims`` (``make claims``): the papers' claims against drivelab's tables.

Every installed plugin's config folder (``drivelab.conf``) may hold ``claims/<paper>.yaml``:
one entry per ordering or effect a paper's tables claim, with the paper's numbers for the
two sides ``a`` and ``b`` and the committed table (under ``docs/results/``) whose row holds
drivelab's estimate of ``a - b``. This writes ``docs/claims.md`` and ``docs/claims.csv``.

Per claim (``claims/*.yaml`` keys in brackets):

- the paper's effect ``paper.a - paper.b`` and its sign (the claimed direction);
- drivelab's estimate: ``evidence.kind: paired`` (default) reads ``<metric>_diff_mean`` and
  the Student-t interval over the per-seed paired means (``<metric>_diff_seed_ci_low/high``
  where the table has a bootstrap beside it, else ``<metric>_diff_ci_low/high``) and its
  seeds (``<metric>_diff_n_seeds``, else ``n_seeds``) from the ``evidence.row`` of
  ``evidence.file``; ``evidence.sign: -1`` when the file's difference is ``b - a``.
  ``kind: unpaired`` compares two rows' ``<metric>_mean`` / ``<metric>_std`` / ``n_seeds``
  (Welch); ``evidence: null`` (with ``why``) marks a claim never run;
- the two-sided p of that t interval (:func:`drivelab.stats.t_test_from_interval`), and
  Holm's adjustment over the paper's claims that rest on at least
  :data:`drivelab.stats.MIN_SEEDS` seeds (the ones this ledger tests);
- the verdict: ``not run``; ``undecided`` below MIN_SEEDS seeds or where the adjusted p is
  0.05 or more; else ``reproduced`` (drivelab's sign is the paper's) or ``refuted``;
- where undecided: the seeds a paired t test needs to find an effect the paper's size with
  80% power at the Holm-worst level 0.05 / m (:func:`drivelab.stats.seeds_for_power`, at the
  measured per-seed spread; with fewer than two seeds there is none to measure), and their
  cost here, ``(seeds - seeds run) * cost.jobs_per_seed * cost.cpu_hours_per_job``; the
  undecided and never-run rows are ranked by that cost (decisions per CPU hour);
  ``seeds_needed_measured`` is the same at drivelab's own estimate (what deciding the row
  here would take, either way);
- ``evidence.machines`` and ``evidence.revisions`` (code revisions the seeds ran on, default
  1) and the seeds each verdict rests on;
- where the table's job record (``evidence.record``, the report's ``<file>_jobs.json``) and the
  two sides' jobs (``evidence.jobs: {a: <selection>, b: <selection>}``) are given: which noise
  dominates the per-seed spread, ``s^2 = sigma_T^2 + sigma_E^2 / m`` with ``sigma_E^2`` the
  pooled within-seed variance of the paired episode differences, ``m`` episodes per seed and
  ``sigma_T^2`` the training seeds' share (``noise``: ``seeds`` or ``episodes``), and the seeds
  needed with 4x the evaluation episodes per seed (``seeds_needed_4x_episodes``): more
  episodes help where evaluation noise dominates, more seeds where seed noise does.

The verdict reads the paper's effect only for its sign: drivelab's scenarios are not the
papers' benchmarks, so sizes do not compare (docs/claims.md says so).
"""

from __future__ import annotations

import argparse
import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from drivelab import stats
from drivelab.commands.reporting.jobs import matches
from drivelab.commands.reporting.paired import episode_diffs
from drivelab.commands.reporting.records import find_records, read_records
from drivelab.config.cli import report_and_exit
from drivelab.config.tree import CONF_DIR, plugin_searchpath
from drivelab.errors import ConfigError, DrivelabError

DOCS = CONF_DIR.parent / "docs"
RESULTS = DOCS / "results"
ALPHA = 0.05
POWER = 0.8
VERDICTS = ("reproduced", "refuted", "undecided", "not run")
COLUMNS = [
    "paper",
    "id",
    "claim",
    "source",
    "metric",
    "paper_a",
    "paper_b",
    "paper_effect",
    "estimate",
    "ci_low",
    "ci_high",
    "p",
    "p_holm",
    "n_seeds",
    "machines",
    "revisions",
    "scale",
    "evidence",
    "verdict",
    "why",
    "seeds_needed",
    "cpu_hours_needed",
    "seeds_needed_measured",
    "noise",
    "seeds_needed_4x_episodes",
    "rank",
]


@dataclass
class Claim:
    """One ledger row: the YAML entry and what the ledger computed for it."""

    paper: str
    spec: dict[str, Any]
    source_file: Path
    row: dict[str, Any] = field(default_factory=dict)


def claim_files(searchpath: Sequence[str] | None = None) -> list[Path]:
    """``claims/*.yaml`` of every plugin config folder, sorted by path."""
    folders = [p.removeprefix("file://") for p in (searchpath or plugin_searchpath())]
    found = {f for folder in folders for f in Path(folder).glob("claims/*.yaml")}
    return sorted(found)


def _load(path: Path) -> dict[str, Any]:
    try:
        data = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    except Exception as exc:  # noqa: BLE001 - any YAML/IO failure is the same bad file
        raise ConfigError(f"Claims file {path} could not be read: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("claims"), list):
        raise ConfigError(
            f"Claims file {path} must be a mapping with `paper:` and a `claims:` list "
            "(docs/claims.md explains the keys)."
        )
    for key in ("paper",):
        if not data.get(key):
            raise ConfigError(f"Claims file {path} lacks `{key}:`.")
    return data


def _num(value: Any) -> float:
    try:
        return float(value) if value not in (None, "") else math.nan
    except (TypeError, ValueError):
        return math.nan


def _read_row(path: Path, where: dict[str, Any], claim_id: str) -> dict[str, str]:
    if not path.is_file():
        raise ConfigError(f"Claim {claim_id}: evidence file {path} does not exist.")
    with path.open(newline="") as f:
        rows = [
            r for r in csv.DictReader(f) if all(str(r.get(k)) == str(v) for k, v in where.items())
        ]
    if len(rows) != 1:
        raise ConfigError(
            f"Claim {claim_id}: {len(rows)} rows of {path} match {where}; exactly one must."
        )
    return rows[0]


def estimate(spec: dict[str, Any], results: Path) -> dict[str, Any]:
    """drivelab's estimate of ``a - b`` for one claim: mean, t interval, p, seeds."""
    ev = spec["evidence"]
    metric = spec["metric"]
    path = results / ev["file"]
    kind = ev.get("kind", "paired")
    if kind == "paired":
        r = _read_row(path, ev["row"], spec["id"])
        sign = float(ev.get("sign", 1))
        mean = _num(r.get(f"{metric}_diff_mean"))
        seed_stem = f"{metric}_diff_seed_ci"  # beside a bootstrap; alone, the t interval
        stem = seed_stem if f"{seed_stem}_low" in r else f"{metric}_diff_ci"
        lo, hi = _num(r.get(f"{stem}_low")), _num(r.get(f"{stem}_high"))
        n = _num(r.get(f"{metric}_diff_n_seeds", r.get("n_seeds")))
        if sign < 0:
            mean, lo, hi = -mean, -hi, -lo
        n = 0 if math.isnan(n) else int(n)
        test = stats.t_test_from_interval(mean, lo, hi, n)
        return {"estimate": mean, "ci_low": lo, "ci_high": hi, "n_seeds": n, **test}
    if kind == "unpaired":
        a, b = (_read_row(path, ev[side], spec["id"]) for side in ("a", "b"))
        ma, mb = _num(a[f"{metric}_mean"]), _num(b[f"{metric}_mean"])
        sa, sb = _num(a[f"{metric}_std"]), _num(b[f"{metric}_std"])
        na, nb = int(_num(a["n_seeds"])), int(_num(b["n_seeds"]))
        diff, n = ma - mb, min(na, nb)
        out = {"estimate": diff, "n_seeds": n, "ci_low": math.nan, "ci_high": math.nan}
        out.update({"se": math.nan, "sd": math.nan, "p": math.nan})
        if na >= 2 and nb >= 2 and not math.isnan(sa + sb):
            va, vb = sa * sa / na, sb * sb / nb
            se = math.sqrt(va + vb)
            df = (va + vb) ** 2 / (va * va / (na - 1) + vb * vb / (nb - 1)) if se > 0 else 1.0
            half = stats.t_quantile(0.975, df) * se
            p = 2.0 * (1.0 - stats.t_cdf(abs(diff) / se, df)) if se > 0 else 0.0
            # the per-seed spread a paired design of n seeds would need to match this se
            out.update(ci_low=diff - half, ci_high=diff + half, se=se, p=min(1.0, p))
            out["sd"] = se * math.sqrt(n)
        return out
    raise ConfigError(f"Claim {spec['id']}: evidence.kind must be paired or unpaired, not {kind}.")


def noise_split(spec: dict[str, Any], results: Path) -> dict[str, Any] | None:
    """``sigma_T^2``, ``sigma_E^2`` and ``m`` of a paired claim from its job record (module
    docstring); None without ``evidence.record`` / ``evidence.jobs``."""
    ev = spec.get("evidence") or {}
    if not ev.get("record") or not ev.get("jobs"):
        return None
    found = find_records(results / ev["record"])
    if found is None:
        raise ConfigError(
            f"Claim {spec['id']}: no job record beside {results / ev['record']} "
            "(the report writes <file>_jobs.json; python -m drivelab.report ...)."
        )
    jobs = read_records(found)["results"]
    sides = [[r for r in jobs if matches(r, ev["jobs"][side])] for side in ("a", "b")]
    per_seed = [d for d in episode_diffs(*sides).values() if len(d) >= 2]
    if len(per_seed) < 2:
        return None
    within = sum(float(np.var(d, ddof=1)) * (len(d) - 1) for d in per_seed)
    sigma_e2 = within / sum(len(d) - 1 for d in per_seed)
    m = float(np.mean([len(d) for d in per_seed]))
    s2 = float(np.var([np.mean(d) for d in per_seed], ddof=1))
    return {"sigma_t2": max(0.0, s2 - sigma_e2 / m), "sigma_e2": sigma_e2, "m": m}


def _validate(spec: dict[str, Any], path: Path) -> None:
    for key in ("id", "claim", "source", "metric", "paper"):
        if key not in spec:
            raise ConfigError(f"Claim {spec.get('id', '?')} in {path} lacks `{key}:`.")
    paper = spec["paper"]
    if not isinstance(paper, dict) or not {"a", "b"} <= set(paper):
        raise ConfigError(f"Claim {spec['id']} in {path}: `paper:` needs `a:` and `b:`.")
    if spec.get("evidence") is None and not spec.get("why"):
        raise ConfigError(f"Claim {spec['id']} in {path}: a claim never run needs `why:`.")
    for key in ("machines", "revisions"):
        n = (spec.get("evidence") or {}).get(key, 1)
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigError(
                f"Claim {spec['id']} in {path}: `evidence.{key}: {n!r}` must be a whole "
                "number of at least 1 (how many the seeds ran on)."
            )


def ledger(files: Sequence[Path], results: Path = RESULTS) -> list[dict[str, Any]]:
    """One row (:data:`COLUMNS`) per claim of every file, verdicts decided per paper."""
    rows: list[dict[str, Any]] = []
    seen: set[str] = set()
    for path in files:
        data = _load(path)
        paper_rows = []
        for spec in data["claims"]:
            _validate(spec, path)
            if spec["id"] in seen:
                raise ConfigError(f"Claim id {spec['id']} appears twice ({path}).")
            seen.add(spec["id"])
            pa, pb = float(spec["paper"]["a"]), float(spec["paper"]["b"])
            ev = spec.get("evidence")
            row: dict[str, Any] = {
                "paper": data["paper"],
                "id": spec["id"],
                "claim": spec["claim"],
                "source": spec["source"],
                "metric": spec["metric"],
                "paper_a": pa,
                "paper_b": pb,
                "paper_effect": pa - pb,
                "scale": (ev or {}).get("scale", ""),
                "machines": (ev or {}).get("machines", ""),
                "revisions": (ev or {}).get("revisions", 1 if ev else ""),
                "evidence": (ev or {}).get("file", ""),
                "why": spec.get("why", ""),
                "_cost": spec.get("cost") or {},
            }
            if ev is None:
                row.update(verdict="not run", n_seeds=0, estimate=math.nan, p=math.nan)
                row.update(ci_low=math.nan, ci_high=math.nan, sd=math.nan)
            else:
                row.update(estimate(spec, results))
                row["_noise"] = noise_split(spec, results)
            paper_rows.append(row)
        tested = [
            r
            for r in paper_rows
            if r.get("verdict") != "not run" and r["n_seeds"] >= stats.MIN_SEEDS
        ]
        for r, adj in zip(tested, stats.holm([r["p"] for r in tested]), strict=True):
            r["p_holm"] = adj
        m = max(1, len(paper_rows))
        for r in paper_rows:
            _decide(r, m)
        rows.extend(paper_rows)
    undecided = sorted(
        (
            r
            for r in rows
            if r["verdict"] in ("undecided", "not run") and r.get("cpu_hours_needed") is not None
        ),
        key=lambda r: (r["cpu_hours_needed"], r["id"]),
    )
    for k, r in enumerate(undecided, 1):
        r["rank"] = k
    return rows


def _decide(r: dict[str, Any], m: int) -> None:
    """Verdict, and for an undecided row the seeds and CPU hours that would decide it."""
    r.setdefault("p_holm", math.nan)
    if r.get("verdict") == "not run":
        r["seeds_needed"], r["cpu_hours_needed"] = _cost(r, m, have=0)
        return
    if r["n_seeds"] < stats.MIN_SEEDS:
        r["verdict"] = "undecided"
        r["why"] = r["why"] or f"{r['n_seeds']} seeds (a verdict needs {stats.MIN_SEEDS})"
    elif r["p_holm"] < ALPHA and not math.isnan(r["estimate"]):
        same = math.copysign(1, r["estimate"]) == math.copysign(1, r["paper_effect"])
        r["verdict"] = "reproduced" if same else "refuted"
    else:
        r["verdict"] = "undecided"
        r["why"] = r["why"] or f"Holm-adjusted p {r['p_holm']:.2f} >= {ALPHA}"
    if r["verdict"] == "undecided":
        r["seeds_needed"], r["cpu_hours_needed"] = _cost(r, m, have=r["n_seeds"])
        # the same at drivelab's own estimate: what deciding this row here would take
        r["seeds_needed_measured"] = stats.seeds_for_power(
            r["estimate"], r.get("sd", math.nan), alpha=ALPHA / m, power=POWER
        )
        if r["seeds_needed"] is not None and r["seeds_needed"] <= r["n_seeds"]:
            # seeds enough for the paper's effect, and still undecided: the effect here is
            # smaller than the paper's, so the cost is the one at drivelab's own estimate
            measured = r["seeds_needed_measured"]
            r["seeds_needed"], r["cpu_hours_needed"] = _cost(
                r, m, have=r["n_seeds"], seeds=measured
            )
            count = measured if measured is not None else "no finite number of"
            r["why"] += (
                f"; {r['n_seeds']} seeds would resolve the paper's effect, so drivelab's is "
                f"smaller: at its estimate {count} seeds"
            )
        split = r.get("_noise")
        if split:
            seeds_var, episodes_var = split["sigma_t2"], split["sigma_e2"] / split["m"]
            r["noise"] = "seeds" if seeds_var >= episodes_var else "episodes"
            sd4 = math.sqrt(seeds_var + episodes_var / 4.0)
            r["seeds_needed_4x_episodes"] = stats.seeds_for_power(
                r["paper_effect"], sd4, alpha=ALPHA / m, power=POWER
            )
    else:
        r["seeds_needed"], r["cpu_hours_needed"] = None, None


def _cost(
    r: dict[str, Any], m: int, have: int, seeds: int | None = -1
) -> tuple[int | None, float | None]:
    """Seeds for 80% power at the paper's effect (or ``seeds``, when given) and the CPU hours
    the missing ones cost."""
    sd = r.get("sd", math.nan)
    cost = r["_cost"]
    if math.isnan(sd) and "sd" in cost:  # a never-run claim: the spread assumed in its YAML
        sd = float(cost["sd"])
    n = stats.seeds_for_power(r["paper_effect"], sd, alpha=ALPHA / m, power=POWER)
    if seeds != -1:
        n = seeds
    if n is None or not {"jobs_per_seed", "cpu_hours_per_job"} <= set(cost):
        return n, None
    extra = max(0, n - have) * float(cost["jobs_per_seed"]) * float(cost["cpu_hours_per_job"])
    return n, round(extra + float(cost.get("fixed_cpu_hours", 0.0)) * (have == 0), 2)


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def write(rows: list[dict[str, Any]], out_md: Path, out_csv: Path) -> None:
    """``docs/claims.csv`` (every column) and ``docs/claims.md`` (per paper, then the ranked
    undecided rows)."""
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    with out_csv.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(r.get(k), 4) for k in COLUMNS})
    counts = {v: sum(r["verdict"] == v for r in rows) for v in VERDICTS}
    decided = counts["reproduced"] + counts["refuted"]
    lines = [
        "# Claims ledger: the papers' orderings against drivelab's tables",
        "",
        "Generated by `make claims` (`python -m drivelab.claims`) from each plugin's",
        "`conf/claims/*.yaml` and the committed tables under `docs/results/`; do not edit by",
        "hand. Columns and rules: `drivelab.commands.claims`. Every row's estimate is drivelab's",
        "`a - b` with the Student-t 95% interval over the per-seed paired means; a verdict needs",
        f"at least {stats.MIN_SEEDS} seeds and a Holm-adjusted p below {ALPHA} (Holm over each",
        "paper's tested rows), and then says whether drivelab's sign is the paper's. Effect",
        "sizes do not compare (highway-env stand-ins, not the papers' benchmarks): the paper's",
        f"effect sets only the direction and the power estimate ({POWER:.0%} power at",
        f"{ALPHA} / m, m the paper's rows).",
        "",
        f"**{len(rows)} claims: {counts['reproduced']} reproduced, {counts['refuted']} refuted,"
        f" {counts['undecided']} undecided, {counts['not run']} not run** ({decided} decided).",
        "",
    ]
    for paper in dict.fromkeys(r["paper"] for r in rows):
        lines += [
            f"## {paper}",
            "",
            "| claim | source | paper a − b | drivelab a − b [95% CI] | p (Holm) | seeds"
            " | machines | verdict | to decide |",
            "|---|---|---:|---|---:|---:|---:|---|---|",
        ]
        for r in (r for r in rows if r["paper"] == paper):
            est = (
                f"{_fmt(r['estimate'])} [{_fmt(r['ci_low'])}, {_fmt(r['ci_high'])}]"
                if not math.isnan(r["estimate"])
                else "–"
            )
            holm = _fmt(r["p_holm"], 3) or "not tested"
            p = f"{_fmt(r['p'], 3)} ({holm})" if not math.isnan(r["p"]) else ""
            todo = ""
            if r["verdict"] in ("undecided", "not run"):
                need = r.get("seeds_needed")
                hours = r.get("cpu_hours_needed")
                todo = (
                    f"{need} seeds" + (f", {hours} CPU h" if hours is not None else "")
                    if need
                    else "no spread measured"
                )
                todo = f"{r['why']}; {todo}" if r["why"] else todo
                if r.get("noise"):
                    todo += (
                        f" ({r['noise']} noise dominates; with 4x the episodes"
                        f" {r['seeds_needed_4x_episodes']} seeds)"
                    )
            runs_on = f"{r['machines']}"
            if isinstance(r["revisions"], int) and r["revisions"] > 1:
                runs_on += f" ({r['revisions']} revisions)"
            lines.append(
                f"| {r['claim']} ({r['id']}) | {r['source']} | {_fmt(r['paper_effect'])} | {est}"
                f" | {p} | {r['n_seeds'] or ''} | {runs_on} | **{r['verdict']}** | {todo} |"
            )
        lines.append("")
    ranked = sorted((r for r in rows if r.get("rank")), key=lambda r: r["rank"])
    if ranked:
        lines += [
            "## Undecided and never-run rows, cheapest decision first",
            "",
            "Seeds for 80% power at the paper's effect (at drivelab's own estimate in the last",
            "column), the seeds already run, and the CPU hours the missing ones cost here.",
            "",
            "| rank | claim | verdict | seeds needed (have) | CPU hours here"
            " | seeds at drivelab's estimate |",
            "|---:|---|---|---:|---:|---:|",
        ]
        lines += [
            f"| {r['rank']} | {r['id']} | {r['verdict']} | {r['seeds_needed']} ({r['n_seeds']}) |"
            f" {r['cpu_hours_needed']} | {_fmt(r.get('seeds_needed_measured'))} |"
            for r in ranked
        ]
        lines.append("")
    out_md.write_text("\n".join(lines))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m drivelab.claims",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--results", type=Path, default=RESULTS, help="the committed tables")
    parser.add_argument("--out", type=Path, default=DOCS, help="folder for claims.md/.csv")
    args = parser.parse_args(argv)
    try:
        files = claim_files()
        if not files:
            raise ConfigError("No plugin ships claims/*.yaml: is drivelab set up (make setup)?")
        rows = ledger(files, args.results)
        write(rows, args.out / "claims.md", args.out / "claims.csv")
    except DrivelabError as exc:
        report_and_exit(exc)
    counts = {v: sum(r["verdict"] == v for r in rows) for v in VERDICTS}
    print(f"{len(rows)} claims: " + ", ".join(f"{n} {v}" for v, n in counts.items()))
    print(f"wrote {args.out / 'claims.md'} and {args.out / 'claims.csv'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
