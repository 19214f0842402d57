"""Data: the window schema, the DataModule that serves windows, and data sources."""

from drivelab.data.datamodule import DrivingDataModule
from drivelab.data.schema import WINDOW_FIELDS

__all__ = ["DrivingDataModule", "WINDOW_FIELDS"]
