"""Temporal modules (group ``drivelab.temporal``)."""

from __future__ import annotations

from torch import Tensor

from drivelab.contracts import TemporalModule, TemporalOutput


class CurrentFrameOnly(TemporalModule):
    """Current frame only (the "no temporal module" rows): context = current tokens.

    Declares ``uses_history = False`` so the history frames are never encoded.
    """

    uses_history = False

    def __init__(self, dim: int):
        super().__init__()
        self.in_dim = self.out_dim = dim

    def forward(self, current: Tensor, history: Tensor, history_mask: Tensor) -> TemporalOutput:
        return TemporalOutput(context=current)
