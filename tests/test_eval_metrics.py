"""drivelab.eval.metrics: Driving Score by hand, aggregation tables, open-loop metrics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from drivelab.eval import aggregate, episode_driving_score, open_loop_metrics
from drivelab.eval.metrics import (
    DEFAULT_PENALTIES,
    SUMMARY_KEYS,
    boxes_overlap,
    episode_outcome,
    episode_penalties,
)
from drivelab.sim.base import ABILITIES
from drivelab.testing import episode_summary

summary = episode_summary


# ---------------------------------------------------------------------- driving score


def test_clean_run_scores_100():
    assert episode_driving_score(summary()) == pytest.approx(100.0)
    assert episode_driving_score(summary(route_completion=0.4, success=False)) == pytest.approx(
        40.0
    )


def test_collision_and_red_light_multiply():
    s = summary(route_completion=0.8, success=False, crashed=True, red_light=1)
    assert episode_driving_score(s) == pytest.approx(100 * 0.8 * 0.6 * 0.7)


def test_infraction_score_is_the_product_of_the_penalty_factors():
    from drivelab.eval.metrics import episode_infraction_score

    crash = summary(route_completion=0.8, success=False, crashed=True, red_light=1)
    assert episode_infraction_score(crash) == pytest.approx(0.6 * 0.7)
    assert episode_infraction_score(summary(route_completion=0.3)) == 1.0
    table = aggregate([crash, summary(route_completion=0.3, success=False)])["overall"]
    # the mean over episodes, independent of route completion (DS is not RC x IS on average)
    assert table["infraction_score"] == pytest.approx((0.42 + 1.0) / 2)


def test_hand_computed_scores():
    # two red lights and a timeout
    s = summary(route_completion=0.5, success=False, red_light=2, timed_out=True)
    assert episode_driving_score(s) == pytest.approx(100 * 0.5 * 0.7**2 * 0.7)
    # static hit + 25 % of the episode off the road
    s = summary(route_completion=0.9, success=False, hit_static=True, off_road_steps=50)
    assert episode_driving_score(s) == pytest.approx(100 * 0.9 * 0.65 * 0.75)
    # 12 s over the limit = 3 started 5-s speeding infractions
    s = summary(speeding_steps=120)
    assert episode_driving_score(s) == pytest.approx(100 * 0.8**3)
    assert episode_driving_score(summary(speeding_steps=1)) == pytest.approx(80.0)
    # route completion is clipped to [0, 1]
    assert episode_driving_score(summary(route_completion=1.3)) == pytest.approx(100.0)


def test_penalties_are_a_dict_argument():
    s = summary(route_completion=1.0, crashed=True, success=False)
    assert episode_driving_score(s, penalties={"vehicle": 0.5}) == pytest.approx(50.0)
    factors = episode_penalties(s)
    assert set(factors) == set(DEFAULT_PENALTIES) and factors["vehicle"] == 0.6
    s = summary(vehicle_collisions=2, crashed=True, success=False)  # a count wins
    assert episode_driving_score(s) == pytest.approx(100 * 0.36)
    with pytest.raises(ValueError, match="unknown penalty"):
        episode_driving_score(s, penalties={"pedestrian": 0.5})


def test_missing_keys_are_named():
    s = summary()
    del s["red_light"]
    with pytest.raises(ValueError, match="red_light"):
        episode_driving_score(s)
    assert "wall_time" in SUMMARY_KEYS


def test_outcomes_are_exclusive():
    assert episode_outcome(summary()) == "success"
    assert episode_outcome(summary(success=False, crashed=True, timed_out=True)) == "crash"
    assert episode_outcome(summary(success=False, hit_static=True)) == "crash"
    assert episode_outcome(summary(success=False, timed_out=True)) == "overtime"
    assert episode_outcome(summary(success=False, blocked_steps=100)) == "overtime"
    assert episode_outcome(summary(success=False, blocked_steps=99)) == "other"


# ---------------------------------------------------------------------- aggregation


def suite() -> list[dict]:
    return [
        summary(scenario="overtake", ability="overtaking"),
        summary(
            scenario="overtake",
            ability="overtaking",
            success=False,
            crashed=True,
            route_completion=0.5,
        ),
        summary(
            scenario="hard_brake",
            ability="emergency_brake",
            success=False,
            timed_out=True,
            route_completion=0.6,
        ),
        summary(scenario="intersection", ability="give_way"),
        summary(
            scenario="roundabout",
            ability="give_way",
            success=False,
            crashed=True,
            red_light=1,
            route_completion=0.3,
        ),
        summary(
            scenario="ramp_merge",
            ability="merging",
            success=False,
            off_road_steps=20,
            route_completion=0.9,
        ),
        summary(scenario="traffic_light", ability="traffic_sign", red_light=1, speeding_steps=30),
    ]


def test_aggregate_keys_and_ranges():
    out = aggregate(suite())
    assert set(out) == {"overall", "per_scenario", "per_ability"}
    assert set(out["per_ability"]) == set(ABILITIES)
    assert set(out["per_scenario"]) == {
        "overtake",
        "hard_brake",
        "intersection",
        "roundabout",
        "ramp_merge",
        "traffic_light",
    }
    tables = [out["overall"], *out["per_scenario"].values(), *out["per_ability"].values()]
    for t in tables:
        for key in (
            "driving_score",
            "success_rate",
            "route_completion",
            "crash_rate",
            "overtime_rate",
            "episodes",
        ):
            assert key in t
        assert 0.0 <= t["driving_score"] <= 100.0
        for key in (
            "success_rate",
            "route_completion",
            "crash_rate",
            "overtime_rate",
            "other_rate",
        ):
            assert 0.0 <= t[key] <= 1.0
        assert t["success_rate"] + t["crash_rate"] + t["overtime_rate"] + t[
            "other_rate"
        ] == pytest.approx(1.0)
    json.dumps(out)  # JSON-ready


def test_aggregate_values():
    out = aggregate(suite())
    o = out["overall"]
    assert o["episodes"] == 7
    assert o["success_rate"] == pytest.approx(3 / 7)
    assert o["crash_rate"] == pytest.approx(2 / 7)
    assert o["overtime_rate"] == pytest.approx(1 / 7)
    assert o["infractions"]["vehicle_collisions"] == 2
    assert o["infractions"]["red_lights"] == 2
    assert o["infractions"]["speeding_s"] == pytest.approx(3.0)
    assert o["infractions_per_km"] is None and o["km_driven"] is None  # no distances given
    assert o["avg_time"] == pytest.approx(20.0) and o["avg_wall_time"] == pytest.approx(2.0)
    ov = out["per_scenario"]["overtake"]
    assert ov["episodes"] == 2 and ov["success_rate"] == 0.5
    assert ov["driving_score"] == pytest.approx((100 + 100 * 0.5 * 0.6) / 2)
    assert ov["route_completion"] == pytest.approx(0.75)
    gw = out["per_ability"]["give_way"]
    assert gw["driving_score"] == pytest.approx((100 + 100 * 0.3 * 0.6 * 0.7) / 2)
    ds = [episode_driving_score(s) for s in suite()]
    assert o["driving_score"] == pytest.approx(np.mean(ds))


def test_multi_ability_is_the_mean_success_over_abilities():
    out = aggregate(suite())
    rates = {a: out["per_ability"][a]["success_rate"] for a in ABILITIES}
    assert rates == {
        "merging": 0.0,
        "overtaking": 0.5,
        "emergency_brake": 0.0,
        "give_way": 0.5,
        "traffic_sign": 1.0,
    }
    assert out["overall"]["multi_ability"] == pytest.approx(np.mean(list(rates.values())))
    assert out["overall"]["abilities_evaluated"] == 5
    # the episode-weighted success rate differs from the ability mean
    assert out["overall"]["success_rate"] != pytest.approx(out["overall"]["multi_ability"])
    part = aggregate([summary(ability="merging"), summary(ability="give_way", success=False)])
    assert part["overall"]["multi_ability"] == pytest.approx(0.5)
    assert part["overall"]["abilities_missing"] == ["overtaking", "emergency_brake", "traffic_sign"]


def test_infractions_per_km_with_distances():
    runs = [
        summary(crashed=True, success=False, route_completion=0.5, route_length=1000.0),
        summary(red_light=1, distance=1500.0),
    ]
    o = aggregate(runs)["overall"]
    assert o["km_driven"] == pytest.approx(2.0)
    assert o["infractions_per_km"]["vehicle_collisions"] == pytest.approx(0.5)
    assert o["infractions_per_km"]["red_lights"] == pytest.approx(0.5)


def test_aggregate_needs_episodes():
    with pytest.raises(ValueError):
        aggregate([])


# ---------------------------------------------------------------------- open loop


def test_open_loop_l2_ade_fde():
    target = np.zeros((2, 4, 2))
    target[..., 0] = np.arange(1, 5) * 5.0
    pred = target.copy()
    pred[0, :, 1] = [0.0, 1.0, 2.0, 3.0]  # drifts left
    pred[1, :, 0] += 4.0  # 4 m too far at every step
    m = open_loop_metrics(pred, target)
    assert m["l2_per_step"] == pytest.approx([2.0, 2.5, 3.0, 3.5])
    assert m["l2"] == pytest.approx({"0.5s": 2.0, "1s": 2.5, "1.5s": 3.0, "2s": 3.5})
    assert m["l2_mean"] == pytest.approx(2.75)
    assert m["ade"] == pytest.approx((1.5 + 4.0) / 2)
    assert m["fde"] == pytest.approx((3.0 + 4.0) / 2)
    # masked steps (past the episode end) are left out; FDE uses the last valid step
    mask = np.array([[True, True, False, False], [True, True, True, True]])
    m = open_loop_metrics(pred, target, mask)
    assert m["l2_per_step"] == pytest.approx([2.0, 2.5, 4.0, 4.0])
    assert m["ade"] == pytest.approx((0.5 + 4.0) / 2)
    assert m["fde"] == pytest.approx((1.0 + 4.0) / 2)
    assert "collision_rate" not in m


def test_open_loop_collisions_against_logged_neighbours():
    pred = np.zeros((3, 4, 2))
    pred[..., 0] = np.arange(1, 5) * 5.0  # straight ahead at 10 m/s
    nb = np.zeros((3, 4, 2, 6))
    nb[0, 2, 0] = [1, 15.0, 1.0, 0.0, 5.0, 2.0]  # sample 0: a car where we are at 1.5 s
    nb[1, :, 0] = [1, 15.0, 3.5, 0.0, 5.0, 2.0]  # sample 1: 3.5 m to the left, clear
    nb[2, 3, 1] = [0, 20.0, 0.0, 0.0, 5.0, 2.0]  # sample 2: absent row in our way
    m = open_loop_metrics(pred, pred, neighbours_future=nb)
    assert m["collision_rate"] == pytest.approx(1 / 3)
    assert m["collision_steps"] == pytest.approx([0.0, 0.0, 1 / 3, 0.0])
    mask = np.ones((3, 4), bool)
    mask[0, 2] = False  # an unknown future is not checked
    assert open_loop_metrics(pred, pred, mask, nb)["collision_rate"] == 0.0
    # only x, y given: heading 0, 5 m x 2 m boxes
    assert open_loop_metrics(pred, pred, neighbours_future=nb[..., :3])[
        "collision_rate"
    ] == pytest.approx(1 / 3)


def test_boxes_overlap_rotated():
    c = np.zeros(2)
    # a 5 x 2 box turned 90 degrees, 3 m to the side: its long axis reaches 2.5 m -> touches
    # our 1 m half width only if closer than 3.5 m
    assert boxes_overlap(c, 0.0, 5.0, 2.0, np.array([0.0, 3.4]), math.pi / 2, 5.0, 2.0)
    assert not boxes_overlap(c, 0.0, 5.0, 2.0, np.array([0.0, 3.6]), math.pi / 2, 5.0, 2.0)
    # diagonal: axis-aligned bounding boxes would overlap, the rotated ones do not
    assert not boxes_overlap(c, math.pi / 4, 5.0, 2.0, np.array([3.0, -3.0]), math.pi / 4, 5.0, 2.0)
