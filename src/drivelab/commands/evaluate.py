"""``python -m drivelab.evaluate agent=expert|oracle|constant_velocity|checkpoint [ckpt=PATH]
[episodes=N] [scale=...]``: drive the scenario suite closed-loop and score it.

Episodes run in ``workers`` processes, each driving lockstep batches of up to
``eval.batch_envs`` episodes (:mod:`drivelab.eval.rollout`: a model agent plans for the whole
batch in one forward pass; episodes stay independent). The run dir (``hydra.run.dir``) gets
``eval.json`` (sections ``overall``, ``per_scenario.<name>``, ``per_ability.<name>`` and the
per-episode summaries), ``extras/<episode>.npz`` with every step's planner extras (routing
probabilities, selected frames, waypoints) and a few episodes as ``gifs/<episode>.gif``.
Evaluation seeds start at ``eval.first_seed`` so they never overlap the training seeds.
The GIFs (:mod:`drivelab.eval.gifs`: plan, route, status, outcome) are each scenario's first
``eval.gifs_per_scenario`` episodes and its worst (lowest driving score),
``gifs/<episode>-worst.gif``, driven again for its picture; ``eval.json`` lists them (``gifs``).

``eval.shard=I/N`` drives every N-th episode of the plan (from the I-th) and writes
``eval.part-I-of-N.json`` instead of ``eval.json``; ``merge=true hydra.run.dir=DIR`` joins
the parts in DIR or its subdirectories (a multirun's job dirs) into ``DIR/eval.json``, the
same as one process (docs/sharding.md).

``eval.env_overrides.<scenario>.<key>=<value>`` changes a key of that scenario's highway-env
``default_config()`` for this evaluation only (harder traffic for a checkpoint trained on the
default suite; drivelab's commands turn the plain form into Hydra's ``++``,
:func:`drivelab.config.cli.plain_env_overrides`). Overrides are validated before any episode runs
and recorded in ``eval.json`` (``env_overrides``).

The reference rows (``agent=expert|oracle|constant_velocity``) do not depend on a model:
:func:`reference_report` caches each once per evaluation setting in
``<paths.data_dir>/references/`` (the command reads it when it draws no GIFs,
``eval.gifs_per_scenario=0``, as the Makefile's study references do).
:func:`evaluate_checkpoint` is a training job's whole evaluation of its checkpoint (closed
loop beside the reference rows, open loop, ``eval.variants``); :class:`EvalSettings` is one
evaluation's typed settings.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig
from rich.console import Console
from rich.table import Table

from drivelab.commands.jobs import map_jobs
from drivelab.commands.openloop import (
    openloop_report,
    planner_overrides,
    reference_model,
    target_config,
)
from drivelab.config.checks import check_config
from drivelab.config.cli import hydra_entry
from drivelab.data.manifest import ShardSpec
from drivelab.errors import CompositionError, DrivelabError
from drivelab.eval.metrics import aggregate, episode_driving_score
from drivelab.eval.rollout import build_agent, lockstep_batches, run_episode, run_episodes
from drivelab.files import read_json_file
from drivelab.runs import read_json, to_plain, write_json_atomic
from drivelab.sim.base import ABILITIES
from drivelab.sim.suite import check_env_overrides, probe_env_overrides, suite_names
from drivelab.training.checkpoint import load_model

log = logging.getLogger("drivelab.evaluate")
#: the reference rows beside a model's: they do not depend on the model (cached)
REFERENCES = ("expert", "oracle", "constant_velocity")
AGENTS = (*REFERENCES, "checkpoint")
__all__ = [
    "AGENTS",
    "REFERENCES",
    "EvalSettings",
    "build_agent",
    "command_settings",
    "eval_settings",
    "evaluate",
    "evaluate_agent",
    "evaluate_checkpoint",
    "reference_report",
    "run_episode",
    "run_episodes",
]


def evaluate(
    kind: str,
    settings: dict[str, Any],
    scenarios: list[str],
    episodes: int,
    first_seed: int,
    workers: int,
    out_dir: Path | None,
    gifs_per_scenario: int = 1,
    label: str | None = None,
    shard: ShardSpec | None = None,
) -> dict[str, Any]:
    """Run ``episodes`` per scenario with ``workers`` processes; aggregate into the report.

    ``shard`` (``eval.shard=I/N``): only every N-th episode of that plan, from the I-th; the
    report then carries ``shard`` and ``plan`` for :func:`merge` (a part, not eval.json).
    With ``out_dir`` and ``gifs_per_scenario`` > 0, each scenario's first episodes and its
    worst get a GIF (:func:`episode_gifs`).
    """
    # "factory": an outside agent built in each worker from settings["agent_factory"]
    # ("module:function", drivelab.eval.rollout.build_agent; bench/sac.py's SB3 policy)
    if kind not in AGENTS and not (kind == "factory" and settings.get("agent_factory")):
        raise DrivelabError(f"agent={kind} is unknown; choose one of {', '.join(AGENTS)}.")
    overrides = check_env_overrides(settings.get("env_overrides"))
    unused = sorted(set(overrides) - set(scenarios))
    if unused:
        log.warning(
            "eval.env_overrides for %s: not among the scenarios evaluated (%s)",
            ", ".join(unused),
            ", ".join(scenarios),
        )
    overrides = {s: o for s, o in overrides.items() if s in scenarios}
    probe_env_overrides(overrides, first_seed)  # a bad value fails here, not in a worker
    settings = {**settings, "env_overrides": overrides}
    jobs = [(s, first_seed + i, i < gifs_per_scenario) for s in scenarios for i in range(episodes)]
    if shard is not None:
        if len(jobs) <= shard.index:
            raise DrivelabError(
                f"eval.shard={shard} gets no episode: the plan has {len(jobs)} "
                f"({len(scenarios)} scenario(s) x {episodes}); use at most {len(jobs)} shards."
            )
        jobs = shard.take(jobs)
    batches = lockstep_batches(jobs, int(settings.get("batch_envs", 1)), workers)
    started = time.perf_counter()
    out = str(out_dir) if out_dir else None
    parts = map_jobs(
        partial(run_episodes, kind, settings=settings, out_dir=out),
        batches,
        workers=workers,
        description=f"evaluating {label or kind}",
        failed="evaluation batch(es) crashed",
        name=lambda part: ", ".join(f"{s}-{seed}" for s, seed, _ in part),
        size=len,
    )
    summaries = [e for part in parts for e in part]
    summaries.sort(key=lambda e: (e["scenario"], e["seed"]))
    gifs = (
        episode_gifs(kind, summaries, jobs, settings, Path(out_dir))
        if out_dir and gifs_per_scenario > 0
        else None
    )
    report = build_report(
        kind,
        label,
        summaries,
        int(settings.get("batch_envs", 1)),
        overrides,
        time.perf_counter() - started,
    )
    if gifs is not None:
        report["gifs"] = gifs
    if shard is not None:
        report["shard"] = str(shard)
        report["plan"] = {
            "agent": kind,
            "label": label or kind,
            "ckpt": settings.get("ckpt"),
            "scenarios": list(scenarios),
            "episodes": int(episodes),
            "first_seed": int(first_seed),
            "gifs_per_scenario": int(gifs_per_scenario),
            "env_overrides": overrides,
            "planner_overrides": settings.get("planner_overrides") or {},
            "plan_every": settings.get("plan_every"),
            "controller": settings.get("controller"),
        }
    return report


def build_report(
    kind: str,
    label: str | None,
    summaries: list[dict[str, Any]],
    batch_envs: Any,
    overrides: dict[str, Any],
    seconds: float,
) -> dict[str, Any]:
    """eval.json from the episode summaries (sorted by scenario and seed): the metric tables
    (:func:`drivelab.eval.metrics.aggregate`), the agent's cost and the bookkeeping."""
    report = aggregate(summaries)
    sim_cpu = sum(e.get("sim_cpu_s", 0.0) for e in summaries)
    # the agent's CPU time per simulator step, measured in this run (bench/closed_loop.py
    # measures it side by side with other settings), and the recorder's (the camera frame
    # and state the agent reads; on neither side): drivelab.eval.rollout says what each holds
    for key, part in (
        ("agent_cpu_over_sim", "agent_cpu_s"),
        ("observe_cpu_over_sim", "observe_cpu_s"),
    ):
        report[key] = (
            round(sum(e.get(part, 0.0) for e in summaries) / sim_cpu, 4) if sim_cpu > 0 else None
        )
    report["batch_envs"] = batch_envs
    report["env_overrides"] = overrides  # what the scenarios ran with, beside their defaults
    report.update(
        agent=kind,
        label=label or kind,
        episodes=summaries,
        wall_time_s=round(seconds, 2),
        episodes_per_minute=round(60 * len(summaries) / max(seconds, 1e-9), 2),
    )
    return report


def episode_gifs(
    kind: str,
    summaries: list[dict[str, Any]],
    jobs: list[tuple[str, int, bool]],
    settings: dict[str, Any],
    out_dir: Path,
) -> dict[str, dict[str, Any]]:
    """eval.json's ``gifs``: per scenario the GIFs of its first episodes (drawn while they
    ran) and of its worst (lowest driving score, then lowest seed), ``<episode>-worst.gif``:
    a copy when it is one of the first, else that episode driven again with its seed (no
    extras written; ``reproduced`` says whether it ended the same, as it does unless the
    model's float rounding differs between batch sizes)."""
    drawn = {(s, seed) for s, seed, gif in jobs if gif}
    per: dict[str, list[dict[str, Any]]] = {}
    for e in summaries:
        per.setdefault(e["scenario"], []).append(e)
    gifs: dict[str, dict[str, Any]] = {}
    again: list[tuple[tuple[str, int, str], dict[str, Any]]] = []
    for name, eps in per.items():
        worst = min(eps, key=lambda e: (episode_driving_score(e), e["seed"]))
        stem = f"{worst['episode']}-worst"
        gifs[name] = {
            "first": [f"gifs/{e['episode']}.gif" for e in eps if (name, e["seed"]) in drawn],
            "worst": f"gifs/{stem}.gif",
            "worst_episode": worst["episode"],
            "worst_driving_score": episode_driving_score(worst),
            "reproduced": True,
        }
        if (name, worst["seed"]) in drawn:
            shutil.copyfile(
                out_dir / "gifs" / f"{worst['episode']}.gif", out_dir / "gifs" / f"{stem}.gif"
            )
        else:
            again.append(((name, worst["seed"], stem), worst))
    for part in lockstep_batches([job for job, _ in again], int(settings.get("batch_envs", 1))):
        for redriven in run_episodes(kind, part, settings, str(out_dir), extras=False):
            original = next(
                w
                for (s, seed, _), w in again
                if (s, seed) == (redriven["scenario"], redriven["seed"])
            )
            same = (
                redriven["steps"] == original["steps"]
                and abs(episode_driving_score(redriven) - episode_driving_score(original)) < 1e-6
            )
            gifs[original["scenario"]]["reproduced"] = same
            if not same:
                log.warning(
                    "the worst %s episode, %s, driven again for its GIF, ended "
                    "otherwise (%d steps, DS %.1f; first %d steps, DS %.1f)",
                    original["scenario"],
                    original["episode"],
                    redriven["steps"],
                    episode_driving_score(redriven),
                    original["steps"],
                    episode_driving_score(original),
                )
    return gifs


#: the agent settings a worker reads (:func:`drivelab.eval.rollout.build_agent`)
AGENT_KEYS = (
    "controller",
    "recorder",
    "spec",
    "reference_model",
    "ckpt",
    "plan_every",
    "planner_overrides",
    "batch_envs",
    "env_overrides",
)


@dataclass(frozen=True)
class EvalSettings:
    """One closed-loop evaluation: the plan (scenarios, episodes per scenario from
    ``first_seed``, worker processes, GIFs per scenario) and the agent's settings, plain
    values that pickle to the workers (:meth:`agent`)."""

    scenarios: list[str]
    episodes: int
    first_seed: int
    workers: int
    controller: dict[str, Any]
    recorder: dict[str, Any]
    spec: dict[str, Any]
    reference_model: dict[str, Any] | None = None
    ckpt: str | None = None
    plan_every: int = 1
    #: inference-time planner arguments for a checkpoint (drivelab.training.checkpoint.load_model)
    planner_overrides: dict[str, Any] = field(default_factory=dict)
    batch_envs: int = 1
    #: {scenario: {highway-env key: value}}, validated; evaluation only (not collection)
    env_overrides: dict[str, Any] = field(default_factory=dict)
    gifs_per_scenario: int = 0

    @classmethod
    def from_config(cls, cfg: DictConfig, ckpt: str | None = None) -> EvalSettings:
        """The ``eval`` node's plan (``eval.scenarios``, default the whole suite) and the
        agent settings of :func:`eval_settings`."""
        return cls(
            scenarios=list(cfg.eval.scenarios) if cfg.eval.get("scenarios") else suite_names(),
            episodes=int(cfg.eval.episodes_per_scenario),
            first_seed=int(cfg.eval.first_seed),
            workers=int(cfg.workers),
            gifs_per_scenario=int(cfg.eval.gifs_per_scenario),
            **eval_settings(cfg, ckpt),
        )

    def agent(self) -> dict[str, Any]:
        """The settings dict a worker reads (:data:`AGENT_KEYS`)."""
        return {k: getattr(self, k) for k in AGENT_KEYS}


def eval_settings(cfg: DictConfig, ckpt: str | None = None) -> dict[str, Any]:
    """Plain-dict agent settings a worker needs (picklable: no OmegaConf objects)."""
    return {
        "controller": to_plain(cfg.controller),
        "recorder": to_plain(cfg.collect.recorder),
        "spec": to_plain(cfg.data.spec),
        "reference_model": reference_model(cfg),
        "ckpt": ckpt,
        "plan_every": int(cfg.eval.plan_every),
        "planner_overrides": planner_overrides(cfg),
        "batch_envs": int(cfg.eval.get("batch_envs", 1)),
        "env_overrides": check_env_overrides(cfg.eval.get("env_overrides")),
    }


def evaluate_agent(
    kind: str,
    settings: EvalSettings,
    *,
    out_dir: Path | None = None,
    label: str | None = None,
    shard: ShardSpec | None = None,
) -> dict[str, Any]:
    """:func:`evaluate` of ``settings``'s plan (GIFs only where there is an ``out_dir``)."""
    return evaluate(
        kind,
        settings.agent(),
        settings.scenarios,
        settings.episodes,
        settings.first_seed,
        settings.workers,
        out_dir,
        settings.gifs_per_scenario if out_dir else 0,
        label=label,
        shard=shard,
    )


def reference_rows(value: Any) -> list[str]:
    """``eval.references``: a list of reference agents, ``true`` (all of REFERENCES) or
    ``false`` / empty (none)."""
    if value is True:
        return list(REFERENCES)
    if value in (False, None):
        return []
    names = [str(v) for v in value]
    unknown = [n for n in names if n not in REFERENCES]
    if unknown:
        raise CompositionError(
            f"eval.references names unknown agents {unknown}; choose from "
            f"{list(REFERENCES)} (or true / false)."
        )
    return names


def reference_report(kind: str, settings: EvalSettings, cache_dir: Path) -> dict[str, Any]:
    """A reference row (expert, oracle, constant velocity): computed once per evaluation
    setting and cached as ``cache_dir/<kind>-<key>.json`` (``<data_dir>/references``, the
    one cache of the pipeline's rows and of the studies'), since it does not depend on
    the model."""
    key_src = {
        "kind": kind,
        "scenarios": list(settings.scenarios),
        "episodes": settings.episodes,
        "first_seed": settings.first_seed,
        "controller": settings.controller,
        "recorder": settings.recorder,
        "spec": settings.spec,
        "plan_every": settings.plan_every if kind == "constant_velocity" else None,
        "planner": (settings.reference_model or {}).get("planner") if kind != "expert" else None,
    }
    overrides = {s: o for s, o in settings.env_overrides.items() if s in settings.scenarios}
    if overrides:  # only then: the default-traffic rows keep the cache keys they had
        key_src["env_overrides"] = overrides
    key = hashlib.sha256(json.dumps(key_src, sort_keys=True).encode()).hexdigest()[:12]
    cache = Path(cache_dir) / f"{kind}-{key}.json"
    cached = read_json(cache)
    if cached is not None:
        log.info("reference %s: cached %s", kind, cache)
        return cached
    report = evaluate_agent(kind, settings, label=kind)
    write_json_atomic(cache, report)
    return report


def _openloop(cfg: DictConfig, ckpt: Path, overrides: dict[str, Any]) -> dict[str, Any]:
    """Open-loop scores (FDE, trust-region score) of ``ckpt`` with planner ``overrides`` on
    the val split of the training data's target dataset (drivelab.commands.openloop)."""
    module = load_model(ckpt, overrides)
    return openloop_report(target_config(cfg), module, "checkpoint", str(ckpt), fps=False)


def _variants(cfg: DictConfig, ckpt: Path) -> dict[str, dict[str, Any]]:
    """``eval.variants`` (name -> planner inference arguments) if the planner takes them."""
    variants = to_plain(cfg.eval.get("variants")) or {}
    if variants and not callable(getattr(load_model(ckpt).model.planner, "set_inference", None)):
        log.info(
            "eval.variants: planner %s has no inference arguments; skipping them",
            cfg.model.planner.name,
        )
        return {}
    return dict(variants)


def evaluate_checkpoint(cfg: DictConfig, ckpt: Path, run_dir: Path) -> dict[str, Any]:
    """A training job's evaluation of its checkpoint: the closed loop (``eval.closed_loop``,
    into ``run_dir/eval``) beside the reference rows (``eval.references``, cached under
    ``paths.data_dir``), the open loop (``eval.openloop``), and each of ``eval.variants``
    (the same checkpoint with other planner inference arguments, e.g. Open X-AV's N
    proposals) the same way, under ``variants.<name>``."""
    started = time.perf_counter()
    settings = EvalSettings.from_config(cfg, str(ckpt))
    closed, opened = bool(cfg.eval.get("closed_loop", True)), bool(cfg.eval.get("openloop"))
    label = f"model ({cfg.model.temporal.name}+{cfg.model.planner.name})"
    report: dict[str, Any] = {"ckpt": str(ckpt)}
    shown = []
    if closed:
        model = evaluate_agent("checkpoint", settings, out_dir=run_dir / "eval", label=label)
        cache = Path(cfg.paths.data_dir) / "references"
        refs = {
            k: reference_report(k, settings, cache)
            for k in reference_rows(cfg.eval.get("references", True))
        }
        report.update(model)
        report["references"] = {
            k: {s: r[s] for s in ("overall", "per_scenario", "per_ability")}
            for k, r in refs.items()
        }
        shown = [model, *refs.values()]
    if opened:
        report["openloop"] = _openloop(cfg, ckpt, settings.planner_overrides)
    variants = {}
    for name, overrides in _variants(cfg, ckpt).items():
        v: dict[str, Any] = {"planner_overrides": overrides}
        if closed:
            variant = replace(settings, planner_overrides=overrides)
            v.update(evaluate_agent("checkpoint", variant, label=f"{label} {name}"))
            shown.append(v)
        if opened:
            v["openloop"] = _openloop(cfg, ckpt, overrides)
        variants[name] = v
    if variants:
        report["variants"] = variants
    if shown:
        print_report(shown)
    report["evaluation_wall_time_s"] = round(time.perf_counter() - started, 2)
    return report


def print_report(reports: list[dict[str, Any]]) -> None:
    """DS, SR, per-ability success for each report, side by side, and the agent's CPU time
    per simulator step in that run."""
    changed = next((r["env_overrides"] for r in reports if r.get("env_overrides")), None)
    table = Table(
        title="closed-loop evaluation"
        + (
            " (env overrides: "
            + ", ".join(f"{s}.{k}={v}" for s, o in changed.items() for k, v in o.items())
            + ")"
            if changed
            else ""
        )
    )
    for col in (
        "agent",
        "DS",
        "SR",
        "RC",
        "crash",
        "overtime",
        *ABILITIES,
        "multi-ability",
        "agent/sim CPU",
    ):
        table.add_column(col, justify="left" if col == "agent" else "right")
    for r in reports:
        o = r["overall"]
        per = [
            f"{r['per_ability'][a]['success_rate']:.0%}" if a in r["per_ability"] else "-"
            for a in ABILITIES
        ]
        table.add_row(
            r.get("label", r["agent"]),
            f"{o['driving_score']:.1f}",
            f"{o['success_rate']:.0%}",
            f"{o['route_completion']:.0%}",
            f"{o['crash_rate']:.0%}",
            f"{o['overtime_rate']:.0%}",
            *per,
            f"{o['multi_ability']:.0%}",
            f"{r['agent_cpu_over_sim']:.2f}" if r.get("agent_cpu_over_sim") else "-",
        )
    Console(stderr=True, width=max(Console().width, 150)).print(table)


def command_settings(cfg: DictConfig) -> tuple[str, str | None, EvalSettings]:
    """A command's agent (``agent``), checkpoint (``ckpt``) and evaluation settings (the
    ``eval`` node, ``episodes``), checked: a missing or unreadable checkpoint fails here,
    not in a worker (drivelab.evaluate, drivelab.robustness)."""
    kind = str(cfg.agent)
    ckpt = cfg.get("ckpt")
    settings = EvalSettings.from_config(cfg, ckpt)  # validates eval.env_overrides first
    if cfg.get("episodes"):
        settings = replace(settings, episodes=int(cfg.episodes))
    if kind == "checkpoint":
        if not ckpt:
            raise DrivelabError("agent=checkpoint needs ckpt=PATH (a .ckpt from drivelab.train).")
        load_model(ckpt, settings.planner_overrides)  # fail here, not in a worker
    return kind, ckpt, settings


def run(cfg: DictConfig) -> dict[str, Any]:
    check_config(cfg, "evaluate")  # the whole config (episodes, scenarios), before any worker
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    shard = ShardSpec.parse(cfg.eval.get("shard"), "eval.shard")
    if cfg.get("merge"):
        if shard is not None:
            raise DrivelabError(f"merge=true merges every shard; drop eval.shard={shard}.")
        report = merge(run_dir)
        print_report([report])
        return report
    kind, ckpt, settings = command_settings(cfg)
    if kind in REFERENCES and shard is None and settings.gifs_per_scenario == 0:
        # a reference row without GIFs (a study's, Makefile): the pipeline's cache
        report = reference_report(kind, settings, Path(cfg.paths.data_dir) / "references")
    else:
        report = evaluate_agent(kind, settings, out_dir=run_dir, shard=shard)
    report["ckpt"] = ckpt
    name = "eval.json" if shard is None else part_name(shard)
    write_json_atomic(run_dir / name, report)
    print_report([report])
    log.info(
        "%s written to %s%s",
        name,
        run_dir,
        ""
        if shard is None
        else "; once every shard is done, `python -m drivelab.evaluate merge=true "
        "hydra.run.dir=DIR` (DIR: this dir or the one above the shards' dirs) writes "
        "eval.json",
    )
    return report


def part_name(shard: ShardSpec) -> str:
    """The report of evaluation shard ``shard``, in its run dir."""
    return f"eval.part-{shard.tag}.json"


def merge(run_dir: Path) -> dict[str, Any]:
    """``merge=true``: the shards' reports (``eval.part-I-of-N.json`` in ``run_dir`` or in
    its subdirectories, a multirun's job dirs) -> ``run_dir/eval.json``, the same as one
    process evaluating every episode (its ``episodes`` sorted, the metrics aggregated from
    them, each scenario's worst GIF the worst of the shards'). Their GIFs and extras move
    into ``run_dir``. A missing shard, a duplicate or a part of another plan is named and
    nothing is written."""
    found = sorted(
        {*run_dir.glob("eval.part-*-of-*.json"), *run_dir.glob("*/eval.part-*-of-*.json")}
    )
    if not found:
        raise DrivelabError(
            f"Nothing to merge in {run_dir}: no eval.part-I-of-N.json there or in its "
            f"subdirectories. Run the shards first (eval.shard=I/N, e.g. a multirun "
            f"eval.shard=0/2,1/2 hydra.sweep.dir=DIR), then merge=true hydra.run.dir=DIR."
        )
    parts: dict[int, tuple[Path, dict[str, Any]]] = {}
    counts = set()
    for path in found:
        part = read_json_file(
            path,
            "The evaluation shard report",
            "run that shard again (or move the file aside) and merge again.",
        )
        spec = ShardSpec.parse(part.get("shard"), str(path))
        if spec is None or "plan" not in part:
            raise DrivelabError(
                f"{path} is not a readable evaluation shard report: run that "
                f"shard again (or move the file aside) and merge again."
            )
        counts.add(spec.count)
        if spec.index in parts:
            raise DrivelabError(
                f"Two reports of shard {spec}: {parts[spec.index][0]} and "
                f"{path}; move the stale one aside and merge again."
            )
        parts[spec.index] = (path, part)
    if len(counts) > 1:
        raise DrivelabError(
            f"{run_dir} holds the parts of shardings into {sorted(counts)} "
            f"shards ({', '.join(map(str, found))}): merge one sharding."
        )
    count = counts.pop()
    missing = [i for i in range(count) if i not in parts]
    if missing:
        raise DrivelabError(
            f"Cannot merge {run_dir}: shard(s) {', '.join(f'{i}/{count}' for i in missing)} "
            f"have no report (eval.part-I-of-{count}.json) under it. Run "
            + ", ".join(f"eval.shard={i}/{count}" for i in missing)
            + " with the same arguments, then merge again; nothing was written."
        )
    ordered = [parts[i] for i in range(count)]
    plan = ordered[0][1]["plan"]
    for path, part in ordered[1:]:
        other = part["plan"]
        differ = sorted(k for k in set(plan) | set(other) if plan.get(k) != other.get(k))
        if differ:
            raise DrivelabError(
                f"{path} evaluated another plan than {ordered[0][0]} (they "
                f"differ in {differ}): merge the shards of one evaluation."
            )
    summaries = sorted(
        (e for _, p in ordered for e in p["episodes"]), key=lambda e: (e["scenario"], e["seed"])
    )
    planned = [
        (s, plan["first_seed"] + i) for s in plan["scenarios"] for i in range(plan["episodes"])
    ]
    if [(e["scenario"], e["seed"]) for e in summaries] != sorted(planned):
        raise DrivelabError(
            f"The shards' episodes under {run_dir} are not the plan's "
            f"{len(planned)} (each once): run the shards again."
        )
    batch = sorted({p["batch_envs"] for _, p in ordered})
    report = build_report(
        plan["agent"],
        plan["label"],
        summaries,
        batch[0] if len(batch) == 1 else batch,
        plan["env_overrides"],
        sum(p["wall_time_s"] for _, p in ordered),
    )
    # each scenario's worst GIF: the worst of the shards' worst (as evaluate() picks it)
    entries: dict[str, list[tuple[Path, dict[str, Any]]]] = {}
    for path, part in ordered:
        for name, entry in (part.get("gifs") or {}).items():
            entries.setdefault(name, []).append((path.parent, entry))
    gifs = {}
    for name, found_here in sorted(entries.items()):
        _, keep = min(
            found_here,
            key=lambda d_e: (
                d_e[1]["worst_driving_score"],
                int(d_e[1]["worst_episode"].rsplit("-", 1)[1]),
            ),
        )
        for where, entry in found_here:
            if entry is not keep:
                (where / entry["worst"]).unlink(missing_ok=True)
        gifs[name] = {**keep, "first": sorted(f for _, e in found_here for f in e["first"])}
    for path, _ in ordered:  # GIFs and extras into run_dir
        if path.parent != run_dir:
            for sub in ("gifs", "extras"):
                for item in sorted((path.parent / sub).glob("*")):
                    (run_dir / sub).mkdir(parents=True, exist_ok=True)
                    os.replace(item, run_dir / sub / item.name)
                if (path.parent / sub).is_dir() and not any((path.parent / sub).iterdir()):
                    (path.parent / sub).rmdir()
    if gifs:
        report["gifs"] = gifs
    report["ckpt"] = plan["ckpt"]
    report["merged"] = {"shards": count, "parts": [str(p) for p, _ in ordered]}
    write_json_atomic(run_dir / "eval.json", report)
    log.info("merged %d shard report(s) into %s", count, run_dir / "eval.json")
    return report


# eval.shard and merge exist for this command only: keys in conf/ would change the result
# hash of every pipeline run (drivelab.commands.pipeline.result_hash hashes the eval config)
main = hydra_entry(run, config_name="evaluate", overrides=["+eval.shard=null", "+merge=false"])


if __name__ == "__main__":
    main()
