"""``python -m drivelab.evaluate agent=expert|oracle|constant_velocity|checkpoint [ckpt=PATH]
[episodes=N] [scale=...]``: drive the scenario suite closed-loop and score it.

Episodes run in ``workers`` processes; the run dir (``hydra.run.dir``) gets ``eval.json``
(sections ``overall``, ``per_scenario.<name>``, ``per_ability.<name>`` and the per-episode
summaries), ``extras/<episode>.npz`` with every step's planner extras (routing
probabilities, selected frames, waypoints) and a few episodes as ``gifs/<episode>.gif``.
Evaluation seeds start at ``eval.first_seed`` so they never overlap the training seeds.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from drivelab.cli import hydra_entry
from drivelab.errors import DrivelabError
from drivelab.training.runinfo import write_json_atomic

log = logging.getLogger("drivelab.evaluate")
AGENTS = ("expert", "oracle", "constant_velocity", "checkpoint")
_AGENT_CACHE: dict[str, Any] = {}


def build_agent(kind: str, settings: dict[str, Any]) -> Any:
    """The agent for ``kind`` (cached per worker process: checkpoints load once)."""
    from drivelab.agent import ExpertAgent, ModelAgent, WaypointOracle
    from drivelab.sim.control import PIDController

    controller = PIDController(**settings["controller"])
    if kind == "expert":
        return ExpertAgent()
    if kind == "oracle":
        return WaypointOracle(controller, horizon=settings["spec"]["horizon"])
    key = f"{kind}:{settings.get('ckpt')}"
    if key not in _AGENT_CACHE:
        if kind == "checkpoint":
            from drivelab.checkpoint import load_model

            _AGENT_CACHE[key] = load_model(settings["ckpt"])
        else:  # constant_velocity: the reference planner plugin behind the same Agent
            from drivelab.training.imitation import ImitationModule

            _AGENT_CACHE[key] = ImitationModule(model=settings["reference_model"],
                                                spec=settings["spec"], optimizer={}).eval()
    return ModelAgent(_AGENT_CACHE[key], controller, plan_every=settings.get("plan_every", 1))


def run_episode(kind: str, scenario: str, seed: int, settings: dict[str, Any],
                out_dir: str | None = None, gif: bool = False) -> dict[str, Any]:
    """One closed-loop episode; returns its summary (ScenarioStatus facts + reward, time)."""
    from drivelab.sim.record import StepRecorder
    from drivelab.sim.suite import SCENARIOS, make_env

    started = time.perf_counter()
    env = make_env(scenario)
    agent = build_agent(kind, settings)
    recorder = StepRecorder(**settings.get("recorder", {}), bev=False)
    frames, extras, motion = [], [], []
    reward, steps, info = 0.0, 0, {}
    no_action = np.zeros(2, np.float32)
    try:
        env.reset(seed=seed)
        agent.reset(env)
        while True:
            record = recorder.record(env, no_action) if agent.needs_observation else {}
            action = np.asarray(agent.act(env, record), np.float32)
            if agent.extras:
                extras.append({**agent.extras,
                               "planned": np.asarray(getattr(agent, "planned", True), bool)})
                ego = env.unwrapped.vehicle  # logged ego motion, for behavioural phases (Fig. 4)
                motion.append((*ego.position, ego.heading, ego.speed, *action))
            if gif:
                frames.append(env.render())
            _, r, terminated, truncated, info = env.step(action)
            reward += float(r)
            steps += 1
            if terminated or truncated:
                break
    finally:
        env.close()
    status = dict(info.get("drivelab", {}))
    status.pop("extras", None)
    episode = f"{scenario}-{seed:06d}"
    if out_dir and extras:
        keys = sorted(set().union(*extras))
        arrays = {k.replace("/", "__"): np.stack([e[k] for e in extras if k in e]) for k in keys}
        arrays["ego_motion"] = np.asarray(motion, np.float32)  # x, y, heading, speed, acc, steer
        Path(out_dir, "extras").mkdir(parents=True, exist_ok=True)
        np.savez_compressed(Path(out_dir, "extras", f"{episode}.npz"), **arrays)
    if out_dir and frames:
        import imageio.v3 as iio

        Path(out_dir, "gifs").mkdir(parents=True, exist_ok=True)
        iio.imwrite(Path(out_dir, "gifs", f"{episode}.gif"), np.stack(frames[::2]),
                    duration=200, loop=0)
    return {"episode": episode, "agent": kind, "scenario": scenario,
            "ability": SCENARIOS[scenario].ability, "seed": seed, "steps": steps,
            "reward": reward, "wall_time": round(time.perf_counter() - started, 3), **status}


def evaluate(kind: str, settings: dict[str, Any], scenarios: list[str], episodes: int,
             first_seed: int, workers: int, out_dir: Path | None,
             gifs_per_scenario: int = 1, label: str | None = None) -> dict[str, Any]:
    """Run ``episodes`` per scenario with ``workers`` processes; aggregate into the report."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from drivelab.eval.metrics import aggregate

    if kind not in AGENTS:
        raise DrivelabError(f"agent={kind} is unknown; choose one of {', '.join(AGENTS)}.")
    jobs = [(s, first_seed + i, i < gifs_per_scenario) for s in scenarios
            for i in range(episodes)]
    summaries: list[dict[str, Any]] = []
    failures: list[str] = []
    started = time.perf_counter()
    out = str(out_dir) if out_dir else None
    with Progress("[progress.description]{task.description}", BarColumn(),
                  MofNCompleteColumn(), TimeElapsedColumn()) as progress:
        task = progress.add_task(f"evaluating {label or kind}", total=len(jobs))
        if workers <= 1:
            for s, seed, gif in jobs:
                summaries.append(run_episode(kind, s, seed, settings, out, gif))
                progress.advance(task)
        else:
            import multiprocessing as mp

            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
                futures = {pool.submit(run_episode, kind, s, seed, settings, out, gif): (s, seed)
                           for s, seed, gif in jobs}
                for fut in as_completed(futures):
                    try:
                        summaries.append(fut.result())
                    except Exception as exc:  # noqa: BLE001 - report, keep the other episodes
                        s, seed = futures[fut]
                        failures.append(f"{s}-{seed}: {type(exc).__name__}: {exc}")
                    progress.advance(task)
    if failures:
        raise DrivelabError(f"{len(failures)} evaluation episode(s) crashed: "
                            + "; ".join(failures[:5]))
    summaries.sort(key=lambda e: (e["scenario"], e["seed"]))
    report = aggregate(summaries)
    report.update(agent=kind, label=label or kind, episodes=summaries,
                  wall_time_s=round(time.perf_counter() - started, 2),
                  episodes_per_minute=round(60 * len(summaries)
                                            / max(time.perf_counter() - started, 1e-9), 2))
    return report


def eval_settings(cfg: DictConfig, ckpt: str | None = None) -> dict[str, Any]:
    """Plain-dict settings a worker needs (picklable: no OmegaConf objects)."""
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
    }


def print_report(reports: list[dict[str, Any]]) -> None:
    """DS, SR, per-ability success for each report, side by side."""
    from rich.console import Console
    from rich.table import Table

    from drivelab.sim.base import ABILITIES

    table = Table(title="closed-loop evaluation")
    for col in ("agent", "DS", "SR", "RC", "crash", "overtime", *ABILITIES, "multi-ability"):
        table.add_column(col, justify="left" if col == "agent" else "right")
    for r in reports:
        o = r["overall"]
        per = [f"{r['per_ability'][a]['success_rate']:.0%}" if a in r["per_ability"] else "-"
               for a in ABILITIES]
        table.add_row(r.get("label", r["agent"]), f"{o['driving_score']:.1f}",
                      f"{o['success_rate']:.0%}", f"{o['route_completion']:.0%}",
                      f"{o['crash_rate']:.0%}", f"{o['overtime_rate']:.0%}", *per,
                      f"{o['multi_ability']:.0%}")
    Console(stderr=True, width=max(Console().width, 150)).print(table)


def run(cfg: DictConfig) -> dict[str, Any]:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    kind = str(cfg.agent)
    ckpt = cfg.get("ckpt")
    if kind == "checkpoint":
        if not ckpt:
            raise DrivelabError("agent=checkpoint needs ckpt=PATH (a .ckpt from drivelab.train).")
        from drivelab.checkpoint import load_model

        load_model(ckpt)  # fail here, with the checkpoint's name, not in a worker
    scenarios = list(cfg.eval.scenarios) if cfg.eval.get("scenarios") else None
    if scenarios is None:
        from drivelab.sim.suite import SCENARIOS

        scenarios = list(SCENARIOS)
    episodes = int(cfg.get("episodes") or cfg.eval.episodes_per_scenario)
    report = evaluate(kind, eval_settings(cfg, ckpt), scenarios, episodes,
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
