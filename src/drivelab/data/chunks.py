"""Chunk batches (``data.batching=chunks``): windows cut from contiguous pieces of episodes, so
every frame is encoded once however many windows read it. Schema: ``CHUNK_FIELDS`` and
``CHUNK_WINDOW_FIELDS`` in :mod:`drivelab.schema`.

**Plan.** The windows are exactly those of window batching (:class:`EpisodeWindows`: the same
filters, caps and labels). They are grouped by episode and by phase ``t mod step``
(``data.chunks.step``, the history stride by default), so a window's K1 history frames
``t - stride*k`` are frames of its own group; each group, in time order, is cut into chunks of
at most ``length`` windows. A chunk's frames run ``step`` apart from ``K1*stride`` steps before
its first window (no earlier than the episode's first frame of that phase) to its last window,
so every window is in exactly one chunk, and a chunk that starts at the episode start holds
no frame that is only history. Frames per trained window: 1 + (prefix + frames of steps that
are not windows) / windows: the data decides the second part (collection noise removes the
windows whose label horizon is perturbed, :mod:`drivelab.sim.noise`, but their frames remain
history), the chunk length the first.

**Batches** are counted in windows: :class:`ChunkBatchSampler` packs a seeded, per-epoch
shuffled order of the chunks into ``ceil(windows / batch_size)`` batches of about
``batch_size`` windows each (each chunk into the least-filled batch so far), so an epoch
still shows every window exactly once, in as many optimiser steps as window batching, and a
batch spans about ``batch_size / length`` or more chunks. ``step = stride`` makes neighbouring
windows of one chunk 0.5 s apart (at stride 5), not 0.1 s: a batch of W windows then covers
five times the driving a step-1 chunk would.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from drivelab.data.labels import episode_past_states, waypoint_labels
from drivelab.errors import DataError
from drivelab.schema import COMMANDS, GOAL_DIM, GOAL_SCALE, PAST_FIELDS, WAYPOINT_STEPS

#: per-step fields every chunk carries beside its frames (CHUNK_FIELDS)
STEP_ARRAYS = ("ego", "goal", "action", "action_interval", "pose", "perturbed")


def interval_actions(action: np.ndarray, steps: np.ndarray, step: int) -> np.ndarray:
    """``[n,2]``: the mean expert action over control steps ``s .. s+step-1`` of each frame
    step ``s`` (the episode's last steps: what is left), i.e. the action between a chunk
    frame and the next one (a world model's a_t at the chunk's frame rate)."""
    action = np.asarray(action, dtype=np.float64)
    csum = np.concatenate([np.zeros((1, action.shape[1])), np.cumsum(action, axis=0)])
    start = np.asarray(steps, dtype=np.int64)
    end = np.minimum(start + int(step), len(action))
    count = np.maximum(end - start, 1)[:, None]
    return ((csum[end] - csum[start]) / count).astype(np.float32)


def plan_chunks(
    episode: np.ndarray, step_t: np.ndarray, length: int, frame_step: int, reach: int
) -> list[tuple[int, int, int, np.ndarray]]:
    """``(episode, first frame step, frames, window steps)`` of every chunk (module docstring).

    ``episode``, ``step_t``: the windows; ``reach``: K1 * stride, how far back a window reads.
    """
    if length < 1 or frame_step < 1:
        raise DataError(
            f"data.chunks needs length >= 1 and step >= 1, got length={length}, step={frame_step}."
        )
    if len(episode) == 0:
        return []
    order = np.lexsort((step_t, step_t % frame_step, episode))
    e, t = episode[order], step_t[order]
    phase = t % frame_step
    new = np.ones(len(e), dtype=bool)
    new[1:] = (e[1:] != e[:-1]) | (phase[1:] != phase[:-1])
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], len(e))
    chunks = []
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        for c0 in range(a, b, length):
            ts = t[c0 : min(c0 + length, b)]
            first = max(int(ts[0]) - reach, int(ts[0]) % frame_step)
            frames = (int(ts[-1]) - first) // frame_step + 1
            chunks.append((int(e[a]), first, frames, ts.copy()))
    return chunks


def goal_vectors(command: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
    """``[T] command``, ``[T,2] goal_xy`` -> the model's goal vectors ``[T,G]``: one-hot over
    COMMANDS + goal_xy / GOAL_SCALE (:func:`drivelab.schema.ego_goal_vectors`, per step)."""
    goal = np.zeros((len(command), GOAL_DIM), dtype=np.float32)
    goal[np.arange(len(command)), np.asarray(command, dtype=np.int64)] = 1.0
    goal[:, len(COMMANDS) :] = np.asarray(goal_xy, dtype=np.float32) / np.float32(GOAL_SCALE)
    return goal


class EpisodeChunks(Dataset):
    """The chunks of one split (module docstring); item ``i`` is chunk ``i`` as numpy arrays.

    ``windows``: the split's :class:`drivelab.data.episodes.EpisodeWindows` (its windows,
    labels and HDF5 handles are reused); ``length``: windows per chunk at most; ``step``:
    control steps between a chunk's frames (must divide the history stride).
    """

    def __init__(self, windows: Any, length: int = 64, step: int | None = None):

        spec = windows.spec
        self.windows, self.spec = windows, spec
        self.step = int(step or spec.stride)
        self.length = int(length)
        if spec.history and spec.stride % self.step:
            raise DataError(
                f"data.chunks.step={self.step} must divide the history stride "
                f"data.spec.stride={spec.stride}, so that every history frame of a window is a "
                f"frame of its chunk: use step={spec.stride} (the default) or a divisor of it."
            )
        self._labels = waypoint_labels
        episode, steps = windows.table()
        self.chunks = plan_chunks(
            episode, steps, self.length, self.step, spec.history * spec.stride
        )
        self.window_counts = np.array([len(c[3]) for c in self.chunks], dtype=np.int64)
        self.frame_counts = np.array([c[2] for c in self.chunks], dtype=np.int64)

    def __len__(self) -> int:
        return len(self.chunks)

    @property
    def num_windows(self) -> int:
        return int(self.window_counts.sum())

    def frames_per_window(self) -> float:
        """Frames the chunks hold per window (what a history model encodes per window)."""
        return float(self.frame_counts.sum() / max(self.num_windows, 1))

    def describe(self) -> str:
        return (
            f"{len(self)} chunks of <= {self.length} windows, frames {self.step} steps "
            f"apart, {self.frames_per_window():.2f} frames per window"
        )

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        episode, first, n, ts = self.chunks[index]
        ds, spec = self.windows, self.spec
        entry = ds._episode(episode)
        small = entry[1]
        steps = first + self.step * np.arange(n)
        out: dict[str, Any] = {
            "image": ds._frames(entry, "image", steps.tolist(), ds.paths[episode]),
            "ego": small["ego"][steps] * ds.ego_weights,
            "goal": goal_vectors(small["command"][steps], small["goal_xy"][steps]),
            "action": small["action"][steps].astype(np.float32),
            "action_interval": interval_actions(small["action"], steps, self.step),
            "pose": small["pose"][steps].astype(np.float32),
            "perturbed": small["perturbed"][steps].astype(bool),
            "step": steps.astype(np.int64),
            "episode": episode,
        }
        if ds.bev:
            out["bev"] = ds._frames(entry, "bev", steps.tolist(), ds.paths[episode])
        if ds.neighbours:
            out["neighbours"] = small["neighbours"][steps].astype(np.float32)
        k = spec.history
        hist = ts[:, None] - spec.stride * np.arange(k, 0, -1)[None, :]  # oldest first
        hmask = hist >= 0
        out["window_pos"] = (ts - first) // self.step
        out["history_pos"] = np.where(hmask, (hist - first) // self.step, -1)
        out["history_mask"] = hmask
        if ds.stored[episode]:  # a relabelled episode: the expert's stored labels
            out["waypoints"] = small["label_waypoints"][ts].astype(np.float32)
            out["waypoint_mask"] = small["label_mask"][ts].astype(bool)
        else:
            out["waypoints"], out["waypoint_mask"] = self._window_labels(small["pose"], ts)
        out["ego_past"], out["ego_past_mask"] = episode_past_states(
            small["pose"], small["ego"], np.asarray(ts)
        )
        return out

    def _window_labels(self, pose: np.ndarray, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Waypoints ``[W,H,2]`` and mask of the windows at ``ts``: the window rule
        (:func:`drivelab.data.episodes.waypoint_labels`), in one array operation per chunk."""
        h = self.spec.horizon
        future = ts[:, None] + WAYPOINT_STEPS * np.arange(1, h + 1)[None, :]
        mask = future < len(pose)
        if mask.all():  # world_to_ego's rotation (x forward, y left), one origin per window
            origin = pose[ts].astype(np.float64)
            d = pose[future, :2].astype(np.float64) - origin[:, None, :2]
            c, s = np.cos(origin[:, 2])[:, None], np.sin(origin[:, 2])[:, None]
            ego = np.stack([c * d[..., 0] + s * d[..., 1], s * d[..., 0] - c * d[..., 1]], -1)
            return ego.astype(np.float32), mask
        labels = [self._labels(pose, int(t), h)[1:] for t in ts]  # padding past the end
        return (
            np.stack([w for w, _ in labels]).astype(np.float32),
            np.stack([m for _, m in labels]),
        )


def collate_chunks(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Chunks -> one batch: ``chunk`` fields padded to ``[C, L]`` (CHUNK_FIELDS) and the
    windows at top level with flat frame indices ``c * L + j`` (CHUNK_WINDOW_FIELDS)."""
    if not items:
        raise DataError("collate_chunks got an empty batch.")
    c, big = len(items), max(len(it["step"]) for it in items)
    chunk: dict[str, torch.Tensor] = {
        "mask": torch.zeros(c, big, dtype=torch.bool),
        "step": torch.full((c, big), -1, dtype=torch.int64),
        "episode": torch.tensor([int(it["episode"]) for it in items], dtype=torch.int64),
    }

    def padded(name: str, dtype: torch.dtype) -> torch.Tensor:
        # empty, not zeros: the real frames are written below and only the padding is zeroed
        # (zero-filling whole frame tensors was a third of the loader's time)
        return torch.empty(c, big, *items[0][name].shape[1:], dtype=dtype)

    # frames stay uint8 (a quarter of the memory; the consumer divides the frames it reads by
    # 255, drivelab.model.DrivingModel.encode_chunks), as replay buffers store images
    frames = {"image": padded("image", torch.uint8)}
    if "bev" in items[0]:
        frames["bev"] = padded("bev", torch.uint8)
    arrays = {
        name: padded(name, torch.bool if name == "perturbed" else torch.float32)
        for name in (*STEP_ARRAYS, *(("neighbours",) if "neighbours" in items[0] else ()))
    }
    window_index, history_index = [], []
    for i, it in enumerate(items):
        n = len(it["step"])
        chunk["mask"][i, :n] = True
        chunk["step"][i, :n] = torch.from_numpy(it["step"])
        for name, dst in frames.items():
            dst[i, :n] = torch.from_numpy(it[name])
            dst[i, n:] = 0
        for name, dst in arrays.items():
            dst[i, :n] = torch.from_numpy(np.ascontiguousarray(it[name]))
            dst[i, n:] = 0
        window_index.append(i * big + it["window_pos"])
        history_index.append(np.where(it["history_mask"], i * big + it["history_pos"], 0))
    chunk.update(frames)
    chunk.update(arrays)
    chunk["first"] = chunk["step"] == 0
    w_index = torch.from_numpy(np.concatenate(window_index)).long()
    batch = {
        "chunk": chunk,
        "window_index": w_index,
        "history_index": torch.from_numpy(np.concatenate(history_index)).long(),
        "history_mask": torch.from_numpy(np.concatenate([it["history_mask"] for it in items])),
        "waypoints": torch.from_numpy(np.concatenate([it["waypoints"] for it in items])),
        "waypoint_mask": torch.from_numpy(np.concatenate([it["waypoint_mask"] for it in items])),
    }
    for name in PAST_FIELDS:  # every drivelab chunk source has them
        if name in items[0]:
            batch[name] = torch.from_numpy(np.concatenate([it[name] for it in items]))
    for name in ("ego", "goal", "action"):  # the window's own step, as window batches carry
        batch[name] = chunk[name].flatten(0, 1)[w_index]
    return batch


class ChunkOrder(Sampler[int]):
    """The order chunks are packed in: a permutation drawn from ``(seed, epoch)`` (Lightning
    calls :meth:`set_epoch`), or ``0..n-1`` without ``shuffle``."""

    def __init__(self, n: int, shuffle: bool, seed: int = 0):
        self.n, self.shuffle, self.seed, self.epoch = int(n), bool(shuffle), int(seed), 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.n

    def __iter__(self) -> Iterator[int]:
        if not self.shuffle:
            return iter(range(self.n))
        gen = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        return iter(torch.randperm(self.n, generator=gen).tolist())


class ChunkBatchSampler(Sampler[list[int]]):
    """Lists of chunk indices, about ``batch_size`` windows each (module docstring).

    ``sampler`` gives the order (:class:`ChunkOrder`, its ``set_epoch`` reaches it as for
    torch's BatchSampler); ``windows[i]``: windows of chunk i. Under DDP every rank gets the
    same number of batches (``rank``, ``world_size``; the batch count is rounded up to a
    multiple of ``world_size``).
    """

    def __init__(
        self,
        sampler: ChunkOrder,
        windows: Sequence[int],
        batch_size: int,
        rank: int = 0,
        world_size: int = 1,
    ):
        self.sampler = sampler
        self.windows = np.asarray(windows, dtype=np.int64)
        self.batch_size, self.rank, self.world_size = int(batch_size), int(rank), int(world_size)
        if self.batch_size < 1:
            raise DataError(f"data.batch_size={batch_size} must be >= 1 (windows per batch).")
        if len(self.windows) and self.windows.max() > self.batch_size:
            raise DataError(
                f"A chunk holds {int(self.windows.max())} windows but a batch only "
                f"data.batch_size={self.batch_size}: set data.chunks.length <= data.batch_size."
            )
        bins = math.ceil(int(self.windows.sum()) / self.batch_size)
        self.bins = math.ceil(bins / self.world_size) * self.world_size
        if self.bins > len(self.windows):
            raise DataError(
                f"{len(self.windows)} chunks cannot fill {self.bins} batches for "
                f"{self.world_size} processes: use fewer processes or shorter chunks "
                f"(data.chunks.length)."
            )

    def __len__(self) -> int:
        return self.bins // self.world_size

    def pack(self, order: Sequence[int]) -> list[list[int]]:
        """Each chunk of ``order`` into the least-filled batch so far (ties: lowest index)."""
        heap = [(0, b) for b in range(self.bins)]
        out: list[list[int]] = [[] for _ in range(self.bins)]
        for i in order:
            load, b = heapq.heappop(heap)
            out[b].append(int(i))
            heapq.heappush(heap, (load + int(self.windows[i]), b))
        return out

    def __iter__(self) -> Iterator[list[int]]:
        batches = self.pack(list(self.sampler))
        return iter(batches[self.rank :: self.world_size])
