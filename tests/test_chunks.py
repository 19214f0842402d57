"""Chunk batches (drivelab.data.chunks, data.batching=chunks): the plan, the sampler, the batch
layout, and the equality of loss and gradients with window batches on the same windows.

The episodes are TEST DATA written here: random frames, a curving path, and perturbed steps
(collection noise) so that windows are sparse and history runs into episode starts.
"""

from __future__ import annotations

import copy
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

from drivelab.data import DrivingDataModule
from drivelab.data.chunks import (
    ChunkBatchSampler,
    ChunkOrder,
    collate_chunks,
    plan_chunks,
)
from drivelab.data.episodes import EpisodeSource
from drivelab.data.manifest import Manifest
from drivelab.data.shards import episode_id, write_episode
from drivelab.errors import DataError
from drivelab.schema import CHUNK_FIELDS, CHUNK_WINDOW_FIELDS
from drivelab.training.imitation import ImitationModule

IMAGE, HISTORY, STRIDE, HORIZON = 32, 6, 5, 4


def spec(**overrides) -> dict:
    return {
        "image_channels": 3,
        "image_size": IMAGE,
        "ego_dim": 5,
        "goal_dim": 5,
        "horizon": HORIZON,
        "history": HISTORY,
        "stride": STRIDE,
        "ego_inputs": ["speed", "acceleration"],
        **overrides,
    }


def random_episode(rng: np.random.Generator, length: int) -> dict[str, np.ndarray]:
    """TEST DATA: random frames, a smoothly curving path, perturbed bursts."""
    t = np.arange(length) * 0.1
    heading = 0.3 * np.sin(0.2 * t + rng.uniform(0, 3))
    speed = 10.0 + 2.0 * np.sin(0.3 * t)
    x = np.cumsum(speed * np.cos(heading)) * 0.1
    y = np.cumsum(speed * np.sin(heading)) * 0.1
    perturbed = np.zeros(length, dtype=bool)
    for start in rng.choice(length, size=max(1, length // 25), replace=False):
        perturbed[start : start + int(rng.integers(3, 8))] = True
    return {
        "image": rng.integers(0, 256, (length, 3, IMAGE, IMAGE), dtype=np.uint8),
        "ego": np.stack(
            [speed, heading, 0.1 * np.ones(length), np.gradient(speed, 0.1), 0.2 * np.ones(length)],
            1,
        ).astype(np.float32),
        "command": rng.integers(0, 3, length).astype(np.int8),
        "goal_xy": rng.normal(20.0, 5.0, (length, 2)).astype(np.float32),
        "bev": rng.integers(0, 256, (length, 6, 8, 8), dtype=np.uint8),
        "action": rng.uniform(-1, 1, (length, 2)).astype(np.float32),
        "pose": np.stack([x, y, heading], 1).astype(np.float32),
        "neighbours": rng.normal(0, 1, (length, 3, 7)).astype(np.float32),
        "perturbed": perturbed,
    }


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("chunks")
    rng = np.random.default_rng(0)
    manifest = Manifest.load_or_create(
        root,
        image_size=IMAGE,
        bev_size=8,
        horizon=HORIZON,
        val_fraction=0.2,
        collection={"note": "test data"},
    )
    for seed, length in enumerate([70, 95, 120, 60, 150, 85]):
        meta = {
            "scenario": "test",
            "ability": "merging",
            "seed": seed,
            "expert": "idm",
            "outcome": {
                "success": True,
                "crashed": False,
                "timed_out": False,
                "route_completion": 1.0,
            },
        }
        info = write_episode(root, episode_id("test", seed), random_episode(rng, length), meta)
        manifest.add(manifest.record(info, meta))
    manifest.save()
    return root


def source(root: Path, **kwargs) -> EpisodeSource:
    return EpisodeSource(root, spec(**kwargs.pop("spec", {})), **kwargs)


def window_lookup(windows) -> dict[tuple[int, int], int]:
    episode, step = windows.table()
    return {(int(e), int(t)): i for i, (e, t) in enumerate(zip(episode, step, strict=True))}


# ------------------------------------------------------------------------------- plan


def test_every_window_is_in_exactly_one_chunk_and_history_is_inside_it():
    rng = np.random.default_rng(1)
    episode = np.repeat(np.arange(3), 40)
    steps = np.concatenate([np.sort(rng.choice(200, 40, replace=False)) for _ in range(3)])
    reach = HISTORY * STRIDE
    chunks = plan_chunks(episode, steps, length=7, frame_step=5, reach=reach)
    seen = Counter()
    sizes: dict[tuple[int, int], list[int]] = {}
    for e, first, frames, ts in chunks:
        sizes.setdefault((int(e), int(ts[0]) % 5), []).append(len(ts))
        assert (ts % 5 == first % 5).all()  # one phase per chunk
        assert first == max(int(ts[0]) - reach, int(ts[0]) % 5)
        assert first + 5 * (frames - 1) == ts[-1]  # frames end at the last window
        for t in ts:
            seen[(e, int(t))] += 1
            for k in range(1, HISTORY + 1):  # every real history frame is a chunk frame
                if t - STRIDE * k >= 0:
                    assert first <= t - STRIDE * k
    assert seen == Counter({(int(e), int(t)): 1 for e, t in zip(episode, steps, strict=True)})
    groups = Counter((int(e), int(t) % 5) for e, t in zip(episode, steps, strict=True))
    for key, n in groups.items():  # each phase group in full chunks of 7, the rest last
        assert sizes[key] == [7] * (n // 7) + ([n % 7] if n % 7 else []), key


def test_a_phase_sequence_from_the_episode_start_needs_no_prefix():
    chunks = plan_chunks(np.zeros(10, int), np.arange(0, 50, 5), length=64, frame_step=5, reach=100)
    assert len(chunks) == 1
    _, first, frames, ts = chunks[0]
    assert first == 0 and frames == 10 and len(ts) == 10  # one frame per window


def test_bad_chunk_settings_are_named():
    with pytest.raises(DataError, match="length >= 1"):
        plan_chunks(np.zeros(3, int), np.arange(3), length=0, frame_step=5, reach=10)


# ---------------------------------------------------------------------------- sampler


def test_sampler_packs_every_chunk_once_per_epoch_into_balanced_batches():
    rng = np.random.default_rng(2)
    windows = rng.integers(1, 30, size=200)
    order = ChunkOrder(len(windows), shuffle=True, seed=3)
    sampler = ChunkBatchSampler(order, windows, batch_size=128)
    batches = list(sampler)
    assert len(batches) == len(sampler) == int(np.ceil(windows.sum() / 128))
    assert sorted(i for b in batches for i in b) == list(range(200))
    loads = [int(windows[b].sum()) for b in batches]
    assert max(loads) - min(loads) <= windows.max()
    order.set_epoch(1)
    assert list(sampler) != batches  # a new order each epoch
    order.set_epoch(0)
    assert list(sampler) == batches  # ... and the same one for the same (seed, epoch)


def test_sampler_splits_batches_evenly_across_ranks():
    windows = np.full(50, 10)
    order = ChunkOrder(50, shuffle=True, seed=0)
    ranks = [
        list(ChunkBatchSampler(order, windows, batch_size=64, rank=r, world_size=2))
        for r in range(2)
    ]
    assert len(ranks[0]) == len(ranks[1])
    flat = [i for rank in ranks for b in rank for i in b]
    assert sorted(flat) == list(range(50))


def test_sampler_refuses_chunks_longer_than_a_batch():
    with pytest.raises(DataError, match="chunks.length <= data.batch_size"):
        ChunkBatchSampler(ChunkOrder(2, False), [40, 10], batch_size=32)


# ------------------------------------------------------------------------------ batch


def test_chunk_batch_holds_the_windows_of_window_batching(root):
    src = source(root, neighbours=True, bev=True)
    chunks = src.chunks("train", length=5)
    windows = chunks.windows
    assert chunks.num_windows == len(windows)
    batch = collate_chunks([chunks[i] for i in range(len(chunks))])
    assert set(batch["chunk"]) == set(CHUNK_FIELDS)
    assert set(CHUNK_WINDOW_FIELDS) <= set(batch)
    lookup = window_lookup(windows)
    order = [lookup[(e, int(t))] for e, _, _, ts in chunks.chunks for t in ts]
    assert sorted(order) == list(range(len(windows)))
    ref = default_collate([windows[i] for i in order])
    for key in (
        "ego",
        "goal",
        "waypoints",
        "waypoint_mask",
        "action",
        "history_mask",
        "ego_past",
        "ego_past_mask",
    ):
        assert torch.equal(batch[key], ref[key]), key
    assert batch["chunk"]["image"].dtype == torch.uint8  # stored frames, a quarter the memory
    frames = batch["chunk"]["image"].flatten(0, 1).float() / 255.0
    assert torch.equal(frames[batch["window_index"]], ref["image"])
    mask = batch["history_mask"]
    assert not mask.all() and mask.any()  # padding at episode starts is exercised
    assert torch.equal(frames[batch["history_index"]][mask], ref["history_image"][mask])
    egos = batch["chunk"]["ego"].flatten(0, 1)
    assert torch.equal(egos[batch["history_index"]][mask], ref["history_ego"][mask])
    chunk = batch["chunk"]
    step, real = chunk["step"], chunk["mask"]
    assert (step[~real] == -1).all() and (chunk["image"][~real] == 0).all()
    assert torch.equal(chunk["first"], step == 0)
    gaps = step[:, 1:] - step[:, :-1]
    assert (gaps[real[:, 1:]] == 5).all()  # frames `step` apart
    # per-step arrays are the episode's own: pose at the frame's step
    e, first, n, _ = chunks.chunks[0]
    entry = windows._episode(e)
    pose = entry[1]["pose"][first : first + 5 * n : 5]
    assert torch.allclose(chunk["pose"][0, :n], torch.from_numpy(pose))
    assert chunk["neighbours"].shape[2:] == (3, 7) and chunk["bev"].shape[2:] == (6, 8, 8)


def test_chunk_step_must_divide_the_history_stride(root):
    with pytest.raises(DataError, match="must divide the history stride"):
        source(root).chunks("train", step=3)


def test_step_one_chunks_hold_consecutive_frames(root):
    chunks = source(root).chunks("train", length=200, step=1)
    item = chunks[0]
    assert (np.diff(item["step"]) == 1).all()
    windows = chunks.windows
    lookup = window_lookup(windows)
    e, _, _, ts = chunks.chunks[0]
    ref = windows[lookup[(e, int(ts[-1]))]]
    hist = item["history_pos"][-1]
    real = item["history_mask"][-1]
    got = torch.from_numpy(item["image"][hist[real]]).float() / 255.0
    assert torch.equal(got, ref["history_image"][torch.from_numpy(real)])


def test_datamodule_chunk_loader_counts_batches_in_windows(root):
    dm = DrivingDataModule(source(root), batch_size=16, batching="chunks", chunks={"length": 8})
    loader = dm.train_dataloader()
    total = dm._datasets["train"].num_windows
    sizes = [len(b["waypoints"]) for b in loader]
    assert len(sizes) == len(loader) == int(np.ceil(total / 16)) and sum(sizes) == total
    assert "frames per window" in dm.describe()


def test_datamodule_rejects_chunks_from_independent_windows():
    from drivelab.data.synthetic import SyntheticSource

    synthetic = SyntheticSource(spec(image_size=16), train_windows=8, val_windows=4)
    with pytest.raises(DataError, match="data.batching=windows"):
        DrivingDataModule(synthetic, batching="chunks")
    with pytest.raises(DataError, match="unknown"):
        DrivingDataModule(synthetic, batching="sequences")
    with pytest.raises(DataError, match="unknown keys"):
        DrivingDataModule(synthetic, batching="windows", chunks={"lenght": 4})


# ------------------------------------------------------------------ loss and gradients


MODELS = {
    "default": {
        "encoder": {
            "name": "cnn",
            "in_channels": 3,
            "ego_dim": 5,
            "out_dim": 32,
            "channels": [8, 16],
            "token_grid": 2,
        },
        "temporal": {"name": "none", "dim": 32},
        "planner": {
            "name": "mlp",
            "in_dim": 32,
            "goal_dim": 5,
            "ego_dim": 5,
            "horizon": HORIZON,
            "hidden": 64,
        },
        "losses": [{"name": "waypoint_l1", "weight": 1.0}],
    },
    "ktp_emoe": {
        "encoder": {
            "name": "tex",
            "in_channels": 3,
            "ego_dim": 5,
            "out_dim": 32,
            "widths": [8, 16, 32],
            "token_grid": 2,
            "heads": 4,
            "ego_hidden": 16,
        },
        "temporal": {"name": "ktp", "dim": 32, "history": HISTORY, "k2": 2, "heads": 4},
        "planner": {
            "name": "emoe",
            "in_dim": 32,
            "goal_dim": 5,
            "ego_dim": 5,
            "horizon": HORIZON,
            "num_experts": 4,
            "top_k": 2,
            "film_hidden": 16,
            "head_hidden": 32,
        },
        "losses": [{"name": "waypoint_l1", "weight": 1.0}, {"name": "moe_balance", "weight": 0.01}],
    },
}


def both_batches(root: Path):
    chunks = source(root).chunks("train", length=6)
    windows = chunks.windows
    picked = list(range(0, len(chunks), 2))
    batch = collate_chunks([chunks[i] for i in picked])
    lookup = window_lookup(windows)
    order = [lookup[(chunks.chunks[i][0], int(t))] for i in picked for t in chunks.chunks[i][3]]
    return batch, default_collate([windows[i] for i in order])


@pytest.mark.parametrize("name", list(MODELS))
@pytest.mark.parametrize("history_grad", [False, True])
def test_chunk_path_gives_the_window_paths_loss_and_gradients(root, name, history_grad):
    """Same windows (with padding at episode starts): same loss, gradients and E-MoE memories."""
    chunk_batch, window_batch = both_batches(root)
    assert not window_batch["history_mask"].all()
    torch.manual_seed(0)
    module = ImitationModule(
        model={**MODELS[name], "history_grad": history_grad}, spec=spec(), optimizer={}
    ).train()
    results = []
    for batch in (window_batch, chunk_batch):
        m = copy.deepcopy(module)
        outputs = m.model(batch)
        total, terms = m.losses(batch, outputs)
        total.backward()
        results.append((m, total, outputs))
    (mw, lw, ow), (mc, lc, oc) = results
    assert torch.allclose(lw, lc, rtol=1e-5, atol=1e-6)
    assert torch.allclose(ow["waypoints"], oc["waypoints"], rtol=1e-4, atol=1e-5)
    grads = 0
    for (pname, pw), (_, pc) in zip(mw.named_parameters(), mc.named_parameters(), strict=True):
        if pw.grad is None:
            assert pc.grad is None or not pc.grad.any(), pname
            continue
        grads += 1
        assert torch.allclose(pw.grad, pc.grad, rtol=1e-4, atol=1e-6), pname
    assert grads > 5
    for (bname, bw), (_, bc) in zip(mw.named_buffers(), mc.named_buffers(), strict=True):
        assert torch.allclose(bw, bc, rtol=1e-5, atol=1e-6), bname  # E-MoE memories (Eq. 5)
    if name == "ktp_emoe":
        before = module.model.planner.memory
        assert not torch.equal(mc.model.planner.memory, before)  # Eq. 5 did run
        # every frame once: fewer frames than the window path's B * (K1 + 1)
        assert (
            oc["frames_encoded"]
            < ow["frames_encoded"]
            == len(window_batch["image"]) * (HISTORY + 1)
        )


def test_chunk_frames_encoded_once(root):
    chunk_batch, _ = both_batches(root)
    torch.manual_seed(0)
    module = ImitationModule(model=MODELS["ktp_emoe"], spec=spec(), optimizer={})
    calls = []
    module.model.encoder.register_forward_hook(lambda m, args, out: calls.append(len(args[0])))
    out = module.model(chunk_batch)
    real = int(chunk_batch["chunk"]["mask"].sum())
    assert sum(calls) == out["frames_encoded"] <= real  # no frame twice, no padding frame
