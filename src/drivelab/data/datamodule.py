"""LightningDataModule serving training windows from any source (synthetic, on-disk shards).

A *source* is any object with ``spec`` (a :class:`drivelab.contracts.DataSpec`),
``dataset(split) -> torch Dataset`` of window dicts (schema in :mod:`drivelab.schema`)
and ``describe() -> str``; a source of episodes also has ``chunks(split, length, step)``
(:mod:`drivelab.data.chunks`). Hydra instantiates the source from ``data.source``.

``batching``: ``windows`` (one window per item, its K1 + 1 frames each) or ``chunks`` (contiguous
pieces of episodes, every frame once, the windows inside them; ``data.chunks``). Either way
``batch_size`` counts windows and an epoch shows every window of the split once.

A source with ``batch_sampler(split, batch_size, seed, rank, world_size)`` (the dataset
mixture, :class:`drivelab.data.mixture.MixtureSource`) composes its own train batches with
``batching: windows`` (its sampler's epoch then follows its own rule); val keeps the plain
loader, and chunk batching is refused for it.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import lightning as L
import torch
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler

from drivelab.contracts import DataSpec
from drivelab.data.chunks import ChunkBatchSampler, ChunkOrder, collate_chunks
from drivelab.errors import DataError

BATCHINGS = ("windows", "chunks")


class DrivingDataModule(L.LightningDataModule):
    """Train/val DataLoaders over a window source. Shuffling is a function of (seed, epoch)
    in every batching, so runs repeat and a resumed run sees the batches an uninterrupted
    one would."""

    def __init__(
        self,
        source: Any,
        batch_size: int = 32,
        num_workers: int = 0,
        seed: int = 0,
        spec: Any = None,
        root: Any = None,
        batching: str = "windows",
        chunks: Any = None,
    ):
        """``spec``: the widths declared in ``data.spec`` (what model YAMLs interpolate);
        ``root``: where on-disk data lives (read by the collector; the source interpolates it);
        ``batching``: windows | chunks; ``chunks``: ``{length, step}`` for chunk batches.
        """
        super().__init__()
        self.source = source
        self.batch_size = int(batch_size)
        self.num_workers = int(num_workers)
        self.seed = int(seed)
        self._datasets: dict[str, Any] = {}
        if batching not in BATCHINGS:
            raise DataError(f"data.batching={batching!r} is unknown; use one of {BATCHINGS}.")
        self.batching = batching
        self.chunks = dict(chunks or {})
        unknown = set(self.chunks) - {"length", "step"}
        if unknown:
            raise DataError(
                f"data.chunks has unknown keys {sorted(unknown)}; it takes length "
                f"(windows per chunk) and step (control steps between frames)."
            )
        if batching == "chunks" and callable(getattr(source, "batch_sampler", None)):
            raise DataError(
                f"data.batching=chunks cannot serve {self.describe()}: a mixture of sources "
                f"draws its own batches of windows (its per-source shares, "
                f"drivelab.data.mixture): set data.batching=windows."
            )
        if batching == "chunks" and not callable(getattr(source, "chunks", None)):
            raise DataError(
                f"data.batching=chunks needs a source of episodes, but {self.describe()} yields "
                f"independent windows: set data.batching=windows for it."
            )
        if spec is not None:
            self._check_declared(spec)

    def _check_declared(self, declared: Any) -> None:
        """``data.spec`` (what the model YAML interpolates) must equal what the source yields."""
        actual = asdict(self.source.spec)
        for key, value in dict(declared).items():
            if key not in actual:
                raise DataError(f"data.spec has an unknown key '{key}'; known: {list(actual)}.")
            want = value
            if isinstance(actual[key], tuple):
                want = (value, value) if isinstance(value, int) else tuple(value)
            if actual[key] != want:
                raise DataError(
                    f"data.spec.{key}={value} but the data source ({self.describe()}) provides "
                    f"{key}={actual[key]}: make data.spec match the data on disk."
                )

    @property
    def spec(self) -> DataSpec:
        return self.source.spec

    def describe(self) -> str:
        text = self.source.describe()
        if self.batching == "chunks" and "train" in self._datasets:
            text += f"; chunk batches: {self._datasets['train'].describe()}"
        return text

    def setup(self, stage: str | None = None) -> None:
        for split in ("train", "val"):
            if split not in self._datasets:
                self._datasets[split] = (
                    self.source.chunks(split, **self.chunk_args())
                    if self.batching == "chunks"
                    else self.source.dataset(split)
                )

    def chunk_args(self) -> dict[str, Any]:
        """``data.chunks`` with its defaults: length null = min(64, batch_size) windows."""
        length = self.chunks.get("length") or min(64, self.batch_size)
        return {"length": int(length), "step": self.chunks.get("step")}

    def _ranks(self) -> tuple[int, int]:
        """(rank, world size) of this process under a distributed trainer, else (0, 1).

        The data is split across processes here (conf/trainer/ddp.yaml turns Lightning's own
        sampler replacement off), so both batchings give every rank the same batch count."""
        trainer = getattr(self, "trainer", None)
        if trainer is None or int(getattr(trainer, "world_size", 1)) <= 1:
            return 0, 1
        return int(trainer.global_rank), int(trainer.world_size)

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        self.setup()
        rank, world = self._ranks()
        dataset = self._datasets[split]
        common = dict(num_workers=self.num_workers, persistent_workers=self.num_workers > 0)
        if self.batching == "chunks":
            order = ChunkOrder(len(dataset), shuffle=shuffle, seed=self.seed)
            sampler = ChunkBatchSampler(
                order, dataset.window_counts, self.batch_size, rank=rank, world_size=world
            )
            return DataLoader(dataset, batch_sampler=sampler, collate_fn=collate_chunks, **common)
        if split == "train" and callable(getattr(self.source, "batch_sampler", None)):
            # a source that composes its own batches (drivelab.data.mixture: per-source
            # shares); it splits them across ranks itself. Lightning does not reach its
            # set_epoch (it looks at batch_sampler.sampler) and each iter moves it on one
            # epoch, so it starts at the epoch training starts at (a resumed run's)
            sampler = self.source.batch_sampler(
                split, self.batch_size, self.seed, rank=rank, world_size=world
            )
            sampler.set_epoch(self._start_epoch())
            return DataLoader(dataset, batch_sampler=sampler, **common)
        # DistributedSampler on one process too: its order is a function of (seed, epoch)
        # (Lightning calls set_epoch), so a run resumed at epoch k shuffles as an
        # uninterrupted one, which a generator seeded once per DataLoader would not
        if split == "train":
            order = _ResumingSampler(
                dataset, world, rank, shuffle, self.seed, self.batch_size, self._batches_done
            )
            order.set_epoch(self._start_epoch())  # workers draw indices before Lightning's call
        else:
            order = DistributedSampler(
                dataset, num_replicas=world, rank=rank, shuffle=shuffle, seed=self.seed
            )
        return DataLoader(
            dataset,
            batch_size=self.batch_size,
            sampler=order,
            generator=torch.Generator().manual_seed(self.seed),
            **common,
        )

    def _start_epoch(self) -> int:
        """The epoch the trainer's next (or resumed) epoch has: what it passes to set_epoch."""
        trainer = getattr(self, "trainer", None)
        if trainer is None:
            return 0
        return int(trainer.fit_loop.epoch_progress.current.processed)

    def _batches_done(self) -> int:
        """Batches of the current training epoch the trainer already counts as trained: 0 at
        an epoch's start, k in an epoch resumed from a checkpoint saved mid-epoch (Lightning's
        SLURM requeue saves wherever SIGUSR1 lands). Lightning restores that count but starts
        a plain DataLoader's epoch over, so without the skip a resumed epoch trains its first
        k batches twice and never its last k. The count is Lightning's own after its restart
        (``batch_progress.current.ready``; a batch whose optimiser step had not run is
        trained again), computed from the restored counters as well, which is what a loader
        with workers sees (they draw indices when Lightning creates the iterator)."""
        trainer = getattr(self, "trainer", None)
        if trainer is None or trainer.state.fn != "fit" or trainer.state.status != "running":
            return 0
        now = trainer.fit_loop.epoch_loop.batch_progress.current
        return now.completed + int(now.ready == now.started == now.processed == now.completed + 1)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)


class _ResumingSampler(DistributedSampler):
    """The train split's (seed, epoch) order without the batches already trained in the
    current epoch (``batches_done()``, :meth:`DrivingDataModule._batches_done`): a resumed
    epoch goes on where the interrupted one stopped. ``len`` stays the whole epoch's (what
    Lightning counts the epoch's batches against); a count that covers the whole epoch (a
    save after its last step: Lightning goes on with the next epoch) skips nothing."""

    def __init__(self, dataset, world, rank, shuffle, seed, batch_size, batches_done):
        super().__init__(
            dataset, num_replicas=world, rank=rank, shuffle=shuffle, seed=seed, drop_last=False
        )
        self.batch_size = int(batch_size)
        self.batches_done = batches_done

    def __iter__(self):
        indices = list(super().__iter__())
        skip = self.batches_done() * self.batch_size
        return iter(indices[skip:] if skip < len(indices) else indices)
