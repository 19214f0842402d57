"""Episode GIFs (drivelab.eval.gifs): points land where highway-env draws them, the plan,
route, status and extras are really drawn, and each scenario's worst episode gets a GIF."""

from __future__ import annotations

import numpy as np
import pytest

from drivelab.eval import gifs
from drivelab.eval.gifs import PLAN, ROUTE, SCENE, TEXT, GifRecorder, draw, extras_rows


@pytest.fixture(scope="module")
def settings():
    from drivelab.commands.evaluate import eval_settings
    from drivelab.config import compose

    return eval_settings(compose(["scale=smoke", "data=synthetic"]))


@pytest.fixture(scope="module")
def scene(settings):
    """An overtake episode 6 steps in, driven by the constant-velocity agent (a model agent:
    it has waypoints), and the GIF frame of that step."""
    from drivelab.eval.rollout import build_agent
    from drivelab.sim.suite import make_env

    env = make_env("overtake")
    env.reset(seed=100_000)
    agent = build_agent("constant_velocity", settings)
    agent.reset(env)
    recorder = GifRecorder("overtake-100000", "constant_velocity")
    from drivelab.sim.record import StepRecorder

    rec = StepRecorder(**settings["recorder"], bev=False)
    info: dict = {}
    for _ in range(6):
        action = agent.act(env, rec.record(env, np.zeros(2, np.float32)))
        _, _, _, _, info = env.step(action)
    agent.act(env, rec.record(env, np.zeros(2, np.float32)))
    frame = recorder.snapshot(env, agent, 6, info)
    yield env, agent, recorder, frame
    env.close()


def test_points_project_where_highway_env_draws_them(scene):
    env, _, recorder, frame = scene
    from highway_env.vehicle.graphics import VehicleGraphics

    assert frame.image.shape == (SCENE, SCENE, 3)
    drawn = 0
    for v in env.unwrapped.road.vehicles:
        x, y = frame.pixels(v.position)
        assert (int(x), int(y)) == recorder.viewer.sim_surface.vec2pix(v.position)
        if 0 <= x < SCENE and 0 <= y < SCENE:  # the vehicle's body colour at its centre
            assert tuple(frame.image[int(y), int(x)]) == VehicleGraphics.get_color(v)
            drawn += 1
    assert drawn >= 2  # the ego and at least one other car in view


def test_plan_route_and_status_are_drawn(scene):
    env, agent, _, frame = scene
    image = draw(frame, "overtake-100000", "constant_velocity", rows=0)
    assert image.shape[1] == SCENE and image.shape[0] > SCENE + 3 * gifs.LINE_H
    # the plan: the agent's ego-frame waypoints, in the plan colour at their projections
    assert frame.plan is not None and len(frame.plan) == len(agent.waypoints)
    ego = env.unwrapped.vehicle
    from drivelab.sim.base import world_to_ego

    np.testing.assert_allclose(
        world_to_ego(frame.plan, ego.position, ego.heading), agent.waypoints, atol=1e-5
    )
    visible = 0
    for x, y in frame.pixels(frame.plan):
        if 0 <= x < SCENE and 0 <= y < SCENE:
            assert tuple(image[int(y), int(x)]) == PLAN
            visible += 1
    assert visible >= 2
    # the route: the band over the ego's lane, blended towards the route colour
    x, y = frame.pixels(np.asarray(ego.position) - np.array([8.0, 0.0]))  # behind the ego
    before, after = frame.image[int(y), int(x)].astype(int), image[int(y), int(x)].astype(int)
    assert np.abs(after - np.asarray(ROUTE)).sum() < np.abs(before - np.asarray(ROUTE)).sum()
    # the status panel: text on every line, and the outcome line once there is one
    panel = image[SCENE:]
    for line in range(4):
        rows = panel[4 + line * gifs.LINE_H : 4 + (line + 1) * gifs.LINE_H]
        assert (np.abs(rows.astype(int) - gifs.PANEL_BG).sum(axis=2) > 150).sum() > 50, line
    ended = draw(frame, "overtake-100000", "constant_velocity", 0, ("crash", 12.5))
    assert (ended[SCENE + 4 + 3 * gifs.LINE_H :] != image[SCENE + 4 + 3 * gifs.LINE_H :]).any()
    assert (ended[:SCENE] == image[:SCENE]).all()


def test_extras_strip_outlines_the_active_experts_and_selected_frames(scene):
    _, _, _, frame = scene
    extras = {
        "planner/routing": np.array([0.1, 0.5, 0.05, 0.35], np.float32),
        "planner/active": np.array([1, 3]),
        "temporal/scores": np.linspace(0.0, 1.0, 10).astype(np.float32),
        "temporal/selected": np.array([2, 7, 9]),
        "temporal/selected_mask": np.ones(3, bool),
        "planner/candidates": np.zeros((2, 4, 2), np.float32),
    }  # 3-D: not a row
    rows = extras_rows(extras)
    assert [(k, m) for k, _, m in rows] == [
        ("planner/routing", {1, 3}),
        ("temporal/scores", {2, 7, 9}),
    ]
    frame.extras = extras
    image = draw(frame, "x", "checkpoint", rows=len(rows))
    strip = image[SCENE + 4 * gifs.LINE_H + 8 :]
    assert strip.shape[0] >= 2 * gifs.ROW_H
    assert (strip == TEXT).all(axis=2).sum() > 20  # the outlines of the marked cells
    assert len({tuple(p) for p in strip[:, 130:].reshape(-1, 3)}) > 5  # coloured cells


def test_expert_agent_gets_its_own_future_as_the_expert_waypoints(monkeypatch):
    """agent=expert has no plan: frames wait until the positions 0.5 .. 2 s later are known."""
    from drivelab.eval.agent import ExpertAgent
    from drivelab.sim.suite import make_env

    drawn = []
    monkeypatch.setattr(
        gifs, "draw", lambda frame, *a, **k: drawn.append(frame) or np.zeros((4, 4, 3), np.uint8)
    )
    env = make_env("hard_brake")
    env.reset(seed=100_000)
    agent = ExpertAgent()
    agent.reset(env)
    recorder = GifRecorder("hard_brake-100000", "expert", horizon=4)
    try:
        for t in range(30):
            recorder.capture(env, agent, t, {})
            env.step(agent.act(env, {}))
        recorder.finish(env, agent, 30, {})
    finally:
        env.close()
    assert [f.t for f in drawn] == list(range(0, 30, 2))  # the end: drawn by write()
    first = drawn[0]
    np.testing.assert_allclose(
        first.expert, np.stack([recorder.track[5 * k] for k in (1, 2, 3, 4)])
    )
    assert first.plan is None
    assert len(drawn[-3].expert) == 1 and drawn[-1].expert is None  # steps 24, 28 (end: 30)


def test_each_scenario_gets_its_first_and_worst_gif_and_gifs_change_no_episode(settings, tmp_path):
    from PIL import Image

    from drivelab.commands.evaluate import evaluate
    from drivelab.eval.metrics import episode_driving_score

    with_gifs = evaluate(
        "constant_velocity", settings, ["hard_brake"], 3, 100_000, 1, tmp_path, gifs_per_scenario=1
    )
    plain = evaluate(
        "constant_velocity", settings, ["hard_brake"], 3, 100_000, 1, None, gifs_per_scenario=0
    )
    timing = ("wall_time", "agent_cpu_s", "sim_cpu_s", "observe_cpu_s")
    assert [{k: v for k, v in e.items() if k not in timing} for e in with_gifs["episodes"]] == [
        {k: v for k, v in e.items() if k not in timing} for e in plain["episodes"]
    ]
    scores = {e["episode"]: episode_driving_score(e) for e in plain["episodes"]}
    worst = min(scores, key=lambda n: (scores[n], n))
    entry = with_gifs["gifs"]["hard_brake"]
    assert entry["first"] == ["gifs/hard_brake-100000.gif"]
    assert entry["worst"] == f"gifs/{worst}-worst.gif" and entry["worst_episode"] == worst
    assert entry["reproduced"] is True
    names = sorted(p.name for p in (tmp_path / "gifs").glob("*.gif"))
    assert names == sorted({"hard_brake-100000.gif", f"{worst}-worst.gif"})
    steps = next(e["steps"] for e in plain["episodes"] if e["episode"] == worst)
    with Image.open(tmp_path / entry["worst"]) as gif:
        assert gif.size[0] == SCENE and gif.size[1] > SCENE
        assert gif.n_frames == len(range(0, steps, gifs.EVERY)) + 1  # + the end
        gif.seek(gif.n_frames // 2)
        rgb = np.asarray(gif.convert("RGB")).astype(int)
    assert (np.abs(rgb - PLAN).sum(axis=2) < 30).sum() > 10  # the plan, after quantising
