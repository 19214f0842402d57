"""Randomised traffic: each scenario's declared widening, resolved and applied per episode.

A scenario declares which of its highway-env config keys may widen and how far
(:attr:`drivelab.sim.spec.ScenarioSpec.randomize`: key -> widest ``(lo, hi)``). Two forms:

* a **range key** (its default is ``[lo, hi]``, which the env samples per episode from its
  own seeded RNG): widening passes a wider ``[lo, hi]`` in the env config; the env still
  draws the value, so the episode stays a function of its seed;
* a **scalar key** (a probability, a count, a time): one value per episode is drawn
  uniformly from the range (integers inclusive, for an integer default) by a generator
  seeded by (scenario, seed) (:func:`episode_rng`), so a collection stays deterministic and
  resumable.

What the user asks for (``+collect.randomize``, :func:`resolve_randomize`): ``declared``
(every key at its declared limits), a fraction ``f`` in (0, 1] (each bound moved ``f`` of
the way from the default to the declared limit; integer keys rounded to the nearest
integer; ``1`` is ``declared``), or a mapping ``{scenario: {key: [lo, hi]}}`` (those keys
over those ranges, inside the declared limits; a number ``v`` means ``[v, v]``).
:func:`randomized_config` turns that into the env config of one episode, for any command
that drives the expert (collection, a DAgger rollout). Evaluation never applies it.
"""

from __future__ import annotations

import difflib
import hashlib
import math
from collections.abc import Iterable, Mapping
from functools import cache
from typing import Any, NamedTuple

import numpy as np
from omegaconf import OmegaConf

from drivelab import registry
from drivelab.errors import DrivelabError, PluginError
from drivelab.sim.suite import FIXED_KEYS, SCENARIOS, default_config

__all__ = [
    "Declared",
    "check_declarations",
    "declarations",
    "describe_declarations",
    "episode_rng",
    "randomized_config",
    "resolve_randomize",
]

#: the ``+collect.randomize`` word for "every key at its declared limits"
DECLARED = "declared"


class Declared(NamedTuple):
    """One declared key: its default, the widest limits, and its form."""

    default: Any  # the default_config() value: [lo, hi] (ranged) or a number
    lo: float
    hi: float
    ranged: bool  # the default is a [lo, hi] range the env samples itself
    integer: bool  # integer values only (a count)

    def describe(self, key: str) -> str:
        return f"{key} within [{_num(self.lo)}, {_num(self.hi)}] (default {_show(self.default)})"


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


def _show(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return f"[{', '.join(_num(v) for v in value)}]"
    return _num(value)


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@cache
def declarations(name: str) -> dict[str, Declared]:
    """Scenario ``name``'s declared keys (:attr:`ScenarioSpec.randomize`), checked against its
    env's ``default_config()`` by :func:`check_declarations` (once per process)."""
    spec = SCENARIOS[name]
    if not spec.randomize:
        return {}
    entry = registry.describe(registry.SCENARIOS, name)
    where = f"Scenario '{name}' (distribution {entry.distribution}, '{entry.value}'): randomize"
    return check_declarations(spec.randomize, default_config(name), where)


def check_declarations(
    declared: Mapping[str, tuple[float, float]], defaults: Mapping[str, Any], where: str
) -> dict[str, Declared]:
    """``declared`` (key -> widest (lo, hi)) against the env's ``defaults``: each key exists
    (and is not fixed by drivelab's contract), its default is a number or a ``[lo, hi]`` pair
    of numbers, the limits contain the default, and an integer default has integer limits. A
    :class:`PluginError` starting with ``where`` (the scenario) otherwise."""
    out: dict[str, Declared] = {}
    for key, (lo, hi) in declared.items():
        if key in FIXED_KEYS or key not in defaults:
            valid = sorted(k for k in defaults if k not in FIXED_KEYS)
            close = difflib.get_close_matches(key, valid, n=3)
            raise PluginError(
                f"{where} declares '{key}', which is not a key of the env's default_config()"
                + (" (it is fixed by drivelab's scenario contract)" if key in FIXED_KEYS else "")
                + "."
                + (f" Did you mean: {', '.join(close)}?" if close else "")
            )
        default = defaults[key]
        ranged = isinstance(default, (list, tuple))
        values = list(default) if ranged else [default]
        if (ranged and len(values) != 2) or not all(_is_number(v) for v in values):
            raise PluginError(
                f"{where}['{key}']: its default {default!r} is neither a number nor a [lo, hi] "
                f"range of numbers, so it cannot be widened."
            )
        integer = all(isinstance(v, int) for v in values)
        if integer and not (float(lo).is_integer() and float(hi).is_integer()):
            raise PluginError(
                f"{where}['{key}']=({lo}, {hi}): the default {_show(default)} is an integer "
                f"count; declare integer limits."
            )
        if not (lo <= min(values) and max(values) <= hi):
            raise PluginError(
                f"{where}['{key}']=({_num(lo)}, {_num(hi)}) does not contain the default "
                f"{_show(default)}: the widest range must include it."
            )
        if integer:
            lo, hi = int(lo), int(hi)
        out[key] = Declared(default, lo, hi, ranged, integer)
    return out


def describe_declarations(name: str) -> str:
    """What scenario ``name`` declares, in words (for error messages and docs)."""
    declared = declarations(name)
    if not declared:
        return f"{name} declares no randomisation (ScenarioSpec.randomize is empty)."
    return f"{name} declares " + ", ".join(d.describe(k) for k, d in declared.items()) + "."


def _round(x: float) -> int:
    return int(math.floor(x + 0.5))


def _toward(name: str, fraction: float) -> dict[str, list]:
    """Every declared key of ``name``, ``fraction`` of the way from its default to its limits."""
    out = {}
    for key, d in declarations(name).items():
        lo0, hi0 = (d.default[0], d.default[1]) if d.ranged else (d.default, d.default)
        lo, hi = lo0 + fraction * (d.lo - lo0), hi0 + fraction * (d.hi - hi0)
        if d.integer:
            out[key] = [_round(lo), _round(hi)]
        else:
            out[key] = [round(float(lo), 6), round(float(hi), 6)]
    return out


def _check_range(name: str, key: str, value: Any, where: str) -> list:
    """A user's ``[lo, hi]`` (or number) for ``name``'s declared ``key``, checked."""
    d = declarations(name)[key]
    pair = list(value) if isinstance(value, (list, tuple)) else [value]
    if len(pair) == 1:
        pair = pair * 2
    if len(pair) != 2 or not all(_is_number(v) for v in pair) or pair[0] > pair[1]:
        raise DrivelabError(
            f"{where}.{name}.{key}={value!r}: give a range [lo, hi] (lo <= hi) or one number. "
            f"{describe_declarations(name)}"
        )
    if d.integer and not all(float(v).is_integer() for v in pair):
        raise DrivelabError(
            f"{where}.{name}.{key}={value!r}: '{key}' is a count; give integers. "
            f"{describe_declarations(name)}"
        )
    if pair[0] < d.lo or pair[1] > d.hi:
        raise DrivelabError(
            f"{where}.{name}.{key}={value!r} is outside the declared limits "
            f"[{_num(d.lo)}, {_num(d.hi)}] (the widest range at which the expert still solves "
            f"{name}). {describe_declarations(name)}"
        )
    return [int(v) for v in pair] if d.integer else [float(v) for v in pair]


def resolve_randomize(
    value: Any, scenarios: Iterable[str], where: str = "collect.randomize"
) -> dict[str, dict[str, list]]:
    """The user's ``randomize`` value as ``{scenario: {key: [lo, hi]}}`` for ``scenarios``
    (those with something to randomise, in their order; keys in declaration order).

    ``value``: None (nothing: ``{}``), ``declared``, a fraction in (0, 1] or a mapping
    ``{scenario: {key: [lo, hi] | number}}`` (module docstring). An unknown word, a bad
    fraction, a scenario not in ``scenarios``, a key the scenario does not declare or a range
    outside the declared limits is a :class:`DrivelabError` naming the declared keys and
    limits, raised before anything runs."""
    names = list(scenarios)
    if OmegaConf.is_config(value):
        value = OmegaConf.to_container(value, resolve=True)
    if value is None:
        return {}
    if isinstance(value, str):
        if value != DECLARED:
            raise DrivelabError(
                f"{where}={value!r} is not a randomisation: give 'declared' (every scenario at "
                f"its declared widest ranges), a fraction in (0, 1] of the way from the "
                f"defaults to them, or a mapping {{scenario: {{key: [lo, hi]}}}}."
            )
        value = 1.0
    if isinstance(value, bool) or not isinstance(value, (int, float, Mapping)):
        raise DrivelabError(
            f"{where}={value!r}: give 'declared', a fraction in (0, 1] or a mapping "
            f"{{scenario: {{key: [lo, hi]}}}} (e.g. +{where}.cut_in.cut_gap=[3,12])."
        )
    if not isinstance(value, Mapping):
        if not (math.isfinite(value) and 0.0 < value <= 1.0):
            raise DrivelabError(
                f"{where}={value!r}: a fraction of the way from the defaults to the declared "
                f"limits must lie in (0, 1] (1 = 'declared'; leave {where} out for the "
                f"default traffic)."
            )
        resolved = {n: _toward(n, float(value)) for n in names}
        return {n: r for n, r in resolved.items() if r}
    out: dict[str, dict[str, list]] = {}
    for name, keys in value.items():
        name = str(name)
        if name not in names:
            close = difflib.get_close_matches(name, names, n=3)
            raise DrivelabError(
                f"{where}.{name}: '{name}' is not a scenario of this run."
                + (f" Did you mean: {', '.join(close)}?" if close else "")
                + f" Its scenarios: {', '.join(names)}."
            )
        if keys is None:
            continue
        declared = declarations(name)
        if not isinstance(keys, Mapping):
            raise DrivelabError(
                f"{where}.{name} must map declared keys to ranges [lo, hi], got {keys!r}. "
                f"{describe_declarations(name)}"
            )
        for key, rng in keys.items():
            key = str(key)
            if key not in declared:
                close = difflib.get_close_matches(key, list(declared), n=3)
                raise DrivelabError(
                    f"{where}.{name}.{key}: {name} does not declare '{key}' for randomisation."
                    + (f" Did you mean: {', '.join(close)}?" if close else "")
                    + f" {describe_declarations(name)}"
                )
            out.setdefault(name, {})[key] = _check_range(name, key, rng, where)
    order = {n: i for i, n in enumerate(names)}
    return {
        n: {k: out[n][k] for k in declarations(n) if k in out[n]}
        for n in sorted(out, key=order.__getitem__)
    }


def episode_rng(name: str, seed: int) -> np.random.Generator:
    """The generator of one episode's scalar draws: seeded by (scenario, seed) alone."""
    digest = hashlib.sha256(f"randomize:{name}:{int(seed)}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def randomized_config(name: str, randomize: Any, seed: int) -> dict[str, Any] | None:
    """The env config overrides of scenario ``name``'s episode ``seed`` under ``randomize``
    (the user's value or :func:`resolve_randomize`'s result; checked either way), for
    ``make_env(name, config=...)``; None when nothing of ``name`` is randomised.

    Range keys get their ``[lo, hi]`` (the env draws from it with its seeded RNG); scalar
    keys one value drawn from theirs by :func:`episode_rng` (declaration order), so the
    same (scenario, seed, randomize) always gives the same config."""
    if OmegaConf.is_config(randomize):
        randomize = OmegaConf.to_container(randomize, resolve=True)
    if isinstance(randomize, Mapping):
        randomize = {name: randomize[name]} if name in randomize else None
    ranges = resolve_randomize(randomize, [name]).get(name)
    if not ranges:
        return None
    declared = declarations(name)
    rng = episode_rng(name, seed)
    out: dict[str, Any] = {}
    for key, (lo, hi) in ranges.items():
        d = declared[key]
        if d.ranged:
            out[key] = [lo, hi]
        elif d.integer:
            out[key] = int(rng.integers(lo, hi + 1))
        else:
            out[key] = float(rng.uniform(lo, hi))
    return out
