"""STF-SAC's trajectory predictors (plugins/drivelab-stf): offline tracks from the neighbour
log, the four predictors, the training job and its checkpoint, the study's report."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from drivelab.compose import build_component
from drivelab.data.manifest import Manifest
from drivelab.data.shards import episode_id, write_episode
from drivelab.data.tracks import (
    SceneSpec,
    associate,
    cut_scenes,
    episode_tracks,
    to_target_frame,
)
from drivelab.errors import DataError
from drivelab.schema import TRACK_IN, TRACK_OUT, TRACK_STEPS
from drivelab.testing import REPO
from drivelab.training.checkpoint import load_predictor

STF_CONF = REPO / "plugins/drivelab-stf/src/drivelab_stf/conf"
SMALL = {
    "stf": {"encoder_dim": 8, "lstm_dim": 16},
    "bilstm": {"embed_dim": 8, "hidden_dim": 8},
    "transformer": {"d_model": 8, "heads": 2, "ff_dim": 16},
    "egcn": {"embed_dim": 8, "hidden_dim": 16},
}
NAMES = tuple(SMALL)


# ----------------------------------------------------------------------------- test data


def synthetic_log(rng: np.random.Generator, steps: int = 120, rows: int = 8):
    """TEST DATA: five vehicles on three 4 m lanes, 10 Hz (one brakes at 6 m/s^2, one changes
    lanes, one leaves at step 60), in a neighbour log of ``rows`` rows whose order is shuffled
    at every step. Returns the log ``[T,M,7]`` and the true vehicle of each row ``[T,M]``."""
    dt = 0.1
    t = np.arange(steps) * dt
    x0 = np.array([10.0, 30.0, -15.0, 50.0, 5.0])
    lane = np.array([0.0, 4.0, 8.0, 0.0, 4.0])
    speed = np.array([25.0, 22.0, 28.0, 20.0, 24.0])
    xs, ys, vxs, vys = [], [], [], []
    for k in range(5):
        v = np.full(steps, speed[k])
        if k == 3:  # brakes hard from 3 s on
            v = np.maximum(speed[k] - 6.0 * np.clip(t - 3.0, 0, None), 5.0)
        x = x0[k] + np.concatenate([[0.0], np.cumsum((v[:-1] + v[1:]) / 2 * dt)])
        y = np.full(steps, lane[k])
        vy = np.zeros(steps)
        if k == 4:  # lane change to y = 0 over 4 s
            y = lane[k] - 4.0 * np.clip((t - 2.0) / 4.0, 0, 1)
            vy = np.where((t > 2.0) & (t < 6.0), -1.0, 0.0)
        xs.append(x)
        ys.append(y)
        vxs.append(v)
        vys.append(vy)
    log = np.zeros((steps, rows, 7), np.float32)
    truth = np.full((steps, rows), -1)
    for s in range(steps):
        present = [k for k in range(5) if not (k == 2 and s >= 60)]
        order = rng.permutation(rows)
        for j, k in enumerate(present):
            log[s, order[j]] = (1, xs[k][s], ys[k][s], vxs[k][s], vys[k][s], 0.0, 5.0)
            truth[s, order[j]] = k
    return log, truth


def _episode(length: int, rng: np.random.Generator, neighbours: bool = True) -> dict:
    """TEST DATA: an expert episode with the ego at 25 m/s in lane 0 and a few cars around
    (constant speeds, one lane change), tiny images."""
    t = np.arange(length) * 0.1
    ego_speed = 25.0 + rng.normal(0, 0.5)
    pose = np.stack([ego_speed * t, np.zeros(length), np.zeros(length)], 1)
    nb = np.zeros((length, 4, 7), np.float32)
    if neighbours:
        cars = [(15.0, 0.0, 23.0), (-12.0, 0.0, 27.0), (5.0, 3.5, 24.0)]  # dx, world y, speed
        for row, (dx, y, v) in enumerate(cars):
            # the third car, 3.5 m to the ego's right (world y points right), merges in ahead
            vy = np.where((row == 2) & (t > 3.0) & (t < 4.75), -2.0, 0.0)
            yy = y - 2.0 * np.clip(t - 3.0, 0, 1.75) if row == 2 else np.full(length, y)
            nb[:, row] = np.stack(
                [np.ones(length), dx + v * t, yy, np.full(length, v), vy, 0 * t, 5 + 0 * t], 1
            )
    return {
        "image": np.zeros((length, 3, 8, 8), np.uint8),
        "ego": np.stack([np.full(length, ego_speed), *([np.zeros(length)] * 4)], 1),
        "command": np.ones(length, np.int8),
        "goal_xy": np.zeros((length, 2), np.float32),
        "bev": np.zeros((length, 6, 8, 8), np.uint8),
        "action": np.zeros((length, 2), np.float32),
        "pose": pose.astype(np.float32),
        "neighbours": nb,
        "perturbed": np.zeros(length, bool),
    }


def write_dataset(
    root: Path,
    scenarios: dict[str, int],
    length: int = 70,
    neighbours: bool = True,
) -> Path:
    """TEST DATA: ``{scenario: episodes}`` of :func:`_episode` as an expert dataset."""
    rng = np.random.default_rng(0)
    manifest = Manifest.load_or_create(
        root, image_size=8, bev_size=8, horizon=4, collection={"note": "test data"}
    )
    for scenario, n in scenarios.items():
        for seed in range(n):
            meta = {
                "scenario": scenario,
                "ability": "merging",
                "seed": seed,
                "outcome": {"success": True, "crashed": False, "timed_out": False},
            }
            arrays = _episode(length, rng, neighbours)
            info = write_episode(root, episode_id(scenario, seed), arrays, meta)
            manifest.add(manifest.record(info, meta))
    manifest.save()
    return root


def scene(v: int = 5, real: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """TEST DATA: a batch of 2 scenes of ``v`` nodes, ``real`` of them vehicles."""
    g = torch.Generator().manual_seed(seed)
    tracks = torch.randn(2, v, TRACK_IN, 4, generator=g) * torch.tensor([10.0, 3.0, 5.0, 1.0])
    mask = torch.zeros(2, v, dtype=torch.bool)
    mask[:, :real] = True
    return tracks, mask


def predictor(name: str) -> torch.nn.Module:
    torch.manual_seed(0)
    return build_component("predictor", {"name": name, **SMALL[name]})


# ----------------------------------------------------------------------------- tracks


def test_association_recovers_vehicle_ids_from_a_shuffled_log():
    log, truth = synthetic_log(np.random.default_rng(0))
    ids = associate(log)
    pairs = {(int(a), int(b)) for a, b in zip(ids[truth >= 0], truth[truth >= 0], strict=True)}
    assert (ids >= 0).sum() == (truth >= 0).sum()
    # one id per vehicle and one vehicle per id: the shuffled rows were followed
    assert len(pairs) == 5
    assert len({a for a, _ in pairs}) == 5 and len({b for _, b in pairs}) == 5
    # the row index alone would not do it (the rows move every step)
    assert not all((truth[1:] == truth[:-1])[truth[1:] >= 0])


def test_association_gate_splits_a_braking_vehicle_when_too_tight():
    log, truth = synthetic_log(np.random.default_rng(1))
    tight = associate(log, gate=1e-3)  # braking departs 3 cm from constant velocity per step
    assert len(np.unique(tight[truth == 3])) > 1
    assert len(np.unique(associate(log)[truth == 3])) == 1
    with pytest.raises(ValueError, match="gate"):
        associate(log, gate=0.0)


def test_a_vehicle_that_leaves_and_returns_gets_a_new_track():
    log, truth = synthetic_log(np.random.default_rng(2))
    log[70:, :, 0] = np.where(truth[70:] == 1, 0.0, log[70:, :, 0])  # vehicle 1 gone at 70..79
    log[80:, :, 0] = np.where(truth[80:] == 1, 1.0, log[80:, :, 0])
    ids = associate(log)
    before, after = ids[:70][truth[:70] == 1], ids[80:][truth[80:] == 1]
    assert len(set(before)) == 1 and len(set(after)) == 1 and set(before) != set(after)


def test_to_target_frame_known_rotation_and_round_trip():
    # target at (10, 5) heading +y (highway-env: y down, so it drives "down" the screen)
    rel = to_target_frame(
        np.array([[10.0, 15.0, 0.0, 20.0], [0.0, 5.0, -3.0, 0.0]]), [10, 5], math.pi / 2
    )
    np.testing.assert_allclose(rel[0], [10.0, 0.0, 20.0, 0.0], atol=1e-5)  # 10 m ahead
    np.testing.assert_allclose(rel[1], [0.0, -10.0, 0.0, -3.0], atol=1e-5)  # -x is its right
    rng = np.random.default_rng(0)
    world = rng.normal(0, 20, (50, 4))
    origin, heading = rng.normal(0, 50, 2), 0.7
    r = to_target_frame(world, origin, heading).astype(np.float64)
    c, s = math.cos(heading), math.sin(heading)
    back_xy = origin + np.stack([c * r[:, 0] + s * r[:, 1], s * r[:, 0] - c * r[:, 1]], 1)
    back_v = np.stack([c * r[:, 2] + s * r[:, 3], s * r[:, 2] - c * r[:, 3]], 1)
    np.testing.assert_allclose(back_xy, world[:, :2], atol=1e-3)
    np.testing.assert_allclose(back_v, world[:, 2:], atol=1e-4)


def test_scenes_put_the_target_at_the_origin_facing_forward_with_its_neighbours_in_the_roi():
    ep = _episode(80, np.random.default_rng(0))
    tracks, valid = episode_tracks(ep["pose"], ep["ego"], ep["neighbours"])
    assert len(tracks) == 4 and valid.all()  # the ego + three cars, never lost
    spec = SceneSpec(roi=(4.0, 70.0), targets="ego")
    scenes = cut_scenes(tracks, valid, spec)
    first = (TRACK_IN - 1) * TRACK_STEPS
    assert scenes["anchor"][0] == first and (scenes["target"] == 0).all()
    last = scenes["tracks"][:, 0, -1]
    np.testing.assert_allclose(last[:, :2], 0.0, atol=1e-4)
    assert (last[:, 2] > 20).all() and np.allclose(last[:, 3], 0.0, atol=1e-4)
    # node 0's future: 25 m/s for 0.2 s per sample, straight ahead
    fut = scenes["future"][0, 0]
    speed = ep["ego"][0, 0]
    np.testing.assert_allclose(fut[:, 0], speed * 0.2 * np.arange(1, TRACK_OUT + 1), rtol=1e-4)
    assert scenes["future_mask"][:, 0].all()
    # the car in the next lane (3.5 m to the right) is in the +-4 m ROI, the ones in the ego
    # lane too; nodes sorted nearest first
    dist = np.linalg.norm(scenes["tracks"][0, :, -1, :2], axis=-1)[scenes["mask"][0]]
    assert (np.diff(dist) >= 0).all() and scenes["mask"][0].sum() == 4
    narrow = cut_scenes(tracks, valid, SceneSpec(roi=(1.0, 70.0), targets="ego"))
    assert narrow["mask"][0].sum() == 3  # 3.5 m to the side is outside +-1 m
    everyone = cut_scenes(tracks, valid, SceneSpec(roi=(4.0, 70.0)))
    assert set(everyone["target"]) == {0, 1, 2, 3}


def test_a_late_track_is_back_extrapolated_at_constant_velocity():
    ep = _episode(80, np.random.default_rng(0))
    ep["neighbours"][:12, 1, 0] = 0.0  # the car behind appears at step 12
    tracks, valid = episode_tracks(ep["pose"], ep["ego"], ep["neighbours"])
    scenes = cut_scenes(tracks, valid, SceneSpec(targets="ego"))
    s = scenes["tracks"][0][scenes["mask"][0]]  # anchor 18: steps 0, 2, ..., 18
    behind = s[s[:, -1, 0] < 0][0]  # tracked from step 12 (samples 6-9) on
    steps = np.diff(behind[:, 0])
    np.testing.assert_allclose(steps, steps[-1], atol=1e-3)  # one relative speed throughout
    assert steps[-1] > 0  # it closes in at 27 m/s on the ego's ~25


# ----------------------------------------------------------------------------- predictors


def test_normalised_adjacency_on_three_nodes():
    from drivelab_stf.predictors.graph import normalized_adjacency

    pos = torch.tensor([[0.0, 0.0], [3.0, 4.0], [0.0, 10.0]])
    adj = normalized_adjacency(pos, torch.tensor([True, True, True]), length_scale=5.0)
    a = np.exp(-np.array([[0, 5, 10], [5, 0, math.sqrt(45)], [10, math.sqrt(45), 0]]) / 5.0)
    a_hat = a.copy()  # A + I: exp(0) = 1 on the diagonal
    d = a_hat.sum(1)
    want = a_hat / np.sqrt(d[:, None] * d[None, :])
    np.testing.assert_allclose(adj.numpy(), want, rtol=1e-5)
    # node 2 padding: it keeps its self-loop only, nodes 0-1 see each other alone
    adj = normalized_adjacency(pos, torch.tensor([True, True, False]), length_scale=5.0)
    w = math.exp(-1.0)
    np.testing.assert_allclose(
        adj.numpy(),
        [[1 / (1 + w), w / (1 + w), 0], [w / (1 + w), 1 / (1 + w), 0], [0, 0, 1]],
        rtol=1e-5,
    )


@pytest.mark.parametrize("name", NAMES)
def test_predictor_shape_mask_and_gradients(name):
    model = predictor(name)
    assert (model.in_steps, model.out_steps) == (TRACK_IN, TRACK_OUT)
    tracks, mask = scene()
    out = model(tracks, mask)
    assert out.shape == (2, 5, TRACK_OUT, 4)
    assert (out[~mask] == 0).all()
    # what lies in padding nodes does not change a real node's forecast
    other = tracks.clone()
    other[~mask] = torch.randn_like(other[~mask]) * 50
    torch.testing.assert_close(model(other, mask)[mask], out[mask], rtol=1e-5, atol=1e-5)
    # gradients reach every parameter
    out[mask].pow(2).mean().backward()
    for pname, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), pname
        assert p.grad.abs().sum() > 0, pname


@pytest.mark.parametrize("name", NAMES)
def test_an_untrained_head_extrapolates_at_constant_velocity(name):
    from drivelab_stf.predictor_train import constant_velocity

    model = predictor(name)
    with torch.no_grad():
        for p in model.head.parameters():
            p.zero_()  # the network's output is 0: only the constant-velocity term is left
    tracks, mask = scene()
    want = constant_velocity(tracks, TRACK_OUT, TRACK_STEPS)
    torch.testing.assert_close(model(tracks, mask)[mask], want[mask], rtol=1e-5, atol=1e-5)
    plain = build_component("predictor", {"name": name, **SMALL[name], "cv_residual": False})
    with torch.no_grad():
        for p in plain.head.parameters():
            p.zero_()
    out = plain(tracks, mask)[mask]  # without the residual: it stays where it was, at rest
    torch.testing.assert_close(out[..., :2], tracks[mask][:, -1:, :2].expand(-1, TRACK_OUT, -1))
    assert (out[..., 2:] == 0).all()


@pytest.mark.parametrize("name,interacts", [("stf", True), ("egcn", True), ("bilstm", False)])
def test_graph_predictors_read_the_neighbours(name, interacts):
    model = predictor(name)
    tracks, mask = scene()
    moved = tracks.clone()
    moved[:, 1, :, 0] += 3.0  # a real neighbour 3 m further ahead
    changed = not torch.allclose(model(moved, mask)[:, 0], model(tracks, mask)[:, 0], atol=1e-6)
    assert changed == interacts


def test_wrong_track_shape_says_what_the_predictor_takes():
    model = predictor("stf")
    tracks, mask = scene()
    with pytest.raises(DataError, match=r"tracks \[B, V, 10, 4\]"):
        model(tracks[:, :, :5], mask)


def test_stf_gcn_parameters_train_at_the_gcn_learning_rate():
    from drivelab_stf.predictor_train import lightning_module

    model = predictor("stf")
    groups = model.param_groups()
    gcn_names = {n for n, p in model.named_parameters() if any(p is q for q in groups["gcn"])}
    assert gcn_names and all(n.startswith("gcn.") for n in gcn_names)
    fit = {"lr": 5e-4, "gcn_lr": 5e-3, "schedule": "constant"}
    opt = lightning_module(model, fit, 10).configure_optimizers()
    lrs = sorted(g["lr"] for g in opt.param_groups)
    assert lrs == [5e-4, 5e-3]
    assert sum(len(g["params"]) for g in opt.param_groups) == len(list(model.parameters()))
    assert predictor("bilstm").param_groups()["gcn"] == []


@pytest.mark.parametrize("name", NAMES)
def test_checkpoint_round_trip_predicts_the_same(name, tmp_path):
    from drivelab_stf.predictor_train import save_predictor

    model = predictor(name).eval()
    node = {"name": name, **SMALL[name]}
    track = {
        "steps": TRACK_STEPS,
        "in": TRACK_IN,
        "out": TRACK_OUT,
        "features": ["x", "y", "vx", "vy"],
    }
    path = tmp_path / "predictor.ckpt"
    save_predictor(path, model, node, track)
    assert torch.load(path, weights_only=True)["hyper_parameters"]["track"] == track
    loaded = load_predictor(path)
    tracks, mask = scene(seed=3)
    with torch.no_grad():
        torch.testing.assert_close(loaded(tracks, mask), model(tracks, mask), rtol=0, atol=0)


def test_flops_count_the_lstm_layers():
    from drivelab_stf.predictor_train import count_flops

    model = predictor("bilstm")
    tracks, mask = scene()
    one = tracks[:1], mask[:1]  # one scene, 3 of its 5 nodes real
    flops = count_flops(model, *one)
    # 3 real nodes: encoder 2 directions x 10 steps x 4H(I+H), decoder 10 steps, head 4H
    e, h = SMALL["bilstm"]["embed_dim"], SMALL["bilstm"]["hidden_dim"]
    lstm = 2 * 3 * (2 * 10 * 4 * h * (e + h) + 10 * 4 * h * (2 * h + h))
    linear = 2 * 3 * 10 * (4 * e + h * 4)
    assert flops == lstm + linear
    # the Transformer in eval mode (PyTorch's fused encoder kernel), 3 nodes: embedding, per
    # layer QKV, Q K^T, softmax V, output projection, feed-forward; the flattened head
    model = predictor("transformer").eval()
    d, ff, t = SMALL["transformer"]["d_model"], SMALL["transformer"]["ff_dim"], TRACK_IN
    layer = 2 * t * d * 3 * d + 2 * 2 * t * t * d + 2 * t * d * d + 2 * 2 * t * d * ff
    per_node = 2 * t * 4 * d + 2 * layer + 2 * t * d * TRACK_OUT * 4
    assert count_flops(model, *one) == 3 * per_node
    assert not model.training


def test_episode_split_is_by_episode_stratified_and_stable():
    from drivelab.data.manifest import EpisodeRecord
    from drivelab_stf.predictor_train import episode_parts

    def rec(scenario, seed):
        return EpisodeRecord(
            episode_id(scenario, seed), scenario, "x", seed, 100, {}, "train", "", "", 0
        )

    records = [rec(s, i) for s in ("cut_in", "intersection") for i in range(24)]
    parts = episode_parts(records, 0.2, 0.1)
    for s in ("cut_in", "intersection"):
        counts = [
            sum(1 for r in records if r.scenario == s and parts[r.episode_id] == p)
            for p in ("test", "val", "train")
        ]
        assert counts == [5, 2, 17]
    more = episode_parts(records + [rec("cut_in", 24)], 0.2, 0.1)  # one episode more
    moved = [k for k in parts if parts[k] != more[k]]
    assert len(moved) <= 2  # the split is by each id's hash rank, not by position
    assert episode_parts(list(reversed(records)), 0.2, 0.1) == parts


# ----------------------------------------------------------------------------- the job


def compose_job(root: Path, *overrides: str):
    from drivelab.config import CONF_DIR, compose

    return compose(
        [
            f"hydra.searchpath=[file://{CONF_DIR}]",
            "scale=smoke",
            f"paths.root_dir={root}",
            f"data.root={root}/data",
            f"tracks.cache_dir={root}/cache",
            *overrides,
        ],
        config_name="predictor_train",
        config_dir=STF_CONF,
    )


def test_config_tracks_default_to_the_schema_and_widths_follow_the_scale(tmp_path):
    cfg = compose_job(tmp_path)
    assert (cfg.tracks.steps, cfg.tracks["in"], cfg.tracks.out) == (
        TRACK_STEPS,
        TRACK_IN,
        TRACK_OUT,
    )
    assert cfg.predictor.encoder_dim == 8
    paper = compose_job(tmp_path, "scale=paper")
    assert (paper.predictor.encoder_dim, paper.predictor.lstm_dim) == (128, 256)
    assert (paper.fit.batch_size, paper.fit.lr, paper.fit.gcn_lr) == (128, 5e-4, 5e-3)
    egcn = compose_job(tmp_path, "predictor=egcn", "predictor.layers=3")
    assert egcn.predictor.name == "egcn" and egcn.predictor.layers == 3


def test_smoke_job_scores_and_writes_a_checkpoint_that_loads(tmp_path):
    from drivelab_stf.predictor_train import fit_and_score, load_scenes, score

    write_dataset(tmp_path / "data", {"cut_in": 3, "overtake": 3, "intersection": 3})
    cfg = compose_job(tmp_path)
    result = fit_and_score(cfg, tmp_path / "run")
    assert set(result["test"]) == {"highway", "intersection"}
    for split in ("highway", "intersection"):
        assert result["test"][split]["scenes"] > 0
        assert 0 < result["test"][split]["ade"] < result["test"][split]["fde"] * 1.01
    assert result["params"] > 0 and result["flops"] > 0 and result["inference_ms"] > 0
    assert (tmp_path / "run/csv/metrics.csv").is_file()
    model = load_predictor(tmp_path / "run/checkpoints/predictor.ckpt")
    scenes = load_scenes(tmp_path / "data", cfg.tracks, tmp_path / "cache")  # from the cache
    assert list((tmp_path / "cache").glob("scenes-*.npz"))
    again = score(model, scenes["highway"]["test"])
    assert again["ade"] == pytest.approx(result["test"]["highway"]["ade"], rel=1e-6)
    from drivelab_stf.predictor_timing import time_jobs

    (timing,) = time_jobs(tmp_path, warmup=1, repeats=3)  # the job timed again, alone
    assert timing == tmp_path / "run/timing.json"
    assert json.loads(timing.read_text())["inference_ms"] > 0
    hp = torch.load(tmp_path / "run/checkpoints/predictor.ckpt", weights_only=True)
    assert hp["hyper_parameters"]["track"]["in"] == TRACK_IN
    assert hp["hyper_parameters"]["predictor"]["name"] == "stf"


def test_a_dataset_without_neighbours_says_to_record_them(tmp_path):
    from drivelab_stf.predictor_train import extract_scenes

    write_dataset(tmp_path / "data", {"cut_in": 3, "intersection": 3}, neighbours=False)
    cfg = compose_job(tmp_path)
    with pytest.raises(DataError, match="collect.recorder.neighbours"):
        extract_scenes(tmp_path / "data", cfg.tracks)


def test_too_short_episodes_name_the_span_a_scene_needs(tmp_path):
    from drivelab_stf.predictor_train import extract_scenes

    write_dataset(tmp_path / "data", {"cut_in": 3, "intersection": 3}, length=30)
    cfg = compose_job(tmp_path)
    with pytest.raises(DataError, match=r"= 39 control steps.*lower tracks.in"):
        extract_scenes(tmp_path / "data", cfg.tracks)


def test_a_split_without_its_scenarios_names_them(tmp_path):
    from drivelab_stf.predictor_train import extract_scenes

    write_dataset(tmp_path / "data", {"cut_in": 3})
    cfg = compose_job(tmp_path)
    with pytest.raises(DataError, match=r"intersection split.*tracks.splits.intersection"):
        extract_scenes(tmp_path / "data", cfg.tracks)


@pytest.mark.slow
def test_cli_runs_a_job_and_reports_bad_data_in_one_paragraph(tmp_path):
    from drivelab.testing import run_cli

    write_dataset(tmp_path / "data", {"cut_in": 3, "intersection": 3})
    write_dataset(tmp_path / "bare", {"cut_in": 3, "intersection": 3}, neighbours=False)
    common = ["-m", "drivelab_stf.predictor_train", "scale=smoke", f"tracks.cache_dir={tmp_path}/c"]
    ok = run_cli([*common, f"data.root={tmp_path}/data", f"hydra.run.dir={tmp_path}/run"], tmp_path)
    assert ok.returncode == 0, ok.stderr[-3000:]
    result = json.loads((tmp_path / "run/result.json").read_text())
    assert result["overrides"]["predictor"] == "stf" and result["test"]["highway"]["scenes"] > 0
    again = run_cli(
        [*common, f"data.root={tmp_path}/data", f"hydra.run.dir={tmp_path}/run"], tmp_path
    )
    assert again.returncode == 0 and "skipped" in again.stderr + again.stdout
    bad = run_cli(
        [*common, f"data.root={tmp_path}/bare", f"hydra.run.dir={tmp_path}/bad"], tmp_path
    )
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert "collect.recorder.neighbours" in bad.stderr
    assert json.loads((tmp_path / "bad/status.json").read_text())["status"] == "failed"


# ----------------------------------------------------------------------------- the study


def test_study_report_puts_the_papers_numbers_beside_ours(tmp_path):
    from drivelab.commands.report import report

    runs = tmp_path / "runs"
    for i, name in enumerate(NAMES):
        for seed in range(2):
            job = runs / name / f"seed_{seed}"
            job.mkdir(parents=True)
            split = {"ade": 0.5 + i + 0.1 * seed, "fde": 1.0 + i, "ade_all": 0.6, "scenes": 9}
            result = {
                "overrides": {"predictor": name, "seed": str(seed)},
                "seed": seed,
                "test": {"highway": split, "intersection": split},
                "params": 1000 * (i + 1),
                "flops": 2e6,
                "inference_ms": 1.5,
                "variants": {"constant_velocity": {"test": {"highway": {"ade": 0.45}}}},
            }
            (job / "result.json").write_text(json.dumps(result))
            (job / "status.json").write_text(json.dumps({"status": "succeeded"}))
    written = report(REPO / "sweeps/stf_predictor.yaml", "smoke", runs=runs, out=tmp_path / "out")
    import pandas as pd

    ade = pd.read_csv(written["prediction"])
    stf = ade[ade["model"] == "STF (ours)"].iloc[0]
    assert stf["ade_highway_mean"] == pytest.approx(0.55)
    assert stf["paper_ade_highway"] == pytest.approx(0.33)
    assert stf["paper_ade_intersection"] == pytest.approx(0.42)
    assert stf["n_seeds"] == 2
    cost = pd.read_csv(written["cost"])
    assert cost[cost["model"] == "BiLSTM"].iloc[0]["paper_mflops"] == pytest.approx(6.97)
    assert cost[cost["model"] == "STF (ours)"].iloc[0]["params_k_mean"] == pytest.approx(1.0)
    cv = ade[ade["model"] == "Constant velocity (reference)"].iloc[0]
    assert cv["ade_highway_mean"] == pytest.approx(0.45) and cv["n_seeds"] == 2
