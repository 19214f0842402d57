"""``python -m drivelab.raters [scale=...] [data.root=DIR] [workers=N]``: rater-like reference
trajectories for the open-loop trust-region score (:mod:`drivelab.eval.trust_region`).

WOD-E2E's raters annotate a few acceptable trajectories per frame with a quality 0-10. Here
the privileged search expert plays the raters: every val episode of the expert dataset is
re-simulated exactly as :func:`drivelab.commands.collect.run_episode` drove it (same env, seed,
expert and collection noise; the ego pose must match the stored one to
``raters.pose_tolerance_m`` at every step, else :class:`DataError`), and every
``raters.every`` steps whose 2 s label horizon lies in the episode and holds no collection
noise is annotated:

* the **logged** expert trajectory (the window's waypoint labels) is a reference with
  quality ``raters.quality.logged`` (10);
* each **candidate** behaviour of the search expert -- a target speed (the scenario's
  ``search_speeds``, else fractions of its cruise speed, as ``SearchExpert.candidates``)
  times a lane shift in ``raters.lane_shifts`` -- is rolled out for the horizon on a deep copy
  of the env with ``route_follow_action``. Dropped: a crash or leaving the road within
  ``raters.safety_steps`` (3 s: running into a car just after the horizon is not acceptable
  either), an episode end inside the horizon, a lane shift with no such lane, and a
  duplicate (within ``raters.duplicate_m`` of a better reference at every waypoint). The
  rest get::

      quality = min + (max - min) * clip(progress / best_progress, 0, 1)
                - red_light * (red lights run) - speeding * (any speeding step)

  clipped to [min, max] = [5, 9] (``raters.quality``); ``best_progress`` is the most route
  progress over the horizon among the logged trajectory and the candidates. Matching an
  acceptable but worse behaviour thus scores below the logged one and above the floor (4).

Output (atomic) in ``<data.root>/raters/``: ``references.npz`` (``np.load(...,
allow_pickle=False)``; :data:`FIELDS`) and ``raters.json`` (settings, counts, the sha256 of
the dataset's ``manifest.json`` and of the npz). A file whose manifest hash and settings
match is reused. Thresholds, rule and commands: ``docs/openloop-score.md``.
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import time
from collections.abc import Mapping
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
from drivelab.data.manifest import Manifest
from drivelab.data.shards import RECOLLECT, open_shard
from drivelab.errors import DataError, DrivelabError
from drivelab.files import read_npz
from drivelab.runs import write_atomic, write_json_atomic
from drivelab.schema import WAYPOINT_STEPS
from drivelab.sim.base import world_to_ego
from drivelab.sim.expert import make_expert
from drivelab.sim.noise import ActionNoise
from drivelab.sim.suite import make_env

log = logging.getLogger("drivelab.raters")

FORMAT = "drivelab-rater-references"
VERSION = 1
DIRNAME = "raters"
NPZ_NAME = "references.npz"
JSON_NAME = "raters.json"
#: reference kinds in ``kind [F,R]``
EMPTY, LOGGED, CANDIDATE = -1, 0, 1
#: the arrays of references.npz
FIELDS = {
    "episode_id": "[F] str, the episode of each annotated frame",
    "scenario": "[F] str",
    "step": "[F] int64, step t of the frame (10 Hz)",
    "speed": "[F] float32, ego speed at t (m/s; scales the trust regions)",
    "refs": "[F,R,H,2] float32, reference waypoints in the ego frame of t (x fwd, y left)",
    "quality": "[F,R] float32, 0-10 (0 where masked)",
    "mask": "[F,R] bool, True where the slot holds a reference",
    "kind": "[F,R] int8, 0 logged, 1 search candidate, -1 empty",
    "target_speed": "[F,R] float32, the candidate's target speed (NaN for logged/empty)",
    "lane_shift": "[F,R] int8, the candidate's lane shift (-1 left, +1 right; 0 logged)",
    "progress": "[F,R] float32, route progress over the horizon (m)",
    "manifest_sha256": "[] str, sha256 of the dataset's manifest.json",
}
REBUILD = "python -m drivelab.raters data.root={root} (make raters SCALE=...)"


def paths(root: Path | str) -> tuple[Path, Path]:
    """(references.npz, raters.json) of the dataset at ``root``."""
    d = Path(root) / DIRNAME
    return d / NPZ_NAME, d / JSON_NAME


def sha256_of(path: Path | str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def settings_of(cfg: DictConfig, manifest: Any) -> dict[str, Any]:
    """Everything the references depend on besides the data (compared for the cache)."""
    r = OmegaConf.to_container(cfg.raters, resolve=True)
    assert isinstance(r, dict)
    noise = (manifest.collection or {}).get("noise")
    configured = OmegaConf.to_container(cfg.collect, resolve=True).get("noise") or {}
    if noise is None:
        noise = configured
    elif dict(noise) != dict(configured):
        log.warning(
            "collect.noise differs from the one recorded in the manifest; the "
            "re-simulation uses the manifest's (%s)",
            noise,
        )
    q = dict(r.get("quality") or {})
    camera = (manifest.collection or {}).get("camera") or {}  # collect.camera, as collected
    return {
        "version": VERSION,
        "every": int(r["every"]),
        "horizon": int(manifest.horizon),
        "speeds": None if r.get("speeds") is None else [float(s) for s in r["speeds"]],
        "lane_shifts": [int(k) for k in r.get("lane_shifts", (-1, 0, 1))],
        "quality": {
            "logged": float(q.get("logged", 10.0)),
            "min": float(q.get("min", 5.0)),
            "max": float(q.get("max", 9.0)),
            "red_light": float(q.get("red_light", 2.0)),
            "speeding": float(q.get("speeding", 2.0)),
        },
        "safety_steps": int(r.get("safety_steps", 30)),
        "duplicate_m": float(r.get("duplicate_m", 0.5)),
        "pose_tolerance_m": float(r.get("pose_tolerance_m", 1e-3)),
        "noise": dict(noise or {}),
        "scaling": None if camera.get("scaling") is None else float(camera["scaling"]),
    }


# ------------------------------------------------------------------ one episode (worker)


def _status_counts(u: Any) -> tuple[bool, int]:
    """(crashed into anything, off-road steps) of a scenario env copy."""
    st = u.status() if callable(getattr(u, "status", None)) else None
    crashed = bool(u.vehicle.crashed)
    off = 0 if u.vehicle.on_road else 1
    if st is not None:
        crashed = crashed or bool(st.crashed) or bool(st.hit_static)
        off = int(st.off_road_steps) + (1 if st.off_road else 0)
    return crashed, off


def rollout(
    u: Any, speed: float, shift: int, steps: int, every: int, check: int = 0
) -> tuple[str, np.ndarray | None, dict[str, float]]:
    """Hold (``speed``, ``shift``) on a deep copy of ``u`` (as ``SearchExpert.rollout``) for
    ``max(steps, check)`` steps: (outcome, world xy ``[steps // every, 2]`` at every
    ``every``-th step up to ``steps``, counters over ``steps``). Outcome: ``ok``, ``crash`` or
    ``off_road`` (within ``max(steps, check)`` steps), or ``ended`` (before ``steps``)."""
    # local (import cost): highway-env and pygame, half a second; `--help` and the openloop
    # command (it imports this module for its references) never re-simulate
    from drivelab.sim.expert_search import _counters, advance, route_follow_action

    sim = copy.deepcopy(u, {id(u.road.network): u.road.network})
    p0, red0, fast0, _ = _counters(sim)
    _, off0 = _status_counts(sim)
    xy, counters = [], {}
    for k in range(1, max(steps, check) + 1):
        done = advance(sim, route_follow_action(sim, speed, shift))
        crashed, off = _status_counts(sim)
        if crashed:
            return "crash", None, {}
        if off > off0:
            return "off_road", None, {}
        if k <= steps and k % every == 0:
            xy.append(np.array(sim.vehicle.position, dtype=np.float64))
        if k == steps:
            p1, red1, fast1, _ = _counters(sim)
            counters = {"progress": p1 - p0, "red_light": red1 - red0, "speeding": fast1 - fast0}
        if done:
            if k < steps:
                return "ended", None, {}
            break
    return "ok", np.stack(xy), counters


def candidates(u: Any, settings: Mapping[str, Any]) -> list[tuple[float, int]]:
    """The search expert's behaviours: (target speed, lane shift), fastest first."""
    # local (import cost): highway-env, as in rollout
    from drivelab.sim.expert_search import SearchExpert

    speeds = settings.get("speeds")
    expert = SearchExpert(speeds=speeds, lane_change=True)
    shifts = list(settings["lane_shifts"])
    pairs = [(s, 0) for s, k in expert.candidates(u) if k == 0]
    return [(s, k) for s, _ in pairs for k in shifts]


def _annotate(u: Any, settings: Mapping[str, Any], counts: dict[str, int]) -> list[dict]:
    """Roll out every candidate from the current state; the kept ones (world xy, counters)."""
    # local (import cost): highway-env, as in rollout
    from drivelab.sim.expert_search import follow_lane_index

    steps = WAYPOINT_STEPS * int(settings["horizon"])
    base_lane = follow_lane_index(u, 0)
    kept = []
    for speed, shift in candidates(u, settings):
        if shift and follow_lane_index(u, shift) == base_lane:
            counts["invalid_shift"] += 1
            continue
        counts["rolled"] += 1
        outcome, xy, c = rollout(
            u, speed, shift, steps, WAYPOINT_STEPS, int(settings["safety_steps"])
        )
        if outcome != "ok":
            counts[outcome] += 1
            continue
        kept.append({"xy": xy, "speed": speed, "shift": shift, **c})
    return kept


def quality(
    progress: float, best: float, red_light: int, speeding: int, rule: Mapping[str, float]
) -> float:
    """A candidate's quality (module docstring): progress share, minus infractions, clipped."""
    share = 1.0 if best <= 1e-3 else float(np.clip(progress / best, 0.0, 1.0))
    q = (
        rule["min"]
        + (rule["max"] - rule["min"]) * share
        - rule["red_light"] * red_light
        - rule["speeding"] * (speeding > 0)
    )
    return float(np.clip(q, rule["min"], rule["max"]))


def annotate_episode(
    record: Mapping[str, Any], root: str, settings: Mapping[str, Any]
) -> dict[str, Any]:
    """Re-simulate one episode and annotate its frames (runs in a worker): per-frame lists."""
    # local (import cost): torch (drivelab.data.episodes) and highway-env, as in rollout;
    # the workers that run this pay for them, `--help` does not
    from drivelab.data.episodes import waypoint_labels
    from drivelab.sim.expert_search import _counters

    started = time.perf_counter()
    scenario, seed, eid = str(record["scenario"]), int(record["seed"]), str(record["episode_id"])
    path = Path(root) / str(record["shard"])
    try:
        with open_shard(path) as h5:
            pose = np.asarray(h5["pose"][...], dtype=np.float64)
            perturbed = np.asarray(h5["perturbed"][...], dtype=bool)
    except (OSError, KeyError) as exc:
        raise DataError(
            f"Shard {path} has no readable pose/perturbed ({exc!r}). {RECOLLECT}"
        ) from exc
    length, h = len(pose), int(settings["horizon"])
    span = WAYPOINT_STEPS * h
    noisy = np.concatenate([[0], np.cumsum(perturbed)])
    frames = {
        t
        for t in range(0, max(length - span, 0), int(settings["every"]))
        if noisy[t + span] - noisy[t] == 0
    }
    counts = {k: 0 for k in ("rolled", "crash", "off_road", "ended", "invalid_shift", "duplicate")}
    tol = float(settings["pose_tolerance_m"])
    progress = np.zeros(length)
    pending: dict[int, dict[str, Any]] = {}
    scaling = settings.get("scaling")  # as collect.run_episode: the camera's render zoom
    env = make_env(scenario, config={"scaling": float(scaling)} if scaling is not None else None)
    noise = ActionNoise(**(settings.get("noise") or {}))
    noise.reset(scenario, seed)
    try:
        env.reset(seed=seed)
        u = env.unwrapped
        expert = make_expert(env)
        expert.reset(env)
        t = 0
        while True:
            if t >= length:
                raise DataError(
                    f"Episode {eid} runs longer than its {length} stored steps "
                    f"when re-simulated: {_NOT_REPRODUCIBLE}"
                )
            err = float(np.hypot(*(np.asarray(u.vehicle.position, np.float64) - pose[t, :2])))
            if not err <= tol:
                raise DataError(
                    f"Episode {eid}: the re-simulated ego is {err:.4g} m from the "
                    f"stored pose at step {t} (tolerance {tol:g} m): "
                    f"{_NOT_REPRODUCIBLE}"
                )
            progress[t] = _counters(u)[0]
            if t in frames:
                pending[t] = {
                    "speed": float(u.vehicle.speed),
                    "kept": _annotate(u, settings, counts),
                }
            action = np.asarray(expert.act(env), dtype=np.float32)
            executed, _ = noise(action)
            _, _, terminated, truncated, _ = env.step(executed)
            t += 1
            if terminated or truncated:
                break
        if t != length:
            raise DataError(
                f"Episode {eid} ends after {t} steps when re-simulated, the shard "
                f"holds {length}: {_NOT_REPRODUCIBLE}"
            )
    finally:
        env.close()
    rule = settings["quality"]
    out: dict[str, list] = {
        "step": [],
        "speed": [],
        "refs": [],
        "quality": [],
        "kind": [],
        "target_speed": [],
        "lane_shift": [],
        "progress": [],
    }
    for t in sorted(pending):
        entry = pending[t]
        logged = waypoint_labels(pose, t, h)[1].astype(np.float64)  # the window's labels
        logged_progress = float(progress[t + span] - progress[t])
        kept = entry["kept"]
        best = max([logged_progress, *(c["progress"] for c in kept)])
        for c in kept:
            c["wp"] = world_to_ego(c["xy"], pose[t, :2], float(pose[t, 2]))
            c["quality"] = quality(c["progress"], best, c["red_light"], c["speeding"], rule)
        refs = [
            {
                "wp": logged,
                "quality": rule["logged"],
                "kind": LOGGED,
                "speed": np.nan,
                "shift": 0,
                "progress": logged_progress,
            }
        ]
        for c in sorted(kept, key=lambda c: -c["quality"]):  # stable: fastest first on ties
            if any(
                np.linalg.norm(c["wp"] - r["wp"], axis=-1).max() <= settings["duplicate_m"]
                for r in refs
            ):
                counts["duplicate"] += 1
                continue
            refs.append({**c, "kind": CANDIDATE})
        out["step"].append(t)
        out["speed"].append(entry["speed"])
        out["refs"].append(np.stack([r["wp"] for r in refs]))
        out["quality"].append([r["quality"] for r in refs])
        out["kind"].append([r["kind"] for r in refs])
        out["target_speed"].append([r["speed"] for r in refs])
        out["lane_shift"].append([r["shift"] for r in refs])
        out["progress"].append([r["progress"] for r in refs])
    return {
        "episode_id": eid,
        "scenario": scenario,
        "frames": out,
        "counts": counts,
        "wall_time_s": round(time.perf_counter() - started, 3),
    }


_NOT_REPRODUCIBLE = (
    "the simulation is not reproducible for this episode (the highway-env, drivelab or "
    "collect.noise settings differ from the ones that collected it). Collect the dataset "
    "again with this installation (python -m drivelab.collect data.root=...) before building "
    "rater references."
)


# ------------------------------------------------------------------ the dataset (main process)


def stack(results: list[dict[str, Any]], horizon: int, manifest_sha: str) -> dict[str, np.ndarray]:
    """Per-episode annotations -> the padded arrays of :data:`FIELDS`."""
    rows = [
        (r["episode_id"], r["scenario"], i)
        for r in results
        for i in range(len(r["frames"]["step"]))
    ]
    n = len(rows)
    width = max([len(q) for r in results for q in r["frames"]["quality"]] or [1])
    arrays: dict[str, np.ndarray] = {
        "episode_id": np.array([e for e, _, _ in rows], dtype=str),
        "scenario": np.array([s for _, s, _ in rows], dtype=str),
        "step": np.zeros(n, np.int64),
        "speed": np.zeros(n, np.float32),
        "refs": np.zeros((n, width, horizon, 2), np.float32),
        "quality": np.zeros((n, width), np.float32),
        "mask": np.zeros((n, width), bool),
        "kind": np.full((n, width), EMPTY, np.int8),
        "target_speed": np.full((n, width), np.nan, np.float32),
        "lane_shift": np.zeros((n, width), np.int8),
        "progress": np.zeros((n, width), np.float32),
        "manifest_sha256": np.array(manifest_sha),
    }
    f = 0
    for r in results:
        fr = r["frames"]
        for i in range(len(fr["step"])):
            k = len(fr["quality"][i])
            arrays["step"][f], arrays["speed"][f] = fr["step"][i], fr["speed"][i]
            arrays["refs"][f, :k] = fr["refs"][i]
            arrays["mask"][f, :k] = True
            for name in ("quality", "kind", "target_speed", "lane_shift", "progress"):
                arrays[name][f, :k] = fr[name][i]
            f += 1
    if n == 0:
        arrays["episode_id"] = np.zeros(0, dtype="<U1")
        arrays["scenario"] = np.zeros(0, dtype="<U1")
    return arrays


def save_npz_atomic(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    write_atomic(path, lambda fh: np.savez(fh, **arrays), mode="wb")


def cached(root: Path | str, manifest_sha: str, settings: Mapping[str, Any]) -> dict | None:
    """raters.json when the references on disk match this dataset and these settings."""
    npz, meta = paths(root)
    if not (npz.is_file() and meta.is_file()):
        return None
    try:
        info = json.loads(meta.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(info, dict):  # not what this module wrote: rebuilt
        return None
    if info.get("manifest_sha256") != manifest_sha or info.get("settings") != _as_json(settings):
        return None
    if info.get("npz_sha256") != sha256_of(npz):
        return None
    return info


def _as_json(value: Any) -> Any:
    """``value`` as it reads back from JSON (tuples as lists, other objects as strings), so
    settings compare with the ones stored in raters.json."""
    return json.loads(json.dumps(value, default=str))


def build_references(cfg: DictConfig, force: bool = False) -> dict[str, Any]:
    """Write ``<data.root>/raters/references.npz`` + ``raters.json`` (or reuse them)."""
    root = cfg.data.get("root")
    if not root:
        raise DataError(
            "Rater references annotate the expert dataset: use data=expert (the "
            "default) and data.root=DIR, not a data config without a root."
        )
    root = Path(root)
    manifest = Manifest.load(root)  # a clear "collect it first" error if absent
    expert = (manifest.collection or {}).get("expert")
    if expert:  # the re-simulation replays the rule expert's episodes only
        raise DataError(
            f"{root} was collected by a {expert.get('kind')} expert ({expert.get('ckpt')}); "
            f"the rater annotations re-simulate the rule-based expert's episodes, so build "
            f"them on a rule-expert dataset (python -m drivelab.collect without expert=...)."
        )
    manifest_sha = sha256_of(manifest.path)
    settings = settings_of(cfg, manifest)
    if settings["every"] < 1:
        raise DrivelabError(f"raters.every={settings['every']} must be >= 1 (control steps).")
    if settings["quality"]["min"] > settings["quality"]["max"]:
        raise DrivelabError("raters.quality.min must not exceed raters.quality.max.")
    npz, meta = paths(root)
    info = None if force else cached(root, manifest_sha, settings)
    if info is not None:
        log.info(
            "rater references are cached: %s (%d frames; same manifest sha256 %s... and "
            "settings; force=true rebuilds them)",
            npz,
            info["counts"]["frames"],
            manifest_sha[:12],
        )
        return info
    records = [r.as_dict() for r in manifest.episodes("val", include_failed=True)]
    if not records:
        raise DataError(
            f"The dataset at {root} has no val episodes to annotate: collect more "
            f"episodes (collect.episodes_per_scenario) or raise "
            f"collect.val_fraction."
        )
    workers = max(1, min(int(cfg.get("workers") or 1), len(records)))
    log.info("annotating %d val episodes of %s with %d workers", len(records), root, workers)
    started = time.perf_counter()
    results = map_jobs(
        partial(annotate_episode, root=str(root), settings=settings),
        records,
        workers=workers,
        description="rater references",
        failed="val episode(s) failed to annotate",
        name=lambda rec: str(rec.get("episode_id")),
        error=DataError,
    )
    results.sort(key=lambda r: r["episode_id"])
    arrays = stack(results, settings["horizon"], manifest_sha)
    meta.unlink(missing_ok=True)  # never a matching json beside a half-replaced npz
    save_npz_atomic(npz, arrays)
    counts: dict[str, Any] = {
        "episodes": len(results),
        "frames": int(len(arrays["step"])),
        "references": int(arrays["mask"].sum()),
        "candidates_kept": int((arrays["kind"] == CANDIDATE).sum()),
    }
    for key in ("rolled", "crash", "off_road", "ended", "invalid_shift", "duplicate"):
        counts[key] = int(sum(r["counts"][key] for r in results))
    per_scenario: dict[str, dict[str, int]] = {}
    for s in sorted(set(arrays["scenario"].tolist())):
        rows = arrays["scenario"] == s
        per_scenario[s] = {"frames": int(rows.sum()), "references": int(arrays["mask"][rows].sum())}
    counts["per_scenario"] = per_scenario
    info = {
        "format": FORMAT,
        "dataset": str(root),
        "manifest_sha256": manifest_sha,
        "npz": NPZ_NAME,
        "npz_sha256": sha256_of(npz),
        "settings": _as_json(settings),
        "counts": counts,
        "fields": FIELDS,
        "wall_time_s": round(time.perf_counter() - started, 2),
    }
    write_json_atomic(meta, info)
    log.info(
        "rater references written to %s: %d frames, %d references",
        npz,
        counts["frames"],
        counts["references"],
    )
    return info


def load_references(
    path: Path | str, manifest_path: Path | str | None = None
) -> dict[str, np.ndarray]:
    """references.npz as arrays; with ``manifest_path``, a DataError if it was built for
    another state of the dataset (its manifest sha256 differs)."""
    path = Path(path)
    command = REBUILD.format(root=path.parent.parent)
    if not (path.exists() or path.is_symlink()):
        raise DataError(f"No rater references at {path}: build them with {command}.")
    arrays = read_npz(path, "The rater references", f"Rebuild them with {command}.")
    missing = [k for k in FIELDS if k not in arrays]
    if missing:
        raise DataError(
            f"Rater references {path} lack {missing}; rebuild them with "
            f"{REBUILD.format(root=path.parent.parent)}."
        )
    if manifest_path is not None:
        want, have = sha256_of(manifest_path), str(arrays["manifest_sha256"])
        if want != have:
            root = Path(manifest_path).parent
            raise DataError(
                f"Rater references {path} were built for manifest sha256 {have[:16]}..., but "
                f"{manifest_path} now has sha256 {want[:16]}... (the dataset changed): rebuild "
                f"them with {REBUILD.format(root=root)}."
            )
    return arrays


def print_summary(info: Mapping[str, Any]) -> None:
    table = Table(title="rater references")
    for col in ("scenario", "frames", "references"):
        table.add_column(col, justify="left" if col == "scenario" else "right")
    for name, row in info["counts"].get("per_scenario", {}).items():
        table.add_row(name, str(row["frames"]), str(row["references"]))
    Console(stderr=True).print(table)
    c = info["counts"]
    Console(stderr=True).print(
        f"{c['frames']} frames, {c['references']} references ({c['candidates_kept']} search "
        f"candidates kept of {c['rolled']} rolled out: {c['crash']} crashed, {c['off_road']} "
        f"off road, {c['ended']} ended early, {c['duplicate']} duplicates; "
        f"{c['invalid_shift']} lane shifts without a lane)"
    )


def _task(cfg: DictConfig) -> dict[str, Any]:
    check_config(cfg, "raters")  # the whole config, before the dataset is opened
    info = build_references(cfg, force=bool(cfg.get("force", False)))
    print_summary(info)
    return info


main = hydra_entry(_task, config_name="raters")


if __name__ == "__main__":
    main()
