"""The world's plugin groups: scenarios, experts, rewards and metrics from installed metadata.

A fake installed distribution (``fakedist``) offers one of each; drivelab finds them with no
edit of its own, lists them without importing, and reports bad ones with their distribution.
"""

from __future__ import annotations

import json
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

from drivelab import plugins, registry
from drivelab.errors import DrivelabError, DuplicatePluginError, PluginError, UnknownPluginError
from drivelab.eval.metrics import aggregate
from drivelab.rl.envs import DrivingEnv
from drivelab.rl.observation import EnvConfigError, StateBuilder
from drivelab.rl.rewards import make_reward
from drivelab.sim import suite
from drivelab.sim.expert import make_expert
from drivelab.sim.spec import ScenarioSpec

from fakedist import fake_site  # noqa: F401

ENV_ID = "dltest/CutInCopy-v0"

#: a scenario (the built-in cut-in class under an id of its own), its expert, a reward, a metric
PLUGIN_MODULES = {
    "dltest_world/__init__.py": "",
    "dltest_world/specs.py": (
        "import pathlib\n"
        "from drivelab.sim.spec import ScenarioSpec\n"
        "pathlib.Path(__file__).with_name('imported').write_text('yes')\n"
        f"CUT_IN_COPY = ScenarioSpec(env_id={ENV_ID!r},\n"
        "    entry_point='drivelab.sim.scenarios.emergency:CutInEnv',\n"
        "    ability='emergency_brake', expert='brake_only')\n"
        "NOT_A_SPEC = {'env_id': 'x'}\n"
        "UNKNOWN_EXPERT = ScenarioSpec(env_id='dltest/Nope-v0',\n"
        "    entry_point='drivelab.sim.scenarios.emergency:CutInEnv',\n"
        "    ability='emergency_brake', expert='idmm')\n"
    ),
    "dltest_world/plug.py": (
        "import numpy as np\n"
        "from drivelab.eval.metric import Metric\n\n"
        "class BrakeOnly:\n"
        "    '''Brakes fully, straight ahead.'''\n"
        "    def reset(self, env):\n"
        "        self.steps = 0\n"
        "    def act(self, env):\n"
        "        self.steps += 1\n"
        "        return np.array([-1.0, 0.0], np.float32)\n\n"
        "class Progress:\n"
        "    '''Metres of route per policy step, times a gain.'''\n"
        "    def __init__(self, gain=1.0):\n"
        "        self.gain = gain\n"
        "    def reset(self, env):\n"
        "        self.last = env.unwrapped.route_progress()\n"
        "    def step(self, env, action, status, dt):\n"
        "        now = env.unwrapped.route_progress()\n"
        "        reward, self.last = self.gain * (now - self.last), now\n"
        "        return reward, False\n\n"
        "HALF_RC = Metric(names=('half_rc',),\n"
        "    episode=lambda s, scoring: {'half_rc': 0.5 * s['route_completion']})\n"
        "CLASH = Metric(names=('success_rate',), episode=lambda s, scoring: {'success_rate': 1})\n"
    ),
}
#: a state piece (``rl.state.speedo``) and one that takes a field the state already has
PLUGIN_MODULES["dltest_world/state.py"] = textwrap.dedent(
    """\
    import numpy as np

    class Speedo:
        '''The ego speed over a scale.'''

        def __init__(self, options, every=1):
            self.scale, self.every = float(options["scale"]), every
            self.shapes = {"speedo": (1,)}
            self.dtypes = {"speedo": np.float32}
            self.ticks = 0

        def reset(self, env):
            self.ticks = 0

        def tick(self, env):
            self.ticks += 1

        def record_action(self, action):
            pass

        def observe(self, env):
            return {"speedo": np.array([env.unwrapped.vehicle.speed / self.scale], np.float32)}

    class Clash(Speedo):
        def __init__(self, options, every=1):
            super().__init__({"scale": 1.0}, every)
            self.shapes = {"goal": (1,)}
    """
)
ENTRY_POINTS = {
    registry.SCENARIOS: {"cut_in_copy": "dltest_world.specs:CUT_IN_COPY"},
    registry.EXPERTS: {"brake_only": "dltest_world.plug:BrakeOnly"},
    registry.REWARDS: {"progress": "dltest_world.plug:Progress"},
    registry.METRICS: {"half_rc": "dltest_world.plug:HALF_RC"},
    registry.STATES: {"speedo": "dltest_world.state:Speedo", "clash": "dltest_world.state:Clash"},
}


@pytest.fixture
def world(fake_site):  # noqa: F811
    """The fake distribution installed; its gymnasium id unregistered afterwards."""
    root = fake_site("dltest-world", "0.2", ENTRY_POINTS, PLUGIN_MODULES)
    try:
        yield root
    finally:
        gym.registry.pop(ENV_ID, None)


def summary(**facts) -> dict:
    base = dict(
        scenario="cut_in_copy",
        ability="emergency_brake",
        route_completion=1.0,
        success=True,
        crashed=False,
        hit_static=False,
        off_road_steps=0,
        red_light=0,
        speeding_steps=0,
        timed_out=False,
        steps=100,
        reward=1.0,
        wall_time=0.1,
    )
    return {**base, **facts}


def test_the_groups_are_registry_groups():
    for group in ("scenarios", "experts", "rewards", "states", "metrics"):
        assert f"drivelab.{group}" in registry.GROUPS


def test_builtin_suite_comes_from_drivelabs_own_entry_points():
    offered = {e.name: e.distribution for e in registry.entries(registry.SCENARIOS)}
    nine = [
        "ramp_merge",
        "main_road_merge",
        "overtake",
        "hard_brake",
        "cut_in",
        "intersection",
        "roundabout",
        "traffic_light",
        "speed_limit",
    ]
    assert {offered[n] for n in nine} == {"drivelab"}
    assert suite.suite_names() == nine  # the suite's order: ScenarioSpec.order
    assert {"idm", "search"} <= set(registry.available(registry.EXPERTS))
    assert all(suite.SCENARIOS[n].expert in ("idm", "search") for n in nine)


def test_a_scenario_plugin_is_listed_from_metadata_and_joins_the_suite(world):
    marker = world / "dltest_world" / "imported"
    assert "cut_in_copy" in suite.SCENARIOS and not marker.exists()  # metadata only
    assert "dltest_world.specs" not in sys.modules
    spec = suite.SCENARIOS["cut_in_copy"]
    assert marker.exists() and isinstance(spec, ScenarioSpec)
    names = suite.suite_names()
    assert names[-1] == "cut_in_copy"  # order 1000: after the built-in nine
    assert "cut_in_copy" in suite.by_ability()["emergency_brake"]

    env = suite.make_env("cut_in_copy", render=False)
    try:
        assert env.spec.id == ENV_ID and gym.registry[ENV_ID].entry_point == spec.entry_point
        env.reset(seed=0)
        expert = make_expert(env)  # the spec's expert, not the class's expert_kind ("idm")
        assert type(expert).__name__ == "BrakeOnly"
        expert.reset(env)
        np.testing.assert_array_equal(expert.act(env), [-1.0, 0.0])
    finally:
        env.close()


def test_plugins_table_lists_the_new_groups(world, capsys):
    rows = {(r["group"], r["name"]): r for r in plugins.rows()}
    row = rows[(registry.SCENARIOS, "cut_in_copy")]
    assert row["distribution"] == "dltest-world" and row["error"] is None
    assert row["doc"] == f"emergency_brake, expert brake_only, default suite: {ENV_ID}"
    assert rows[(registry.EXPERTS, "brake_only")]["doc"] == "Brakes fully, straight ahead."
    assert rows[(registry.REWARDS, "progress")]["distribution"] == "dltest-world"
    assert "half_rc" in rows[(registry.METRICS, "half_rc")]["doc"]
    assert plugins.main(["--json", "--group", registry.SCENARIOS]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert {r["group"] for r in listed} == {registry.SCENARIOS}
    assert "cut_in_copy" in {r["name"] for r in listed}


def test_a_reward_plugin_is_what_rl_reward_kind_names(world):
    reward = make_reward({"kind": "progress", "gain": 2.0})
    assert type(reward).__name__ == "Progress" and reward.gain == 2.0
    env = suite.make_env("overtake", render=False)
    try:
        env.reset(seed=0)
        reward.reset(env)
        _, _, _, _, info = env.step(np.array([1.0, 0.0], np.float32))
        r, stop = reward.step(env, [1.0, 0.0], info["drivelab"], 0.1)
    finally:
        env.close()
    assert r > 0 and stop is False
    with pytest.raises(EnvConfigError, match=r"unknown keys \['gian'\]"):
        make_reward({"kind": "progress", "gian": 2.0})
    with pytest.raises(EnvConfigError, match="Did you mean: progress") as info:
        make_reward({"kind": "progres"})
    assert "progress (dltest-world)" in str(info.value)


def test_a_state_piece_plugin_is_what_an_rl_state_key_names(world):
    env = DrivingEnv(["overtake"], action_repeat=2, state={"speedo": {"scale": 20.0}})
    try:
        obs, _ = env.reset(seed=0)
        assert env.observation_space["speedo"].shape == (1,)
        speed = env.env.unwrapped.vehicle.speed
        np.testing.assert_allclose(obs["speedo"], [speed / 20.0], rtol=1e-6)
        env.step(np.zeros(2, np.float32))
        assert env.state.pieces["speedo"].ticks == 2  # one per control step
    finally:
        env.close()
    assert "speedo" not in StateBuilder.from_config({"speedo": None}).shapes  # None: off
    with pytest.raises(EnvConfigError, match=r"unknown keys \['sppedo'\].*'speedo'"):
        StateBuilder.from_config({"sppedo": {"scale": 1.0}})
    with pytest.raises(EnvConfigError, match=r"rl.state.clash adds fields \['goal'\]"):
        StateBuilder.from_config({"clash": {}})


def test_a_metric_plugin_is_a_column_of_every_table(world):
    report = aggregate([summary(), summary(route_completion=0.5, success=False)])
    assert report["overall"]["half_rc"] == pytest.approx(0.375)
    assert report["per_scenario"]["cut_in_copy"]["half_rc"] == pytest.approx(0.375)
    assert report["per_ability"]["emergency_brake"]["half_rc"] == pytest.approx(0.375)


def test_a_metric_may_not_take_a_builtin_name(fake_site):  # noqa: F811
    fake_site("dltest-clash", "1.0", {registry.METRICS: {"clash": "dltest_world.plug:CLASH"}})
    fake_site("dltest-world", "0.2", {}, PLUGIN_MODULES)
    with pytest.raises(PluginError, match=r"\['success_rate'\] are built into"):
        aggregate([summary()])


def test_unknown_scenario_lists_the_installed_ones_with_close_matches():
    with pytest.raises(UnknownPluginError) as info:
        suite.make_env("cut_inn")
    msg = str(info.value)
    assert "Did you mean: cut_in" in msg and "speed_limit (drivelab)" in msg


@pytest.mark.parametrize(
    "value, match",
    [
        ("dltest_world.specs:NOT_A_SPEC", "is a dict, not a drivelab.sim.spec.ScenarioSpec"),
        ("dltest_world.specs:UNKNOWN_EXPERT", "expert 'idmm'.*Did you mean: idm"),
        ("dltest_world.missing:SPEC", "failed to import"),
    ],
)
def test_a_bad_scenario_entry_names_its_distribution(fake_site, value, match):  # noqa: F811
    fake_site("dltest-bad", "0.1", {registry.SCENARIOS: {"bad": value}}, PLUGIN_MODULES)
    with pytest.raises(PluginError, match=match) as info:
        suite.SCENARIOS["bad"]
    assert "dltest-bad" in str(info.value)
    assert suite.SCENARIOS["cut_in"].ability == "emergency_brake"  # the others still load


def test_two_distributions_offering_a_scenario_name(fake_site):  # noqa: F811
    fake_site("dltest-twin", "1.0", {registry.SCENARIOS: {"overtake": "x:Y"}})
    with pytest.raises(DuplicatePluginError, match="dltest-twin.*|drivelab.*dltest-twin"):
        suite.SCENARIOS["overtake"]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"ability": "flying"}, "ability='flying' is not one of"),
        ({"env_id": "CutIn"}, "not a gymnasium id"),
        ({"entry_point": "emergency.CutInEnv"}, "package.module:Class"),
    ],
)
def test_scenario_spec_checks_its_fields(kwargs, match):
    fields = {"env_id": "a/B-v0", "entry_point": "m:C", "ability": "give_way", "expert": "idm"}
    fields.update(kwargs)
    with pytest.raises(DrivelabError, match=match):
        ScenarioSpec(**fields)


def test_gymnasium_ids_keep_working():
    suite.register_envs()
    env = gym.make("drivelab/Overtake-v0")
    try:
        assert type(env.unwrapped).__name__ == "OvertakeEnv"
    finally:
        env.close()
