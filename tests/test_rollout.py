"""Lockstep evaluation (drivelab.eval.rollout): batches of episodes, same episodes as alone."""

from __future__ import annotations

import pytest

from drivelab.eval.rollout import lockstep_batches, run_episode, run_episodes

JOBS = [(s, 100_000 + i, False) for s in ("overtake", "hard_brake", "cut_in") for i in range(3)]
TIMING = ("wall_time", "agent_cpu_s", "sim_cpu_s", "observe_cpu_s")


@pytest.fixture(scope="module")
def settings():
    from drivelab.commands.evaluate import eval_settings
    from drivelab.config import compose

    return eval_settings(compose(["scale=smoke", "data=synthetic"]))


def test_lockstep_batches_cover_every_job_once_within_the_batch_size():
    for batch, workers in ((8, 2), (4, 1), (1, 2), (100, 2), (2, 16)):
        parts = lockstep_batches(JOBS, batch, workers)
        flat = [j for p in parts for j in p]
        assert sorted(flat) == sorted(JOBS) and len(flat) == len(JOBS)
        assert all(1 <= len(p) <= batch for p in parts)
        assert len(parts) >= min(workers, len(JOBS))  # no idle worker while there are jobs
    parts = lockstep_batches(JOBS, 3, 1)
    assert all(len({s for s, _, _ in p}) == 3 for p in parts)  # scenarios mixed per batch
    assert lockstep_batches([], 8, 2) == []
    with pytest.raises(ValueError, match="batch_envs"):
        lockstep_batches(JOBS, 0, 1)


def test_lockstep_episodes_equal_the_episodes_driven_alone(settings):
    """The constant-velocity planner has no weights, so batching cannot even round: every
    summary fact of a lockstep batch equals the episode run on its own."""
    jobs = [
        ("overtake", 100_000, False),
        ("hard_brake", 100_001, False),
        ("cut_in", 100_002, False),
    ]
    together = run_episodes("constant_velocity", jobs, settings)
    alone = [run_episode("constant_velocity", s, seed, settings) for s, seed, _ in jobs]
    assert [e["episode"] for e in together] == [
        "overtake-100000",
        "hard_brake-100001",
        "cut_in-100002",
    ]
    assert len({e["steps"] for e in together}) > 1  # different lengths: episodes left early
    for t, a in zip(together, alone, strict=True):
        assert {k: v for k, v in t.items() if k not in TIMING} == {
            k: v for k, v in a.items() if k not in TIMING
        }
        assert t["agent_cpu_s"] > 0 and t["sim_cpu_s"] > 0


def test_an_agent_whose_planner_reads_no_frame_gets_no_camera_rendered(settings):
    """The constant-velocity planner reads ego and goal only: no frame is rendered or encoded."""
    from drivelab.eval.rollout import Episode

    episode = Episode("constant_velocity", "overtake", 100_000, settings)
    try:
        episode.start()
        record = episode.observe()
        assert not episode.agent.encodes and episode.recorder.sensors == ()
        assert "image" not in record and {"ego", "command", "goal_xy", "pose"} <= set(record)
        episode.step(episode.agent.act(episode.env, record))
        assert episode.agent.planned and episode.agent.waypoints is not None
    finally:
        episode.close()


def test_evaluate_reports_the_agent_cost_and_keeps_all_episodes(settings, tmp_path):
    from drivelab.commands.evaluate import evaluate

    report = evaluate(
        "constant_velocity",
        {**settings, "batch_envs": 2},
        ["overtake", "hard_brake"],
        2,
        100_000,
        1,
        tmp_path,
        gifs_per_scenario=1,
    )
    assert report["batch_envs"] == 2 and len(report["episodes"]) == 4
    assert 0 < report["agent_cpu_over_sim"] < 5 and report["observe_cpu_over_sim"] > 0
    assert sorted(p.name for p in (tmp_path / "gifs").glob("*.gif")) == sorted(
        [
            "hard_brake-100000.gif",
            "overtake-100000.gif",  # the first and the worst of each
            *(f"{g['worst_episode']}-worst.gif" for g in report["gifs"].values()),
        ]
    )
    with pytest.raises(ValueError, match="batch_envs"):
        evaluate(
            "constant_velocity",
            {**settings, "batch_envs": 0},
            ["overtake"],
            1,
            100_000,
            1,
            None,
            gifs_per_scenario=0,
        )
