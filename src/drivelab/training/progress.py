"""The progress bar of drivelab's trainers: Lightning's Rich bar, updated by time, not by batch.

Lightning's ``RichProgressBar`` updates its bar and metrics at every batch end (and redraws up
to ``refresh_rate`` times a second from a thread). On a CPU step of 20-30 ms that per-batch
work is about 1 % of the step (``python -m bench.lightning_overhead``, docs/performance.md),
so this subclass skips a batch's update while the last one is younger than
1 / ``refresh_rate`` seconds; an epoch's last batch always updates. What the bar shows is
unchanged, at most ``refresh_rate`` times a second.
"""

from __future__ import annotations

import time
from typing import Any

from lightning.pytorch.callbacks import RichProgressBar as _RichProgressBar


class RichProgressBar(_RichProgressBar):
    """``RichProgressBar`` whose batch hooks update at most ``refresh_rate`` times a second."""

    def __init__(self, refresh_rate: int = 4, **kwargs: Any):
        super().__init__(refresh_rate=refresh_rate, **kwargs)
        self._last_update = float("-inf")

    def _due(self, batch_idx: int, total: float) -> bool:
        """Whether this batch updates the bar: 1 / refresh_rate s after the last, or the last."""
        now = time.monotonic()
        if batch_idx + 1 >= total or now - self._last_update >= 1.0 / max(self.refresh_rate, 1):
            self._last_update = now
            return True
        return False

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if self.is_disabled:  # ranks other than 0 draw no bar
            return
        if self._due(batch_idx, self.total_train_batches):
            super().on_train_batch_end(trainer, pl_module, outputs, batch, batch_idx)

    def on_validation_batch_end(
        self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx: int = 0
    ) -> None:
        # ranks other than 0 draw no bar, and their batch-start hook, which sets the
        # dataloader index the total reads, returned early
        if self.is_disabled:
            return
        total = self.total_val_batches_current_dataloader
        if self._due(batch_idx, total):
            super().on_validation_batch_end(
                trainer, pl_module, outputs, batch, batch_idx, dataloader_idx
            )
