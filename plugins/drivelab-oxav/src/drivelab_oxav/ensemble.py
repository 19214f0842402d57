"""Proposal ensembling (Open X-AV Sec. 3.1): "These N proposals might belong to different
modes and are grouped accordingly. Within each mode group, we average the trajectories and
sum their corresponding selection logits. The averaged trajectory of the mode group with the
highest combined logit score is [then averaged with the LTF output]."

Choices where the paper is silent (YAML arguments of the ``diffusion`` planner):

- the N proposals are the N best-scored of the K denoised vocabulary anchors of one DDIM
  pass (so N <= K), not N separate passes: with truncated diffusion from the anchors,
  repeated passes differ only by the small start noise;
- grouping is greedy in score order: a proposal joins the first group whose leader (its
  best-scored member) lies within ``group_radius`` metres at every waypoint, else it leads
  a new group;
- ``group_score='prob'`` (default) sums the softmax probabilities over the K candidates;
  ``'logit'`` sums raw logits as the paper writes it. A raw-logit sum rewards or punishes a
  group by its size according to the logits' sign (negative logits make a larger group
  score lower), which is why the default sums probabilities.
"""

from __future__ import annotations

import torch
from torch import Tensor

GROUP_SCORES = ("prob", "logit")


def ensemble(
    candidates: Tensor, logits: Tensor, n: int, radius: float, score: str = "prob"
) -> tuple[Tensor, dict[str, Tensor]]:
    """``candidates [B,K,H,2]``, ``logits [B,K]`` -> the best group's mean ``[B,H,2]`` and
    ``{"proposals" [B,N], "groups" [B,N] (leader rank of each proposal), "group_size" [B]}``.

    With ``n = 1`` the result is the single best-scored candidate, exactly.
    """
    if score not in GROUP_SCORES:
        raise ValueError(f"score must be one of {GROUP_SCORES}, got {score!r}")
    b, k = logits.shape
    n = int(n)
    if not 1 <= n <= k:
        raise ValueError(f"n={n} proposals from {k} candidates: need 1 <= n <= {k}")
    weight = logits.softmax(dim=-1) if score == "prob" else logits
    top = logits.topk(n, dim=-1).indices  # [B,N], best first
    rows = torch.arange(b, device=logits.device)[:, None]
    props = candidates[rows, top]  # [B,N,H,2]
    w = weight[rows, top]  # [B,N]
    if n == 1:
        return props[:, 0], {
            "proposals": top,
            "groups": torch.zeros_like(top),
            "group_size": torch.ones(b, dtype=torch.long, device=logits.device),
        }
    # max over waypoints of the distance between proposals i and j: [B,N,N]
    dist = (props[:, :, None] - props[:, None]).norm(dim=-1).amax(dim=-1)
    group = torch.full((b, n), -1, dtype=torch.long, device=logits.device)
    for i in range(n):  # greedy in score order, vectorised over the batch
        leads = group[:, i] < 0  # rows where proposal i starts a new group
        joins = leads[:, None] & (group < 0) & (dist[:, i] <= radius)
        joins[:, :i] = False
        group = torch.where(joins, torch.full_like(group, i), group)
    member = group[:, None, :] == torch.arange(n, device=logits.device)[None, :, None]  # [B,G,N]
    totals = (member * w[:, None]).sum(-1).masked_fill(~member.any(-1), float("-inf"))
    best = totals.argmax(dim=-1)  # [B] leader rank of the best group
    chosen = member[rows[:, 0], best].to(props.dtype)  # [B,N]
    mean = (chosen[..., None, None] * props).sum(1) / chosen.sum(1)[:, None, None]
    return mean, {"proposals": top, "groups": group, "group_size": chosen.sum(1).long()}
