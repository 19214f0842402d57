"""A study's jobs: their folders, ``result.json`` files, reference rows, and selecting rows.

Everything here only reads: :func:`load_results` and :func:`load_references` collect what
the jobs wrote; :func:`select` picks a table row's jobs; :func:`value` reads a ``metrics:``
entry's number; :func:`restrict` narrows a job to some of its scenarios (a table's
``scenarios:``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from drivelab import registry
from drivelab.eval.metrics import episode_driving_score, episode_outcome

#: the selection keys read from result.json's top level; any other key is an override
TOP_KEYS = ("experiment", "temporal", "planner")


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


def job_dirs(runs: Path) -> list[Path]:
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


def _named(job: Path, runs: Path) -> str:
    """A job folder as the tables and their records name it: relative to the study's runs
    folder (``<experiment>/seed_<s>``), so a committed table holds no machine's paths."""
    try:
        return job.relative_to(runs).as_posix()
    except ValueError:
        return str(job)


def load_results(runs: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """All ``result.json`` under ``runs`` (each with ``_dir``, its job folder, and ``_job``,
    that folder relative to ``runs``), and one note per job folder still failing: its
    ``status.json`` says failed, or it has no ``result.json`` (running, killed, or stopped
    before it wrote a status)."""
    results, notes = [], []
    for job in job_dirs(runs):
        failure = _failure(job)
        if failure is not None:
            notes.append(f"{_named(job, runs)}: {failure}; skipped")
            continue
        try:
            loaded = {
                **json.loads((job / "result.json").read_text()),
                "_dir": str(job),
                "_job": job.relative_to(runs).as_posix(),
            }
        except (UnicodeDecodeError, json.JSONDecodeError, TypeError) as exc:
            # not text, not JSON, or JSON that is not an object: the job is skipped, named
            notes.append(f"{_named(job, runs)}: unreadable result.json ({exc}); skipped")
            continue
        if not isinstance(loaded.get("episodes"), list):
            episodes = _episodes_from_eval(job)
            if episodes is not None:
                loaded["episodes"] = episodes
        results.append(loaded)
    return results, notes


def load_references(runs: Path) -> dict[str, dict[str, Any]]:
    """``{agent: {"overall", "per_scenario", "episodes"}}`` of the study's reference rows
    (``<runs>/references/<agent>/eval.json``), their episodes as :func:`episode_records`."""
    refs = {}
    for path in sorted((runs / "references").glob("*/eval.json")):
        try:
            rep = json.loads(path.read_text())
            if not isinstance(rep, dict):
                raise TypeError("not a JSON object")
        except (UnicodeDecodeError, json.JSONDecodeError, TypeError):
            continue  # an unreadable reference row is left out (the table shows it missing)
        refs[path.parent.name] = {
            "overall": rep.get("overall") or {},
            "per_scenario": rep.get("per_scenario") or {},
            "episodes": episode_records(rep.get("episodes") or []),
        }
    return refs


def matches(result: dict[str, Any], select: dict[str, Any]) -> bool:
    for key, want in select.items():
        have = result.get(key) if key in TOP_KEYS else result.get("overrides", {}).get(key)
        if str(have) != str(want):
            return False
    return True


def selection(entry: dict) -> dict[str, str]:
    select = {k: str(v) for k, v in entry.get("select", {}).items()}
    if "experiment" in entry and "experiment" not in select:
        select["experiment"] = str(entry["experiment"])
    return select


def select(results: list[dict], entry: dict) -> list[dict]:
    """The results ``entry`` selects; with ``variant: <name>`` each one's evaluation of that
    inference variant (``result.json`` ``variants.<name>``, the pipeline's ``eval.variants``: the
    same checkpoint with other planner arguments) in place of its own."""
    picked = [r for r in results if matches(r, selection(entry))]
    variant = entry.get("variant")
    if variant is None:
        return picked
    return [
        {**r, **r["variants"][str(variant)], "variant": str(variant)}
        for r in picked
        if str(variant) in (r.get("variants") or {})
    ]


def key(entry: dict) -> tuple[dict[str, str], Any]:
    """What identifies a row: its selection and its inference variant."""
    return selection(entry), entry.get("variant")


def label_of(entry: dict, spec: dict) -> str:
    """A row's name in the lines under its table: ``label``, else its ``label_columns``."""
    if entry.get("label"):
        return str(entry["label"])
    cols = [str(entry[k]) for k in spec.get("label_columns", []) if k in entry]
    return " / ".join(cols) if cols else str(entry.get("experiment", selection(entry)))


def path_keys(node: dict[str, Any], path: str) -> list[str]:
    """The keys ``path`` walks through ``node`` (keys may hold dots themselves:
    ``val.val/ade`` is the ``val`` table's ``val/ade``; the longest matching key wins); as
    far as they exist."""
    keys, rest = [], path
    while rest and isinstance(node, dict):
        k = next(
            (
                k
                for k in sorted(node, key=len, reverse=True)
                if rest == k or rest.startswith(f"{k}.")
            ),
            None,
        )
        if k is None:
            break
        keys.append(k)
        node, rest = node[k], rest[len(k) + 1 :]
    return keys


def lookup(result: dict[str, Any], path: str) -> float | None:
    """A number in ``result.json`` by dotted path (:func:`path_keys`), None where missing."""
    node: Any = result
    keys = path_keys(result, path)
    if ".".join(keys) != path:
        return None
    for k in keys:
        node = node[k]
    return float(node) if isinstance(node, (int, float)) else None


def value(result: dict[str, Any], metric: dict[str, Any]) -> float | None:
    """A ``metrics:`` entry's number for one job: ``path`` in its result.json, or in another
    JSON file of the job's folder when the entry names one (``file: probe.json``, written
    by a step after the job, e.g. BYOL-Drive's linear probe; a job rebuilt from its record
    carries that file's numbers in ``_files``); None where it is missing."""
    name = metric.get("file")
    if not name:
        return lookup(result, metric["path"])
    if "_files" in result:
        side = result["_files"].get(str(name))
    else:
        try:
            side = json.loads((Path(result.get("_dir", ".")) / str(name)).read_text())
        except (OSError, json.JSONDecodeError):
            return None
    return lookup(side, metric["path"]) if isinstance(side, dict) else None


def scenario_ability(name: str) -> str | None:
    """The ability a registered scenario tests (``drivelab.scenarios``), None if unknown."""
    try:
        return str(registry.get(registry.SCENARIOS, name).ability)
    except Exception:  # noqa: BLE001 -- any lookup failure: the ability is unknown
        return None


def _weighted(per: dict[str, Any], scenarios: Sequence[str], name: str) -> float | None:
    """Episode-weighted mean of ``per[s][name]`` over ``scenarios``."""
    pairs = [(per[s].get(name), per[s].get("episodes")) for s in scenarios]
    if any(v is None or n is None for v, n in pairs):
        return None
    total = sum(int(n) for _, n in pairs)
    return sum(float(v) * int(n) for v, n in pairs) / total if total else None


def restricted_overall(per: dict[str, Any], scenarios: Sequence[str]) -> dict[str, Any]:
    """The ``overall`` table of ``scenarios`` alone, from ``per_scenario`` (``per``): DS,
    SR, crash rate (episode-weighted means), episodes, and Multi-Ability (the mean over the
    scenarios' abilities of their pooled success; one scenario tests one ability, so for
    one scenario it is its SR). Empty where a scenario is missing."""
    if not scenarios or any(s not in per for s in scenarios):
        return {}
    out: dict[str, Any] = {
        k: _weighted(per, scenarios, k) for k in ("driving_score", "success_rate", "crash_rate")
    }
    out["episodes"] = sum(int(per[s].get("episodes") or 0) for s in scenarios)
    if len(scenarios) == 1:
        out["multi_ability"] = out["success_rate"]
        return out
    by_ability: dict[str, list[str]] = {}
    for s in scenarios:
        ability = scenario_ability(s)
        if ability is None:
            out["multi_ability"] = None
            return out
        by_ability.setdefault(ability, []).append(s)
    rates = [_weighted(per, group, "success_rate") for group in by_ability.values()]
    out["multi_ability"] = None if None in rates else sum(rates) / len(rates)
    return out


def restrict(result: dict[str, Any], scenarios: Sequence[str] | None) -> dict[str, Any]:
    """``result`` as if it had driven ``scenarios`` only (a table's ``scenarios:``): its
    ``overall`` from those scenarios' ``per_scenario`` tables (:func:`restricted_overall`),
    its ``episodes`` those scenarios' episodes, and the same for each of its ``variants``."""
    if not scenarios:
        return result
    want = {str(s) for s in scenarios}
    out = dict(result)
    if "overall" in result or "per_scenario" in result:
        out["overall"] = restricted_overall(result.get("per_scenario") or {}, sorted(want))
    if isinstance(result.get("episodes"), list):
        out["episodes"] = [e for e in result["episodes"] if str(e.get("scenario")) in want]
    if isinstance(result.get("variants"), dict):
        out["variants"] = {k: restrict(v, scenarios) for k, v in result["variants"].items()}
    return out
