"""The waypoint label rule shared by window batches (drivelab.data.episodes) and chunk
batches (drivelab.data.chunks), in its own module so that neither imports the other."""

from __future__ import annotations

import numpy as np

from drivelab.schema import EGO_SCALE, PAST_SCALE, PAST_STATES, WAYPOINT_STEPS
from drivelab.sim.base import world_to_ego


def waypoint_labels(
    pose: np.ndarray, t: int, horizon: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps ``t + 5(k+1)``, waypoints ``[H,2]`` there in the ego frame of ``t`` and their
    mask (False past the episode's end), from an episode's ``pose [T,3]``: the one label rule
    of window and chunk batches."""
    future = t + WAYPOINT_STEPS * np.arange(1, horizon + 1)
    waypoint_mask = future < len(pose)
    waypoints = np.zeros((horizon, 2), dtype=np.float32)
    waypoints[waypoint_mask] = world_to_ego(
        pose[future[waypoint_mask], :2], pose[t, :2], float(pose[t, 2])
    )
    return future, waypoints, waypoint_mask


def past_steps(t: int | np.ndarray) -> np.ndarray:
    """Steps ``t - 5k``, k = P..1 (oldest first): the past states' steps (2 Hz); ``[P]`` for
    one step, ``[W,P]`` for W steps."""
    return np.asarray(t)[..., None] - WAYPOINT_STEPS * np.arange(PAST_STATES, 0, -1)


def past_states(
    poses: np.ndarray, speeds: np.ndarray, mask: np.ndarray, origin: np.ndarray
) -> np.ndarray:
    """``ego_past [..., P, 3]``: the poses ``[..., P, 3]`` (world x, y, heading) and speeds
    ``[..., P]`` (m/s) at :func:`past_steps`, real where ``mask``, as (x, y) in the ego frame
    of ``origin [..., 3]`` / PAST_SCALE and speed / EGO_SCALE[0]; zeros where not real. The
    one rule of the training windows and the closed-loop agent (vectorised over windows)."""
    poses = np.asarray(poses, dtype=np.float64)
    origin = np.asarray(origin, dtype=np.float64)
    d = poses[..., :2] - origin[..., None, :2]
    c, s = np.cos(origin[..., 2])[..., None], np.sin(origin[..., 2])[..., None]
    # sim.base.world_to_ego (x forward, y left), one origin per window
    out = np.stack(
        [
            (c * d[..., 0] + s * d[..., 1]) / PAST_SCALE,
            (s * d[..., 0] - c * d[..., 1]) / PAST_SCALE,
            np.asarray(speeds, dtype=np.float64) / EGO_SCALE[0],
        ],
        -1,
    )
    return np.where(np.asarray(mask, dtype=bool)[..., None], out, 0.0).astype(np.float32)


def episode_past_states(
    pose: np.ndarray, ego: np.ndarray, ts: int | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``ego_past`` and its mask at step(s) ``ts`` of an episode's ``pose [T,3]`` and raw
    ``ego [T,5]`` (speed first): :func:`past_states` at :func:`past_steps` ``(t)``;
    ``[P,3]`` for one step, ``[W,P,3]`` for an array of W steps."""
    ts = np.asarray(ts)
    steps = past_steps(ts)
    mask = steps >= 0
    safe = np.maximum(steps, 0)
    return past_states(pose[safe], ego[safe, 0], mask, pose[ts]), mask
