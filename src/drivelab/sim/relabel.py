"""The privileged expert's waypoint labels at any state: shadow rollouts of a copied simulator.

DAgger (Ross, Gordon & Bagnell 2011, "A Reduction of Imitation Learning and Structured
Prediction to No-Regret Online Learning", Sec. 3) needs the expert's label at the states the
*student* visits. drivelab's experts read the privileged simulator, so the label at step ``t``
is what the expert would drive from there: one deep copy of the env and the expert together
(the env's RNG included, so the traffic does what the real env would do under the expert),
driven by the copied expert for ``5 H`` steps; waypoint ``k`` is the ego position after
``5 (k + 1)`` steps in the ego frame of ``t``, exactly the offline rule
(:func:`drivelab.data.labels.waypoint_labels`) applied to that future. Where the shadow
episode ends (crash, arrival, time limit) the later waypoints are masked, as the offline
labels are past an episode's end. At a state the expert itself drove, the shadow future *is*
the recorded future, so the labels equal the offline ones (tests/test_dagger.py).

The expert's decision state (MOBIL's target lane, the search's choice) is the one of the
expert that runs alongside the real env (its ``act`` called at every control step whoever
drives), copied into the shadow; an expert must therefore hold decision state only and
reads the env it is handed (true of every drivelab expert). :func:`check_relabel` refuses
one that cannot label from a copied state before any episode runs.
"""

from __future__ import annotations

import copy
import time
from typing import Any

import numpy as np

from drivelab.errors import DrivelabError
from drivelab.schema import WAYPOINT_STEPS
from drivelab.sim.base import world_to_ego


class RelabelError(DrivelabError):
    """The expert cannot label from a copied state (it does not copy, or its copy changes
    the real env, or two copies disagree)."""


def shadow_poses(env: Any, expert: Any, steps: int) -> np.ndarray:
    """Ego poses ``[n, 3]`` (x, y, heading) after each of the first ``n <= steps`` steps of
    the expert's shadow rollout from ``env``'s state; ``n < steps`` where it ended (the pose
    after the last, terminating step is not a recorded state, as in an episode)."""
    try:  # one deepcopy for both, so the expert's references into the env map to the copy
        sim, shadow = copy.deepcopy((env.unwrapped, expert))
    except Exception as exc:  # noqa: BLE001 - any failure to copy is the expert's
        raise RelabelError(
            f"The expert {type(expert).__name__} cannot be copied with the simulator "
            f"({type(exc).__name__}: {exc}); DAgger's labels need an expert that holds "
            f"decision state only (drivelab.sim.relabel)."
        ) from exc
    poses = []
    for _ in range(int(steps)):
        _, _, terminated, truncated, _ = sim.step(np.asarray(shadow.act(sim), np.float32))
        if terminated or truncated:
            break
        v = sim.vehicle
        poses.append((float(v.position[0]), float(v.position[1]), float(v.heading)))
    return np.asarray(poses, dtype=np.float32).reshape(-1, 3)


def shadow_labels(
    env: Any, expert: Any, pose: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """The expert's waypoints ``[H, 2]`` from ``env``'s state in the ego frame of ``pose``
    (the step's recorded ``[x, y, heading]``) and their mask ``[H]``: the offline label rule
    on the shadow future (module docstring)."""
    future = shadow_poses(env, expert, WAYPOINT_STEPS * int(horizon))
    steps = WAYPOINT_STEPS * np.arange(1, int(horizon) + 1) - 1  # row j: after j + 1 steps
    mask = steps < len(future)
    waypoints = np.zeros((int(horizon), 2), dtype=np.float32)
    if mask.any():
        origin = np.asarray(pose, dtype=np.float32)
        waypoints[mask] = world_to_ego(future[steps[mask], :2], origin[:2], float(origin[2]))
    return waypoints, mask


class Labeller:
    """Labels plan steps with :func:`shadow_labels` and keeps the CPU time they cost (the
    issue's "expert CPU per labelled frame against a simulator step")."""

    def __init__(self, horizon: int):
        self.horizon = int(horizon)
        self.cpu_s = 0.0
        self.frames = 0

    def __call__(self, env: Any, expert: Any, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        started = time.process_time()
        out = shadow_labels(env, expert, pose, self.horizon)
        self.cpu_s += time.process_time() - started
        self.frames += 1
        return out


def _state(env: Any) -> tuple[float, ...]:
    """What a shadow rollout must leave unchanged on the real env: its clock and ego."""
    u = env.unwrapped
    v = u.vehicle
    return (float(getattr(u, "time", 0.0)), *map(float, v.position), float(v.heading), v.speed)


def check_relabel(env: Any, expert: Any, horizon: int) -> None:
    """Refuse an expert that cannot label from a copied state: its copy must not move the
    real env, and two shadows from one state must agree (a deterministic expert of a copied
    RNG). Costs two shadow rollouts; run once per scenario before any episode."""
    before = _state(env)
    steps = WAYPOINT_STEPS * int(horizon)
    first = shadow_poses(env, expert, steps)
    if _state(env) != before:
        raise RelabelError(
            f"The expert {type(expert).__name__} moved the real env while it drove a copy: it "
            f"holds references into the env it was reset on. DAgger's labels need an expert "
            f"that acts on the env it is handed (drivelab.sim.relabel)."
        )
    second = shadow_poses(env, expert, steps)
    if first.shape != second.shape or not np.allclose(first, second):
        raise RelabelError(
            f"Two shadow rollouts of the expert {type(expert).__name__} from one state differ: "
            f"it draws from an RNG the simulator copy does not carry (a global one). DAgger's "
            f"labels need the expert's future to be a function of the copied state."
        )
