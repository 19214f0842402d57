"""Think2Drive's weighted Driving Score (Eq. 7) as a ``drivelab.metrics`` plugin.

Every evaluation's tables (``overall``, ``per_scenario``, ``per_ability``) then hold
``weighted_driving_score``, the mean of :func:`episode_weighted_driving_score` over their
episodes (``sweeps/think2drive.yaml`` reads ``overall.weighted_driving_score``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from drivelab.eval.metric import SPEEDING_EVENT_S, Metric
from drivelab.eval.metrics import episode_infraction_score
from drivelab.sim.base import SIM_HZ


def episode_weighted_driving_score(
    summary: Mapping[str, Any],
    penalties: Mapping[str, float] | None = None,
    sim_hz: float = SIM_HZ,
    speeding_event_s: float = SPEEDING_EVENT_S,
) -> float:
    """Think2Drive's weighted Driving Score (Eq. 7) of one episode: ``100 * RC * prod_i
    penalty_i^(n_i / density)``, the infraction counts divided by the route's scenario density
    (``summary["scenarios"]``: scenarios on the route, default 1). Every suite episode drives
    one scenario, so there WDS = DS; a route with several scenarios counts each infraction
    per scenario. The off-road factor (not a power) is raised to 1 / density the same way."""
    density = max(1.0, float(summary.get("scenarios", 1) or 1))
    rc = min(1.0, max(0.0, float(summary["route_completion"])))
    score = episode_infraction_score(summary, penalties, sim_hz, speeding_event_s)
    return 100.0 * rc * score ** (1.0 / density)


#: the entry point ``weighted_driving_score`` (this distribution's pyproject.toml)
WEIGHTED_DRIVING_SCORE = Metric(
    names=("weighted_driving_score",),
    episode=lambda s, sc: {
        "weighted_driving_score": episode_weighted_driving_score(
            s, sc.penalties, sc.sim_hz, sc.speeding_event_s
        )
    },
    doc="Think2Drive's weighted Driving Score (Eq. 7)",
)
