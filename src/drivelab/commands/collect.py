"""``python -m drivelab.collect [scale=...] [workers=N] [data.root=DIR]``: expert demonstrations.

Runs the privileged expert through every scenario of the suite in ``workers`` processes
(default: the machine's cores), one episode per task, and writes one HDF5 shard per
episode plus ``manifest.json`` under ``data.root``. Shards are written atomically by the
workers; only the main process writes the manifest, after every finished episode, so a
killed collection started again resumes with no duplicated or missing episode, and a
shard that is truncated or corrupt is detected, named and collected again.

``collect.shard=I/N`` collects every N-th planned episode (from the I-th) into the same
``data.root`` and records them in its own part manifest (``parts/manifest-I-of-N.json``),
so shards in other processes or on other machines never write one file; a multirun over
``collect.shard=0/N,...,N-1/N`` on any launcher, then ``merge=true`` (same arguments,
no shard) writes ``manifest.json``, or names the shards whose episodes are missing
(docs/sharding.md).

``collect.camera`` (absent or null: the default camera) gives a dataset its own sensor, the
camera gap of Open X-AV's mixed datasets: ``scaling`` (render zoom, px/m; null = base 2.5)
goes to the scenario env's config, ``colour_gain`` / ``colour_offset`` (``[r, g, b]``) to the
recorder (:func:`drivelab.sim.record.camera_settings`); the manifest's ``collection.camera``
records it and a resumed collection must ask for the same one. It is not a key of
conf/collect/default.yaml (adding one would change every run's config hash), so set it with
``+collect.camera.scaling=3.5 '+collect.camera.colour_gain=[0.8,1.0,1.25]'``; the mixture
collector (:mod:`drivelab.data.mixture`) sets it per source. Evaluation never reads it.

``collect.sensors`` (absent: ``[topdown]``, the ``image`` field every dataset has) adds
cameras: ``+collect.sensors=[topdown,front]`` also renders the forward pinhole camera
(:class:`drivelab.sim.camera.FrontCamera`) into each shard's ``front`` field, with the camera
arguments of ``+collect.front.<arg>=...`` (``size`` defaults to ``collect.recorder.image_size``,
i.e. ``data.spec.image_size``). Like the camera, neither is a key of conf/collect/default.yaml,
so the default collection and its manifest stay exactly what they were; a non-default
collection records ``collection.sensors`` and ``collection.front`` (every camera argument) in
the manifest, and a resumed one must ask for the same. Collect it into its own directory
(docs/sensors.md): ``make collect SCALE=small ARGS="+collect.sensors=[topdown,front]
data.root=data/expert-small-front"``.

``collect.randomize`` (absent: the scenarios' default traffic) widens the traffic of the
collected scenarios within what each declares (:attr:`drivelab.sim.spec.ScenarioSpec.randomize`,
:mod:`drivelab.sim.randomize`): ``+collect.randomize=declared`` (the declared widest ranges), a
fraction in (0, 1] of the way there (``+collect.randomize=0.5``), or per scenario and key
(``'+collect.randomize.cut_in.cut_gap=[3,8]'``); anything else is refused before any episode
runs. Each episode's env config comes from :func:`drivelab.sim.randomize.randomized_config`
(and is kept in its shard's meta, ``randomized``); the manifest's ``collection.randomize``
records the resolved ranges and a resumed collection must ask for the same. The expert must
still solve the widened traffic: a randomised scenario whose expert success is below
``collect.randomize_min_success`` (default :data:`RANDOMIZE_MIN_SUCCESS`) is warned about and
listed in the summary's ``randomize_below_min_success`` (the command still succeeds: the
episodes are on disk, failed ones flagged and left out of training; collect again into another
``data.root`` with narrower ranges). Neither is a key of conf/collect/default.yaml, so the default
manifest stays what it was (docs/randomize.md). Evaluation never reads them.

``expert=checkpoint ckpt=PATH`` (conf/expert/; default ``expert=rule``, the privileged
rule-based expert) collects with a trained policy as the expert (Think2Drive Sec. 4.4): each
worker loads the checkpoint once and drives every episode with the agent the evaluator builds
for it (:func:`drivelab.eval.rollout.build_agent`), ``reset(env)`` at each episode start (a
recurrent planner keeps no state from the previous episode), then ``act(env, record)`` per
control step. The shards are the rule expert's format, field for field (``action``: the
agent's action, before collection noise). The manifest's ``collection.expert`` records the
checkpoint (:func:`expert_meta`: path, sha256, planner, the scenarios it trained on) and a
resumed collection must ask for the same weights; ``expert=rule`` records nothing there, so the
default manifest stays what it was. ``expert`` and ``ckpt`` are keys of this command only
(not of conf/train.yaml: no training run's config hash changes).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import asdict
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf
from rich.console import Console
from rich.table import Table

from drivelab.commands.jobs import map_jobs
from drivelab.config.checks import check_config
from drivelab.config.cli import hydra_entry
from drivelab.data.manifest import (
    MANIFEST_NAME,
    Manifest,
    ShardSpec,
    find_parts,
    merge_parts,
    part_name,
)
from drivelab.data.shards import sha256_file, write_episode
from drivelab.errors import DataError, DrivelabError
from drivelab.runs import hold_dir
from drivelab.schema import DEFAULT_SENSORS, OUTCOME_KEYS
from drivelab.sim.noise import ActionNoise
from drivelab.sim.randomize import randomized_config, resolve_randomize
from drivelab.sim.record import (
    StepRecorder,
    camera_settings,
    collection_sensors,
    front_settings,
    sensor_recorder,
)
from drivelab.sim.suite import SCENARIOS, make_env, suite_names

log = logging.getLogger("drivelab.collect")

#: ``collect.randomize_min_success``'s default: a randomised scenario whose expert succeeds
#: less often is reported (the declared limits are sized for the expert to solve them)
RANDOMIZE_MIN_SUCCESS = 0.8


def episode_id(scenario: str, seed: int) -> str:
    return f"{scenario}-{seed:05d}"


def planned_episodes(collect: dict[str, Any]) -> list[tuple[str, int]]:
    """(scenario, seed) for every episode the config asks for, in a stable order."""
    names = collect.get("scenarios") or suite_names()
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise DrivelabError(
            f"collect.scenarios names unknown scenarios {unknown}; the suite has "
            f"{', '.join(SCENARIOS)}."
        )
    n = int(collect["episodes_per_scenario"])
    first = int(collect.get("first_seed", 0))
    return [(name, seed) for name in names for seed in range(first, first + n)]


#: the ``expert`` options (conf/expert/)
EXPERTS = ("rule", "checkpoint")


def expert_meta(cfg: DictConfig) -> dict[str, Any] | None:
    """The manifest's ``collection.expert``: None for the rule-based expert (``expert=rule``
    or no ``expert`` key, as in the pipeline's collection), else the checkpoint's ``kind``,
    ``ckpt`` (absolute path), ``sha256``, ``planner`` and the ``scenarios`` it trained on.
    Loads the checkpoint, so a missing, unreadable or non-acting one fails here, in the main
    process, before any worker starts."""
    # local (import cost): Lightning, seconds; collect's workers import this module and only
    # expert=checkpoint needs it
    from drivelab.training.checkpoint import load_model

    node = cfg.get("expert")
    kind = str(node.get("kind", "rule")) if node is not None else "rule"
    if kind not in EXPERTS:
        raise DrivelabError(
            f"expert.kind={kind} is unknown: use expert=rule (the privileged rule-based "
            f"expert, the default) or expert=checkpoint ckpt=PATH (a trained policy)."
        )
    if kind == "rule":
        if cfg.get("ckpt"):
            raise DrivelabError(
                f"ckpt={cfg.ckpt} is set but the expert is the rule-based one (expert=rule): "
                f"add expert=checkpoint to collect with that checkpoint, or drop ckpt=."
            )
        return None
    ckpt = node.get("ckpt")
    if not ckpt:
        raise DrivelabError(
            "expert=checkpoint needs ckpt=PATH: a policy checkpoint from python -m drivelab.rl "
            "(RUN/checkpoints/last.ckpt)."
        )
    path = Path(str(ckpt)).expanduser().resolve()
    module = load_model(path)  # DataError: missing, truncated, not a drivelab checkpoint
    if not getattr(module, "acts", False):
        raise DataError(
            f"ckpt={ckpt} is an imitation model (drivelab.train), not a policy: expert=checkpoint "
            f"drives a policy trained by python -m drivelab.rl (RUN/checkpoints/last.ckpt). "
            f"Evaluate an imitation model with python -m drivelab.evaluate agent=checkpoint."
        )
    hp = dict(getattr(module, "hparams", {}) or {})
    scenarios = (hp.get("rl") or {}).get("scenarios")
    return {
        "kind": "checkpoint",
        "ckpt": str(path),
        "sha256": sha256_file(path),
        "planner": ((hp.get("model") or {}).get("planner") or {}).get("name"),
        "scenarios": list(scenarios) if scenarios is not None else None,
    }


def expert_agent(expert: dict[str, Any] | None, controller: dict[str, Any] | None = None) -> Any:
    """The agent that drives one collection episode (``reset(env)``, then ``act(env,
    record)``): the rule-based expert (:class:`drivelab.eval.agent.ExpertAgent`, i.e.
    ``make_expert``) for None, else the evaluator's agent for the checkpoint of
    :func:`expert_meta` (its module cached per process: loaded once per worker)."""
    # local (import cost): torch, about a second; `python -m drivelab.collect --help` and
    # collect's main process never drive
    from drivelab.eval.agent import ExpertAgent

    if expert is None:
        return ExpertAgent()
    # local (import cost): torch, as ExpertAgent above
    from drivelab.eval.rollout import build_agent

    return build_agent(
        "checkpoint", {"controller": controller or {}, "ckpt": expert["ckpt"], "plan_every": 1}
    )


def _observer(agent: Any, recorder: dict[str, Any]) -> Any:
    """``env -> record`` for ``agent.act``: what the evaluator gives it (its own camera from
    :func:`drivelab.sim.record.sensor_recorder`, no BEV) if it needs an observation, else
    ``{}`` (the expert and RL policies read the simulator)."""
    if not getattr(agent, "needs_observation", False):
        return lambda env: {}

    own = StepRecorder(**recorder, bev=False, **sensor_recorder(getattr(agent, "spec", None)))
    no_action = np.zeros(2, np.float32)
    return lambda env: own.record(env, no_action)


def describe_expert(expert: dict[str, Any] | None) -> str:
    """``collection.expert`` in words, for messages and logs."""
    if expert is None:
        return "the rule-based expert (expert=rule)"
    return (
        f"checkpoint {expert.get('ckpt')} (planner {expert.get('planner')}, sha256 "
        f"{str(expert.get('sha256'))[:12]}, expert=checkpoint)"
    )


def run_episode(scenario: str, seed: int, settings: dict[str, Any]) -> tuple[dict, dict]:
    """Drive one expert episode and record every control step (runs in a worker)."""
    started = time.perf_counter()
    camera = settings.get("camera") or {}  # collect.camera, normalised (camera_settings)
    scaling = camera.get("scaling")
    randomized = randomized_config(scenario, settings.get("randomize"), seed)
    config = {
        **({"scaling": float(scaling)} if scaling is not None else {}),
        **(randomized or {}),
    }
    env = make_env(scenario, config=config or None)
    noise = ActionNoise(**(settings.get("noise") or {}))
    noise.reset(scenario, seed)
    try:
        env.reset(seed=seed)
        agent = expert_agent(settings.get("expert"), settings.get("controller"))
        agent.reset(env)  # every episode: a recurrent planner starts from a fresh state
        observe = _observer(agent, settings.get("recorder", {}))
        recorder = StepRecorder(
            **settings.get("recorder", {}),
            colour_gain=camera.get("colour_gain"),
            colour_offset=camera.get("colour_offset"),
            sensors=settings.get("sensors") or ("topdown",),
            front=settings.get("front"),
        )
        steps: list[dict[str, np.ndarray]] = []
        info: dict[str, Any] = {}
        total_reward = 0.0
        while True:
            action = np.asarray(agent.act(env, observe(env)), dtype=np.float32).reshape(2)
            executed, perturbed = noise(action)
            steps.append(recorder.record(env, action, perturbed))
            _, reward, terminated, truncated, info = env.step(executed)
            total_reward += float(reward)
            if terminated or truncated:
                break
        status = info.get("drivelab", {})
    finally:
        env.close()
    arrays = {key: np.stack([s[key] for s in steps]) for key in steps[0]}
    outcome = {k: status.get(k) for k in OUTCOME_KEYS}
    meta = {
        "episode_id": episode_id(scenario, seed),
        "scenario": scenario,
        "ability": SCENARIOS[scenario].ability,
        "seed": seed,
        "length": len(steps),
        "perturbed_steps": int(arrays["perturbed"].sum()),
        "outcome": outcome,
        "reward": total_reward,
        "wall_time_s": round(time.perf_counter() - started, 3),
    }
    if randomized:  # the episode's env config (shard meta only: default shards are unchanged)
        meta["randomized"] = randomized
    return arrays, meta


def _collect_one(scenario: str, seed: int, root: str, settings: dict[str, Any]) -> dict:
    """Worker task: run, write the shard atomically, return the manifest record."""
    arrays, meta = run_episode(scenario, seed, settings)
    info = write_episode(Path(root), meta["episode_id"], arrays, meta)
    return {**meta, **asdict(info)}


def _collect_job(job: tuple[str, int], root: str, settings: dict[str, Any]) -> dict:
    """:func:`_collect_one` of one (scenario, seed) job, as the job map calls it."""
    return _collect_one(*job, root, settings)


def collect(cfg: DictConfig, *, wait: bool = False) -> dict[str, Any]:
    """Collect every planned episode that is not yet on disk (verified); return a summary.

    One collector per manifest: the dataset's ``manifest.json`` (or a shard's part manifest,
    ``collect.shard``: shards collect side by side) is held for the whole collection
    (:func:`drivelab.runs.hold_dir`), so a second ``drivelab.collect`` into the same
    ``data.root`` refuses at once, naming the first. ``wait``: wait for it instead (the
    pipeline's collection: the jobs of a study share their dataset, and one of them collects
    it while the others wait, then find it complete)."""
    c = OmegaConf.to_container(cfg.collect, resolve=True)
    assert isinstance(c, dict)
    root = Path(cfg.data.root)
    planned = planned_episodes(c)
    meta = _dataset_meta(cfg, c)  # reads the expert's checkpoint: before anything is created
    shard = ShardSpec.parse(c.get("shard"), "collect.shard")
    writes = MANIFEST_NAME if shard is None or cfg.get("merge") else part_name(shard)
    with hold_dir(
        root, "data.root", name=Path(writes).stem, wait=wait, fix="data.root=... for another"
    ):
        return _collect(cfg, c, root, shard, planned, meta)


def _collect(
    cfg: DictConfig,
    c: dict[str, Any],
    root: Path,
    shard: ShardSpec | None,
    planned: list[tuple[str, int]],
    meta: dict[str, Any],
) -> dict[str, Any]:
    if cfg.get("merge"):
        if shard is not None:
            raise DrivelabError(f"merge=true merges every shard; drop collect.shard={shard}.")
        return merge(root, planned, meta)
    if shard is not None:
        planned = shard.take(planned)
    elif find_parts(root):
        log.warning(
            "%s holds unmerged shard parts (%s): `python -m drivelab.collect "
            "merge=true` merges them",
            root,
            ", ".join(find_parts(root).values()),
        )
    # the dataset's manifest; a shard reads it (episodes already there) but writes its own part
    dataset = Manifest.load_or_create(root, **meta)
    manifest = (
        dataset if shard is None else Manifest.load_or_create(root, name=part_name(shard), **meta)
    )
    camera = meta["collection"].get("camera")
    for m in {id(dataset): dataset, id(manifest): manifest}.values():
        _check_same_sensors(m, meta["collection"])
        _check_same_expert(m, meta["collection"].get("expert"))
        _check_same_randomize(m, meta["collection"].get("randomize"))
        if m.path.is_file() and (m.collection or {}).get("camera") != camera:
            raise DataError(
                f"{m.path} was collected with collect.camera="
                f"{(m.collection or {}).get('camera')} (null: the default camera), this "
                f"collection asks for collect.camera={camera}: collect into another data "
                f"directory (data.root=...) rather than mixing two cameras in one dataset."
            )
    todo = manifest.missing([episode_id(s, seed) for s, seed in planned], deep=True)
    if shard is not None:  # episodes the dataset's manifest already has are done
        todo = dataset.missing(todo, deep=True)
    todo_set = set(todo)
    jobs = [(s, seed) for s, seed in planned if episode_id(s, seed) in todo_set]
    workers = max(1, int(cfg.get("workers") or 1))
    log.info(
        "%s%d episodes planned, %d on disk, %d to collect with %d workers into %s",
        f"shard {shard}: " if shard else "",
        len(planned),
        len(planned) - len(jobs),
        len(jobs),
        workers,
        root,
    )
    expert = meta["collection"].get("expert")
    if expert is not None:
        log.info("the expert: %s", describe_expert(expert))
    settings = {
        "recorder": c.get("recorder", {}),
        "noise": c.get("noise") or {},
        "camera": camera,
        "sensors": meta["collection"].get("sensors"),
        "front": meta["collection"].get("front"),
        "expert": expert,
        "randomize": meta["collection"].get("randomize"),
        "controller": OmegaConf.to_container(cfg.controller, resolve=True)
        if cfg.get("controller") is not None
        else None,
    }
    started = time.perf_counter()

    def keep(job: tuple[str, int], record: dict[str, Any]) -> None:
        manifest.add(record)
        manifest.save()

    map_jobs(
        partial(_collect_job, root=str(root), settings=settings),
        jobs,
        workers=workers,
        description=f"collecting {'expert' if expert is None else expert['planner'] or 'policy'} "
        "episodes",
        failed="episode(s) failed to collect (the others are saved; run the same command "
        "again to retry them)",
        name=lambda job: episode_id(*job),
        on_result=keep,
    )
    summary = manifest.summary()
    summary["collected_now"] = len(jobs)
    summary["wall_time_s"] = round(time.perf_counter() - started, 2)
    randomize = meta["collection"].get("randomize")
    if randomize:
        summary.update(randomize_report(summary, randomize, _min_success(c)))
    if shard is not None:
        summary["shard"] = str(shard)
        log.info(
            "shard %s done (%s); once every shard is, `python -m drivelab.collect "
            "merge=true` (same arguments) writes %s",
            shard,
            manifest.path,
            dataset.path,
        )
    return summary


def _min_success(c: dict[str, Any]) -> float:
    """``collect.randomize_min_success`` (absent: :data:`RANDOMIZE_MIN_SUCCESS`), checked."""
    value = c.get("randomize_min_success")
    if value is None:
        return RANDOMIZE_MIN_SUCCESS
    if c.get("randomize") is None:
        raise DrivelabError(
            f"collect.randomize_min_success={value} is set but collect.randomize is not: it is "
            f"the expert success a randomised scenario must reach; add +collect.randomize=... "
            f"or drop it."
        )
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
        raise DrivelabError(
            f"collect.randomize_min_success={value!r} must be a success rate in [0, 1] "
            f"(default {RANDOMIZE_MIN_SUCCESS})."
        )
    return float(value)


def randomize_report(
    summary: dict[str, Any], randomize: dict[str, dict[str, list]], min_success: float
) -> dict[str, Any]:
    """The summary's randomisation part: the threshold, the randomised scenarios, and those
    whose expert success over the dataset's episodes is below it (each warned about)."""
    per = summary.get("per_scenario", {})
    low = [n for n in randomize if n in per and per[n]["success_rate"] < min_success]
    for name in low:
        log.warning(
            "collect.randomize: the expert solves %s in only %.0f%% of its %d episodes (below "
            "collect.randomize_min_success=%.2f) at %s: its failed episodes stay out of "
            "training; narrow the ranges (collect into another data.root) for more demonstrations",
            name,
            100 * per[name]["success_rate"],
            per[name]["episodes"],
            min_success,
            randomize[name],
        )
    return {
        "randomize": randomize,
        "randomize_min_success": min_success,
        "randomize_below_min_success": low,
    }


def merge(root: Path, planned: list[tuple[str, int]], meta: dict[str, Any]) -> dict[str, Any]:
    """``merge=true``: fold the shards' part manifests into ``manifest.json`` (every planned
    episode must be on disk, else the missing shards are named and nothing is written)."""
    manifest, parts = merge_parts(root, [episode_id(s, seed) for s, seed in planned], **meta)
    log.info("merged %d shard part(s) into %s: %s", len(parts), manifest.path, manifest.describe())
    return {**manifest.summary(), "merged_parts": parts}


def _dataset_meta(cfg: DictConfig, c: dict[str, Any]) -> dict[str, Any]:
    """Dataset-level manifest fields; a resumed collection must match them."""
    recorder = StepRecorder(**c.get("recorder", {}))
    collection = {
        "scenarios": c.get("scenarios"),
        "recorder": c.get("recorder"),
        "noise": c.get("noise"),
    }
    camera = camera_settings(c.get("camera"))
    if camera is not None:  # the default camera leaves the manifest as it always was
        collection["camera"] = camera
    sensors = collection_sensors(c.get("sensors"))
    if sensors != DEFAULT_SENSORS:  # so do the default sensors (topdown only)
        collection["sensors"] = list(sensors)
        if "front" in sensors:
            collection["front"] = front_settings(c.get("front"), recorder.image_size)
    elif c.get("front"):
        raise DataError(
            f"collect.front={c.get('front')} is set but collect.sensors={list(sensors)} does "
            f"not render the front camera: add +collect.sensors=[topdown,front]."
        )
    expert = expert_meta(cfg)
    if expert is not None:  # the rule expert (expert=rule) leaves the manifest as it was too
        collection["expert"] = expert
    randomize = resolve_randomize(c.get("randomize"), c.get("scenarios") or suite_names())
    _min_success(c)  # a bad threshold fails here, before anything is created
    if randomize:  # the default traffic leaves the manifest as it was too
        collection["randomize"] = randomize
    elif c.get("randomize") is not None:
        log.warning(
            "collect.randomize=%s: none of the collected scenarios declares anything to "
            "randomise (ScenarioSpec.randomize); collecting the default traffic",
            c.get("randomize"),
        )
    return {
        "image_size": recorder.image_size,
        "bev_size": recorder.bev_size,
        "horizon": int(cfg.data.spec.horizon),
        "val_fraction": float(c["val_fraction"]),
        "collection": collection,
    }


def _check_same_sensors(manifest: Any, collection: dict[str, Any]) -> None:
    """A resumed collection must render the sensors (and front camera) the dataset has."""
    if not manifest.path.is_file():
        return
    old = manifest.collection or {}
    for key, default in (("sensors", None), ("front", None)):
        if old.get(key, default) != collection.get(key, default):
            raise DataError(
                f"{manifest.path} was collected with collect.{key}={old.get(key)} (null: the "
                f"default, top-down image only), this collection asks for collect.{key}="
                f"{collection.get(key)}: collect into another data directory (data.root=...) "
                f"rather than mixing sensors in one dataset."
            )


def _check_same_expert(manifest: Any, expert: dict[str, Any] | None) -> None:
    """A resumed collection must drive the expert the dataset was made with: the same kind
    and, for a checkpoint, the same weights (sha256; the file may have moved)."""
    if not manifest.path.is_file():
        return
    old = (manifest.collection or {}).get("expert")

    def identity(e: dict[str, Any] | None) -> tuple[Any, ...]:
        return ("rule",) if e is None else (e.get("kind"), e.get("sha256"))

    if identity(old) != identity(expert):
        raise DataError(
            f"{manifest.path} was collected by {describe_expert(old)}, this collection asks "
            f"for {describe_expert(expert)}: collect into another data directory "
            f"(data.root=...) rather than mixing two experts in one dataset (to train on it "
            f"as it is from make train / drivelab.pipeline, pass collect.in_pipeline=false)."
        )


def _check_same_randomize(manifest: Any, randomize: dict[str, Any] | None) -> None:
    """A resumed collection must randomise the traffic as the dataset's episodes were."""
    if not manifest.path.is_file():
        return
    old = (manifest.collection or {}).get("randomize")
    if (old or None) != (randomize or None):
        raise DataError(
            f"{manifest.path} was collected with collect.randomize={old} (null: the default "
            f"traffic), this collection asks for collect.randomize={randomize}: collect into "
            f"another data directory (data.root=...) rather than mixing two traffic "
            f"distributions in one dataset."
        )


def print_summary(summary: dict[str, Any]) -> None:
    randomize = summary.get("randomize") or {}
    low = set(summary.get("randomize_below_min_success") or ())
    title = "expert dataset"
    if randomize:
        title += (
            f" (collect.randomize: expert success at the randomised ranges, min "
            f"{summary.get('randomize_min_success', RANDOMIZE_MIN_SUCCESS):.0%})"
        )
    table = Table(title=title)
    cols = ["scenario", "episodes", "success", "train", "val", "frames"]
    if randomize:
        cols.append("randomised")
    for col in cols:
        table.add_column(col, justify="right" if col not in ("scenario", "randomised") else "left")
    for name, row in summary.get("per_scenario", {}).items():
        cells = [
            name,
            str(row["episodes"]),
            f"{row['success_rate']:.0%}" + (" LOW" if name in low else ""),
            str(row["train"]),
            str(row["val"]),
            str(row["frames"]),
        ]
        if randomize:
            n = len(randomize.get(name) or {})  # the ranges: the manifest's collection.randomize
            cells.append(f"{n} key{'s' * (n != 1)}" if n else "default")
        table.add_row(*cells, style="bold red" if name in low else None)
    Console(stderr=True).print(table)


def collect_sources(
    cfg: Any, names: Sequence[str] | None = None, *, wait: bool = False
) -> dict[str, dict]:
    """Collect every source of ``cfg.data.source`` (``names``, else ``data.source.use``, else
    all) that is missing or incomplete into its root, with :func:`collect`
    (which resumes and skips what is on disk); returns name -> collection summary."""
    # local (import cost): torch (the mixture's datasets), only for a mixture's sources
    from drivelab.data.mixture import check_use, parse_sources, source_collect_config

    sources = parse_sources(cfg.data.source.sources)
    all_names = [s.name for s in sources]
    chosen = check_use(all_names, names if names is not None else cfg.data.source.get("use"))
    sub = {name: source_collect_config(cfg, name) for name in chosen}
    seeds: dict[tuple[str, int], str] = {}
    for name, c in sub.items():  # seeds must be disjoint: no episode in two datasets
        for episode in planned_episodes(OmegaConf.to_container(c.collect, resolve=True)):
            if episode in seeds:
                raise DataError(
                    f"Sources '{seeds[episode]}' and '{name}' would both collect "
                    f"{episode[0]} seed {episode[1]}: give them disjoint "
                    f"collect.first_seed ranges."
                )
            seeds[episode] = name
    summaries = {}
    for name, c in sub.items():
        src = next(s for s in sources if s.name == name)
        log.info(
            "mixture source %s (%s%s, labels %s): %d scenarios x %d episodes, camera %s, into %s",
            name,
            src.role,
            f", {src.about}" if src.about else "",
            list(src.labels) or "none",
            len(c.collect.scenarios or suite_names()),
            c.collect.episodes_per_scenario,
            c.collect.camera or "default",
            src.root,
        )
        summaries[name] = collect(c, wait=wait)
        print_summary(summaries[name])
    return summaries


def _task(cfg: DictConfig) -> None:
    """One dataset (``data.root``), or with a data config of several sources (``data=mixture``)
    every source into its own root."""
    if "sources" in (cfg.data.get("source") or {}):
        check_config(cfg, "collect_mixture")
        collect_sources(cfg)
        return
    check_config(cfg, "collect")  # the whole config (episodes, scenarios), before any worker
    print_summary(collect(cfg))


# collect.shard and merge exist for this command only: keys in conf/ would change every
# training run's config hash (conf/collect is part of it)
# (expert, conf/expert/, and ckpt likewise: the pipeline's collection has neither, i.e. the
# rule expert)
main = hydra_entry(
    _task,
    overrides=[
        "task_name=collect",
        "+collect.shard=null",
        "+merge=false",
        "+expert=rule",
        "+ckpt=null",
    ],
)


if __name__ == "__main__":
    main()
