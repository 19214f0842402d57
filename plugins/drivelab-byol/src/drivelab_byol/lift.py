"""Image features -> BEV grid by a per-pixel depth distribution (BYOL-Drive Sec. 4.1.1,
after MILE / Lift-Splat-Shoot): each feature pixel predicts a distribution over D depth bins
and C_e context features; their outer product places the features along the pixel's ray,
and the points are sum-pooled into the cells of a ground-plane grid.

The camera is fixed on the ego, so the geometry is computed once: :func:`frustum_points`
gives the ego-frame point of every (depth bin, feature row, feature column), and
:class:`LiftSplat` keeps the flat BEV cell of each point (or none: outside the grid or the
height band) and splats with one ``index_add_``.

Camera model (drivelab.sim.camera's pinhole, docs/sensors.md): the camera sits at
``(mount_x, 0, mount_height)`` in the ego frame (x forward, y left, z up), looks forward
pitched down by ``pitch`` degrees; square pixels, the principal point at the image centre
and focal length ``f = (W / 2) / tan(fov / 2)`` px for the horizontal field of view ``fov``.
Depth is measured along the optical axis (as Lift-Splat's depth bins).

BEV grid (the BEV raster's orientation, drivelab.sim.bev): ``grid = (H_b, W_b)`` cells of
``resolution`` metres, row 0 farthest ahead at ``x = ahead``, column 0 leftmost at
``y = W_b * resolution / 2``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn


def camera_rays(
    image_size: Sequence[int], feature_size: Sequence[int], fov: float, pitch: float
) -> Tensor:
    """Ego-frame direction of the ray through each feature cell's centre, scaled so that
    its component along the optical axis is 1: ``[He, We, 3]``."""
    h, w = int(image_size[0]), int(image_size[1])
    fh, fw = int(feature_size[0]), int(feature_size[1])
    f = (w / 2) / math.tan(math.radians(fov) / 2)
    u = (torch.arange(fw, dtype=torch.float64) + 0.5) * (w / fw)  # image px of cell centres
    v = (torch.arange(fh, dtype=torch.float64) + 0.5) * (h / fh)
    xc = (u - w / 2) / f  # right
    yc = (v - h / 2) / f  # down
    p = math.radians(pitch)
    fwd = torch.tensor([math.cos(p), 0.0, -math.sin(p)], dtype=torch.float64)
    down = torch.tensor([-math.sin(p), 0.0, -math.cos(p)], dtype=torch.float64)
    right = torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    return fwd + xc[None, :, None] * right + yc[:, None, None] * down


def frustum_points(
    image_size: Sequence[int],
    feature_size: Sequence[int],
    depths: Tensor,
    fov: float,
    pitch: float,
    mount_height: float,
    mount_x: float = 0.0,
) -> Tensor:
    """Ego-frame xyz ``[D, He, We, 3]`` of each depth bin along each feature cell's ray."""
    rays = camera_rays(image_size, feature_size, fov, pitch)
    origin = torch.tensor([mount_x, 0.0, mount_height], dtype=torch.float64)
    return origin + depths.double()[:, None, None, None] * rays[None]


def bev_cells(
    points: Tensor,
    grid: Sequence[int],
    resolution: float,
    ahead: float,
    height_band: Sequence[float] = (-1.0, 4.0),
) -> Tensor:
    """Flat BEV cell index of each point (``[...]`` int64), -1 outside the grid or the band."""
    hb, wb = int(grid[0]), int(grid[1])
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    row = torch.floor((ahead - x) / resolution).long()
    col = torch.floor((wb * resolution / 2 - y) / resolution).long()
    ok = (row >= 0) & (row < hb) & (col >= 0) & (col < wb)
    ok &= (z >= float(height_band[0])) & (z <= float(height_band[1]))
    return torch.where(ok, row * wb + col, torch.full_like(row, -1))


class LiftSplat(nn.Module):
    """``features [B,C_in,He,We] -> BEV [B,C_e,H_b,W_b]`` (module docstring): a 1x1 conv
    predicts D depth logits + C_e context channels per cell; softmax(depth) ⊗ context is
    sum-pooled into the grid cells its frustum points fall in.

    The pooling is one fixed sparse matrix ``[D*He*We, H_b*W_b]`` (a matmul): each
    (depth bin, feature cell) is sampled by ``rays_per_cell``² sub-pixel rays at
    ``samples_per_bin`` depths inside its bin, and its row spreads its weight 1 over the
    cells those samples land in (samples outside the grid or the height band drop out).
    A feature cell of an 8 x 8 map spans 11 degrees of a 90-degree camera, wider than a
    2 m cell 10 m ahead: one central ray per cell would leave most of the grid empty.
    """

    def __init__(
        self,
        in_channels: int,
        context: int,
        image_size: Sequence[int],
        feature_size: Sequence[int],
        camera: dict,
        depth: Sequence[float] = (2.0, 50.0, 24),
        grid: Sequence[int] = (16, 16),
        resolution: float = 2.0,
        ahead: float = 32.0,
        height_band: Sequence[float] = (-1.0, 4.0),
        rays_per_cell: int = 4,
        samples_per_bin: int = 4,
    ):
        super().__init__()
        d_min, d_max, bins = float(depth[0]), float(depth[1]), int(depth[2])
        if not (0 < d_min < d_max) or bins < 1:
            raise ValueError(f"depth must be [min > 0, max > min, bins >= 1], got {list(depth)}")
        if rays_per_cell < 1 or samples_per_bin < 1:
            raise ValueError("rays_per_cell and samples_per_bin must be >= 1")
        self.context, self.bins = int(context), bins
        self.grid = (int(grid[0]), int(grid[1]))
        self.net = nn.Conv2d(in_channels, bins + self.context, 1)
        fh, fw = int(feature_size[0]), int(feature_size[1])
        r, k = int(rays_per_cell), int(samples_per_bin)
        step = (d_max - d_min) / bins
        depths = d_min + step * (torch.arange(bins * k, dtype=torch.float64) + 0.5) / k
        pts = frustum_points(  # [D*k, fh*r, fw*r, 3]
            image_size,
            (fh * r, fw * r),
            depths,
            float(camera.get("fov", 90.0)),
            float(camera.get("pitch", 5.0)),
            float(camera.get("mount_height", 1.5)),
            float(camera.get("mount_x", 0.0)),
        )
        cells = bev_cells(pts, self.grid, resolution, ahead, height_band)
        # the (depth bin, feature row, feature column) each sample belongs to
        d_idx = torch.arange(bins * k) // k
        v_idx = torch.arange(fh * r) // r
        u_idx = torch.arange(fw * r) // r
        src = (d_idx[:, None, None] * fh + v_idx[None, :, None]) * fw + u_idx[None, None, :]
        ok = cells >= 0
        n_cells = self.grid[0] * self.grid[1]
        splat = torch.zeros(bins * fh * fw, n_cells, dtype=torch.float64)
        splat.index_put_(
            (src[ok], cells[ok]),
            torch.full((int(ok.sum()),), 1.0 / (r * r * k), dtype=torch.float64),
            accumulate=True,
        )
        if not bool(ok.any()):
            raise ValueError(
                "No frustum point falls in the BEV grid: check the camera (fov, pitch, "
                "mount_height), the depth range and the grid's extent."
            )
        #: fraction of grid cells some frustum sample reaches (the rest stay zero)
        self.coverage = float((splat.sum(0) > 0).double().mean())
        # a (depth bin, feature cell) lands in a few cells only: a sparse [cells, points]
        # matrix (COO; ~1 % dense at the small scale) makes the pooling ~100x fewer FLOPs
        # than the dense matmul, forward and backward
        self.register_buffer("splat_t", splat.t().float().to_sparse().coalesce(), persistent=False)

    def forward(self, features: Tensor) -> Tensor:
        out = self.net(features)
        b = out.shape[0]
        depth = out[:, : self.bins].softmax(dim=1)  # [B, D, He, We]
        ctx = out[:, self.bins :]  # [B, C_e, He, We]
        lifted = (depth.unsqueeze(1) * ctx.unsqueeze(2)).flatten(2)  # [B, C_e, D*He*We]
        # in float32 under autocast too (bf16-mixed): the sparse matmul's backward has no
        # mixed-dtype kernel (float32 splat, bfloat16 features)
        with torch.autocast(lifted.device.type, enabled=False):
            dense = lifted.flatten(0, 1).t().float()
            pooled = torch.sparse.mm(self.splat_t, dense)  # [cells, B*C_e]
        return pooled.t().reshape(b, self.context, *self.grid)

    def dense_splat(self) -> Tensor:
        """The pooling matrix ``[D*He*We, H_b*W_b]`` as a dense tensor (tests, figures)."""
        return self.splat_t.to_dense().t()
