"""Open-loop trajectory metrics on ego-frame waypoints ``[B,H,2]``."""

from __future__ import annotations

import torch
from torch import Tensor


def displacement(pred: Tensor, target: Tensor) -> Tensor:
    """L2 distance per waypoint, ``[B,H]`` (metres)."""
    return torch.linalg.vector_norm(pred - target, dim=-1)


def trajectory_metrics(pred: Tensor, target: Tensor) -> dict[str, Tensor]:
    """ADE (mean L2 over the horizon), FDE (L2 at the last step) and L2 at each step ``l2_k``."""
    d = displacement(pred, target)
    out = {"ade": d.mean(), "fde": d[:, -1].mean()}
    for k in range(d.shape[1]):
        out[f"l2_{k + 1}"] = d[:, k].mean()
    return out
