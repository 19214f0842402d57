"""``make train`` (``python -m drivelab.pipeline``): the main job, end to end.

1. collect the expert dataset if it is absent or incomplete (``drivelab.commands.collect`` resumes);
2. train the configured experiment (``drivelab.commands.train``: metrics.json, checkpoints);
3. drive the best checkpoint closed-loop through the suite, beside the reference rows
   (expert, waypoint oracle, constant velocity; cached per evaluation setting under the
   data root, since they do not depend on the model):
   :func:`drivelab.commands.evaluate.evaluate_checkpoint`;
4. print DS, SR and per-ability success side by side and write ``eval.json`` in the run dir;
5. write ``result.json``: the one file a study's report step reads (experiment, seed, the
   swept values, closed-loop metrics, Table 3's specialisation metrics, validation metrics).

``eval.references`` lists the reference rows (default expert and constant velocity; the
waypoint oracle, the controller's ceiling, is the most expensive, ~11x a simulator step per
step: ``eval.references=[expert,oracle,constant_velocity]`` or ``true`` adds it).
In a sweep (``sweeps/``) every job is one pipeline run. ``eval.references=false`` skips the
reference rows (the study computes them once); a job whose ``result.json`` matches its config
hash (training, evaluation and controller settings) is skipped, and a killed one resumes from
its ``last.ckpt``, so a study is re-runnable.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from drivelab import registry
from drivelab.commands import train as tr
from drivelab.commands.collect import collect, collect_sources, print_summary
from drivelab.commands.evaluate import evaluate_checkpoint
from drivelab.commands.report import episode_records
from drivelab.commands.stages import run_stages
from drivelab.config.checks import check_config
from drivelab.config.cli import hydra_entry
from drivelab.errors import DrivelabError
from drivelab.eval.metric import extras_numbers
from drivelab.runs import (
    RunStatus,
    config_hash,
    git_revision,
    is_rank_zero,
    read_json,
    run_status,
    write_json_atomic,
)
from drivelab.sim.suite import check_env_overrides, probe_env_overrides

log = logging.getLogger("drivelab.pipeline")
#: eval keys newer than the studies' results, with their defaults (see result_hash)
NEW_EVAL_DEFAULTS = {
    "planner_overrides": {},
    "closed_loop": True,
    "openloop": False,
    "variants": {},
}


def _uses_expert_data(cfg: DictConfig) -> bool:
    return "root" in cfg.data and "EpisodeSource" in str(cfg.data.source.get("_target_", ""))


def study_coordinates(cfg: DictConfig) -> dict[str, Any]:
    """The experiment choice and the command-line overrides of this job (its study coordinates),
    as every ``result.json`` records them; public (docs/plugin-api.md) for plugins' commands."""
    hc = HydraConfig.get()
    overrides = {}
    for item in hc.overrides.task:
        key, _, value = item.partition("=")
        overrides[key.lstrip("+~")] = value
    return {"experiment": hc.runtime.choices.get("experiment") or "default", "overrides": overrides}


def result_hash(cfg: DictConfig) -> str:
    """The training config hash plus the evaluation and controller settings: what a
    ``result.json`` depends on (``config_hash`` leaves eval and controller out, because a
    checkpoint does not depend on them)."""
    extra = {
        k: OmegaConf.to_container(cfg[k], resolve=True) for k in ("eval", "controller") if k in cfg
    }
    # eval keys added later, at their defaults, leave earlier results' hashes unchanged
    for key, default in NEW_EVAL_DEFAULTS.items():
        if extra.get("eval", {}).get(key, default) == default:
            extra.get("eval", {}).pop(key, None)
    blob = json.dumps({"config": config_hash(cfg), **extra}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def _openloop_summary(report: dict[str, Any] | None) -> dict[str, Any] | None:
    """What result.json keeps of an open-loop report: overall and per-scenario metrics and
    the trust-region score (no FPS, no per-frame arrays)."""
    if not report:
        return None
    keep = ("overall", "per_scenario", "trust_region", "windows", "episodes", "dataset")
    out = {k: report.get(k) for k in keep}
    if isinstance(out.get("trust_region"), dict):
        out["trust_region"] = {k: v for k, v in out["trust_region"].items() if k != "frames_scores"}
    return out


def write_result(cfg: DictConfig, run_dir: Path, report: dict[str, Any], chash: str) -> dict:
    """``result.json``: what a study's report reads from one job (see the module docstring),
    and ``episodes``: one compact record per evaluated episode (scenario, evaluation seed,
    driving_score, success, route_completion, crashed;
    :func:`drivelab.commands.report.episode_records`, scored by :mod:`drivelab.eval.metrics`), which
    the report pairs across rows."""
    metrics = read_json(run_dir / "metrics.json") or {}
    result = {
        **study_coordinates(cfg),
        "seed": int(cfg.seed),
        "scale": str(cfg.get("scale_name", "")),
        "temporal": str(cfg.model.temporal.name),
        "planner": str(cfg.model.planner.name),
        "overall": report.get("overall", {}),
        "per_ability": report.get("per_ability", {}),
        "per_scenario": report.get("per_scenario", {}),
        "episodes": (
            episode_records(report["episodes"]) if isinstance(report.get("episodes"), list) else []
        ),
        "openloop": _openloop_summary(report.get("openloop")),
        "variants": {
            name: {
                "planner_overrides": v.get("planner_overrides"),
                "overall": v.get("overall", {}),
                "per_ability": v.get("per_ability", {}),
                "per_scenario": v.get("per_scenario", {}),
                "episodes": (
                    episode_records(v["episodes"]) if isinstance(v.get("episodes"), list) else []
                ),
                "openloop": _openloop_summary(v.get("openloop")),
            }
            for name, v in (report.get("variants") or {}).items()
        },
        "stages": report.get("stages") or {},
        "val": {k: v for k, v in metrics.items() if k.startswith("val/")},
        "train_wall_time_s": metrics.get("wall_time_s"),
        "train": {
            k: metrics.get(k)
            for k in (
                "batching",
                "epochs",
                "steps",
                "train_windows_per_epoch",
                "train_windows_seen",
                "train_windows_per_s",
            )
        },
        "eval_wall_time_s": report.get("wall_time_s"),
        # everything after training: closed and open loop, every variant, the references
        "evaluation_wall_time_s": report.get("evaluation_wall_time_s"),
        "config_hash": chash,
        "result_hash": result_hash(cfg),
        "git_rev": git_revision(),
    }
    # the drivelab.metrics computed over the planner extras, under their names (TEX-Drive's
    # Table 3 routing statistics: ``specialization``)
    evaluation = extras_numbers(run_dir / "eval" / "extras")
    clash = sorted(set(evaluation) & set(result))
    if clash:
        raise DrivelabError(
            f"drivelab.metrics {clash}: these names are result.json's own keys; a metric "
            f"plugin must be named otherwise."
        )
    result.update(evaluation)
    write_json_atomic(run_dir / "result.json", result)
    return result


def prepare_plugins(cfg: DictConfig) -> None:
    """Let each model component prepare what it reads before training: a plugin class with a
    ``prepare(node, cfg)`` static method gets its config node and the job's config (the
    diffusion planner builds its trajectory vocabulary from the training split there)."""
    for kind in ("encoder", "temporal", "planner"):
        node = OmegaConf.to_container(cfg.model[kind], resolve=True)
        factory = registry.get(registry.KIND_TO_GROUP[kind], node["name"])
        prepare = getattr(factory, "prepare", None)
        if callable(prepare):
            prepare(node, cfg)


def main_job(cfg: DictConfig) -> dict[str, Any]:
    """One job of a study: skipped when its ``result.json`` matches its config, else run;
    a failure at any step leaves ``status.json`` failed (with the error), so that re-running
    the study runs only the failed and the missing jobs again and ``drivelab.commands.report`` names
    the ones still failing."""
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    chash = config_hash(cfg)
    done = read_json(run_dir / "result.json")
    if done and done.get("result_hash") == result_hash(cfg) and cfg.get("resume", True):
        log.info("%s already holds result.json for this config: skipping", run_dir)
        return done
    if done:  # another config's (or resume=false): never left for the report if this one fails
        (run_dir / "result.json").replace(run_dir / "result.previous.json")
        log.info("%s: result.json of another config moved to result.previous.json", run_dir)
    # train.run and run_stages record their own status too (the same error on a failure);
    # this one also covers collection, evaluation and a bad override found first
    with run_status(run_dir, chash, writes=is_rank_zero()) as status:
        return _run_job(cfg, run_dir, status)


def _run_job(cfg: DictConfig, run_dir: Path, status: RunStatus) -> dict[str, Any]:
    """Collect if needed, train (or run the stages), evaluate, write result.json."""
    check_config(cfg, "pipeline")  # the whole config, before collection and training
    # a bad evaluation override fails now, not after collection and training
    probe_env_overrides(
        check_env_overrides(cfg.eval.get("env_overrides")), int(cfg.eval.first_seed)
    )
    if _uses_expert_data(cfg) and not cfg.collect.get("in_pipeline", True):
        log.info("collect.in_pipeline=false: using the dataset at %s as it is", cfg.data.root)
    elif _uses_expert_data(cfg):
        print_summary(collect(cfg, wait=True))  # behind another job collecting it
    elif "sources" in (cfg.data.get("source") or {}):  # several datasets (data=mixture)
        if cfg.collect.get("in_pipeline", True):
            collect_sources(cfg, wait=True)
    else:
        log.warning(
            "data=%s is not expert data: skipping collection", cfg.data.source.get("_target_")
        )
    prepare_plugins(cfg)
    train_dir = run_dir
    stages: dict[str, Any] = {}
    if cfg.get(
        "stages"
    ):  # a multi-stage recipe (drivelab.commands.stages): the last stage is evaluated
        status.running()  # the job's own status (its stages keep theirs in their dirs)
        stages = run_stages(cfg, run_dir)
        train_dir = Path(list(stages.values())[-1]["dir"])
    else:
        tr.run(cfg)  # exits non-zero itself on a config error
    ckpt = train_dir / "checkpoints" / "best.ckpt"
    if not ckpt.is_file():
        ckpt = train_dir / "checkpoints" / "last.ckpt"
    report = evaluate_checkpoint(cfg, ckpt, run_dir)  # references, variants, open loop
    report["stages"] = {
        name: {
            "dir": s["dir"],
            **{
                k: s["metrics"].get(k)
                for k in ("wall_time_s", "steps", "train_windows_seen", "val/loss")
            },
        }
        for name, s in stages.items()
    }
    write_json_atomic(run_dir / "eval.json", report)
    write_result(cfg, run_dir, report, status.config_hash)
    log.info("run dir: %s (checkpoint, metrics.json, eval.json, result.json)", run_dir)
    return report


main = hydra_entry(main_job)


if __name__ == "__main__":
    main()
