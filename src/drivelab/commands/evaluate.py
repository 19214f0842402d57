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
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from drivelab.config.checks import check_config
from drivelab.config.cli import hydra_entry
from drivelab.errors import DrivelabError
from drivelab.eval.rollout import build_agent, lockstep_batches, run_episode, run_episodes
from drivelab.runs import write_json_atomic

if TYPE_CHECKING:
    from drivelab.data.manifest import ShardSpec

log = logging.getLogger("drivelab.evaluate")
AGENTS = ("expert", "oracle", "constant_velocity", "checkpoint")
__all__ = ["AGENTS", "build_agent", "eval_settings", "evaluate", "run_episode", "run_episodes"]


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
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from drivelab.sim.suite import check_env_overrides, probe_env_overrides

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
    summaries: list[dict[str, Any]] = []
    failures: list[str] = []
    started = time.perf_counter()
    out = str(out_dir) if out_dir else None
    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    ) as progress:
        task = progress.add_task(f"evaluating {label or kind}", total=len(jobs))
        if workers <= 1:
            for part in batches:
                summaries += run_episodes(kind, part, settings, out)
                progress.advance(task, len(part))
        else:
            import multiprocessing as mp

            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
                futures = {
                    pool.submit(run_episodes, kind, part, settings, out): part for part in batches
                }
                for fut in as_completed(futures):
                    try:
                        summaries += fut.result()
                    except Exception as exc:  # noqa: BLE001 - report, keep the other batches
                        names = ", ".join(f"{s}-{seed}" for s, seed, _ in futures[fut])
                        failures.append(f"{names}: {type(exc).__name__}: {exc}")
                    progress.advance(task, len(futures[fut]))
    if failures:
        raise DrivelabError(
            f"{len(failures)} evaluation batch(es) crashed: " + "; ".join(failures[:5])
        )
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
    from drivelab.eval.metrics import aggregate

    report = aggregate(summaries)
    sim_cpu = sum(e.get("sim_cpu_s", 0.0) for e in summaries)
    # the agent's CPU time per simulator step, measured in this run (bench/closed_loop.py
    # measures it side by side with other settings)
    report["agent_cpu_over_sim"] = (
        round(sum(e.get("agent_cpu_s", 0.0) for e in summaries) / sim_cpu, 4)
        if sim_cpu > 0
        else None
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
    import shutil

    from drivelab.eval.metrics import episode_driving_score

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


def _plain_node(node: Any) -> dict[str, Any]:
    """A config mapping (or None) as a plain dict."""
    if node is None:
        return {}
    return (
        dict(OmegaConf.to_container(node, resolve=True))
        if OmegaConf.is_config(node)
        else dict(node)
    )


def eval_settings(cfg: DictConfig, ckpt: str | None = None) -> dict[str, Any]:
    """Plain-dict settings a worker needs (picklable: no OmegaConf objects)."""
    from drivelab.sim.suite import check_env_overrides

    spec = OmegaConf.to_container(cfg.data.spec, resolve=True)
    model = OmegaConf.to_container(cfg.model, resolve=True)
    assert isinstance(model, dict) and isinstance(spec, dict)
    reference = dict(model)
    reference["planner"] = OmegaConf.to_container(cfg.eval.reference_planner, resolve=True)
    return {
        "controller": OmegaConf.to_container(cfg.controller, resolve=True),
        "recorder": OmegaConf.to_container(cfg.collect.recorder, resolve=True),
        "spec": spec,
        "reference_model": reference,
        "ckpt": ckpt,
        "plan_every": int(cfg.eval.plan_every),
        # inference-time planner arguments for a checkpoint (training.checkpoint.load_model)
        "planner_overrides": _plain_node(cfg.eval.get("planner_overrides")),
        "batch_envs": int(cfg.eval.get("batch_envs", 1)),
        # {scenario: {highway-env key: value}}, validated; evaluation only (not collection)
        "env_overrides": check_env_overrides(cfg.eval.get("env_overrides")),
    }


def print_report(reports: list[dict[str, Any]]) -> None:
    """DS, SR, per-ability success for each report, side by side, and the agent's CPU time
    per simulator step in that run."""
    from rich.console import Console
    from rich.table import Table

    from drivelab.sim.base import ABILITIES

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


def run(cfg: DictConfig) -> dict[str, Any]:
    check_config(cfg, "evaluate")  # the whole config (episodes, scenarios), before any worker
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    from drivelab.data.manifest import ShardSpec

    shard = ShardSpec.parse(cfg.eval.get("shard"), "eval.shard")
    if cfg.get("merge"):
        if shard is not None:
            raise DrivelabError(f"merge=true merges every shard; drop eval.shard={shard}.")
        report = merge(run_dir)
        print_report([report])
        return report
    kind = str(cfg.agent)
    ckpt = cfg.get("ckpt")
    settings = eval_settings(cfg, ckpt)  # validates eval.env_overrides first
    if kind == "checkpoint":
        if not ckpt:
            raise DrivelabError("agent=checkpoint needs ckpt=PATH (a .ckpt from drivelab.train).")
        from drivelab.training.checkpoint import load_model

        load_model(ckpt, settings["planner_overrides"])  # fail here, not in a worker
    scenarios = list(cfg.eval.scenarios) if cfg.eval.get("scenarios") else None
    if scenarios is None:
        from drivelab.sim.suite import suite_names

        scenarios = suite_names()
    episodes = int(cfg.get("episodes") or cfg.eval.episodes_per_scenario)
    report = evaluate(
        kind,
        settings,
        scenarios,
        episodes,
        int(cfg.eval.first_seed),
        int(cfg.workers),
        run_dir,
        int(cfg.eval.gifs_per_scenario),
        shard=shard,
    )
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
    import os

    from drivelab.data.manifest import ShardSpec
    from drivelab.runs import read_json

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
        part = read_json(path)
        spec = ShardSpec.parse(part.get("shard"), str(path)) if part else None
        if part is None or spec is None or "plan" not in part:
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
