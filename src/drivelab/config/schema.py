"""Structured-config schemas (typed dataclasses): the one place where a config key's type,
default and range are defined.

* **type**: each YAML of a core group starts its defaults list with
  ``/drivelab_schema/<name>@_here_``, so Hydra merges the YAML onto the dataclass and rejects
  a value of the wrong type (``trainer.max_epochs=abc``) or, for the closed groups, a key the
  schema does not define, while composing: before any task starts.
* **default**: a field's default is the value every option of its group shares (the data
  options' ``_target_``, ``seed`` and ``spec`` widths); a YAML then states only what its
  option picks. A key that one YAML sets (the PID gains of conf/controller/pid.yaml, the eval
  settings of conf/eval/default.yaml) is ``MISSING`` here and its value lives in that YAML,
  with its comment: every key has one place for its value.
* **range**: a field's ``metadata["range"]`` (:class:`Ints`, :class:`Numbers`,
  :class:`Choices`, ...) says what its value must be beyond its type
  (``episodes_per_scenario >= 1``); :func:`range_rules` lists them and
  :mod:`drivelab.config.checks` checks them on the composed config.

Plugin nodes (``model.encoder`` / ``temporal`` / ``planner``, ``model.losses``,
``eval.reference_planner``) stay open: a plugin checks its own arguments against its
signature (:func:`drivelab.compose.check_arguments`). The top-level keys and
``model.optimizer`` have check-only schemas (:class:`RootSchema`, :class:`OptimizerSchema`:
not given to Hydra, since experiments, sweeps and plugins add top-level keys and model nodes
of their own); their types and ranges are checked by :mod:`drivelab.config.checks`.
"""

from __future__ import annotations

import importlib
import math
import typing
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

#: the ConfigStore group the YAMLs name in their defaults lists
GROUP = "drivelab_schema"


# --------------------------------------------------------------------------- ranges


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


@dataclass(frozen=True)
class Ints:
    """An integer ``>= lo``; ``null``: or null (a string: what null means); ``also``: other
    values allowed, with what they mean (``{-1: "no limit"}`` as pairs); ``note``: what the
    number counts, in the message."""

    lo: int
    null: bool | str = False  # a string: what null means
    also: tuple[tuple[int, str], ...] = ()
    note: str = ""
    hi: int | None = None  # and <= hi

    def ok(self, v: Any) -> bool:
        return (bool(self.null) and v is None) or (
            _is_int(v)
            and ((v >= self.lo and (self.hi is None or v <= self.hi)) or v in dict(self.also))
        )

    def want(self) -> str:
        bounds = f">= {self.lo}" if self.hi is None else f"in [{self.lo}, {self.hi}]"
        base = f"an integer {bounds}" + (f" ({self.note})" if self.note else "")
        first = [f"null ({self.null})" if isinstance(self.null, str) else "null"] * bool(self.null)
        first += [f"{v} ({meaning})" for v, meaning in self.also]
        return f"{', '.join(first)} or {base}" if first else base


@dataclass(frozen=True)
class Numbers:
    """A finite number in ``[lo, hi]`` (either end open or absent); ``null``: or null;
    ``words``: the message's own wording, where the bounds alone do not say it."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    null: bool = False
    words: str = ""

    def ok(self, v: Any) -> bool:
        if self.null and v is None:
            return True
        if not _is_num(v):
            return False
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        return not (self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi))

    def want(self) -> str:
        if self.words:
            return self.words
        if self.lo is not None and self.hi is not None:
            text = (
                f"a number in {'(' if self.lo_open else '['}{self.lo:g}, "
                f"{self.hi:g}{')' if self.hi_open else ']'}"
            )
        elif self.lo is not None:
            text = f"a number {'>' if self.lo_open else '>='} {self.lo:g}"
        else:
            text = "a number"
        return f"null or {text}" if self.null else text


@dataclass(frozen=True)
class Choices:
    """One of ``values``, or of the tuple ``source`` names (``"module:NAME"``: the list lives
    with the code that reads the key, imported when checked); ``words``: the message's own
    wording (``"cosine or constant"`` for a list with aliases)."""

    values: tuple[Any, ...] = ()
    source: str = ""
    words: str = ""

    def choices(self) -> tuple[Any, ...]:
        if not self.source:
            return self.values
        module, _, name = self.source.partition(":")
        # imported when checked: the lists live in the data and training layers (torch)
        return tuple(getattr(importlib.import_module(module), name))

    def ok(self, v: Any) -> bool:
        return v in self.choices()

    def want(self) -> str:
        return self.words or f"one of {', '.join(str(c) for c in self.choices())}"


@dataclass(frozen=True)
class Flag:
    """true or false."""

    def ok(self, v: Any) -> bool:
        return isinstance(v, bool)

    def want(self) -> str:
        return "true or false"


@dataclass(frozen=True)
class ImageSize:
    """An integer >= 1 (square) or ``[height, width]``."""

    def ok(self, v: Any) -> bool:
        if _is_int(v):
            return v >= 1
        return (
            isinstance(v, (list, tuple)) and len(v) == 2 and all(_is_int(x) and x >= 1 for x in v)
        )

    def want(self) -> str:
        return "an integer >= 1 or [height, width]"


@dataclass(frozen=True)
class Each:
    """A list whose every item is in ``item`` (``size``: exactly that many items; ``null``:
    or null, a string: what null means)."""

    item: Ints | Numbers
    size: int | None = None
    null: bool | str = False

    def ok(self, v: Any) -> bool:
        if bool(self.null) and v is None:
            return True
        return (
            isinstance(v, (list, tuple))
            and (self.size is None or len(v) == self.size)
            and all(self.item.ok(x) for x in v)
        )

    def want(self) -> str:
        what = self.item.want().split(" ", 1)[-1]  # "an integer >= 1" -> "integer >= 1"
        count = f"{self.size} " if self.size is not None else ""
        base = f"a list of {count}items, each {('a ' if what[0] not in 'aeiou' else 'an ') + what}"
        first = f"null ({self.null})" if isinstance(self.null, str) else "null"
        return f"{first} or {base}" if self.null else base


Range = Ints | Numbers | Choices | Flag | ImageSize | Each


def key(
    rng: Range | None = None,
    default: Any = MISSING,
    *,
    section: str = "",
    keys: type | None = None,
) -> Any:
    """A schema field: its range ``rng``, its ``default`` (``MISSING``: the group's YAML sets
    it; a schema class: a node of that schema's defaults; a list or dict is copied per
    instance), the ``section`` of the checks it belongs to (default: the top-level node it
    sits in, ``root`` for a top-level key) and, for an open node (``Any``), the check-only
    schema of the ``keys`` it may hold."""
    metadata = {"range": rng, "section": section, "keys": keys}
    if isinstance(default, type) and is_dataclass(default):  # a node of its own defaults
        return field(default_factory=default, metadata=metadata)
    if isinstance(default, (list, dict)):
        value = default
        return field(default_factory=lambda: type(value)(value), metadata=metadata)
    return field(default=default, metadata=metadata)


INT0, INT1 = Ints(0), Ints(1)
INT1_OR_NULL = Ints(1, null=True)
UNIT = Numbers(0, 1)
NON_NEGATIVE, POSITIVE = Numbers(0), Numbers(0, lo_open=True)
NO_LIMIT = ((-1, "no limit"),)


# --------------------------------------------------------------------------- the schemas


@dataclass
class RootSchema:
    """The top-level keys drivelab reads (check-only: experiments, sweeps and plugins add
    top-level keys of their own). Their values: conf/train.yaml, conf/rl.yaml,
    conf/evaluate.yaml."""

    seed: int = key(INT0)
    workers: int = key(Ints(1, note="worker processes for collection and evaluation"))
    windows_budget: int | None = key(INT1_OR_NULL)
    torch_threads: int | None = key(INT1_OR_NULL)
    resume: bool = key(Flag())
    episodes: int | None = key(
        Ints(1, null="eval.episodes_per_scenario", note="episodes per scenario"),
        section="evaluate",
    )


@dataclass
class TrainerSchema:
    """conf/trainer/: the keys drivelab's YAMLs set. Open: any other ``lightning.Trainer``
    argument may be added (scale=small adds ``val_check_interval``); a misspelt one is
    caught by the signature check of :mod:`drivelab.config.checks`."""

    _target_: str = key()
    accelerator: str = key()
    devices: Any = key()  # int, "auto" or a list of device ids
    max_epochs: int | None = key(Ints(1, null=True, also=NO_LIMIT))
    max_steps: int = key(Ints(1, also=NO_LIMIT))
    deterministic: Any = key()  # bool or "warn"
    gradient_clip_val: float | None = key(Numbers(0, null=True))
    precision: Any = key(Choices(source="drivelab.training.precision:PRECISIONS"))
    log_every_n_steps: int = key(INT1)
    num_sanity_val_steps: int = key(Ints(-1))
    enable_model_summary: bool = key()


@dataclass
class SpecSchema:
    """``data.spec``: the widths the model YAMLs interpolate, the same for every data option
    (checked against a dataset's manifest.json, or what a source yields)."""

    image_channels: int = key(INT1, 3)
    image_size: Any = key(ImageSize(), 64)  # an int (square) or [height, width]
    ego_dim: int = key(INT1, 5)  # speed, heading, steering, acceleration, lateral offset
    goal_dim: int = key(INT1, 5)  # command one-hot (left, straight, right) + goal (x, y)
    horizon: int = key(INT1, 4)  # future waypoints at 2 Hz (TEX-Drive Sec. 4.1)
    history: int = key(Ints(0, note="K1 history frames"), 4)  # K1 history frames per window
    stride: int = key(INT1, 5)  # one history frame every `stride` control steps


@dataclass
class SpecWithInputsSchema(SpecSchema):
    """``data.spec`` of on-disk data: also the ego measurements the model sees; the others
    are zeroed (drivelab.schema.ego_weights). All five: speed, heading, steering,
    acceleration, lateral_offset."""

    ego_inputs: list[str] = key(default=["speed", "acceleration"])


@dataclass
class FrontSpecSchema(SpecWithInputsSchema):
    """``data.spec`` of conf/data/expert_front.yaml: the model's image is a camera's field."""

    sensor: str = key()


@dataclass
class ChunksSchema:
    length: int | None = key(INT1_OR_NULL)
    step: int | None = key(INT1_OR_NULL)


@dataclass
class SourceSchema:
    """The keys of ``data.source`` that the range checks know (check-only: the source is its
    ``_target_``'s node, whose arguments are checked against its signature)."""

    train_windows: int | None = key(INT1_OR_NULL)
    val_windows: int | None = key(INT1_OR_NULL)


@dataclass
class DataSchema:
    """What every conf/data/ option holds: a drivelab.data.DrivingDataModule over the
    option's ``source`` (synthetic.yaml)."""

    _target_: str = key(default="drivelab.data.DrivingDataModule")
    batch_size: int = key(INT1)  # windows per batch (the lr follows: model.optimizer.lr_scaling)
    num_workers: int = key(INT0)
    batching: str = key(Choices(source="drivelab.data.datamodule:BATCHINGS"))
    seed: int = key(INT0, "${seed}")
    spec: SpecSchema = key(default=SpecSchema)
    source: Any = key(keys=SourceSchema)


@dataclass
class OnDiskDataSchema(DataSchema):
    """Data from datasets on disk (mixture.yaml): their root and ego inputs."""

    root: str | None = key()
    spec: SpecWithInputsSchema = key(default=SpecWithInputsSchema)


@dataclass
class ExpertDataSchema(OnDiskDataSchema):
    """conf/data/expert.yaml: one dataset, served as windows or chunks."""

    chunks: ChunksSchema = key()


@dataclass
class ExpertFrontDataSchema(ExpertDataSchema):
    """conf/data/expert_front.yaml: expert data whose model image is another camera's."""

    spec: FrontSpecSchema = key(default=FrontSpecSchema)


@dataclass
class OptimizerSchema:
    """``model.optimizer`` (check-only: model nodes are open to plugins)."""

    lr: float = key(Numbers(0, words="a finite number >= 0 (0: frozen weights)"))
    weight_decay: float = key(NON_NEGATIVE)
    schedule: str | None = key(
        Choices(("cosine", "constant", "none", None), words="cosine or constant")
    )
    lr_scaling: str = key(Choices(source="drivelab.training.imitation:LR_SCALINGS"))


@dataclass
class RecorderSchema:
    image_size: Any = key(ImageSize())
    neighbours: int = key(INT0)


@dataclass
class NoiseSchema:
    episode_fraction: float = key(UNIT)
    start_prob: float = key(UNIT)
    min_steps: int = key(INT1)
    max_steps: int = key(INT1)
    steer: float = key(NON_NEGATIVE)
    accel: float = key(NON_NEGATIVE)


@dataclass
class CollectSchema:
    """conf/collect/default.yaml (``+collect.camera...`` adds the optional camera)."""

    scenarios: list[str] | None = key()
    episodes_per_scenario: int = key(INT1)
    first_seed: int = key(INT0)
    in_pipeline: bool = key()
    val_fraction: float = key(Numbers(0, 1, hi_open=True))
    recorder: RecorderSchema = key()
    noise: NoiseSchema = key()


@dataclass
class FrontCollectSchema(CollectSchema):
    """conf/collect/front.yaml: the sensors recorded and the front camera's arguments."""

    sensors: list[str] = key()
    front: dict[str, Any] = key()  # drivelab.sim.camera.FrontCamera's keyword arguments


@dataclass
class EvalSchema:
    """conf/eval/default.yaml (``reference_planner`` is a plugin node: open)."""

    scenarios: list[str] | None = key()
    episodes_per_scenario: int = key(INT1)
    first_seed: int = key(INT0)
    gifs_per_scenario: int = key(INT0)
    references: Any = key()  # a list of agents, true or false
    plan_every: int = key(Ints(1, note="control steps between planner calls"))
    batch_envs: int = key(INT1)
    env_overrides: dict[str, Any] = key()
    closed_loop: bool = key()
    openloop: bool = key()
    variants: dict[str, Any] = key()
    planner_overrides: dict[str, Any] = key()
    reference_planner: Any = key()


@dataclass
class ControllerSchema:
    """conf/controller/pid.yaml."""

    # PID gains >= 0: a negative gain steers or accelerates away from the plan
    long_kp: float = key(NON_NEGATIVE)
    long_ki: float = key(NON_NEGATIVE)
    long_kd: float = key(NON_NEGATIVE)
    lat_kp: float = key(NON_NEGATIVE)
    lat_ki: float = key(NON_NEGATIVE)
    lat_kd: float = key(NON_NEGATIVE)
    buffer: int = key(INT1)
    max_throttle: float = key(UNIT)
    max_brake: float = key(UNIT)
    brake_speed: float = key(NON_NEGATIVE)  # m/s
    # brake when planned / current speed < 1 / brake_ratio: below 1 it brakes while the plan
    # speeds up
    brake_ratio: float = key(Numbers(1))
    aim_distance_slow: float = key(POSITIVE)  # m
    aim_distance_fast: float = key(POSITIVE)  # m
    aim_speed_threshold: float = key(NON_NEGATIVE)  # m/s
    waypoint_dt: float = key(POSITIVE)
    control_dt: float = key(POSITIVE)
    stand_speed: float = key(NON_NEGATIVE)  # m/s


@dataclass
class PathsSchema:
    root_dir: str = key()
    data_dir: str = key()
    log_dir: str = key()
    output_dir: str | None = key()


@dataclass
class FpsSchema:
    warmup: int = key(INT0)
    min_iters: int = key(INT1)
    min_seconds: float = key(NON_NEGATIVE)


@dataclass
class SpeedScaleSchema:
    speed_low: float = key(NON_NEGATIVE)  # m/s
    speed_high: float = key(NON_NEGATIVE)  # m/s
    scale_low: float = key(POSITIVE)  # a threshold's multiplier: 0 would make it a point
    scale_high: float = key(POSITIVE)


@dataclass
class TrustRegionSchema:
    references: str | None = key()
    compute_references: bool = key()
    # m, at the middle and the end of the horizon (drivelab.eval.trust_region: two checkpoints)
    lateral: list[float] = key(Each(POSITIVE, size=2))
    longitudinal: list[float] = key(Each(POSITIVE, size=2))
    speed_scale: SpeedScaleSchema = key()
    decay: float = key(UNIT)  # a multiplier per threshold width outside (1: no decay)
    floor: float = key(Numbers(0, 10))  # the lowest score; scores are 0-10


@dataclass
class OpenloopSchema:
    """The ``openloop`` node of conf/openloop.yaml."""

    batch_size: int = key(INT1)
    max_windows: int | None = key(INT1_OR_NULL)
    window_stride: int = key(INT1)
    num_workers: int = key(INT0)
    device: str = key(Choices(("cpu", "cuda", "auto"), words="cpu, cuda or auto"))
    ego_length: float = key(POSITIVE)  # m
    ego_width: float = key(POSITIVE)  # m
    fps: FpsSchema = key()
    trust_region: TrustRegionSchema = key()


@dataclass
class QualitySchema:
    # scores on the trust-region score's 0-10 scale; the penalties are subtracted (>= 0)
    logged: float = key(Numbers(0, 10))
    min: float = key(Numbers(0, 10))
    max: float = key(Numbers(0, 10))
    red_light: float = key(NON_NEGATIVE)
    speeding: float = key(NON_NEGATIVE)


@dataclass
class RatersSchema:
    """The ``raters`` node of conf/raters.yaml."""

    every: int = key(INT1)
    speeds: list[float] | None = key(Each(NON_NEGATIVE, null="the scenario's search speeds"))
    # lanes left (-) or right (+) of the ego's: the widest road (suite, plugins) has 5 lanes
    lane_shifts: list[int] = key(Each(Ints(-4, hi=4)))
    quality: QualitySchema = key()
    safety_steps: int = key(INT0)
    duplicate_m: float = key(NON_NEGATIVE)
    pose_tolerance_m: float = key(POSITIVE)


@dataclass
class RobustnessSchema:
    """The ``robustness`` node of conf/robustness.yaml (the shifts themselves: ``shifts``)."""

    expert: bool = key(Flag())
    expert_min_ds: float = key(Numbers(0, 100))  # DS (0-100) under which the table warns
    level: float = key(Numbers(0, 1, lo_open=True, hi_open=True))  # of the t-intervals


#: schema name (``/drivelab_schema/<name>``) -> (where it sits in a composed config, the
#: dataclass, open to keys it does not define)
SCHEMAS: dict[str, tuple[str, type, bool]] = {
    "trainer": ("trainer", TrainerSchema, True),
    "data_expert": ("data", ExpertDataSchema, False),
    "data_expert_front": ("data", ExpertFrontDataSchema, False),
    "data_synthetic": ("data", DataSchema, False),
    "data_mixture": ("data", OnDiskDataSchema, False),
    "collect": ("collect", CollectSchema, False),
    "collect_front": ("collect", FrontCollectSchema, False),
    "eval": ("eval", EvalSchema, False),
    "controller": ("controller", ControllerSchema, False),
    "paths": ("paths", PathsSchema, False),
    "openloop": ("openloop", OpenloopSchema, False),
    "raters": ("raters", RatersSchema, False),
    "robustness": ("robustness", RobustnessSchema, False),
}
#: the check-only schemas (not given to Hydra) and where they sit
CHECK_ONLY: tuple[tuple[str, type], ...] = (("", RootSchema), ("model.optimizer", OptimizerSchema))


def schema_node(name: str) -> DictConfig:
    """The schema as a config node; an open one takes keys it does not define (untyped)."""
    _, cls, is_open = SCHEMAS[name]
    node = OmegaConf.structured(cls)
    if is_open:
        OmegaConf.set_struct(node, False)
    return node


def register() -> None:
    """Store every schema in Hydra's ConfigStore (idempotent; before any composition)."""
    store = ConfigStore.instance()
    for name in SCHEMAS:
        store.store(group=GROUP, name=name, node=schema_node(name), provider="drivelab")


# --------------------------------------------------------------------------- range rules


@dataclass(frozen=True)
class Rule:
    """``path`` (dotted; absent in a config: not checked) must be in ``range``; ``section``:
    the part of the config a command's checks cover (drivelab.config.checks.COMMANDS)."""

    path: str
    range: Range
    section: str


def _dataclass_in(hint: Any) -> type | None:
    """The schema dataclass a field's type names (``X`` or ``X | None``), if any."""
    for candidate in (hint, *typing.get_args(hint)):
        if isinstance(candidate, type) and is_dataclass(candidate):
            return candidate
    return None


def _walk(cls: type, prefix: str) -> Iterator[tuple[str, Any]]:
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        path = f"{prefix}.{f.name}" if prefix else f.name
        yield path, f
        inner = f.metadata.get("keys") or _dataclass_in(hints[f.name])
        if inner is not None:
            yield from _walk(inner, path)


def range_rules() -> list[Rule]:
    """Every field with a range in the schemas, by its path in a composed config (the
    top-level keys first, then each schema where it sits), each path once."""
    mounts: Sequence[tuple[str, type]] = (
        CHECK_ONLY[0],
        *((mount, cls) for mount, cls, _ in SCHEMAS.values()),
        *CHECK_ONLY[1:],
    )
    rules: dict[str, Rule] = {}
    for mount, cls in mounts:
        for path, f in _walk(cls, mount):
            rng = f.metadata.get("range")
            if rng is None or path in rules:
                continue
            section = f.metadata.get("section") or (path.split(".")[0] if "." in path else "root")
            rules[path] = Rule(path, rng, section)
    return list(rules.values())


def describe_type(schema: Any, key: str) -> str | None:
    """``key``'s type in the ``schema`` dataclass in words ("null or an integer"); None when
    ``schema`` is no schema of this module or has no such typed field."""
    if not isinstance(schema, type) or schema.__module__ != __name__:
        return None
    hint = typing.get_type_hints(schema).get(key)
    return None if hint is None or hint is Any else _words(hint)


def _words(hint: Any) -> str:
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
