"""What every predictor of this plugin shares: input and output scaling, the scene graph
(Kipf & Welling's normalised adjacency), a graph convolution, and the base class.

Scaling. Tracks arrive in metres and m/s (:class:`drivelab.contracts.TrajectoryPredictor`);
the networks see them divided by fixed constants (:data:`POS_SCALE`, :data:`VEL_SCALE`: no
statistics of a dataset, so the same checkpoint serves offline scenes and the RL state) and
emit, per future sample, a displacement from the previous sample in units of
:data:`STEP_SCALE` and a velocity in units of :data:`VEL_SCALE`; positions are the node's
last input position plus the cumulative displacements (the usual residual form of LSTM
trajectory decoders: the network learns the motion, not the absolute coordinates). With
``cv_residual`` (the default) both are corrections to constant-velocity motion at the last
input velocity (``sample_steps`` control steps per sample): an untrained network already
extrapolates at constant velocity, and training spends its steps on how traffic departs
from it (braking, lane changes, turns), which a CPU budget cannot afford to spend on
learning to integrate a velocity. The paper does not say how its decoder is parametrised.

Masks. A node with ``mask`` False is zeroed on input, has no edge in the graph and gets a
zero forecast, so padding never changes a real node's forecast (tests/test_stf_predictors.py).
The per-node sequence networks run on the real nodes only (:func:`pack` / :func:`unpack`):
scenes are padded to V nodes, and most have far fewer vehicles.
"""

from __future__ import annotations

from abc import abstractmethod

import torch
from torch import Tensor, nn

from drivelab.contracts import TrajectoryPredictor
from drivelab.errors import DataError
from drivelab.schema import CONTROL_DT, TRACK_FEATURES, TRACK_STEPS

POS_SCALE = 10.0  # m: input positions are divided by this
VEL_SCALE = 10.0  # m/s: input and output velocities
STEP_SCALE = VEL_SCALE * TRACK_STEPS * CONTROL_DT  # m: output displacements (2 m per 0.2 s)
FEATURES = len(TRACK_FEATURES)  # 4: x, y, vx, vy
PAPER = (
    "Luo, Sun & Hong, Autonomous Driving Decision-Making Method Based on Spatial-Temporal "
    "Fusion Trajectory Prediction, Appl. Sci. 2024, Sec. 2.2"
)


def normalized_adjacency(positions: Tensor, mask: Tensor, length_scale: float) -> Tensor:
    """``Â = D^-1/2 (A + I) D^-1/2`` (Kipf & Welling 2017, Eq. 2) of a scene at one step:
    ``positions [..., V, 2]`` (m), ``mask [..., V]`` -> ``[..., V, V]``.

    ``A_ij = exp(-d_ij / length_scale)`` between two real vehicles ``i != j`` at distance
    ``d_ij`` (closer vehicles interact more; the paper gives no weighting), 0 where either is
    padding; ``D_ii = sum_j (A + I)_ij``. A padding node keeps only its self-loop, so it
    neither sends nor receives messages.
    """
    m = mask.to(positions.dtype)
    dist = torch.cdist(positions, positions)
    eye = torch.eye(positions.shape[-2], dtype=positions.dtype, device=positions.device)
    adj = torch.exp(-dist / float(length_scale)) * m[..., :, None] * m[..., None, :]
    adj = adj * (1.0 - eye) + eye
    d_inv_sqrt = adj.sum(-1).rsqrt()
    return d_inv_sqrt[..., :, None] * adj * d_inv_sqrt[..., None, :]


def pack(t: Tensor, mask: Tensor) -> Tensor:
    """``[B,V,...]`` -> ``[N,...]``, the N real nodes (``mask`` True) in order."""
    return t[mask]


def unpack(t: Tensor, mask: Tensor) -> Tensor:
    """The inverse of :func:`pack`: ``[N,...]`` -> ``[B,V,...]``, zeros at padding nodes."""
    out = t.new_zeros((*mask.shape, *t.shape[1:]))
    out[mask] = t
    return out


class GraphConv(nn.Module):
    """One graph convolution ``H' = Â H W + b`` (Kipf & Welling 2017) over ``[..., V, d]``."""

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim)

    def forward(self, h: Tensor, adj: Tensor) -> Tensor:
        return adj @ self.linear(h)


class ScenePredictor(TrajectoryPredictor):
    """Base of the plugin's predictors: checks the input, scales it, decodes the output.

    Subclasses implement :meth:`encode_decode` (``x [B,V,T_in,4]`` scaled, zero where masked,
    and ``mask``, the raw ``tracks`` for the graph's distances) -> ``[B,V,T_out,4]`` raw
    network output, decoded here as the module docstring says. :meth:`param_groups` names the
    parameters that take their own learning rate (STF's ``gcn``, Table 2 of the paper).
    """

    gcn_prefixes: tuple[str, ...] = ()

    def __init__(
        self,
        in_steps: int,
        out_steps: int,
        sample_steps: int = TRACK_STEPS,
        cv_residual: bool = True,
    ):
        super().__init__()
        if int(in_steps) < 1 or int(out_steps) < 1 or int(sample_steps) < 1:
            raise ValueError(
                f"in_steps={in_steps}, out_steps={out_steps} and sample_steps={sample_steps} "
                f"must be >= 1"
            )
        self.in_steps = int(in_steps)
        self.out_steps = int(out_steps)
        self.sample_dt = int(sample_steps) * CONTROL_DT  # s between samples
        self.cv_residual = bool(cv_residual)
        scale = torch.tensor([POS_SCALE, POS_SCALE, VEL_SCALE, VEL_SCALE])
        self.register_buffer("input_scale", scale, persistent=False)

    def check(self, tracks: Tensor, mask: Tensor) -> None:
        want = f"tracks [B, V, {self.in_steps}, {FEATURES}] and mask [B, V]"
        if (
            tracks.ndim != 4
            or tracks.shape[2] != self.in_steps
            or tracks.shape[3] != FEATURES
            or mask.shape != tracks.shape[:2]
        ):
            raise DataError(
                f"{type(self).__name__} takes {want} (drivelab.contracts.TrajectoryPredictor), "
                f"got tracks {tuple(tracks.shape)} and mask {tuple(mask.shape)}: build the "
                f"scenes with drivelab.data.tracks and this checkpoint's track settings."
            )

    def forward(self, tracks: Tensor, mask: Tensor) -> Tensor:
        self.check(tracks, mask)
        mask = mask.bool()
        keep = mask[..., None, None].to(tracks.dtype)
        tracks = tracks * keep
        out = self.encode_decode(tracks / self.input_scale, mask, tracks)
        last = tracks[:, :, -1:, :]
        step, vel = out[..., :2] * STEP_SCALE, out[..., 2:] * VEL_SCALE
        if self.cv_residual:
            step = step + last[..., 2:] * self.sample_dt
            vel = vel + last[..., 2:]
        pos = last[..., :2] + torch.cumsum(step, dim=2)
        return torch.cat([pos, vel], dim=-1) * keep

    @abstractmethod
    def encode_decode(self, x: Tensor, mask: Tensor, tracks: Tensor) -> Tensor:
        """The network: scaled ``x``, ``mask``, raw ``tracks`` -> raw ``[B,V,T_out,4]``."""

    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        """``{"gcn": [...], "model": [...]}``: the graph-convolution parameters (the
        ``gcn_prefixes`` submodules) and the rest; ``gcn`` is empty for the sequence-only
        baselines."""
        groups: dict[str, list[nn.Parameter]] = {"gcn": [], "model": []}
        for name, p in self.named_parameters():
            key = "gcn" if name.startswith(self.gcn_prefixes) and self.gcn_prefixes else "model"
            groups[key].append(p)
        return groups
