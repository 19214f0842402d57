"""``python -m drivelab_stf.predictor_train``: train one trajectory predictor and score it.

STF-SAC's prediction tables (Luo, Sun & Hong, Appl. Sci. 2024, Sec. 3.1) on our data: the
expert dataset's neighbour log becomes tracks and scenes (:mod:`drivelab.data.tracks`), one
predictor (``predictor=stf|bilstm|transformer|egcn``, conf/predictor/) is trained on the train
episodes of both splits (``tracks.splits``: highway, intersection) and scored on each split's
test episodes. The run dir (Hydra's) gets:

- ``status.json`` (running / failed / succeeded) and, on success, ``result.json``: ADE / FDE
  (m) of the target (node 0) per split on the test scenes, the same over every node with a
  logged future (``*_all``), the constant-velocity extrapolation of the same scenes
  (``variants.constant_velocity``, the report's reference row), the parameter count, FLOPs
  (``torch.utils.flop_counter`` at batch 1 of the test scene with the most vehicles, plus
  the LSTM and CPU-attention kernels it has no formula for) and the median inference time
  (ms, batch 1, one thread, while the sweep's other jobs run: ``measure_scene.npz`` keeps
  the scene so that :mod:`drivelab_stf.predictor_timing` can time it again alone);
- ``checkpoints/predictor.ckpt``: the weights of the best validation epoch in the format of
  :func:`drivelab.training.checkpoint.load_predictor` (``state_dict`` +
  ``hyper_parameters.predictor`` and ``.track``), loadable with ``weights_only=True``;
- ``csv/``: Lightning's CSV log (train/loss, val/ade, val/fde per epoch).

Splits by episode, deterministic: within each scenario the episodes sorted by a hash of their
id, the first ``test_fraction`` to test, the next ``val_fraction`` to val (at least one each
where a scenario has 3 episodes or more), the rest to train. The scenes of a dataset and
settings are cut once and cached as ``.npz`` under ``tracks.cache_dir`` (no pickle). A job
whose ``result.json`` carries its config hash is skipped, so a study is re-runnable.
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import math
import os
import sys
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig
from torch import nn
from torch.utils.data import DataLoader, TensorDataset
from torch.utils.flop_counter import FlopCounterMode, sdpa_flop_count

from drivelab.commands.train import quiet_lightning
from drivelab.compose import build_component
from drivelab.config.cli import hydra_entry
from drivelab.data.manifest import Manifest
from drivelab.data.shards import read_episode
from drivelab.data.tracks import SceneSpec, cut_scenes, episode_tracks
from drivelab.errors import CompositionError, DataError, DivergenceError
from drivelab.runs import git_revision, read_json, run_status, to_plain, write_json_atomic
from drivelab.schema import CONTROL_DT, TRACK_FEATURES

log = logging.getLogger("drivelab_stf.predictor_train")
PARTS = ("train", "val", "test")
CHECKPOINT = "checkpoints/predictor.ckpt"
MEASURE_SCENE = "measure_scene.npz"  # the batch-1 scene FLOPs and time are measured on
#: bump when the scene extraction changes, so old caches are not read
CACHE_VERSION = 1
SCENE_KEYS = ("tracks", "mask", "future", "future_mask")


# --------------------------------------------------------------------------- scenes


def episode_parts(records: list[Any], test_fraction: float, val_fraction: float) -> dict[str, str]:
    """``{episode_id: train|val|test}`` (module docstring: per scenario, hash order)."""
    by_scenario: dict[str, list[Any]] = {}
    for r in records:
        by_scenario.setdefault(r.scenario, []).append(r)
    out = {}
    for rs in by_scenario.values():
        rs = sorted(rs, key=lambda r: hashlib.sha256(f"tracks:{r.episode_id}".encode()).digest())
        n = len(rs)
        n_test, n_val = round(test_fraction * n), round(val_fraction * n)
        if n >= 3:
            n_test, n_val = max(1, n_test), max(1, n_val)
        elif n == 2:
            n_test, n_val = 1, 0
        for i, r in enumerate(rs):
            out[r.episode_id] = "test" if i < n_test else "val" if i < n_test + n_val else "train"
    return out


def _settings(tracks: Mapping[str, Any]) -> dict[str, Any]:
    """The extraction settings of ``cfg.tracks`` that change the scenes (no paths)."""
    keep = ("gate", "steps", "in", "out", "max_nodes", "anchor_every", "targets")
    more = ("include_failed", "test_fraction", "val_fraction", "splits")
    return {k: tracks[k] for k in (*keep, *more)}


def _spec(tracks: Mapping[str, Any], roi: Any) -> Any:
    try:
        return SceneSpec(
            steps=int(tracks["steps"]),
            t_in=int(tracks["in"]),
            t_out=int(tracks["out"]),
            max_nodes=int(tracks["max_nodes"]),
            roi=(float(roi[0]), float(roi[1])),
            anchor_every=int(tracks["anchor_every"]),
            targets=str(tracks["targets"]),
        )
    except ValueError as exc:
        raise CompositionError(f"tracks: {exc}; fix the tracks settings.") from exc


def _concat(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def extract_scenes(root: Path, tracks: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """``{split: {part: scenes}}`` (:data:`drivelab.data.tracks.SCENE_FIELDS` arrays) of the
    dataset at ``root``, cut as ``tracks`` says; errors say what to collect or change."""
    manifest = Manifest.load(root)
    records = manifest.episodes(None, include_failed=bool(tracks["include_failed"]))
    wanted = {s: str(split) for split, node in tracks["splits"].items() for s in node["scenarios"]}
    records = [r for r in records if r.scenario in wanted]
    have = sorted({r.scenario for r in manifest.episodes(None, include_failed=True)})
    for split, node in tracks["splits"].items():
        if not any(wanted[r.scenario] == split for r in records):
            raise DataError(
                f"The dataset at {root} has no episodes of the {split} split's scenarios "
                f"{list(node['scenarios'])} (it has {have}): collect them (`make collect`, "
                f"every scenario of the suite) or change tracks.splits.{split}.scenarios."
            )
    parts = episode_parts(records, float(tracks["test_fraction"]), float(tracks["val_fraction"]))
    found: dict[str, dict[str, list]] = {s: {p: [] for p in PARTS} for s in tracks["splits"]}
    episodes: dict[str, dict[str, int]] = {s: dict.fromkeys(PARTS, 0) for s in tracks["splits"]}
    neighbours_seen, longest = 0, 0
    for r in records:
        split = wanted[r.scenario]
        arrays, _ = read_episode(manifest.shard_path(r), fields=("pose", "ego", "neighbours"))
        nb = arrays["neighbours"]
        neighbours_seen += int((nb[..., 0] > 0.5).sum()) if nb.shape[1] else 0
        longest = max(longest, len(arrays["pose"]))
        tr, ok = episode_tracks(arrays["pose"], arrays["ego"], nb, gate=float(tracks["gate"]))
        scenes = cut_scenes(tr, ok, _spec(tracks, tracks["splits"][split]["roi"]))
        found[split][parts[r.episode_id]].append(scenes)
        episodes[split][parts[r.episode_id]] += 1
    if neighbours_seen == 0:
        raise DataError(
            f"The dataset at {root} logs no neighbouring vehicle in any episode (its "
            f"`neighbours` field is empty), so there are no tracks to predict: collect it "
            f"with neighbours recorded (collect.recorder.neighbours: 8, the default), e.g. "
            f"`make collect` into a new data.root."
        )
    span = (int(tracks["in"]) + int(tracks["out"]) - 1) * int(tracks["steps"]) + 1
    out: dict[str, dict[str, Any]] = {}
    for split in tracks["splits"]:
        out[split] = {}
        for part in PARTS:
            scenes = _concat(found[split][part]) if found[split][part] else None
            if scenes is None or not len(scenes["target"]):
                if part == "val" and not episodes[split]["val"]:
                    continue  # a split without val episodes validates on the others
                raise DataError(
                    f"No {part} scene in the {split} split of {root} ({episodes[split][part]} "
                    f"{part} episodes, the longest episode of the dataset {longest} steps): a "
                    f"scene needs a vehicle tracked for (tracks.in + tracks.out - 1) * "
                    f"tracks.steps + 1 = {span} control steps. Collect longer or more episodes "
                    f"(a split needs 2 episodes per scenario or more for a test part), or "
                    f"lower tracks.in / tracks.out / tracks.steps."
                )
            out[split][part] = {**scenes, "episodes": episodes[split][part]}
    return out


def scene_cache_key(root: Path, tracks: Mapping[str, Any]) -> str:
    """sha256 (16 hex) of the extraction settings and the dataset's episode shards."""
    manifest = Manifest.load(root)
    shards = sorted((r.episode_id, r.sha256) for r in manifest.records.values())
    blob = json.dumps(
        {"version": CACHE_VERSION, "settings": _settings(tracks), "shards": shards},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def load_scenes(root: Path, tracks: Mapping[str, Any], cache_dir: Path | None) -> dict:
    """:func:`extract_scenes`, through the ``.npz`` cache when ``cache_dir`` is given."""
    if cache_dir is None:
        return extract_scenes(root, tracks)
    path = Path(cache_dir) / f"scenes-{scene_cache_key(root, tracks)}.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            out: dict[str, dict[str, Any]] = {}
            for key in z.files:
                split, part, field = key.split("__")
                node = out.setdefault(split, {}).setdefault(part, {})
                node[field] = int(z[key]) if field == "episodes" else z[key]
        log.info("scenes from the cache %s", path)
        return out
    scenes = extract_scenes(root, tracks)
    flat = {
        f"{split}__{part}__{field}": np.asarray(value)
        for split, parts in scenes.items()
        for part, arrays in parts.items()
        for field, value in arrays.items()
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "wb") as fh:
        np.savez(fh, **flat)
    os.replace(tmp, path)  # two jobs cutting the same scenes write the same file
    log.info("scenes cut and cached in %s", path)
    return scenes


def _tensors(scenes: Mapping[str, np.ndarray]) -> tuple[torch.Tensor, ...]:
    return tuple(torch.from_numpy(np.ascontiguousarray(scenes[k])) for k in SCENE_KEYS)


# --------------------------------------------------------------------------- metrics


def displacement_errors(pred: torch.Tensor, future: torch.Tensor, future_mask: torch.Tensor):
    """``(ade, fde, ade_all, n_all)`` sums over a batch: node 0's mean and final displacement
    (m) per scene, and the displacement summed over every logged (node, step) with its count."""
    err = torch.linalg.vector_norm(pred[..., :2] - future[..., :2], dim=-1)  # [B,V,T]
    target = err[:, 0]
    m = future_mask.to(err.dtype)
    return target.mean(-1).sum(), target[:, -1].sum(), (err * m).sum(), m.sum()


def constant_velocity(tracks: torch.Tensor, out_steps: int, steps: int) -> torch.Tensor:
    """Every node's last input position moved at its last velocity (the reference row)."""
    k = torch.arange(1, out_steps + 1, dtype=tracks.dtype, device=tracks.device)
    dt = steps * CONTROL_DT * k
    last = tracks[:, :, -1:, :]
    pos = last[..., :2] + last[..., 2:] * dt[:, None]
    return torch.cat([pos, last[..., 2:].expand_as(pos)], dim=-1)


@torch.no_grad()
def score(predict: Any, scenes: Mapping[str, np.ndarray], batch: int = 2048) -> dict[str, Any]:
    """ADE / FDE (m) of node 0 and ADE over all logged nodes (``ade_all``) on ``scenes``."""
    tracks, mask, future, future_mask = _tensors(scenes)
    sums = torch.zeros(4, dtype=torch.float64)
    for i in range(0, len(tracks), batch):
        pred = predict(tracks[i : i + batch], mask[i : i + batch])
        errs = displacement_errors(pred, future[i : i + batch], future_mask[i : i + batch])
        sums += torch.stack([e.double() for e in errs])
    n = len(tracks)
    return {
        "ade": float(sums[0] / n),
        "fde": float(sums[1] / n),
        "ade_all": float(sums[2] / sums[3]),
        "scenes": n,
        "nodes_per_scene": float(mask.sum(1).double().mean()),
    }


def _rnn_layer_flops(input_shape: Any, w_ih: Any, w_hh: Any, *args: Any, **kwargs: Any) -> int:
    """FLOPs of one ``aten.mkldnn_rnn_layer`` (nn.LSTM on CPU, one layer and direction),
    which ``FlopCounterMode`` has no formula for: its gate matmuls, ``2 T B 4H (I + H)``,
    counted as the counter counts ``addmm`` (what ``nn.LSTMCell`` runs)."""
    steps_times_batch = int(input_shape[0]) * int(input_shape[1])
    return 2 * steps_times_batch * (int(w_ih[0]) * int(w_ih[1]) + int(w_hh[0]) * int(w_hh[1]))


def _cpu_attention_flops(query: Any, key: Any, value: Any, *args: Any, **kwargs: Any) -> int:
    """FLOPs of ``aten._scaled_dot_product_flash_attention_for_cpu`` (the CPU attention
    kernel, absent from the counter's table): torch's own formula for the other attention
    kernels (``Q K^T`` and ``softmax V``)."""
    return int(sdpa_flop_count(query, key, value))


def count_flops(predictor: torch.nn.Module, tracks: torch.Tensor, mask: torch.Tensor) -> int:
    """FLOPs of one forward (``torch.utils.flop_counter.FlopCounterMode``: 2 per
    multiply-add of matmuls and convolutions; the LSTM layers by :func:`_rnn_layer_flops`,
    CPU attention by :func:`_cpu_attention_flops`).

    Counted in training mode without gradients: in eval mode PyTorch runs the Transformer
    encoder layers as one fused kernel (``_transformer_encoder_layer_fwd``) that the counter
    has no formula for, while the training path does the same arithmetic in counted matmuls
    (the predictors have no dropout at our scales, and a dropout changes no FLOP count)."""
    mapping = {
        torch.ops.aten.mkldnn_rnn_layer: _rnn_layer_flops,
        torch.ops.aten._scaled_dot_product_flash_attention_for_cpu: _cpu_attention_flops,
    }
    was_training = predictor.training
    predictor.train()
    try:
        with torch.no_grad(), FlopCounterMode(display=False, custom_mapping=mapping) as counter:
            predictor(tracks, mask)
    finally:
        predictor.train(was_training)
    return int(counter.get_total_flops())


def inference_ms(
    predictor: torch.nn.Module, tracks: torch.Tensor, mask: torch.Tensor, warmup: int, runs: int
) -> float:
    """Median wall time (ms) of one forward at this batch, on one torch thread."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.inference_mode():
            for _ in range(warmup):
                predictor(tracks, mask)
            times = []
            for _ in range(runs):
                start = time.perf_counter()
                predictor(tracks, mask)
                times.append(time.perf_counter() - start)
    finally:
        torch.set_num_threads(threads)
    return 1000.0 * float(np.median(times))


# --------------------------------------------------------------------------- training


def lightning_module(predictor: torch.nn.Module, fit: Mapping[str, Any], total_steps: int):
    """The LightningModule that trains ``predictor`` (built here so that importing this
    module does not import Lightning)."""
    # local (import cost): Lightning takes seconds; `--help` and predictor_timing (it imports
    # this module) do not pay for it
    import lightning as L

    class PredictorModule(L.LightningModule):
        """``loss`` (Huber with a 1 m knee by default: the ADE is a distance, and a squared
        error lets the few lane changes and turns outweigh every other scene) on positions
        (m) plus ``velocity_weight`` x the same on velocities (m/s), per coordinate, over the
        nodes ``loss_nodes`` names (``all``: every logged future sample of every node, so
        the forecasts the RL state reads for the neighbours are trained too; ``target``: node
        0); Adam with the predictor's ``gcn`` parameters at ``gcn_lr``; validation ADE/FDE
        of node 0, the best epoch's weights kept (:attr:`best_state`)."""

        def __init__(self) -> None:
            super().__init__()
            self.predictor = predictor
            self.best_state: dict[str, torch.Tensor] | None = None
            self.best: dict[str, float] = {"val/ade": math.inf}
            self._val: list[torch.Tensor] = []

        def _loss(self, batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
            tracks, mask, future, future_mask = batch
            pred = self.predictor(tracks, mask)
            weight = future_mask.to(pred.dtype)
            if fit["loss_nodes"] == "target":
                node = torch.arange(weight.shape[1], device=weight.device)
                weight = weight * (node == 0)[None, :, None]
            if fit["loss"] == "huber":  # smooth L1, quadratic below 1 m (1 m/s)
                sq = nn.functional.huber_loss(pred, future, reduction="none", delta=1.0)
            else:
                sq = (pred - future) ** 2
            per = sq[..., :2].mean(-1) + float(fit["velocity_weight"]) * sq[..., 2:].mean(-1)
            return (per * weight).sum() / weight.sum().clamp_min(1.0)

        def training_step(self, batch: Any, batch_idx: int) -> torch.Tensor:
            loss = self._loss(batch)
            if not torch.isfinite(loss):
                raise DivergenceError(
                    f"The predictor's loss is {loss.item()} at step {self.global_step}: lower "
                    f"fit.lr / fit.gcn_lr or keep fit.gradient_clip_val."
                )
            self.log("train/loss", loss, prog_bar=True)
            return loss

        def validation_step(self, batch: Any, batch_idx: int) -> None:
            tracks, mask, future, future_mask = batch
            pred = self.predictor(tracks, mask)
            ade, fde, _, _ = displacement_errors(pred, future, future_mask)
            self._val.append(torch.stack([ade, fde, ade.new_tensor(float(len(tracks)))]))

        def on_validation_epoch_end(self) -> None:
            if not self._val:
                return
            ade, fde, n = torch.stack(self._val).sum(0)
            self._val.clear()
            metrics = {"val/ade": float(ade / n), "val/fde": float(fde / n)}
            self.log_dict(metrics, prog_bar=True)
            if metrics["val/ade"] < self.best["val/ade"]:
                self.best = {**metrics, "epoch": int(self.current_epoch)}
                self.best_state = copy.deepcopy(self.predictor.state_dict())

        def configure_optimizers(self) -> Any:
            groups = self.predictor.param_groups()
            params = [{"params": groups["model"], "lr": float(fit["lr"])}]
            if groups["gcn"]:
                params.append({"params": groups["gcn"], "lr": float(fit["gcn_lr"])})
            opt = torch.optim.Adam(params)
            if fit["schedule"] == "constant":
                return opt
            sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, total_steps))
            return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    return PredictorModule()


def _check_fit(fit: Mapping[str, Any]) -> None:
    problems = []
    if int(fit["batch_size"]) < 1 or int(fit["max_epochs"]) < 1:
        problems.append("fit.batch_size and fit.max_epochs must be >= 1")
    if fit["schedule"] not in ("cosine", "constant"):
        problems.append(f"fit.schedule={fit['schedule']!r} must be cosine or constant")
    if fit["loss"] not in ("mse", "huber"):
        problems.append(f"fit.loss={fit['loss']!r} must be mse or huber")
    if fit["loss_nodes"] not in ("all", "target"):
        problems.append(f"fit.loss_nodes={fit['loss_nodes']!r} must be all or target")
    cap = fit["max_train_scenes_per_split"]
    if cap is not None and int(cap) < 1:
        problems.append("fit.max_train_scenes_per_split must be null or >= 1")
    if problems:
        raise CompositionError("; ".join(problems) + ".")


def train_predictor(
    predictor: torch.nn.Module,
    scenes: Mapping[str, Mapping[str, Mapping[str, Any]]],
    fit: Mapping[str, Any],
    seed: int,
    run_dir: Path,
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Train on the train scenes of every split (at most ``max_train_scenes_per_split`` of
    each, a fixed random subset: the intersection split is much the smaller, so capping the
    highway keeps both in the batches), validate on their val scenes; returns the best
    validation epoch's state dict and a summary (scenes, epochs, best val metrics)."""
    # local (import cost): Lightning, as in lightning_module
    import lightning as L
    from lightning.pytorch.callbacks import RichProgressBar
    from lightning.pytorch.loggers import CSVLogger

    cap = fit["max_train_scenes_per_split"]
    parts = []
    for p in scenes.values():
        part = {k: p["train"][k] for k in SCENE_KEYS}
        n = len(part["mask"])
        if cap is not None and n > int(cap):  # one subset for every seed
            keep = np.sort(np.random.default_rng(0).permutation(n)[: int(cap)])
            part = {k: v[keep] for k, v in part.items()}
        parts.append(part)
    train = _concat(parts)
    vals = [{k: p["val"][k] for k in SCENE_KEYS} for p in scenes.values() if "val" in p]
    gen = torch.Generator().manual_seed(int(seed))
    batch = int(fit["batch_size"])
    loader = DataLoader(TensorDataset(*_tensors(train)), batch, shuffle=True, generator=gen)
    val_loader = (
        DataLoader(TensorDataset(*_tensors(_concat(vals))), 1024, shuffle=False) if vals else None
    )
    total = len(loader) * int(fit["max_epochs"])
    module = lightning_module(predictor, fit, total)
    trainer = L.Trainer(
        accelerator="cpu",
        devices=1,
        max_epochs=int(fit["max_epochs"]),
        gradient_clip_val=fit["gradient_clip_val"],
        logger=CSVLogger(str(run_dir), name="csv", version=""),
        callbacks=[RichProgressBar()],
        enable_checkpointing=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        log_every_n_steps=max(1, min(50, len(loader))),
        limit_val_batches=1.0 if val_loader is not None else 0,
        deterministic="warn",
    )
    trainer.fit(module, loader, val_loader)
    state = module.best_state or copy.deepcopy(predictor.state_dict())
    summary = {
        "train_scenes": len(train["mask"]),
        "val_scenes": sum(len(v["mask"]) for v in vals),
        "steps": int(trainer.global_step),
        "epochs": int(trainer.current_epoch),
        "best": module.best if module.best_state is not None else None,
    }
    return state, summary


# --------------------------------------------------------------------------- the job


def track_settings(tracks: Mapping[str, Any]) -> dict[str, Any]:
    """``hyper_parameters.track`` of the checkpoint: what its inputs must be."""
    return {
        "steps": int(tracks["steps"]),
        "in": int(tracks["in"]),
        "out": int(tracks["out"]),
        "features": list(TRACK_FEATURES),
        "max_nodes": int(tracks["max_nodes"]),
        "gate": float(tracks["gate"]),
        "roi": {s: [float(v) for v in n["roi"]] for s, n in tracks["splits"].items()},
    }


def save_predictor(path: Path, predictor: torch.nn.Module, node: dict, track: dict) -> None:
    """The checkpoint :func:`drivelab.training.checkpoint.load_predictor` reads (atomic write)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "state_dict": {k: v.detach().clone() for k, v in predictor.state_dict().items()},
        "hyper_parameters": {"predictor": dict(node), "track": dict(track)},
    }
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    os.close(fd)
    torch.save(payload, tmp)
    os.replace(tmp, path)


def job_hash(cfg: DictConfig) -> str:
    """sha256 (12 hex) of what a result depends on: predictor, tracks, fit, measure, seed."""
    keep = {k: to_plain(cfg[k]) for k in ("predictor", "tracks", "fit", "measure")}
    keep["tracks"].pop("cache_dir", None)
    keep["seed"] = int(cfg.seed)
    return hashlib.sha256(json.dumps(keep, sort_keys=True, default=str).encode()).hexdigest()[:12]


def fit_and_score(cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    """Scenes, training, checkpoint, test scores and measurements of one job."""
    # local (import cost): Lightning, as in lightning_module
    import lightning as L

    from drivelab.training.checkpoint import load_predictor

    started = time.perf_counter()
    quiet_lightning()
    if cfg.get("torch_threads"):
        torch.set_num_threads(int(cfg.torch_threads))
    tracks, fit = to_plain(cfg.tracks), to_plain(cfg.fit)
    node = to_plain(cfg.predictor)
    _check_fit(fit)
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    predictor = build_component("predictor", dict(node))
    have = (predictor.in_steps, predictor.out_steps, node.get("sample_steps", tracks["steps"]))
    if have != (int(tracks["in"]), int(tracks["out"]), int(tracks["steps"])):
        raise CompositionError(
            f"predictor {node['name']} takes {have[0]} in / {have[1]} out samples "
            f"{have[2]} control steps apart, but tracks.in={tracks['in']}, tracks.out="
            f"{tracks['out']}, tracks.steps={tracks['steps']}: leave predictor.in_steps / "
            f"out_steps / sample_steps at their ${{tracks.in}} / ${{tracks.out}} / "
            f"${{tracks.steps}} defaults."
        )
    cache = Path(tracks["cache_dir"]) if tracks.get("cache_dir") else None
    scenes = load_scenes(Path(tracks["root"]), tracks, cache)
    extracted = time.perf_counter()
    state, summary = train_predictor(predictor, scenes, fit, int(cfg.seed), run_dir)
    trained = time.perf_counter()
    predictor.load_state_dict(state)
    ckpt = run_dir / CHECKPOINT
    save_predictor(ckpt, predictor, node, track_settings(tracks))
    model = load_predictor(ckpt)  # score what the checkpoint holds, as its users load it
    steps, out_steps = int(tracks["steps"]), int(tracks["out"])
    test, cv, val = {}, {}, {}
    for split, parts in scenes.items():
        test[split] = {**score(model, parts["test"]), "episodes": int(parts["test"]["episodes"])}
        cv[split] = score(lambda t, m: constant_velocity(t, out_steps, steps), parts["test"])
        if "val" in parts:
            val[split] = score(model, parts["val"])
    # Table 2: one test scene with the most vehicles, batch 1
    pool = [p["test"] for p in scenes.values()]
    best = max(range(len(pool)), key=lambda i: int(pool[i]["mask"].sum(1).max()))
    i = int(np.argmax(pool[best]["mask"].sum(1)))
    one = _tensors({k: pool[best][k][i : i + 1] for k in SCENE_KEYS})
    # the scene, for timing the checkpoint again alone (drivelab_stf.predictor_timing)
    np.savez(run_dir / MEASURE_SCENE, tracks=one[0].numpy(), mask=one[1].numpy())
    flops = count_flops(model, one[0], one[1])
    ms = inference_ms(model, one[0], one[1], int(cfg.measure.warmup), int(cfg.measure.runs))
    return {
        "params": int(sum(p.numel() for p in model.parameters())),
        "flops": flops,
        "inference_ms": round(ms, 4),
        "measure_nodes": int(one[1].sum()),
        "test": test,
        "val": val,
        # the reference row of the report (a result.json variant: drivelab.commands.report's rows
        # with `variant: constant_velocity` read it in place of the job's own scores)
        "variants": {"constant_velocity": {"test": cv}},
        "train": summary,
        "checkpoint": str(ckpt),
        "scenes_s": round(extracted - started, 2),
        "train_wall_time_s": round(trained - extracted, 2),
        "wall_time_s": round(time.perf_counter() - started, 2),
    }


def run(cfg: DictConfig) -> dict[str, Any] | None:
    """The Hydra task: skip a finished job, else train and write status.json / result.json."""
    # local (import cost): the pipeline command imports the evaluate command (Lightning)
    from drivelab.commands.pipeline import study_coordinates

    run_dir = Path(HydraConfig.get().runtime.output_dir)
    chash = job_hash(cfg)
    done = read_json(run_dir / "result.json")
    if done and done.get("config_hash") == chash and (run_dir / CHECKPOINT).is_file():
        log.info("%s: finished already (config %s); skipped", run_dir, chash)
        return done
    with run_status(run_dir, chash) as status:
        status.running()
        scores = fit_and_score(cfg, run_dir)
        swept = study_coordinates(cfg)
        name = str(cfg.predictor.name)
        result = {
            "experiment": f"stf_predictor/{name}",
            "overrides": {"predictor": name, "seed": str(cfg.seed), **swept["overrides"]},
            "predictor": to_plain(cfg.predictor),
            "seed": int(cfg.seed),
            "scale": str(cfg.get("scale_name", "")),
            **scores,
            "config_hash": chash,
            "git_rev": git_revision(),
        }
        write_json_atomic(run_dir / "result.json", result)
    for split, s in scores["test"].items():
        cv = scores["variants"]["constant_velocity"]["test"][split]
        log.info(
            "%s %s: ADE %.3f m, FDE %.3f m on %d test scenes (constant velocity %.3f / %.3f)",
            name,
            split,
            s["ade"],
            s["fde"],
            s["scenes"],
            cv["ade"],
            cv["fde"],
        )
    log.info(
        "%s: %d parameters, %.2f MFLOPs, %.2f ms at batch 1; result.json in %s",
        name,
        scores["params"],
        scores["flops"] / 1e6,
        scores["inference_ms"],
        run_dir,
    )
    return result


def main() -> None:
    """The CLI. Its primary config lives in this plugin's config folder, which drivelab adds
    to Hydra's search path as an override; Hydra looks the primary config up before it reads
    that override, so the folder is also passed as ``--config-dir`` (unless the command line
    names one itself, as a sweep does: ``--config-dir sweeps --config-name stf_predictor``)."""
    argv = sys.argv[1:]
    if not any(a in ("--config-dir", "-cd") or a.startswith("--config-dir=") for a in argv):
        sys.argv[1:] = ["--config-dir", str(Path(__file__).parent / "conf"), *argv]
    hydra_entry(run, config_name="predictor_train")()


if __name__ == "__main__":
    # through the importable module, so that a multirun's launcher (joblib) pickles the task
    # by reference instead of by value from __main__
    from drivelab_stf import predictor_train

    predictor_train.main()
