"""The scenario suite standing in for Bench2Drive's five abilities (TEX-Drive Table 2).

Each scenario is a gymnasium env registered as ``drivelab/<Name>-v0`` (see
:func:`register_envs`, also exposed through the ``gymnasium.envs`` entry point) and
listed here with its ability and the kind of expert that drives it.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivelab.sim.base import ABILITIES


@dataclass(frozen=True)
class ScenarioSpec:
    name: str  # short name used in configs and reports
    env_id: str  # gymnasium id
    entry_point: str  # "module:Class"
    ability: str  # one of ABILITIES
    expert: str  # "idm" | "search"


_S = "drivelab.sim.scenarios"
SCENARIOS: dict[str, ScenarioSpec] = {
    s.name: s
    for s in (
        ScenarioSpec("ramp_merge", "drivelab/RampMerge-v0", f"{_S}.merging:RampMergeEnv",
                     "merging", "search"),
        ScenarioSpec("main_road_merge", "drivelab/MainRoadMerge-v0",
                     f"{_S}.merging:MainRoadMergeEnv", "merging", "idm"),
        ScenarioSpec("overtake", "drivelab/Overtake-v0", f"{_S}.overtaking:OvertakeEnv",
                     "overtaking", "idm"),
        ScenarioSpec("hard_brake", "drivelab/HardBrake-v0", f"{_S}.emergency:HardBrakeEnv",
                     "emergency_brake", "idm"),
        ScenarioSpec("cut_in", "drivelab/CutIn-v0", f"{_S}.emergency:CutInEnv",
                     "emergency_brake", "idm"),
        ScenarioSpec("intersection", "drivelab/Intersection-v0",
                     f"{_S}.give_way:IntersectionEnv", "give_way", "search"),
        ScenarioSpec("roundabout", "drivelab/Roundabout-v0", f"{_S}.give_way:RoundaboutEnv",
                     "give_way", "search"),
        ScenarioSpec("traffic_light", "drivelab/TrafficLight-v0",
                     f"{_S}.traffic_sign:TrafficLightEnv", "traffic_sign", "search"),
        ScenarioSpec("speed_limit", "drivelab/SpeedLimit-v0",
                     f"{_S}.traffic_sign:SpeedLimitEnv", "traffic_sign", "idm"),
    )
}
assert all(s.ability in ABILITIES for s in SCENARIOS.values())


def register_envs() -> None:
    """Register every scenario with gymnasium (idempotent); ids ``drivelab/<Name>-v0``."""
    import gymnasium as gym

    for spec in SCENARIOS.values():
        if spec.env_id not in gym.registry:
            gym.register(id=spec.env_id, entry_point=spec.entry_point)


def by_ability() -> dict[str, list[str]]:
    """ability -> scenario names, in ABILITIES order."""
    return {a: [s.name for s in SCENARIOS.values() if s.ability == a] for a in ABILITIES}


def make_env(name: str, config: dict | None = None, render: bool = True):
    """``gym.make`` one scenario by short name (rgb rendering on for the recorder)."""
    import gymnasium as gym

    if name not in SCENARIOS:
        import difflib

        close = difflib.get_close_matches(name, list(SCENARIOS), n=3)
        raise ValueError(
            f"Unknown scenario '{name}'."
            + (f" Did you mean: {', '.join(close)}?" if close else "")
            + f" Scenarios: {', '.join(SCENARIOS)}."
        )
    register_envs()
    _quiet_sdl()
    kwargs = {"render_mode": "rgb_array"} if render else {}
    if config:
        kwargs["config"] = dict(config)
    return gym.make(SCENARIOS[name].env_id, **kwargs)


def _quiet_sdl() -> None:
    """Give SDL a private runtime dir (headless machines have none; SDL prints an error)."""
    import os
    import tempfile

    if not os.environ.get("XDG_RUNTIME_DIR"):
        path = os.path.join(tempfile.gettempdir(), f"drivelab-xdg-{os.getuid()}")
        os.makedirs(path, mode=0o700, exist_ok=True)
        os.environ["XDG_RUNTIME_DIR"] = path
