"""The scenario suite standing in for Bench2Drive's five abilities (TEX-Drive Table 2).

Every scenario is a ``drivelab.scenarios`` entry point (:mod:`drivelab.registry`) that
resolves to a :class:`~drivelab.sim.spec.ScenarioSpec`: the built-in nine and STF-SAC's
settings register through it like any pip-installed plugin's. :data:`SCENARIOS` maps their
names to specs, in the suite's order (:attr:`ScenarioSpec.order`, then name); names come
from metadata, a spec is loaded when looked up, an env class only when the env is made.
Each scenario is also the gymnasium env id of its spec (:func:`register_envs`, also
exposed through the ``gymnasium.envs`` entry point). :func:`suite_names` is the default
suite (``suite=True``); the others are valid by name everywhere.
"""

from __future__ import annotations

import copy
import difflib
import importlib
import os
import tempfile
from collections.abc import Iterator, Mapping
from functools import cache
from typing import Any

import gymnasium as gym
import numpy as np
from omegaconf import OmegaConf

from drivelab import registry
from drivelab.errors import DrivelabError, PluginError
from drivelab.sim.base import ABILITIES, BASE_CONFIG
from drivelab.sim.spec import ScenarioSpec

__all__ = ["SCENARIOS", "ScenarioSpec", "by_ability", "make_env", "register_envs", "suite_names"]


@cache
def _load(entry: registry.PluginEntry) -> ScenarioSpec:
    """The spec behind one entry point, checked: a ScenarioSpec whose expert is installed."""
    spec = entry.load()
    where = f"Scenario '{entry.name}' (distribution {entry.distribution}, '{entry.value}')"
    if not isinstance(spec, ScenarioSpec):
        raise PluginError(
            f"{where} is a {type(spec).__name__}, not a drivelab.sim.spec.ScenarioSpec: a "
            f"drivelab.scenarios entry point names a ScenarioSpec(env_id, entry_point, "
            f"ability, expert, suite, order, randomize)."
        )
    experts = registry.available(registry.EXPERTS)
    if spec.expert not in experts:
        close = difflib.get_close_matches(spec.expert, experts, n=3)
        raise PluginError(
            f"{where} is driven by expert '{spec.expert}', which no installed distribution "
            f"offers in drivelab.experts."
            + (f" Did you mean: {', '.join(close)}?" if close else "")
            + f" Installed experts: {', '.join(experts) or 'none'}."
        )
    return spec


class _Scenarios(Mapping[str, ScenarioSpec]):
    """name -> :class:`ScenarioSpec` of every installed ``drivelab.scenarios`` entry point.

    Membership and ``len`` read metadata only; ``SCENARIOS[name]`` imports the module
    holding that spec (not its env); iteration loads every spec, for their order. An
    unknown name raises the registry's :class:`~drivelab.errors.UnknownPluginError` (close
    matches, every scenario listed)."""

    def __getitem__(self, name: str) -> ScenarioSpec:
        return _load(registry.describe(registry.SCENARIOS, name))

    def __iter__(self) -> Iterator[str]:
        names = registry.available(registry.SCENARIOS)
        return iter(sorted(names, key=lambda name: (self[name].order, name)))

    def __len__(self) -> int:
        return len(registry.available(registry.SCENARIOS))

    def __contains__(self, name: object) -> bool:
        return name in registry.available(registry.SCENARIOS)

    def __repr__(self) -> str:
        return f"SCENARIOS({', '.join(self)})"


#: every installed scenario (``drivelab.scenarios``), by name, in the suite's order
SCENARIOS: Mapping[str, ScenarioSpec] = _Scenarios()


def suite_names() -> list[str]:
    """The default suite's scenario names (``suite=True``), in :data:`SCENARIOS` order: what
    "the whole suite" means (``eval.scenarios: null``, ``collect``'s default, the ability
    tables). Every name in :data:`SCENARIOS` is valid wherever a scenario is named."""
    return [name for name, spec in SCENARIOS.items() if spec.suite]


def register_envs() -> None:
    """Register every scenario with gymnasium (idempotent) under its spec's ``env_id``."""
    for name, spec in SCENARIOS.items():
        known = gym.registry.get(spec.env_id)
        if known is None:
            gym.register(id=spec.env_id, entry_point=spec.entry_point)
        elif known.entry_point != spec.entry_point:
            raise DrivelabError(
                f"Scenario '{name}' registers gymnasium id {spec.env_id} for "
                f"{spec.entry_point}, but that id already runs {known.entry_point}: give the "
                f"scenario an env_id of its own."
            )


def by_ability() -> dict[str, list[str]]:
    """ability -> the default suite's scenario names, in ABILITIES order."""
    specs = [(n, s) for n, s in SCENARIOS.items() if s.suite]
    return {a: [n for n, s in specs if s.ability == a] for a in ABILITIES}


def make_env(name: str, config: dict | None = None, render: bool = True):
    """``gym.make`` one scenario by short name (rgb rendering on for the recorder)."""
    spec = SCENARIOS[name]  # an unknown name: the registry's error, with close matches
    register_envs()
    _quiet_sdl()
    kwargs = {"render_mode": "rgb_array"} if render else {}
    if config:
        kwargs["config"] = copy.deepcopy(dict(config))  # envs never share mutable values
    return gym.make(spec.env_id, **kwargs)


#: highway-env config keys drivelab's scenario contract fixes (:data:`drivelab.sim.base.
#: BASE_CONFIG`: 10 Hz ContinuousAction, the offscreen camera the recorder and the model
#: see, off-road handling the metrics rely on); ``eval.env_overrides`` cannot change them
FIXED_KEYS = frozenset(BASE_CONFIG)


def default_config(name: str) -> dict[str, Any]:
    """The scenario's highway-env ``default_config()`` (a fresh dict; no env is built)."""
    module, _, cls = SCENARIOS[name].entry_point.partition(":")
    return getattr(importlib.import_module(module), cls).default_config()


def _same_form(default: Any, value: Any) -> bool:
    """``value`` has the form of ``default``: a number for a number, a bool for a bool, a
    string for a string, a list of as many such items for a list; anything where the
    default is None (a "choose by seed" or "off" default). What the scenario then makes of
    the value is :func:`probe_env_overrides`' check."""
    if default is None:
        return True
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, (int, float)):
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, (list, tuple)):
        return (
            isinstance(value, (list, tuple))
            and len(value) == len(default)
            and all(_same_form(d, v) for d, v in zip(default, value, strict=True))
        )
    return isinstance(value, type(default))


def _form(default: Any) -> str:
    if isinstance(default, (list, tuple)):
        return f"a list of {len(default)} like it"
    return {bool: "true or false", int: "a number", float: "a number", str: "a string"}.get(
        type(default), f"a {type(default).__name__}"
    )


def check_env_overrides(
    overrides: Mapping[str, Any] | None, where: str = "eval.env_overrides"
) -> dict[str, dict[str, Any]]:
    """Validate per-scenario highway-env config overrides ``{scenario: {key: value}}``.

    Scenario names must be in :data:`SCENARIOS`, keys in that scenario's
    ``default_config()`` (not :data:`FIXED_KEYS`), values of the default's form. Returns a
    plain ``{scenario: {key: value}}`` without empty entries; a :class:`DrivelabError`
    naming the scenario, its valid keys and the closest matches otherwise.
    """
    if overrides is None:
        return {}
    if OmegaConf.is_config(overrides):
        overrides = OmegaConf.to_container(overrides, resolve=True)  # type: ignore[assignment]
    if not isinstance(overrides, Mapping):
        raise DrivelabError(
            f"{where} must map scenario names to highway-env config keys "
            f"(e.g. {where}.cut_in.cut_gap=[2.0,6.0]), got {overrides!r}."
        )
    out: dict[str, dict[str, Any]] = {}
    for name, keys in overrides.items():
        name = str(name)
        if name not in SCENARIOS:
            close = difflib.get_close_matches(name, list(SCENARIOS), n=3)
            raise DrivelabError(
                f"{where}.{name}: '{name}' is not a scenario of the suite."
                + (f" Did you mean: {', '.join(close)}?" if close else "")
                + f" Scenarios: {', '.join(SCENARIOS)}."
            )
        defaults = default_config(name)
        valid = sorted(k for k in defaults if k not in FIXED_KEYS)
        listing = f"Valid keys of {name} (its default_config()): {', '.join(valid)}."
        if keys is None:
            continue
        if not isinstance(keys, Mapping):
            raise DrivelabError(
                f"{where}.{name} must map config keys to values "
                f"(e.g. {where}.{name}.{valid[0]}=...), got {keys!r}. {listing}"
            )
        for key, value in keys.items():
            key = str(key)
            if key in FIXED_KEYS:
                raise DrivelabError(
                    f"{where}.{name}.{key}: '{key}' is fixed by drivelab's scenario contract "
                    f"(drivelab.sim.base.BASE_CONFIG: 10 Hz ContinuousAction, the rendered "
                    f"camera the model sees) and cannot be overridden for {name}. {listing}"
                )
            if key not in defaults:
                close = difflib.get_close_matches(key, valid, n=3)
                raise DrivelabError(
                    f"{where}.{name}.{key}: scenario {name} has no config key '{key}'."
                    + (f" Did you mean: {', '.join(close)}?" if close else "")
                    + f" {listing}"
                )
            if not _same_form(defaults[key], value):
                raise DrivelabError(
                    f"{where}.{name}.{key}={value!r}: {name}'s default for '{key}' is "
                    f"{defaults[key]!r}; give {_form(defaults[key])}."
                )
            out.setdefault(name, {})[key] = copy.deepcopy(value)
    return out


def probe_env_overrides(
    overrides: Mapping[str, Mapping[str, Any]], seed: int, where: str = "eval.env_overrides"
) -> None:
    """Build, reset (``seed``) and step once each overridden scenario, so that a value the
    scenario cannot use (a choice it does not know, a fractional count) is a
    :class:`DrivelabError` naming it before any episode runs, not a crash in a worker."""
    for name, keys in overrides.items():
        if not keys:
            continue
        env = None
        try:
            env = make_env(name, config=keys, render=False)
            env.reset(seed=int(seed))
            env.step(np.zeros(env.action_space.shape, np.float32))
        except Exception as exc:  # noqa: BLE001 - any failure is the override's
            given = ", ".join(f"{where}.{name}.{k}={v!r}" for k, v in keys.items())
            raise DrivelabError(
                f"{name} does not start with {given}: {type(exc).__name__}: {exc}. Its "
                f"defaults: {', '.join(f'{k}={default_config(name)[k]!r}' for k in keys)}."
            ) from exc
        finally:
            if env is not None:
                env.close()


def _quiet_sdl() -> None:
    """Give SDL a private runtime dir (headless machines have none; SDL prints an error)."""
    if not os.environ.get("XDG_RUNTIME_DIR"):
        path = os.path.join(tempfile.gettempdir(), f"drivelab-xdg-{os.getuid()}")
        os.makedirs(path, mode=0o700, exist_ok=True)
        os.environ["XDG_RUNTIME_DIR"] = path
