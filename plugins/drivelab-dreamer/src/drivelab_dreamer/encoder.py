"""Think2Drive's input encoder (Sec. 5, Table 7): a strided CNN over the BEV masks (the
static channels once, the dynamic ones over T history steps: drivelab.rl.observation) and a
dense stack over the vector inputs (the ego's previous speeds and actions, its current ego
vector and the goal), concatenated into the world model's embedding e_t ``[B, 1, d]``.
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import Tensor

from drivelab.contracts import Encoder
from drivelab.errors import CompositionError
from drivelab.schema import EGO_DIM, GOAL_DIM
from drivelab_dreamer.dists import symlog
from drivelab_dreamer.networks import BEVEncoder, conv_stages, dense


class BEVStateEncoder(Encoder):
    """``bev [B, C, S, S]`` (uint8 masks), ``ego_history [B, 3P]``, ``ego``, ``goal`` ->
    ``[B, 1, out_dim]``. ``channels``/``size``/``previous`` must equal the env's state
    (conf/model/dreamer.yaml reads them from ``rl.state.bev``)."""

    reads: ClassVar[tuple[str, ...]] = ("bev", "ego_history", "ego", "goal")
    in_channels = 0  # reads no camera image

    def __init__(
        self,
        channels: int,
        size: int,
        previous: int,
        multiplier: int = 16,
        units: int = 256,
        layers: int = 1,
        stages: int | None = None,
    ):
        super().__init__()
        try:
            want = conv_stages(int(size))
        except ValueError as exc:
            raise CompositionError(f"model.encoder.size: {exc} (rl.state.bev.size)") from exc
        if stages is not None and int(stages) != want:  # the YAML's width arithmetic
            raise CompositionError(f"model.encoder.stages={stages}, but size {size} needs {want}")
        self.bev_channels, self.bev_size = int(channels), int(size)
        self.multiplier = int(multiplier)
        self.vector_dim = 3 * int(previous) + EGO_DIM + GOAL_DIM
        self.cnn = BEVEncoder(self.bev_channels, self.bev_size, self.multiplier)
        self.mlp = dense(self.vector_dim, int(units), int(layers))
        self.ego_dim, self.num_tokens = EGO_DIM, 1
        self.out_dim = self.cnn.out_dim + (int(units) if int(layers) else self.vector_dim)

    @staticmethod
    def vector(ego_history: Tensor, ego: Tensor, goal: Tensor) -> Tensor:
        """The vector inputs in one row (the decoder reconstructs exactly this)."""
        return torch.cat([ego_history, ego, goal], -1)

    def forward(self, bev: Tensor, ego_history: Tensor, ego: Tensor, goal: Tensor) -> Tensor:
        image = self.cnn(bev.float() / 255.0)
        vec = self.mlp(symlog(self.vector(ego_history, ego, goal)))
        return torch.cat([image, vec], -1).unsqueeze(1)
