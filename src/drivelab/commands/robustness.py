"""``python -m drivelab.robustness ckpt=PATH [agent=...] [shifts=[dense,fast_npcs,short_gaps]]
[scale=...]``: how much a driver loses when the traffic shifts away from the training suite.

The agent (``agent=checkpoint ckpt=PATH`` by default, or a reference agent) and the expert
(``robustness.expert``) each drive the default suite (the ``eval`` node as given) and every
shifted suite: the same plan with ``eval.env_overrides`` of the shift's file
(``conf/robustness/<name>.yaml``, or a path: ``description`` and ``env_overrides``) merged
on top. Every shift is validated against the scenarios (:func:`~drivelab.sim.suite.
check_env_overrides`) and started once (:func:`~drivelab.sim.suite.probe_env_overrides`)
before any episode runs. Each evaluation is :func:`drivelab.commands.evaluate.evaluate_agent`
(a reference agent's: :func:`~drivelab.commands.evaluate.reference_report`, cached per
setting), saved as ``<run dir>/<agent>/<suite>/eval.json`` when it finishes; a run started
again with the same ``hydra.run.dir`` keeps those whose plan matches and redoes the rest
(missing, unreadable or of another plan).

Per agent and suite the table has DS and SR overall and DS per ability; for a shifted suite,
each with its gap to the default suite paired over the same episodes (scenario and
``eval.first_seed`` seed): mean, ddof-1 std and Student-t interval
(:func:`drivelab.stats.mean_ci`) of the per-episode differences, shifted minus default.
The expert's DS on each suite says whether the suite is still solvable: below
``robustness.expert_min_ds`` the table warns. Outputs in the run dir: ``robustness.json``,
``robustness.csv`` (one row per agent, suite and metric), ``robustness.md`` and
``robustness.png`` (the per-ability DS gaps with their intervals).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, ListConfig, OmegaConf
from rich.console import Console
from rich.table import Table

from drivelab.commands.evaluate import (
    REFERENCES,
    EvalSettings,
    command_settings,
    evaluate_agent,
    reference_report,
)
from drivelab.commands.reporting.markdown import interval, num
from drivelab.config.checks import check_config
from drivelab.config.cli import hydra_entry
from drivelab.config.tree import CONF_DIR
from drivelab.errors import ConfigError, ConfigFileError, DrivelabError
from drivelab.eval.metrics import episode_driving_score, episode_outcome
from drivelab.files import read_yaml
from drivelab.runs import read_json, to_plain, write_json_atomic
from drivelab.sim.base import ABILITIES
from drivelab.sim.suite import check_env_overrides, probe_env_overrides
from drivelab.stats import mean_ci

log = logging.getLogger("drivelab.robustness")
#: the shift files offered by name (``shifts=[dense]``)
SHIFTS_DIR = CONF_DIR / "robustness"
#: the unshifted suite's name (its directory, its rows)
DEFAULT_SUITE = "default"
#: a shift file's keys
SHIFT_KEYS = ("description", "env_overrides")


@dataclass(frozen=True)
class Shift:
    """One shifted suite: its name (the file's stem), what it changes in words, and the
    validated ``{scenario: {highway-env key: value}}`` it adds to ``eval.env_overrides``."""

    name: str
    description: str
    env_overrides: dict[str, dict[str, Any]]
    source: str


@dataclass(frozen=True)
class Suite:
    """A suite to drive: ``default`` or a shift's, with the evaluation settings it runs."""

    name: str
    settings: EvalSettings
    shift: Shift | None = None


def available_shifts(directory: Path = SHIFTS_DIR) -> list[str]:
    """The shift names offered by ``directory`` (its ``*.yaml`` stems, sorted)."""
    return sorted(p.stem for p in Path(directory).glob("*.yaml"))


def _offer(directory: Path) -> str:
    names = available_shifts(directory)
    return (
        f"Available shifts ({directory}/*.yaml): {', '.join(names) or 'none'}; name some, "
        f"e.g. shifts=[{','.join(names[:2]) or 'dense'}], or give the path of a YAML file of "
        f"your own (keys: {', '.join(SHIFT_KEYS)})."
    )


def _shown(path: Path) -> str:
    """A shift file as results record it: relative to the checkout's root for drivelab's own
    shifts (conf/robustness/dense.yaml), so a committed table names no machine's paths."""
    resolved = path.resolve()
    root = CONF_DIR.parent.resolve()
    return str(resolved.relative_to(root)) if resolved.is_relative_to(root) else str(path)


def load_shift(name: str, directory: Path = SHIFTS_DIR) -> Shift:
    """The shift ``name`` (a file of ``directory`` by stem, or a path ending in .yaml),
    validated against the scenarios' ``default_config()``; a :class:`DrivelabError` naming
    the file and what is wrong otherwise."""
    by_path = name.endswith((".yaml", ".yml"))
    path = Path(name) if by_path else Path(directory) / f"{name}.yaml"
    if not by_path and not path.is_file():
        raise ConfigError(f"shifts: '{name}' is not a shift. {_offer(Path(directory))}")
    data = to_plain(read_yaml(path, "Shift file"))
    unknown = sorted(set(data) - set(SHIFT_KEYS))
    if unknown:
        raise ConfigFileError(
            f"Shift file {path} has keys {unknown}; a shift file holds {', '.join(SHIFT_KEYS)} "
            f"(env_overrides: {{scenario: {{highway-env key: value}}}}, as eval.env_overrides)."
        )
    overrides = check_env_overrides(data.get("env_overrides"), where=f"{path}: env_overrides")
    if not overrides:
        raise ConfigFileError(
            f"Shift file {path} changes nothing (no env_overrides): give env_overrides "
            f"{{scenario: {{highway-env key: value}}}} (the keys of each scenario's "
            f"default_config(), src/drivelab/sim/scenarios/)."
        )
    if path.stem == DEFAULT_SUITE:
        raise ConfigFileError(f"Shift file {path}: '{DEFAULT_SUITE}' names the unshifted suite.")
    return Shift(path.stem, str(data.get("description") or ""), overrides, _shown(path))


def resolve_shifts(names: Any, directory: Path = SHIFTS_DIR) -> list[Shift]:
    """``shifts`` (a list of names or paths) as loaded shifts: an empty list, an unknown
    name or a name given twice is a :class:`DrivelabError` before anything runs."""
    if isinstance(names, (ListConfig, DictConfig)):
        names = OmegaConf.to_container(names, resolve=True)
    if isinstance(names, str):
        names = [names]
    if not isinstance(names, Sequence) or not names:
        raise ConfigError(
            f"shifts={names!r}: the command compares the default suite with shifted ones, "
            f"so it needs at least one shift. {_offer(Path(directory))}"
        )
    listed = [str(n) for n in names]
    unknown = [
        n
        for n in listed
        if not n.endswith((".yaml", ".yml")) and not (Path(directory) / f"{n}.yaml").is_file()
    ]
    if unknown:
        raise ConfigError(
            f"shifts: {', '.join(repr(n) for n in unknown)} "
            f"{'is not a shift' if len(unknown) == 1 else 'are not shifts'}. "
            f"{_offer(Path(directory))}"
        )
    shifts = [load_shift(n, directory) for n in listed]
    seen = [s.name for s in shifts]
    twice = sorted({n for n in seen if seen.count(n) > 1})
    if twice:
        raise ConfigError(f"shifts names {twice} more than once: name each shift once.")
    return shifts


def merge_overrides(
    base: Mapping[str, Mapping[str, Any]], extra: Mapping[str, Mapping[str, Any]]
) -> dict[str, dict[str, Any]]:
    """``base`` with ``extra``'s keys on top, per scenario (the shift wins)."""
    out = {s: dict(o) for s, o in base.items()}
    for scenario, keys in extra.items():
        out.setdefault(scenario, {}).update(keys)
    return out


def build_suites(settings: EvalSettings, shifts: Sequence[Shift]) -> list[Suite]:
    """The default suite and one per shift; every shift is started once on each scenario it
    changes (seed ``first_seed``), so a value a scenario cannot use fails before any
    episode. A shift that changes none of the evaluated scenarios is refused."""
    suites = [Suite(DEFAULT_SUITE, settings)]
    for shift in shifts:
        touched = {s: o for s, o in shift.env_overrides.items() if s in settings.scenarios}
        if not touched:
            raise ConfigError(
                f"shift {shift.name} ({shift.source}) changes none of the scenarios "
                f"evaluated ({', '.join(settings.scenarios)}; it changes "
                f"{', '.join(shift.env_overrides)}): its suite would be the default one. Drop "
                f"it from shifts or evaluate one of its scenarios (eval.scenarios=[...])."
            )
        # only the evaluated scenarios' keys: the evaluator warns of the others
        merged = merge_overrides(settings.env_overrides, touched)
        probe_env_overrides(
            {s: merged[s] for s in touched},
            settings.first_seed,
            where=f"{shift.source}: env_overrides",
        )
        suites.append(Suite(shift.name, replace(settings, env_overrides=merged), shift))
    return suites


def file_digest(path: str | Path) -> str:
    """The sha256 of a file's bytes (a checkpoint's, in a saved evaluation's plan)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def suite_plan(kind: str, suite: Suite, ckpt_sha256: str | None) -> dict[str, Any]:
    """What one (agent, suite) evaluation drove: a saved eval.json is kept on resume only
    where its plan is this one (JSON-normalised; worker count and batching, which change no
    episode beyond float rounding, are not part of it)."""
    s = suite.settings
    plan = {
        **{k: v for k, v in asdict(s).items() if k not in ("workers", "batch_envs")},
        "env_overrides": {k: v for k, v in s.env_overrides.items() if k in s.scenarios},
        "agent": kind,
        "suite": suite.name,
        "ckpt_sha256": ckpt_sha256 if kind == "checkpoint" else None,
    }
    if kind in REFERENCES:
        plan["ckpt"] = None
    return json.loads(json.dumps(plan, sort_keys=True, default=str))


def planned_episodes(settings: EvalSettings) -> list[tuple[str, int]]:
    """The (scenario, seed) pairs of a plan, sorted."""
    return sorted(
        (s, settings.first_seed + i) for s in settings.scenarios for i in range(settings.episodes)
    )


def saved_report(
    path: Path, plan: Mapping[str, Any], settings: EvalSettings
) -> tuple[dict[str, Any] | None, str]:
    """The evaluation saved at ``path`` if it is complete and of ``plan``, else None, with
    why (to log)."""
    if not path.exists():
        return None, "not evaluated yet"
    report = read_json(path)
    if report is None:
        return None, f"{path} is unreadable (a partial or corrupt file): evaluating again"
    if report.get("robustness_plan") != plan:
        return None, f"{path} was evaluated with other settings: evaluating again"
    episodes = report.get("episodes")
    if (
        not isinstance(episodes, list)
        or not all(isinstance(e, dict) for e in episodes)
        or sorted((e.get("scenario"), e.get("seed")) for e in episodes)
        != planned_episodes(settings)
        or not all(isinstance(report.get(k), dict) for k in ("overall", "per_ability"))
    ):
        return None, f"{path} does not hold the plan's episodes: evaluating again"
    return report, f"saved in {path}"


def evaluate_suite(
    kind: str, suite: Suite, out_dir: Path, cache_dir: Path, ckpt: str | None
) -> dict[str, Any]:
    """One (agent, suite) evaluation by the evaluator: a reference agent's from its cache
    (:func:`reference_report`), a model's driven into ``out_dir`` (extras, GIFs)."""
    if kind in REFERENCES:
        report = reference_report(kind, suite.settings, cache_dir)
    else:
        report = evaluate_agent(kind, suite.settings, out_dir=out_dir, label=kind)
    return {**report, "ckpt": ckpt if kind not in REFERENCES else None}


# --------------------------------------------------------------------------- the gaps


def episode_success(summary: Mapping[str, Any]) -> float:
    """1.0 for a successful episode, else 0.0 (the success rate's outcome)."""
    return float(episode_outcome(summary) == "success")


def paired_gap(
    base: Sequence[Mapping[str, Any]],
    shifted: Sequence[Mapping[str, Any]],
    value: Callable[[Mapping[str, Any]], float],
    level: float = 0.95,
) -> dict[str, Any]:
    """``value(shifted) - value(base)`` over episodes paired by (scenario, seed): ``mean``,
    ``std`` (ddof 1), ``ci_low``, ``ci_high`` (Student-t ``level`` interval of the mean,
    :func:`drivelab.stats.mean_ci`; NaN below two pairs) and ``n``. Both sides must hold
    the same episodes."""
    a = {(e["scenario"], int(e["seed"])): e for e in base}
    b = {(e["scenario"], int(e["seed"])): e for e in shifted}
    if set(a) != set(b) or len(a) != len(base) or len(b) != len(shifted):
        only = sorted(set(a) ^ set(b))[:5]
        raise DrivelabError(
            f"cannot pair the default and the shifted suite's episodes: they are not the same "
            f"(scenario, seed) pairs, each once (e.g. {only}); evaluate both with one plan."
        )
    diffs = [value(b[k]) - value(a[k]) for k in sorted(a)]
    mean, std, lo, hi = mean_ci(diffs, level)
    return {"mean": mean, "std": std, "ci_low": lo, "ci_high": hi, "n": len(diffs)}


def metric_rows(
    agent: str,
    suite: str,
    report: Mapping[str, Any],
    base: Mapping[str, Any] | None,
    level: float,
) -> list[dict[str, Any]]:
    """The table's rows of one (agent, suite): DS and SR overall, DS per ability (of the
    report's tables), each with its paired gap to ``base`` (the default suite's report;
    None: the default suite itself, no gap)."""
    metrics: list[tuple[str, str, float, Callable[[Mapping[str, Any]], float], str | None]] = [
        ("DS", "overall", report["overall"]["driving_score"], episode_driving_score, None),
        ("SR", "overall", report["overall"]["success_rate"], episode_success, None),
    ]
    for ability in ABILITIES:
        table = report["per_ability"].get(ability)
        if table is not None:
            metrics.append(("DS", ability, table["driving_score"], episode_driving_score, ability))
    rows = []
    for metric, scope, value, per_episode, ability in metrics:
        row: dict[str, Any] = {
            "agent": agent,
            "suite": suite,
            "metric": metric,
            "scope": scope,
            "value": float(value),
        }
        gap = {"mean": math.nan, "std": math.nan, "ci_low": math.nan, "ci_high": math.nan, "n": 0}
        if base is not None:
            pick = lambda e, a=ability: a is None or e["ability"] == a  # noqa: E731
            gap = paired_gap(
                [e for e in base["episodes"] if pick(e)],
                [e for e in report["episodes"] if pick(e)],
                per_episode,
                level,
            )
        row.update({f"gap_{k}": v for k, v in gap.items()})
        rows.append(row)
    return rows


def robustness_table(
    reports: Mapping[tuple[str, str], Mapping[str, Any]],
    agents: Sequence[str],
    suites: Sequence[str],
    level: float = 0.95,
) -> pd.DataFrame:
    """One row per agent, suite and metric (DS / SR overall, DS per ability) with the
    paired gap to the agent's default suite (``gap_mean``, ``gap_std``, ``gap_ci_low``,
    ``gap_ci_high``, ``gap_n``; NaN / 0 on the default suite)."""
    rows = []
    for agent in agents:
        base = reports[(agent, DEFAULT_SUITE)]
        for suite in suites:
            report = reports[(agent, suite)]
            rows += metric_rows(
                agent, suite, report, None if suite == DEFAULT_SUITE else base, level
            )
    return pd.DataFrame(rows)


def expert_checks(
    reports: Mapping[tuple[str, str], Mapping[str, Any]],
    suites: Sequence[str],
    min_ds: float,
) -> dict[str, dict[str, Any]]:
    """Per suite the expert's DS and whether it reaches ``min_ds`` (the suite still
    solvable); empty without an expert row."""
    return {
        s: {
            "driving_score": reports[("expert", s)]["overall"]["driving_score"],
            "ok": reports[("expert", s)]["overall"]["driving_score"] >= min_ds,
        }
        for s in suites
        if ("expert", s) in reports
    }


# --------------------------------------------------------------------------- the views


def _cell(row: Mapping[str, Any], pct: bool = False) -> str:
    """``value`` and, on a shifted suite, ``Δ mean ± std [ci]`` (SR in %)."""
    k = 100.0 if pct else 1.0
    text = num(row["value"] * k, 1) + ("%" if pct else "")
    if row["gap_n"]:
        std = row["gap_std"]
        spread = "" if math.isnan(std) else f" ± {std * k:.1f}"
        ci = interval(row["gap_ci_low"] * k, row["gap_ci_high"] * k, 1, sign=True)
        text += f" (Δ {num(row['gap_mean'] * k, 1, sign=True)}{spread}{' ' + ci if ci else ''})"
    return text


def wide_table(table: pd.DataFrame, agent: str) -> pd.DataFrame:
    """One agent's rows as suite x metric cells (the Markdown and console view)."""
    part = table[table["agent"] == agent]
    columns: dict[str, dict[str, str]] = {}
    for row in part.to_dict("records"):
        name = row["metric"] if row["scope"] == "overall" else f"DS {row['scope']}"
        columns.setdefault(name, {})[row["suite"]] = _cell(row, pct=row["metric"] == "SR")
    suites = list(dict.fromkeys(part["suite"]))
    return pd.DataFrame(columns, index=suites).rename_axis("suite")


def pipe_table(df: pd.DataFrame) -> list[str]:
    """``df`` (index included) as a Markdown pipe table."""
    head = [df.index.name or "", *map(str, df.columns)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for index, values in zip(df.index, df.to_numpy().tolist(), strict=True):
        lines.append("| " + " | ".join([str(index), *map(str, values)]) + " |")
    return lines


def expert_column(checks: Mapping[str, Mapping[str, Any]], min_ds: float) -> dict[str, str]:
    """Per suite the expert check's text: its DS, and a warning below ``min_ds``."""
    return {
        s: f"{c['driving_score']:.1f}"
        + ("" if c["ok"] else f" WARNING: expert DS < {min_ds:g}, the suite may be unsolvable")
        for s, c in checks.items()
    }


def to_markdown(
    table: pd.DataFrame,
    agents: Sequence[str],
    suites: Sequence[Suite],
    checks: Mapping[str, Mapping[str, Any]],
    min_ds: float,
    level: float,
    command: str,
) -> str:
    """robustness.md: per agent a suite x metric table, the expert check, the shifts."""
    n_eps = {s.name: len(s.settings.scenarios) * s.settings.episodes for s in suites}
    lines = [
        "# Robustness: the default suite against shifted traffic",
        "",
        f"Made by `{command}`.",
        "",
        f"Cells: DS (0-100) or SR; on a shifted suite, (Δ mean ± std [{level:.0%} Student-t "
        f"interval]) of the per-episode difference shifted − default over the same "
        f"{n_eps[DEFAULT_SUITE]} episodes (scenario and seed), per ability over its episodes. "
        f"`expert DS`: the expert's DS on the suite; below {min_ds:g} the suite may no longer "
        f"be solvable and the agent's gap there means little.",
    ]
    for agent in agents:
        wide = wide_table(table, agent)
        if checks and agent != "expert":
            wide["expert DS"] = [expert_column(checks, min_ds)[s] for s in wide.index]
        lines += ["", f"## {agent}", "", *pipe_table(wide)]
    lines += ["", "## The suites", ""]
    for s in suites:
        if s.shift is None:
            lines.append(f"- `{DEFAULT_SUITE}`: eval.env_overrides as given")
            continue
        changes = "; ".join(
            f"{sc}: " + ", ".join(f"{k}={v}" for k, v in keys.items())
            for sc, keys in s.shift.env_overrides.items()
            if sc in s.settings.scenarios
        )
        lines.append(f"- `{s.name}`: {s.shift.description or s.shift.source}. Changes: {changes}")
    return "\n".join(lines) + "\n"


def plot_gaps(table: pd.DataFrame, agents: Sequence[str], path: Path, level: float) -> None:
    """robustness.png: per agent, the paired DS gap of each shift overall and per ability,
    with its t-interval (a point alone where there is none)."""
    gaps = table[(table["metric"] == "DS") & (table["gap_n"] > 0)]
    fig, axes = plt.subplots(
        1, len(agents), figsize=(6.5 * len(agents), 4.2), squeeze=False, sharey=True
    )
    shifts = list(dict.fromkeys(gaps["suite"]))
    for ax, agent in zip(axes[0], agents, strict=True):
        part = gaps[gaps["agent"] == agent]
        scopes = list(dict.fromkeys(part["scope"]))
        for j, shift in enumerate(shifts):
            rows = part[part["suite"] == shift].set_index("scope").reindex(scopes)
            offset = (j - (len(shifts) - 1) / 2) * 0.8 / max(len(shifts), 1)
            x = [i + offset for i in range(len(scopes))]
            mean = rows["gap_mean"].to_numpy(float)
            # NaN (fewer than two pairs: no interval): the point alone
            low = np.nan_to_num((mean - rows["gap_ci_low"].to_numpy(float)).clip(min=0))
            high = np.nan_to_num((rows["gap_ci_high"].to_numpy(float) - mean).clip(min=0))
            ax.errorbar(x, mean, yerr=[low, high], fmt="o", capsize=3, label=shift)
        ax.axhline(0.0, color="grey", lw=0.8)
        ax.set_xticks(range(len(scopes)), scopes, rotation=20)
        ax.set_title(agent)
    axes[0][0].set_ylabel(f"DS gap, shifted − default ({level:.0%} t-interval)")
    for ax in axes[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def print_table(
    table: pd.DataFrame,
    agents: Sequence[str],
    checks: Mapping[str, Mapping[str, Any]],
    min_ds: float,
) -> None:
    """The Markdown table's content on the console (rich), one table per agent."""
    console = Console(stderr=True, width=max(Console().width, 160))
    for agent in agents:
        wide = wide_table(table, agent)
        if checks and agent != "expert":
            wide["expert DS"] = [expert_column(checks, min_ds)[s] for s in wide.index]
        out = Table(title=f"robustness: {agent} (Δ: paired gap to the default suite)")
        for col in ("suite", *wide.columns):
            out.add_column(str(col), justify="left" if col == "suite" else "right")
        for suite, values in zip(wide.index, wide.to_numpy().tolist(), strict=True):
            out.add_row(str(suite), *map(str, values))
        console.print(out)


def _json_ready(x: Any) -> Any:
    """NaN -> None, numpy scalars -> Python (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): _json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_ready(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# --------------------------------------------------------------------------- the command


def run(cfg: DictConfig) -> dict[str, Any]:
    check_config(cfg, "robustness")
    out = Path(HydraConfig.get().runtime.output_dir)
    shifts = resolve_shifts(cfg.get("shifts"))
    kind, ckpt, settings = command_settings(cfg)  # a bad checkpoint fails here
    suites = build_suites(settings, shifts)  # every shift started once: before any episode
    opts = cfg.robustness
    level, min_ds = float(opts.level), float(opts.expert_min_ds)
    agents = [kind] + (["expert"] if opts.expert and kind != "expert" else [])
    digest = file_digest(ckpt) if kind == "checkpoint" and ckpt else None
    cache = Path(cfg.paths.data_dir) / "references"
    reports: dict[tuple[str, str], dict[str, Any]] = {}
    todo = [(a, s) for a in agents for s in suites]
    log.info(
        "%d evaluations (%s x %s) into %s; a killed run resumes with the same command and "
        "hydra.run.dir=%s",
        len(todo),
        ", ".join(agents),
        ", ".join(s.name for s in suites),
        out,
        out,
    )
    for i, (agent, suite) in enumerate(todo, 1):
        where = out / agent / suite.name
        plan = suite_plan(agent, suite, digest)
        report, why = saved_report(where / "eval.json", plan, suite.settings)
        step = f"[{i}/{len(todo)}] {agent} on {suite.name}"
        if report is not None:
            log.info("%s: %s, skipped", step, why)
        else:
            log.info("%s: %s", step, why)
            report = evaluate_suite(agent, suite, where, cache, ckpt)
            report["robustness_plan"] = plan
            write_json_atomic(where / "eval.json", report)
        reports[(agent, suite.name)] = report
    names = [s.name for s in suites]
    table = robustness_table(reports, agents, names, level)
    checks = expert_checks(reports, names, min_ds)
    for s, c in checks.items():
        if not c["ok"]:
            log.warning(
                "the expert's DS on %s is %.1f < %g (robustness.expert_min_ds): that suite may "
                "be unsolvable, the gaps there say little about the agent",
                s,
                c["driving_score"],
                min_ds,
            )
    command = "python -m drivelab.robustness " + " ".join(HydraConfig.get().overrides.task)
    result = {
        "agent": kind,
        "ckpt": ckpt,
        "level": level,
        "expert_min_ds": min_ds,
        "suites": {
            s.name: {
                "description": s.shift.description if s.shift else "eval.env_overrides as given",
                "source": s.shift.source if s.shift else None,
                "env_overrides": {
                    k: v for k, v in s.settings.env_overrides.items() if k in s.settings.scenarios
                },
                "scenarios": list(s.settings.scenarios),
                "episodes_per_scenario": s.settings.episodes,
                "first_seed": s.settings.first_seed,
            }
            for s in suites
        },
        "expert_check": checks,
        "rows": table.to_dict("records"),
        "command": command,
    }
    write_json_atomic(out / "robustness.json", _json_ready(result))
    table.to_csv(out / "robustness.csv", index=False)
    (out / "robustness.md").write_text(
        to_markdown(table, agents, suites, checks, min_ds, level, command)
    )
    plot_gaps(table, agents, out / "robustness.png", level)
    print_table(table, agents, checks, min_ds)
    log.info("robustness.json, .csv, .md and .png written to %s", out)
    return result


main = hydra_entry(run, config_name="robustness")


if __name__ == "__main__":
    main()
