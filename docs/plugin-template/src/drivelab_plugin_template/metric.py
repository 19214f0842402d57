"""Metrics of the template plugin (entry-point group ``drivelab.metrics``): a column of
every ``eval.json`` table (``overall``, ``per_scenario``, ``per_ability``)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from drivelab.eval.metric import Metric, Scoring


def clean_completion(summary: Mapping[str, Any], scoring: Scoring) -> dict[str, float]:
    """Route completion of an episode without collision, red light or timeout, else 0."""
    dirty = summary["crashed"] or summary["hit_static"] or summary["red_light"]
    dirty = dirty or summary["timed_out"]
    return {"template_clean_completion": 0.0 if dirty else float(summary["route_completion"])}


TEMPLATE_CLEAN_COMPLETION = Metric(
    names=("template_clean_completion",),
    episode=clean_completion,
    doc="route completion of the episodes without infraction",
)
