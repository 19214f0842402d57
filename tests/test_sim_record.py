"""drivelab.sim.record and drivelab.sim.bev on a tiny straight-road scenario built here.

The scenario (:class:`StraightRouteEnv`) depends only on drivelab.sim.base: a 3-lane, 1 km
straight highway-env road (lanes 4 m apart, world y = 0, 4, 8; world y grows to the ego's
*right*), the ego on lane 1 driving +x, optional IDM cars and one stop-line signal.
test_control.py imports it too.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from highway_env import utils
from highway_env.envs.highway_env import HighwayEnv
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.objects import Obstacle

from drivelab.errors import DataError
from drivelab.schema import BEV_CHANNELS, STEP_FIELDS
from drivelab.sim.base import BASE_CONFIG, ScenarioMixin, ScenarioStatus, Signal
from drivelab.sim.bev import BEVRasterizer
from drivelab.sim.record import (
    StepRecorder,
    check_steps,
    downsample,
    future_neighbours,
    future_waypoints,
    stack_steps,
)

CH = {name: k for k, name in enumerate(BEV_CHANNELS)}


class StraightRouteEnv(ScenarioMixin, HighwayEnv):
    """Minimal drivelab scenario: straight 3-lane road, route = the ego's start lane."""

    ability = "overtaking"
    expert_kind = "idm"

    @classmethod
    def default_config(cls) -> dict:
        cfg = super().default_config()
        utils.update_config(cfg, dict(BASE_CONFIG))
        cfg.update(
            {
                "lanes_count": 3,
                "road_length": 1000.0,
                "duration": 30,
                "ego_lane": 1,
                "ego_x": 50.0,
                "ego_speed": 20.0,
                "ego_heading": 0.0,
                "ego_lateral": 0.0,
                "npcs": [],
                "obstacles": [],
                "signal": None,
            }
        )
        return cfg

    def _create_road(self) -> None:
        net = RoadNetwork.straight_road_network(
            self.config["lanes_count"], length=self.config["road_length"], speed_limit=30
        )
        self.road = Road(network=net, np_random=self.np_random, record_history=False)

    def _create_vehicles(self) -> None:
        c = self.config
        lane = self.road.network.get_lane(("0", "1", c["ego_lane"]))
        ego = self.action_type.vehicle_class(
            self.road,
            lane.position(c["ego_x"], c["ego_lateral"]),
            lane.heading_at(c["ego_x"]) + c["ego_heading"],
            c["ego_speed"],
        )
        self.controlled_vehicles = [ego]
        self.road.vehicles.append(ego)
        for lane_id, x, speed in c["npcs"]:
            ln = self.road.network.get_lane(("0", "1", lane_id))
            self.road.vehicles.append(
                IDMVehicle(self.road, ln.position(x, 0), 0.0, speed, target_speed=speed)
            )
        for lane_id, x in c["obstacles"]:
            ln = self.road.network.get_lane(("0", "1", lane_id))
            self.road.objects.append(Obstacle(self.road, ln.position(x, 0)))

    def _lane(self):
        return self.road.network.get_lane(("0", "1", self.config["ego_lane"]))

    def route_lanes(self):
        return [("0", "1", self.config["ego_lane"])]

    def route_length(self) -> float:
        return self.config["road_length"] - self.config["ego_x"]

    def route_progress(self) -> float:
        return max(
            0.0, self._lane().local_coordinates(self.vehicle.position)[0] - self.config["ego_x"]
        )

    def command(self) -> int:
        return 1

    def goal_position(self) -> np.ndarray:
        return self._lane().position(self._lane().length, 0.0)

    def signals(self) -> list[Signal]:
        if self.config["signal"] is None:
            return []
        x, state = self.config["signal"]
        return [
            Signal(
                tuple(self._lane().position(x, 0.0)),
                0.0,
                state,
                ("0", "1", self.config["ego_lane"]),
            )
        ]

    def status(self) -> ScenarioStatus:
        return ScenarioStatus(
            route_completion=min(1.0, self.route_progress() / self.route_length()),
            crashed=self.vehicle.crashed,
            off_road=not self.vehicle.on_road,
        )


def make_env(**config) -> StraightRouteEnv:
    env = StraightRouteEnv(config=config, render_mode="rgb_array")
    env.reset(seed=0)
    return env


@pytest.fixture(autouse=True)
def _no_dummy_driver(monkeypatch):
    """Rendering tests run with SDL_VIDEODRIVER unset (the dummy driver blanks frames)."""
    monkeypatch.delenv("SDL_VIDEODRIVER", raising=False)


@pytest.fixture(scope="module")
def traffic_env():
    return make_env(npcs=[[1, 70.0, 18.0], [0, 60.0, 20.0], [2, 35.0, 22.0]], signal=[90.0, "red"])


# ---------------------------------------------------------------------- record


def test_record_matches_step_fields(traffic_env):
    rec = StepRecorder()
    steps = []
    for _ in range(6):
        action = np.array([0.2, 0.0], dtype=np.float32)
        steps.append(rec.record(traffic_env, action))
        traffic_env.step(action)
    assert set(steps[0]) == set(STEP_FIELDS)
    ep = stack_steps(steps)
    shapes = {k: (6, *v) for k, v in rec.step_shapes().items()}
    for key, (_, dtype) in STEP_FIELDS.items():
        assert ep[key].dtype == np.dtype(dtype), key
        assert ep[key].shape == shapes[key], key
    assert ep["image"].shape == (6, 3, 64, 64)
    assert ep["bev"].shape == (6, len(BEV_CHANNELS), 64, 64)
    assert ep["neighbours"].shape == (6, 8, 7)
    check_steps(ep)
    # the ego accelerated from 20 m/s by 0.2 * 5 m/s^2 and recorded what it applied
    assert ep["ego"][0, 0] == pytest.approx(20.0)
    assert ep["ego"][-1, 3] == pytest.approx(1.0)
    assert ep["ego"][-1, 0] == pytest.approx(20.5, abs=1e-4)
    assert np.all(ep["command"] == 1)
    np.testing.assert_allclose(ep["pose"][:, 2], 0.0, atol=1e-6)
    np.testing.assert_allclose(np.diff(ep["pose"][:, 0]), ep["ego"][:-1, 0] * 0.1, rtol=1e-4)


def test_bev_can_be_skipped(traffic_env):
    rec = StepRecorder(image_size=[32, 32], bev=False)
    step = rec.record(traffic_env, [0.0, 0.0])
    assert "bev" not in step and set(step) == set(STEP_FIELDS) - {"bev"}
    assert rec.bev_size is None and step["image"].shape == (3, 32, 32)
    assert StepRecorder(bev={"size": 32, "resolution": 2.0}).bev_size == (32, 32)


def test_check_steps_names_the_problem(traffic_env):
    ep = stack_steps([StepRecorder().record(traffic_env, [0.0, 0.0])])
    bad = dict(ep, ego=ep["ego"].astype(np.float64))
    with pytest.raises(DataError, match="ego dtype float64"):
        check_steps(bad)
    with pytest.raises(DataError, match="missing"):
        check_steps({k: v for k, v in ep.items() if k != "bev"})
    with pytest.raises(DataError, match="bev has 5 channels"):
        check_steps(dict(ep, bev=ep["bev"][:, :5]))


def test_ego_goal_and_neighbours_follow_the_ego_frame():
    """Offsets to the right in highway-env (+y world) are negative in drivelab's ego frame."""
    env = make_env(ego_lateral=0.5, ego_heading=0.1, npcs=[[1, 80.0, 15.0], [0, 58.0, 20.0]])
    rec = StepRecorder(neighbours=4)
    ego = rec.ego_state(env)
    assert ego[1] == pytest.approx(-0.1, abs=1e-6)  # heading 0.1 rad to the right
    assert ego[4] == pytest.approx(-0.5, abs=1e-6)  # 0.5 m right of the lane centre
    env.step(np.array([0.5, 0.2]))
    ego = rec.ego_state(env)
    assert ego[2] == pytest.approx(-0.2 * np.pi / 4, abs=1e-6)  # steering right -> negative
    assert ego[3] == pytest.approx(2.5, abs=1e-6)
    step = rec.record(env, [0.0, 0.0])
    u = env.unwrapped
    goal_world = u.goal_position()
    assert step["goal_xy"][0] == pytest.approx(goal_world[0] - u.vehicle.position[0], rel=0.02)
    nb = step["neighbours"]
    assert nb.shape == (4, 7) and nb[:2, 0].tolist() == [1.0, 1.0] and not nb[2:].any()
    d = np.linalg.norm(nb[:2, 1:3] - u.vehicle.position, axis=1)
    assert d[0] <= d[1]  # nearest first
    assert nb[0, 6] == pytest.approx(5.0)


def test_neighbours_include_static_obstacles():
    env = make_env(obstacles=[[1, 65.0]])
    with_objects = StepRecorder().neighbours(env)
    without = StepRecorder(include_objects=False).neighbours(env)
    assert with_objects[0, 0] == 1.0 and with_objects[0, 1] == pytest.approx(65.0)
    assert not without.any()


# ---------------------------------------------------------------------- images


def test_images_are_not_blank(traffic_env):
    rec = StepRecorder(image_size=64)
    img = rec.image(traffic_env)
    assert img.shape == (3, 64, 64) and img.dtype == np.uint8
    assert img.astype(np.float64).var() > 10.0
    assert StepRecorder(image_size=(48, 40)).image(traffic_env).shape == (3, 48, 40)


def test_downsample_is_an_area_mean():
    rng = np.random.default_rng(0)
    big = rng.integers(0, 256, size=(128, 128, 3), dtype=np.uint8)
    small = downsample(big, (64, 64))
    ref = big.reshape(64, 2, 64, 2, 3).astype(np.float64).mean(axis=(1, 3)).transpose(2, 0, 1)
    assert np.abs(small - ref).max() <= 0.5 + 1e-9


def test_dummy_video_driver_is_refused(traffic_env, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    with pytest.raises(DataError, match="SDL_VIDEODRIVER=dummy"):
        StepRecorder().image(traffic_env)
    with pytest.raises(DataError, match="SDL_VIDEODRIVER=dummy"):
        StepRecorder().record(traffic_env, [0.0, 0.0])


_RENDER_SCRIPT = textwrap.dedent("""
    import gymnasium as gym, highway_env, numpy as np
    env = gym.make("highway-fast-v0", render_mode="rgb_array",
                   config={"screen_width": 128, "screen_height": 128})
    env.reset(seed=0)
    raw = np.asarray(env.render())
    print(int(raw.sum()), float(raw.std()))
""")


@pytest.mark.parametrize("driver,blank", [("dummy", True), ("offscreen", False)])
def test_video_driver_in_a_fresh_process(driver, blank):
    """Why the recorder refuses the dummy driver: under SDL_VIDEODRIVER=dummy highway-env
    renders all-black frames (docs/architecture.md); offscreen renders a real image. A fresh
    interpreter per driver (only highway-env imported, to keep it quick), since pygame and
    highway-env's viewer read the variable when they start."""
    env = {k: v for k, v in os.environ.items() if k != "SDL_VIDEODRIVER"}
    env["SDL_VIDEODRIVER"] = driver
    proc = subprocess.run(
        [sys.executable, "-c", _RENDER_SCRIPT], capture_output=True, text=True, timeout=120, env=env
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    total, std = proc.stdout.split()[-2:]
    assert (int(total) == 0) is blank
    assert (float(std) == 0.0) is blank


# ---------------------------------------------------------------------- BEV


def _pixels(channel: np.ndarray) -> set[tuple[int, int]]:
    return {(int(r), int(c)) for r, c in zip(*np.nonzero(channel), strict=True)}


def test_bev_ego_box_at_the_expected_pixels(traffic_env):
    bev = BEVRasterizer()(traffic_env)
    assert bev.shape == (len(BEV_CHANNELS), 64, 64) and bev.dtype == np.uint8
    # 5 m x 2 m at 1 m/px, centre 48 m below the top edge, centred across
    assert _pixels(bev[CH["ego"]]) == {(r, c) for r in range(45, 51) for c in (31, 32)}
    assert set(np.unique(bev[CH["ego"]])) == {0, 255}


def test_bev_vehicle_ahead_appears_ahead():
    env = make_env(npcs=[[1, 70.0, 20.0], [0, 62.0, 20.0]])  # ego at x = 50 on lane 1
    veh = BEVRasterizer()(env)[CH["vehicles"]]
    same_lane = {(r, c) for r in range(25, 31) for c in (31, 32)}  # 20 m ahead
    left_lane = {(r, c) for r in range(33, 39) for c in (27, 28)}  # 12 m ahead, 4 m left
    assert _pixels(veh) == same_lane | left_lane


def test_bev_rotates_with_the_ego_heading():
    """Ego heading 0.3 rad to the right of the road: a car straight down the road is to the
    ego's left, at x = 20 cos 0.3, y = 20 sin 0.3 in the ego frame."""
    env = make_env(ego_heading=0.3, npcs=[[1, 70.0, 20.0]])
    veh = BEVRasterizer()(env)[CH["vehicles"]]
    rows, cols = np.nonzero(veh)
    x = 48 - (rows.mean() + 0.5)
    y = 32 - (cols.mean() + 0.5)
    assert x == pytest.approx(20 * np.cos(0.3), abs=0.6)
    assert y == pytest.approx(20 * np.sin(0.3), abs=0.6)


def test_bev_road_lines_route_and_signal():
    env = make_env(signal=[70.0, "red"])
    bev = BEVRasterizer()(env)
    row = 10  # a row ahead of the ego, away from the signal
    # road from world y = -2 (6 m left of the ego) to y = 10 (6 m right): columns 26-37
    assert np.flatnonzero(bev[CH["drivable"], row]).tolist() == list(range(26, 38))
    # route = the ego's lane, 2 m either side: columns 30-33
    assert np.flatnonzero(bev[CH["route"], row]).tolist() == list(range(30, 34))
    lines = bev[CH["lane_lines"], row]
    assert lines[26] == 255 and lines[38] == 255  # continuous road edges
    assert lines[30] == 128 and lines[34] == 128  # striped lane separators
    assert set(np.flatnonzero(lines)) == {26, 30, 34, 38}
    sig = bev[CH["signal"]]
    assert set(np.unique(sig)) == {0, 255}
    rows = np.flatnonzero(sig.any(axis=1))
    assert set(rows) <= {27, 28} and 27 in rows  # 20 m ahead
    assert np.flatnonzero(sig[27]).tolist() == list(range(30, 34))  # across the ego's lane
    env.unwrapped.config["signal"] = [70.0, "green"]
    assert set(np.unique(BEVRasterizer()(env)[CH["signal"]])) == {0, 128}


def test_bev_static_obstacle_is_drawn():
    env = make_env(obstacles=[[2, 60.0]])  # 2 m x 2 m, 10 m ahead, 4 m right
    veh = BEVRasterizer()(env)[CH["vehicles"]]
    assert _pixels(veh) == {(r, c) for r in (37, 38) for c in (35, 36)}


def test_bev_is_fast(traffic_env):
    bev = BEVRasterizer()
    bev(traffic_env)
    n = 40
    t0 = time.perf_counter()
    for _ in range(n):
        bev(traffic_env)
    per_frame = (time.perf_counter() - t0) / n
    print(f"BEV {per_frame * 1e3:.2f} ms/frame")
    assert per_frame < 0.010  # target 3 ms; generous for a loaded 2-core machine


# ---------------------------------------------------------------------- labels


def test_future_waypoints_straight_and_episode_end():
    t = np.arange(12, dtype=np.float64)
    poses = np.stack([100 + 2.0 * t, np.full_like(t, 4.0), np.zeros_like(t)], axis=1)
    wp, mask = future_waypoints(poses, horizon=4, step=5)
    assert wp.shape == (12, 4, 2) and wp.dtype == np.float32 and mask.dtype == bool
    np.testing.assert_allclose(wp[0], [[10, 0], [20, 0], [22, 0], [22, 0]], atol=1e-5)
    assert mask[0].tolist() == [True, True, False, False]
    assert mask[6].tolist() == [True, False, False, False]
    np.testing.assert_allclose(wp[11], 0.0, atol=1e-6)  # last step: repeats its own pose
    assert not mask[11].any()


def test_future_waypoints_rotate_into_the_ego_frame():
    # heading pi/2 points along world +y: motion along +y is straight ahead
    poses = np.array([[0.0, 0.1 * k, np.pi / 2] for k in range(11)])
    wp, _ = future_waypoints(poses, horizon=2, step=5)
    np.testing.assert_allclose(wp[0], [[0.5, 0.0], [1.0, 0.0]], atol=1e-6)


def test_future_waypoints_on_a_left_turn():
    """A left turn on a circle of radius 20 m: in highway-env's y-down world the heading
    decreases; in the ego frame the waypoints bend to +y (left)."""
    r, w = 20.0, 0.02  # rad per step
    th = w * np.arange(26)
    poses = np.stack([r * np.sin(th), -r * (1 - np.cos(th)), -th], axis=1)
    wp, mask = future_waypoints(poses, horizon=4, step=5)
    assert mask[0].all()
    a = w * 5 * np.arange(1, 5)
    np.testing.assert_allclose(wp[0], np.stack([r * np.sin(a), r * (1 - np.cos(a))], 1), atol=1e-4)
    np.testing.assert_allclose(wp[3], wp[0], atol=1e-4)  # the same arc from any point on it


def test_future_neighbours_in_the_ego_frame():
    t = np.arange(11, dtype=np.float64)
    poses = np.stack([t, np.zeros_like(t), np.zeros_like(t)], axis=1)  # 1 m per step
    nb = np.zeros((11, 2, 7))
    nb[:, 0] = [1, 30.0, 4.0, 5.0, 0, 0.2, 5.0]  # 4 m to the right, heading 0.2 right
    nb[:, 0, 1] += 0.5 * t  # 0.5 m per step
    out = future_neighbours(nb, poses, horizon=2, step=5)
    assert out.shape == (11, 2, 2, 6)
    # where it will be at t + 5 and t + 10, seen from the ego at t (the waypoints' frame)
    np.testing.assert_allclose(out[0, 0, 0], [1, 32.5, -4.0, -0.2, 5.0, 2.0], atol=1e-5)
    np.testing.assert_allclose(out[0, 1, 0, 1:3], [35.0, -4.0], atol=1e-5)
    np.testing.assert_allclose(out[3, 0, 0, 1:3], [34.0 - 3.0, -4.0], atol=1e-5)
    assert not out[0, :, 1].any()  # absent rows stay zero
    assert out[8, 0, 0, 0] == 0.0  # past the end
