"""Several expert datasets as one training source: Open X-AV's dataset mixture (Sec. 2.2, 3.2).

Open X-AV trains one planner on datasets that differ in their sensors (camera calibration)
and in their auxiliary labels (BEV semantics, bounding boxes), with one *target* dataset
(WOD-E2E: trajectories only) it is evaluated on. Training has two stages: **pre-training**
draws batches in equal proportions from the datasets it includes; **post-training** keeps at
least 30% target samples in every batch. Each dataset has its own auxiliary heads.

:class:`MixtureSource` is the data side of that recipe, a data source for
:class:`drivelab.data.DrivingDataModule` (``data=mixture``, conf/data/mixture.yaml). Every
*source* is its own expert dataset directory (manifest + shards, collected by
``python -m drivelab.collect data=mixture``), served by one
:class:`drivelab.data.episodes.EpisodeSource`; the mixture adds, to every window, which
source it came from and which labels it carries, so that one default-collated batch holds
rows of every source (the field contract is :data:`MIXTURE_FIELDS`):

* ``source`` (the row's index in ``sources`` order), ``has_trajectory``, ``has_bev``,
  ``has_boxes`` (bool flags);
* ``bev [6,Hb,Wb]`` (the source's BEV in [0, 1]; zeros where it has no BEV label) and
  ``boxes [M,5]`` (the logged neighbours at the current step in the ego frame; zeros where
  it has no box label). A label a source does not declare is never read from its shards.

Images: a source stored at another image size than ``data.spec.image_size`` is resized to it
(``torch.nn.functional.interpolate``: area averaging when shrinking, antialiased bilinear
otherwise), the counterpart of the paper's crop/pad alignment of camera calibrations. Only
the image *size* is aligned: a source's own zoom and colour response (``collect.camera``,
:func:`drivelab.sim.record.camera_settings`) stay, that is the sensor gap being studied.

Batches (:class:`MixtureBatchSampler`, what the DataModule's train loader uses with
``data.batching=windows``): ``target_share: null`` splits every batch as evenly as possible
across the used sources (pre-training); ``target_share: s`` (0.30 <= s <= 1) gives the target
``ceil(s * B)`` rows of every batch and splits the rest evenly across the used auxiliary
sources (post-training). Validation is the target's val windows only: open-loop metrics are
on the target.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf
from torch.utils.data import ConcatDataset, Dataset, Sampler

from drivelab.contracts import DataSpec
from drivelab.data.episodes import EpisodeSource
from drivelab.data.manifest import MANIFEST_NAME, Manifest
from drivelab.data.shards import open_shard
from drivelab.errors import DataError
from drivelab.runs import to_plain
from drivelab.schema import BEV_CHANNELS
from drivelab.sim.base import world_to_ego

ROLES = ("target", "aux")
#: auxiliary labels a source may provide (``labels``); trajectories every source has
LABELS = ("bev", "boxes")
TRAJECTORY_SOURCES = ("all", "target")
#: Open X-AV's post-training rule: at least this fraction of every batch is the target
MIN_TARGET_SHARE = 0.30
#: columns of one ``boxes`` row (ego frame of the current step)
BOX_FIELDS = ("present", "x", "y", "heading", "length")
SOURCE_KEYS = ("root", "labels", "role", "image_size", "collect", "about")
#: the per-source ``collect`` block (everything else comes from ``collect`` of the main config)
COLLECT_KEYS = ("scenarios", "episodes_per_scenario", "first_seed", "camera", "val_fraction")
COLLECT_COMMAND = "python -m drivelab.collect data=mixture"

#: field -> (shape, dtype) a mixture window adds to WINDOW_FIELDS (+ waypoint_mask, action)
MIXTURE_FIELDS: dict[str, tuple[str, str]] = {
    "source": ("[] index of the row's source in data.source.sources order", "int64"),
    "has_trajectory": ("[] the row's waypoints train the planner (trajectory_sources)", "bool"),
    "has_bev": ("[] the row's source provides the BEV label", "bool"),
    "has_boxes": ("[] the row's source provides the box label", "bool"),
    "bev": ("[6,Hb,Wb] BEV in [0, 1] (schema.BEV_CHANNELS), zeros without the label", "float32"),
    "boxes": (
        "[M,5] neighbours at the current step, ego frame: present, x forward, y left, "
        "heading relative to the ego (+ = left), length; zeros where absent or without "
        "the label",
        "float32",
    ),
}


# ---------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class SourceConfig:
    """One entry of ``data.source.sources`` (checked; no data opened)."""

    name: str
    index: int
    root: str
    labels: tuple[str, ...]
    role: str
    image_size: tuple[int, int] | None = None
    collect: dict[str, Any] = field(default_factory=dict)
    about: str = ""

    @property
    def is_target(self) -> bool:
        return self.role == "target"


def _size(value: Any, where: str) -> tuple[int, int] | None:
    if value is None:
        return None
    if isinstance(value, int) and not isinstance(value, bool):
        return (value, value)
    if isinstance(value, Sequence) and len(value) == 2 and all(isinstance(v, int) for v in value):
        return (int(value[0]), int(value[1]))
    raise DataError(f"{where} must be null, one int or [H, W], got {value!r}.")


def parse_sources(sources: Any) -> list[SourceConfig]:
    """``data.source.sources`` (name -> {root, labels, role, image_size, collect, about}) as
    :class:`SourceConfig` in their order; a DataError for a malformed entry or unless exactly
    one source has ``role: target``."""
    sources = to_plain(sources)
    if not isinstance(sources, Mapping) or not sources:
        raise DataError(
            f"data.source.sources must map source names to {{root, labels, role}}, got {sources!r}."
        )
    out = []
    for index, (name, entry) in enumerate(sources.items()):
        where = f"data.source.sources.{name}"
        if not isinstance(entry, Mapping):
            raise DataError(f"{where} must be a mapping {{root, labels, role}}, got {entry!r}.")
        unknown = sorted(set(entry) - set(SOURCE_KEYS))
        if unknown:
            raise DataError(
                f"{where} has unknown keys {unknown}; a source takes {list(SOURCE_KEYS)}."
            )
        role = entry.get("role", "aux")
        if role not in ROLES:
            raise DataError(f"{where}.role={role!r}; use one of {ROLES}.")
        labels = entry.get("labels") or []
        if labels == "none":
            labels = []
        if isinstance(labels, str):
            labels = [labels]
        bad = [lab for lab in labels if lab not in LABELS]
        if bad or len(set(labels)) != len(labels):
            raise DataError(
                f"{where}.labels={labels!r}: a list of distinct labels from "
                f"{list(LABELS)} ([] or none: trajectories only)."
            )
        if not entry.get("root"):
            raise DataError(f"{where}.root is not set: the dataset directory of this source.")
        collect = dict(entry.get("collect") or {})
        unknown = sorted(set(collect) - set(COLLECT_KEYS))
        if unknown:
            raise DataError(
                f"{where}.collect has unknown keys {unknown}; it takes "
                f"{list(COLLECT_KEYS)} (the rest comes from the collect config)."
            )
        out.append(
            SourceConfig(
                name=str(name),
                index=index,
                root=os.fspath(entry["root"]),
                labels=tuple(lab for lab in LABELS if lab in labels),
                role=role,
                image_size=_size(entry.get("image_size"), f"{where}.image_size"),
                collect=collect,
                about=str(entry.get("about") or ""),
            )
        )
    targets = [s.name for s in out if s.is_target]
    if len(targets) != 1:
        raise DataError(
            f"data.source.sources needs exactly one source with role: target (the "
            f"dataset evaluated on, WOD-E2E in Open X-AV), got {targets or 'none'} "
            f"among {[s.name for s in out]}."
        )
    return out


def check_target_share(target_share: Any) -> float | None:
    """``target_share`` as a float in [0.30, 1] or None (balanced); a DataError otherwise."""
    if target_share is None:
        return None
    try:
        share = float(target_share)
    except (TypeError, ValueError):
        share = float("nan")
    if not MIN_TARGET_SHARE <= share <= 1.0:  # also false for nan
        raise DataError(
            f"data.source.target_share={target_share!r}: the paper keeps at least 30% target "
            f"samples in every post-training batch (Open X-AV Sec. 3.2), so give a fraction in "
            f"[{MIN_TARGET_SHARE}, 1], or null for batches balanced across the used sources "
            f"(pre-training)."
        )
    return share


def check_use(names: Sequence[str], use: Any) -> list[str]:
    """``use`` (null: every source) as a list of source names, in ``sources`` order."""
    use = to_plain(use)
    if use is None:
        return list(names)
    if isinstance(use, str):
        use = [use]
    unknown = [u for u in use if u not in names]
    if unknown:
        raise DataError(
            f"data.source.use names unknown sources {unknown}; the sources are {list(names)}."
        )
    if not use or len(set(use)) != len(use):
        raise DataError(
            f"data.source.use={use!r} must list distinct source names (null: all of {list(names)})."
        )
    return [n for n in names if n in use]


# ---------------------------------------------------------------------- windows


def resize_frames(frames: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``[..., 3, h, w]`` float frames resized to ``size``: area averaging when both sides
    shrink (exact block means for integer factors, like the recorder's downsampling),
    antialiased bilinear otherwise."""
    if tuple(frames.shape[-2:]) == tuple(size) or frames.numel() == 0:
        if frames.numel() == 0:
            return frames.new_zeros((*frames.shape[:-2], *size))
        return frames
    lead = frames.shape[:-3]
    flat = frames.reshape(-1, *frames.shape[-3:])
    if size[0] <= flat.shape[-2] and size[1] <= flat.shape[-1]:
        out = torch.nn.functional.interpolate(flat, size=size, mode="area")
    else:
        out = torch.nn.functional.interpolate(
            flat, size=size, mode="bilinear", align_corners=False, antialias=True
        )
    return out.clamp_(0.0, 1.0).reshape(*lead, *out.shape[-3:])


def current_boxes(neighbours: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """``float32 [M,5]`` (:data:`BOX_FIELDS`) from one step's neighbour log ``[M,7]`` (present,
    x, y, vx, vy, heading, length; world) and ego ``pose [3]``: the conventions of
    :meth:`drivelab.data.episodes.EpisodeWindows._neighbour_futures` (x forward, y left,
    heading relative to the ego's, + = left); rows of absent neighbours are zeros."""
    log = np.asarray(neighbours, dtype=np.float64)
    out = np.zeros((log.shape[0], len(BOX_FIELDS)), dtype=np.float32)
    if not len(log):
        return out
    present = log[:, 0] > 0.5
    heading = float(pose[2])
    local = world_to_ego(log[:, 1:3], np.asarray(pose[:2], np.float64), heading)
    rel = -((log[:, 5] - heading + np.pi) % (2 * np.pi) - np.pi)
    rows = np.stack([np.ones(len(log)), local[:, 0], local[:, 1], rel, log[:, 6]], axis=1)
    out[present] = rows[present]
    return out


class MixtureWindows(Dataset):
    """One source's windows with the mixture fields (:data:`MIXTURE_FIELDS`) added.

    Wraps the :class:`drivelab.data.episodes.EpisodeWindows` of that source's dataset; boxes
    are computed from the episode arrays that dataset already holds for the open episode.
    """

    def __init__(
        self,
        inner: Any,
        source: SourceConfig,
        has_trajectory: bool,
        image_size: tuple[int, int],
        bev_size: tuple[int, int],
        box_slots: int,
    ):
        self.inner = inner
        self.name = source.name
        self.index = source.index
        self.has_trajectory = bool(has_trajectory)
        self.has_bev = "bev" in source.labels
        self.has_boxes = "boxes" in source.labels
        self.image_size = tuple(image_size)
        self.bev_size = tuple(bev_size)
        self.box_slots = int(box_slots)
        if self.has_boxes:  # the neighbour log joins the per-episode arrays it loads once
            inner.small_fields = tuple(dict.fromkeys((*inner.small_fields, "neighbours")))

    def __len__(self) -> int:
        return len(self.inner)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        try:
            window = self.inner[index]
        except KeyError as exc:  # a shard without a declared label (checked on one at start)
            raise DataError(
                f"Source {self.name}: a shard under {self.inner.root} lacks a "
                f"field it declares ({exc}). Re-collect it: {COLLECT_COMMAND}."
            ) from exc
        for key in ("image", "history_image"):
            window[key] = resize_frames(window[key], self.image_size)
        if not self.has_bev:
            window["bev"] = torch.zeros(len(BEV_CHANNELS), *self.bev_size)
        if self.has_boxes:
            episode, t = self.inner.locate(index)
            small = self.inner._episode(episode)[1]  # opened (and cached) by inner[index]
            window["boxes"] = torch.from_numpy(
                current_boxes(small["neighbours"][t], small["pose"][t])
            )
        else:
            window["boxes"] = torch.zeros(self.box_slots, len(BOX_FIELDS))
        window["source"] = torch.tensor(self.index, dtype=torch.int64)
        window["has_trajectory"] = torch.tensor(self.has_trajectory)
        window["has_bev"] = torch.tensor(self.has_bev)
        window["has_boxes"] = torch.tensor(self.has_boxes)
        return window


# ---------------------------------------------------------------------- batches


def batch_composition(
    batch_size: int, n_sources: int, target: int | None, target_share: float | None
) -> tuple[int, list[int]]:
    """(fixed target rows, the sources sharing the rest) of every batch: ``target_share`` None
    -> (0, every source); else ``ceil(share * B)`` target rows (never below the share, a
    float-rounding guard aside) and the used auxiliary sources share the rest (all rows
    are the target's when there is none)."""
    if target_share is None or target is None:
        return 0, list(range(n_sources))
    rows = min(batch_size, math.ceil(target_share * batch_size - 1e-9))
    others = [k for k in range(n_sources) if k != target]
    if not others:
        return batch_size, []
    return rows, others


class MixtureBatchSampler(Sampler[list[int]]):
    """Batches of indices into the ConcatDataset of the used sources' train windows.

    ``sizes``: windows per used source, in ConcatDataset order; ``target``: the target's
    position in that order (None: not used). Every batch has :func:`batch_composition`'s
    fixed target rows and splits the rest as evenly as possible across its sources, the
    ``rest mod n`` remainder rows going to sources drawn at random for each batch. Rows of a
    source come from a seeded permutation of its windows, without replacement, and a new
    permutation starts when a source is exhausted (a small source cycles). One epoch is
    ``ceil(sum(sizes) / batch_size)`` batches (as many rows as the used sources hold
    together; the target's share of them follows the rule, not its size), split over
    ``world_size`` ranks by striding one global sequence (every rank the same count).
    Deterministic given ``seed`` and the epoch (:meth:`set_epoch`, which Lightning calls; each
    ``iter`` without it moves to the next epoch).
    """

    def __init__(
        self,
        sizes: Sequence[int],
        batch_size: int,
        target: int | None = None,
        target_share: float | None = None,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
    ):
        self.sizes = [int(s) for s in sizes]
        if not self.sizes or min(self.sizes) < 1:
            raise DataError(f"every used source needs train windows, got sizes {self.sizes}.")
        self.batch_size = int(batch_size)
        if self.batch_size < 1:
            raise DataError(f"data.batch_size={batch_size} must be >= 1.")
        self.target = target
        self.target_share = check_target_share(target_share)
        self.seed = int(seed)
        self.rank, self.world_size = int(rank), int(world_size)
        if not 0 <= self.rank < self.world_size:
            raise DataError(f"rank {rank} is outside world size {world_size}.")
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)]).astype(np.int64)
        self.fixed, self.shared = batch_composition(
            self.batch_size, len(self.sizes), target, self.target_share
        )
        self.global_batches = math.ceil(sum(self.sizes) / self.batch_size)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return math.ceil(self.global_batches / self.world_size)

    def counts(self, rng: np.random.Generator) -> np.ndarray:
        """Rows per source of one batch (``rng`` draws the remainder's sources)."""
        counts = np.zeros(len(self.sizes), dtype=np.int64)
        if self.target is not None:
            counts[self.target] += self.fixed
        rest = self.batch_size - self.fixed
        if self.shared and rest:
            base, extra = divmod(rest, len(self.shared))
            counts[self.shared] += base
            if extra:
                counts[
                    np.asarray(self.shared)[rng.choice(len(self.shared), extra, replace=False)]
                ] += 1
        return counts

    def __iter__(self) -> Iterator[list[int]]:
        epoch, self.epoch = self.epoch, self.epoch + 1
        rng = np.random.default_rng([self.seed, epoch])
        streams = [
            _Stream(size, np.random.default_rng([self.seed, epoch, k]))
            for k, size in enumerate(self.sizes)
        ]
        for b in range(len(self) * self.world_size):
            counts = self.counts(rng)
            rows = np.concatenate(
                [self.offsets[k] + streams[k].take(int(n)) for k, n in enumerate(counts)]
            )
            rows = rows[rng.permutation(len(rows))]
            if b % self.world_size == self.rank:
                yield rows.tolist()


class _Stream:
    """Draws from a permutation of ``range(size)`` without replacement, reshuffling when done."""

    def __init__(self, size: int, rng: np.random.Generator):
        self.size, self.rng = size, rng
        self.perm, self.pos = rng.permutation(size), 0

    def take(self, n: int) -> np.ndarray:
        out = []
        while n > 0:
            if self.pos == self.size:
                self.perm, self.pos = self.rng.permutation(self.size), 0
            k = min(n, self.size - self.pos)
            out.append(self.perm[self.pos : self.pos + k])
            self.pos += k
            n -= k
        return np.concatenate(out) if out else np.zeros(0, np.int64)


# ---------------------------------------------------------------------- the source


class MixtureSource:
    """Expert windows from several datasets (module docstring; ``data=mixture``).

    ``sources``: name -> ``{root, labels, role, image_size, collect, about}`` (order = the
    ``source`` index of batches): ``labels`` a subset of ``[bev, boxes]`` ([] or none:
    trajectories only), ``role`` target | aux (exactly one target), ``image_size`` the size the
    source is collected at (null: ``spec.image_size``; what is on disk is read from its
    manifest), ``collect`` its collection settings (:func:`collect_sources`), ``about`` a line
    for reports. ``use``: the sources of this training stage (null: all). ``target_share``:
    null (pre-training: batches balanced across the used sources) or a fraction in [0.30, 1]
    (post-training: the target's share of every batch). ``trajectory_sources``: all | target
    (the rows whose waypoints train the planner: ``has_trajectory``). ``spec`` and the other
    arguments are :class:`drivelab.data.episodes.EpisodeSource`'s, given to each used source's
    EpisodeSource (``train_windows`` / ``val_windows`` cap each source; val is the target's).
    """

    def __init__(
        self,
        sources: Any,
        spec: Mapping[str, Any],
        use: Sequence[str] | None = None,
        target_share: float | None = None,
        trajectory_sources: str = "all",
        include_failed: bool = False,
        verify: str = "size",
        max_episodes: int | Mapping[str, int] | None = None,
        train_windows: int | None = None,
        val_windows: int | None = None,
        window_stride: int = 1,
        full_horizon: bool = True,
        max_open_files: int = 256,
        skip_perturbed: bool = True,
    ):
        # ---- the configuration, checked before any data is opened
        self.target_share = check_target_share(target_share)
        self.sources = parse_sources(sources)
        self.names = [s.name for s in self.sources]
        self.use = check_use(self.names, use)
        self.target = next(s for s in self.sources if s.is_target)
        if trajectory_sources not in TRAJECTORY_SOURCES:
            raise DataError(
                f"data.source.trajectory_sources={trajectory_sources!r}; use one "
                f"of {TRAJECTORY_SOURCES} (which rows' trajectories train the "
                f"planner)."
            )
        self.trajectory_sources = trajectory_sources
        if self.target_share is not None and self.target.name not in self.use:
            raise DataError(
                f"data.source.target_share={target_share} gives the target source "
                f"'{self.target.name}' a share of every batch, but data.source.use="
                f"{self.use} leaves it out."
            )
        if trajectory_sources == "target" and self.target.name not in self.use:
            raise DataError(
                f"data.source.trajectory_sources=target but data.source.use="
                f"{self.use} leaves the target '{self.target.name}' out: no row "
                f"would train the planner."
            )
        s = dict(to_plain(spec))
        s["image_size"] = _size(s.get("image_size", 64), "data.spec.image_size")
        self.spec = DataSpec(**s)
        self._spec_dict = s
        self._options = dict(
            include_failed=include_failed,
            verify=verify,
            max_episodes=to_plain(max_episodes),
            train_windows=train_windows,
            val_windows=val_windows,
            window_stride=window_stride,
            full_horizon=full_horizon,
            max_open_files=max_open_files,
            skip_perturbed=skip_perturbed,
        )
        self._verify = verify
        # ---- the datasets: the used sources, and the target for validation
        opened = [src for src in self.sources if src.name in self.use or src is self.target]
        self._episodes = {src.name: self._open(src) for src in opened}
        self.bev_size = self._common(
            "BEV size (manifest bev_size)",
            {src.name: tuple(self._episodes[src.name].manifest.bev_size) for src in opened},
        )
        self.box_slots = self._box_slots(opened)
        self._datasets: dict[str, Any] = {}

    # ---- opening

    def _open(self, src: SourceConfig) -> Any:
        if not os.path.isfile(os.path.join(src.root, MANIFEST_NAME)):
            raise DataError(
                f"The mixture source '{src.name}' ({src.role}"
                f"{', ' + src.about if src.about else ''}) has no dataset at {src.root} (no "
                f"{MANIFEST_NAME}). Collect it with `{COLLECT_COMMAND} scale=<scale> "
                f"data.source.use=[{src.name}]` (without data.source.use: every missing "
                f"source of data=mixture), or point data.source.sources.{src.name}.root at "
                f"an existing dataset."
            )
        stored = tuple(Manifest.load(src.root).image_size)
        if src.image_size is not None and tuple(src.image_size) != stored:
            raise DataError(
                f"The mixture source '{src.name}' declares image_size={list(src.image_size)} "
                f"but its dataset at {src.root} was collected at {list(stored)}: re-collect "
                f"it into another root, or set data.source.sources.{src.name}.image_size: "
                f"null."
            )
        spec = {**self._spec_dict, "image_size": stored}
        try:
            episodes = EpisodeSource(
                src.root, spec, bev="bev" in src.labels, neighbours=False, **self._options
            )
        except DataError as exc:
            raise DataError(f"Mixture source '{src.name}': {exc}") from exc
        self._check_labels(src, episodes)
        return episodes

    def _shards_to_check(self, src: SourceConfig, episodes: Any) -> list[str]:
        """Every shard with verify=sha256, else the first of each split read from."""
        splits = ("train", "val") if src is self.target else ("train",)
        paths = [episodes.shard_paths(split) for split in splits]
        if self._verify != "sha256":
            return [ps[0] for ps in paths if ps]
        return [p for ps in paths for p in ps]

    def _check_labels(self, src: SourceConfig, episodes: Any) -> None:
        """A declared label must be in the shards (an undeclared one is never read)."""
        want = {"bev": ("bev", 4, len(BEV_CHANNELS)), "boxes": ("neighbours", 3, None)}
        for path in self._shards_to_check(src, episodes):
            with open_shard(path) as h5:
                for label in src.labels:
                    key, ndim, dim1 = want[label]
                    ds = h5.get(key)
                    if ds is None or ds.ndim != ndim or (dim1 is not None and ds.shape[1] != dim1):
                        raise DataError(
                            f"The mixture source '{src.name}' declares the '{label}' label but "
                            f"its shard {path} has no '{key}' of that form "
                            f"({'missing' if ds is None else ds.shape}): re-collect it "
                            f"(`{COLLECT_COMMAND}`), or drop '{label}' from "
                            f"data.source.sources.{src.name}.labels."
                        )
                    if label == "bev" and tuple(ds.shape[2:]) != tuple(episodes.manifest.bev_size):
                        raise DataError(
                            f"Shard {path} of source '{src.name}' holds BEV "
                            f"{list(ds.shape[2:])}, its manifest says "
                            f"{list(episodes.manifest.bev_size)}. Re-collect it."
                        )

    @staticmethod
    def _common(what: str, values: dict[str, Any]) -> Any:
        if len(set(values.values())) > 1:
            raise DataError(
                f"The mixture's sources differ in {what}: {values}; one batch "
                f"needs one shape (collect them with the same recorder settings)."
            )
        return next(iter(values.values()))

    def _box_slots(self, opened: list[SourceConfig]) -> int:
        """M: the neighbour slots of the sources with boxes (they must agree); without any,
        the target's (only the shape of its log is read)."""
        with_boxes = [s for s in opened if "boxes" in s.labels] or [self.target]
        slots = {}
        for src in with_boxes:
            paths = self._shards_to_check(src, self._episodes[src.name])
            if not paths:  # no episode in its splits: dataset() names that
                continue
            with open_shard(paths[0]) as h5:
                slots[src.name] = int(h5["neighbours"].shape[1]) if "neighbours" in h5 else 0
        return int(self._common("neighbour slots M", slots)) if slots else 0

    # ---- the source interface

    @property
    def source_labels(self) -> dict[str, list[str]]:
        """Source name -> the auxiliary labels it provides (every source, used or not)."""
        return {s.name: list(s.labels) for s in self.sources}

    @property
    def roles(self) -> dict[str, str]:
        return {s.name: s.role for s in self.sources}

    def _windows(self, src: SourceConfig, split: str) -> MixtureWindows:
        has_trajectory = self.trajectory_sources == "all" or src.is_target
        try:
            inner = self._episodes[src.name].dataset(split)
        except DataError as exc:
            raise DataError(f"Mixture source '{src.name}': {exc}") from exc
        return MixtureWindows(
            inner, src, has_trajectory, self.spec.image_size, self.bev_size, self.box_slots
        )

    def dataset(self, split: str) -> Dataset:
        """``train``: the used sources' train windows (a ConcatDataset, ``use`` order);
        ``val``: the target's val windows. Both with the mixture fields."""
        if split not in ("train", "val"):
            raise DataError(f"Unknown split {split!r}; expected train or val.")
        if split not in self._datasets:
            if split == "val":
                self._datasets[split] = self._windows(self.target, "val")
            else:
                self._datasets[split] = ConcatDataset(
                    [self._windows(s, "train") for s in self.sources if s.name in self.use]
                )
        return self._datasets[split]

    def batch_sampler(
        self, split: str, batch_size: int, seed: int = 0, rank: int = 0, world_size: int = 1
    ) -> MixtureBatchSampler:
        """The mixture's batches of ``dataset("train")`` (:class:`MixtureBatchSampler`)."""
        if split != "train":
            raise DataError(
                f"The mixture draws its own batches for train only (val is the "
                f"target's windows in order), got split {split!r}."
            )
        concat = self.dataset("train")
        used = [s for s in self.sources if s.name in self.use]
        target = next((k for k, s in enumerate(used) if s.is_target), None)
        return MixtureBatchSampler(
            [len(d) for d in concat.datasets],
            batch_size,
            target=target,
            target_share=self.target_share,
            seed=seed,
            rank=rank,
            world_size=world_size,
        )

    def describe(self) -> str:
        train = self.dataset("train")
        parts = []
        for d in train.datasets:
            labels = "+".join(self.source_labels[d.name]) or "trajectories only"
            role = " [target]" if d.name == self.target.name else ""
            parts.append(f"{d.name}{role}: {len(d)} ({labels})")
        rule = (
            "balanced across the used sources"
            if self.target_share is None
            else f"{self.target_share:.0%} target per batch"
        )
        return (
            f"mixture of {len(self.use)} expert datasets ({rule}; trajectories from "
            f"{self.trajectory_sources}): train windows {', '.join(parts)}; val: "
            f"{len(self.dataset('val'))} windows of {self.target.name}"
        )


# ---------------------------------------------------------------------- collection


def source_collect_config(cfg: Any, name: str) -> Any:
    """The ``drivelab.commands.collect.collect`` config of source ``name`` of ``cfg.data.source``:
    ``data.root`` its root, ``collect`` the main config's with the source's ``scenarios``,
    ``episodes_per_scenario`` (an int, or ``{scale_name: int}``), ``first_seed``,
    ``camera`` and ``val_fraction`` (default: collect.val_fraction), and
    ``recorder.image_size`` the source's ``image_size`` (null: data.spec's)."""
    sources = {s.name: s for s in parse_sources(cfg.data.source.sources)}
    src = sources[name]
    collect = OmegaConf.to_container(cfg.collect, resolve=True)
    assert isinstance(collect, dict)
    spec = OmegaConf.to_container(cfg.data.spec, resolve=True)
    scale = str(cfg.get("scale_name", ""))
    c = src.collect
    episodes = c.get("episodes_per_scenario", collect.get("episodes_per_scenario"))
    if isinstance(episodes, Mapping):
        if scale not in episodes:
            raise DataError(
                f"data.source.sources.{name}.collect.episodes_per_scenario has no "
                f"entry for scale {scale!r} (it has {sorted(episodes)})."
            )
        episodes = episodes[scale]
    collect.update(
        scenarios=c.get("scenarios"),
        episodes_per_scenario=int(episodes),
        first_seed=int(c.get("first_seed", collect.get("first_seed", 0))),
        camera=c.get("camera"),
        val_fraction=float(c.get("val_fraction", collect.get("val_fraction"))),
    )
    recorder = dict(collect.get("recorder") or {})
    recorder["image_size"] = list(src.image_size) if src.image_size else spec["image_size"]
    collect["recorder"] = recorder
    return OmegaConf.create(
        {
            "collect": collect,
            "workers": cfg.get("workers"),
            "scale_name": scale,
            "data": {"root": src.root, "spec": spec},
        }
    )


if __name__ == "__main__":  # the command this module carried until it moved
    print(
        f"drivelab: `python -m drivelab.data.mixture collect` is now `{COLLECT_COMMAND}` "
        f"(the collect command collects every source of a data config with sources).",
        file=sys.stderr,
    )
    raise SystemExit(2)
