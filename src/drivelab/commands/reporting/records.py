"""Job records: beside every table, what exactly it was computed from.

``<file>_jobs.json`` (``<file>_jobs.json.gz`` past 1 MB) holds, for one table, every job
it read and, of each, only what it read, in the order the report read them (sorted by job
folder)::

    {
     "format": "drivelab-report-jobs/1",
     "kind": "ablation", "scale": "small", "sweep": "tex_table4.yaml", "table": "table4",
     "notes": [...],                      # the skipped jobs the Markdown lists
     "references": {agent: {"overall": {...}, "episodes": [...]}},   # where the table shows them
     "jobs": [
      {"job": "<folder under the runs dir>", "experiment": ..., "seed": ...,
       "overrides": {<the keys the table selects on>},
       "overall": {"driving_score", "success_rate", "multi_ability", "episodes"},
       "episodes": [{scenario, seed, driving_score, success, route_completion, crashed}],
       ...the numbers of its metrics paths, nested as in result.json (``openloop.overall.fde``),
       "per_ability" (abilities tables), "<metric>" (specialization tables),
       "per_scenario" (tables with ``scenarios:``), "variants": {name: the same},
       "files": {"probe.json": {...}}  # a ``metrics:`` entry's ``file``
      }, ...]
    }

A table extended with later runs (``--with-records``, :func:`merge`) also has ``"added"``:
one ``{"runs": <folder>, "jobs": <count>}`` per merge, in order.

Floats are rounded to 10 significant digits, keys sorted, one job a line. The table is a
function of its record and its spec: :func:`read_records` gives back the results, the
reference rows, the notes and the scale, and the report's builders make the same table
from them (``python -m drivelab.report sweeps/<study>.yaml --from-records docs/results``).
"""

from __future__ import annotations

import gzip
import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from drivelab.commands.reporting.jobs import TOP_KEYS, matches, path_keys, select, selection
from drivelab.errors import DrivelabError

FORMAT = "drivelab-report-jobs/1"
MAX_PLAIN_BYTES = 1_000_000  # larger records are written gzipped
OVERALL = ("driving_score", "success_rate", "multi_ability", "episodes")
REFERENCE_OVERALL = ("driving_score", "success_rate", "multi_ability", "crash_rate", "episodes")
SCENARIO_KEYS = ("driving_score", "success_rate", "crash_rate", "episodes")
CLOSED_LOOP_KINDS = ("ablation", "curve")


def records_path(csv: Path) -> Path:
    """``<file>_jobs.json`` beside ``<file>.csv``."""
    return csv.with_name(f"{csv.stem}_jobs.json")


def rounded(x: Any) -> Any:
    """``x`` with every float rounded to 10 significant digits (NaN and inf: None)."""
    if isinstance(x, bool) or x is None or isinstance(x, (int, str)):
        return x
    if isinstance(x, float):
        return float(f"{x:.10g}") if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): rounded(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [rounded(v) for v in x]
    return x


def _entries(spec: dict) -> list[dict]:
    """Every selection of a table: its rows, its reference, both sides of its contrasts."""
    entries = [e for e in spec.get("rows", ()) if isinstance(e, dict)]
    if isinstance(spec.get("reference"), dict) and spec["kind"] != "curve":
        entries.append(spec["reference"])
    for c in spec.get("contrasts") or ():
        if isinstance(c, dict):
            entries += [c[s] for s in ("a", "b") if isinstance(c.get(s), dict)]
    return entries


def used_jobs(results: list[dict], spec: dict) -> list[dict]:
    """The jobs a table reads, in the results' order."""
    if spec["kind"] == "curve":
        param, base = spec["param"], spec.get("baseline")
        return [
            r
            for r in select(results, spec)
            if param in r.get("overrides", {}) or (base is not None and matches(r, base["select"]))
        ]
    selections = [selection(e) for e in _entries(spec)]
    return [r for r in results if any(matches(r, s) for s in selections)]


def _override_keys(spec: dict) -> set[str]:
    keys = {k for e in _entries(spec) for k in selection(e)}
    if spec["kind"] == "curve":
        keys |= set(selection(spec)) | {spec["param"]}
        keys |= set((spec.get("baseline") or {}).get("select", {}))
    return keys - set(TOP_KEYS)


def _copy_path(src: dict[str, Any], path: str, dst: dict[str, Any]) -> None:
    """Copy into ``dst`` the nodes ``path`` walks in ``src`` (dicts as far as they go,
    then the leaf), so that looking ``path`` up in ``dst`` gives what it gives in ``src``."""
    keys = path_keys(src, path)
    node: Any = src
    for k in keys:
        node = node[k]
        if isinstance(node, dict):
            dst = dst.setdefault(k, {})
        else:
            dst[k] = node
            return


def _body(r: dict[str, Any], spec: dict) -> dict[str, Any]:
    """What a table reads of one job's result (or of one of its variants)."""
    kind, out = spec["kind"], {}
    if isinstance(r.get("overall"), dict):
        out["overall"] = {k: r["overall"][k] for k in OVERALL if k in r["overall"]}
    closed = kind in CLOSED_LOOP_KINDS and spec.get("closed_loop", True)
    if closed and isinstance(r.get("episodes"), list):
        out["episodes"] = r["episodes"]
    scenarios = spec.get("scenarios")
    if scenarios and isinstance(r.get("per_scenario"), dict):
        per = r["per_scenario"]
        out["per_scenario"] = {
            s: {k: per[s][k] for k in SCENARIO_KEYS if k in per[s]} for s in scenarios if s in per
        }
    elif scenarios and "per_scenario" in r:
        out["per_scenario"] = r["per_scenario"]
    if kind == "abilities" and isinstance(r.get("per_ability"), dict):
        out["per_ability"] = {
            a: {k: t[k] for k in ("success_rate", "episodes") if k in t}
            for a, t in r["per_ability"].items()
            if isinstance(t, dict)
        }
    if kind == "specialization":
        name = str(spec.get("metric", "specialization"))
        if name in r:
            out[name] = r[name]
    for m in spec.get("metrics", ()):
        if not m.get("file"):
            _copy_path(r, str(m["path"]), out)
    return out


def _files(r: dict[str, Any], spec: dict) -> dict[str, Any]:
    """The numbers of the ``metrics:`` entries read from another file of the job's folder."""
    out: dict[str, Any] = {}
    for m in spec.get("metrics", ()):
        name = m.get("file")
        if not name:
            continue
        if "_files" in r:
            side = r["_files"].get(str(name))
        else:
            try:
                side = json.loads((Path(r.get("_dir", ".")) / str(name)).read_text())
            except (OSError, json.JSONDecodeError):
                side = None
        if not isinstance(side, dict):
            out.setdefault(str(name), None)
            continue
        dst = out.get(str(name)) or {}
        _copy_path(side, str(m["path"]), dst)
        out[str(name)] = dst
    return out


def job_record(r: dict[str, Any], spec: dict) -> dict[str, Any]:
    """One job's record: its folder, selection keys, and what the table reads of it."""
    rec: dict[str, Any] = {"job": r.get("_job")}
    for k in TOP_KEYS:
        if k in r:
            rec[k] = r[k]
    rec["seed"] = r.get("seed")
    overrides = r.get("overrides") or {}
    rec["overrides"] = {k: overrides[k] for k in sorted(_override_keys(spec)) if k in overrides}
    rec.update(_body(r, spec))
    variants = sorted({str(e["variant"]) for e in _entries(spec) if e.get("variant") is not None})
    have = r.get("variants") or {}
    if variants and any(v in have for v in variants):
        rec["variants"] = {v: _body(have[v], spec) for v in variants if v in have}
    files = _files(r, spec)
    if files:
        rec["files"] = files
    return rounded(rec)


def reference_record(rep: dict[str, Any], spec: dict) -> dict[str, Any]:
    """What a table reads of a reference row: its overall numbers and, where the table
    pairs its reference row with the agents, its episodes."""
    overall = rep.get("overall") or {}
    rec: dict[str, Any] = {"overall": {k: overall[k] for k in REFERENCE_OVERALL if k in overall}}
    if spec.get("scenarios"):
        per = rep.get("per_scenario") or {}
        rec["per_scenario"] = {
            s: {k: per[s][k] for k in SCENARIO_KEYS if k in per[s]}
            for s in spec["scenarios"]
            if s in per
        }
    if spec.get("reference"):
        rec["episodes"] = rep.get("episodes") or []
    return rounded(rec)


def _dumps(x: Any) -> str:
    return json.dumps(x, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def render(head: dict[str, Any], jobs: Iterable[dict[str, Any]]) -> str:
    """The record file's text: the header keys sorted, then one job a line."""
    lines = ["{"] + [f" {_dumps(k)}: {_dumps(head[k])}," for k in sorted(head)]
    body = [f"  {_dumps(j)}" for j in jobs]
    lines += [' "jobs": ['] + [",\n".join(body)] * bool(body) + [" ]", "}"]
    return "\n".join(lines) + "\n"


def write_records(
    csv: Path,
    sweep: str,
    table: str,
    spec: dict,
    scale: str,
    results: list[dict[str, Any]],
    refs: dict[str, dict[str, Any]] | None,
    notes: list[str],
    added: list[dict[str, Any]] | None = None,
) -> Path:
    """Write the record of the table at ``csv`` (module docstring); returns its path."""
    head: dict[str, Any] = {
        "format": FORMAT,
        "kind": spec["kind"],
        "notes": list(notes),
        "references": {a: reference_record(r, spec) for a, r in (refs or {}).items()},
        "scale": scale,
        "sweep": sweep,
        "table": table,
    }
    if added:
        head["added"] = list(added)
    text = render(head, (job_record(r, spec) for r in used_jobs(results, spec)))
    plain = records_path(csv)
    packed = plain.with_name(plain.name + ".gz")
    data = text.encode()
    if len(data) <= MAX_PLAIN_BYTES:
        packed.unlink(missing_ok=True)
        plain.write_bytes(data)
        return plain
    plain.unlink(missing_ok=True)
    packed.write_bytes(gzip.compress(data, mtime=0))
    return packed


def find_records(csv: Path) -> Path | None:
    """The record beside ``csv`` (plain or gzipped), None without one."""
    plain = records_path(csv)
    packed = plain.with_name(plain.name + ".gz")
    return plain if plain.is_file() else packed if packed.is_file() else None


def read_records(path: Path) -> dict[str, Any]:
    """A record file as ``{"results", "references", "notes", "scale", "sweep", "table",
    "kind"}``: the jobs as the builders take them (each record's ``files`` as ``_files``,
    so nothing is read from a job folder)."""
    data = gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_bytes()
    try:
        rec = json.loads(data)
    except json.JSONDecodeError as exc:
        raise DrivelabError(f"{path}: unreadable job record ({exc}).") from exc
    if rec.get("format") != FORMAT:
        raise DrivelabError(f"{path}: not a job record of format {FORMAT} ({rec.get('format')}).")
    results = [
        {
            **{k: v for k, v in j.items() if k != "files"},
            "_job": j.get("job"),
            "_files": j.get("files") or {},
        }
        for j in rec["jobs"]
    ]
    return {**{k: v for k, v in rec.items() if k != "jobs"}, "results": results}


def merge(
    record: dict[str, Any], runs: dict[str, Any], label: str, path: Path, spec: dict
) -> dict[str, Any]:
    """A committed ``record`` (:func:`read_records`, from ``path``) extended with the jobs of
    later ``runs`` (``results``, ``references``, ``notes``, ``scale`` from the runs folder
    ``label``): more seeds or rows of the same study. A job folder in both is refused: a
    recorded job is a draw already counted, and a rerun of it would count that seed twice."""
    if runs["scale"] != record["scale"]:
        raise DrivelabError(
            f"{path} records scale={record['scale']}, and the runs are scale={runs['scale']}: "
            f"pass --scale {record['scale']}, or runs of that scale."
        )
    have = {r.get("_job") for r in record["results"]}
    both = sorted(str(r["_job"]) for r in runs["results"] if r.get("_job") in have)
    if both:
        raise DrivelabError(
            f"{len(both)} job(s) under {label} are already in the record {path} "
            f"({', '.join(both[:4])}{', ...' if len(both) > 4 else ''}): pass --runs a folder "
            "of new jobs only (other seeds or rows), or report without --with-records."
        )
    new = list(runs["results"])
    count = len(used_jobs(new, spec))
    added = [{"runs": label, "jobs": count}] if count else []  # "0 added" says nothing
    return {
        **record,
        "results": sorted([*record["results"], *new], key=lambda r: str(r.get("_job"))),
        "references": runs["references"] or record["references"],
        "notes": [*record["notes"], *runs["notes"]],
        "added": [*record.get("added", []), *added],
    }
