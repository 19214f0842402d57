"""The dataset mixture (drivelab.data.mixture) and the collection camera (collect.camera).

The datasets of the source tests are TEST DATA written here with tests/test_shards.py's
``fake_episode`` (frame ``t`` filled with ``t``, straight poses), one directory per source
as the collector makes them; the camera and end-to-end tests collect a few short expert
episodes of ``overtake`` and ``cut_in`` in-process.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from test_shards import BEV, HEADING, HORIZON, fake_episode, fake_meta, ids_in, spec

from drivelab.data import WINDOW_FIELDS, DrivingDataModule
from drivelab.data.manifest import Manifest
from drivelab.data.mixture import (
    BOX_FIELDS,
    MIXTURE_FIELDS,
    MixtureBatchSampler,
    MixtureSource,
    current_boxes,
    source_collect_config,
)
from drivelab.data.shards import episode_id, sha256_file, write_episode
from drivelab.errors import DataError

IMAGE = 16  # data.spec.image_size of the source tests
M = 3  # neighbour slots of fake_episode


def write_source(
    root: Path,
    scenario: str,
    train: int,
    length: int,
    image: int = IMAGE,
    val: int = 0,
    neighbours: bool = False,
) -> Path:
    """TEST DATA: one source's dataset (``train`` + ``val`` episodes of ``length`` steps)."""
    manifest = Manifest.load_or_create(
        root,
        image_size=image,
        bev_size=BEV,
        horizon=HORIZON,
        collection={"note": "test data from test_mixture"},
    )
    seeds = ids_in("train", train, scenario) + (ids_in("val", val, scenario) if val else [])
    for seed in seeds:
        arrays = fake_episode(length, image=image)
        if neighbours:  # one car 10 m ahead, one 4 m to the left heading 0.2 rad right of ours
            pose = arrays["pose"].astype(np.float64)
            fwd = np.stack([np.cos(HEADING), np.sin(HEADING)])
            left = np.stack([np.sin(HEADING), -np.cos(HEADING)])  # world y points right
            nb = np.zeros((length, M, 7), np.float32)
            nb[:, 0, :3] = np.c_[np.ones(length), pose[:, :2] + 10.0 * fwd]
            nb[:, 0, 5:] = (HEADING, 5.0)
            nb[:, 1, :3] = np.c_[np.ones(length), pose[:, :2] + 4.0 * left]
            nb[:, 1, 5:] = (HEADING + 0.2, 4.5)
            arrays["neighbours"] = nb
        meta = fake_meta(scenario, seed)
        info = write_episode(root, episode_id(scenario, seed), arrays, meta)
        manifest.add(manifest.record(info, meta))
    manifest.save()
    return root


def write_config_sources(cfg) -> None:
    """TEST DATA for every source of a composed ``data=mixture`` config, at its roots (for
    config tests: tests/test_configs.py's data options)."""
    size = cfg.data.spec.image_size
    for name, entry in cfg.data.source.sources.items():
        write_source(
            Path(entry.root),
            f"test_{name}",
            2,
            60,
            image=size,
            val=1 if entry.role == "target" else 0,
            neighbours=True,
        )


@pytest.fixture(scope="module")
def roots(tmp_path_factory) -> dict[str, Path]:
    """Four sources: the target (3 train + 1 val episodes), synth stored at 32 px with BEV and
    boxes, plan (boxes), percep (BEV); their window counts differ (40 per target episode,
    30, 25, 50)."""
    base = tmp_path_factory.mktemp("mixture")
    return {
        "target": write_source(base / "target", "t_all", 3, 60, val=1),
        "synth": write_source(base / "synth", "s_highway", 2, 50, image=32, neighbours=True),
        "plan": write_source(base / "plan", "p_junction", 1, 45, neighbours=True),
        "percep": write_source(base / "percep", "q_all", 1, 70),
    }


LABELS = {"target": [], "synth": ["bev", "boxes"], "plan": ["boxes"], "percep": ["bev"]}


def sources_cfg(roots: dict[str, Path], **changes) -> dict:
    out = {
        name: {
            "root": str(root),
            "labels": LABELS[name],
            "role": "target" if name == "target" else "aux",
        }
        for name, root in roots.items()
    }
    for name, change in changes.items():
        out[name] = {**out[name], **change}
    return out


def mixture(roots, sources=None, **kwargs) -> MixtureSource:
    return MixtureSource(sources or sources_cfg(roots), spec(image_size=IMAGE), **kwargs)


def datamodule(roots, batch_size=8, seed=0, **kwargs) -> DrivingDataModule:
    return DrivingDataModule(
        mixture(roots, **kwargs),
        batch_size=batch_size,
        seed=seed,
        spec=spec(image_size=IMAGE),
        batching="windows",
    )


def per_source(batch_rows, offsets) -> np.ndarray:
    """Rows of one batch per source, from ConcatDataset indices and the sampler's offsets."""
    return np.bincount(
        np.searchsorted(offsets, batch_rows, side="right") - 1, minlength=len(offsets) - 1
    )


# --------------------------------------------------------------------------- sampling rules


def test_balanced_batches_hold_equal_shares_over_1000_draws():
    sizes = [500, 37, 120, 60]  # very unequal sources: the small ones cycle
    sampler = MixtureBatchSampler(sizes, batch_size=30, seed=3)
    assert len(sampler) == math.ceil(sum(sizes) / 30)
    counts = []
    while len(counts) < 1000:
        counts += [per_source(b, sampler.offsets) for b in sampler]
    counts = np.array(counts[:1000])
    assert (counts.sum(1) == 30).all()
    assert set(np.unique(counts)) == {7, 8}  # 30 = 4 x 7 + 2 remainder rows, drawn per batch
    share = counts.sum(0) / counts.sum()
    assert np.abs(share - 0.25).max() < 0.005, share


@pytest.mark.parametrize("batch_size", [5, 7, 10, 13, 64])
@pytest.mark.parametrize("share", [0.3, 0.45, 0.75, 1.0])
def test_post_training_keeps_the_target_share_in_every_batch(batch_size, share):
    sizes = [90, 40, 33]
    sampler = MixtureBatchSampler(sizes, batch_size, target=1, target_share=share, seed=1)
    want = math.ceil(round(share * batch_size, 9))  # 0.3 x 10 is 3, not 4
    for _ in range(3):  # epochs
        for batch in sampler:
            counts = per_source(batch, sampler.offsets)
            assert counts.sum() == batch_size
            assert counts[1] == want and counts[1] >= share * batch_size - 1e-9
            assert counts[1] / batch_size >= 0.3
            aux = counts[[0, 2]]
            assert aux.max() - aux.min() <= 1  # the rest split evenly across the aux sources
    assert MixtureBatchSampler(sizes, 7, target=1, target_share=0.3).fixed == 3  # ceil(2.1)


def test_rows_come_without_replacement_and_cycle_when_a_source_is_exhausted():
    sizes = [200, 12]
    sampler = MixtureBatchSampler(sizes, batch_size=8, seed=0)
    rows = np.concatenate(list(sampler))
    small = rows[rows >= 200] - 200
    big = rows[rows < 200]
    assert len(np.unique(big)) == len(big)  # 104 of 200: none twice
    for start in range(0, len(small) - 11, 12):  # every 12 draws a fresh permutation
        assert sorted(small[start : start + 12]) == list(range(12))


def test_sampler_is_seeded_varies_per_epoch_and_splits_across_ranks():
    def epochs(seed, n=2, **kw):
        sampler = MixtureBatchSampler([50, 20, 31], 6, seed=seed, **kw)
        return [list(sampler) for _ in range(n)]

    a, b = epochs(0), epochs(0)
    assert a == b and a[0] != a[1] and epochs(1)[0] != a[0]
    sampler = MixtureBatchSampler([50, 20, 31], 6, seed=0)
    sampler.set_epoch(1)
    assert list(sampler) == a[1]
    ranks = [MixtureBatchSampler([50, 20, 31], 6, seed=0, rank=r, world_size=2) for r in (0, 1)]
    assert len(ranks[0]) == len(ranks[1]) == math.ceil(math.ceil(101 / 6) / 2)
    interleaved = [x for pair in zip(*(list(r) for r in ranks), strict=True) for x in pair]
    assert interleaved[: len(a[0])] == a[0]  # one global sequence, strided over the ranks


# --------------------------------------------------------------------------- configuration errors


def test_target_share_below_30_percent_is_refused_before_any_data_is_opened(tmp_path):
    nowhere = {n: tmp_path / "absent" / n for n in LABELS}
    for share in (0.2, 1.5, "half"):
        with pytest.raises(DataError, match="at least 30%"):
            mixture(nowhere, target_share=share)
    with pytest.raises(DataError, match="at least 30%"):
        MixtureBatchSampler([10, 10], 4, target=0, target_share=0.29)


def test_configuration_errors_name_the_sources(roots, tmp_path):
    with pytest.raises(DataError, match=r"unknown sources \['carla'\].*'target', 'synth'"):
        mixture(roots, use=["target", "carla"])
    with pytest.raises(DataError, match="exactly one source with role: target"):
        mixture(roots, sources=sources_cfg(roots, synth={"role": "target"}))
    with pytest.raises(DataError, match="labels"):
        mixture(roots, sources=sources_cfg(roots, plan={"labels": ["lidar"]}))
    with pytest.raises(DataError, match="leaves it out"):
        mixture(roots, use=["synth", "plan"], target_share=0.5)
    missing = {**roots, "plan": tmp_path / "no-such-dataset"}
    with pytest.raises(DataError, match=r"'plan'.*python -m drivelab\.collect data=mixture"):
        mixture(missing)
    with pytest.raises(DataError, match="collected at \\[32, 32\\]"):
        mixture(roots, sources=sources_cfg(roots, synth={"image_size": 24}))


def _drop_field(root: Path, field: str) -> None:
    """Delete ``field`` from every shard of a TEST dataset and update the manifest to match."""
    m = json.loads((root / "manifest.json").read_text())
    for rec in m["episodes"]:
        shard = root / rec["shard"]
        with h5py.File(shard, "a") as h5:
            del h5[field]
        rec["size"], rec["sha256"] = shard.stat().st_size, sha256_file(shard)
    (root / "manifest.json").write_text(json.dumps(m))


def test_a_declared_label_missing_from_the_shards_is_refused(tmp_path):
    roots = {
        "target": write_source(tmp_path / "t", "t_all", 1, 40, val=1),
        "percep": write_source(tmp_path / "p", "q_all", 1, 40),
    }
    _drop_field(roots["percep"], "bev")
    sources = {
        "target": {"root": str(roots["target"]), "labels": [], "role": "target"},
        "percep": {"root": str(roots["percep"]), "labels": ["bev"], "role": "aux"},
    }
    with pytest.raises(DataError, match="'percep' declares the 'bev' label.*no 'bev'"):
        MixtureSource(sources, spec(image_size=IMAGE))
    # undeclared, the missing BEV is never read: the source works, with zero BEVs
    sources["percep"]["labels"] = "none"
    source = MixtureSource(sources, spec(image_size=IMAGE))
    row = source.dataset("train")[len(source.dataset("train")) - 1]
    assert int(row["source"]) == 1 and not row["has_bev"] and not row["bev"].any()


# --------------------------------------------------------------------------- batches


def test_batch_fields_follow_each_rows_source(roots):
    dm = datamodule(roots, batch_size=12)
    source = dm.source
    assert source.names == ["target", "synth", "plan", "percep"]
    assert source.source_labels == LABELS
    batch = next(iter(dm.train_dataloader()))
    want = set(WINDOW_FIELDS) | {"waypoint_mask", "action"} | set(MIXTURE_FIELDS)
    assert set(batch) == want
    b = 12
    assert batch["source"].dtype == torch.int64 and batch["source"].shape == (b,)
    assert torch.bincount(batch["source"], minlength=4).tolist() == [3, 3, 3, 3]
    assert batch["image"].shape == (b, 3, IMAGE, IMAGE)  # synth (32 px) resized
    assert batch["history_image"].shape[-2:] == (IMAGE, IMAGE)
    assert batch["bev"].shape == (b, 6, BEV, BEV) and batch["boxes"].shape == (b, M, 5)
    for i, k in enumerate(batch["source"].tolist()):
        name = source.names[k]
        assert bool(batch["has_bev"][i]) == ("bev" in LABELS[name])
        assert bool(batch["has_boxes"][i]) == ("boxes" in LABELS[name])
        assert bool(batch["has_trajectory"][i])
        if "bev" not in LABELS[name]:
            assert not batch["bev"][i].any()
        else:  # fake_episode fills the BEV of frame t with t / 255 (t >= 0: some frames 0)
            assert torch.allclose(batch["bev"][i], batch["bev"][i].flatten()[0])
        if "boxes" not in LABELS[name]:
            assert not batch["boxes"][i].any()
        else:  # the car ahead and the one on the left (write_source)
            boxes = batch["boxes"][i].numpy()
            np.testing.assert_allclose(boxes[0], [1, 10, 0, 0, 5], atol=1e-4)
            np.testing.assert_allclose(boxes[1], [1, 0, 4, -0.2, 4.5], atol=1e-4)
            assert not boxes[2].any()
        # every frame of fake_episode is uniform: resizing keeps its value
        image = batch["image"][i]
        assert torch.allclose(image, image.flatten()[0], atol=1e-6)
    assert len(BOX_FIELDS) == 5


def test_resize_and_boxes_helpers():
    from drivelab.data.mixture import resize_frames

    frames = torch.rand(4, 3, 32, 32)
    small = resize_frames(frames, (16, 16))
    assert small.shape == (4, 3, 16, 16)
    assert torch.allclose(small, frames.reshape(4, 3, 16, 2, 16, 2).mean((3, 5)), atol=1e-6)
    assert resize_frames(torch.rand(3, 8, 8), (16, 16)).shape == (3, 16, 16)
    assert resize_frames(torch.zeros(0, 3, 32, 32), (16, 16)).shape == (0, 3, 16, 16)
    log = np.zeros((2, 7), np.float32)
    log[0] = (1, 3.0, 5.0, 0, 0, 0.1, 5.0)  # ego at (3, 1) heading 0: 4 m to its right
    assert current_boxes(log, np.array([3.0, 1.0, 0.0])).tolist()[0] == pytest.approx(
        [1, 0, -4, -0.1, 5]
    )
    assert not current_boxes(log, np.array([3.0, 1.0, 0.0]))[1].any()


def test_post_training_batches_and_trajectory_rows(roots):
    dm = datamodule(
        roots,
        batch_size=7,
        target_share=0.3,
        use=["target", "synth", "percep"],
        trajectory_sources="target",
    )
    counts = np.zeros(4, int)
    for batch in dm.train_dataloader():
        c = torch.bincount(batch["source"], minlength=4).numpy()
        assert c[0] == 3 and c[2] == 0 and c[[1, 3]].sum() == 4
        assert (batch["has_trajectory"] == (batch["source"] == 0)).all()
        counts += c
    # one epoch = ceil(windows of the used sources / B) batches
    sizes = [len(d) for d in dm.source.dataset("train").datasets]
    assert sizes == [120, 60, 50] and counts.sum() == 7 * math.ceil(230 / 7)


def test_val_is_the_targets_windows_only(roots):
    dm = datamodule(roots)
    val = list(dm.val_dataloader())
    assert sum(len(b["source"]) for b in val) == 40  # the target's one val episode
    assert all((b["source"] == 0).all() and set(b) == set(val[0]) for b in val)
    assert "mixture of 4" in dm.describe() and "val: 40 windows of target" in dm.describe()


def test_datamodule_train_loader_uses_the_mixture_sampler_and_repeats(roots):
    loaders = [datamodule(roots, seed=5).train_dataloader() for _ in range(2)]
    assert isinstance(loaders[0].batch_sampler, MixtureBatchSampler)
    first = [next(iter(loader)) for loader in loaders]
    for key in ("source", "image", "waypoints", "boxes"):
        assert torch.equal(first[0][key], first[1][key])
    other = next(iter(datamodule(roots, seed=6).train_dataloader()))
    assert not torch.equal(other["waypoints"], first[0]["waypoints"])


def test_chunk_batching_is_refused_for_a_mixture(roots):
    with pytest.raises(DataError, match="data.batching=windows"):
        DrivingDataModule(mixture(roots), batching="chunks")


# --------------------------------------------------------------------------- camera and collection


def test_recorder_colour_gain_and_offset():
    from drivelab.sim.record import StepRecorder, camera_settings

    class Env:
        def render(self):
            return np.full((128, 128, 3), (100, 200, 250), np.uint8)

    plain = StepRecorder(image_size=32, bev=False).image(Env())
    tinted = StepRecorder(
        image_size=32, bev=False, colour_gain=[0.8, 1.0, 1.25], colour_offset=[0, 10, 0]
    ).image(Env())
    assert plain[:, 0, 0].tolist() == [100, 200, 250]
    assert tinted[:, 0, 0].tolist() == [80, 210, 255] and tinted.dtype == np.uint8  # clipped
    assert camera_settings(None) is None
    assert camera_settings({"scaling": 2.5, "colour_gain": [1, 1, 1], "colour_offset": 0}) is None
    assert camera_settings({"colour_gain": 0.9}) == {
        "scaling": None,
        "colour_gain": [0.9] * 3,
        "colour_offset": None,
    }
    with pytest.raises(DataError, match="unknown keys"):
        camera_settings({"zoom": 3})


def _collect_cfg(tmp_path: Path, name: str, *overrides: str):
    from drivelab.config import compose

    return compose(
        [
            "scale=smoke",
            "data=expert",
            f"paths.root_dir={tmp_path}",
            f"data.root={tmp_path / name}",
            "collect.scenarios=[overtake]",
            "collect.episodes_per_scenario=1",
            "workers=1",
            *overrides,
        ]
    )


def test_collection_camera_changes_frames_not_driving_and_is_in_the_manifest(tmp_path):
    from drivelab.commands.collect import collect
    from drivelab.data.shards import read_episode

    cfgs = {
        "plain": _collect_cfg(tmp_path, "plain"),
        "gain": _collect_cfg(tmp_path, "gain", "+collect.camera.colour_gain=[0.8,1.0,1.25]"),
        "zoom": _collect_cfg(tmp_path, "zoom", "+collect.camera.scaling=3.5"),
    }
    data = {}
    for name, cfg in cfgs.items():
        collect(cfg)
        m = json.loads((tmp_path / name / "manifest.json").read_text())
        data[name] = (m, read_episode(tmp_path / name / m["episodes"][0]["shard"])[0])
    plain, gain, zoom = (data[k][1] for k in ("plain", "gain", "zoom"))
    assert "camera" not in data["plain"][0]["collection"]  # default: manifest as before
    assert data["gain"][0]["collection"]["camera"] == {
        "scaling": None,
        "colour_gain": [0.8, 1.0, 1.25],
        "colour_offset": None,
    }
    assert data["zoom"][0]["collection"]["camera"]["scaling"] == 3.5
    want = np.clip(np.rint(plain["image"] * np.array([0.8, 1.0, 1.25])[:, None, None]), 0, 255)
    np.testing.assert_array_equal(gain["image"], want.astype(np.uint8))
    assert not np.array_equal(zoom["image"], plain["image"])
    for key in ("pose", "action", "bev"):  # the camera changes the pixels, not the episode
        np.testing.assert_array_equal(zoom[key], plain[key])
        np.testing.assert_array_equal(gain[key], plain[key])
    with pytest.raises(DataError, match="collect.camera"):  # one dataset, one camera
        collect(_collect_cfg(tmp_path, "plain", "+collect.camera.scaling=3.5"))


def test_evaluation_never_sees_the_collection_camera(tmp_path):
    """Evaluation builds its recorder from collect.recorder
    (drivelab.commands.evaluate.eval_settings) and its envs from eval.env_overrides, where
    ``scaling`` is a fixed key: the camera is in neither."""
    from drivelab.sim.record import StepRecorder
    from drivelab.sim.suite import FIXED_KEYS

    cfg = _collect_cfg(
        tmp_path, "x", "+collect.camera.scaling=3.5", "+collect.camera.colour_gain=[0.8,1.0,1.25]"
    )
    recorder = OmegaConf.to_container(cfg.collect.recorder, resolve=True)
    assert "camera" not in json.dumps(recorder) and "colour" not in json.dumps(recorder)
    built = StepRecorder(**recorder)
    assert built.colour_gain is None and built.colour_offset is None
    assert "scaling" in FIXED_KEYS and cfg.collect.camera.scaling == 3.5


def test_mixture_config_plans_disjoint_per_source_collections(tmp_path):
    from drivelab.commands.collect import planned_episodes
    from drivelab.config import compose
    from drivelab.sim.suite import suite_names

    for scale in ("smoke", "small", "paper"):
        cfg = compose([f"scale={scale}", "data=mixture", f"paths.root_dir={tmp_path}"])
        assert cfg.data.batching == "windows" and cfg.data.source.target_share is None
        plans = {}
        for name in cfg.data.source.sources:
            c = source_collect_config(cfg, name)
            assert c.data.root == f"{tmp_path}/data/oxav-{name}-{scale}"
            assert c.collect.recorder.image_size == cfg.data.spec.image_size
            plans[name] = set(planned_episodes(OmegaConf.to_container(c.collect)))
        everything = set().union(*plans.values())
        assert len(everything) == sum(len(p) for p in plans.values())  # disjoint seeds
        assert {s for s, _ in plans["target"]} == set(suite_names())
        assert max(seed for _, seed in everything) < cfg.eval.first_seed
        assert source_collect_config(cfg, "synth").collect.camera.scaling == 3.5
        assert source_collect_config(cfg, "target").collect.camera is None
    small = compose(["scale=small", "data=mixture", f"paths.root_dir={tmp_path}"])
    assert source_collect_config(small, "target").collect.episodes_per_scenario == 12


def test_collect_sources_then_train_batches_end_to_end(tmp_path, monkeypatch):
    """Two real sources (the target, and a zoomed, tinted one stored at 48 px with labels)
    collected by collect_sources, then one batch through data=mixture."""
    from hydra.utils import instantiate

    from drivelab.commands.collect import collect_sources
    from drivelab.config import compose

    monkeypatch.chdir(tmp_path)
    src = "data.source.sources"
    cfg = compose(
        [
            "scale=smoke",
            "data=mixture",
            f"paths.root_dir={tmp_path}",
            "workers=1",
            "data.source.use=[target,synth]",
            "data.batch_size=6",
            f"{src}.target.collect.scenarios=[overtake]",  # seeds 0 (train), 1 (val)
            f"{src}.target.collect.val_fraction=0.34",  # (scale smoke's own split)
            f"{src}.synth.collect.scenarios=[cut_in]",
            f"{src}.synth.collect.episodes_per_scenario.smoke=1",  # 20000: train
            f"{src}.synth.image_size=48",
        ]
    )
    summaries = collect_sources(cfg)
    assert sorted(summaries) == ["synth", "target"]
    assert [s["episodes"] for s in summaries.values()] == [2, 1]
    again = collect_sources(cfg)  # complete: nothing new
    assert all(s["collected_now"] == 0 for s in again.values())
    dm = instantiate(cfg.data)
    batch = next(iter(dm.train_dataloader()))
    assert batch["image"].shape == (6, 3, 32, 32)
    assert torch.bincount(batch["source"], minlength=2).tolist() == [3, 3]
    synth = batch["source"] == 1
    assert batch["has_bev"][synth].all() and batch["bev"][synth].any()
    assert not batch["bev"][~synth].any() and not batch["boxes"][~synth].any()
    assert (batch["boxes"][synth][..., 0] > 0).any()  # cut_in has neighbours
    manifest = json.loads((tmp_path / "data" / "oxav-synth-smoke" / "manifest.json").read_text())
    assert manifest["image_size"] == [48, 48] and manifest["collection"]["camera"]["scaling"] == 3.5


def test_data_mixture_config_instantiates_on_test_datasets(tmp_path):
    from hydra.utils import instantiate

    from drivelab.config import compose

    cfg = compose(["scale=smoke", "data=mixture", f"paths.root_dir={tmp_path}"])
    write_config_sources(cfg)
    dm = instantiate(cfg.data)
    batch = next(iter(dm.train_dataloader()))
    b, size = cfg.data.batch_size, cfg.data.spec.image_size
    assert batch["image"].shape == (b, 3, size, size)
    assert torch.bincount(batch["source"], minlength=4).tolist() == [b // 4] * 4
    assert dm.source.source_labels == {
        "target": [],
        "synth": ["bev", "boxes"],
        "plan": ["boxes"],
        "percep": ["bev"],
    }


def test_the_old_mixture_command_names_the_new_one(tmp_path):
    """``python -m drivelab.data.mixture collect`` moved into the collect command: the old
    form exits 2 with the new one and runs nothing."""
    from conftest import run_cli

    proc = run_cli(["-m", "drivelab.data.mixture", "collect", "scale=smoke"], cwd=tmp_path)
    assert proc.returncode == 2
    assert "python -m drivelab.collect data=mixture" in proc.stderr
    assert not (tmp_path / "outputs").exists() and not (tmp_path / "data").exists()
