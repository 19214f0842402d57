"""drivelab.sim.control.PIDController closed-loop on the tiny straight road of
test_sim_record (3 lanes at world y = 0, 4, 8; the ego starts on lane 1 at x = 50), plus the
constant-velocity reference planner driving through it.

The "planner" in these tests is a reference path in the world (the lane centre, a lane
change, a stop) sampled at the 2 Hz waypoint times from the ego's current position and
turned into the ego frame each control step, as a learned planner's output would be.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_sim_record import make_env

from drivelab.compose import build_component
from drivelab.contracts import Planner
from drivelab.schema import EGO_SCALE
from drivelab.sim.base import world_to_ego
from drivelab.sim.control import PIDController

TIMES = 0.5 * np.arange(1, 5)  # waypoint k at (k + 1) * 0.5 s


def drive(ctrl, plan, seconds: float, **env_config):
    """Run ``ctrl`` on ``plan(ego, t) -> world waypoints [4, 2]`` at 10 Hz; per-step log."""
    env = make_env(**env_config)
    ego = env.unwrapped.vehicle
    ctrl.reset()
    log = {"lat": [], "speed": [], "x": [], "y": [], "on_road": [], "lane": [], "action": []}
    for k in range(int(seconds * 10)):
        wp = world_to_ego(plan(ego, 0.1 * k), ego.position, ego.heading)
        action = ctrl(wp, ego.speed)
        env.step(action)
        ego = env.unwrapped.vehicle
        log["lat"].append(ego.lane.local_coordinates(ego.position)[1])
        log["speed"].append(ego.speed)
        log["x"].append(ego.position[0])
        log["y"].append(ego.position[1])
        log["on_road"].append(ego.on_road)
        log["lane"].append(ego.lane_index[2])
        log["action"].append(action)
    return {k: np.asarray(v) for k, v in log.items()}


def lane_centre(speed: float, lane_y: float = 4.0):
    return lambda ego, t: np.stack([ego.position[0] + speed * TIMES, np.full(4, lane_y)], 1)


def test_keeps_lane_and_speed_on_a_straight_path():
    # start 0.3 m right of the centre, heading 0.05 rad off
    log = drive(
        PIDController(), lane_centre(20.0), 20.0, ego_speed=20.0, ego_lateral=0.3, ego_heading=0.05
    )
    mean_lat = np.abs(log["lat"]).mean()
    print(
        f"straight 20 m/s, 20 s: mean |lateral| {mean_lat:.3f} m, "
        f"max |speed error| {np.abs(log['speed'] - 20).max():.3f} m/s"
    )
    assert mean_lat < 0.3
    assert np.abs(log["lat"][30:]).max() < 0.1  # settled after 3 s
    assert np.abs(log["speed"] - 20.0).max() < 1.0
    assert log["on_road"].all() and (log["lane"] == 1).all()
    assert np.abs(log["action"]).max() <= 1.0


@pytest.mark.parametrize("v0,v_ref", [(15.0, 20.0), (25.0, 20.0), (8.0, 5.0)])
def test_reaches_the_planned_speed(v0, v_ref):
    log = drive(PIDController(), lane_centre(v_ref), 10.0, ego_speed=v0)
    assert np.abs(log["speed"][50:] - v_ref).max() < 1.0  # within 1 m/s after 5 s
    assert np.abs(log["lat"]).mean() < 0.3


def test_stops_for_a_stopping_plan():
    """A planned stop: decelerate at 3 m/s^2 from 20 m/s to a stop ~67 m ahead."""
    x0, v0, dec = 50.0, 20.0, 3.0
    t_stop = v0 / dec
    stop_x = x0 + v0 * t_stop - 0.5 * dec * t_stop**2

    def plan(ego, t):
        tt = np.minimum(t + TIMES, t_stop)
        return np.stack([x0 + v0 * tt - 0.5 * dec * tt**2, np.full(4, 4.0)], 1)

    log = drive(PIDController(), plan, 12.0, ego_speed=v0)
    print(f"stop: final speed {log['speed'][-1]:.4f} m/s, overshoot {log['x'][-1] - stop_x:.2f} m")
    assert log["speed"][-1] == pytest.approx(0.0, abs=1e-6)
    assert log["speed"].min() >= -1e-6  # never reverses (float32 actions: ~1e-8 rounding)
    assert abs(log["x"][-1] - stop_x) < 1.0
    assert np.abs(log["lat"]).max() < 0.1


def test_stops_when_every_waypoint_is_here():
    log = drive(PIDController(), lambda ego, t: np.tile(ego.position, (4, 1)), 6.0, ego_speed=20.0)
    stopped = np.flatnonzero(np.abs(log["speed"]) <= 1e-6)
    assert len(stopped) and stopped[0] <= 41  # full brake: 20 m/s at 5 m/s^2 is 4 s
    assert (np.abs(log["speed"][stopped[0] :]) <= 1e-6).all()  # stays stopped, no reversing
    assert (np.asarray(log["action"])[stopped[0] + 1 :, 0] == 0).all()


def test_changes_lane_without_leaving_the_road():
    """A 60 m smooth lane change from lane 1 (y = 4) to lane 2 (y = 8) at 25 m/s."""

    def plan(ego, t):
        xs = ego.position[0] + 25.0 * TIMES
        u = np.clip((xs - 100.0) / 60.0, 0.0, 1.0)
        return np.stack([xs, 4.0 + 4.0 * u * u * (3 - 2 * u)], 1)

    log = drive(PIDController(), plan, 8.0, ego_speed=25.0)
    print(f"lane change: final y {log['y'][-1]:.3f} (target 8), max y {log['y'].max():.3f}")
    assert log["lane"][0] == 1 and log["lane"][-1] == 2
    assert log["y"][-1] == pytest.approx(8.0, abs=0.2)
    assert log["y"].max() < 8.5  # no overshoot into the road edge (y = 10)
    assert log["on_road"].all()


def test_reset_clears_the_integrators_and_gains_are_arguments():
    ctrl = PIDController(
        long_kp=5.0, long_ki=0.5, long_kd=1.0, lat_kp=0.75, lat_ki=0.75, lat_kd=0.3, buffer=40
    )
    assert ctrl.speed_pid.n == 40 and ctrl.turn_pid.kp == 0.75
    for _ in range(10):
        ctrl(np.array([[10.0, 2.0], [20.0, 4.0]]), 10.0)
    assert any(ctrl.speed_pid.window) and any(ctrl.turn_pid.window)
    ctrl.reset()
    assert not any(ctrl.speed_pid.window) and not any(ctrl.turn_pid.window)
    assert len(ctrl.speed_pid.window) == 40


def test_signs_and_range():
    ctrl = PIDController()
    left = ctrl(np.array([[10.0, 1.0], [20.0, 3.0], [30.0, 6.0], [40.0, 10.0]]), 20.0)
    ctrl.reset()
    right = ctrl(np.array([[10.0, -1.0], [20.0, -3.0], [30.0, -6.0], [40.0, -10.0]]), 20.0)
    assert left[1] < 0 < right[1]  # ego-frame left (+y) is highway-env's negative steer
    assert left[1] == pytest.approx(-right[1])
    rng = np.random.default_rng(0)
    for _ in range(50):
        act = ctrl(rng.normal(0, 20, size=(4, 2)), float(rng.uniform(0, 30)))
        assert act.dtype == np.float32 and np.all(np.abs(act) <= 1.0)
    with pytest.raises(ValueError):
        ctrl(np.array([[np.nan, 0.0]]), 1.0)


def test_constant_velocity_planner_keeps_lane_and_speed():
    planner = build_component(
        "planner",
        {"name": "constant_velocity", "in_dim": 16, "goal_dim": 5, "ego_dim": 5, "horizon": 4},
    )
    assert isinstance(planner, Planner) and planner.horizon == 4
    assert not list(planner.parameters())
    ego = torch.tensor([[20.0, 0, 0, 0, 0], [10.0, 0, 0, 0, 0], [-1.0, 0, 0, 0, 0]])
    ego[:, 0] /= EGO_SCALE[0]  # the window source normalises the speed
    out = planner(torch.zeros(3, 7, 16), torch.zeros(3, 5), ego).waypoints
    assert out.shape == (3, 4, 2)
    torch.testing.assert_close(out[0], torch.tensor([[10.0, 0], [20, 0], [30, 0], [40, 0]]))
    torch.testing.assert_close(out[1, :, 0], torch.tensor([5.0, 10, 15, 20]))
    assert (out[2] == 0).all()  # reversing speeds plan a standstill

    # closed loop: its plan through the PID holds 20 m/s in the lane
    ctrl = PIDController()

    def plan(ego_vehicle, t):
        e = torch.zeros(1, 5)
        e[0, 0] = ego_vehicle.speed / EGO_SCALE[0]
        wp = planner(torch.zeros(1, 1, 16), torch.zeros(1, 5), e).waypoints[0].numpy()
        c, s = np.cos(ego_vehicle.heading), np.sin(ego_vehicle.heading)
        # back to the world frame (x forward, y left -> highway-env y right)
        return ego_vehicle.position + np.stack(
            [c * wp[:, 0] + s * wp[:, 1], s * wp[:, 0] - c * wp[:, 1]], 1
        )

    log = drive(ctrl, plan, 10.0, ego_speed=20.0)
    assert np.abs(log["speed"] - 20.0).max() < 0.1
    assert np.abs(log["lat"]).max() < 0.05


def _oracle_run(expert_state: str, steps: int, seed: int = 100007):
    """The waypoint oracle (conf/controller/pid.yaml gains) on overtake ``seed``: per-step
    target lane of the oracle's expert, ego y, and the final ScenarioStatus."""
    from omegaconf import OmegaConf

    from drivelab.config import compose
    from drivelab.eval.agent import WaypointOracle
    from drivelab.sim.suite import make_env as make_scenario

    gains = OmegaConf.to_container(compose([]).controller, resolve=True)  # conf/controller/pid
    env = make_scenario("overtake", render=False)
    env.reset(seed=seed)
    oracle = WaypointOracle(PIDController(**gains), expert_state=expert_state)
    oracle.reset(env)
    lanes, ys, info = [], [], {}
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(oracle.act(env, {}))
        lanes.append(oracle.expert.target_lane_index[2])
        ys.append(env.unwrapped.vehicle.position[1])
        if terminated or truncated:
            break
    env.close()
    return np.asarray(lanes), np.asarray(ys), info.get("drivelab", {})


def test_waypoint_oracle_keeps_its_plans_lane_change():
    """Overtake seed 100007 (leader at 3.3 m/s): the PID starts the planned lane change
    before the expert's lane-change timer fires. Carrying the shadow expert's decisions
    ("plan") commits to the change and overtakes as the expert does (168 steps); an expert
    run on the real env ("real") sees the ego 0.6 m off its lane centre, counts itself as
    still changing back into it, never targets lane 0 and the ego straddles the lanes."""
    lanes, ys, status = _oracle_run("plan", 300)
    assert status["success"] and not status["crashed"]
    assert len(lanes) < 190  # the expert itself needs 168 steps
    assert (lanes == 0).any() and ys.min() < 0.5  # it did drive in the left lane (y = 0)
    lanes_real, ys_real, _ = _oracle_run("real", 60)  # the first 6 s show the dead-lock
    assert not (lanes_real == 0).any() and 1.5 < ys_real[-1] < 3.5
    with pytest.raises(ValueError, match="expert_state"):
        from drivelab.eval.agent import WaypointOracle

        WaypointOracle(PIDController(), expert_state="shadow")
