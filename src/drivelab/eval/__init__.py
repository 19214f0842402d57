"""Evaluation: closed-loop Driving Score / rates and open-loop waypoint metrics."""

from drivelab.eval.metrics import (
    DEFAULT_PENALTIES,
    aggregate,
    episode_driving_score,
    episode_outcome,
    episode_penalties,
    open_loop_metrics,
)

__all__ = [
    "DEFAULT_PENALTIES",
    "aggregate",
    "episode_driving_score",
    "episode_outcome",
    "episode_penalties",
    "open_loop_metrics",
]
