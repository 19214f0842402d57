"""Expert episode shards, the manifest and the window source (drivelab.data.{shards,...}).

All episodes here are TEST DATA generated in this file: arrays of the exact STEP_FIELDS
shapes and dtypes whose values make windows checkable by hand (frame ``t`` is filled with
the value ``t``; poses follow a straight line or a left-hand circle at constant speed).
They are not driving data.
"""

from __future__ import annotations

import gc
import json
import math
import pickle
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from drivelab.data import WINDOW_FIELDS, DrivingDataModule
from drivelab.data import shards as shards_module
from drivelab.data.episodes import WAYPOINT_STEPS, EpisodeSource
from drivelab.data.manifest import MANIFEST_NAME, Manifest, split_for
from drivelab.data.shards import (
    SCHEMA_VERSION,
    episode_id,
    read_episode,
    sha256_file,
    verify_shard,
    write_episode,
)
from drivelab.errors import DataError
from drivelab.schema import EGO_SCALE, GOAL_SCALE, STEP_FIELDS

IMAGE, BEV, HORIZON, HISTORY, STRIDE = 16, 8, 4, 4, 5
SPEED, HEADING, OMEGA = 10.0, 0.3, 0.2  # m/s, rad, rad/s (left turn: heading decreases)


def spec(**overrides) -> dict:
    """``data.spec`` for the test data (like conf/data/expert.yaml, with 16x16 images)."""
    return {
        "image_channels": 3,
        "image_size": IMAGE,
        "ego_dim": 5,
        "goal_dim": 5,
        "horizon": HORIZON,
        "history": HISTORY,
        "stride": STRIDE,
        **overrides,
    }


def fake_episode(
    length: int = 60, path: str = "straight", image: int = IMAGE, bev: int = BEV
) -> dict[str, np.ndarray]:
    """TEST DATA: one episode's STEP_FIELDS arrays at 10 Hz, constant speed SPEED.

    ``path="straight"``: a line at world heading HEADING; ``"left"``: a circle turning left
    at OMEGA rad/s (highway-env's y points right, so turning left decreases the heading).
    Frame ``t`` (image and BEV) is filled with ``t % 256``; ego/goal/action encode ``t`` too.
    """
    t = np.arange(length, dtype=np.float64)
    time = 0.1 * t
    if path == "straight":
        heading = np.full(length, HEADING)
        x, y = SPEED * time * np.cos(HEADING), SPEED * time * np.sin(HEADING)
    else:
        heading = HEADING - OMEGA * time
        radius = SPEED / OMEGA
        x = -radius * (np.sin(heading) - np.sin(HEADING))
        y = radius * (np.cos(heading) - np.cos(HEADING))
    fill = (t % 256).astype(np.uint8)
    return {
        "image": np.broadcast_to(fill[:, None, None, None], (length, 3, image, image)).copy(),
        "ego": np.stack(
            [
                np.full(length, SPEED),
                np.full(length, 0.1),
                np.full(length, 0.2),
                0.01 * t,
                np.full(length, 0.5),
            ],
            axis=1,
        ).astype(np.float32),
        "command": np.full(length, 0 if path == "left" else 1, dtype=np.int8),
        "goal_xy": np.stack([30.0 - 0.1 * t, np.full(length, 6.0)], 1).astype(np.float32),
        "bev": np.broadcast_to(fill[:, None, None, None], (length, 6, bev, bev)).copy(),
        "action": np.stack([0.001 * t, -0.001 * t], 1).astype(np.float32),
        "pose": np.stack([x + 100.0, y + 8.0, heading], 1).astype(np.float32),
        "neighbours": np.zeros((length, 3, 7), dtype=np.float32),
        "perturbed": np.zeros(length, dtype=bool),
    }


def fake_meta(scenario: str, seed: int, success: bool = True) -> dict:
    return {
        "scenario": scenario,
        "ability": "merging",
        "seed": seed,
        "outcome": {
            "success": success,
            "crashed": not success,
            "timed_out": False,
            "route_completion": 1.0 if success else 0.4,
        },
        "expert": "idm",
    }


def write_test_dataset(
    root: Path,
    episodes: list[tuple[str, int, bool, str, int]],
    image: int = IMAGE,
    val_fraction: float = 0.05,
    front: bool = False,
) -> Manifest:
    """TEST DATA: shards + manifest for ``(scenario, seed, success, path, length)`` tuples;
    ``front``: also the front camera's field (the top-down frames inverted) and its manifest
    entries, as ``collect=front`` records them."""
    collection: dict = {"note": "test data from tests/test_shards"}
    if front:
        collection.update(sensors=["topdown", "front"], front={"size": [image, image], "fov": 90.0})
    manifest = Manifest.load_or_create(
        root,
        image_size=image,
        bev_size=BEV,
        horizon=HORIZON,
        val_fraction=val_fraction,
        collection=collection,
    )
    for scenario, seed, success, path, length in episodes:
        meta = fake_meta(scenario, seed, success)
        eid = episode_id(scenario, seed)
        arrays = fake_episode(length, path, image=image)
        if front:
            arrays["front"] = 255 - arrays["image"]
        info = write_episode(root, eid, arrays, meta)
        manifest.add(manifest.record(info, meta))
    manifest.save()
    return manifest


def ids_in(split: str, n: int, scenario: str = "test_straight") -> list[int]:
    """The first ``n`` seeds whose episode falls in ``split`` (val_fraction 0.05)."""
    seeds = (s for s in range(100000) if split_for(episode_id(scenario, s), 0.05) == split)
    return [next(seeds) for _ in range(n)]


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    """Two straight and one left-turn successful train episodes, one failed, one val."""
    train = ids_in("train", 4)
    val = ids_in("val", 1)
    write_test_dataset(
        tmp_path,
        [
            ("test_straight", train[0], True, "straight", 60),
            ("test_straight", train[1], True, "straight", 40),
            ("test_left", ids_in("train", 1, "test_left")[0], True, "left", 60),
            ("test_straight", train[2], False, "straight", 50),
            ("test_straight", val[0], True, "straight", 30),
        ],
    )
    return tmp_path


def source(root: Path, **kwargs) -> EpisodeSource:
    return EpisodeSource(root, spec(**kwargs.pop("spec", {})), **kwargs)


# --------------------------------------------------------------------------- shards


def test_round_trip(tmp_path: Path):
    arrays = fake_episode(25, "left")
    info = write_episode(tmp_path, "test_left-00007", arrays, fake_meta("test_left", 7))
    assert info.path == "shards/test_left/test_left-00007.h5" and info.length == 25
    path = tmp_path / info.path
    assert info.size == path.stat().st_size and info.sha256 == sha256_file(path)
    back, meta = read_episode(path)
    assert set(back) == set(STEP_FIELDS)
    for name, (_, dtype) in STEP_FIELDS.items():
        assert back[name].dtype == np.dtype(dtype), name
        np.testing.assert_array_equal(back[name], arrays[name])
    assert meta["episode_id"] == "test_left-00007" and meta["seed"] == 7
    assert meta["outcome"] == fake_meta("test_left", 7)["outcome"]
    assert meta["extra"] == {"expert": "idm"} and meta["schema_version"] == SCHEMA_VERSION
    assert meta["length"] == 25 and isinstance(meta["drivelab_version"], str)
    assert verify_shard(path, info.sha256, size=info.size, length=25)["scenario"] == "test_left"
    with h5py.File(path, "r") as h5:  # frames: one step per chunk, compressed, checksummed
        assert h5["image"].chunks == (1, 3, IMAGE, IMAGE) and h5["image"].compression == "gzip"
        assert h5["bev"].chunks == (1, 6, BEV, BEV) and h5["image"].fletcher32
        assert all(isinstance(v, (str, np.integer, int)) for v in h5.attrs.values())


def test_bad_arrays_are_refused(tmp_path: Path):
    arrays = fake_episode(10)
    with pytest.raises(DataError, match="pose"):
        write_episode(
            tmp_path, "e-00000", {**arrays, "pose": arrays["pose"][:, :2]}, fake_meta("e", 0)
        )
    with pytest.raises(DataError, match="missing"):
        write_episode(
            tmp_path, "e-00000", {k: v for k, v in arrays.items() if k != "bev"}, fake_meta("e", 0)
        )
    with pytest.raises(DataError, match="success"):
        write_episode(tmp_path, "e-00000", arrays, {**fake_meta("e", 0), "outcome": {}})
    with pytest.raises(DataError, match="uint8"):
        write_episode(
            tmp_path, "e-00000", {**arrays, "image": arrays["image"] / 255.0}, fake_meta("e", 0)
        )


def test_failed_write_leaves_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    real = shards_module._write_field

    def explode(h5, name, arr):
        if name == "bev":
            raise OSError("disk full (simulated mid-write)")
        real(h5, name, arr)

    first = write_episode(tmp_path, "test-00001", fake_episode(12), fake_meta("test", 1))
    before = sha256_file(tmp_path / first.path)
    monkeypatch.setattr(shards_module, "_write_field", explode)
    with pytest.raises(OSError, match="simulated"):
        write_episode(tmp_path, "test-00002", fake_episode(12), fake_meta("test", 2))
    with pytest.raises(OSError, match="simulated"):  # a failed rewrite keeps the old shard
        write_episode(tmp_path, "test-00001", fake_episode(30), fake_meta("test", 1))
    files = sorted(p.name for p in (tmp_path / "shards" / "test").iterdir())
    assert files == ["test-00001.h5"]  # no test-00002, no temp files
    assert sha256_file(tmp_path / first.path) == before


def test_truncated_shard_is_detected(tmp_path: Path):
    manifest = write_test_dataset(tmp_path, [("test", 3, True, "straight", 40)])
    (record,) = manifest.episodes()
    path = tmp_path / record.shard
    path.write_bytes(path.read_bytes()[: record.size // 2])
    for kwargs in ({"sha256": record.sha256}, {}):
        with pytest.raises(DataError) as err:
            verify_shard(path, **kwargs)
        assert "test-00003.h5" in str(err.value) and "python -m drivelab.collect" in str(err.value)
    with pytest.raises(DataError, match="bytes, the manifest says"):
        verify_shard(path, record.sha256, size=record.size)
    assert len(manifest.verify()) == 1 and "test-00003.h5" in manifest.verify()[0]
    assert manifest.missing(["test-00003", "test-00004"]) == ["test-00003", "test-00004"]
    with pytest.raises(DataError, match="broken") as err:
        source(tmp_path)  # verify="size" by default: refused before any training
    assert "test-00003.h5" in str(err.value)


def test_flipped_byte_fails_the_checksum(tmp_path: Path):
    manifest = write_test_dataset(tmp_path, [("test", 3, True, "straight", 40)])
    (record,) = manifest.episodes()
    path = tmp_path / record.shard
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(DataError, match="sha256") as err:
        verify_shard(path, record.sha256, size=record.size)
    assert "test-00003.h5" in str(err.value)
    assert manifest.verify(deep=False) == []  # same size: only the deep check sees it
    assert len(manifest.verify(deep=True)) == 1
    assert manifest.missing(["test-00003"], deep=True) == ["test-00003"]


def test_corrupt_chunk_fails_on_read_without_the_checksum(tmp_path: Path):
    """verify="size" skips hashing; fletcher32 still turns a bad frame into a DataError."""
    manifest = write_test_dataset(tmp_path, [("test", 3, True, "straight", 40)])
    (record,) = manifest.episodes()
    path = tmp_path / record.shard
    with h5py.File(path, "r") as h5:
        chunk = h5["image"].id.get_chunk_info_by_coord((7, 0, 0, 0))
    data = bytearray(path.read_bytes())
    data[chunk.byte_offset + chunk.size // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    windows = source(tmp_path, full_horizon=False, verify="size").dataset(record.split)
    windows[3]  # frames 3 and earlier are intact
    with pytest.raises(DataError, match="test-00003.h5.*does not decode"):
        windows[7]


def test_missing_field_and_wrong_length(tmp_path: Path):
    info = write_episode(tmp_path, "test-00001", fake_episode(12), fake_meta("test", 1))
    path = tmp_path / info.path
    with h5py.File(path, "r+") as h5:
        h5.attrs["length"] = 13
    with pytest.raises(DataError, match="'image' has 12 steps"):
        verify_shard(path)
    with h5py.File(path, "r+") as h5:
        h5.attrs["length"] = 12
        del h5["bev"]
    with pytest.raises(DataError, match="'bev'.*missing"):
        verify_shard(path)


# --------------------------------------------------------------------------- manifest


def test_manifest_missing_or_corrupt(tmp_path: Path):
    with pytest.raises(DataError, match="make collect"):
        Manifest.load(tmp_path)
    (tmp_path / MANIFEST_NAME).write_text('{"format": "drivelab-expert-episodes", "epis')
    with pytest.raises(DataError) as err:
        Manifest.load(tmp_path)
    assert str(tmp_path / MANIFEST_NAME) in str(err.value) and "not valid JSON" in str(err.value)
    with pytest.raises(DataError, match="make collect"):
        source(tmp_path / "nowhere")


def test_manifest_round_trip_and_resume(tmp_path: Path):
    manifest = write_test_dataset(tmp_path, [("test", s, True, "straight", 20) for s in range(3)])
    loaded = Manifest.load(tmp_path)
    assert loaded.to_dict() == manifest.to_dict()
    assert loaded.image_size == (IMAGE, IMAGE) and loaded.labels["waypoint_steps"] == 5
    data = json.loads((tmp_path / MANIFEST_NAME).read_text())
    assert data["collection"] == {"note": "test data from tests/test_shards"}
    assert all(isinstance(r["outcome"]["success"], bool) for r in data["episodes"])
    planned = [episode_id("test", s) for s in range(5)]
    (tmp_path / loaded.records["test-00001"].shard).unlink()
    assert loaded.missing(planned) == ["test-00001", "test-00003", "test-00004"]
    with pytest.raises(DataError, match="image_size"):  # resuming must not mix sizes
        Manifest.load_or_create(tmp_path, image_size=32, bev_size=BEV, horizon=HORIZON)


def test_failed_episodes_are_flagged_and_excluded(tmp_path: Path):
    manifest = write_test_dataset(
        tmp_path, [("test", s, s != 1, "straight", 30) for s in (0, 1, 2)]
    )
    assert [r.episode_id for r in manifest.episodes(include_failed=True)] == [
        "test-00000",
        "test-00001",
        "test-00002",
    ]
    assert "test-00001" not in [r.episode_id for r in manifest.episodes()]
    assert manifest.records["test-00001"].outcome["success"] is False
    record = manifest.records["test-00000"]
    record.outcome = {"crashed": False}  # no success flag: never accepted
    with pytest.raises(DataError, match="success"):
        manifest.add(record)
    record.outcome = {"success": True}
    record.split = "val" if record.split == "train" else "train"
    with pytest.raises(DataError, match="split rule"):
        manifest.add(record)


def test_splits_are_deterministic_and_stable(tmp_path: Path):
    ids = [episode_id(f"s{i % 5}", i) for i in range(4000)]
    val = [e for e in ids if split_for(e, 0.05) == "val"]
    assert 0.04 < len(val) / len(ids) < 0.06
    for scenario in range(5):  # the fraction holds per scenario, too
        n = sum(e.startswith(f"s{scenario}-") for e in val)
        assert 0.03 < n / 800 < 0.07
    first = write_test_dataset(
        tmp_path, [("test", s, True, "straight", 10) for s in range(40)], val_fraction=0.2
    )
    before = {k: r.split for k, r in first.records.items()}
    assert set(before.values()) == {"train", "val"}
    more = write_test_dataset(
        tmp_path, [("test", s, True, "straight", 10) for s in range(40, 80)], val_fraction=0.2
    )
    after = {k: r.split for k, r in Manifest.load(tmp_path).records.items()}
    assert len(more.records) == 80 and {k: after[k] for k in before} == before


# --------------------------------------------------------------------------- windows


def test_window_history_and_scaling(dataset: Path):
    src = source(dataset, full_horizon=False)
    train = src.dataset("train")
    by_id = {e: i for i, e in enumerate(train.episode_ids)}
    straight = by_id[episode_id("test_straight", ids_in("train", 1)[0])]
    first = int(train.offsets[straight])
    w0 = train[first]  # t = 0: no history yet
    assert not w0["history_mask"].any() and w0["history_image"].abs().sum() == 0
    assert w0["image"].shape == (3, IMAGE, IMAGE) and float(w0["image"].max()) == 0.0
    w = train[first + 12]  # t = 12, stride 5: history steps -8, -3, 2, 7
    assert train.locate(first + 12) == (straight, 12)
    assert w["history_mask"].tolist() == [False, False, True, True]
    assert torch.allclose(w["history_image"][:, 0, 0, 0] * 255, torch.tensor([0.0, 0.0, 2.0, 7.0]))
    assert torch.allclose(w["image"] * 255, torch.full((3, IMAGE, IMAGE), 12.0))
    raw = fake_episode(60)
    scale = np.asarray(EGO_SCALE, dtype=np.float32)
    np.testing.assert_allclose(w["ego"].numpy(), raw["ego"][12] / scale, rtol=1e-6)
    np.testing.assert_allclose(w["history_ego"][3].numpy(), raw["ego"][7] / scale, rtol=1e-6)
    assert (w["history_ego"][:2] == 0).all()
    np.testing.assert_allclose(
        w["goal"].numpy(), [0, 1, 0, (30 - 1.2) / GOAL_SCALE, 6 / GOAL_SCALE], rtol=1e-6
    )
    np.testing.assert_allclose(w["action"].numpy(), [0.012, -0.012], rtol=1e-5)
    w_late = train[first + 30]  # t = 30: the whole history is real
    assert w_late["history_mask"].all()
    assert torch.allclose(
        w_late["history_image"][:, 0, 0, 0] * 255, torch.tensor([10.0, 15.0, 20.0, 25.0])
    )
    for key, (_, dtype) in WINDOW_FIELDS.items():
        assert str(w[key].dtype) == f"torch.{dtype}", key


def test_waypoints_straight_and_left(dataset: Path):
    train = source(dataset, full_horizon=False).dataset("train")
    by_id = {e: i for i, e in enumerate(train.episode_ids)}
    k = np.arange(1, HORIZON + 1)
    straight = int(train.offsets[by_id[episode_id("test_straight", ids_in("train", 1)[0])]])
    w = train[straight + 10]
    expected = np.stack([SPEED * 0.5 * k, np.zeros(HORIZON)], axis=1)
    np.testing.assert_allclose(w["waypoints"].numpy(), expected, atol=2e-3)
    assert w["waypoint_mask"].all()
    left = int(train.offsets[by_id[episode_id("test_left", ids_in("train", 1, "test_left")[0])]])
    w = train[left + 10]
    radius, angle = SPEED / OMEGA, OMEGA * 0.5 * k  # chord of the circle in the ego frame
    expected = np.stack([radius * np.sin(angle), radius * (1 - np.cos(angle))], axis=1)
    assert (w["waypoints"][:, 1] > 0).all()  # left of the ego is +y
    np.testing.assert_allclose(w["waypoints"].numpy(), expected, atol=5e-3)
    assert w["goal"][0] == 1.0  # command "left"
    w_end = train[straight + 50]  # t = 50 of 60 steps: waypoints at 55, 60, 65, 70
    assert w_end["waypoint_mask"].tolist() == [True, False, False, False]
    assert (w_end["waypoints"][1:] == 0).all()


def test_window_index_options(dataset: Path):
    full = source(dataset)  # full_horizon: only steps whose 4 waypoints are inside
    lengths = [60, 40, 60]  # successful train episodes (the failed one is excluded)
    assert len(full.dataset("train")) == sum(n - WAYPOINT_STEPS * HORIZON for n in lengths)
    assert len(full.dataset("val")) == 30 - WAYPOINT_STEPS * HORIZON
    assert all(
        full.dataset("train")[i]["waypoint_mask"].all() for i in range(len(full.dataset("train")))
    )
    with_failed = source(dataset, include_failed=True)
    assert len(with_failed.dataset("train")) == len(full.dataset("train")) + 50 - 20
    strided = source(dataset, window_stride=3, full_horizon=False)
    assert len(strided.dataset("train")) == sum(math.ceil(n / 3) for n in lengths)
    assert strided.dataset("train").locate(1)[1] == 3
    capped = source(dataset, train_windows=16, max_episodes={"train": 2})
    assert len(capped.dataset("train")) == 16 and len(capped.dataset("train").paths) == 2
    only_train = source(dataset, max_episodes={"val": 0})
    assert "0 val windows" in only_train.describe()
    with pytest.raises(DataError, match="no val windows"):
        only_train.dataset("val")
    with_bev = source(dataset, bev=True).dataset("train")[5]
    assert with_bev["bev"].shape == (6, BEV, BEV) and with_bev["bev"].dtype == torch.float32
    text = full.describe()
    assert str(dataset) in text and "test_left" in text and "1 failed" in text
    assert f"{len(full.dataset('train'))} train / 10 val windows from 4 episodes" in text


def test_windows_skip_steps_whose_label_horizon_holds_collection_noise(tmp_path: Path):
    """A perturbation at steps 30..34 removes exactly the windows t with [t, t+20) touching it."""
    seed = ids_in("train", 1)[0]
    meta = fake_meta("test_straight", seed)
    arrays = fake_episode(60)
    arrays["perturbed"][30:35] = True
    manifest = Manifest.load_or_create(
        tmp_path, image_size=IMAGE, bev_size=BEV, horizon=HORIZON, collection={"note": "test data"}
    )
    manifest.add(
        manifest.record(
            write_episode(tmp_path, episode_id("test_straight", seed), arrays, meta), meta
        )
    )
    manifest.save()
    horizon = WAYPOINT_STEPS * HORIZON
    clean = source(tmp_path, max_episodes={"val": 0}).dataset("train")
    steps = [clean.locate(i)[1] for i in range(len(clean))]
    expected = [
        t for t in range(60 - horizon) if not any(30 <= u < 35 for u in range(t, t + horizon))
    ]
    assert steps == expected and 10 in steps and 11 not in steps and 35 in steps
    assert clean[steps.index(35)]["image"][0, 0, 0] == pytest.approx(35 / 255)
    everything = source(tmp_path, skip_perturbed=False, max_episodes={"val": 0}).dataset("train")
    assert len(everything) == 60 - horizon


def test_spec_must_match_the_manifest(dataset: Path):
    with pytest.raises(DataError) as err:
        source(dataset, spec={"image_size": 32})
    assert "[16, 16]" in str(err.value) and "[32, 32]" in str(err.value)
    with pytest.raises(DataError, match="horizon=4.*horizon=6"):
        source(dataset, spec={"horizon": 6})
    with pytest.raises(DataError, match="ego_dim=5"):
        source(dataset, spec={"ego_dim": 7})


def test_datamodule_batches(dataset: Path):
    src = source(dataset)
    dm = DrivingDataModule(source=src, batch_size=4, spec=spec())
    batch = next(iter(dm.train_dataloader()))
    assert set(WINDOW_FIELDS) <= set(batch)
    assert batch["image"].shape == (4, 3, IMAGE, IMAGE)
    assert batch["history_image"].shape == (4, HISTORY, 3, IMAGE, IMAGE)
    assert batch["waypoints"].shape == (4, HORIZON, 2) and batch["action"].shape == (4, 2)
    assert dm.describe() == src.describe()
    assert next(iter(dm.val_dataloader()))["goal"].shape == (4, 5)


def test_dataloader_workers_open_their_own_files(dataset: Path):
    train = source(dataset).dataset("train")
    expected = [train[i] for i in range(len(train))]  # opens handles in this process first
    assert train._open
    clone = pickle.loads(pickle.dumps(train))  # what a spawned worker receives
    assert not clone._open and torch.equal(clone[3]["image"], expected[3]["image"])
    loader = DataLoader(train, batch_size=8, num_workers=2, shuffle=False)
    got = [
        w
        for batch in loader
        for w in ({k: v[i] for k, v in batch.items()} for i in range(len(batch["image"])))
    ]
    assert len(got) == len(expected)
    for a, b in zip(got, expected, strict=True):
        for key in b:
            assert torch.equal(a[key], b[key]), key


def _ndarray_bytes(root: object) -> int:
    """nbytes of every numpy array reachable from ``root`` through containers/attributes."""
    seen, stack, total = set(), [root], 0
    while stack:
        obj = stack.pop()
        if id(obj) in seen or isinstance(obj, (type, type(gc), type(_ndarray_bytes))):
            continue
        seen.add(id(obj))
        if isinstance(obj, np.ndarray):
            total += obj.nbytes
        elif isinstance(obj, dict):
            stack.extend(obj.values())
        elif isinstance(obj, (list, tuple, set, frozenset)):
            stack.extend(obj)
        elif hasattr(obj, "__dict__"):
            stack.append(vars(obj))
    return total


def test_memory_stays_flat(tmp_path: Path):
    write_test_dataset(tmp_path, [("tiny", s, True, "straight", 30) for s in range(200)])
    src = source(tmp_path, full_horizon=False)
    train = src.dataset("train")
    assert len(train) + len(src.dataset("val")) == 200 * 30
    data_bytes = 200 * 30 * (3 * IMAGE * IMAGE + 6 * BEV * BEV)
    held = _ndarray_bytes(src) + _ndarray_bytes(train)
    # the index only: offsets per episode + one int32 step per window, no frames
    assert held <= 4 * 200 * 30 + 16 * 1024 and held < data_bytes / 100, held
    assert not train._open  # nothing opened until a window is read
    for i in range(0, len(train), 97):
        train[i]
    assert 0 < len(train._open) <= src.max_open_files  # a bounded LRU of handles


def test_manifest_accepts_worker_dicts_and_summarises(tmp_path: Path):
    """A collection worker returns ``{**meta, **info.as_dict()}``; the manifest splits it."""
    manifest = Manifest(root=tmp_path, image_size=IMAGE, bev_size=BEV, horizon=HORIZON)
    for seed, success in ((0, True), (1, False)):
        meta = {**fake_meta("test", seed, success), "episode_id": episode_id("test", seed)}
        info = write_episode(tmp_path, meta["episode_id"], fake_episode(20), meta)
        manifest.add({**meta, **info.as_dict()})
    record = manifest.records["test-00001"]
    assert (
        record.shard == "shards/test/test-00001.h5"
        and record.split == split_for("test-00001", 0.05)
        and record.success is False
    )
    summary = manifest.summary()
    assert summary["episodes"] == 2 and summary["frames"] == 40
    assert summary["per_scenario"]["test"]["success_rate"] == 0.5


def test_resumed_collection_with_other_noise_is_refused(tmp_path: Path):
    """A dataset is one collection setting: other collect.noise would mix two datasets."""
    noise = {"episode_fraction": 1.0, "start_prob": 0.06}
    Manifest.load_or_create(
        tmp_path, image_size=IMAGE, bev_size=BEV, horizon=HORIZON, collection={"noise": noise}
    ).save()
    same = Manifest.load_or_create(
        tmp_path, image_size=IMAGE, bev_size=BEV, horizon=HORIZON, collection={"noise": dict(noise)}
    )
    assert same.collection["noise"] == noise
    with pytest.raises(DataError, match="collect.noise"):
        Manifest.load_or_create(
            tmp_path,
            image_size=IMAGE,
            bev_size=BEV,
            horizon=HORIZON,
            collection={"noise": {**noise, "start_prob": 0.02}},
        )
