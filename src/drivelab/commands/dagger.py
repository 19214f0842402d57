"""``python -m drivelab.dagger`` (``make dagger``): on-policy data aggregation with the expert.

DAgger (Ross, Gordon & Bagnell 2011, Algorithm 3.1) over drivelab's own steps, for any model
the train config describes:

* **round 0** is the pipeline's offline run: collect the expert dataset if missing
  (:func:`drivelab.commands.collect.collect`), train (:func:`drivelab.commands.train.run`),
  evaluate (:func:`drivelab.commands.evaluate.evaluate_checkpoint`);
* **round r = 1..R** rolls the previous round's student out in the suite, the expert driving a
  plan segment with probability β_r (:mod:`drivelab.eval.dagger`), labels every plan step
  with the expert's shadow rollouts (:mod:`drivelab.sim.relabel`), writes the episodes into
  ``round-r/data`` (a dataset with its own manifest; ``collection.relabel`` records the run,
  the round, β_r and the student's sha256), then trains on the aggregate (the offline
  dataset plus rounds 1..r: ``data.source.extra_roots``), from the previous round's weights
  (``dagger.retrain=finetune``) or from scratch, and evaluates.

Everything lives in ``<paths.log_dir>/dagger/<dagger.name>``. Every step resumes: a round's
episodes are collected into its manifest one by one (a killed round redoes only the missing
ones), a round's training resumes from its ``last.ckpt`` and is skipped once its
``metrics.json`` matches its config, its evaluation once ``eval.json`` matches. A round's
dataset made by another DAgger config (or another student) is refused by name. ``dagger.json``
and ``dagger.csv`` / ``dagger.md`` hold the per-round table (DS, SR, per-ability success,
training windows, expert-labelled frames, the labelling cost against a simulator step) and
``dagger.png`` its plot.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from functools import partial
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from rich.console import Console
from rich.table import Table

from drivelab.commands import train as tr
from drivelab.commands.collect import collect, print_summary
from drivelab.commands.jobs import map_jobs
from drivelab.commands.pipeline import prepare_plugins, result_hash
from drivelab.commands.reporting.markdown import frame_table
from drivelab.config.checks import check_config
from drivelab.config.cli import hydra_entry
from drivelab.data.manifest import Manifest
from drivelab.data.shards import read_meta, sha256_file, write_episode
from drivelab.errors import CompositionError, DataError
from drivelab.runs import config_hash, git_revision, read_json, run_status, write_json_atomic
from drivelab.sim.randomize import resolve_randomize
from drivelab.sim.record import StepRecorder
from drivelab.sim.suite import SCENARIOS, suite_names

log = logging.getLogger("drivelab.dagger")

RETRAIN = ("finetune", "scratch")
#: what ``dagger.randomize`` appends to ``data.root``: the offline data in randomised traffic
RANDOMIZED_SUFFIX = "-randomized"
#: the dagger node's keys (conf/dagger.yaml)
DAGGER_KEYS = (
    "name",
    "dir",
    "rounds",
    "beta",
    "retrain",
    "windows_budget",
    "episodes_per_scenario",
    "scenarios",
    "first_seed",
    "seeds_per_round",
    "plan_every",
    "max_steps",
    "randomize",
)
#: dagger keys that do not change what a round produces (left out of its identity)
NOT_ROUND_IDENTITY = ("name", "dir", "rounds")


def _problem(key: str, value: Any, want: str) -> CompositionError:
    return CompositionError(f"dagger.{key}={value!r}: {want} (conf/dagger.yaml).")


def beta_schedule(node: Any, rounds: int) -> list[float]:
    """β_0..β_R: β_0 = 1 (round 0 is the expert's own data); ``values`` gives β_1..β_R, else
    β_r = ``decay``^r (Ross et al. 2011 Sec. 3: β_i = p^(i-1), their π_1 being the expert)."""
    node = dict(node or {})
    unknown = sorted(set(node) - {"decay", "values"})
    if unknown:
        raise _problem("beta", node, f"unknown keys {unknown}; beta takes decay or values")
    values = node.get("values")
    if values is not None:
        if not isinstance(values, (list, tuple)) or len(values) != rounds:
            raise _problem(
                "beta.values", values, f"give one β per round 1..{rounds} (dagger.rounds)"
            )
        betas = [float(v) if _number(v) else math.nan for v in values]
    else:
        decay = node.get("decay")
        if not _number(decay):
            raise _problem("beta.decay", decay, "a number in [0, 1] (β_r = decay^r)")
        betas = [float(decay) ** r for r in range(1, rounds + 1)]
        if not 0.0 <= float(decay) <= 1.0:
            betas = [math.nan]
    if any(not (0.0 <= b <= 1.0) for b in betas):  # nan fails too
        raise _problem(
            "beta", node, "every β must lie in [0, 1] (the expert's share of the driving)"
        )
    return [1.0, *betas]


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _int(node: dict[str, Any], key: str, low: int, allow_none: bool = False) -> int | None:
    value = node.get(key)
    if value is None and allow_none:
        return None
    if not isinstance(value, int) or isinstance(value, bool) or value < low:
        raise _problem(key, value, f"an integer >= {low}" + (" or null" if allow_none else ""))
    return value


def dagger_settings(cfg: DictConfig) -> dict[str, Any]:
    """The ``dagger`` node, checked and resolved (every problem refused before anything runs)."""
    if "dagger" not in cfg:
        raise CompositionError("No dagger node: run python -m drivelab.dagger (conf/dagger.yaml).")
    node = OmegaConf.to_container(cfg.dagger, resolve=True)
    assert isinstance(node, dict)
    unknown = sorted(set(node) - set(DAGGER_KEYS))
    if unknown:
        raise CompositionError(
            f"dagger has unknown keys {unknown}; it takes {', '.join(DAGGER_KEYS)}."
        )
    rounds = _int(node, "rounds", 1)
    assert rounds is not None
    if node.get("retrain") not in RETRAIN:
        raise _problem("retrain", node.get("retrain"), f"one of {', '.join(RETRAIN)}")
    episodes = node.get("episodes_per_scenario")
    if isinstance(episodes, dict):  # per scale, as the mixture's sources
        scale = str(cfg.get("scale_name", ""))
        if scale not in episodes:
            raise _problem("episodes_per_scenario", episodes, f"no entry for this scale ({scale})")
        episodes = episodes[scale]
    node["episodes_per_scenario"] = episodes
    _int(node, "episodes_per_scenario", 1)
    _int(node, "first_seed", 0)
    _int(node, "seeds_per_round", 1)
    _int(node, "plan_every", 1)
    _int(node, "windows_budget", 1, allow_none=True)
    _int(node, "max_steps", 1, allow_none=True)
    if node["episodes_per_scenario"] > node["seeds_per_round"]:
        raise _problem(
            "episodes_per_scenario",
            node["episodes_per_scenario"],
            f"at most dagger.seeds_per_round={node['seeds_per_round']} (rounds draw disjoint "
            f"seed ranges)",
        )
    scenarios = node.get("scenarios") or suite_names()
    unknown_s = [s for s in scenarios if s not in SCENARIOS]
    if unknown_s:
        raise _problem("scenarios", unknown_s, f"unknown; the suite has {', '.join(SCENARIOS)}")
    node["scenarios"] = list(scenarios)
    node["betas"] = beta_schedule(node.get("beta"), rounds)
    # randomised traffic (drivelab.sim.randomize): refused here if a scenario does not declare it
    node["randomize"] = (
        resolve_randomize(node.get("randomize"), node["scenarios"], "dagger.randomize") or None
    )
    if "EpisodeSource" not in str(cfg.data.source.get("_target_", "")):
        raise CompositionError(
            f"DAgger aggregates expert datasets (data=expert: drivelab.data.episodes."
            f"EpisodeSource); data.source is {cfg.data.source.get('_target_')}."
        )
    offline_seeds = range(
        int(cfg.collect.get("first_seed", 0)),
        int(cfg.collect.get("first_seed", 0)) + int(cfg.collect.episodes_per_scenario),
    )
    eval_seeds = range(
        int(cfg.eval.first_seed), int(cfg.eval.first_seed) + int(cfg.eval.episodes_per_scenario)
    )
    ours = range(node["first_seed"], node["first_seed"] + rounds * node["seeds_per_round"])
    for name, other in (("collect", offline_seeds), ("eval", eval_seeds)):
        if ours.start < other.stop and other.start < ours.stop:
            raise _problem(
                "first_seed",
                node["first_seed"],
                f"its seeds {ours.start}..{ours.stop - 1} overlap {name}'s "
                f"{other.start}..{other.stop - 1}",
            )
    if not node.get("name"):
        experiment = _experiment()
        node["name"] = f"{cfg.get('scale_name', 'run')}-{experiment}-seed{int(cfg.seed)}"
    return node


def _experiment() -> str:
    try:
        return str(HydraConfig.get().runtime.choices.get("experiment") or "default")
    except ValueError:  # composed outside a Hydra run (tests): the model's own name
        return "default"


def base_config(cfg: DictConfig) -> DictConfig:
    """The train config of round 0: the job's config without the ``dagger`` node (so its
    config hash is the offline pipeline run's). With ``dagger.randomize``, the offline data
    is collected in randomised traffic too (``collect.randomize``), into a dataset of its
    own: ``<data.root>-randomized``."""
    base = OmegaConf.to_container(cfg, resolve=False)
    assert isinstance(base, dict)
    randomize = (base.pop("dagger", None) or {}).get("randomize")
    out = OmegaConf.create(base)
    if randomize is not None:
        OmegaConf.update(out, "collect.randomize", randomize, force_add=True)
        root = OmegaConf.select(cfg, "data.root")
        OmegaConf.update(out, "data.root", f"{root}{RANDOMIZED_SUFFIX}")
    return out


def round_config(cfg: DictConfig, settings: dict[str, Any], run_dir: Path, r: int) -> DictConfig:
    """Round ``r``'s train config: round 0's, plus the aggregate (rounds 1..r's datasets),
    the round's windows budget and, with ``retrain=finetune``, the previous round's weights."""
    out = base_config(cfg)
    if r > 0:
        OmegaConf.update(
            out,
            "data.source.extra_roots",
            [str(data_dir(run_dir, i)) for i in range(1, r + 1)],
            force_add=True,
        )
        if settings.get("windows_budget") is not None:
            OmegaConf.update(out, "windows_budget", int(settings["windows_budget"]))
        if settings["retrain"] == "finetune":
            init = round_dir(run_dir, r - 1) / "train" / "checkpoints" / "last.ckpt"
            OmegaConf.update(out, "init_from", str(init), force_add=True)
    out.paths.output_dir = str(round_dir(run_dir, r) / "train")
    resolved = OmegaConf.to_container(out, resolve=True)
    return OmegaConf.create(resolved)


def round_dir(run_dir: Path, r: int) -> Path:
    return run_dir / f"round-{r}"


def data_dir(run_dir: Path, r: int) -> Path:
    return round_dir(run_dir, r) / "data"


def round_identity(cfg: DictConfig, settings: dict[str, Any], r: int) -> str:
    """sha256 (12 hex) of what round ``r``'s dataset depends on: the offline train config, the
    DAgger settings but the run's name and round count, β_1..β_r."""
    kept = {
        k: v
        for k, v in settings.items()
        if k not in NOT_ROUND_IDENTITY and k not in ("beta", "betas")
    }
    blob = json.dumps(
        {
            "train": config_hash(base_config(cfg)),
            "dagger": kept,
            "betas": settings["betas"][: r + 1],
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def student_checkpoint(train_dir: Path) -> Path:
    """The checkpoint a round drives with and is scored by: best.ckpt, else last.ckpt (the
    pipeline's rule)."""
    best = train_dir / "checkpoints" / "best.ckpt"
    return best if best.is_file() else train_dir / "checkpoints" / "last.ckpt"


def train_round(rcfg: DictConfig, train_dir: Path) -> dict[str, Any]:
    """Train (or resume) one round; skipped once its metrics.json matches its config."""
    metrics = read_json(train_dir / "metrics.json")
    if metrics and metrics.get("config_hash") == config_hash(rcfg):
        log.info("%s: trained already, skipping", train_dir)
        return metrics
    tr.run(rcfg, run_dir=train_dir)
    return read_json(train_dir / "metrics.json") or {}


def evaluate_round(rcfg: DictConfig, ckpt: Path, out: Path, r: int) -> dict[str, Any]:
    """Closed-loop evaluation of a round's student (references at round 0 only); skipped once
    its eval.json matches the round's config and checkpoint."""
    # local (import cost): the evaluator imports torch; --help and the checks do not need it
    from drivelab.commands.evaluate import evaluate_checkpoint

    want = {"result_hash": result_hash(rcfg), "ckpt_sha256": sha256_file(ckpt)}
    done = read_json(out / "eval.json")
    if done and all(done.get(k) == v for k, v in want.items()):
        log.info("%s: evaluated already, skipping", out)
        return done
    if r > 0:
        OmegaConf.update(rcfg, "eval.references", False)
    report = evaluate_checkpoint(rcfg, ckpt, out)
    report.update(want)
    write_json_atomic(out / "eval.json", report)
    return report


def _dataset_meta(rcfg: DictConfig, relabel: dict[str, Any]) -> dict[str, Any]:
    recorder = OmegaConf.to_container(rcfg.collect.recorder, resolve=True)
    assert isinstance(recorder, dict)
    shapes = StepRecorder(**recorder)
    return {
        "image_size": shapes.image_size,
        "bev_size": shapes.bev_size,
        "horizon": int(rcfg.data.spec.horizon),
        # every DAgger episode trains: validation stays the offline val split, comparable
        # across rounds
        "val_fraction": 0.0,
        "collection": {
            "scenarios": relabel["scenarios"],
            "recorder": recorder,
            "noise": None,
            "relabel": relabel,
        },
    }


def _check_same_round(manifest: Manifest, relabel: dict[str, Any], name: str) -> None:
    """A round's dataset must come from this DAgger config and this student (by name)."""
    if not manifest.path.is_file():
        return
    old = (manifest.collection or {}).get("relabel") or {}
    for key, what in (("identity", "DAgger config"), ("student_sha256", "student checkpoint")):
        if old.get(key) != relabel.get(key):
            raise DataError(
                f"{manifest.path} was made by DAgger run '{old.get('run')}' round "
                f"{old.get('round')} with {what} {old.get(key)}; this run '{name}' round "
                f"{relabel['round']} has {relabel.get(key)}. Give this config its own run "
                f"(dagger.name=...) or move {manifest.root} aside."
            )


def _rollout_job(job: tuple[str, int], root: str, settings: dict[str, Any]) -> dict[str, Any]:
    """One DAgger episode into its shard (a worker task); the manifest record."""
    # local (import cost): torch and the simulator, in the workers only
    from drivelab.eval.dagger import run_dagger_episode

    arrays, meta = run_dagger_episode(*job, settings)
    info = write_episode(Path(root), meta["episode_id"], arrays, meta)
    return {**meta, "path": info.path, "sha256": info.sha256, "size": info.size}


def collect_round(
    cfg: DictConfig, settings: dict[str, Any], run_dir: Path, r: int, student: Path
) -> dict[str, Any]:
    """Roll out round ``r``'s student with β_r and label it into ``round-r/data``; only the
    episodes missing from its manifest (or corrupt on disk) are driven."""
    rcfg = round_config(cfg, settings, run_dir, r - 1)
    root = data_dir(run_dir, r)
    first = settings["first_seed"] + (r - 1) * settings["seeds_per_round"]
    planned = [
        (s, seed)
        for s in settings["scenarios"]
        for seed in range(first, first + settings["episodes_per_scenario"])
    ]
    relabel = {
        "method": "dagger",
        "run": settings["name"],
        "identity": round_identity(cfg, settings, r),
        "round": r,
        "beta": settings["betas"][r],
        "plan_every": settings["plan_every"],
        "student": str(student),
        "student_sha256": sha256_file(student),
        "scenarios": settings["scenarios"],
    }
    manifest = Manifest.load_or_create(root, **_dataset_meta(rcfg, relabel))
    _check_same_round(manifest, relabel, settings["name"])
    if not manifest.path.is_file():  # a new round: can each expert label from a copy?
        check_experts(settings["scenarios"], first, int(rcfg.data.spec.horizon))
    todo = set(manifest.missing([f"{s}-{seed:05d}" for s, seed in planned], deep=True))
    jobs = [(s, seed) for s, seed in planned if f"{s}-{seed:05d}" in todo]
    log.info(
        "round %d: %d episodes planned (β=%.3f), %d on disk, %d to drive into %s",
        r,
        len(planned),
        relabel["beta"],
        len(planned) - len(jobs),
        len(jobs),
        root,
    )
    worker_settings = {
        "ckpt": str(student),
        "controller": OmegaConf.to_container(rcfg.controller, resolve=True),
        "plan_every": settings["plan_every"],
        "beta": relabel["beta"],
        "round": r,
        "horizon": int(rcfg.data.spec.horizon),
        "recorder": OmegaConf.to_container(rcfg.collect.recorder, resolve=True),
        "max_steps": settings.get("max_steps"),
        "randomize": settings.get("randomize"),
    }

    def keep(job: tuple[str, int], record: dict[str, Any]) -> None:
        manifest.add(record)
        manifest.save()

    map_jobs(
        partial(_rollout_job, root=str(root), settings=worker_settings),
        jobs,
        workers=max(1, int(cfg.get("workers") or 1)),
        description=f"DAgger round {r}: student rollouts, expert labels",
        failed="DAgger episode(s) failed (the others are saved; run the same command again "
        "to redo only these)",
        name=lambda job: f"{job[0]}-{job[1]:05d}",
        on_result=keep,
    )
    manifest.save()  # a round with nothing left to drive still has its manifest
    return round_rollout_stats(root)


def check_experts(scenarios: list[str], seed: int, horizon: int) -> None:
    """Refuse, before any rollout, a scenario whose expert cannot label from a copied state
    (:func:`drivelab.sim.relabel.check_relabel`, on the round's first seed)."""
    # local (import cost): the simulator, once per new round
    from drivelab.sim.expert import make_expert
    from drivelab.sim.relabel import RelabelError, check_relabel
    from drivelab.sim.suite import make_env

    for name in scenarios:
        env = make_env(name, render=False)
        try:
            env.reset(seed=seed)
            expert = make_expert(env)
            expert.reset(env)
            check_relabel(env, expert, horizon)
        except RelabelError as exc:
            raise RelabelError(f"Scenario {name}: {exc}") from exc
        finally:
            env.close()


def round_rollout_stats(root: Path) -> dict[str, Any]:
    """What a round's dataset holds: episodes, student success, labelled frames, expert
    share, and the labelling cost (expert CPU per labelled frame / CPU per simulator step)."""
    manifest = Manifest.load(root)
    metas = [read_meta(manifest.shard_path(r)) for r in manifest.records.values()]
    extra = [m.get("extra") or {} for m in metas]
    steps = sum(int(m.get("length", 0)) for m in metas)
    frames = sum(int(e.get("labelled_frames", 0)) for e in extra)
    label_cpu = sum(float(e.get("label_cpu_s", 0.0)) for e in extra)
    sim_cpu = sum(float(e.get("sim_cpu_s", 0.0)) for e in extra)
    per_frame = label_cpu / frames if frames else None
    per_step = sim_cpu / steps if steps else None
    return {
        "episodes": len(metas),
        "student_success": (
            sum(bool(r.outcome.get("success")) for r in manifest.records.values()) / len(metas)
            if metas
            else None
        ),
        "steps": steps,
        "labelled_frames": frames,
        "expert_step_share": (
            sum(int(e.get("expert_steps", 0)) for e in extra) / steps if steps else None
        ),
        "label_cpu_per_frame_s": per_frame,
        "sim_cpu_per_step_s": per_step,
        "label_over_sim_step": per_frame / per_step if per_frame and per_step else None,
    }


def run_dagger(cfg: DictConfig) -> dict[str, Any]:
    """Rounds 0..R (module docstring); returns and writes the per-round summary, and the
    job's ``result.json`` (:func:`write_result`); ``status.json`` says failed on an error."""
    settings = dagger_settings(cfg)
    base = base_config(cfg)
    check_config(base, "pipeline")  # the whole train config, before collection and training
    run_dir = Path(settings.get("dir") or Path(cfg.paths.log_dir) / "dagger" / settings["name"])
    run_dir.mkdir(parents=True, exist_ok=True)
    with run_status(run_dir, config_hash(base)) as status:
        status.running()
        return _run_rounds(cfg, settings, base, run_dir)


def _run_rounds(
    cfg: DictConfig, settings: dict[str, Any], base: DictConfig, run_dir: Path
) -> dict[str, Any]:
    started = time.perf_counter()
    log.info(
        "DAgger run %s: %d rounds, β %s", run_dir, len(settings["betas"]) - 1, settings["betas"]
    )
    if base.collect.get("in_pipeline", True):
        print_summary(collect(base, wait=True))  # round 0's offline data, if missing
    prepare_plugins(base)
    offline_frames = None
    rows: list[dict[str, Any]] = []
    reports: list[dict[str, Any]] = []
    for r in range(len(settings["betas"])):
        rdir = round_dir(run_dir, r)
        rollout: dict[str, Any] = {}
        if r > 0:
            student = student_checkpoint(round_dir(run_dir, r - 1) / "train")
            rollout = collect_round(cfg, settings, run_dir, r, student)
        rcfg = round_config(cfg, settings, run_dir, r)
        metrics = train_round(rcfg, rdir / "train")
        report = evaluate_round(rcfg, student_checkpoint(rdir / "train"), rdir, r)
        reports.append(report)
        if r == 0:
            offline_frames = int(metrics.get("train_windows_per_epoch") or 0)
        rows.append(
            _row(
                r,
                settings["betas"][r],
                metrics,
                report,
                rollout,
                offline_frames,
                rows,
                settings["retrain"] == "finetune",
            )
        )
        write_summary(run_dir, settings, rows, started)
    write_result(base, run_dir, reports, rows)
    return {"run_dir": str(run_dir), "rounds": rows}


def write_result(
    base: DictConfig, run_dir: Path, reports: list[dict[str, Any]], rows: list[dict[str, Any]]
) -> dict[str, Any]:
    """The job's ``result.json`` for a study's report (drivelab.commands.report): round 0, the
    offline model, as the job's own evaluation, and round r as its variant ``round_r``
    (a table row ``variant: round_r``: paired with offline over the same training seed and
    evaluation episodes), the per-round table under ``dagger``."""
    # local (import cost): the report helpers import the evaluator's metrics
    from drivelab.commands.pipeline import study_coordinates
    from drivelab.commands.report import episode_records

    def evaluation(report: dict[str, Any], row: dict[str, Any]) -> dict[str, Any]:
        return {
            "overall": report.get("overall", {}),
            "per_ability": report.get("per_ability", {}),
            "per_scenario": report.get("per_scenario", {}),
            "episodes": episode_records(report.get("episodes") or []),
            # what trained the round's student (a study's `metrics:` columns)
            "labelled_frames": row.get("labelled_frames_total"),
            "train_windows": row.get("train_windows_total"),
        }

    try:
        coordinates = study_coordinates(base)
    except ValueError:  # outside a Hydra run (tests calling it directly)
        coordinates = {"experiment": "default", "overrides": {}}
    result = {
        **coordinates,
        "seed": int(base.seed),
        "scale": str(base.get("scale_name", "")),
        "temporal": str(base.model.temporal.name),
        "planner": str(base.model.planner.name),
        **evaluation(reports[0], rows[0]),
        "variants": {f"round_{r}": evaluation(rep, rows[r]) for r, rep in enumerate(reports) if r},
        "dagger": rows,
        "config_hash": config_hash(base),
        "result_hash": result_hash(base),
        "git_rev": git_revision(),
    }
    write_json_atomic(run_dir / "result.json", result)
    return result


def _row(
    r: int,
    beta: float,
    metrics: dict[str, Any],
    report: dict[str, Any],
    rollout: dict[str, Any],
    offline_frames: int | None,
    before: list[dict[str, Any]],
    finetune: bool,
) -> dict[str, Any]:
    """One round of the summary: the closed loop, what trained it and what labelling cost."""
    overall = report.get("overall") or {}
    frames = int(rollout.get("labelled_frames") or 0)
    seen = int(metrics.get("train_windows_seen") or 0)
    return {
        "round": r,
        "beta": beta,
        "driving_score": overall.get("driving_score"),
        "success_rate": overall.get("success_rate"),
        **{
            f"success/{ability}": (row or {}).get("success_rate")
            for ability, row in (report.get("per_ability") or {}).items()
        },
        "train_steps": metrics.get("steps"),
        "train_windows_seen": seen,
        # the windows behind this student: fine-tuning carries every earlier round's
        "train_windows_total": seen + sum(int(b["train_windows_seen"] or 0) for b in before)
        if finetune
        else seen,
        # expert-labelled frames in the aggregate: the offline windows plus every round's
        "labelled_frames_total": (offline_frames or 0)
        + frames
        + sum(int(b.get("round_labelled_frames") or 0) for b in before),
        "round_labelled_frames": frames,
        **{f"rollout/{k}": v for k, v in rollout.items()},
    }


def write_summary(
    run_dir: Path, settings: dict[str, Any], rows: list[dict[str, Any]], started: float
) -> None:
    """``dagger.json``, ``dagger.csv`` / ``dagger.md`` (pandas) and the rich table."""
    # local (import cost): pandas, only once a round is done
    import pandas as pd

    write_json_atomic(
        run_dir / "dagger.json",
        {
            "settings": {k: v for k, v in settings.items()},
            "rounds": rows,
            "wall_time_s": round(time.perf_counter() - started, 1),
        },
    )
    frame = pd.DataFrame(rows).convert_dtypes()  # counts stay integers beside missing cells
    frame.to_csv(run_dir / "dagger.csv", index=False)
    (run_dir / "dagger.md").write_text(
        "\n".join([f"# DAgger {settings['name']}", "", *frame_table(frame), ""])
    )
    table = Table(title=f"DAgger {settings['name']}")
    cols = ["round", "beta", "driving_score", "success_rate", "labelled_frames_total"]
    cols += ["rollout/student_success", "rollout/label_over_sim_step"]
    for col in cols:
        table.add_column(col.replace("rollout/", ""), justify="right")
    for row in rows:
        table.add_row(*(_cell(row.get(c)) for c in cols))
    Console(stderr=True).print(table)
    _plot(run_dir, rows)


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def _plot(run_dir: Path, rows: list[dict[str, Any]]) -> None:
    """``dagger.png``: DS and SR per round against the expert-labelled frames."""
    # local (import cost): matplotlib, only for the figure
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    frames = [row["labelled_frames_total"] for row in rows]
    for key, label in (("driving_score", "DS"), ("success_rate", "SR x 100")):
        values = [(row.get(key) or 0.0) * (100 if key == "success_rate" else 1) for row in rows]
        ax.plot(frames, values, marker="o", label=label)
    for row, x in zip(rows, frames, strict=True):
        ax.annotate(f"r{row['round']}", (x, row.get("driving_score") or 0.0), fontsize=7)
    ax.set_xlabel("expert-labelled frames in the training data")
    ax.set_ylabel("closed loop")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(run_dir / "dagger.png", dpi=120)
    plt.close(fig)


main = hydra_entry(run_dagger, config_name="dagger")


if __name__ == "__main__":
    main()
