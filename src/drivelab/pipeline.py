"""``make train`` (``python -m drivelab.pipeline``): the main job, end to end.

1. collect the expert dataset if it is absent or incomplete (``drivelab.collect`` resumes);
2. train the configured experiment (``drivelab.train``: metrics.json, checkpoints);
3. drive the best checkpoint closed-loop through the suite, beside the reference rows
   (expert, waypoint oracle, constant velocity; cached per evaluation setting under the
   data root, since they do not depend on the model);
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
from omegaconf import DictConfig

from drivelab.cli import hydra_entry
from drivelab.training.runinfo import config_hash, git_revision, read_json, write_json_atomic

log = logging.getLogger("drivelab.pipeline")
REFERENCES = ("expert", "oracle", "constant_velocity")


def _uses_expert_data(cfg: DictConfig) -> bool:
    return "root" in cfg.data and "EpisodeSource" in str(cfg.data.source.get("_target_", ""))


def _reference(kind: str, cfg: DictConfig, settings: dict[str, Any], scenarios: list[str],
               episodes: int) -> dict[str, Any]:
    """A reference row, computed once per evaluation setting and cached under the data root."""
    from drivelab import evaluate as ev

    key_src = {"kind": kind, "scenarios": scenarios, "episodes": episodes,
               "first_seed": int(cfg.eval.first_seed), "controller": settings["controller"],
               "recorder": settings["recorder"], "spec": settings["spec"],
               "plan_every": settings["plan_every"] if kind == "constant_velocity" else None,
               "planner": settings["reference_model"]["planner"] if kind != "expert" else None}
    overrides = {s: o for s, o in (settings.get("env_overrides") or {}).items() if s in scenarios}
    if overrides:  # only then: the default-traffic rows keep the cache keys they had
        key_src["env_overrides"] = overrides
    key = hashlib.sha256(json.dumps(key_src, sort_keys=True).encode()).hexdigest()[:12]
    cache = Path(cfg.paths.data_dir) / "references" / f"{kind}-{key}.json"
    cached = read_json(cache)
    if cached is not None:
        log.info("reference %s: cached %s", kind, cache)
        return cached
    report = ev.evaluate(kind, settings, scenarios, episodes, int(cfg.eval.first_seed),
                         int(cfg.workers), None, gifs_per_scenario=0, label=kind)
    write_json_atomic(cache, report)
    return report


def reference_rows(value: Any) -> list[str]:
    """``eval.references``: a list of reference agents, ``true`` (all of REFERENCES) or
    ``false`` / empty (none)."""
    from drivelab.errors import CompositionError

    if value is True:
        return list(REFERENCES)
    if value in (False, None):
        return []
    names = [str(v) for v in value]
    unknown = [n for n in names if n not in REFERENCES]
    if unknown:
        raise CompositionError(f"eval.references names unknown agents {unknown}; choose from "
                               f"{list(REFERENCES)} (or true / false).")
    return names


def _swept(cfg: DictConfig) -> dict[str, Any]:
    """The experiment choice and the command-line overrides of this job (its study coordinates)."""
    hc = HydraConfig.get()
    overrides = {}
    for item in hc.overrides.task:
        key, _, value = item.partition("=")
        overrides[key.lstrip("+~")] = value
    return {"experiment": hc.runtime.choices.get("experiment") or "default",
            "overrides": overrides}


def result_hash(cfg: DictConfig) -> str:
    """The training config hash plus the evaluation and controller settings: what a
    ``result.json`` depends on (``config_hash`` leaves eval and controller out, because a
    checkpoint does not depend on them)."""
    from omegaconf import OmegaConf

    extra = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in ("eval", "controller")
             if k in cfg}
    blob = json.dumps({"config": config_hash(cfg), **extra}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def write_result(cfg: DictConfig, run_dir: Path, report: dict[str, Any], chash: str) -> dict:
    """``result.json``: what a study's report reads from one job (see the module docstring),
    and ``episodes``: one compact record per evaluated episode (scenario, evaluation seed,
    driving_score, success, route_completion, crashed; :func:`drivelab.report.episode_records`,
    scored by :mod:`drivelab.eval.metrics`), which the report pairs across rows."""
    from drivelab.eval.routing import specialization_from_dir
    from drivelab.report import episode_records

    metrics = read_json(run_dir / "metrics.json") or {}
    result = {
        **_swept(cfg),
        "seed": int(cfg.seed),
        "scale": str(cfg.get("scale_name", "")),
        "temporal": str(cfg.model.temporal.name),
        "planner": str(cfg.model.planner.name),
        "overall": report["overall"],
        "per_ability": report["per_ability"],
        "per_scenario": report["per_scenario"],
        "episodes": (episode_records(report["episodes"])
                     if isinstance(report.get("episodes"), list) else []),
        "specialization": specialization_from_dir(run_dir / "eval" / "extras"),
        "val": {k: v for k, v in metrics.items() if k.startswith("val/")},
        "train_wall_time_s": metrics.get("wall_time_s"),
        "train": {k: metrics.get(k) for k in ("batching", "epochs", "steps",
                                              "train_windows_per_epoch", "train_windows_seen",
                                              "train_windows_per_s")},
        "eval_wall_time_s": report.get("wall_time_s"),
        "config_hash": chash,
        "result_hash": result_hash(cfg),
        "git_rev": git_revision(),
    }
    write_json_atomic(run_dir / "result.json", result)
    return result


def main_job(cfg: DictConfig) -> dict[str, Any]:
    from drivelab import evaluate as ev
    from drivelab import train as tr
    from drivelab.sim.suite import SCENARIOS

    run_dir = Path(HydraConfig.get().runtime.output_dir)
    chash = config_hash(cfg)
    done = read_json(run_dir / "result.json")
    if done and done.get("result_hash") == result_hash(cfg) and cfg.get("resume", True):
        log.info("%s already holds result.json for this config: skipping", run_dir)
        return done
    from drivelab.sim.suite import check_env_overrides, probe_env_overrides

    # a bad evaluation override fails now, not after collection and training
    probe_env_overrides(check_env_overrides(cfg.eval.get("env_overrides")),
                        int(cfg.eval.first_seed))
    if _uses_expert_data(cfg) and not cfg.collect.get("in_pipeline", True):
        log.info("collect.in_pipeline=false: using the dataset at %s as it is", cfg.data.root)
    elif _uses_expert_data(cfg):
        from drivelab.collect import collect, print_summary

        print_summary(collect(cfg))
    else:
        log.warning("data=%s is not expert data: skipping collection",
                    cfg.data.source.get("_target_"))
    tr.run(cfg)  # exits non-zero itself on a config error
    ckpt = run_dir / "checkpoints" / "best.ckpt"
    if not ckpt.is_file():
        ckpt = run_dir / "checkpoints" / "last.ckpt"
    scenarios = list(cfg.eval.scenarios) if cfg.eval.get("scenarios") else list(SCENARIOS)
    episodes = int(cfg.eval.episodes_per_scenario)
    settings = ev.eval_settings(cfg, str(ckpt))
    model = ev.evaluate("checkpoint", settings, scenarios, episodes, int(cfg.eval.first_seed),
                        int(cfg.workers), run_dir / "eval", int(cfg.eval.gifs_per_scenario),
                        label=f"model ({cfg.model.temporal.name}+{cfg.model.planner.name})")
    refs = {k: _reference(k, cfg, settings, scenarios, episodes)
            for k in reference_rows(cfg.eval.get("references", True))}
    report = {**model, "ckpt": str(ckpt),
              "references": {k: {s: r[s] for s in ("overall", "per_scenario", "per_ability")}
                             for k, r in refs.items()}}
    write_json_atomic(run_dir / "eval.json", report)
    ev.print_report([model, *refs.values()])
    write_result(cfg, run_dir, report, chash)
    log.info("run dir: %s (checkpoint, metrics.json, eval.json, result.json)", run_dir)
    return report


main = hydra_entry(main_job)


if __name__ == "__main__":
    main()
