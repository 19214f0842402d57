"""LightningDataModule serving training windows from any source (synthetic, on-disk shards).

A *source* is any object with ``spec`` (a :class:`drivelab.contracts.DataSpec`),
``dataset(split) -> torch Dataset`` of window dicts (schema in :mod:`drivelab.data.schema`)
and ``describe() -> str``. Hydra instantiates the source from ``data.source``.
"""

from __future__ import annotations

from typing import Any

import lightning as L
import torch
from torch.utils.data import DataLoader

from drivelab.contracts import DataSpec


class DrivingDataModule(L.LightningDataModule):
    """Train/val DataLoaders over a window source; seeded shuffling for repeatable runs."""

    def __init__(
        self,
        source: Any,
        batch_size: int = 32,
        num_workers: int = 0,
        seed: int = 0,
        spec: Any = None,
        root: Any = None,
    ):
        """``spec``: the widths declared in ``data.spec`` (what model YAMLs interpolate);
        ``root``: where on-disk data lives (read by the collector; the source interpolates it).
        """
        super().__init__()
        self.source = source
        self.batch_size = int(batch_size)
        self.num_workers = int(num_workers)
        self.seed = int(seed)
        self._datasets: dict[str, Any] = {}
        if spec is not None:
            self._check_declared(spec)

    def _check_declared(self, declared: Any) -> None:
        """``data.spec`` (what the model YAML interpolates) must equal what the source yields."""
        from dataclasses import asdict

        from drivelab.errors import DataError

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
        return self.source.describe()

    def setup(self, stage: str | None = None) -> None:
        for split in ("train", "val"):
            if split not in self._datasets:
                self._datasets[split] = self.source.dataset(split)

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        self.setup()
        generator = torch.Generator().manual_seed(self.seed)
        return DataLoader(
            self._datasets[split],
            batch_size=self.batch_size,
            shuffle=shuffle,
            num_workers=self.num_workers,
            generator=generator,
            persistent_workers=self.num_workers > 0,
            drop_last=False,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)
