"""Structured-config schemas (typed dataclasses) for drivelab's core config groups.

Each YAML of a core group starts its defaults list with ``/drivelab_schema/<name>@_here_``,
so Hydra merges the YAML onto the dataclass and rejects a value of the wrong type
(``trainer.max_epochs=abc``) or, for the closed groups, a key the schema does not define,
while composing: before any task starts. The schemas hold no values (every field is
``MISSING``): the YAML files stay the one place for defaults, and a config composes to the
same keys and values as without them (the config hashes of finished runs stay valid).

Ranges (``episodes_per_scenario >= 1``, ``workers >= 1``) are not types: they live in
:mod:`drivelab.config.checks`. Plugin nodes (``model.encoder`` / ``temporal`` / ``planner``,
``model.losses``, ``eval.reference_planner``) stay open: a plugin checks its own arguments
against its signature (:func:`drivelab.compose.check_arguments`). The top-level keys
(``seed``, ``workers``, ``episodes``) have no schema, since experiments, sweeps and plugins
add top-level keys of their own; :mod:`drivelab.config.checks` checks their types and ranges.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING, DictConfig, OmegaConf

#: the ConfigStore group the YAMLs name in their defaults lists
GROUP = "drivelab_schema"


def _missing() -> Any:
    return field(default=MISSING)


@dataclass
class TrainerSchema:
    """conf/trainer/: the keys drivelab's YAMLs set. Open: any other ``lightning.Trainer``
    argument may be added (scale=small adds ``val_check_interval``); a misspelt one is
    caught by the signature check of :mod:`drivelab.config.checks`."""

    _target_: str = _missing()
    accelerator: str = _missing()
    devices: Any = _missing()  # int, "auto" or a list of device ids
    max_epochs: int | None = _missing()
    max_steps: int = _missing()
    deterministic: Any = _missing()  # bool or "warn"
    gradient_clip_val: float | None = _missing()
    log_every_n_steps: int = _missing()
    num_sanity_val_steps: int = _missing()
    enable_model_summary: bool = _missing()


@dataclass
class SpecSchema:
    """``data.spec``: the widths the model YAMLs interpolate."""

    image_channels: int = _missing()
    image_size: Any = _missing()  # an int (square) or [height, width]
    ego_dim: int = _missing()
    goal_dim: int = _missing()
    horizon: int = _missing()
    history: int = _missing()
    stride: int = _missing()


@dataclass
class SpecWithInputsSchema(SpecSchema):
    """``data.spec`` of on-disk data: also the ego measurements the model sees."""

    ego_inputs: list[str] = _missing()


@dataclass
class FrontSpecSchema(SpecWithInputsSchema):
    """``data.spec`` of conf/data/expert_front.yaml: the model's image is a camera's field."""

    sensor: str = _missing()


@dataclass
class ChunksSchema:
    length: int | None = _missing()
    step: int | None = _missing()


@dataclass
class ExpertDataSchema:
    """conf/data/expert.yaml (``source`` is the EpisodeSource node: checked by signature)."""

    _target_: str = _missing()
    batch_size: int = _missing()
    num_workers: int = _missing()
    batching: str = _missing()
    chunks: ChunksSchema = _missing()
    seed: int = _missing()
    root: str | None = _missing()
    spec: SpecWithInputsSchema = _missing()
    source: Any = _missing()


@dataclass
class ExpertFrontDataSchema(ExpertDataSchema):
    """conf/data/expert_front.yaml: expert data whose model image is another camera's."""

    spec: FrontSpecSchema = _missing()


@dataclass
class SyntheticDataSchema:
    """conf/data/synthetic.yaml."""

    _target_: str = _missing()
    batch_size: int = _missing()
    num_workers: int = _missing()
    batching: str = _missing()
    seed: int = _missing()
    spec: SpecSchema = _missing()
    source: Any = _missing()


@dataclass
class MixtureDataSchema:
    """conf/data/mixture.yaml (``source`` holds the per-source datasets)."""

    _target_: str = _missing()
    batch_size: int = _missing()
    num_workers: int = _missing()
    batching: str = _missing()
    seed: int = _missing()
    root: str | None = _missing()
    spec: SpecWithInputsSchema = _missing()
    source: Any = _missing()


@dataclass
class RecorderSchema:
    image_size: Any = _missing()
    neighbours: int = _missing()


@dataclass
class NoiseSchema:
    episode_fraction: float = _missing()
    start_prob: float = _missing()
    min_steps: int = _missing()
    max_steps: int = _missing()
    steer: float = _missing()
    accel: float = _missing()


@dataclass
class CollectSchema:
    """conf/collect/default.yaml (``+collect.camera...`` adds the optional camera)."""

    scenarios: list[str] | None = _missing()
    episodes_per_scenario: int = _missing()
    first_seed: int = _missing()
    in_pipeline: bool = _missing()
    val_fraction: float = _missing()
    recorder: RecorderSchema = _missing()
    noise: NoiseSchema = _missing()


@dataclass
class FrontCollectSchema(CollectSchema):
    """conf/collect/front.yaml: the sensors recorded and the front camera's arguments."""

    sensors: list[str] = _missing()
    front: dict[str, Any] = _missing()  # drivelab.sim.camera.FrontCamera's keyword arguments


@dataclass
class EvalSchema:
    """conf/eval/default.yaml (``reference_planner`` is a plugin node: open)."""

    scenarios: list[str] | None = _missing()
    episodes_per_scenario: int = _missing()
    first_seed: int = _missing()
    gifs_per_scenario: int = _missing()
    references: Any = _missing()  # a list of agents, true or false
    plan_every: int = _missing()
    batch_envs: int = _missing()
    env_overrides: dict[str, Any] = _missing()
    closed_loop: bool = _missing()
    openloop: bool = _missing()
    variants: dict[str, Any] = _missing()
    planner_overrides: dict[str, Any] = _missing()
    reference_planner: Any = _missing()


@dataclass
class ControllerSchema:
    """conf/controller/pid.yaml."""

    long_kp: float = _missing()
    long_ki: float = _missing()
    long_kd: float = _missing()
    lat_kp: float = _missing()
    lat_ki: float = _missing()
    lat_kd: float = _missing()
    buffer: int = _missing()
    max_throttle: float = _missing()
    max_brake: float = _missing()
    brake_speed: float = _missing()
    brake_ratio: float = _missing()
    aim_distance_slow: float = _missing()
    aim_distance_fast: float = _missing()
    aim_speed_threshold: float = _missing()
    waypoint_dt: float = _missing()
    control_dt: float = _missing()
    stand_speed: float = _missing()


@dataclass
class PathsSchema:
    root_dir: str = _missing()
    data_dir: str = _missing()
    log_dir: str = _missing()
    output_dir: str | None = _missing()


@dataclass
class FpsSchema:
    warmup: int = _missing()
    min_iters: int = _missing()
    min_seconds: float = _missing()


@dataclass
class SpeedScaleSchema:
    speed_low: float = _missing()
    speed_high: float = _missing()
    scale_low: float = _missing()
    scale_high: float = _missing()


@dataclass
class TrustRegionSchema:
    references: str | None = _missing()
    compute_references: bool = _missing()
    lateral: list[float] = _missing()
    longitudinal: list[float] = _missing()
    speed_scale: SpeedScaleSchema = _missing()
    decay: float = _missing()
    floor: float = _missing()


@dataclass
class OpenloopSchema:
    """The ``openloop`` node of conf/openloop.yaml."""

    batch_size: int = _missing()
    max_windows: int | None = _missing()
    window_stride: int = _missing()
    num_workers: int = _missing()
    device: str = _missing()
    ego_length: float = _missing()
    ego_width: float = _missing()
    fps: FpsSchema = _missing()
    trust_region: TrustRegionSchema = _missing()


@dataclass
class QualitySchema:
    logged: float = _missing()
    min: float = _missing()
    max: float = _missing()
    red_light: float = _missing()
    speeding: float = _missing()


@dataclass
class RatersSchema:
    """The ``raters`` node of conf/raters.yaml."""

    every: int = _missing()
    speeds: list[float] | None = _missing()
    lane_shifts: list[int] = _missing()
    quality: QualitySchema = _missing()
    safety_steps: int = _missing()
    duplicate_m: float = _missing()
    pose_tolerance_m: float = _missing()


#: schema name (``/drivelab_schema/<name>``) -> (dataclass, open to keys it does not define)
SCHEMAS: dict[str, tuple[type, bool]] = {
    "trainer": (TrainerSchema, True),
    "data_expert": (ExpertDataSchema, False),
    "data_expert_front": (ExpertFrontDataSchema, False),
    "data_synthetic": (SyntheticDataSchema, False),
    "data_mixture": (MixtureDataSchema, False),
    "collect": (CollectSchema, False),
    "collect_front": (FrontCollectSchema, False),
    "eval": (EvalSchema, False),
    "controller": (ControllerSchema, False),
    "paths": (PathsSchema, False),
    "openloop": (OpenloopSchema, False),
    "raters": (RatersSchema, False),
}


def schema_node(name: str) -> DictConfig:
    """The schema as a config node; an open one takes keys it does not define (untyped)."""
    cls, is_open = SCHEMAS[name]
    node = OmegaConf.structured(cls)
    if is_open:
        OmegaConf.set_struct(node, False)
    return node


def register() -> None:
    """Store every schema in Hydra's ConfigStore (idempotent; before any composition)."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    for name in SCHEMAS:
        store.store(group=GROUP, name=name, node=schema_node(name), provider="drivelab")


def describe_type(schema: Any, key: str) -> str | None:
    """``key``'s type in the ``schema`` dataclass in words ("null or an integer"); None when
    ``schema`` is no schema of this module or has no such typed field."""
    import typing

    if not isinstance(schema, type) or schema.__module__ != __name__:
        return None
    hint = typing.get_type_hints(schema).get(key)
    return None if hint is None or hint is Any else _words(hint)


def _words(hint: Any) -> str:
    import typing

    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if len(args) < len(typing.get_args(hint)):  # Optional[...]
        return f"null or {_words(args[0])}" if len(args) == 1 else "null or a value"
    origin = typing.get_origin(hint)
    if origin is list:
        return f"a list of {_words(typing.get_args(hint)[0]).split(' ', 1)[-1]}s"
    if origin is dict:
        return "a mapping"
    names = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}
    if hint in names:
        return names[hint]
    return "a mapping" if isinstance(hint, type) else str(hint)
