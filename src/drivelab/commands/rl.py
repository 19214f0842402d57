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
from omegaconf import DictConfig, OmegaConf

from drivelab.config.cli import hydra_entry
from drivelab.errors import CompositionError, DrivelabError
from drivelab.runs import config_hash, git_revision, read_json, write_json_atomic

log = logging.getLogger("drivelab.rl")


def _plain(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


def rl_settings(cfg: DictConfig) -> dict[str, Any]:
    """The module's ``rl`` hyper-parameters: the training keys and the environment's."""
    rl = dict(_plain(cfg.rl))
    env = dict(_plain(cfg.env))
    rl.pop("predictor", None)
    return {**rl, **env, "seed": int(cfg.seed)}


def predictor_node(cfg: DictConfig) -> dict[str, Any] | None:
    """The predictor's config from its checkpoint (``rl.predictor.ckpt``), or None."""
    node = _plain(cfg.rl.get("predictor"))
    if not node:
        return None
    ckpt = node.get("ckpt") if isinstance(node, dict) else None
    if not ckpt:
        raise CompositionError(
            f"rl.predictor={node!r}: give the trajectory predictor's checkpoint as "
            f"rl.predictor.ckpt=PATH (`make stf-predictor` trains them), or rl.predictor=null."
        )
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
    from drivelab.training.reinforcement import ReinforcementModule

    model = _plain(cfg.model)
    predictor = predictor_node(cfg)
    module = ReinforcementModule(model=model, rl=rl_settings(cfg), predictor=predictor)
    if predictor is not None:
        from drivelab.training.checkpoint import load_predictor

        trained = load_predictor(cfg.rl.predictor.ckpt)
        module.predictor.load_state_dict(trained.state_dict())
        module.predictor.eval()
    return module


def rl_problems(cfg: DictConfig) -> list[DrivelabError]:
    """Everything checkable before an env starts: scenarios, the policy against the state,
    the replay against the batch."""
    from drivelab.config.checks import ConfigError, unknown_scenarios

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
    from drivelab.schema import EGO_DIM, GOAL_DIM
    from drivelab.sim.suite import check_env_overrides

    return {
        "controller": _plain(cfg.controller),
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
    from drivelab.commands.train import (
        _instantiate,
        callbacks_and_loggers,
        finish_loggers,
        resume_path,
        start_run,
    )
    from drivelab.training.reinforcement import epochs_for

    started = time.perf_counter()
    start_run(cfg)
    module = build_module(cfg)
    module.run_dir = run_dir
    callbacks, loggers = callbacks_and_loggers(cfg)
    trainer = _instantiate(
        cfg.trainer,
        "trainer",
        callbacks=callbacks,
        logger=loggers or False,
        default_root_dir=str(run_dir),
        max_epochs=epochs_for(cfg.rl.env_steps, cfg.rl.steps_per_epoch, cfg.rl.num_envs),
    )
    ckpt_path = resume_path(cfg, run_dir / "checkpoints" / "last.ckpt")
    trainer.fit(module, ckpt_path=ckpt_path)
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
    from drivelab.commands import evaluate as ev

    scenarios = list(cfg.eval.scenarios) if cfg.eval.get("scenarios") else list(cfg.env.scenarios)
    report = ev.evaluate(
        "checkpoint",
        eval_settings(cfg, str(ckpt)),
        scenarios,
        int(cfg.eval.episodes_per_scenario),
        int(cfg.eval.first_seed),
        int(cfg.workers),
        run_dir / "eval",
        int(cfg.eval.gifs_per_scenario),
        label=f"model ({cfg.model.planner.name})",
    )
    report["ckpt"] = str(ckpt)
    ev.print_report([report])
    return report


def write_result(cfg: DictConfig, run_dir: Path, report: dict[str, Any], chash: str) -> dict:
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
    from drivelab.config.checks import check_config, raise_all

    run_dir = Path(HydraConfig.get().runtime.output_dir)
    status_path = run_dir / "status.json"
    chash = config_hash(cfg)
    done = read_json(run_dir / "result.json")
    if done and done.get("result_hash") == chash and cfg.get("resume", True):
        log.info("%s already holds result.json for this config: skipping", run_dir)
        return done
    try:
        check_config(cfg, "rl", run_dir)
        raise_all(rl_problems(cfg))
        previous = read_json(status_path)
        if previous and previous.get("config_hash") not in (None, chash) and cfg.get("resume"):
            raise CompositionError(
                f"{run_dir} holds a run of a different config (hash "
                f"{previous['config_hash']}, now {chash}); resuming would mix them. Pick a new "
                f"hydra.run.dir, or pass resume=false to start over there."
            )
        write_json_atomic(status_path, {"status": "running", "config_hash": chash})
        metrics = fit(cfg, run_dir)
        metrics["predictor"] = (predictor_node(cfg) or {}).get("name")
        metrics.update(config_hash=chash, git_rev=git_revision())
        write_json_atomic(run_dir / "metrics.json", metrics)
        report = None
        if cfg.get("evaluate", True):
            report = evaluate_policy(cfg, run_dir / "checkpoints" / "last.ckpt", run_dir)
            write_json_atomic(run_dir / "eval.json", report)
            write_result(cfg, run_dir, report, chash)
    except BaseException as exc:
        write_json_atomic(
            status_path,
            {
                "status": "failed",
                "error": f"{type(exc).__name__}: {exc}",
                "error_type": type(exc).__name__,
                "config_hash": chash,
            },
        )
        raise
    write_json_atomic(status_path, {"status": "succeeded", "config_hash": chash})
    log.info("run dir: %s (checkpoints, metrics.json, eval.json, result.json)", run_dir)
    return report


main = hydra_entry(run, config_name="rl")
