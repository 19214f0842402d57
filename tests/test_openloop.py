"""Open-loop evaluation: neighbour futures in the windows, the metrics on known trajectories,
and ``python -m drivelab.openloop`` end to end on a tiny TEST dataset."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch
from test_shards import HEADING, SPEED, fake_episode, fake_meta, ids_in, spec

from drivelab.data.episodes import EpisodeSource
from drivelab.data.manifest import Manifest
from drivelab.data.shards import episode_id, write_episode
from drivelab.errors import DataError, DrivelabError
from drivelab.eval.metrics import open_loop_metrics
from drivelab.schema import STEP_FIELDS, WAYPOINT_STEPS
from drivelab.sim.base import world_to_ego
from drivelab.sim.record import future_neighbours

from conftest import read_json, run_cli

SMOKE_IMAGE = 32  # conf/scale/smoke.yaml's image size, for the CLI run
LEFT = np.array([np.sin(HEADING), -np.cos(HEADING)])  # world direction of the ego's left


def random_neighbours(pose: np.ndarray, m: int = 3, seed: int = 0) -> np.ndarray:
    """TEST DATA: ``[T, M, 7]`` neighbours scattered around the ego, some rows absent."""
    rng = np.random.default_rng(seed)
    t = len(pose)
    log = np.zeros((t, m, 7), np.float32)
    log[..., 0] = rng.random((t, m)) > 0.3
    log[..., 1:3] = pose[:, None, :2] + rng.uniform(-30, 30, (t, m, 2))
    log[..., 3:5] = rng.normal(0, 5, (t, m, 2))
    log[..., 5] = rng.uniform(-np.pi, np.pi, (t, m))
    log[..., 6] = rng.choice([4.0, 5.0, 8.0], (t, m))
    log[log[..., 0] == 0] = 0.0
    return log


def parallel_and_blocking(pose: np.ndarray, blocked: bool) -> np.ndarray:
    """TEST DATA: row 0 drives beside the ego one lane (4 m) to its left at the same speed;
    with ``blocked``, row 1 is a car standing on the ego's path where the ego is at step 42."""
    t = len(pose)
    log = np.zeros((t, 2, 7), np.float32)
    log[:, 0] = np.c_[
        np.ones(t),
        pose[:, :2] + 4.0 * LEFT,
        np.full(t, SPEED * np.cos(HEADING)),
        np.full(t, SPEED * np.sin(HEADING)),
        pose[:, 2],
        np.full(t, 5.0),
    ]
    if blocked:
        log[:, 1] = [1.0, *pose[42, :2], 0.0, 0.0, HEADING, 5.0]
    return log


def write_dataset(
    root: Path, episodes: list[tuple[str, int, str, int]], neighbours, image: int = 16
) -> None:
    """TEST DATA: shards + manifest for ``(scenario, seed, path, length)``; ``neighbours``
    maps (scenario, pose) to the episode's ``[T, M, 7]`` neighbour log."""
    manifest = Manifest.load_or_create(
        root,
        image_size=image,
        bev_size=8,
        horizon=4,
        collection={"note": "test data from test_openloop"},
    )
    for scenario, seed, path, length in episodes:
        arrays = fake_episode(length, path, image=image)
        arrays["neighbours"] = neighbours(scenario, arrays["pose"])
        for name in set(STEP_FIELDS) - set(arrays):  # fields newer than fake_episode: zeros
            arrays[name] = np.zeros(length, dtype=STEP_FIELDS[name][1])
        meta = fake_meta(scenario, seed)
        info = write_episode(root, episode_id(scenario, seed), arrays, meta)
        manifest.add(manifest.record(info, meta))
    manifest.save()


def test_windows_carry_the_logged_neighbours_at_the_waypoint_times(tmp_path):
    logs = {}

    def neighbours(scenario, pose):
        logs[scenario] = random_neighbours(pose, seed=len(logs)), pose
        return logs[scenario][0]

    (seed,) = ids_in("val", 1, "test_left")
    write_dataset(tmp_path, [("test_left", seed, "left", 40)], neighbours)
    source = EpisodeSource(tmp_path, spec(), full_horizon=False, neighbours=True)
    windows = source.dataset("val")
    log, pose = logs["test_left"]
    pose64 = pose.astype(np.float64)
    reference = future_neighbours(log, pose)  # [T, H, M, 6], drivelab.sim.record
    assert len(windows) == 40
    for index in (0, 7, 22, 31, 38):
        w = windows[index]
        _, t = windows.locate(index)
        assert w["neighbours_xy"].shape == (3, 4, 2) and w["neighbours_mask"].shape == (3, 4)
        for k in range(4):
            step = t + WAYPOINT_STEPS * (k + 1)
            for m in range(3):
                present = step < len(log) and log[step, m, 0] > 0.5
                assert bool(w["neighbours_mask"][m, k]) == present, (t, k, m)
                if not present:
                    assert not w["neighbours_xy"][m, k].any()
                    continue
                want = world_to_ego(log[step, m, 1:3], pose64[t, :2], float(pose64[t, 2]))
                np.testing.assert_allclose(w["neighbours_xy"][m, k], want, atol=1e-4)
                np.testing.assert_allclose(
                    w["neighbours_xy"][m, k], reference[t, k, m, 1:3], atol=1e-4
                )
                np.testing.assert_allclose(
                    w["neighbours_heading"][m, k], reference[t, k, m, 3], atol=1e-5
                )
                np.testing.assert_allclose(w["neighbours_size"][m, k], [log[step, m, 6], 2.0])
    # training windows are unchanged: no neighbour fields unless asked
    plain = EpisodeSource(tmp_path, spec(), full_horizon=False).dataset("val")[7]
    assert not any(k.startswith("neighbours") for k in plain)


def test_prediction_through_a_logged_car_collides_and_one_lane_over_does_not(tmp_path):
    (seed,) = ids_in("val", 1, "test_blocked")
    write_dataset(
        tmp_path,
        [("test_blocked", seed, "straight", 60)],
        lambda s, pose: parallel_and_blocking(pose, blocked=True),
    )
    windows = EpisodeSource(tmp_path, spec(), neighbours=True).dataset("val")
    from drivelab.commands.openloop import _neighbour_boxes

    batch = torch.utils.data.default_collate([windows[i] for i in (25, 5)])
    boxes = _neighbour_boxes(batch)  # [2, H, M, 6]
    target = batch["waypoints"].numpy().astype(np.float64)
    # window t=25: the standing car is 17 m ahead; the logged path's 5 m boxes at 15 m
    # (1.5 s) and 20 m (2 s) overlap it. Window t=5: 37 m ahead, the path ends at 20 m.
    hit = open_loop_metrics(target, target, neighbours_future=boxes)
    assert hit["collision_steps"] == pytest.approx([0.0, 0.0, 0.5, 0.5])
    assert hit["collision_rate"] == pytest.approx(0.5)
    assert hit["collision_avg"] == pytest.approx(0.25)
    # 3.5 m to the right: 1.5 m clear of the standing car, 5.5 m of the car one lane left
    right = target + np.array([0.0, -3.5])
    assert open_loop_metrics(right, target, neighbours_future=boxes)["collision_rate"] == 0.0
    # 4 m to the left drives inside the parallel car: a collision at every step
    inside = target + np.array([0.0, 4.0])
    m = open_loop_metrics(inside, target, neighbours_future=boxes)
    assert m["collision_rate"] == 1.0 and m["collision_avg"] == 1.0


def cli_dataset(root: Path) -> None:
    write_dataset(
        root,
        [
            ("test_straight", ids_in("val", 1)[0], "straight", 60),
            ("test_blocked", ids_in("val", 1, "test_blocked")[0], "straight", 60),
            ("test_left", ids_in("val", 1, "test_left")[0], "left", 60),
            ("test_straight", ids_in("train", 1)[0], "straight", 60),
        ],
        lambda s, pose: parallel_and_blocking(pose, blocked=s == "test_blocked"),
        image=SMOKE_IMAGE,
    )


def test_constant_velocity_on_a_constant_velocity_log_has_zero_l2(tmp_path):
    from drivelab.commands.openloop import build_module, predict, score, val_windows
    from drivelab.config import compose
    from drivelab.schema import WAYPOINT_DT

    cli_dataset(tmp_path)
    cfg = compose(
        ["agent=constant_velocity", "scale=smoke", f"data.root={tmp_path}"], config_name="openloop"
    )
    module = build_module("constant_velocity", cfg, None)
    windows = val_windows(cfg, asdict(module.spec))
    arrays = predict(module, windows, 16, 0, torch.device("cpu"))
    located = [windows.locate(i)[0] for i in range(len(windows))]
    report = score(arrays, [windows.scenarios[e] for e in located], located, WAYPOINT_DT, 5.0, 2.0)
    straight = report["per_scenario"]["test_straight"]
    assert straight["samples"] == 40 and straight["episodes"] == 1  # the train one is not in
    assert straight["l2_avg"] < 1e-3 and straight["fde"] < 1e-3
    assert straight["collision_rate"] == 0.0
    # turning left at 0.2 rad/s: 10 m/s kept straight ahead is ~4 m off after 2 s
    left = report["per_scenario"]["test_left"]
    assert left["l2"]["2s"] == pytest.approx(SPEED * 0.2 * 2.0**2 / 2, rel=0.1)
    assert left["l2_per_step"] == sorted(left["l2_per_step"])
    assert report["per_scenario"]["test_blocked"]["collision_rate"] > 0.0
    assert report["overall"]["samples"] == 120


def test_openloop_cli_writes_the_documented_json(tmp_path):
    cli_dataset(tmp_path / "data")
    proc = run_cli(
        [
            "-m",
            "drivelab.openloop",
            "agent=constant_velocity",
            "scale=smoke",
            f"data.root={tmp_path / 'data'}",
            "openloop.fps.min_seconds=0.1",
            "openloop.fps.min_iters=2",
            f"hydra.run.dir={tmp_path}/run",
        ],
        cwd=tmp_path,
        timeout=400,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = read_json(tmp_path / "run" / "openloop.json")
    for key in (
        "agent",
        "ckpt",
        "dataset",
        "split",
        "windows",
        "episodes",
        "horizon_s",
        "overall",
        "per_scenario",
        "log_collision_rate",
        "box_test",
        "fps",
        "wall_time_s",
    ):
        assert key in report, key
    assert report["windows"] == 120 and report["episodes"] == 3 and report["split"] == "val"
    assert report["horizon_s"] == [0.5, 1.0, 1.5, 2.0]
    overall = report["overall"]
    for key in (
        "l2",
        "l2_per_step",
        "l2_avg",
        "ade",
        "fde",
        "collision_rate",
        "collision",
        "collision_avg",
        "samples",
    ):
        assert key in overall, key
    assert sorted(overall["l2"]) == ["0.5s", "1.5s", "1s", "2s"]
    assert overall["l2_avg"] == pytest.approx(np.mean(overall["l2_per_step"]))
    assert sorted(report["per_scenario"]) == ["test_blocked", "test_left", "test_straight"]
    assert report["log_collision_rate"] > 0  # the test log drives through the standing car
    fps = report["fps"]
    assert fps["batch_1"]["batch_size"] == 1 and fps["batch_1"]["threads"] == 1
    assert fps["eval_batch"]["batch_size"] == 16  # scale=smoke's data.batch_size
    assert fps["batch_1"]["fps"] > 0 and fps["eval_batch"]["fps"] > 0
    assert "Avg. L2" in proc.stderr


def test_openloop_errors_say_what_to_do(tmp_path, run_here):
    from drivelab.commands.openloop import build_module, val_windows
    from drivelab.config import compose

    cfg = compose(
        ["agent=constant_velocity", "scale=smoke", f"data.root={tmp_path}/none"],
        config_name="openloop",
    )
    with pytest.raises(DrivelabError, match="ckpt=PATH"):
        build_module("checkpoint", cfg, None)
    with pytest.raises(DataError, match="does not exist"):
        build_module("checkpoint", cfg, str(tmp_path / "missing.ckpt"))
    module = build_module("constant_velocity", cfg, None)
    with pytest.raises(DataError, match="make collect"):
        val_windows(cfg, asdict(module.spec))
    write_dataset(
        tmp_path / "train_only",
        [("test_straight", s, "straight", 60) for s in ids_in("train", 2)],
        lambda s, pose: parallel_and_blocking(pose, False),
        image=SMOKE_IMAGE,
    )
    cfg = compose(
        ["agent=constant_velocity", "scale=smoke", f"data.root={tmp_path}/train_only"],
        config_name="openloop",
    )
    with pytest.raises(DataError, match="no val windows"):
        val_windows(cfg, asdict(module.spec))
    # through the CLI: one paragraph, exit status 2
    proc = run_here(
        [
            "-m",
            "drivelab.openloop",
            f"ckpt={tmp_path}/missing.ckpt",
            "scale=smoke",
            f"data.root={tmp_path}/train_only",
            f"hydra.run.dir={tmp_path}/run",
        ],
        cwd=tmp_path,
        timeout=400,
    )
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    assert "Traceback" not in proc.stderr
