"""Training windows served from expert episode shards (:mod:`drivelab.data.shards`).

:class:`EpisodeSource` is a data source for :class:`drivelab.data.DrivingDataModule`: it
reads the manifest, checks it against the data spec and the shards against the manifest,
and hands out one :class:`EpisodeWindows` dataset per split.

Memory stays flat however large the dataset: a dataset holds only the episodes' shard paths,
an ``[E+1]`` offset array and one int32 step per window (window ``i`` -> episode by binary
search, then its step t); no frame is read before ``__getitem__``. HDF5 files are opened
lazily in the process that reads them (one small LRU of handles per process id, so
DataLoader workers never share a handle forked from the parent) and a window reads only its
``K1 + 1`` frames.

Window at step ``t`` of an episode of ``T`` steps (schema in :mod:`drivelab.schema`):
``image`` = frame ``t`` / 255; ``ego`` = raw ego / EGO_SCALE (``spec.ego_inputs`` only);
``goal`` = one-hot + goal_xy / GOAL_SCALE; ``history_*`` = frames
``t - stride*K1 ... t - stride`` (oldest first, zeros and ``history_mask`` False before the
episode start); ``waypoints[k]`` = ego position at ``t + 5(k+1)`` (2 Hz) in the ego frame
of ``t`` (x forward, y left), with ``waypoint_mask`` False past the episode's end; ``action`` = the
expert's action at ``t``; ``bev`` (if asked) = the 6-channel BEV / 255.

With ``neighbours=True`` (open-loop evaluation, :mod:`drivelab.commands.openloop`) a window also
carries the logged neighbours at the waypoint times ``t + 5(k+1)``, in the ego frame of
``t``: ``neighbours_xy [M,H,2]`` (row ``m`` of the neighbour log at that step),
``neighbours_mask [M,H]`` (present and inside the episode), ``neighbours_heading [M,H]``
(relative to the ego heading at ``t``, + = left) and ``neighbours_size [M,H,2]`` (logged
length, and :data:`drivelab.sim.record.DEFAULT_WIDTH` since the log has no widths). The log
sorts neighbours nearest first *at each step*, so row ``m`` is not one vehicle over time:
the rows are a set of boxes per time, which is what a collision test needs. Padding is 0.
"""

from __future__ import annotations

import hashlib
import os
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from drivelab.contracts import DataSpec
from drivelab.data.chunks import EpisodeChunks
from drivelab.data.labels import episode_past_states, waypoint_labels  # noqa: F401
from drivelab.data.manifest import Manifest
from drivelab.data.shards import RECOLLECT, open_shard
from drivelab.errors import DataError
from drivelab.schema import (
    EGO_DIM,
    GOAL_DIM,
    SENSORS,
    WAYPOINT_STEPS,
    ego_goal_vectors,
    ego_weights,
)
from drivelab.sim.base import world_to_ego
from drivelab.sim.record import DEFAULT_WIDTH

#: per-step arrays a window needs besides frames; loaded whole when an episode is opened
SMALL_FIELDS = ("ego", "command", "goal_xy", "action", "pose", "perturbed")
#: what a relabelled episode adds to them: its stored labels
STORED_LABELS = ("label_waypoints", "label_mask")
VERIFY_MODES = ("none", "size", "sha256")


class EpisodeSource:
    """Expert windows from the dataset at ``root`` (see the module docstring).

    ``spec``: ``data.spec`` (image_channels, image_size, ego_dim, goal_dim, horizon, history,
    stride). ``include_failed``: also train on episodes where the expert failed.
    ``verify``: check every shard's size (default), its sha256 (slow, reads every byte) or
    nothing before training. ``max_episodes``: at most this many episodes per split (an int,
    or ``{"train": n, "val": m}``), a stable hash-ordered subset. ``train_windows`` /
    ``val_windows``: at most this many windows per split, evenly spaced over the index (the
    scale files set these; None: all). ``window_stride``: a window every this many steps.
    ``full_horizon``: only steps whose whole waypoint horizon lies inside the episode, so
    ``waypoint_mask`` is all True (losses that ignore the mask then never see padding).
    ``bev``: add the BEV (privileged input for teachers and auxiliary losses).
    ``neighbours``: add the logged neighbours at the waypoint times (module docstring; for
    the open-loop collision rate, off by default so training windows are unchanged).
    ``max_open_files``: HDF5 handles kept open per process (an LRU, ~0.4 MB each; 256 holds
    every episode at scale small: chunk batches read whole episode phases, in random order,
    and reopening a shard costs more than reading its frames). Measured
    on 2 CPU cores: a window from an open episode ~0.8 ms, ~3.5 ms if it must open one.
    ``skip_perturbed``: leave out steps whose label horizon (the actions of steps t ..
    t + 5H - 1) includes collection noise (:mod:`drivelab.sim.noise`), so every label is the
    expert's own driving -- the steps right after a perturbation then teach recovery.
    ``extra_roots``: more datasets served with this one as one (DAgger's aggregate,
    :mod:`drivelab.commands.dagger`: the offline dataset plus one per round), each with its
    own manifest, checked against the same spec; the val split is every root's.
    A dataset whose manifest says ``collection.relabel`` holds the expert's *stored* labels
    (:data:`drivelab.schema.LABEL_FIELDS`, :mod:`drivelab.sim.relabel`): its windows are the
    labelled steps (the plan steps; with ``full_horizon``, those whose stored label mask is
    whole), their waypoints the stored ones, and failed episodes train too (the student
    failed, not the expert who labelled them).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        spec: Mapping[str, Any],
        include_failed: bool = False,
        verify: str = "size",
        max_episodes: int | Mapping[str, int] | None = None,
        train_windows: int | None = None,
        val_windows: int | None = None,
        window_stride: int = 1,
        full_horizon: bool = True,
        bev: bool = False,
        max_open_files: int = 256,
        neighbours: bool = False,
        skip_perturbed: bool = True,
        extra_roots: Sequence[str | os.PathLike] = (),
    ):
        s = dict(spec)
        size = s.get("image_size", 64)
        s["image_size"] = (size, size) if isinstance(size, int) else tuple(size)
        self.spec = DataSpec(**s)
        self.root = os.fspath(root)
        self.include_failed = bool(include_failed)
        self.window_stride = int(window_stride)
        self.full_horizon = bool(full_horizon)
        self.bev = bool(bev)
        self.neighbours = bool(neighbours)
        self.skip_perturbed = bool(skip_perturbed)
        self.max_open_files = int(max_open_files)
        if self.window_stride < 1:
            raise DataError(f"window_stride={window_stride} must be >= 1.")
        if verify not in VERIFY_MODES:
            raise DataError(f"verify={verify!r} is unknown; use one of {VERIFY_MODES}.")
        self._check_spec()
        self.roots = [self.root, *(os.fspath(r) for r in extra_roots or ())]
        if len(set(self.roots)) != len(self.roots):
            raise DataError(
                f"data.source.extra_roots repeats a dataset ({self.roots}): each root once."
            )
        self.manifests = [Manifest.load(r) for r in self.roots]
        self.manifest = self.manifests[0]
        for manifest in self.manifests:
            self._check_manifest(manifest)
        #: per root: True where it holds stored (relabelled) labels
        self.stored = [bool((m.collection or {}).get("relabel")) for m in self.manifests]
        self._records = {}
        for split in ("train", "val"):
            records = [
                (i, r)
                for i, m in enumerate(self.manifests)
                for r in m.episodes(split, include_failed=self.include_failed or self.stored[i])
            ]
            cap = max_episodes.get(split) if isinstance(max_episodes, Mapping) else max_episodes
            if cap is not None and len(records) > cap:
                keep = sorted(
                    records,
                    key=lambda e: hashlib.sha256(
                        f"{self.roots[e[0]] if e[0] else ''}{e[1].episode_id}".encode()
                    ).digest(),
                )[: int(cap)]
                records = sorted(keep, key=lambda e: (e[0], e[1].episode_id))
            self._records[split] = records
        self._window_caps = {"train": train_windows, "val": val_windows}
        if verify != "none":
            self._verify(deep=verify == "sha256")
        self.failed_excluded = (
            0
            if self.include_failed
            else sum(
                not r.success
                for i, m in enumerate(self.manifests)
                if not self.stored[i]
                for r in m.records.values()
            )
        )
        self._sizes = {split: len(self._windows(split)) for split in ("train", "val")}

    def _check_spec(self) -> None:
        """The widths this source produces are fixed by the schema: say so if spec differs."""
        fixed = {"image_channels": 3, "ego_dim": EGO_DIM, "goal_dim": GOAL_DIM}
        for key, want in fixed.items():
            if getattr(self.spec, key) != want:
                raise DataError(
                    f"The expert data provides {key}={want} (drivelab.schema); data.spec "
                    f"asks for {key}={getattr(self.spec, key)}: set data.spec.{key}: {want}."
                )
        if self.spec.stride < 1 or self.spec.history < 0 or self.spec.horizon < 1:
            raise DataError(
                f"data.spec needs stride >= 1, history >= 0 and horizon >= 1, got {self.spec}."
            )

    def _check_manifest(self, m: Manifest) -> None:
        """The dataset on disk must be what data.spec declares (sensor, image size, horizon)."""
        size = list(m.image_size) if self.spec.sensor == "topdown" else self._check_sensor(m)
        for key, have, want in (
            ("image_size", size, list(self.spec.image_size)),
            ("horizon", m.horizon, self.spec.horizon),
        ):
            if have != want:
                raise DataError(
                    f"The expert dataset {m.path} was collected with {key}={have}, but "
                    f"data.spec.{key}={want}: set data.spec.{key} to match, or collect a "
                    f"dataset with that {key} (`make collect`) into another data.source.root."
                )

    def _check_sensor(self, m: Manifest) -> list[int]:
        """``data.spec.sensor`` must be a camera this dataset recorded; fills
        ``spec.sensor_settings`` from the manifest (the checkpoint then carries them) and
        returns that camera's image size."""
        sensor = self.spec.sensor
        collection = m.collection or {}
        recorded = collection.get("sensors") or ["topdown"]
        if sensor not in recorded:
            root = self.root.rstrip("/")
            base = os.path.basename(root)
            scale = base[len("expert-") :] if base.startswith("expert-") else "<scale>"
            raise DataError(
                f"data.spec.sensor={sensor} but the dataset at {self.root} was collected with "
                f"collect.sensors={recorded} (no '{SENSORS[sensor]}' field). Collect a dataset "
                f"with that camera into its own directory, e.g. `make collect SCALE={scale} "
                f"ARGS=\"'+collect.sensors=[topdown,{sensor}]' data.root={root}-{sensor}\"`, "
                f"and train on it with data.root={root}-{sensor} +data.spec.sensor={sensor}; "
                f"the config groups `collect=front data=expert_front` do both for "
                f"data/expert-<scale>-front (docs/sensors.md)."
            )
        settings = collection.get(sensor)
        if not isinstance(settings, dict) or "size" not in settings:
            raise DataError(
                f"The manifest {m.path} lists sensor {sensor} but not its settings "
                f"(collection.{sensor}); collect the dataset again with drivelab.collect."
            )
        if self.spec.sensor_settings is not None and dict(self.spec.sensor_settings) != settings:
            raise DataError(
                f"This model's {sensor} camera {dict(self.spec.sensor_settings)} is not the "
                f"camera of the dataset at {self.root} ({settings}): evaluate it on a dataset "
                f"collected with its camera."
            )
        size = [int(v) for v in settings["size"]]
        if size != list(self.spec.image_size):
            raise DataError(
                f"The dataset at {self.root} recorded its {sensor} camera at size {size} "
                f"(collect.{sensor}.size), but data.spec.image_size={list(self.spec.image_size)}: "
                f"set data.spec.image_size={size} to train on it, or collect the camera at the "
                f"model's size (+collect.{sensor}.size=...) into another data.root."
            )
        self.spec = replace(self.spec, sensor_settings=dict(settings))
        return size

    def _verify(self, deep: bool) -> None:
        problems = []
        for records in self._records.values():
            for i, record in records:
                problem = self.manifests[i].problem(record, deep=deep)
                if problem is not None:
                    problems.append(problem)
        if problems:
            shown = "\n  ".join(problems[:5])
            more = f"\n  ... and {len(problems) - 5} more" if len(problems) > 5 else ""
            raise DataError(
                f"{len(problems)} expert shard(s) under {self.root} are broken:\n  "
                f"{shown}{more}\n{RECOLLECT}"
            )

    def shard_paths(self, split: str) -> list[str]:
        """The shard files of ``split``'s episodes, every root's, in window order."""
        return [os.path.join(self.roots[i], r.shard) for i, r in self._records[split]]

    def _windows(self, split: str) -> EpisodeWindows:
        if split not in self._records:
            raise DataError(f"Unknown split {split!r}; expected train or val.")
        return EpisodeWindows(self, self._records[split], self._window_caps[split])

    def dataset(self, split: str) -> EpisodeWindows:
        """The windows of ``split``; a DataError if it has none (training would be silent)."""
        windows = self._windows(split)
        if len(windows) == 0:
            m = self.manifest
            in_split = [r for r in m.records.values() if r.split == split]
            raise DataError(
                f"The expert dataset at {self.root} has no {split} windows: {len(in_split)} of "
                f"its {len(m.records)} episodes are in {split} (val_fraction="
                f"{m.val_fraction}, by a hash of the episode id), "
                f"{sum(not r.success for r in in_split)} of them failed"
                f"{' (excluded)' if not self.include_failed else ''}, and an episode needs "
                f"more than {WAYPOINT_STEPS * self.spec.horizon} steps to yield a window with "
                f"full_horizon. Collect more episodes (collect.episodes_per_scenario)."
            )
        return windows

    def chunks(self, split: str, length: int = 64, step: int | None = None):
        """The windows of ``split`` as chunks of consecutive frames (``data.batching=chunks``,
        :class:`drivelab.data.chunks.EpisodeChunks`): the same windows, labels and checks."""
        return EpisodeChunks(self.dataset(split), length=length, step=step)

    def describe(self) -> str:
        episodes = sum(len(r) for r in self._records.values())
        scenarios = sorted({r.scenario for rs in self._records.values() for _, r in rs})
        failed = (
            f"; {self.failed_excluded} failed episodes excluded" if self.failed_excluded else ""
        )
        return (
            f"expert data at {self.root}"
            f"{f' + {len(self.roots) - 1} more datasets' if len(self.roots) > 1 else ''}: "
            f"{self._sizes['train']} train / {self._sizes['val']} "
            f"val windows from {episodes} episodes (scenarios {', '.join(scenarios) or 'none'})"
            f"{failed}"
        )


class EpisodeWindows(Dataset):
    """The windows of one split. Holds paths and offsets only; frames are read per item."""

    def __init__(self, source: EpisodeSource, records: list, max_windows: int | None):
        """``records``: (root index into ``source.roots``, EpisodeRecord) of the split."""
        spec = source.spec
        self.spec = spec
        #: the step field the model's ``image`` is read from (data.spec.sensor)
        self.image_field = SENSORS[spec.sensor]
        self.root = source.root
        self.bev = source.bev
        self.neighbours = source.neighbours
        self.ego_weights = ego_weights(spec.ego_inputs)
        self.small_fields = SMALL_FIELDS + (("neighbours",) if self.neighbours else ())
        self.window_stride = source.window_stride
        self.max_open_files = source.max_open_files
        self.paths = [os.path.join(source.roots[i], r.shard) for i, r in records]
        self.episode_ids = [r.episode_id for _, r in records]
        self.scenarios = [r.scenario for _, r in records]
        #: per episode: its labels are stored (a relabelled dataset), not its own future
        self.stored = [source.stored[i] for i, _ in records]
        self.lengths = lengths = np.array([r.length for _, r in records], dtype=np.int64)
        usable = lengths - (WAYPOINT_STEPS * spec.horizon if source.full_horizon else 0)
        steps = [np.arange(0, max(int(n), 0), self.window_stride, dtype=np.int32) for n in usable]
        if source.skip_perturbed:
            steps = [
                st if self.stored[i] else self._clean(i, st, WAYPOINT_STEPS * spec.horizon)
                for i, st in enumerate(steps)
            ]
        steps = [
            self._labelled(i, source.full_horizon) if self.stored[i] else st
            for i, st in enumerate(steps)
        ]
        #: step t of every window, episode after episode (4 bytes a window)
        self.window_steps = np.concatenate(steps) if steps else np.zeros(0, np.int32)
        counts = np.array([len(st) for st in steps], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        total = int(self.offsets[-1])
        self.picks = None
        if max_windows is not None and total > int(max_windows):
            self.picks = np.linspace(0, total - 1, int(max_windows)).round().astype(np.int64)
        self._pid: int | None = None
        #: episode -> (open h5py.File, small arrays, h5py datasets looked up so far)
        self._open: OrderedDict[int, tuple[Any, dict[str, np.ndarray], dict]] = OrderedDict()

    def __len__(self) -> int:
        return int(len(self.picks) if self.picks is not None else self.offsets[-1])

    def locate(self, index: int) -> tuple[int, int]:
        """(episode number in this split, step t) of window ``index``."""
        if not 0 <= index < len(self):
            raise IndexError(index)
        flat = int(self.picks[index]) if self.picks is not None else index
        episode = int(np.searchsorted(self.offsets, flat, side="right")) - 1
        return episode, int(self.window_steps[flat])

    def table(self) -> tuple[np.ndarray, np.ndarray]:
        """(episode number, step t) of every window, in index order: what chunks are cut from."""
        flat = self.picks if self.picks is not None else np.arange(int(self.offsets[-1]))
        episode = np.searchsorted(self.offsets, flat, side="right") - 1
        return episode.astype(np.int64), self.window_steps[flat].astype(np.int64)

    def _labelled(self, episode: int, full_horizon: bool) -> np.ndarray:
        """The steps of a relabelled episode that carry the expert's stored label (with
        ``full_horizon``: a whole label, every waypoint real)."""
        path = self.paths[episode]
        try:
            with open_shard(path) as h5:
                labelled = np.asarray(h5["labelled"][...], dtype=bool)
                mask = np.asarray(h5["label_mask"][...], dtype=bool)
        except (OSError, KeyError) as exc:
            raise DataError(
                f"Shard {path} is in a relabelled dataset (collection.relabel) but has no "
                f"readable stored labels ({exc!r}): run the DAgger round again "
                f"(python -m drivelab.dagger resumes and redoes the episodes it is missing)."
            ) from exc
        keep = labelled & mask.all(axis=1) if full_horizon else labelled & mask.any(axis=1)
        return np.flatnonzero(keep).astype(np.int32)

    def _clean(self, episode: int, steps: np.ndarray, horizon: int) -> np.ndarray:
        """``steps`` whose actions t .. t + horizon - 1 were all the expert's own."""
        if len(steps) == 0:
            return steps
        path = self.paths[episode]
        try:
            with open_shard(path) as h5:
                perturbed = np.asarray(h5["perturbed"][...], dtype=bool)
        except (OSError, KeyError) as exc:
            raise DataError(
                f"Shard {path} has no readable 'perturbed' steps ({exc!r}). {RECOLLECT}"
            ) from exc
        if not perturbed.any():
            return steps
        count = np.concatenate([[0], np.cumsum(perturbed)])
        end = np.minimum(steps + horizon, len(perturbed))
        return steps[count[end] - count[steps] == 0]

    def __getstate__(self) -> dict[str, Any]:
        """Pickled for spawned workers without open handles (each process opens its own)."""
        state = self.__dict__.copy()
        state["_pid"], state["_open"] = None, OrderedDict()
        return state

    def _episode(self, episode: int) -> tuple[Any, dict[str, np.ndarray], dict]:
        """(open h5py file, small per-step arrays, dataset cache) of an episode, for this
        process only (an LRU of ``max_open_files``)."""
        pid = os.getpid()
        if self._pid != pid:  # forked or first use: never reuse a parent's HDF5 handles
            self._pid, self._open = pid, OrderedDict()
        if episode in self._open:
            self._open.move_to_end(episode)
            return self._open[episode]
        path = self.paths[episode]
        h5 = open_shard(path, rdcc_nbytes=128 * 1024)
        try:  # the full structure check ran at construction (verify=); here only what is read
            h, w = self.spec.image_size
            image = h5[self.image_field]
            if image.shape[1:] != (3, h, w):
                raise DataError(
                    f"Shard {path} has '{self.image_field}' frames {image.shape[1:]}, data.spec "
                    f"expects (3, {h}, {w}). {RECOLLECT}"
                )
            fields = self.small_fields + (STORED_LABELS if self.stored[episode] else ())
            small = {name: h5[name][...] for name in fields}
            if any(len(v) != self.lengths[episode] for v in small.values()):
                raise DataError(
                    f"Shard {path} does not hold the {self.lengths[episode]} steps "
                    f"the manifest lists. {RECOLLECT}"
                )
        except (OSError, KeyError) as exc:
            h5.close()
            raise DataError(f"Shard {path} is unreadable ({exc!r}). {RECOLLECT}") from exc
        except BaseException:
            h5.close()
            raise
        self._open[episode] = (h5, small, {self.image_field: image})
        while len(self._open) > self.max_open_files:
            old = self._open.popitem(last=False)[1][0]
            old.close()
        return self._open[episode]

    def _frames(
        self, entry: tuple[Any, dict, dict], name: str, steps: list[int], path: str
    ) -> np.ndarray:
        """Frames at ``steps`` as uint8, one read per step (h5py's fancy indexing and
        ``read_direct`` are 2-5x slower per frame); the dataset object is cached per file.
        ``name="image"`` reads the model's image: the field of ``data.spec.sensor``."""
        if name == "image":
            name = self.image_field
        h5, _, cache = entry
        ds = cache.get(name)
        if ds is None:
            ds = cache[name] = h5[name]
        try:
            return np.stack([ds[step] for step in steps])
        except OSError as exc:
            raise DataError(f"Shard {path}: '{name}' does not decode ({exc}). {RECOLLECT}") from exc

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        episode, t = self.locate(index)
        entry = self._episode(episode)
        small = entry[1]
        path = self.paths[episode]
        spec = self.spec
        k, h, w = spec.history, *spec.image_size
        hist_steps = t - spec.stride * np.arange(k, 0, -1)  # oldest first
        mask = hist_steps >= 0
        real = [int(s) for s in hist_steps[mask]]
        frames = self._frames(entry, "image", [*real, t], path)
        history_image = np.zeros((k, 3, h, w), dtype=np.float32)
        history_image[mask] = frames[:-1] / np.float32(255.0)
        history_ego = np.zeros((k, EGO_DIM), dtype=np.float32)
        history_ego[mask] = small["ego"][hist_steps[mask]] * self.ego_weights
        ego, goal = ego_goal_vectors(
            small["ego"][t], small["command"][t], small["goal_xy"][t], spec.ego_inputs
        )
        future, waypoints, waypoint_mask = waypoint_labels(small["pose"], t, spec.horizon)
        if self.stored[episode]:  # the expert's label from this state (drivelab.sim.relabel)
            waypoints = small["label_waypoints"][t].astype(np.float32)
            waypoint_mask = small["label_mask"][t].astype(bool)
        past, past_mask = episode_past_states(small["pose"], small["ego"], t)
        window = {
            "image": torch.from_numpy(frames[-1]).float().div_(255.0),
            "ego": torch.from_numpy(ego),
            "goal": torch.from_numpy(goal),
            "history_image": torch.from_numpy(history_image),
            "history_ego": torch.from_numpy(history_ego),
            "history_mask": torch.from_numpy(mask),
            "waypoints": torch.from_numpy(waypoints),
            "waypoint_mask": torch.from_numpy(waypoint_mask),
            "action": torch.from_numpy(small["action"][t].copy()),
            "ego_past": torch.from_numpy(past),
            "ego_past_mask": torch.from_numpy(past_mask),
        }
        if self.neighbours:
            window.update(self._neighbour_futures(small, t, future, waypoint_mask))
        if self.bev:
            window["bev"] = (
                torch.from_numpy(self._frames(entry, "bev", [t], path)[0]).float().div_(255.0)
            )
        return window

    @staticmethod
    def _neighbour_futures(
        small: dict[str, np.ndarray], t: int, future: np.ndarray, inside: np.ndarray
    ) -> dict[str, torch.Tensor]:
        """The neighbour log at steps ``future`` ``[H]`` in the ego frame of ``t`` (module
        docstring): the logged boxes a predicted trajectory is checked against."""
        log = small["neighbours"]  # [T, M, 7]: present, x, y, vx, vy, heading, length (world)
        pose = small["pose"]
        m, h = log.shape[1], len(future)
        xy = np.zeros((m, h, 2), dtype=np.float32)
        heading = np.zeros((m, h), dtype=np.float32)
        size = np.zeros((m, h, 2), dtype=np.float32)
        mask = np.zeros((m, h), dtype=bool)
        steps = future[inside]
        if m and len(steps):
            rows = log[steps].transpose(1, 0, 2).astype(np.float64)  # [M, h_in, 7]
            present = rows[..., 0] > 0.5
            ego_heading = float(pose[t, 2])
            local = world_to_ego(rows[..., 1:3], pose[t, :2], ego_heading)
            rel = -((rows[..., 5] - ego_heading + np.pi) % (2 * np.pi) - np.pi)  # + = left
            xy[:, inside] = np.where(present[..., None], local, 0.0)
            heading[:, inside] = np.where(present, rel, 0.0)
            size[:, inside, 0] = np.where(present, rows[..., 6], 0.0)
            size[:, inside, 1] = np.where(present, DEFAULT_WIDTH, 0.0)
            mask[:, inside] = present
        return {
            "neighbours_xy": torch.from_numpy(xy),
            "neighbours_mask": torch.from_numpy(mask),
            "neighbours_heading": torch.from_numpy(heading),
            "neighbours_size": torch.from_numpy(size),
        }
