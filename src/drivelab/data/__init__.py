"""Data: the DataModule that serves windows and chunks, episodes on disk, and data sources.

``DrivingDataModule`` is imported lazily: collection and evaluation workers import
``drivelab.schema`` and ``drivelab.data.shards`` without paying for Lightning.
"""

from drivelab.schema import WINDOW_FIELDS

__all__ = ["DrivingDataModule", "WINDOW_FIELDS"]


def __getattr__(name: str):
    if name == "DrivingDataModule":
        # lazy (import cost): collection/evaluation workers import drivelab.data.* without Lightning
        from drivelab.data.datamodule import DrivingDataModule

        return DrivingDataModule
    raise AttributeError(f"module 'drivelab.data' has no attribute {name!r}")
