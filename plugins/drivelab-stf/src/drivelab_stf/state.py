"""The STF-SAC state encoder (Luo, Sun & Hong 2024, Sec. 2.3.1 "State Space Design"): the
ego's neighbours and, with a trajectory predictor, their predicted trajectories.

The paper's text is lost beyond its headings; its state is "ego + neighbours + their
predicted trajectories". Here: the M neighbour rows (present, x, y, vx, vy in the ego frame,
normalised: drivelab.schema.NEIGHBOUR_SCALE) and, with ``predictions: true``, each
neighbour's forecast positions (x, y of the ``out_steps`` predicted samples, same
normalisation, zero for absent rows), flattened into one token. The ego vector and the goal
go to the planner beside it (the planner's ``ego``/``goal`` inputs), so nothing is counted
twice. ``hidden: 0`` (default) passes the normalised state through unchanged, as SB3's
``FlattenExtractor`` does for its MLP policies; ``hidden > 0`` adds one learned ReLU layer
(trained by the critic's optimiser, drivelab.contracts.ActingPlanner.feature_group).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from drivelab.contracts import Encoder
from drivelab.schema import EGO_DIM, NEIGHBOUR_SCALE, TRACK_OUT


class KinematicStateEncoder(Encoder):
    """neighbours ``[B,M,5]`` (+ predictions ``[B,M+1,T,4]``) -> one token ``[B,1,d]``."""

    in_channels = 0  # reads no image

    def __init__(
        self,
        neighbours: int = 8,
        predictions: bool = False,
        out_steps: int = TRACK_OUT,
        hidden: int = 0,
        ego_dim: int = EGO_DIM,
    ):
        super().__init__()
        self.m, self.out_steps = int(neighbours), int(out_steps)
        self.use_predictions = bool(predictions)
        self.reads = ("neighbours", "predictions") if self.use_predictions else ("neighbours",)
        self.ego_dim = int(ego_dim)
        self.num_tokens = 1
        width = self.m * 5 + (self.m * self.out_steps * 2 if self.use_predictions else 0)
        self.state_dim = width
        self.project = (
            nn.Sequential(nn.Linear(width, int(hidden)), nn.ReLU()) if int(hidden) > 0 else None
        )
        self.out_dim = int(hidden) if int(hidden) > 0 else width
        self.register_buffer(
            "scale", torch.tensor(NEIGHBOUR_SCALE[:2], dtype=torch.float32), persistent=False
        )

    def forward(self, neighbours: Tensor, predictions: Tensor | None = None) -> Tensor:
        b = neighbours.shape[0]
        parts = [neighbours.reshape(b, -1)]
        if self.use_predictions:
            if predictions is None:
                raise ValueError("kinematics encoder with predictions=true got no predictions")
            present = neighbours[:, :, :1].unsqueeze(-1)  # [B,M,1,1]
            future = predictions[:, 1 : self.m + 1, : self.out_steps, :2] / self.scale
            parts.append((future * present).reshape(b, -1))
        x = torch.cat(parts, dim=-1)
        if self.project is not None:
            x = self.project(x)
        return x.unsqueeze(1)
