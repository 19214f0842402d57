"""eval.env_overrides: scenario config overrides for closed-loop evaluation only."""

from __future__ import annotations

import pytest

from drivelab.errors import DrivelabError

from conftest import read_json

SEED = 100_000
#: the cut-in starts 60 m ahead and only slows to the ego's speed: constant velocity, which
#: crashes into the default cut-in at this seed, never reaches it
EASY_CUT_IN = [
    "+eval.env_overrides.cut_in.cut_gap=[60.0,60.0]",
    "+eval.env_overrides.cut_in.slow_down=[0.0,0.0]",
]


def _cfg(*overrides: str, config_name: str = "train"):
    from drivelab.config import compose

    return compose(["scale=smoke", "data=synthetic", *overrides], config_name=config_name)


@pytest.fixture(scope="module")
def default_settings():
    from drivelab.commands.evaluate import eval_settings

    return eval_settings(_cfg())


def test_default_config_declares_no_overrides(default_settings):
    assert _cfg().eval.env_overrides == {}
    assert default_settings["env_overrides"] == {}


def test_override_reaches_the_env_and_changes_the_scene(default_settings):
    from drivelab.commands.evaluate import eval_settings
    from drivelab.eval.rollout import Episode

    settings = eval_settings(
        _cfg(
            "+eval.env_overrides.cut_in.cut_gap=[30.0,30.0]",
            "+eval.env_overrides.cut_in.cut_speed_gain=[6.0,6.0]",
            "+eval.env_overrides.traffic_light.vehicles_count=0",
        )
    )
    assert settings["env_overrides"] == {
        "cut_in": {"cut_gap": [30.0, 30.0], "cut_speed_gain": [6.0, 6.0]},
        "traffic_light": {"vehicles_count": 0},
    }
    scenes = {}
    for label, s in (("default", default_settings), ("override", settings)):
        cut_in = Episode("constant_velocity", "cut_in", SEED, s)
        light = Episode("constant_velocity", "traffic_light", SEED, s)
        try:
            cut_in.start()
            light.start()
            env = cut_in.env.unwrapped
            ego, cutter = env.vehicle, env.cutter
            scenes[label] = {
                "config": dict(env.config),
                "gap": env.lane_s(cutter) - env.lane_s(ego) - cutter.LENGTH,
                "gain": cutter.speed - ego.speed,
                "light_config": dict(light.env.unwrapped.config),
                "light_vehicles": len(light.env.unwrapped.road.vehicles),
            }
        finally:
            cut_in.close()
            light.close()
    d, o = scenes["default"], scenes["override"]
    assert d["config"]["cut_gap"] == [4.0, 12.0] and o["config"]["cut_gap"] == [30.0, 30.0]
    assert o["config"]["cut_speed_gain"] == [6.0, 6.0]
    assert 4.0 - 1e-6 <= d["gap"] <= 12.0 + 1e-6
    assert o["gap"] == pytest.approx(30.0, abs=1e-6)  # the NPC is placed where it says
    lo, hi = d["config"]["cut_speed_gain"]  # the default range, drawn from per episode
    assert lo <= d["gain"] <= hi and d["gain"] != pytest.approx(6.0)
    assert o["gain"] == pytest.approx(6.0, abs=1e-6)  # NPC speed
    assert d["light_config"]["vehicles_count"] == 6 and o["light_config"]["vehicles_count"] == 0
    assert d["light_vehicles"] > 1 and o["light_vehicles"] == 1  # the ego alone
    # the other scenarios keep their defaults
    assert o["config"]["left_vehicles"] == d["config"]["left_vehicles"]


def test_override_changes_the_episode_outcome(default_settings):
    from drivelab.commands.evaluate import eval_settings
    from drivelab.eval.rollout import run_episode

    easy = eval_settings(_cfg(*EASY_CUT_IN))
    default = run_episode("constant_velocity", "cut_in", SEED, default_settings)
    changed = run_episode("constant_velocity", "cut_in", SEED, easy)
    assert default["crashed"] and not default["success"]
    assert changed["success"] and not changed["crashed"]


@pytest.mark.parametrize(
    "overrides, expected",
    [
        (
            {"cutin": {"cut_gap": [1.0, 2.0]}},
            [
                "'cutin' is not a scenario",
                "Did you mean: cut_in",
                "Scenarios: ramp_merge",
                "traffic_light",
            ],
        ),
        (
            {"cut_in": {"cut_gapp": [1.0, 2.0]}},
            [
                "eval.env_overrides.cut_in.cut_gapp",
                "scenario cut_in has no config key 'cut_gapp'",
                "Did you mean: cut_gap",
                "Valid keys of cut_in",
                "left_vehicles",
                "slow_down",
                "ego_speed",
            ],
        ),
        (
            {"traffic_light": {"red_tim": 9.0}},
            [
                "traffic_light has no config key 'red_tim'",
                "Did you mean: red_time",
                "green_time",
                "vehicles_count",
            ],
        ),
        ({"cut_in": {"observation": {}}}, ["'observation' is fixed", "Valid keys of cut_in"]),
        ({"cut_in": {"cut_gap": 5.0}}, ["cut_in.cut_gap=5.0", "[4.0, 12.0]", "a list of 2"]),
        ({"cut_in": {"cut_gap": ["a", "b"]}}, ["cut_in.cut_gap=['a', 'b']"]),
        ({"traffic_light": {"red_time": True}}, ["red_time=True", "a number"]),
    ],
)
def test_unknown_scenario_key_or_form_is_a_drivelab_error(overrides, expected):
    from drivelab.sim.suite import check_env_overrides

    with pytest.raises(DrivelabError) as info:
        check_env_overrides(overrides)
    for text in expected:
        assert text in str(info.value), (text, str(info.value))


def test_eval_settings_validates_before_any_episode():
    from drivelab.commands.evaluate import eval_settings

    with pytest.raises(DrivelabError, match="Did you mean: cut_gap"):
        eval_settings(_cfg("+eval.env_overrides.cut_in.cut_gapp=[1.0,2.0]"))


def test_a_value_the_scenario_cannot_use_fails_before_any_episode(default_settings, tmp_path):
    from drivelab.commands.evaluate import evaluate

    settings = {**default_settings, "env_overrides": {"intersection": {"turn": "up"}}}
    with pytest.raises(
        DrivelabError,
        match="intersection does not start with eval.env_overrides.intersection.turn='up'",
    ):
        evaluate("expert", settings, ["intersection"], 1, SEED, 1, tmp_path, 0)
    assert not list(tmp_path.iterdir())  # nothing ran


def test_plain_cli_form_becomes_hydra_force_add():
    from drivelab.config.cli import plain_env_overrides

    args = [
        "agent=expert",
        "eval.env_overrides.cut_in.cut_gap=[2,6]",
        "eval.env_overrides={}",
        "+eval.env_overrides.cut_in.x=1",
        "++eval.env_overrides.cut_in.y=1",
        "~eval.env_overrides.cut_in",
        "eval.scenarios=[cut_in]",
    ]
    assert plain_env_overrides(args) == [
        "agent=expert",
        "++eval.env_overrides.cut_in.cut_gap=[2,6]",
        "++eval.env_overrides={}",
        "+eval.env_overrides.cut_in.x=1",
        "++eval.env_overrides.cut_in.y=1",
        "~eval.env_overrides.cut_in",
        "eval.scenarios=[cut_in]",
    ]


def test_result_hash_follows_the_overrides(tmp_path):
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    from drivelab.commands.pipeline import result_hash
    from drivelab.config import compose
    from drivelab.runs import config_hash

    def hashes(*overrides: str) -> tuple[str, str]:
        cfg = compose(
            [
                "scale=smoke",
                "data=synthetic",
                f"paths.root_dir={tmp_path}",
                f"paths.output_dir={tmp_path}/out",
                *overrides,
            ],
            return_hydra_config=True,
        )
        HydraConfig().set_config(cfg)  # the config's ${hydra:...} resolve as in a run,
        with open_dict(cfg):  # and, as in a run (hydra.core.utils.run_job), cfg has no hydra
            del cfg["hydra"]
        try:
            return result_hash(cfg), config_hash(cfg)
        finally:
            HydraConfig.instance().cfg = None

    (base_result, base_config), (result, config) = hashes(), hashes(*EASY_CUT_IN)
    assert result != base_result  # a changed override is a different result.json
    assert config == base_config  # the checkpoint does not depend on it


def test_reference_rows_are_cached_per_override(default_settings, tmp_path, monkeypatch):
    from dataclasses import replace

    from drivelab.commands import evaluate as ev

    calls = []

    def fake_evaluate(kind, settings, *args, **kwargs):
        calls.append(settings.get("env_overrides"))
        return {"agent": kind, "env_overrides": settings.get("env_overrides")}

    monkeypatch.setattr(ev, "evaluate", fake_evaluate)
    cfg = _cfg(f"paths.data_dir={tmp_path}")
    base = replace(ev.EvalSettings.from_config(cfg), scenarios=["cut_in"], episodes=2)
    assert base.agent() == default_settings
    harder = replace(base, env_overrides={"cut_in": {"cut_gap": [2.0, 3.0]}})
    elsewhere = replace(base, env_overrides={"overtake": {"left_vehicles": [4, 4]}})
    cache = tmp_path / "references"
    plain = ev.reference_report("expert", base, cache)
    assert (
        ev.reference_report("expert", harder, cache)["env_overrides"] == harder.env_overrides
    )  # not the cached default-traffic row
    assert ev.reference_report("expert", base, cache) == plain
    # an override of a scenario that is not evaluated changes nothing
    assert ev.reference_report("expert", elsewhere, cache) == plain
    assert calls == [{}, harder.env_overrides]
    assert len(list(cache.glob("expert-*.json"))) == 2


def test_the_evaluate_command_takes_a_reference_row_from_the_one_cache(tmp_path, monkeypatch):
    """The Makefile's study references (agent=expert eval.gifs_per_scenario=0) and the
    pipeline's rows share data_dir/references: the second asks drive nothing."""
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    from drivelab.commands import evaluate as ev
    from drivelab.config import compose

    calls = []

    def fake_evaluate(kind, settings, *args, **kwargs):
        calls.append((kind, kwargs.get("label")))
        return {"agent": kind, "overall": {"driving_score": 1.0}}

    monkeypatch.setattr(ev, "evaluate", fake_evaluate)
    monkeypatch.setattr(ev, "print_report", lambda reports: None)

    def command(run_dir, *overrides):
        cfg = compose(
            [
                "scale=smoke",
                "data=synthetic",
                f"paths.root_dir={tmp_path}",
                f"paths.output_dir={run_dir}",
                "+eval.shard=null",
                *overrides,
            ],
            config_name="evaluate",
            return_hydra_config=True,
        )
        with open_dict(cfg):
            cfg.hydra.runtime.output_dir = str(run_dir)
        HydraConfig().set_config(cfg)
        with open_dict(cfg):
            del cfg["hydra"]
        try:
            return ev.run(cfg)
        finally:
            HydraConfig.instance().cfg = None

    refs = ("agent=expert", "eval.gifs_per_scenario=0")
    first = command(tmp_path / "study_a" / "expert", *refs)
    again = command(tmp_path / "study_b" / "expert", *refs)
    assert calls == [("expert", "expert")]  # driven once, then read from the cache
    assert first == again and first["overall"] == {"driving_score": 1.0}
    assert (tmp_path / "study_b" / "expert" / "eval.json").is_file()
    assert len(list((tmp_path / "data" / "references").glob("expert-*.json"))) == 1
    command(tmp_path / "gifs", "agent=expert", "eval.gifs_per_scenario=1")
    assert len(calls) == 2  # GIFs are drawn while driving: no cache


EVAL = [
    "-m",
    "drivelab.evaluate",
    "agent=constant_velocity",
    "scale=smoke",
    "eval.scenarios=[cut_in]",
    "episodes=1",
    "workers=1",
    "eval.gifs_per_scenario=0",
]


def test_cli_records_the_overrides_in_eval_json(tmp_path, run_here):
    proc = run_here(
        [
            *EVAL,
            "eval.env_overrides.cut_in.cut_gap=[60.0,60.0]",
            "eval.env_overrides.cut_in.slow_down=[0.0,0.0]",
            f"paths.root_dir={tmp_path}",
            f"hydra.run.dir={tmp_path}/run",
        ],
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = read_json(tmp_path / "run" / "eval.json")
    assert report["env_overrides"] == {"cut_in": {"cut_gap": [60.0, 60.0], "slow_down": [0.0, 0.0]}}
    assert report["overall"]["success_rate"] == 1.0  # the easy cut-in, not the default one


def test_cli_rejects_an_unknown_key_with_status_2(tmp_path, run_here):
    proc = run_here(
        [
            *EVAL,
            "eval.env_overrides.cut_in.cut_gapp=[2.0,6.0]",
            f"paths.root_dir={tmp_path}",
            f"hydra.run.dir={tmp_path}/run",
        ],
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "scenario cut_in has no config key 'cut_gapp'" in proc.stderr
    assert "Did you mean: cut_gap" in proc.stderr and "Valid keys of cut_in" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "run" / "eval.json").exists()


def test_evaluate_checkpoint_drives_the_model_references_variants_and_open_loop(
    tmp_path, monkeypatch
):
    """evaluate_checkpoint's parts: the model's closed loop into run_dir/eval, the reference
    rows from the cache, each eval.variants entry with its planner overrides, the open loop
    of the model and of each variant."""
    from drivelab.commands import evaluate as ev

    driven = []

    def fake_evaluate(
        kind,
        settings,
        scenarios,
        episodes,
        first_seed,
        workers,
        out_dir,
        gifs,
        label=None,
        shard=None,
    ):
        driven.append((kind, settings["planner_overrides"], out_dir, gifs, label))
        tables = {
            "overall": {"driving_score": float(len(driven))},
            "per_scenario": {},
            "per_ability": {},
        }
        return {"agent": kind, "label": label, **tables}

    monkeypatch.setattr(ev, "evaluate", fake_evaluate)
    monkeypatch.setattr(ev, "print_report", lambda reports: None)
    monkeypatch.setattr(ev, "_variants", lambda cfg, ckpt: {"n10": {"proposals": 10}})
    monkeypatch.setattr(ev, "_openloop", lambda cfg, ckpt, overrides: {"planner": overrides})
    cfg = _cfg(
        f"paths.data_dir={tmp_path}/data",
        "eval.openloop=true",
        "eval.references=[expert,constant_velocity]",
        "eval.gifs_per_scenario=2",
    )
    report = ev.evaluate_checkpoint(cfg, tmp_path / "best.ckpt", tmp_path / "run")
    model, expert, cv, variant = driven
    assert model[0] == "checkpoint" and model[2] == tmp_path / "run" / "eval" and model[3] == 2
    assert (expert[0], expert[2], expert[3]) == ("expert", None, 0)
    assert cv[0] == "constant_velocity"
    assert variant[:4] == ("checkpoint", {"proposals": 10}, None, 0)
    assert report["overall"] == {"driving_score": 1.0} and report["ckpt"] == str(
        tmp_path / "best.ckpt"
    )
    assert set(report["references"]) == {"expert", "constant_velocity"}
    assert report["openloop"] == {"planner": {}}
    assert report["variants"]["n10"]["planner_overrides"] == {"proposals": 10}
    assert report["variants"]["n10"]["openloop"] == {"planner": {"proposals": 10}}
    assert report["variants"]["n10"]["overall"] == {"driving_score": 4.0}
    ev.evaluate_checkpoint(cfg, tmp_path / "best.ckpt", tmp_path / "run")
    assert [d[0] for d in driven[4:]] == ["checkpoint", "checkpoint"]  # references cached
