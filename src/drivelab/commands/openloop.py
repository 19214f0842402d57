"""``python -m drivelab.openloop ckpt=PATH | agent=constant_velocity [data.root=DIR]``:
open-loop planning metrics on the validation split of the expert dataset.

Every val window (:class:`drivelab.data.episodes.EpisodeSource` with ``neighbours=True``)
goes through the model's forward pass; its waypoints are compared with the logged ones by
:func:`drivelab.eval.metrics.open_loop_metrics`: L2 at each horizon step (0.5, 1.0, 1.5,
2.0 s), their mean (``l2_avg``, TEX-Drive Table 1 "Avg. L2" / Table 5 "Avg."), ADE, FDE
and the collision rate of the predicted trajectory against the logged neighbours at the
same times (box test in :mod:`drivelab.eval.metrics`). ``agent=constant_velocity`` is the
reference: the training model config with ``eval.reference_planner`` (plugin drivelab-basic
``constant_velocity``) as in :mod:`drivelab.commands.evaluate`, no checkpoint.

``openloop.json`` in the run dir (``hydra.run.dir``): ``agent``, ``label``, ``ckpt``,
``dataset``, ``split``, ``windows``, ``episodes``, ``horizon_s``; ``overall`` and
``per_scenario.<name>`` (each: ``l2`` {"0.5s": m, ...}, ``l2_per_step``, ``l2_avg``,
``l2_mean``, ``ade``, ``fde``, ``collision_rate``, ``collision`` {"0.5s": ...},
``collision_steps``, ``collision_avg``, ``samples``, ``episodes``); ``log_collision_rate``
(the logged trajectory through the same box test: its false-positive rate, ~0 for an
expert that never crashed); ``box_test``; ``fps`` (``batch_1``: one window per forward
pass on one CPU thread; ``eval_batch``: ``openloop.batch_size`` windows per pass with
``threads`` threads; frames = windows per second, model forward only, no data loading);
``wall_time_s``; ``trust_region`` (below).

Trust-region score (:mod:`drivelab.eval.trust_region`, ``docs/openloop-score.md``): when
rater references exist (``<data.root>/raters/references.npz`` from :mod:`drivelab.commands.raters`,
or ``openloop.trust_region.references``; ``compute_references=true`` builds missing or
stale ones),
the model also plans on every annotated val frame and ``trust_region`` holds ``overall`` and
``per_scenario`` (``score`` mean, ``std``, ``count``, ``inside`` fraction, ``no_reference``),
``frames``, ``unmatched`` (annotated frames that are no val window), ``references``,
``manifest_sha256``, ``eval_times_s`` and ``thresholds``; null without references.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from rich.console import Console
from rich.table import Table
from torch.utils.data import DataLoader, Subset

from drivelab.commands.jobs import progress_bar
from drivelab.commands.raters import LOGGED, build_references, load_references, paths
from drivelab.config import CONF_DIR
from drivelab.config.checks import check_config
from drivelab.config.cli import hydra_entry
from drivelab.data.episodes import EpisodeSource
from drivelab.data.manifest import MANIFEST_NAME, Manifest
from drivelab.errors import DataError, DrivelabError
from drivelab.eval.metrics import open_loop_metrics
from drivelab.eval.trust_region import eval_steps, summarise, thresholds, trust_region_scores
from drivelab.runs import to_plain, write_json_atomic
from drivelab.schema import PAST_FIELDS, WAYPOINT_DT
from drivelab.training.checkpoint import load_model
from drivelab.training.imitation import ImitationModule

log = logging.getLogger("drivelab.openloop")
AGENTS = ("checkpoint", "constant_velocity")
#: window fields the model reads (the neighbour futures are for the metrics only)
MODEL_KEYS = (
    "image",
    "ego",
    "goal",
    "history_image",
    "history_ego",
    "history_mask",
    *PAST_FIELDS,
)


def reference_model(cfg: DictConfig) -> dict[str, Any]:
    """The constant-velocity reference row's model: the job's model with
    ``eval.reference_planner`` as its planner (plain values; closed and open loop alike)."""
    return {**to_plain(cfg.model), "planner": to_plain(cfg.eval.reference_planner)}


def planner_overrides(cfg: DictConfig) -> dict[str, Any]:
    """``eval.planner_overrides``: inference-time planner arguments for a checkpoint
    (:func:`drivelab.training.checkpoint.load_model`)."""
    return dict(to_plain(cfg.eval.get("planner_overrides")) or {})


def build_module(kind: str, cfg: DictConfig, ckpt: str | None) -> Any:
    """The ImitationModule to evaluate: loaded from ``ckpt``, or the constant-velocity
    reference built as the closed loop builds it (:func:`reference_model`)."""
    if kind not in AGENTS:
        raise DrivelabError(
            f"agent={kind} is unknown for open-loop evaluation; choose one of "
            f"{', '.join(AGENTS)} (agent=checkpoint needs ckpt=PATH)."
        )
    if kind == "checkpoint":
        if not ckpt:
            raise DrivelabError(
                "agent=checkpoint needs ckpt=PATH (a .ckpt from drivelab.train), "
                "or use agent=constant_velocity for the reference planner."
            )
        return load_model(ckpt, planner_overrides(cfg))
    spec = to_plain(cfg.data.spec)
    return ImitationModule(model=reference_model(cfg), spec=spec, optimizer={}).eval()


def val_windows(cfg: DictConfig, spec: Mapping[str, Any], every: bool = False) -> Any:
    """The val windows of the dataset at ``data.root`` with the neighbours' futures (with
    ``every``: all of them, ignoring ``openloop.max_windows`` and ``window_stride``)."""
    root = cfg.data.get("root")
    if not root:
        raise DataError(
            "Open-loop evaluation reads the expert dataset: use data=expert (the "
            "default) and data.root=DIR, not a data config without a root."
        )
    manifest = Manifest.load(root)  # a clear "collect it first" error if absent
    size = spec["image_size"]
    size = [size, size] if isinstance(size, int) else list(size)
    checks = [("horizon", manifest.horizon, spec["horizon"])]
    if spec.get("sensor", "topdown") == "topdown":  # other cameras: EpisodeSource checks them
        checks.insert(0, ("image_size", list(manifest.image_size), size))
    for key, have, want in checks:
        if have != want:
            raise DataError(
                f"The dataset at {root} has {key}={have} but the model expects "
                f"{key}={want}: point data.root at a dataset collected at the "
                f"model's scale (scale=... / data.root=DIR)."
            )
    src = cfg.data.get("source") or {}
    oc = cfg.openloop
    source = EpisodeSource(
        root,
        spec,
        include_failed=bool(src.get("include_failed", False)),
        verify=str(src.get("verify", "size")),
        max_episodes=src.get("max_episodes"),
        val_windows=None if every else oc.max_windows,
        window_stride=1 if every else int(oc.window_stride),
        full_horizon=bool(src.get("full_horizon", True)),
        neighbours=True,
    )
    return source.dataset("val")  # a DataError saying what to collect if it has no windows


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise DrivelabError(
            f"openloop.device={name} but torch sees no CUDA device: use openloop.device=cpu."
        )
    return torch.device(name)


def _inputs(batch: Mapping[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: batch[k].to(device) for k in MODEL_KEYS if k in batch}


@torch.no_grad()
def measure_fps(
    model: Any,
    batch: Mapping[str, torch.Tensor],
    threads: int,
    device: torch.device,
    warmup: int = 3,
    min_iters: int = 10,
    min_seconds: float = 1.0,
) -> dict[str, Any]:
    """Windows per second of ``model(batch)`` (forward only) with ``threads`` CPU threads."""
    previous = torch.get_num_threads()
    torch.set_num_threads(max(1, int(threads)))
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    try:
        for _ in range(max(0, int(warmup))):
            model(batch)
        sync()
        n, start = 0, time.perf_counter()
        while n < int(min_iters) or time.perf_counter() - start < float(min_seconds):
            model(batch)
            n += 1
        sync()
        elapsed = time.perf_counter() - start
    finally:
        torch.set_num_threads(previous)
    b = int(batch["image"].shape[0])
    return {
        "fps": b * n / elapsed,
        "batch_size": b,
        "threads": int(threads),
        "ms_per_forward": 1000.0 * elapsed / n,
        "iterations": n,
        "device": device.type,
    }


def _neighbour_boxes(batch: Mapping[str, torch.Tensor]) -> np.ndarray:
    """Window neighbour fields -> ``[B, H, M, 6]`` (present, x, y, heading, length, width)
    as :func:`drivelab.eval.metrics.open_loop_metrics` reads them."""
    xy = batch["neighbours_xy"].numpy()  # [B, M, H, 2]
    boxes = np.concatenate(
        [
            batch["neighbours_mask"].numpy()[..., None].astype(np.float32),
            xy,
            batch["neighbours_heading"].numpy()[..., None],
            batch["neighbours_size"].numpy(),
        ],
        axis=-1,
    )  # [B, M, H, 6]
    return boxes.transpose(0, 2, 1, 3)


def predict(
    module: Any, windows: Any, batch_size: int, num_workers: int, device: torch.device
) -> dict[str, np.ndarray]:
    """Predicted and logged waypoints, masks and neighbour boxes of every window."""
    model = module.model.to(device).eval()
    loader = DataLoader(windows, batch_size=batch_size, shuffle=False, num_workers=num_workers)
    parts: dict[str, list[np.ndarray]] = {"pred": [], "target": [], "mask": [], "nb": []}
    with progress_bar() as progress:
        task = progress.add_task("open-loop windows", total=len(windows))
        with torch.no_grad():
            for batch in loader:
                out = model(_inputs(batch, device))
                if out.get("waypoints") is None:
                    raise DrivelabError(
                        "The model's planner returns no waypoints (it acts "
                        "directly); open-loop metrics compare waypoints."
                    )
                parts["pred"].append(out["waypoints"].float().cpu().numpy())
                parts["target"].append(batch["waypoints"].numpy())
                parts["mask"].append(batch["waypoint_mask"].numpy())
                parts["nb"].append(_neighbour_boxes(batch))
                progress.advance(task, len(batch["image"]))
    return {k: np.concatenate(v) for k, v in parts.items()}


def score(
    arrays: Mapping[str, np.ndarray],
    scenarios: list[str],
    episodes: list[int],
    dt: float,
    ego_length: float,
    ego_width: float,
) -> dict[str, Any]:
    """``overall`` and ``per_scenario`` open-loop metrics plus the log's own collision rate."""

    def metrics(idx: np.ndarray) -> dict[str, Any]:
        m = open_loop_metrics(
            arrays["pred"][idx],
            arrays["target"][idx],
            arrays["mask"][idx],
            arrays["nb"][idx],
            dt=dt,
            ego_length=ego_length,
            ego_width=ego_width,
        )
        m["episodes"] = len({episodes[i] for i in idx})
        return m

    everything = np.arange(len(scenarios))
    names = np.asarray(scenarios)
    logged = open_loop_metrics(
        arrays["target"],
        arrays["target"],
        arrays["mask"],
        arrays["nb"],
        dt=dt,
        ego_length=ego_length,
        ego_width=ego_width,
    )
    return {
        "overall": metrics(everything),
        "per_scenario": {s: metrics(np.flatnonzero(names == s)) for s in sorted(set(names))},
        "log_collision_rate": logged["collision_rate"],
    }


def references_path(cfg: DictConfig) -> Path:
    """The rater references openloop reads: ``openloop.trust_region.references``, else
    ``<data.root>/raters/references.npz``."""
    given = (cfg.openloop.get("trust_region") or {}).get("references")
    return Path(given) if given else paths(cfg.data.root)[0]


def trust_region(
    cfg: DictConfig,
    module: Any,
    windows: Any,
    spec: Mapping[str, Any],
    batch_size: int,
    device: torch.device,
) -> dict[str, Any] | None:
    """The trust-region score on the annotated val frames, or None without references."""
    tc = cfg.openloop.get("trust_region") or {}
    path = references_path(cfg)
    if bool(tc.get("compute_references", False)):
        if path != paths(cfg.data.root)[0]:
            raise DataError(
                f"openloop.trust_region.compute_references builds only "
                f"<data.root>/raters/references.npz, not references={path}: drop "
                f"one of the two, or build it with python -m drivelab.raters "
                f"data.root=..."
            )
        build_references(cfg)  # cached when they match the manifest and raters.* settings
    if not path.is_file():
        log.info(
            "no rater references at %s, trust_region: null (build them with `python -m "
            "drivelab.raters data.root=%s` / `make raters`, or set "
            "openloop.trust_region.compute_references=true)",
            path,
            cfg.data.root,
        )
        return None
    refs = load_references(path, Path(cfg.data.root) / MANIFEST_NAME)
    full = (
        windows
        if windows.picks is None and windows.window_stride == 1
        else val_windows(cfg, spec, every=True)
    )
    episodes, steps = full.table()
    index = {
        (full.episode_ids[e], int(t)): i
        for i, (e, t) in enumerate(zip(episodes, steps, strict=True))
    }
    frames, picks = [], []
    for f, key in enumerate(zip(refs["episode_id"].tolist(), refs["step"].tolist(), strict=True)):
        i = index.get((key[0], int(key[1])))
        if i is not None:
            frames.append(f)
            picks.append(i)
    frames_arr = np.asarray(frames, dtype=np.int64)
    settings = thresholds(tc)
    horizon = int(spec["horizon"])
    out: dict[str, Any] = {
        "references": str(path),
        "manifest_sha256": str(refs["manifest_sha256"]),
        "frames": len(frames),
        "unmatched": int(len(refs["step"]) - len(frames)),
        "eval_times_s": [round((k + 1) * WAYPOINT_DT, 3) for k in eval_steps(horizon)],
        "thresholds": settings,
    }
    if not frames:
        log.warning(
            "none of the %d annotated frames in %s is a val window (failed episodes "
            "are not evaluated)",
            len(refs["step"]),
            path,
        )
        out.update(
            {
                "overall": {
                    "score": None,
                    "std": None,
                    "count": 0,
                    "inside": None,
                    "no_reference": 0,
                },
                "per_scenario": {},
            }
        )
        return out
    arrays = predict(module, Subset(full, picks), batch_size, int(cfg.openloop.num_workers), device)
    r = refs["refs"][frames_arr]
    logged = (refs["kind"][frames_arr] == LOGGED) & refs["mask"][frames_arr]
    gap = np.abs(r - arrays["target"][:, None]).max(axis=(-1, -2))[logged]
    if gap.size and float(gap.max()) > 1e-2:
        raise DataError(
            f"Rater references {path} do not match the dataset's waypoint labels "
            f"(logged reference {float(gap.max()):.3g} m off): rebuild them with "
            f"python -m drivelab.raters data.root={cfg.data.root} force=true."
        )
    result = trust_region_scores(
        arrays["pred"],
        r,
        refs["quality"][frames_arr],
        refs["mask"][frames_arr],
        refs["speed"][frames_arr],
        **settings,
    )
    names = [full.scenarios[full.locate(i)[0]] for i in picks]
    out.update(summarise(result, names))
    return out


def print_report(report: Mapping[str, Any]) -> None:
    """L2 per step, Avg. L2, ADE, FDE and collision rate per scenario; FPS below."""
    steps = list(report["overall"]["l2"])
    table = Table(title=f"open-loop, {report['label']}, {report['split']} split")
    tr = report.get("trust_region") or {}
    for col in (
        "scenario",
        "windows",
        *(f"L2 {s}" for s in steps),
        "Avg. L2",
        "ADE",
        "FDE",
        "collision",
        "TR score",
    ):
        table.add_column(col, justify="left" if col == "scenario" else "right")

    def fmt(x: Any, pct: bool = False) -> str:
        return "-" if x is None else (f"{x:.1%}" if pct else f"{x:.3f}")

    rows = [*report["per_scenario"].items(), ("overall", report["overall"])]
    for name, m in rows:
        t = tr.get("overall") if name == "overall" else tr.get("per_scenario", {}).get(name)
        table.add_row(
            name,
            str(m["samples"]),
            *(fmt(m["l2"][s]) for s in steps),
            fmt(m["l2_avg"]),
            fmt(m["ade"]),
            fmt(m["fde"]),
            fmt(m.get("collision_rate"), pct=True),
            fmt((t or {}).get("score")),
        )
    console = Console(stderr=True, width=max(Console().width, 120))
    console.print(table)
    f = report["fps"]
    console.print(
        f"model FPS ({f['batch_1']['device']}): {f['batch_1']['fps']:.1f} at batch 1 "
        f"on 1 thread, {f['eval_batch']['fps']:.1f} at batch "
        f"{f['eval_batch']['batch_size']} on {f['eval_batch']['threads']} thread(s); "
        f"logged trajectory through the box test: "
        f"{fmt(report['log_collision_rate'], pct=True)} collisions"
    )
    if tr:
        o = tr["overall"]
        console.print(
            f"trust-region score (0-10, floor {tr['thresholds']['floor']:g}) on "
            f"{o['count']} rater-annotated frames: {fmt(o['score'])} +- "
            f"{fmt(o['std'])}, {fmt(o['inside'], pct=True)} inside a trust region"
        )
    else:
        console.print("trust-region score: no rater references (make raters SCALE=...)")


def target_config(cfg: DictConfig) -> DictConfig:
    """``cfg`` ready for :func:`openloop_report` from any job's config: the ``openloop`` and
    ``raters`` nodes of conf/openloop.yaml where it has none (a training job), and for a
    multi-source job (``data=mixture``, no ``data.root``) the target source's dataset."""
    extra: dict[str, Any] = {}
    for name, node in (("openloop", "openloop"), ("raters", "raters")):
        if cfg.get(node) is None:
            extra[node] = OmegaConf.load(CONF_DIR / f"{name}.yaml")[node]
    if not cfg.data.get("root"):
        sources = (cfg.data.get("source") or {}).get("sources") or {}
        target = [s for s in sources.values() if (s or {}).get("role") == "target"]
        if len(target) != 1:
            raise DataError(
                "Open-loop evaluation needs data.root, or a data.source.sources "
                "mapping with exactly one source of role target."
            )
        extra["data"] = {"root": str(target[0]["root"])}
    if not extra:
        return cfg
    cfg = cfg.copy()
    OmegaConf.set_struct(cfg, False)
    out = OmegaConf.merge(cfg, extra)
    assert isinstance(out, DictConfig)
    OmegaConf.set_struct(out, False)
    return out


def openloop_report(
    cfg: DictConfig, module: Any, kind: str, ckpt: str | None, fps: bool = True
) -> dict[str, Any]:
    """Every open-loop metric of ``module`` on the val split of ``cfg.data.root`` (the module
    docstring's ``openloop.json``; ``fps=False`` skips the speed measurement)."""
    started = time.perf_counter()
    oc = cfg.openloop
    spec = asdict(module.spec)
    windows = val_windows(cfg, spec)
    device = _device(str(oc.device))
    batch_size = max(1, int(oc.batch_size))
    arrays = predict(module, windows, batch_size, int(oc.num_workers), device)
    located = [windows.locate(i)[0] for i in range(len(windows))]
    scenarios = [windows.scenarios[e] for e in located]
    ego_length, ego_width = float(oc.ego_length), float(oc.ego_width)
    report: dict[str, Any] = {
        "agent": kind,
        "label": kind if kind != "checkpoint" else Path(ckpt).stem,
        "ckpt": ckpt,
        "dataset": str(cfg.data.root),
        "split": "val",
        "windows": len(windows),
        "episodes": len(set(located)),
        "horizon_s": [round((k + 1) * WAYPOINT_DT, 3) for k in range(module.spec.horizon)],
    }
    report.update(score(arrays, scenarios, located, WAYPOINT_DT, ego_length, ego_width))
    report["trust_region"] = trust_region(cfg, module, windows, spec, batch_size, device)
    report["box_test"] = {
        "ego_length": ego_length,
        "ego_width": ego_width,
        "neighbour": "logged length and heading, width 2 m (not logged)",
        "ego_heading": "along the predicted motion (previous waypoint or the origin)",
        "test": "separating axis on oriented rectangles at each waypoint time; touching "
        "counts; a window collides if any valid step does",
    }
    if fps:
        one = next(iter(torch.utils.data.DataLoader(windows, batch_size=1)))
        full = next(iter(torch.utils.data.DataLoader(windows, batch_size=batch_size)))
        fps_args = {
            "warmup": int(oc.fps.warmup),
            "min_iters": int(oc.fps.min_iters),
            "min_seconds": float(oc.fps.min_seconds),
        }
        model = module.model.to(device).eval()
        report["fps"] = {
            "measures": "windows per second of the model forward (encoder over the current and "
            "K1 history frames, temporal module, planner); no data loading",
            "batch_1": measure_fps(model, _inputs(one, device), 1, device, **fps_args),
            "eval_batch": measure_fps(
                model, _inputs(full, device), torch.get_num_threads(), device, **fps_args
            ),
        }
    report["wall_time_s"] = round(time.perf_counter() - started, 2)
    return report


def run(cfg: DictConfig) -> dict[str, Any]:
    check_config(cfg, "openloop")  # the whole config, before the dataset is opened
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    if cfg.get("torch_threads"):
        torch.set_num_threads(int(cfg.torch_threads))
    kind, ckpt = str(cfg.agent), cfg.get("ckpt")
    if ckpt and kind == "constant_velocity":
        raise DrivelabError(
            "agent=constant_velocity takes no checkpoint: drop ckpt=..., or use "
            "agent=checkpoint to evaluate it."
        )
    cfg = target_config(cfg)
    module = build_module(kind, cfg, ckpt)
    report = openloop_report(cfg, module, kind, ckpt)
    write_json_atomic(run_dir / "openloop.json", report)
    print_report(report)
    log.info("openloop.json written to %s", run_dir)
    return report


main = hydra_entry(run, config_name="openloop")


if __name__ == "__main__":
    main()
