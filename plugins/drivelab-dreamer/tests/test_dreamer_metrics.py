"""Think2Drive's weighted Driving Score (Eq. 7) as the ``weighted_driving_score`` metric."""

from __future__ import annotations

import pytest

from drivelab import registry
from drivelab.eval.metric import Scoring
from drivelab.eval.metrics import aggregate, episode_driving_score
from drivelab.testing import episode_summary
from drivelab_dreamer.metrics import WEIGHTED_DRIVING_SCORE, episode_weighted_driving_score

summary = episode_summary


def test_weighted_driving_score_divides_the_infractions_by_the_scenario_density():
    """Think2Drive Eq. 7: one scenario per route (every suite episode) gives WDS = DS; with
    d scenarios each penalty counts n_i / d times."""
    crash = summary(route_completion=0.8, success=False, crashed=True, red_light=1)
    assert episode_weighted_driving_score(crash) == pytest.approx(episode_driving_score(crash))
    dense = {**crash, "scenarios": 2}
    assert episode_weighted_driving_score(dense) == pytest.approx(80.0 * (0.6 * 0.7) ** 0.5)
    table = aggregate([crash, summary()])["overall"]
    assert table["weighted_driving_score"] == pytest.approx(table["driving_score"])


def test_every_table_holds_it_and_it_scores_with_the_evaluations_penalties():
    assert registry.get(registry.METRICS, "weighted_driving_score") is WEIGHTED_DRIVING_SCORE
    crash = summary(crashed=True, success=False, scenario="cut_in", ability="emergency_brake")
    report = aggregate([crash, summary()], penalties={"vehicle": 0.5})
    assert report["per_scenario"]["cut_in"]["weighted_driving_score"] == pytest.approx(50.0)
    assert report["per_ability"]["overtaking"]["weighted_driving_score"] == pytest.approx(100.0)
    assert report["overall"]["weighted_driving_score"] == pytest.approx(75.0)
    scored = WEIGHTED_DRIVING_SCORE.episode({**crash, "scenarios": 4}, Scoring({"vehicle": 0.5}))
    assert scored == {"weighted_driving_score": pytest.approx(100.0 * 0.5**0.25)}
