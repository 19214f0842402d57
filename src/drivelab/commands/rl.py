"""``python -m drivelab.rl [hydra overrides]``: train an acting planner in the suite, then
drive it through the evaluator.

The run dir gets what ``drivelab.commands.train`` writes (``status.json`` at once,
``checkpoints/last.ckpt`` every epoch, ``metrics.json`` only on success; wandb offline + CSV)
plus ``checkpoints/replay.pt`` (the replay, for resuming), and with ``evaluate=true`` (default)
``eval.json`` (the evaluator's report on ``eval.scenarios``, default the training
scenarios) and ``result.json`` (what a study's report reads). Started again in the same run
dir, a killed run resumes from ``last.ckpt`` and its replay; a finished one (its
``result.json`` matches the config) is skipped, so a sweep is re-runnable.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from drivelab.commands.train import resume_path, start_run
from drivelab.config.checks import ConfigError, check_config, raise_all, unknown_scenarios
from drivelab.config.cli import hydra_entry
from drivelab.errors import CompositionError, DrivelabError
from drivelab.runs import (
    config_hash,
    git_revision,
    read_json,
    run_status,
    to_plain,
    write_json_atomic,
)
from drivelab.schema import EGO_DIM, GOAL_DIM
from drivelab.sim.suite import check_env_overrides
from drivelab.training.trainer import build_trainer, finish_loggers

log = logging.getLogger("drivelab.rl")


def rl_settings(cfg: DictConfig) -> dict[str, Any]:
    """The module's ``rl`` hyper-parameters: the training keys and the environment's."""
    rl = dict(to_plain(cfg.rl))
    env = dict(to_plain(cfg.env))
    rl.pop("predictor", None)
    return {**rl, **env, "seed": int(cfg.seed)}


def predictor_node(cfg: DictConfig) -> dict[str, Any] | None:
    """The predictor's config from its checkpoint (``rl.predictor.ckpt``), or None."""
    node = to_plain(cfg.rl.get("predictor"))
    if not node:
        return None
    ckpt = node.get("ckpt") if isinstance(node, dict) else None
    if not ckpt:
        raise CompositionError(
            f"rl.predictor={node!r}: give the trajectory predictor's checkpoint as "
            f"rl.predictor.ckpt=PATH (`make stf-predictor` trains them), or rl.predictor=null."
        )
    # local (import cost): Lightning takes seconds; `python -m drivelab.rl --help` and the
    # config checks do not pay for it
    from drivelab.training.checkpoint import load_checkpoint

    hp = load_checkpoint(ckpt).get("hyper_parameters") or {}
    if "predictor" not in hp:
        raise CompositionError(
            f"rl.predictor.ckpt={ckpt} is not a trajectory predictor's checkpoint (no "
            f"hyper_parameters.predictor): point it at a predictor.ckpt from make stf-predictor."
        )
    return dict(hp["predictor"])


def build_module(cfg: DictConfig):
    """The :class:`ReinforcementModule`, the predictor's weights loaded from its checkpoint."""
    # local (import cost): Lightning, as in predictor_node
    from drivelab.training.reinforcement import ReinforcementModule

    model = to_plain(cfg.model)
    predictor = predictor_node(cfg)
    module = ReinforcementModule(model=model, rl=rl_settings(cfg), predictor=predictor)
    if predictor is not None:
        # local (import cost): Lightning, as in predictor_node
        from drivelab.training.checkpoint import load_predictor

        trained = load_predictor(cfg.rl.predictor.ckpt)
        module.predictor.load_state_dict(trained.state_dict())
        module.predictor.eval()
    return module


def rl_problems(cfg: DictConfig) -> list[DrivelabError]:
    """Everything checkable before an env starts: scenarios, the policy against the state,
    the replay against the batch."""
    problems: list[DrivelabError] = list(unknown_scenarios(cfg.env.scenarios, "env.scenarios"))
    if cfg.eval.get("scenarios"):
        problems += unknown_scenarios(cfg.eval.scenarios, "eval.scenarios")
    for key in ("env_steps", "num_envs", "steps_per_epoch", "buffer_size"):
        if int(cfg.rl[key]) < 1:
            problems.append(ConfigError(f"rl.{key}={cfg.rl[key]} must be >= 1"))
    if int(cfg.env.action_repeat) < 1:
        problems.append(ConfigError(f"env.action_repeat={cfg.env.action_repeat} must be >= 1"))
    if problems:
        return problems
    try:
        module = build_module(cfg)
    except DrivelabError as exc:
        return [exc]
    batch = int(getattr(module.planner, "batch_size", 1))
    if int(cfg.rl.buffer_size) < batch:
        problems.append(
            ConfigError(
                f"rl.buffer_size={cfg.rl.buffer_size} is smaller than the planner's batch "
                f"(model.planner.batch_size={batch}): the replay must hold at least one batch. "
                f"Raise rl.buffer_size or lower the batch."
            )
        )
    return problems


def eval_settings(cfg: DictConfig, ckpt: str) -> dict[str, Any]:
    """What :func:`drivelab.commands.evaluate.evaluate` needs to drive an RL checkpoint."""
    return {
        "controller": to_plain(cfg.controller),
        "recorder": {},
        "spec": {"horizon": 4, "ego_dim": EGO_DIM, "goal_dim": GOAL_DIM},
        "reference_model": None,
        "ckpt": ckpt,
        "plan_every": 1,
        "planner_overrides": {},
        "batch_envs": int(cfg.eval.get("batch_envs", 1)),
        "env_overrides": check_env_overrides(cfg.env.get("env_overrides") or None, "env"),
    }


def fit(cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    """Build, train (resuming), return the metrics.json content."""
    # local (import cost): Lightning, as in predictor_node
    from drivelab.training.reinforcement import epochs_for

    started = time.perf_counter()
    start_run(cfg)
    module = build_module(cfg)
    module.run_dir = run_dir
    trainer, loggers = build_trainer(
        cfg,
        run_dir,
        module,
        max_epochs=epochs_for(cfg.rl.env_steps, cfg.rl.steps_per_epoch, cfg.rl.num_envs),
    )
    ckpt_path = resume_path(cfg, run_dir / "checkpoints" / "last.ckpt")
    try:
        trainer.fit(module, ckpt_path=ckpt_path)
    finally:
        module.close_envs()
    finish_loggers(loggers)
    recent = list(module._recent)
    mean = (lambda k: sum(e[k] for e in recent) / len(recent)) if recent else (lambda k: None)
    wall = time.perf_counter() - started
    return {
        "seed": int(cfg.seed),
        "env_steps": int(module.env_steps),
        "episodes": int(module.episodes),
        "updates": int(module.grad_updates),
        "train_seconds": round(module.train_seconds(), 1),
        "epochs": int(trainer.current_epoch),
        "train/episode_return": mean("return"),
        "train/episode_success": mean("success"),
        "train/episode_crash": mean("crash"),
        "wall_time_s": round(wall, 3),  # this process's (a resumed run's last part)
        # over the training time of every part: a resumed run's wall time is its last part's
        "env_steps_per_s": round(module.env_steps / max(module.train_seconds(), 1e-9), 2),
        "resumed": ckpt_path is not None,
    }


def evaluate_policy(cfg: DictConfig, ckpt: Path, run_dir: Path) -> dict[str, Any]:
    """The trained policy through the evaluator on ``eval.scenarios`` (default the training
    scenarios), into ``run_dir/eval``."""
    # local (import cost): the evaluate command imports Lightning (its checkpoint rows)
    from drivelab.commands import evaluate as ev

    settings = ev.EvalSettings(
        scenarios=list(cfg.eval.get("scenarios") or cfg.env.scenarios),
        episodes=int(cfg.eval.episodes_per_scenario),
        first_seed=int(cfg.eval.first_seed),
        workers=int(cfg.workers),
        gifs_per_scenario=int(cfg.eval.gifs_per_scenario),
        **eval_settings(cfg, str(ckpt)),
    )
    report = ev.evaluate_agent(
        "checkpoint", settings, out_dir=run_dir / "eval", label=f"model ({cfg.model.planner.name})"
    )
    report["ckpt"] = str(ckpt)
    ev.print_report([report])
    return report


def write_result(cfg: DictConfig, run_dir: Path, report: dict[str, Any], chash: str) -> dict:
    # local (import cost): the pipeline imports the evaluate command (Lightning), the report
    # pandas; only a finished run writes its result
    from drivelab.commands.pipeline import study_coordinates
    from drivelab.commands.report import episode_records

    metrics = read_json(run_dir / "metrics.json") or {}
    result = {
        **study_coordinates(cfg),
        "seed": int(cfg.seed),
        "scale": str(cfg.get("scale_name", "")),
        "planner": str(cfg.model.planner.name),
        "env": str(HydraConfig.get().runtime.choices.get("env", "")),
        "predictor": metrics.get("predictor"),
        "overall": report.get("overall", {}),
        "per_ability": report.get("per_ability", {}),
        "per_scenario": report.get("per_scenario", {}),
        "episodes": episode_records(report.get("episodes") or []),
        "train": {k: v for k, v in metrics.items() if k not in ("config_hash", "git_rev")},
        "train_wall_time_s": metrics.get("wall_time_s"),
        "eval_wall_time_s": report.get("wall_time_s"),
        "config_hash": chash,
        "result_hash": chash,
        "git_rev": git_revision(),
    }
    write_json_atomic(run_dir / "result.json", result)
    return result


def run(cfg: DictConfig) -> dict[str, Any] | None:
    """The Hydra task: check, train (resuming), evaluate, write the run dir's files."""
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    chash = config_hash(cfg)
    done = read_json(run_dir / "result.json")
    if done and done.get("result_hash") == chash and cfg.get("resume", True):
        log.info("%s already holds result.json for this config: skipping", run_dir)
        return done
    with run_status(run_dir, chash) as status:
        check_config(cfg, "rl", run_dir)
        raise_all(rl_problems(cfg))
        status.running(resume=bool(cfg.get("resume")))
        metrics = fit(cfg, run_dir)
        metrics["predictor"] = (predictor_node(cfg) or {}).get("name")
        metrics.update(config_hash=chash, git_rev=git_revision())
        write_json_atomic(run_dir / "metrics.json", metrics)
        report = None
        if cfg.get("evaluate", True):
            report = evaluate_policy(cfg, run_dir / "checkpoints" / "last.ckpt", run_dir)
            write_json_atomic(run_dir / "eval.json", report)
            write_result(cfg, run_dir, report, chash)
    log.info("run dir: %s (checkpoints, metrics.json, eval.json, result.json)", run_dir)
    return report


main = hydra_entry(run, config_name="rl")
