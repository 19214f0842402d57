"""``python -m drivelab.evaluate agent=expert|oracle|constant_velocity|checkpoint [ckpt=PATH]
[episodes=N] [scale=...]``: drive the scenario suite closed-loop and score it.

Episodes run in ``workers`` processes, each driving lockstep batches of up to
``eval.batch_envs`` episodes (:mod:`drivelab.eval.rollout`: a model agent plans for the whole
batch in one forward pass; episodes stay independent). The run dir (``hydra.run.dir``) gets
``eval.json`` (sections ``overall``, ``per_scenario.<name>``, ``per_ability.<name>`` and the
per-episode summaries), ``extras/<episode>.npz`` with every step's planner extras (routing
probabilities, selected frames, waypoints) and a few episodes as ``gifs/<episode>.gif``.
Evaluation seeds start at ``eval.first_seed`` so they never overlap the training seeds.

``eval.env_overrides.<scenario>.<key>=<value>`` changes a key of that scenario's highway-env
``default_config()`` for this evaluation only (harder traffic for a checkpoint trained on the
default suite; drivelab's commands turn the plain form into Hydra's ``++``,
:func:`drivelab.cli.plain_env_overrides`). Overrides are validated before any episode runs
and recorded in ``eval.json`` (``env_overrides``).
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from drivelab.cli import hydra_entry
from drivelab.errors import DrivelabError
from drivelab.eval.rollout import build_agent, lockstep_batches, run_episode, run_episodes
from drivelab.training.runinfo import write_json_atomic

log = logging.getLogger("drivelab.evaluate")
AGENTS = ("expert", "oracle", "constant_velocity", "checkpoint")
__all__ = ["AGENTS", "build_agent", "eval_settings", "evaluate", "run_episode", "run_episodes"]


def evaluate(kind: str, settings: dict[str, Any], scenarios: list[str], episodes: int,
             first_seed: int, workers: int, out_dir: Path | None,
             gifs_per_scenario: int = 1, label: str | None = None) -> dict[str, Any]:
    """Run ``episodes`` per scenario with ``workers`` processes; aggregate into the report."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from drivelab.eval.metrics import aggregate
    from drivelab.sim.suite import check_env_overrides, probe_env_overrides

    if kind not in AGENTS:
        raise DrivelabError(f"agent={kind} is unknown; choose one of {', '.join(AGENTS)}.")
    overrides = check_env_overrides(settings.get("env_overrides"))
    unused = sorted(set(overrides) - set(scenarios))
    if unused:
        log.warning("eval.env_overrides for %s: not among the scenarios evaluated (%s)",
                    ", ".join(unused), ", ".join(scenarios))
    overrides = {s: o for s, o in overrides.items() if s in scenarios}
    probe_env_overrides(overrides, first_seed)  # a bad value fails here, not in a worker
    settings = {**settings, "env_overrides": overrides}
    jobs = [(s, first_seed + i, i < gifs_per_scenario) for s in scenarios
            for i in range(episodes)]
    batches = lockstep_batches(jobs, int(settings.get("batch_envs", 1)), workers)
    summaries: list[dict[str, Any]] = []
    failures: list[str] = []
    started = time.perf_counter()
    out = str(out_dir) if out_dir else None
    with Progress("[progress.description]{task.description}", BarColumn(),
                  MofNCompleteColumn(), TimeElapsedColumn()) as progress:
        task = progress.add_task(f"evaluating {label or kind}", total=len(jobs))
        if workers <= 1:
            for part in batches:
                summaries += run_episodes(kind, part, settings, out)
                progress.advance(task, len(part))
        else:
            import multiprocessing as mp

            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
                futures = {pool.submit(run_episodes, kind, part, settings, out): part
                           for part in batches}
                for fut in as_completed(futures):
                    try:
                        summaries += fut.result()
                    except Exception as exc:  # noqa: BLE001 - report, keep the other batches
                        names = ", ".join(f"{s}-{seed}" for s, seed, _ in futures[fut])
                        failures.append(f"{names}: {type(exc).__name__}: {exc}")
                    progress.advance(task, len(futures[fut]))
    if failures:
        raise DrivelabError(f"{len(failures)} evaluation batch(es) crashed: "
                            + "; ".join(failures[:5]))
    summaries.sort(key=lambda e: (e["scenario"], e["seed"]))
    report = aggregate(summaries)
    sim_cpu = sum(e.get("sim_cpu_s", 0.0) for e in summaries)
    # the agent's CPU time per simulator step, measured in this run (bench/closed_loop.py
    # measures it side by side with other settings)
    report["agent_cpu_over_sim"] = (round(sum(e.get("agent_cpu_s", 0.0) for e in summaries)
                                          / sim_cpu, 4) if sim_cpu > 0 else None)
    report["batch_envs"] = int(settings.get("batch_envs", 1))
    report["env_overrides"] = overrides  # what the scenarios ran with, beside their defaults
    report.update(agent=kind, label=label or kind, episodes=summaries,
                  wall_time_s=round(time.perf_counter() - started, 2),
                  episodes_per_minute=round(60 * len(summaries)
                                            / max(time.perf_counter() - started, 1e-9), 2))
    return report


def _plain_node(node: Any) -> dict[str, Any]:
    """A config mapping (or None) as a plain dict."""
    if node is None:
        return {}
    return dict(OmegaConf.to_container(node, resolve=True)) if OmegaConf.is_config(node) \
        else dict(node)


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
        # inference-time planner arguments for a checkpoint (drivelab.checkpoint.load_model)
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
    table = Table(title="closed-loop evaluation" + (
        " (env overrides: " + ", ".join(f"{s}.{k}={v}" for s, o in changed.items()
                                        for k, v in o.items()) + ")" if changed else ""))
    for col in ("agent", "DS", "SR", "RC", "crash", "overtime", *ABILITIES, "multi-ability",
                "agent/sim CPU"):
        table.add_column(col, justify="left" if col == "agent" else "right")
    for r in reports:
        o = r["overall"]
        per = [f"{r['per_ability'][a]['success_rate']:.0%}" if a in r["per_ability"] else "-"
               for a in ABILITIES]
        table.add_row(r.get("label", r["agent"]), f"{o['driving_score']:.1f}",
                      f"{o['success_rate']:.0%}", f"{o['route_completion']:.0%}",
                      f"{o['crash_rate']:.0%}", f"{o['overtime_rate']:.0%}", *per,
                      f"{o['multi_ability']:.0%}",
                      f"{r['agent_cpu_over_sim']:.2f}" if r.get("agent_cpu_over_sim") else "-")
    Console(stderr=True, width=max(Console().width, 150)).print(table)


def run(cfg: DictConfig) -> dict[str, Any]:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    kind = str(cfg.agent)
    ckpt = cfg.get("ckpt")
    settings = eval_settings(cfg, ckpt)  # validates eval.env_overrides first
    if kind == "checkpoint":
        if not ckpt:
            raise DrivelabError("agent=checkpoint needs ckpt=PATH (a .ckpt from drivelab.train).")
        from drivelab.checkpoint import load_model

        load_model(ckpt, settings["planner_overrides"])  # fail here, not in a worker
    scenarios = list(cfg.eval.scenarios) if cfg.eval.get("scenarios") else None
    if scenarios is None:
        from drivelab.sim.suite import SCENARIOS

        scenarios = list(SCENARIOS)
    episodes = int(cfg.get("episodes") or cfg.eval.episodes_per_scenario)
    report = evaluate(kind, settings, scenarios, episodes,
                      int(cfg.eval.first_seed), int(cfg.workers), run_dir,
                      int(cfg.eval.gifs_per_scenario))
    report["ckpt"] = ckpt
    write_json_atomic(run_dir / "eval.json", report)
    print_report([report])
    log.info("eval.json written to %s", run_dir)
    return report


main = hydra_entry(run, config_name="evaluate")


if __name__ == "__main__":
    main()
