"""The harness of tests/test_device_discipline.py: meta as the default device, the config
that carries each registered component, its inputs, and the steps run under meta.

A component's *carrier* is the first config of the tree whose model holds it and builds: a
carrier already built in this session, the default model (``train`` or ``rl``), an
experiment of the component's own distribution that names it (those naming the most
components first), its option file swapped into the default model (``model/<kind>=<name>``),
another experiment naming it. A plugin shipping a component with an option file or an
experiment is checked without an edit here.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import OmegaConf, open_dict
from torch.overrides import TorchFunctionMode

from drivelab import registry
from drivelab.compose import example_chunk_batch
from drivelab.config import CONF_DIR, compose
from drivelab.contracts import DataSpec
from drivelab.runs import to_plain
from drivelab.schema import BEV_CHANNELS, COMMANDS, EGO_DIM

#: model-node kind -> registry group: every group whose plugins run torch code
KINDS = {
    "encoder": registry.ENCODERS,
    "temporal": registry.TEMPORAL,
    "planner": registry.PLANNERS,
    "loss": registry.LOSSES,
    "predictor": registry.PREDICTORS,
}

# --------------------------------------------------------------------------- meta


def _devices(values: Any, seen: list[bool]) -> None:
    """Mark ``seen[0]`` for a meta tensor among ``values`` (and in their lists and tuples),
    ``seen[1]`` for a tensor on another device."""
    for v in values:
        if isinstance(v, torch.Tensor):
            seen[not v.is_meta] = True
        elif isinstance(v, (list, tuple)):
            _devices(v, seen)


class _NoMixing(TorchFunctionMode):
    """A torch call with tensors on meta and on another device fails: most ops refuse that
    themselves, but indexing a CPU tensor with a meta index returns garbage (torch 2.13)."""

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        seen = [False, False]
        _devices(args, seen)
        if kwargs:
            _devices(kwargs.values(), seen)
        if seen[0] and seen[1]:
            raise RuntimeError(
                f"{getattr(func, '__name__', func)} mixes meta and CPU tensors: one of them "
                f"was made without device= (it landed on the default device, meta)"
            )
        return func(*args, **kwargs)


@contextlib.contextmanager
def meta_default() -> Iterator[None]:
    """``torch.device("meta")`` as the default device; mixed devices refused."""
    with torch.device("meta"), _NoMixing():
        yield


@contextlib.contextmanager
def hydra_of(cfg: Any) -> Iterator[None]:
    """``cfg``'s Hydra node set while its ``${hydra:...}`` interpolations resolve."""
    before = HydraConfig.instance().cfg
    HydraConfig().set_config(cfg)
    try:
        yield
    finally:
        HydraConfig.instance().cfg = before


# --------------------------------------------------------------------------- carriers


@dataclass(frozen=True)
class Carrier:
    """A config that builds a model: its overrides, the TEST DATA root
    (``paths.root_dir``) and, for a predictor, the ``drivelab.predictors`` name the RL state
    reads."""

    overrides: tuple[str, ...]
    root: str
    predictor: str | None = None

    def __str__(self) -> str:
        extra = f" + predictor {self.predictor}" if self.predictor else ""
        return f"{' '.join(self.overrides) or 'the default model'}{extra}"


@functools.cache
def conf_roots() -> dict[Path, str]:
    """Config folder -> the distribution shipping it (drivelab's own first)."""
    roots = {CONF_DIR: "drivelab"}
    for entry in registry.entries(registry.CONF):
        spec = importlib.util.find_spec(entry.value.split(":")[0])
        for loc in (spec.submodule_search_locations or []) if spec else []:
            roots[Path(loc).resolve()] = entry.distribution
    return roots


def experiments(distribution: str) -> list[tuple[str, Path]]:
    """Every ``experiment=`` option: ``distribution``'s first, then those naming the most
    components (one carrier checks them all), shallow ones first."""
    found = {
        p.relative_to(root / "experiment").with_suffix("").as_posix(): (dist, p)
        for root, dist in conf_roots().items()
        for p in (root / "experiment").rglob("*.yaml")
    }

    def key(o: str) -> tuple:
        return (found[o][0] != distribution, -coverage(found[o][1]), o.count("/"), o)

    return [(o, found[o][1]) for o in sorted(found, key=key)]


@functools.cache
def coverage(path: Path) -> int:
    """How many registered components an experiment's files name."""
    names = {n for group in KINDS.values() for n in registry.available(group)}
    return sum(mentions(path, n) for n in names)


def _included(path: Path) -> Iterator[Path]:
    """The config files ``path``'s defaults list names (absolute or relative to its group)."""
    for entry in OmegaConf.load(path).get("defaults") or []:
        pairs = [(None, entry)] if isinstance(entry, str) else list(dict(entry).items())
        for key, option in pairs:
            if not isinstance(option, str) or "${" in option or option == "_self_":
                continue
            key = None if key is None else key.removeprefix("override ").split("@")[0].strip()
            rel = option if key is None else f"{key}/{option}"
            if not rel.startswith("/"):
                here = [path.parent / f"{rel}.yaml"]
            else:
                here = [root / f"{rel[1:]}.yaml" for root in conf_roots()]
            yield from (p for p in here if p.is_file())


@functools.cache
def _text(path: Path) -> str:
    """``path`` and every file its defaults include, recursively (a cheap name filter)."""
    return "\n".join([path.read_text(), *(_text(p) for p in _included(path) if p != path)])


def mentions(path: Path, name: str) -> bool:
    return re.search(rf"(?<![\w/.-]){re.escape(name)}(?![\w/.-])", _text(path)) is not None


def candidates(kind: str, name: str, root: str) -> Iterator[Carrier]:
    """Configs that may carry the component, in the order :func:`carrier` tries them: the
    carriers built so far, the default models, the experiments of the component's
    distribution, its option file in the default model, the other experiments."""
    dist = registry.describe(KINDS[kind], name).distribution
    if kind == "predictor":  # an RL state with forecasts, the predictor built from its node
        for option, path in experiments(dist):
            if mentions(path, "predictor"):
                yield Carrier((f"experiment={option}",), root, predictor=name)
        return
    yield from [b.carrier for b in BUILT if b.carrier.root == root and not b.carrier.predictor]
    yield Carrier((), root)
    ranked = [(option, path) for option, path in experiments(dist) if mentions(path, name)]
    own = {o for o, p in ranked if conf_roots()[_root_of(p)] == dist}
    yield from (Carrier((f"experiment={o}",), root) for o, _ in ranked if o in own)
    if kind != "loss":
        option = f"model/{kind}/{name}.yaml"
        if any((r / option).is_file() for r in conf_roots()):
            yield Carrier((f"model/{kind}={name}",), root)
    yield from (Carrier((f"experiment={o}",), root) for o, _ in ranked if o not in own)


def _root_of(path: Path) -> Path:
    return next(r for r in conf_roots() if path.is_relative_to(r))


def _acts(cfg: Any) -> bool:
    planner = registry.get(registry.PLANNERS, cfg.model.planner.name)
    return getattr(planner, "produces", "waypoints") == "actions"


@functools.cache
def composed(overrides: tuple[str, ...], root: str, command: str) -> Any:
    """The command's config (``train``: imitation, ``rl``) at scale=smoke; None where it does
    not compose or its planner is the other command's."""
    try:
        cfg = compose(
            ["scale=smoke", f"paths.root_dir={root}", *overrides],
            config_name=command,
            return_hydra_config=True,
        )
    except Exception:  # noqa: BLE001 - an option of the other command
        return None
    return cfg if _acts(cfg) == (command == "rl") else None


def components(cfg: Any, carrier: Carrier) -> dict[str, set[str]]:
    """kind -> the plugin names the carrier's model holds (read without resolving the rest)."""
    model = cfg.model
    losses = model.get("losses") or []
    losses = losses.values() if OmegaConf.is_dict(losses) else losses
    out = {kind: {str(model[kind].name)} for kind in ("encoder", "temporal", "planner")}
    out["loss"] = {str(node.name) for node in losses}
    out["predictor"] = {carrier.predictor} if carrier.predictor else set()
    return out


@dataclass
class Built:
    """A carrier's config and its module, built on the CPU; its run's outcome, once run."""

    carrier: Carrier
    command: str
    cfg: Any
    module: Any
    predictor: dict[str, Any] | None = None  # the predictor's node and fit settings
    outcome: BaseException | None = None
    ran: bool = False


#: why a carrier that holds a component did not build (the failure message lists them)
REJECTED: dict[tuple[Carrier, str], str] = {}
#: the carriers built in this session, in order (a later component they hold reuses them)
BUILT: list[Built] = []


@functools.cache
def built(carrier: Carrier, command: str) -> Built | None:
    """The carrier's module, built as its command builds it (None where it does not build)."""
    cfg = composed(carrier.overrides, carrier.root, command)
    with warnings.catch_warnings(), hydra_of(cfg):
        warnings.simplefilter("ignore")
        try:
            if command == "train":
                prepare(cfg)
                found = Built(carrier, command, cfg, imitation_module(cfg))
            else:
                node = predictor_config(carrier.predictor) if carrier.predictor else None
                found = Built(carrier, command, cfg, rl_module(cfg, node), node)
        except Exception as exc:  # noqa: BLE001 - this model does not fit: the next candidate
            REJECTED[carrier, command] = f"{type(exc).__name__}: {str(exc)[:300]}"
            return None
    BUILT.append(found)
    return found


def carrier(kind: str, name: str, root: Path) -> Built:
    """The first candidate whose model holds the component and builds."""
    tried = []
    for cand in candidates(kind, name, str(root)):
        known = [b.command for b in BUILT if b.carrier == cand]  # a built one's first
        commands = ["rl"] if kind == "predictor" else dict.fromkeys([*known, "train", "rl"])
        for command in commands:
            cfg = composed(cand.overrides, cand.root, command)
            if cfg is None or name not in components(cfg, cand)[kind]:
                continue
            found = built(cand, command)
            if found is not None and (kind != "predictor" or "predictions" in found.module.shapes):
                return found
            why = REJECTED.get((cand, command), "its state reads no predictions")
            tried.append(f"{command} {cand} ({why})")
    pytest.fail(
        f"No config of the tree builds a model with {kind} '{name}' (tried: {tried or 'none'}): "
        f"ship an option file (conf/model/<kind>/<name>.yaml) or an experiment naming it in "
        f"the plugin's config folder, so that the device check (and `make train`) builds it."
    )


# --------------------------------------------------------------------------- building


def prepare(cfg: Any) -> None:
    """What the pipeline runs before training (a component's ``prepare``: the diffusion
    planner's trajectory vocabulary), from TEST DATA written where the config reads data."""
    kinds = ("encoder", "temporal", "planner")
    factories = [registry.get(KINDS[k], cfg.model[k].name) for k in kinds]
    if not any(callable(getattr(f, "prepare", None)) for f in factories):
        return
    from test_mixture import write_config_sources
    from test_shards import ids_in, write_test_dataset

    from drivelab.commands.pipeline import prepare_plugins

    if "sources" in cfg.data.source:
        write_config_sources(cfg)
    elif not (Path(cfg.data.root) / "manifest.json").is_file():
        episodes = [("test_straight", s, True, "straight", 60) for s in ids_in("train", 3)]
        episodes += [("test_straight", s, True, "straight", 60) for s in ids_in("val", 1)]
        front = cfg.data.spec.get("sensor", "topdown") == "front"
        size = cfg.data.spec.image_size
        write_test_dataset(Path(cfg.data.root), episodes, image=size, front=front)
    prepare_plugins(cfg)


def spec_of(cfg: Any) -> DataSpec:
    s = dict(to_plain(cfg.data.spec))
    size = s["image_size"]
    s["image_size"] = (size, size) if isinstance(size, int) else tuple(size)
    return DataSpec(**s)


def imitation_module(cfg: Any) -> Any:
    from drivelab.training.imitation import ImitationModule

    optimizer = {**to_plain(cfg.model.get("optimizer") or {}), "schedule": "constant"}
    return ImitationModule.from_config(to_plain(cfg.model), spec_of(cfg), optimizer)


@functools.cache
def _predictor_train() -> tuple[Path, Any]:
    """The predictors' training config (``predictor_train``, drivelab-stf's) at smoke sizes."""
    (home,) = [r for r in conf_roots() if (r / "predictor_train.yaml").is_file()]
    overrides = [f"hydra.searchpath=[file://{CONF_DIR}]", "scale=smoke"]
    return home, compose(overrides, config_name="predictor_train", config_dir=home)


def predictor_config(name: str) -> dict[str, Any]:
    """The predictor's node (its option file, ``predictor=<name>``) and fit settings."""
    home, cfg = _predictor_train()
    cfg = cfg.copy()
    with open_dict(cfg):
        cfg.predictor = OmegaConf.load(home / "predictor" / f"{name}.yaml")
    return {"node": to_plain(cfg.predictor), "fit": to_plain(cfg.fit)}


def rl_module(cfg: Any, predictor: dict[str, Any] | None) -> Any:
    from drivelab.commands.rl import rl_settings
    from drivelab.training.reinforcement import ReinforcementModule

    node = predictor["node"] if predictor else None
    return ReinforcementModule(model=to_plain(cfg.model), rl=rl_settings(cfg), predictor=node)


def loose_tensors(module: torch.nn.Module) -> list[str]:
    """Tensor attributes that are neither parameters nor buffers: ``.to(device)`` leaves them
    behind."""
    return [
        f"{path or type(module).__name__}.{key}"
        for path, sub in module.named_modules()
        for key, value in vars(sub).items()
        if torch.is_tensor(value) and not key.startswith("_")
    ]


# --------------------------------------------------------------------------- inputs

#: fields whose values lay out a batch (indices, padding): kept as the example builds them
LAYOUT = ("history_mask", "window_index", "history_index", "step", "first", "episode")


def _fill(batch: dict[str, Any], gen: torch.Generator) -> dict[str, Any]:
    """Random values in the example batch's shapes and dtypes (masks mixed, frames 0-255)."""
    out: dict[str, Any] = {}
    for key, value in batch.items():
        if isinstance(value, dict):
            out[key] = _fill(value, gen)
        elif key in LAYOUT:
            out[key] = value
        elif value.dtype == torch.bool:
            out[key] = torch.rand(value.shape, generator=gen) < 0.8
        elif value.dtype == torch.uint8:
            out[key] = torch.randint(0, 256, value.shape, generator=gen, dtype=torch.uint8)
        elif key in ("image", "history_image"):
            out[key] = torch.rand(value.shape, generator=gen)
        else:
            out[key] = torch.randn(value.shape, generator=gen)
    return out


def window_batch(spec: DataSpec, data: Any, b: int = 2) -> dict[str, Any]:
    """A window batch with every field a data source may add (drivelab.schema, the BEV, a
    mixture's source index, label flags and boxes)."""
    gen = torch.Generator().manual_seed(0)
    batch = _fill(spec.example_batch(b), gen)
    batch["history_mask"] = torch.rand(b, spec.history, generator=gen) < 0.7
    batch["waypoint_mask"] = torch.rand(b, spec.horizon, generator=gen) < 0.9
    batch["action"] = torch.randn(b, 2, generator=gen)
    batch["bev"] = torch.rand(b, len(BEV_CHANNELS), 64, 64, generator=gen)
    sources = (data.get("source") or {}).get("sources")
    if sources:  # drivelab.data.mixture's rows
        batch["source"] = torch.arange(b) % len(sources)
        for label in ("trajectory", "bev", "boxes"):
            batch[f"has_{label}"] = torch.ones(b, dtype=torch.bool)
        batch["boxes"] = torch.rand(b, 8, 5, generator=gen) * 20.0
    return batch


def chunk_batch(spec: DataSpec) -> dict[str, Any]:
    gen = torch.Generator().manual_seed(1)
    return _fill(example_chunk_batch(spec), gen)  # 2 chunks of 3 frames: history partly real


def record(spec: DataSpec, seed: int) -> dict[str, np.ndarray]:
    """One closed-loop step as the recorder gives it (drivelab.eval.agent.model_inputs)."""
    rng = np.random.default_rng(seed)
    h, w = spec.image_size
    frame = rng.integers(0, 256, (spec.image_channels, h, w), dtype=np.uint8)
    return {
        "image": frame,
        "front": frame,
        "ego": rng.normal(size=EGO_DIM).astype(np.float32) + np.float32(10.0),
        "command": np.int64(rng.integers(len(COMMANDS))),
        "goal_xy": rng.normal(size=2).astype(np.float32) * np.float32(20.0),
        "pose": np.array([seed, 0.0, 0.0], dtype=np.float64),
    }


class FakeEnvs:
    """The vector env the RL module steps (``make_vector_env``'s interface): random states of
    the module's shapes, env 0's episode ending at every step."""

    def __init__(self, shapes: dict[str, tuple[int, ...]], n: int):
        self.shapes, self.n = shapes, n
        self.rng = np.random.default_rng(0)
        self.steps = 0

    def states(self) -> dict[str, np.ndarray]:
        out = {}
        for k, s in self.shapes.items():
            if k == "bev":  # uint8 masks, as drivelab.rl.observation builds them
                out[k] = self.rng.integers(0, 256, (self.n, *s), dtype=np.uint8)
            else:
                out[k] = self.rng.normal(size=(self.n, *s)).astype(np.float32)
        return out

    def reset(self, seed: int | None = None):
        return self.states(), {}

    def step(self, actions: np.ndarray):
        assert isinstance(actions, np.ndarray) and actions.shape == (self.n, 2)
        self.steps += 1
        terminated = np.zeros(self.n, dtype=bool)
        terminated[0] = True
        final = self.states()
        info = {
            "final_obs": [{k: v[i] for k, v in final.items()} for i in range(self.n)],
            "final_info": {"success": terminated.copy(), "crashed": np.zeros(self.n, bool)},
        }
        reward = self.rng.normal(size=self.n).astype(np.float32)
        return self.states(), reward, terminated, np.zeros(self.n, dtype=bool), info

    def close(self) -> None:
        pass


# --------------------------------------------------------------------------- the runs


def imitation_steps(b: Built) -> None:
    """A training step (forward, losses, backward, optimiser step, post-update hooks) and a
    validation step on a batch of the config's batching (``data.batching``)."""
    module, spec = b.module, b.module.spec
    parts = (module.model.encoder, module.model.temporal, module.model.planner)
    needs = {r for m in (*parts, *module.losses.losses) for r in getattr(m, "requires", ())}
    recurrent = getattr(module.model.temporal, "recurrent", False)
    chunks = recurrent or "chunk" in needs or b.cfg.data.get("batching") == "chunks"
    batches = [chunk_batch(spec) if chunks else window_batch(spec, b.cfg.data)]
    learns = any(p.requires_grad for p in module.parameters())
    opt = module.configure_optimizers() if learns else None
    module.train()
    for batch in batches:
        with meta_default():
            loss = module.training_step(batch, 0)
            if opt is not None and loss.requires_grad:  # constant velocity learns nothing
                loss.backward()
                opt.step()
                opt.zero_grad(set_to_none=True)
            module.on_train_batch_end(None, batch, 0)
    module.eval()
    with torch.no_grad(), meta_default():
        for batch in batches:
            module.validation_step(batch, 0)


def agent_steps(b: Built) -> None:
    """Two closed-loop agents in lockstep (one a step behind) through a history stride and
    a few plans."""
    from drivelab.eval.agent import ModelAgent
    from drivelab.sim.control import PIDController

    module, spec = b.module, b.module.spec
    plan_every = int(b.cfg.eval.plan_every)
    if getattr(module.model.temporal, "recurrent", False) and plan_every % spec.stride:
        plan_every = spec.stride
    controller = to_plain(b.cfg.controller)
    agents = [ModelAgent(module, PIDController(**controller), plan_every) for _ in range(2)]
    with meta_default():
        ModelAgent.act_batch(agents[:1], [None], [record(spec, 0)])
        for t in range(spec.stride + plan_every + 1):
            steps = [record(spec, t), record(spec, 1000 + t)]
            for action in ModelAgent.act_batch(agents, [None, None], steps):
                assert action.shape == (2,) and np.isfinite(action).all()


def rl_steps(b: Built, monkeypatch: pytest.MonkeyPatch) -> None:
    """A warm-up step (random actions), more on the CPU until the replay holds a batch, then
    a step that acts, updates and ends an episode, and the policy agent's decisions. A
    predictor's carrier steps with random actions only (its planner's updates are its own
    case's)."""
    from drivelab.eval.agent import PolicyAgent
    from drivelab.training import reinforcement

    module = b.module
    shapes = {k: s for k, s in module.shapes.items() if k != "predictions"}
    n = int(module.rl["num_envs"])
    monkeypatch.setattr(reinforcement, "make_vector_env", lambda *a, **k: FakeEnvs(shapes, n))
    opts = module.configure_optimizers()
    monkeypatch.setattr(module, "optimizers", lambda: opts)
    monkeypatch.setattr(module, "manual_backward", lambda loss, *a, **k: loss.backward())
    module.rl.update(env_steps=10**9, learning_starts=10**9, updates_per_step=1.0 / n)
    module.train()
    module.on_train_start()
    with meta_default():  # a warm-up step: random actions
        module.training_step(None, 0)
    step = 1
    while not b.carrier.predictor and not module._ready():  # the same, on the CPU
        module.training_step(None, step)
        step += 1
    module.rl["learning_starts"] = 0 if not b.carrier.predictor else 10**9
    with meta_default():
        module.training_step(None, step)
    assert b.carrier.predictor or module.grad_updates > 0
    module.on_train_end()
    agent = PolicyAgent(module)
    state = {k: v[0] for k, v in FakeEnvs(shapes, 1).states().items()}
    with meta_default():
        for _ in range(2):
            action = agent.decide(state)
            assert action.shape == (2,) and np.isfinite(action).all()


def predictor_steps(b: Built) -> None:
    """The predictor's training loss (drivelab_stf.predictor_train; node 0's, the weighting
    that builds a mask) and update, and its validation step."""
    from drivelab_stf.predictor_train import lightning_module

    predictor = b.module.predictor.requires_grad_(True).train()
    gen = torch.Generator().manual_seed(2)
    v, t_in, t_out = 4, int(predictor.in_steps), int(predictor.out_steps)
    batch = (
        torch.randn(3, v, t_in, 4, generator=gen),
        torch.rand(3, v, generator=gen) < 0.8,
        torch.randn(3, v, t_out, 4, generator=gen),
        torch.rand(3, v, t_out, generator=gen) < 0.8,
    )
    lit = lightning_module(predictor, {**b.predictor["fit"], "loss_nodes": "target"}, 1)
    opt = lit.configure_optimizers()
    opt = opt["optimizer"] if isinstance(opt, dict) else opt
    with meta_default():
        lit.training_step(batch, 0).backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        with torch.no_grad():
            lit.validation_step(batch, 0)


def run(b: Built, monkeypatch: pytest.MonkeyPatch) -> None:
    """The carrier's steps, once per session; a failure is raised again for every component
    it carries."""
    if not b.ran:
        b.ran = True
        try:
            loose = loose_tensors(b.module)
            assert not loose, f"tensor attributes outside the state dict: {loose}"
            with warnings.catch_warnings(), hydra_of(b.cfg):
                warnings.simplefilter("ignore")
                if b.command == "train":
                    imitation_steps(b)
                    agent_steps(b)
                else:
                    rl_steps(b, monkeypatch)
                    if b.carrier.predictor:
                        predictor_steps(b)
        except BaseException as exc:  # noqa: BLE001 - kept for the other cases of this carrier
            b.outcome = exc
    if b.outcome is not None:
        raise AssertionError(
            f"{b.command} {b.carrier}: {type(b.outcome).__name__}: {b.outcome}"
        ) from b.outcome
