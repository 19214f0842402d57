"""``python -m drivelab_byol.probe --ckpt RUN/checkpoints/last.ckpt [--data DIR] [--out FILE]``
(or ``--runs SWEEP_DIR``: every finished job of a sweep):
a linear probe on the frozen BYOL-Drive state (the issue's representation check).

What it measures: how much of the leader's distance and relative speed a *linear* read-out
of the state μ_t holds, for one trained row. Rows trained with and without L_pred (BYOL)
side by side show whether the prediction objective adds information beyond BEV supervision.

- **Features:** the state s_t of every real frame of the train and val chunks (eval mode:
  s_t = μ_t, ``outputs["temporal"]["mean"]``, ``[C_s, H, W]`` flattened), from
  ``model.forward_recurrent`` under ``torch.no_grad``. A frame that two chunks share (a
  chunk's warm-up prefix) counts once, by (episode, step).
- **Leader:** the nearest present vehicle of the logged neighbours ahead in the ego's lane
  corridor: in the ego frame (:func:`drivelab.sim.base.world_to_ego`), ``x > 0`` and
  ``|y| < 1.8 m`` (``--half-width``; highway-env lanes are 4 m wide, so a vehicle centred in
  the next lane is 4 m off), and ``x <= cap``. The corridor is straight in the ego frame, so
  on a curve a leader far ahead can fall out of it; the scenarios' curves are gentle at the
  state's 32 m.
- **Targets per frame:** ``leader_distance``: the leader's x (centre to centre, m), the cap
  when there is none; ``leader_rel_speed``: the leader's ego-frame forward speed minus the
  ego's own (the raw logged ``ego[..., 0]``, m/s; negative = closing in), 0 when there is
  none. ``cap`` (``--cap``, default: the encoder's ``ahead``, the state's range): a leader
  the state cannot see counts as none.
- **Read-out:** ridge regression in closed form on standardised features (train mean and
  std), ``lambda`` (``--ridge``, default 1.0), fitted on train frames; R² and RMSE on the
  val frames, for all frames and for the frames with a leader (each subset fitted on its
  own train frames). R² is against the val mean: predicting the train mean ("no state")
  gives R² ≈ 0, so R² itself is the gain over no state.

JSON (``--out``, default ``RUN/probe.json``): ``ckpt``, ``dataset``, ``losses``, ``ridge``,
``half_width_m``, ``cap_m``, ``features``, ``frames`` and ``leader_frames`` per split, and
``targets.<name>.<all|with_leader>`` = ``{r2, rmse, val_std, train_frames, val_frames}``
(``r2`` null where the val target is constant).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn
from torch.utils.data import DataLoader

from drivelab.data.chunks import collate_chunks
from drivelab.data.episodes import EpisodeSource
from drivelab.errors import DataError, DrivelabError
from drivelab.sim.base import world_to_ego

#: half the width of the ego's lane corridor (m): highway-env lanes are 4 m wide
HALF_WIDTH = 1.8
TARGETS = ("leader_distance", "leader_rel_speed")


# ---------------------------------------------------------------------------- targets


def leader_targets(
    neighbours: np.ndarray,
    pose: np.ndarray,
    speed: np.ndarray,
    half_width: float = HALF_WIDTH,
    cap: float = 32.0,
) -> dict[str, np.ndarray]:
    """The leader of each frame (module docstring).

    ``neighbours [N,M,7]``: present, x, y, vx, vy, heading, length (world frame);
    ``pose [N,3]``: ego world x, y, heading; ``speed [N]``: the ego's forward speed (m/s).
    Returns ``leader_distance``, ``leader_rel_speed`` and ``has_leader`` (``[N]`` each).
    """
    nb = np.asarray(neighbours, dtype=np.float64)
    pose = np.asarray(pose, dtype=np.float64)
    heading = pose[:, 2][:, None]  # [N,1]: broadcast over the M neighbours
    local = world_to_ego(nb[..., 1:3], pose[:, None, :2], heading)  # [N,M,2]
    forward = world_to_ego(nb[..., 3:5], np.zeros(2), heading)[..., 0]  # [N,M] m/s
    x, y = local[..., 0], local[..., 1]
    ahead = (nb[..., 0] > 0.5) & (x > 0) & (np.abs(y) < float(half_width)) & (x <= float(cap))
    dist = np.where(ahead, x, np.inf)
    row = dist.argmin(axis=1)
    has = ahead.any(axis=1)
    n = np.arange(len(nb))
    distance = np.where(has, x[n, row] if nb.shape[1] else 0.0, float(cap))
    rel = np.where(has, (forward[n, row] if nb.shape[1] else 0.0) - speed, 0.0)
    return {
        "leader_distance": distance.astype(np.float64),
        "leader_rel_speed": rel.astype(np.float64),
        "has_leader": has,
    }


# ---------------------------------------------------------------------------- read-out


def ridge_fit(x: np.ndarray, y: np.ndarray, lam: float = 1.0) -> dict[str, np.ndarray]:
    """Closed-form ridge on standardised features: w = (ZᵀZ + λI)⁻¹ Zᵀ(y − ȳ),
    Z = (x − mean) / std with the train statistics (a constant feature: std 1)."""
    if lam < 0:
        raise ValueError(f"ridge lambda must be >= 0, got {lam}")
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    mean, std = x.mean(0), x.std(0)
    std = np.where(std > 1e-12, std, 1.0)
    z = (x - mean) / std
    y0 = y.mean()
    d = z.shape[1]
    if d <= len(z):  # primal: a d x d system
        w = np.linalg.solve(z.T @ z + lam * np.eye(d), z.T @ (y - y0))
    else:  # dual: the same w through an n x n system (more features than frames)
        w = z.T @ np.linalg.solve(z @ z.T + lam * np.eye(len(z)), y - y0)
    return {"mean": mean, "std": std, "w": w, "bias": np.float64(y0)}


def ridge_predict(fit: Mapping[str, np.ndarray], x: np.ndarray) -> np.ndarray:
    z = (np.asarray(x, dtype=np.float64) - fit["mean"]) / fit["std"]
    return z @ fit["w"] + fit["bias"]


def regression_scores(y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, float | None]:
    """R² (against the mean of ``y_true``; None if it is constant) and RMSE."""
    y_true = np.asarray(y_true, dtype=np.float64)
    res = float(((y_true - y_pred) ** 2).sum())
    tot = float(((y_true - y_true.mean()) ** 2).sum())
    return {
        "r2": None if tot <= 1e-12 else 1.0 - res / tot,
        "rmse": float(np.sqrt(res / max(len(y_true), 1))),
        "val_std": float(y_true.std()),
    }


def probe_scores(
    train: Mapping[str, np.ndarray], val: Mapping[str, np.ndarray], lam: float
) -> dict[str, Any]:
    """Per target, ridge on train -> R² / RMSE on val, for all frames and for the frames
    with a leader. ``train`` / ``val``: ``features [N,d]``, the targets, ``has_leader``."""
    out: dict[str, Any] = {}
    for name in TARGETS:
        out[name] = {}
        for subset in ("all", "with_leader"):
            tr = np.ones(len(train[name]), bool) if subset == "all" else train["has_leader"]
            va = np.ones(len(val[name]), bool) if subset == "all" else val["has_leader"]
            row: dict[str, Any] = {"train_frames": int(tr.sum()), "val_frames": int(va.sum())}
            if tr.sum() >= 2 and va.sum() >= 1:
                fit = ridge_fit(train["features"][tr], train[name][tr], lam)
                row.update(
                    regression_scores(val[name][va], ridge_predict(fit, val["features"][va]))
                )
            else:
                row.update({"r2": None, "rmse": None, "val_std": None})
            out[name][subset] = row
    return out


# ---------------------------------------------------------------------------- the run


def run_data_config(ckpt: str | os.PathLike) -> dict[str, Any] | None:
    """The training run's ``data`` node (resolved), from ``RUN/.hydra/config.yaml`` next to
    ``RUN/checkpoints/*.ckpt``; None if the run dir has none. ``paths.root_dir`` is taken
    as Hydra resolved it: ``DRIVELAB_ROOT``, else the run's working directory
    (``.hydra/hydra.yaml``), else the current one."""
    run = Path(ckpt).resolve().parent.parent
    path = run / ".hydra" / "config.yaml"
    if not path.is_file():
        return None
    cfg = OmegaConf.load(path)
    root = os.environ.get("DRIVELAB_ROOT")
    hydra_yaml = run / ".hydra" / "hydra.yaml"
    if root is None and hydra_yaml.is_file():
        root = OmegaConf.select(OmegaConf.load(hydra_yaml), "hydra.runtime.cwd")
    if "paths" in cfg:
        cfg.paths.root_dir = str(root or os.getcwd())
    if OmegaConf.select(cfg, "data") is None:
        return None
    source = OmegaConf.select(cfg, "data.source")
    return {
        "root": OmegaConf.select(cfg, "data.root"),
        "source": OmegaConf.to_container(source, resolve=True) if source is not None else {},
    }


def load_module(ckpt: str | os.PathLike) -> Any:
    """The checkpoint's ImitationModule (eval mode); a DataError unless it is BYOL-Drive's."""
    # local (import cost): Lightning takes seconds; `--help` (of this probe and of
    # drivelab_byol.figures, which imports it) does not pay for it
    from drivelab.training.checkpoint import load_model

    module = load_model(ckpt)
    if not getattr(module.model.temporal, "recurrent", False):
        raise DataError(
            f"{ckpt} is not a BYOL-Drive checkpoint (its temporal module "
            f"'{module.model.temporal.plugin_name}' keeps no recurrent state): probe a run "
            f"of experiment=byol_table4/<row>."
        )
    return module


def open_source(
    module: Any, ckpt: str | os.PathLike, data: str | os.PathLike | None, bev: bool = False
) -> Any:
    """An EpisodeSource with the neighbour log (and the BEV) over ``data``, or the run's own
    dataset, with the run's source settings (failed episodes, caps) and the model's spec."""
    saved = run_data_config(ckpt) or {}
    root = data or saved.get("root")
    if not root:
        raise DataError(
            f"The run of {ckpt} has no .hydra/config.yaml to read its dataset from: pass the "
            f"dataset with --data DIR (the front-camera dataset it was trained on)."
        )
    src = saved.get("source") or {}
    keep = ("include_failed", "max_episodes", "train_windows", "val_windows", "full_horizon")
    kwargs = {k: src[k] for k in keep if k in src}
    spec = {**vars(module.spec)}
    return EpisodeSource(root, spec, bev=bev, neighbours=True, verify="size", **kwargs)


class _Frames(torch.utils.data.Dataset):
    """A split's chunks with each frame's raw ego speed (the model's ego vector may hide it,
    ``data.spec.ego_inputs``)."""

    def __init__(self, chunks: Any, indices: Sequence[int]):
        self.chunks, self.indices = chunks, list(indices)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> dict[str, Any]:
        index = self.indices[i]
        item = self.chunks[index]
        small = self.chunks.windows._episode(item["episode"])[1]
        item["speed"] = small["ego"][item["step"], 0].astype(np.float64)
        return item


def _collate(items: list[dict[str, Any]]) -> dict[str, Any]:
    batch = collate_chunks(items)
    big = batch["chunk"]["mask"].shape[1]
    speed = np.zeros((len(items), big))
    for i, it in enumerate(items):
        speed[i, : len(it["speed"])] = it["speed"]
    batch["speed"] = speed
    return batch


def chunk_indices(n: int, max_chunks: int | None) -> list[int]:
    """All ``n`` chunks, or ``max_chunks`` of them evenly spaced (every episode's share)."""
    if max_chunks is None or max_chunks >= n:
        return list(range(n))
    return sorted(set(np.linspace(0, n - 1, max(int(max_chunks), 1)).round().astype(int).tolist()))


def split_frames(
    module: Any,
    source: Any,
    split: str,
    length: int = 16,
    max_chunks: int | None = None,
    batch_chunks: int = 4,
    cap: float = 32.0,
    half_width: float = HALF_WIDTH,
    progress: Any = None,
) -> dict[str, np.ndarray]:
    """Features and targets of every distinct real frame of ``split`` (module docstring)."""
    chunks = source.chunks(split, length=length)
    loader = DataLoader(
        _Frames(chunks, chunk_indices(len(chunks), max_chunks)),
        batch_size=batch_chunks,
        collate_fn=_collate,
    )
    task = progress.add_task(f"probe {split}", total=len(loader)) if progress else None
    model = module.model.eval()
    seen: set[tuple[int, int]] = set()
    feats, nbs, poses, speeds = [], [], [], []
    with torch.no_grad():
        for batch in loader:
            out = model.forward_recurrent(batch)
            mean = out["temporal"]["mean"].flatten(2)  # [C,L,C_s*H*W]
            ch = batch["chunk"]
            for c, j in torch.nonzero(ch["mask"]).tolist():
                key = (int(ch["episode"][c]), int(ch["step"][c, j]))
                if key in seen:
                    continue
                seen.add(key)
                feats.append(mean[c, j].numpy())
                nbs.append(ch["neighbours"][c, j].numpy())
                poses.append(ch["pose"][c, j].numpy())
                speeds.append(batch["speed"][c, j])
            if progress:
                progress.advance(task)
    if not feats:
        raise DataError(f"The {split} split gave no frames to probe.")
    targets = leader_targets(np.stack(nbs), np.stack(poses), np.array(speeds), half_width, cap)
    return {"features": np.stack(feats).astype(np.float64), **targets}


def probe(
    ckpt: str | os.PathLike,
    data: str | os.PathLike | None = None,
    lam: float = 1.0,
    max_chunks: int | None = None,
    length: int = 16,
    cap: float | None = None,
    half_width: float = HALF_WIDTH,
    show_progress: bool = True,
) -> dict[str, Any]:
    """The probe of one checkpoint (module docstring) as the JSON's dict."""
    module = load_module(ckpt)
    source = open_source(module, ckpt, data)
    if cap is None:  # the state's range: the encoder's `ahead`
        cap = float((module.hparams["model"].get("encoder") or {}).get("ahead", 32.0))
    columns = ("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn())
    with Progress(*columns, TimeElapsedColumn(), disable=not show_progress) as bar:
        frames = {
            split: split_frames(
                module,
                source,
                split,
                length,
                max_chunks,
                cap=cap,
                half_width=half_width,
                progress=bar,
            )
            for split in ("train", "val")
        }
    return {
        "ckpt": str(ckpt),
        "dataset": str(source.root),
        "losses": list(module.losses.names),
        "ridge": float(lam),
        "half_width_m": float(half_width),
        "cap_m": cap,
        "features": int(frames["train"]["features"].shape[1]),
        "frames": {s: int(len(f["features"])) for s, f in frames.items()},
        "leader_frames": {s: int(f["has_leader"].sum()) for s, f in frames.items()},
        "targets": probe_scores(frames["train"], frames["val"], lam),
    }


def main(argv: Iterable[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m drivelab_byol.probe",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--ckpt", type=Path, help="RUN/checkpoints/last.ckpt")
    where.add_argument(
        "--runs",
        type=Path,
        help="a sweep folder: probe every finished job (RUN/result.json) into RUN/probe.json, "
        "skipping jobs whose probe.json is newer than their checkpoint",
    )
    parser.add_argument("--data", type=Path, default=None, help="dataset root (default: the run's)")
    parser.add_argument("--out", type=Path, default=None, help="JSON (default: RUN/probe.json)")
    parser.add_argument("--max-chunks", type=int, default=None, help="chunks per split at most")
    parser.add_argument("--ridge", type=float, default=1.0, help="ridge lambda")
    parser.add_argument("--chunk-length", type=int, default=16, help="windows per chunk")
    parser.add_argument(
        "--cap", type=float, default=None, help="leader range (m; default: the state's)"
    )
    parser.add_argument(
        "--half-width", type=float, default=HALF_WIDTH, help="lane corridor half width (m)"
    )
    args = parser.parse_args(None if argv is None else list(argv))
    if args.ridge < 0 or (args.max_chunks is not None and args.max_chunks < 1):
        print("\ndrivelab: --ridge must be >= 0 and --max-chunks >= 1.\n", file=sys.stderr)
        return 2
    if args.runs is not None:
        return _probe_runs(args)
    try:
        result = _probe_with(args, args.ckpt)
    except DrivelabError as exc:
        print(f"\ndrivelab: {type(exc).__name__}: {exc}\n", file=sys.stderr)
        return 2
    out = args.out or args.ckpt.resolve().parent.parent / "probe.json"
    _write(out, result)
    for name, rows in result["targets"].items():
        for subset, r in rows.items():
            r2 = "n/a" if r["r2"] is None else f"{r['r2']:.3f}"
            rmse = "n/a" if r["rmse"] is None else f"{r['rmse']:.3f}"
            print(f"{name:18s} {subset:12s} R2 {r2:>7s}  RMSE {rmse:>7s}  {r['val_frames']} val")
    print(f"written {out}")
    return 0


def _probe_with(args: argparse.Namespace, ckpt: Path) -> dict[str, Any]:
    """:func:`probe` of ``ckpt`` with the command line's settings."""
    return probe(
        ckpt, args.data, args.ridge, args.max_chunks, args.chunk_length, args.cap, args.half_width
    )


def _write(out: Path, result: dict[str, Any]) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(out)  # atomic: a killed probe leaves no half-written probe.json


def _probe_runs(args: argparse.Namespace) -> int:
    """``--runs DIR``: every finished job below DIR (a ``result.json`` beside
    ``checkpoints/last.ckpt``) gets its ``probe.json``; up-to-date ones are kept. A job that
    fails is reported and the others go on; the exit status is 2 if any failed."""
    jobs = sorted(p.parent for p in Path(args.runs).rglob("result.json"))
    if not jobs:
        print(f"\ndrivelab: no finished job (result.json) under {args.runs}\n", file=sys.stderr)
        return 2
    failed = []
    for job in jobs:
        ckpt = job / "checkpoints" / "last.ckpt"
        out = job / "probe.json"
        if not ckpt.is_file():
            continue
        if out.is_file() and out.stat().st_mtime >= ckpt.stat().st_mtime:
            print(f"{job}: probe.json is up to date")
            continue
        try:
            _write(out, _probe_with(args, ckpt))
            print(f"written {out}")
        except DrivelabError as exc:
            failed.append(job)
            print(f"\ndrivelab: {job}: {type(exc).__name__}: {exc}\n", file=sys.stderr)
    return 2 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
