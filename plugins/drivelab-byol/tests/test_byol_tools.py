"""BYOL-Drive's tools (plugin drivelab-byol): the linear probe on the frozen state (the ridge
read-out, the leader targets, the frame plumbing) and Fig. 6; no dataset is read."""

from __future__ import annotations

import json
import math
from dataclasses import asdict

import numpy as np
import pytest
import torch
from drivelab_byol import figures, probe
from drivelab_byol.encoder import split_tokens
from test_byol import GRID, SPEC, _batch, _model_cfg

from drivelab.training.imitation import ImitationModule

# ------------------------------------------------------------------ the ridge read-out


def _split(x, y, n_train):
    return x[:n_train], y[:n_train], x[n_train:], y[n_train:]


def test_ridge_recovers_an_exact_linear_target_on_held_out_frames():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 12)) * rng.uniform(0.1, 10, size=12) + 5.0
    y = x @ rng.normal(size=12) - 3.0
    xt, yt, xv, yv = _split(x, y, 400)
    fit = probe.ridge_fit(xt, yt, lam=1e-3)
    scores = probe.regression_scores(yv, probe.ridge_predict(fit, xv))
    assert scores["r2"] == pytest.approx(1.0, abs=1e-6) and scores["rmse"] < 1e-3
    # a large lambda shrinks the read-out toward the train mean: R² falls
    shrunk = probe.ridge_fit(xt, yt, lam=1e5)
    assert probe.regression_scores(yv, probe.ridge_predict(shrunk, xv))["r2"] < 0.5


def test_ridge_on_noise_scores_about_zero_on_held_out_frames():
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(3000, 8)), rng.normal(size=3000)
    xt, yt, xv, yv = _split(x, y, 2000)
    r2 = probe.regression_scores(yv, probe.ridge_predict(probe.ridge_fit(xt, yt, 1.0), xv))["r2"]
    assert abs(r2) < 0.02
    # the "no state" baseline, the train mean, is R² ≈ 0 by construction
    assert abs(probe.regression_scores(yv, np.full_like(yv, yt.mean()))["r2"]) < 0.01


def test_ridge_with_more_features_than_frames_uses_the_dual_form_consistently():
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(30, 80)), rng.normal(size=30)
    dual = probe.ridge_fit(x, y, lam=2.0)
    z = (x - dual["mean"]) / dual["std"]
    primal = np.linalg.solve(z.T @ z + 2.0 * np.eye(80), z.T @ (y - y.mean()))
    assert np.allclose(dual["w"], primal, atol=1e-8)
    with pytest.raises(ValueError, match="lambda"):
        probe.ridge_fit(x, y, lam=-1.0)


def test_a_constant_val_target_has_no_r2():
    assert probe.regression_scores(np.ones(5), np.zeros(5))["r2"] is None


# ------------------------------------------------------------------ the leader


def _row(x, y, vx=0.0, vy=0.0, present=1.0):
    return [present, x, y, vx, vy, 0.0, 5.0]


def test_the_leader_is_the_nearest_vehicle_ahead_in_the_lane():
    # world frame (x east, y down); ego at (100, 4) heading east at 20 m/s
    frame0 = [
        _row(140.0, 4.0, 30.0),  # in lane, farther
        _row(120.0, 4.5, 15.0),  # in lane, nearest ahead: the leader
        _row(110.0, 8.0, 10.0),  # the next lane (4 m off): ignored
        _row(90.0, 4.0, 40.0),  # behind: ignored
        _row(105.0, 4.0, 0.0, present=0.0),  # padding: ignored
    ]
    # ego heading +y (pi / 2) at 20 m/s; a vehicle 10 m ahead of it moving at 25 m/s
    frame1 = [_row(50.0, 10.0, 0.0, 25.0), _row(50.0, -10.0, 0.0, 25.0)]  # ahead, behind
    frame2 = [_row(140.0, 4.0, 20.0)]  # 40 m ahead: beyond the 32 m cap, no leader
    nb = np.zeros((3, 5, 7))
    for i, rows in enumerate((frame0, frame1, frame2)):
        nb[i, : len(rows)] = rows
    pose = np.array([[100.0, 4.0, 0.0], [50.0, 0.0, math.pi / 2], [100.0, 4.0, 0.0]])
    out = probe.leader_targets(nb, pose, np.array([20.0, 20.0, 20.0]), half_width=1.8, cap=32.0)
    assert out["has_leader"].tolist() == [True, True, False]
    assert out["leader_distance"] == pytest.approx([20.0, 10.0, 32.0])
    # leader slower than the ego: negative (closing in); faster: positive; none: 0
    assert out["leader_rel_speed"] == pytest.approx([-5.0, 5.0, 0.0])
    # a wider corridor takes the next lane's vehicle (10 m ahead) as the leader
    wide = probe.leader_targets(nb[:1], pose[:1], np.array([20.0]), half_width=4.5)
    assert wide["leader_distance"] == pytest.approx([10.0])


def test_probe_scores_report_every_target_for_all_frames_and_those_with_a_leader():
    rng = np.random.default_rng(3)

    def frames(n):
        f = rng.normal(size=(n, 6))
        has = f[:, 0] > 0
        return {
            "features": f,
            "leader_distance": np.where(has, 10 + 3 * f[:, 1], 32.0),
            "leader_rel_speed": np.where(has, 2 * f[:, 2], 0.0),
            "has_leader": has,
        }

    train, val = frames(400), frames(200)
    out = probe.probe_scores(train, val, lam=1.0)
    assert set(out) == set(probe.TARGETS)
    sub = out["leader_rel_speed"]["with_leader"]
    assert sub["val_frames"] == int(val["has_leader"].sum()) and sub["r2"] > 0.99
    assert out["leader_distance"]["all"]["val_frames"] == 200
    # "all" mixes the cap with the linear part: a linear read-out explains it less well
    assert out["leader_distance"]["all"]["r2"] < out["leader_distance"]["with_leader"]["r2"]


# ------------------------------------------------------------------ the frame plumbing


class _FakeWindows:
    def __init__(self, speeds):
        self.speeds = speeds

    def _episode(self, episode):
        return None, {"ego": np.stack([self.speeds[episode], *[np.zeros(50)] * 4], axis=1)}, {}


class _FakeChunks:
    """Two chunks of episode 0 sharing frames 10 and 15 (the second's warm-up)."""

    def __init__(self):
        self.windows = _FakeWindows({0: np.arange(50, dtype=np.float64)})
        self.items = [self._item(0, [0, 5, 10, 15]), self._item(0, [10, 15, 20])]

    def _item(self, episode, steps):
        steps = np.asarray(steps)
        n, h, w = len(steps), *SPEC.image_size
        nb = np.zeros((n, 3, 7), np.float32)
        nb[:, 0] = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0]
        nb[:, 0, 1] = 10.0 + steps  # a vehicle 10 m + step ahead of the ego at the origin
        return {
            "image": np.random.default_rng(int(steps[0])).integers(0, 255, (n, 3, h, w), np.uint8),
            "ego": np.zeros((n, 5), np.float32),
            "goal": np.zeros((n, 5), np.float32),
            "action": np.zeros((n, 2), np.float32),
            "action_interval": np.zeros((n, 2), np.float32),
            "pose": np.zeros((n, 3), np.float32),
            "perturbed": np.zeros(n, bool),
            "neighbours": nb,
            "step": steps.astype(np.int64),
            "episode": episode,
            "window_pos": np.array([n - 1]),
            "history_pos": np.array([[max(n - 1 - k, 0) for k in range(SPEC.history, 0, -1)]]),
            "history_mask": np.array([[n - 1 - k >= 0 for k in range(SPEC.history, 0, -1)]]),
            "waypoints": np.zeros((1, SPEC.horizon, 2), np.float32),
            "waypoint_mask": np.ones((1, SPEC.horizon), bool),
        }

    def __len__(self):
        return len(self.items)

    def __getitem__(self, i):
        return dict(self.items[i])


class _FakeSource:
    def chunks(self, split, length=16):
        return _FakeChunks()


def _module(**kw):
    return ImitationModule(model=_model_cfg(**kw), spec=asdict(SPEC), optimizer={}).eval()


def test_split_frames_takes_each_distinct_frames_state_and_targets():
    module = _module()
    out = probe.split_frames(module, _FakeSource(), "val", batch_chunks=2, cap=100.0)
    # frames 0, 5, 10, 15, 20: the shared 10 and 15 count once
    assert len(out["features"]) == 5
    assert out["features"].shape[1] == 2 * 8 * 8  # C_s x H x W of μ_t
    assert sorted(out["leader_distance"].tolist()) == [10.0, 15.0, 20.0, 25.0, 30.0]
    # relative speed: the leader stands still, the ego drives at the raw logged speed (= step)
    assert sorted(out["leader_rel_speed"].tolist()) == [-20.0, -15.0, -10.0, -5.0, 0.0]
    # the features are μ_t of the encoder: the frame's own state, whatever the chunk
    frame = torch.from_numpy(_FakeChunks().items[0]["image"][:1]).float() / 255
    with torch.no_grad():
        mean = split_tokens(module.model.encode(frame, torch.zeros(1, 5)), GRID)[0].flatten()
    first = out["features"][np.argmin(out["leader_distance"])]
    assert np.allclose(first, mean.numpy(), atol=1e-5)


def test_chunk_indices_spread_a_cap_over_the_split():
    assert probe.chunk_indices(10, None) == list(range(10))
    assert probe.chunk_indices(10, 3) == [0, 4, 9]  # linspace(0, 9, 3) rounded


def test_the_runs_data_config_is_read_with_its_working_directory(tmp_path):
    run = tmp_path / "run"
    (run / ".hydra").mkdir(parents=True)
    (run / "checkpoints").mkdir()
    (run / ".hydra" / "config.yaml").write_text(
        "scale_name: small\n"
        "paths: {root_dir: '${hydra:runtime.cwd}', data_dir: '${paths.root_dir}/data'}\n"
        "data:\n  root: ${paths.data_dir}/expert-${scale_name}-front\n"
        "  source: {include_failed: true, root: '${..root}'}\n"
    )
    (run / ".hydra" / "hydra.yaml").write_text("hydra: {runtime: {cwd: /somewhere}}\n")
    cfg = probe.run_data_config(run / "checkpoints" / "last.ckpt")
    assert cfg["root"] == "/somewhere/data/expert-small-front"
    assert cfg["source"]["include_failed"] is True
    assert probe.run_data_config(tmp_path / "nowhere" / "checkpoints" / "last.ckpt") is None


def _save_ckpt(module, path):
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}, path)


def test_the_probe_cli_needs_a_dataset_when_the_run_has_no_config(tmp_path, capsys):
    ckpt = tmp_path / "run" / "checkpoints" / "last.ckpt"
    _save_ckpt(_module(), ckpt)
    assert probe.main(["--ckpt", str(ckpt)]) == 2
    assert "--data DIR" in capsys.readouterr().err


# ------------------------------------------------------------------ Fig. 6


def test_fig6_is_written_from_a_tiny_model(tmp_path):
    module = _module()
    batch = _batch(chunks=3, length=4)
    images, truth, prob, names = figures.frame_arrays(module, batch)
    assert images.shape == (3, 3, 32, 32) and images.dtype == np.uint8
    assert truth.shape == prob.shape == (3, 4, 32, 32)
    assert set(np.unique(truth)) <= {0.0, 1.0} and ((prob > 0) & (prob < 1)).all()
    assert names == ["drivable", "lane_lines", "vehicles", "signal"]
    out = figures.plot_fig6(images, truth, prob, names, tmp_path / "fig6.png", title="tiny")
    assert out.stat().st_size > 5_000
    import matplotlib.image

    assert matplotlib.image.imread(out).shape[0] > 300  # three rows of panels


def test_bev_colours_follow_the_channels():
    names = ["drivable", "vehicles"]
    maps = np.zeros((2, 2, 2))
    maps[0, 0, 0] = 1.0  # drivable only: grey
    maps[:, 1, 1] = 1.0  # a vehicle on the road: blue over grey
    rgb = figures.colour_bev(maps, names)
    assert np.allclose(rgb[0, 0], figures.COLOURS["drivable"])
    assert np.allclose(rgb[1, 1], figures.COLOURS["vehicles"])
    assert np.allclose(rgb[0, 1], 0.0)


def test_fig6_of_a_row_without_the_bev_head_says_what_it_needs(tmp_path, capsys):
    module = _module(predict=False, losses=[{"name": "waypoint_mse"}])
    ckpt = tmp_path / "run" / "checkpoints" / "last.ckpt"
    _save_ckpt(module, ckpt)
    code = figures.main(["--ckpt", str(ckpt), "--out", str(tmp_path / "f.png")])
    err = capsys.readouterr().err
    assert code == 2 and "L_BeV" in err and "byol_table4/bev" in err
    assert not (tmp_path / "f.png").exists()


# ------------------------------------------------------------------ end to end on shards


def _episode(rng: np.random.Generator, length: int, image: int) -> dict[str, np.ndarray]:
    """TEST DATA: an ego driving east at 15-25 m/s behind a leader 8-28 m ahead in its lane,
    a vehicle in the next lane; random top-down and front-camera frames and BEV."""
    t = np.arange(length) * 0.1
    speed = 20.0 + 5.0 * np.sin(0.5 * t)
    x = np.cumsum(speed) * 0.1
    gap = 18.0 + 10.0 * np.sin(0.3 * t + rng.uniform(0, 3))
    nb = np.zeros((length, 3, 7), np.float32)
    nb[:, 0] = np.stack(
        [
            np.ones(length),
            x + gap,
            np.zeros(length),
            speed + np.gradient(gap, 0.1),
            np.zeros(length),
            np.zeros(length),
            5.0 * np.ones(length),
        ],
        1,
    )
    nb[:, 1] = np.stack(
        [
            np.ones(length),
            x + 5.0,
            4.0 * np.ones(length),
            speed,
            np.zeros(length),
            np.zeros(length),
            5.0 * np.ones(length),
        ],
        1,
    )
    return {
        "image": rng.integers(0, 256, (length, 3, image, image), dtype=np.uint8),
        "front": rng.integers(0, 256, (length, 3, image, image), dtype=np.uint8),
        "ego": np.stack([speed, *[np.zeros(length)] * 4], 1).astype(np.float32),
        "command": np.ones(length, np.int8),
        "goal_xy": np.tile([[60.0, 0.0]], (length, 1)).astype(np.float32),
        "bev": (rng.random((length, 6, 64, 64)) > 0.8).astype(np.uint8) * 255,
        "action": np.zeros((length, 2), np.float32),
        "pose": np.stack([x, np.zeros(length), np.zeros(length)], 1).astype(np.float32),
        "neighbours": nb,
        "perturbed": np.zeros(length, bool),
    }


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    from drivelab.data.manifest import Manifest
    from drivelab.data.shards import episode_id, write_episode
    from drivelab.sim.camera import FrontCamera

    root = tmp_path_factory.mktemp("byol_shards")
    front = FrontCamera(size=32).settings
    rng = np.random.default_rng(0)
    manifest = Manifest.load_or_create(
        root,
        image_size=32,
        bev_size=64,
        horizon=4,
        val_fraction=0.5,
        collection={"note": "test data", "sensors": ["topdown", "front"], "front": front},
    )
    for seed in range(6):
        meta = {
            "scenario": "test",
            "ability": "following",
            "seed": seed,
            "expert": "idm",
            "outcome": {
                "success": True,
                "crashed": False,
                "timed_out": False,
                "route_completion": 1.0,
            },
        }
        info = write_episode(root, episode_id("test", seed), _episode(rng, 60, 32), meta)
        manifest.add(manifest.record(info, meta))
    manifest.save()
    splits = {r.split for r in Manifest.load(root).records.values()}
    assert splits == {"train", "val"}, "the test data needs episodes in both splits"
    return root


def test_probe_and_figure_run_on_a_dataset(shards, tmp_path):
    ckpt = tmp_path / "run" / "checkpoints" / "last.ckpt"
    _save_ckpt(_module(), ckpt)
    assert probe.main(["--ckpt", str(ckpt), "--data", str(shards), "--ridge", "10"]) == 0
    out = json.loads((tmp_path / "run" / "probe.json").read_text())
    assert out["features"] == 2 * 8 * 8 and out["cap_m"] == 32.0
    # every frame of the windows' chunks once: more frames than windows, fewer than steps
    assert 0 < out["frames"]["val"] <= 3 * 60 and out["frames"]["train"] > 0
    # the test leader is in lane on every frame (8-28 m ahead, inside the 32 m cap)
    assert out["leader_frames"] == out["frames"]
    for name in probe.TARGETS:
        for subset in ("all", "with_leader"):
            row = out["targets"][name][subset]
            assert row["val_frames"] == out["frames"]["val"]
            assert math.isfinite(row["r2"]) and row["rmse"] > 0
    png = tmp_path / "fig6.png"
    assert (
        figures.main(
            ["--ckpt", str(ckpt), "--data", str(shards), "--out", str(png), "--frames", "2"]
        )
        == 0
    )
    assert png.stat().st_size > 5_000
