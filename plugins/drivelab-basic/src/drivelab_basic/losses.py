"""Losses (group ``drivelab.losses``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from drivelab.contracts import Loss


class WaypointL1(Loss):
    """L1 between predicted and expert waypoints, mean over B, H and (x, y).

    ``step_weights`` (length H, optional) weights each horizon step before the mean.
    """

    def __init__(self, step_weights: Sequence[float] | None = None):
        super().__init__()
        w = None if step_weights is None else torch.tensor(list(step_weights), dtype=torch.float32)
        self.register_buffer("step_weights", w, persistent=False)

    def forward(self, batch: dict[str, Tensor], outputs: dict[str, Any]) -> dict[str, Tensor]:
        err = (outputs["waypoints"] - batch["waypoints"]).abs()  # [B, H, 2]
        if self.step_weights is not None:
            if self.step_weights.numel() != err.shape[1]:
                raise ValueError(
                    f"waypoint_l1 step_weights has {self.step_weights.numel()} entries but the "
                    f"horizon is {err.shape[1]}"
                )
            err = err * self.step_weights.view(1, -1, 1)
        return {"waypoint_l1": err.mean()}
