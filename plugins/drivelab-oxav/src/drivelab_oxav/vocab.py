"""``python -m drivelab_oxav.vocab [data.root=DIR] [vocab.k=20] [vocab.method=fps|kmeans]``:
DiffusionLTF's trajectory vocabulary (Open X-AV Sec. 3, "The trajectory vocabulary is
clustered with furthest point sampling").

The vocabulary is built from the future trajectories of the *training* windows of the
expert dataset at ``data.root`` (the same windows and labels training reads:
:class:`drivelab.data.episodes.EpisodeSource`, ``skip_perturbed`` and ``full_horizon``
included), ``[K, H, 2]`` anchors in the ego frame. It is written next to the dataset as
``<root>/vocab/<method>-k<K>.npz`` (anchors, and the affine normalisation ``center`` /
``half`` that maps the training futures into [-1, 1] per axis, DiffusionDrive's
``norm_odo`` computed from the data instead of hard-coded) with a JSON sidecar holding the
file's sha256 and the dataset's fingerprint (sha256 over the train episodes' ids and shard
hashes). :func:`load_vocab` refuses a file whose sha256 does not match, or one built from
another dataset.

Furthest point sampling (the paper) starts from the trajectory nearest the mean and adds
the one farthest (mean per-waypoint L2) from those chosen, so rare manoeuvres (hard
braking, lane changes) get anchors. ``method=kmeans`` is Lloyd's k-means with k-means++
seeding (DiffusionDrive's choice), written in numpy: scikit-learn is not a dependency of
drivelab, and these 30 lines are all it would be used for.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from drivelab.data.episodes import EpisodeSource, waypoint_labels
from drivelab.data.manifest import Manifest
from drivelab.data.shards import open_shard
from drivelab.errors import CompositionError, DataError, InputFileError
from drivelab.files import expect_file, read_json_file

log = logging.getLogger("drivelab_oxav.vocab")
METHODS = ("fps", "kmeans")


def dataset_fingerprint(root: str | os.PathLike) -> str:
    """sha256 over the sorted (episode id, shard sha256) of the dataset's train split."""
    manifest = Manifest.load(root)
    items = sorted(
        (r.episode_id, r.sha256) for r in manifest.records.values() if r.split == "train"
    )
    return hashlib.sha256(json.dumps(items).encode()).hexdigest()


def _distances(points: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Mean per-waypoint L2 between every trajectory ``[M,H,2]`` and ``ref [H,2]``."""
    return np.linalg.norm(points - ref[None], axis=-1).mean(axis=-1)


def furthest_point_sampling(trajs: np.ndarray, k: int) -> np.ndarray:
    """Indices of ``k`` trajectories of ``trajs [M,H,2]`` by furthest point sampling."""
    if k > len(trajs):
        raise DataError(
            f"A vocabulary of {k} anchors needs at least {k} training "
            f"trajectories; the dataset has {len(trajs)}. Lower vocab.k or "
            f"collect more episodes."
        )
    chosen = [int(np.argmin(_distances(trajs, trajs.mean(axis=0))))]
    nearest = _distances(trajs, trajs[chosen[0]])
    for _ in range(1, k):
        nxt = int(np.argmax(nearest))
        chosen.append(nxt)
        nearest = np.minimum(nearest, _distances(trajs, trajs[nxt]))
    return np.asarray(chosen)


def kmeans(trajs: np.ndarray, k: int, seed: int = 0, iters: int = 50) -> np.ndarray:
    """``[k,H,2]`` cluster means of ``trajs [M,H,2]`` (Lloyd, k-means++ seeding)."""
    if k > len(trajs):
        raise DataError(f"k-means with k={k} needs at least {k} trajectories, got {len(trajs)}.")
    rng = np.random.default_rng(seed)
    flat = trajs.reshape(len(trajs), -1).astype(np.float64)
    centres = [flat[rng.integers(len(flat))]]
    d2 = ((flat - centres[0]) ** 2).sum(1)
    for _ in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else None
        centres.append(flat[rng.choice(len(flat), p=p)])
        d2 = np.minimum(d2, ((flat - centres[-1]) ** 2).sum(1))
    c = np.stack(centres)
    for _ in range(iters):
        assign = ((flat[:, None] - c[None]) ** 2).sum(-1).argmin(1)
        new = np.stack(
            [flat[assign == j].mean(0) if (assign == j).any() else c[j] for j in range(k)]
        )
        if np.allclose(new, c):
            break
        c = new
    return c.reshape(k, *trajs.shape[1:]).astype(np.float32)


def train_futures(cfg_data: Any, max_trajectories: int | None, seed: int) -> np.ndarray:
    """The waypoint labels ``[M,H,2]`` of the train windows of the dataset (poses only)."""
    src = dict(cfg_data.get("source") or {})
    source = EpisodeSource(
        cfg_data.root,
        dict(cfg_data.spec),
        include_failed=bool(src.get("include_failed", False)),
        skip_perturbed=bool(src.get("skip_perturbed", True)),
        full_horizon=bool(src.get("full_horizon", True)),
        verify="size",
    )
    windows = source.dataset("train")
    episode, step = windows.table()
    horizon = source.spec.horizon
    out = []
    for e in np.unique(episode):
        with open_shard(windows.paths[e]) as h5:
            pose = np.asarray(h5["pose"][...])
        for t in step[episode == e]:
            out.append(waypoint_labels(pose, int(t), horizon)[1])
    trajs = np.stack(out).astype(np.float32)
    if max_trajectories and len(trajs) > int(max_trajectories):
        pick = np.random.default_rng(seed).choice(len(trajs), int(max_trajectories), replace=False)
        trajs = trajs[np.sort(pick)]
    return trajs


def vocab_path(root: str | os.PathLike, method: str, k: int) -> Path:
    return Path(root) / "vocab" / f"{method}-k{int(k)}.npz"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def build_vocab(
    cfg_data: Any,
    k: int,
    method: str = "fps",
    seed: int = 0,
    max_trajectories: int | None = 20000,
    out: str | None = None,
) -> Path:
    """Build, write and return the path of the vocabulary (module docstring)."""
    if method not in METHODS:
        raise CompositionError(f"vocab.method={method!r} is unknown; use one of {METHODS}.")
    root = cfg_data.root
    trajs = train_futures(cfg_data, max_trajectories, seed)
    anchors = (
        trajs[furthest_point_sampling(trajs, int(k))]
        if method == "fps"
        else kmeans(trajs, int(k), seed)
    )
    lo, hi = trajs.reshape(-1, 2).min(0), trajs.reshape(-1, 2).max(0)
    center, half = (lo + hi) / 2, np.maximum((hi - lo) / 2 * 1.1, 1.0)
    path = Path(out) if out else vocab_path(root, method, k)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(
        tmp,
        anchors=anchors.astype(np.float32),
        center=center.astype(np.float32),
        half=half.astype(np.float32),
    )
    meta = {
        "method": method,
        "k": int(k),
        "horizon": int(anchors.shape[1]),
        "seed": int(seed),
        "trajectories": int(len(trajs)),
        "dataset": str(root),
        "dataset_fingerprint": dataset_fingerprint(root),
        "sha256": _sha256(tmp),
    }
    side = path.with_suffix(".json.tmp")
    side.write_text(json.dumps(meta, indent=2))
    os.replace(tmp, path)
    os.replace(side, path.with_suffix(".json"))
    log.info(
        "vocabulary of %d anchors (%s) from %d train trajectories: %s", k, method, len(trajs), path
    )
    return path


def load_vocab(path: str | os.PathLike, dataset: str | os.PathLike | None = None) -> dict[str, Any]:
    """anchors ``[K,H,2]``, center ``[2]``, half ``[2]`` and the sidecar's meta; a
    :class:`DataError` if the file is missing, altered, or built from another dataset than
    ``dataset`` (checked when that dataset's manifest exists)."""
    p = Path(path)
    side = p.with_suffix(".json")
    rebuild = (
        f"Build it with `python -m drivelab_oxav.vocab data.root={dataset or '<DIR>'}` "
        f"(make oxav-vocab)."
    )
    if not (p.exists() or p.is_symlink()) or not (side.exists() or side.is_symlink()):
        raise DataError(f"No trajectory vocabulary at {p} (or its {side.name}). {rebuild}")
    expect_file(p, "The trajectory vocabulary", rebuild)
    meta = read_json_file(side, "The vocabulary's sidecar", rebuild)
    if _sha256(p) != meta.get("sha256"):
        raise DataError(
            f"The vocabulary {p} does not match the sha256 in {side.name}: it was "
            f"changed or half-written. {rebuild}"
        )
    if dataset is not None and (Path(dataset) / "manifest.json").is_file():
        want = dataset_fingerprint(dataset)
        if meta.get("dataset_fingerprint") != want:
            raise DataError(
                f"The vocabulary {p} was built from another dataset ({meta.get('dataset')}, "
                f"fingerprint {str(meta.get('dataset_fingerprint'))[:12]}) than the one "
                f"training reads ({dataset}, {want[:12]}): a vocabulary must come from the "
                f"training split it is used with. {rebuild}"
            )
    try:
        with np.load(p, allow_pickle=False) as z:
            return {"anchors": z["anchors"], "center": z["center"], "half": z["half"], "meta": meta}
    except (OSError, ValueError, KeyError, EOFError) as exc:  # zip/npy errors, a missing array
        raise InputFileError(
            f"The trajectory vocabulary {p} matches its sidecar's sha256 but is no vocabulary "
            f"drivelab wrote ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            f"). {rebuild}"
        ) from exc


def ensure_vocab(path: str, dataset: str, method: str, k: int, cfg: Any) -> Path:
    """The vocabulary at ``path``, built from ``dataset``'s train split if missing or stale
    (the training pipeline calls this through the planner's ``prepare``)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p.with_suffix(".lock"), "w") as lock:  # parallel jobs: one builds, the rest wait
        fcntl.flock(lock, fcntl.LOCK_EX)
        if p.is_file():
            try:
                load_vocab(p, dataset)
                return p
            except DataError as exc:
                log.warning("rebuilding the vocabulary: %s", exc)
        return build_vocab(_data_node(cfg, dataset), k, method, out=str(p))


class _Node(dict):
    """A dict with attribute access (what build_vocab reads from ``cfg.data``)."""

    __getattr__ = dict.__getitem__


def _data_node(cfg: Any, root: str) -> _Node:
    """The dataset at ``root`` with the job's data spec and window rules (build_vocab's input;
    a multi-source job's data node has no root of its own)."""
    src = cfg.data.get("source") or {}
    return _Node(
        {
            "root": root,
            "spec": cfg.data.spec,
            "source": {
                k: src.get(k)
                for k in ("include_failed", "skip_perturbed", "full_horizon")
                if src.get(k) is not None
            },
        }
    )


def _task(cfg: Any) -> Path:
    v = cfg.vocab
    # an Open X-AV experiment names its vocabulary's dataset (the mixture's target source)
    root = OmegaConf.select(cfg, "oxav.vocab_root") or cfg.data.root
    if not root:
        raise DataError(
            "No dataset to build the vocabulary from: pass data.root=DIR (or an "
            "experiment=oxav/... that sets oxav.vocab_root)."
        )
    path = vocab_path(root, v.method, v.k) if not v.get("out") else Path(v.out)
    if path.is_file() and not v.get("force", False):
        try:
            load_vocab(path, root)
            log.info("vocabulary %s is up to date (vocab.force=true rebuilds it)", path)
            return path
        except DataError as exc:
            log.warning("rebuilding: %s", exc)
    return build_vocab(
        _data_node(cfg, root),
        int(v.k),
        str(v.method),
        int(v.seed),
        v.get("max_trajectories"),
        str(path),
    )


def main() -> None:
    # local (import cost): Hydra's entry, only for `python -m drivelab_oxav.vocab`; the
    # diffusion planner imports this module wherever it is built (evaluation workers too)
    from drivelab.config.cli import hydra_entry

    hydra_entry(_task, config_name="train", overrides=["+oxav_vocab=default"])()


if __name__ == "__main__":
    main()
