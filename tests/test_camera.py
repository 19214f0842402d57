"""The forward pinhole camera (drivelab.sim.camera) and the front sensor end to end: the
recorder option (collect.sensors), the manifest, data.spec.sensor and its errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from drivelab.errors import DataError
from drivelab.sim.camera import FACE_SHADES, PALETTE, FrontCamera

SCENARIOS = ("overtake", "roundabout", "traffic_light", "ramp_merge")


def _env(name: str, steps: int = 10):
    from drivelab.sim.suite import make_env

    env = make_env(name)
    env.reset(seed=0)
    for _ in range(steps):
        env.step(np.array([0.2, 0.0], np.float32))
    return env


def _near(img: np.ndarray, colour, tol: float = 12.0) -> np.ndarray:
    """``[H, W]`` mask of the pixels of ``img [3, H, W]`` within ``tol`` of ``colour``."""
    return np.abs(img.astype(float) - np.asarray(colour, float)[:, None, None]).max(axis=0) <= tol


def _solo(env, offset_x: float, offset_y: float):
    """Keep one other vehicle, placed at ego-frame ``(offset_x, offset_y)``, same heading."""
    u = env.unwrapped
    ego = u.vehicle
    other = next(v for v in u.road.vehicles if v is not ego)
    h = ego.heading
    # ego frame (x forward, y left) -> highway-env world (y down): see base.world_to_ego
    dx = math.cos(h) * offset_x + math.sin(h) * offset_y
    dy = math.sin(h) * offset_x - math.cos(h) * offset_y
    other.position = np.array([ego.position[0] + dx, ego.position[1] + dy])
    other.heading = h
    u.road.vehicles = [ego, other]
    u.road.objects = []
    return other


# --------------------------------------------------------------------------- geometry


def test_projection_round_trips_through_the_ground_and_the_rays():
    cam = FrontCamera(size=(48, 64), fov=80, pitch=7, mount_height=1.6, mount_x=0.5)
    pts = np.array([[10.0, 2.0, 0.0], [25.0, -4.0, 0.0], [4.0, 0.5, 0.0]])
    u, v, depth = cam.project(pts)
    assert (depth > 0).all()
    np.testing.assert_allclose(cam.ground_point(u, v), pts, atol=1e-9)
    # the ray through a pixel centre points at what projects onto that centre
    rays = cam.pixel_rays()
    i, j = 40, 10
    p = cam.centre + 7.0 * rays[i, j]
    pu, pv, _ = cam.project(p)
    assert (pu, pv) == pytest.approx((j + 0.5, i + 0.5))
    # horizon row v = H/2 - f tan(pitch); the table is NaN above it, finite below
    horizon = 24 - cam.focal * math.tan(math.radians(7))
    table = cam.ground_table()
    assert np.isnan(table[int(horizon) - 1]).all() and np.isfinite(table[int(horizon) + 1]).all()
    _, _, behind = cam.project(np.array([-5.0, 0.0, 1.0]))
    assert behind < 0 and np.isnan(cam.project(np.array([-5.0, 0.0, 1.0]))[0])
    # K and E reproduce project()
    cam_pts = (cam.extrinsics @ np.c_[pts, np.ones(3)].T)[:3]
    uvw = cam.intrinsics @ cam_pts
    np.testing.assert_allclose(uvw[:2] / uvw[2], np.stack([u, v]), atol=1e-9)


def test_settings_rebuild_the_camera_and_bad_arguments_are_refused():
    cam = FrontCamera(size=32, fov=70)
    assert FrontCamera(**cam.settings).settings == cam.settings
    json.dumps(cam.settings)  # plain data (manifest, checkpoint spec)
    with pytest.raises(ValueError, match="fov"):
        FrontCamera(fov=180)
    with pytest.raises(ValueError, match="supersample"):
        FrontCamera(supersample=0)


# --------------------------------------------------------------------------- rendering


@pytest.mark.parametrize("name", SCENARIOS)
def test_frames_are_never_blank_sky_road_and_ground_all_present(name):
    env = _env(name)
    try:
        img = FrontCamera()(env)
    finally:
        env.close()
    assert img.shape == (3, 64, 64) and img.dtype == np.uint8
    top, bottom = img[:, :8], img[:, 48:]
    assert (top[2].astype(int) > top[0].astype(int) + 30).all()  # sky: blue over red, top rows
    assert _near(bottom, PALETTE["asphalt"]).mean() > 0.2  # the ego stands on its road
    offroad = np.abs(img.astype(float) - np.array(PALETTE["offroad"], float)[:, None, None])
    assert (offroad.max(axis=0) <= 40).any()  # off-road ground (hazed with distance)
    assert np.unique(img.reshape(3, -1), axis=1).shape[1] > 20


def test_a_vehicle_ahead_appears_where_project_says():
    env = _env("overtake", steps=0)
    try:
        other = _solo(env, 12.0, 0.0)
        cam = FrontCamera(supersample=1, fog=0.0)
        img = cam(env)
    finally:
        env.close()
    h = cam.vehicle_height
    rear = 12.0 - other.LENGTH / 2
    vehicle = np.asarray(PALETTE["vehicle"], float)
    rear_colour = np.clip(vehicle * FACE_SHADES["end"], 0, 255)
    for y, z in ((0.0, h / 2), (0.6, 0.3), (-0.6, 1.2)):  # points of its rear face
        u, v, _ = cam.project(np.array([rear, y, z]))
        np.testing.assert_allclose(img[:, int(v), int(u)], np.rint(rear_colour), atol=1)
    # well outside the box: above its roof, and beside it in the next lane
    for point in ([rear, 0.0, h + 1.5], [rear, 6.0, h / 2], [rear, -6.0, h / 2]):
        u, v, _ = cam.project(np.array(point))
        assert 0 <= u < 64 and 0 <= v < 64
        assert np.abs(img[:, int(v), int(u)] - np.rint(rear_colour)).max() > 30
    # the box's projected extent holds (almost) all the vehicle pixels
    mask = _near(img, rear_colour, tol=2)
    corners = np.array(
        [[x, y, z] for x in (rear, rear + other.LENGTH) for y in (-1.0, 1.0) for z in (0, h)]
    )
    u, v, _ = cam.project(corners)
    rows, cols = np.nonzero(mask)
    assert rows.min() >= math.floor(v.min()) and rows.max() <= math.ceil(v.max())
    assert cols.min() >= math.floor(u.min()) and cols.max() <= math.ceil(u.max())


def test_near_plane_clipping_a_car_beside_or_behind_does_not_smear():
    cam = FrontCamera(supersample=1, fog=0.0)
    vehicle = np.asarray(PALETTE["vehicle"], float)
    fractions = {}
    for where, (x, y) in {
        "beside": (0.0, 3.0),
        "behind": (-9.0, 0.0),
        "just_ahead": (4.0, 0),
    }.items():
        env = _env("overtake", steps=0)
        try:
            _solo(env, x, y)
            img = cam(env)
        finally:
            env.close()
        shades = [np.clip(vehicle * s, 0, 255) for s in FACE_SHADES.values()]
        mask = np.any([_near(img, s, tol=2) for s in shades], axis=0)
        fractions[where] = mask
    beside = fractions["beside"]
    assert 0.02 < beside.mean() < 0.6  # visible on the left, not over the whole frame
    assert not beside[:, 40:].any()  # nothing on the right half
    assert not fractions["behind"].any()
    assert fractions["just_ahead"][:, 28:36].any()


def test_the_signal_is_a_red_or_green_marker():
    env = _env("traffic_light", steps=0)
    try:
        u = env.unwrapped
        sig = u.signals()[0]
        ego = u.vehicle
        ego.position = np.array([sig.position[0] - 25.0, sig.position[1]])  # 25 m before it
        ego.heading = sig.heading
        img = FrontCamera()(env)
        colour = PALETTE[sig.state]
    finally:
        env.close()
    other = PALETTE["green" if sig.state == "red" else "red"]
    assert _near(img, colour, tol=40).sum() >= 2
    assert not _near(img, other, tol=40).any()


# --------------------------------------------------------------------------- recorder and data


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
            "collect.val_fraction=0.0",
            "workers=1",
            *overrides,
        ]
    )


def test_recorder_renders_front_only_when_asked():
    from drivelab.sim.record import StepRecorder

    env = _env("overtake", steps=0)
    try:
        plain = StepRecorder(image_size=32, bev=False).record(env, np.zeros(2))
        both = StepRecorder(image_size=32, bev=False, sensors=["topdown", "front"])
        rec = both.record(env, np.zeros(2))
        only = StepRecorder(image_size=32, bev=False, sensors=["front"]).record(env, np.zeros(2))
    finally:
        env.close()
    assert "front" not in plain and rec["front"].shape == (3, 32, 32) == both.step_shapes()["front"]
    np.testing.assert_array_equal(rec["image"], plain["image"])
    assert "image" not in only and only["front"].shape == (3, 32, 32)
    with pytest.raises(DataError, match="known sensors are \\['topdown', 'front'\\]"):
        StepRecorder(sensors=["fisheye"])


def test_default_collection_config_is_unchanged():
    """The default collection's manifest fields are exactly what data/expert-* were made with."""
    from drivelab.commands.collect import _dataset_meta
    from drivelab.config import compose

    cfg = compose(["scale=smoke", "data=expert"])
    assert "sensors" not in cfg.collect and "front" not in cfg.collect
    meta = _dataset_meta(cfg, dict(cfg.collect))
    assert meta["collection"] == {
        "scenarios": None,
        "recorder": {"image_size": 32, "neighbours": 8},
        "noise": {
            "episode_fraction": 1.0,
            "start_prob": 0.06,
            "min_steps": 3,
            "max_steps": 8,
            "steer": 0.3,
            "accel": 0.3,
        },
    }
    existing = Path(__file__).resolve().parents[1] / "data" / "expert-smoke" / "manifest.json"
    if existing.is_file():  # the collected smoke dataset (not in a fresh checkout)
        assert json.loads(existing.read_text())["collection"] == meta["collection"]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> dict[str, Path]:
    from drivelab.commands.collect import collect

    tmp = tmp_path_factory.mktemp("front")
    roots = {}
    for name, extra in (
        ("plain", ()),
        ("front", ("+collect.sensors=[topdown,front]", "+collect.front.fov=80")),
    ):
        collect(_collect_cfg(tmp, name, *extra))
        roots[name] = tmp / name
    return roots


def test_front_collection_stores_its_field_and_settings(datasets):
    from drivelab.data.shards import read_episode, verify_shard

    plain = json.loads((datasets["plain"] / "manifest.json").read_text())
    front = json.loads((datasets["front"] / "manifest.json").read_text())
    assert "sensors" not in plain["collection"] and "front" not in plain["collection"]
    assert front["collection"]["sensors"] == ["topdown", "front"]
    settings = front["collection"]["front"]
    assert settings["size"] == [32, 32] and settings["fov"] == 80.0
    a, _ = read_episode(datasets["plain"] / plain["episodes"][0]["shard"])
    b, _ = read_episode(datasets["front"] / front["episodes"][0]["shard"])
    verify_shard(datasets["front"] / front["episodes"][0]["shard"], read_data=True)
    assert "front" not in a and b["front"].shape == (len(b["image"]), 3, 32, 32)
    np.testing.assert_array_equal(a["image"], b["image"])  # the top-down stream is unchanged
    assert not np.array_equal(b["front"][:, :, 16:], b["image"][:, :, 16:])
    with pytest.raises(DataError, match="collect.sensors"):  # one dataset, one sensor set
        from drivelab.commands.collect import collect

        collect(_collect_cfg(datasets["plain"].parent, "plain", "+collect.sensors=[topdown,front]"))


def _spec(**kw):
    spec = {
        "image_channels": 3,
        "image_size": 32,
        "ego_dim": 5,
        "goal_dim": 5,
        "horizon": 4,
        "history": 2,
        "stride": 5,
    }
    return {**spec, **kw}


def test_data_spec_sensor_picks_the_field_for_windows_and_chunks(datasets):
    import torch

    from drivelab.data.episodes import EpisodeSource
    from drivelab.data.shards import read_episode

    root = datasets["front"]
    src = EpisodeSource(root, _spec(sensor="front"))
    m = json.loads((root / "manifest.json").read_text())
    assert src.spec.sensor_settings == m["collection"]["front"]
    arrays, _ = read_episode(root / m["episodes"][0]["shard"])
    windows = src.dataset("train")
    _, t = windows.locate(3)
    expect = torch.from_numpy(arrays["front"][t]).float() / 255
    torch.testing.assert_close(windows[3]["image"], expect)
    top = EpisodeSource(root, _spec()).dataset("train")[3]["image"]
    assert not torch.equal(top, expect)
    chunk = src.chunks("train", length=8)[0]
    steps = np.asarray(chunk["step"])
    np.testing.assert_array_equal(np.asarray(chunk["image"]), arrays["front"][steps])


def test_sensor_errors_name_the_dataset_and_the_command(datasets):
    from drivelab.contracts import DataSpec
    from drivelab.data.episodes import EpisodeSource

    with pytest.raises(DataError) as err:
        EpisodeSource(datasets["plain"], _spec(sensor="front"))
    text = str(err.value)
    assert str(datasets["plain"]) in text
    assert "make collect SCALE=<scale>" in text and "'+collect.sensors=[topdown,front]'" in text
    assert f"data.root={datasets['plain']}-front" in text
    with pytest.raises(DataError, match="known sensors are \\['topdown', 'front'\\]"):
        EpisodeSource(datasets["front"], _spec(sensor="lidar"))
    with pytest.raises(DataError, match="image_size"):
        EpisodeSource(datasets["front"], _spec(sensor="front", image_size=64))
    other = {**json.loads((datasets["front"] / "manifest.json").read_text())["collection"]}
    camera = {**other["front"], "fov": 60.0}
    with pytest.raises(DataError, match="not the camera"):
        EpisodeSource(datasets["front"], _spec(sensor="front", sensor_settings=camera))
    # old checkpoints: a spec without the new fields is the top-down camera
    assert DataSpec(**{**_spec(), "image_size": (32, 32)}).sensor == "topdown"


# --------------------------------------------------------------------------- end to end


@pytest.mark.slow  # collect + train + drive: ~1 min on 2 cores
def test_default_model_trains_on_the_front_camera_and_drives_with_it(tmp_path):
    """Collect a tiny front-camera dataset, train drivelab's default model on it with
    data.spec.sensor=front, and drive one episode from the checkpoint alone: the camera
    settings travel in its spec, the lockstep rollout renders that camera."""
    import torch

    from conftest import read_json, run_cli

    root = tmp_path / "data" / "expert-smoke-front"
    common = ["scale=smoke", "data=expert", f"paths.root_dir={tmp_path}", f"data.root={root}"]
    proc = run_cli(
        [
            "-m",
            "drivelab.collect",
            *common,
            "collect.scenarios=[overtake,hard_brake]",
            "+collect.sensors=[topdown,front]",
            "+collect.front.fov=80",
            "workers=2",
            f"hydra.run.dir={tmp_path}/collect-run",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    run_dir = tmp_path / "train"
    proc = run_cli(
        [
            "-m",
            "drivelab.train",
            *common,
            "+data.spec.sensor=front",
            "logger=csv",
            "torch_threads=1",
            f"hydra.run.dir={run_dir}",
        ],
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    ckpt = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=True)
    spec = ckpt["hyper_parameters"]["spec"]
    assert spec["sensor"] == "front" and spec["sensor_settings"]["fov"] == 80.0
    ev = run_cli(
        [
            "-m",
            "drivelab.evaluate",
            "agent=checkpoint",
            f"ckpt={run_dir}/checkpoints/last.ckpt",
            "scale=smoke",
            "episodes=1",
            "eval.scenarios=[overtake]",
            "workers=1",
            f"paths.root_dir={tmp_path}",
            f"hydra.run.dir={tmp_path}/eval",
        ],
        cwd=tmp_path,
    )
    assert ev.returncode == 0, ev.stderr[-3000:]
    report = read_json(tmp_path / "eval" / "eval.json")
    assert report["overall"]["episodes"] == 1


def test_closed_loop_renders_the_checkpoints_camera():
    """The rollout's recorder renders what the model's spec names (drivelab.eval.rollout)."""
    from drivelab.contracts import DataSpec
    from drivelab.eval.agent import model_inputs
    from drivelab.sim.record import StepRecorder, sensor_recorder

    camera = FrontCamera(size=32, fov=70).settings
    spec = DataSpec(3, (32, 32), 5, 5, 4, 2, 5, sensor="front", sensor_settings=camera)
    kwargs = sensor_recorder(spec)
    assert kwargs["sensors"] == ("front",) and kwargs["front"] == camera
    assert sensor_recorder(DataSpec(3, (32, 32), 5, 5, 4, 2)) == {}
    with pytest.raises(DataError, match="sensor_settings"):
        sensor_recorder(DataSpec(3, (32, 32), 5, 5, 4, 2, sensor="front"))
    env = _env("overtake", steps=0)
    try:
        record = StepRecorder(image_size=64, bev=False, **kwargs).record(env, np.zeros(2))
        direct = FrontCamera(**camera)(env)
    finally:
        env.close()
    assert "image" not in record
    np.testing.assert_array_equal(record["front"], direct)
    image, _, _ = model_inputs(record, field="front")
    assert tuple(image.shape) == (1, 3, 32, 32)


def test_the_front_config_groups_record_and_read_the_front_camera():
    """collect=front data=expert_front: the sensors and the camera in the collection's
    manifest fields, the front dataset's own directory and the model's sensor."""
    from drivelab.commands.collect import _dataset_meta
    from drivelab.config import compose

    cfg = compose(["scale=smoke", "collect=front", "data=expert_front", "paths.root_dir=/r"])
    meta = _dataset_meta(cfg, dict(cfg.collect))
    assert meta["collection"]["sensors"] == ["topdown", "front"]
    assert meta["collection"]["front"]["fov"] == 90.0
    assert cfg.data.spec.sensor == "front"
    assert str(cfg.data.source.root).endswith("expert-smoke-front")
