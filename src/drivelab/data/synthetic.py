"""TEST DATA: procedurally generated driving windows in the real schema (no simulator).

This is test data for the framework, not driving data: each window is a constant-curvature
road (left, straight or right), an ego speed, and sometimes a slower leader ahead. The label
is the ego path along the road over the horizon, slowing behind the leader with a simple
car-following rule. It is rendered top-down into three channels (drivable area, lane centre,
vehicles), so a model has to read the image (curvature, leader gap) and the history (leader's
closing speed) to predict it. Every window is a pure function of ``(seed, index)``: runs repeat
exactly and memory stays flat. The real expert data comes from highway-env
(``python -m drivelab.collect``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from drivelab.contracts import DataSpec
from drivelab.errors import DataError
from drivelab.schema import (
    COMMANDS,
    CONTROL_DT,
    EGO_DIM,
    EGO_SCALE,
    GOAL_DIM,
    PAST_SCALE,
    PAST_STATES,
    WAYPOINT_DT,
)

VIEW_M = 40.0  # metres ahead covered by the image (and +-VIEW_M/2 sideways)
GOAL_DISTANCE = 30.0  # m along the route where the goal point sits


def _arc(kappa: float, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point and heading at arc length ``s`` on a curve of curvature ``kappa`` from the origin."""
    x = s * np.sinc(kappa * s / np.pi)
    y = s * np.sin(kappa * s / 2.0) * np.sinc(kappa * s / (2.0 * np.pi))
    return x, y, kappa * s


def _travel(v: float, a: float, t: np.ndarray) -> np.ndarray:
    """Distance covered in time ``t`` from speed ``v`` at constant acceleration ``a``, v >= 0."""
    if a >= 0:
        return v * t + 0.5 * a * t**2
    t_stop = v / -a
    tt = np.minimum(t, t_stop)
    return v * tt + 0.5 * a * tt**2


class SyntheticSource:
    """Source of synthetic windows for ``split`` in {train, val}; see the module docstring."""

    def __init__(
        self,
        spec: Mapping[str, Any],
        train_windows: int = 1024,
        val_windows: int = 256,
        seed: int = 0,
        leader_probability: float = 0.5,
    ):
        s = dict(spec)
        size = s.get("image_size", 64)
        s["image_size"] = (size, size) if isinstance(size, int) else tuple(size)
        self.spec = DataSpec(**s)
        if self.spec.ego_dim != EGO_DIM or self.spec.goal_dim != GOAL_DIM:
            raise DataError(
                f"The synthetic test data has ego_dim={EGO_DIM} and goal_dim={GOAL_DIM}; the data "
                f"spec asks for ego_dim={self.spec.ego_dim}, goal_dim={self.spec.goal_dim}."
            )
        if self.spec.image_channels != 3:
            raise DataError("The synthetic test data renders 3 channels; set image_channels: 3.")
        self.sizes = {"train": int(train_windows), "val": int(val_windows)}
        self.seed = int(seed)
        self.leader_probability = float(leader_probability)

    def dataset(self, split: str) -> SyntheticWindows:
        split_id = {"train": 0, "val": 1}[split]
        return SyntheticWindows(self, self.sizes[split], split_id)

    def describe(self) -> str:
        return (
            f"synthetic TEST data ({self.sizes['train']} train / {self.sizes['val']} val windows, "
            f"generated in code, not expert driving)"
        )


class SyntheticWindows(Dataset):
    """Window ``i`` of one split: deterministic in ``(seed, split, i)``."""

    def __init__(self, source: SyntheticSource, size: int, split_id: int):
        self.source, self.size, self.split_id = source, size, split_id
        spec = source.spec
        h, w = spec.image_size
        res_x, res_y = VIEW_M / h, VIEW_M / w
        rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
        # pixel centres in the ego frame: x forward from the bottom row, y left of centre
        self._grid_x = ((h - 1 - rows) + 0.5) * res_x
        self._grid_y = ((w / 2.0) - cols - 0.5) * res_y
        self._px = max(res_x, res_y)

    def __len__(self) -> int:
        return self.size

    def _render(self, kappa: float, s_ego: float, s_leader: float | None) -> np.ndarray:
        """Top-down image seen from the ego pose at arc length ``s_ego`` (current pose: 0)."""
        ex, ey, eth = _arc(kappa, np.asarray(s_ego))
        c, s = np.cos(eth), np.sin(eth)
        wx = ex + c * self._grid_x - s * self._grid_y
        wy = ey + s * self._grid_x + c * self._grid_y
        if abs(kappa) < 1e-3:
            dist = np.abs(wy - 0.5 * kappa * wx**2)
        else:
            r = 1.0 / kappa
            dist = np.abs(np.hypot(wx, wy - r) - abs(r))
        img = np.zeros((3, *self._grid_x.shape), dtype=np.float32)
        img[0] = dist < 5.25  # three 3.5 m lanes: ego lane and one each side
        img[1] = dist < max(0.35, self._px * 0.75)
        if s_leader is not None:
            lx, ly, lth = _arc(kappa, np.asarray(s_leader))
            qx = np.cos(lth) * (wx - lx) + np.sin(lth) * (wy - ly)
            qy = -np.sin(lth) * (wx - lx) + np.cos(lth) * (wy - ly)
            img[2] = (np.abs(qx) < 2.25 + self._px / 2) & (np.abs(qy) < 1.0 + self._px / 2)
        return img

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if not 0 <= index < self.size:
            raise IndexError(index)
        spec = self.source.spec
        rng = np.random.default_rng([self.source.seed, self.split_id, index])
        command = int(rng.integers(3))
        kappa = {0: 1.0, 1: 0.0, 2: -1.0}[command] * rng.uniform(0.01, 0.04)
        kappa += rng.normal(0.0, 5e-4)
        v = rng.uniform(4.0, 20.0)
        leader = rng.random() < self.source.leader_probability
        gap = rng.uniform(8.0, 35.0) if leader else None
        v_lead = rng.uniform(0.0, v) if leader else None
        # car following (label rule): close the speed difference, keep a 1.5 s + 5 m gap
        a = 0.5
        if leader:
            a = float(np.clip(0.6 * (v_lead - v) + 0.25 * (gap - 5.0 - 1.5 * v), -6.0, 1.0))
        t = WAYPOINT_DT * np.arange(1, spec.horizon + 1)
        wx, wy, _ = _arc(kappa, _travel(v, a, t))
        waypoints = np.stack([wx, wy], axis=-1).astype(np.float32)

        k = spec.history
        taus = CONTROL_DT * spec.stride * np.arange(k, 0, -1)  # oldest first
        n_pad = int(rng.integers(1, k + 1)) if (k and rng.random() < 0.2) else 0
        hist_img = np.zeros((k, 3, *spec.image_size), dtype=np.float32)
        hist_ego = np.zeros((k, EGO_DIM), dtype=np.float32)
        mask = np.zeros(k, dtype=bool)
        for i, tau in enumerate(taus):
            if i < n_pad:
                continue
            v_past = max(v - a * tau, 0.0)
            s_past = -(v_past * tau + 0.5 * a * tau**2)
            s_lead = None if not leader else gap - v_lead * tau
            hist_img[i] = self._render(kappa, s_past, s_lead)
            hist_ego[i] = self._ego(rng, v_past, kappa, a)
            mask[i] = True
        # the past states (2 Hz, oldest first) on the same road and motion, every one real
        taus = WAYPOINT_DT * np.arange(PAST_STATES, 0, -1)
        v_back = np.maximum(v - a * taus, 0.0)
        px, py, _ = _arc(kappa, -(v_back * taus + 0.5 * a * taus**2))
        past = np.stack([px / PAST_SCALE, py / PAST_SCALE, v_back / EGO_SCALE[0]], -1)
        image = self._render(kappa, 0.0, gap)
        gx, gy, _ = _arc(kappa, np.asarray(GOAL_DISTANCE))
        goal = np.zeros(GOAL_DIM, dtype=np.float32)
        goal[command] = 1.0
        goal[len(COMMANDS) :] = (gx / GOAL_DISTANCE, gy / GOAL_DISTANCE)
        return {
            "image": torch.from_numpy(image),
            "ego": torch.from_numpy(self._ego(rng, v, kappa, a)),
            "goal": torch.from_numpy(goal),
            "history_image": torch.from_numpy(hist_img),
            "history_ego": torch.from_numpy(hist_ego),
            "history_mask": torch.from_numpy(mask),
            "waypoints": torch.from_numpy(waypoints),
            "ego_past": torch.from_numpy(past.astype(np.float32)),
            "ego_past_mask": torch.ones(PAST_STATES, dtype=torch.bool),
        }

    @staticmethod
    def _ego(rng: np.random.Generator, v: float, kappa: float, a: float) -> np.ndarray:
        """speed/20, heading (route-relative, small noise), steering, accel/5 (noisy), offset."""
        return np.array(
            [
                v / 20.0,
                rng.normal(0.0, 0.02),
                2.5 * kappa * 10 + rng.normal(0.0, 0.05),
                (a + rng.normal(0.0, 1.0)) / 5.0,
                rng.normal(0.0, 0.1),
            ],
            dtype=np.float32,
        )
