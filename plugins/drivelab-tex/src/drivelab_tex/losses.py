"""Losses of the TEX-Drive planners (group ``drivelab.losses``).

The waypoint loss is drivelab-basic's ``waypoint_l1``; this module adds the routers' balance.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from drivelab.contracts import Loss

ASSIGNS = ("top1", "topk")


class MoELoadBalance(Loss):
    """Switch Transformer load balance: ``N * sum_i f_i P_i`` over the planner's routing.

    ``P_i`` is the batch mean of the *full* softmax R[:, i] (planner extra ``routing`` [B,N]):
    the differentiable part (the mean of renormalised top-K weights would be constant).
    ``f_i`` is the fraction of samples dispatched to expert i: ``assign='top1'`` (default,
    Switch/GShard: the top-1 expert, ``active[:, 0]``, which is also the expert whose memory
    E-MoE's Eq. 5 moves) or ``'topk'`` (every membership of the top-K3 set, divided by
    B*K3). Perfectly uniform routing gives 1; routing collapsed on one expert gives N.
    A planner without ``routing`` extras (single decoder, MLP) gets a zero term, so one
    loss list serves every ablation row.
    """

    def __init__(self, assign: str = "top1"):
        super().__init__()
        if assign not in ASSIGNS:
            raise ValueError(f"assign must be one of {ASSIGNS}, got '{assign}'")
        self.assign = assign

    def forward(self, batch: dict[str, Tensor], outputs: dict[str, Any]) -> dict[str, Tensor]:
        extras = outputs.get("planner") or {}
        routing = extras.get("routing")
        if routing is None:
            ref = outputs.get("waypoints")
            zero = ref.new_zeros(()) if torch.is_tensor(ref) else torch.zeros(())
            return {"moe_balance": zero}
        n = routing.shape[-1]
        active = extras.get("active")
        if active is None:
            active = routing.argmax(dim=-1, keepdim=True)
        chosen = active[:, :1] if self.assign == "top1" else active
        f = torch.bincount(chosen.reshape(-1), minlength=n).to(routing.dtype) / chosen.numel()
        p = routing.mean(dim=0)
        return {"moe_balance": n * (f * p).sum()}
