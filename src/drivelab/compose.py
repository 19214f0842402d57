"""Composition: turn the YAML ``model`` node into checked plugin instances.

A node names a plugin and its arguments (``{name: cnn, out_dim: 64, ...}``). Arguments
are checked against the plugin's signature, and declared widths against each other and
against the data, before any training starts; every error names the components involved.
"""

from __future__ import annotations

import difflib
import inspect
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from drivelab import registry
from drivelab.contracts import DECLARED_WIDTHS, KIND_TO_BASE, DataSpec
from drivelab.errors import CompositionError, DrivelabError
from drivelab.runs import to_plain
from drivelab.schema import BEV_CHANNELS, PAST_STATES

#: accepted arguments listed in full up to this many (a ``where`` node lists the closest)
_LISTED = 15


def node_dict(node: Any) -> dict[str, Any]:
    """A plugin or model node (DictConfig or Mapping) as a plain dict (resolved), so plugins
    never see OmegaConf types; anything but a mapping is a CompositionError."""
    node = to_plain(node)
    if not isinstance(node, Mapping):
        raise CompositionError(
            f"Expected a mapping like {{name: <plugin>, ...arguments}}, got {type(node).__name__}: "
            f"{node!r}."
        )
    return dict(node)


def _named(sig: inspect.Signature) -> dict[str, inspect.Parameter]:
    return {
        p.name: p
        for p in sig.parameters.values()
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self"
    }


def _accepts_var_kw(sig: inspect.Signature) -> bool:
    return any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values())


def accepted_parameters(factory: Any) -> tuple[dict[str, inspect.Parameter], bool]:
    """The named constructor arguments of ``factory`` and whether it takes any others.

    A class whose ``__init__`` passes ``**kwargs`` on to its base classes accepts the bases'
    named arguments too: they are collected up the MRO until an ``__init__`` without
    ``**kwargs`` (so a plugin can extend a base plugin's signature without repeating it and
    still get "unknown argument, did you mean" errors). Raises TypeError/ValueError for
    factories without a signature.
    """
    sig = inspect.signature(factory)
    params, var_kw = _named(sig), _accepts_var_kw(sig)
    if var_kw and inspect.isclass(factory):
        for base in factory.__mro__[1:]:
            init = base.__dict__.get("__init__")
            if init is None:
                continue
            if base.__module__.startswith(("torch.", "builtins")):
                break  # nn.Module(*args, **kwargs) and object: the plugin's own chain ends
            base_sig = inspect.signature(init)
            params = {**_named(base_sig), **params}
            var_kw = _accepts_var_kw(base_sig)
            if not var_kw:
                break
    return params, var_kw


def check_arguments(
    kind: str, name: str, factory: Any, kwargs: Mapping[str, Any], where: str | None = None
) -> None:
    """Unknown or missing constructor arguments -> one error naming plugin and argument.

    ``where``: the config node, for a node that is not a model component (``trainer``,
    ``callbacks.checkpoint``: :mod:`drivelab.config.checks`); its listing of accepted arguments is
    cut to the closest ones when the callable takes many (``lightning.Trainer``).
    """
    try:
        params, accepts_var_kw = accepted_parameters(factory)
    except (TypeError, ValueError):  # builtins without a signature: let the call decide
        return
    problems = []
    if not accepts_var_kw:
        for arg in kwargs:
            if arg not in params:
                close = difflib.get_close_matches(arg, list(params), n=1, cutoff=0.6)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                problems.append(f"unknown argument '{arg}'{hint}")
    for pname, p in params.items():
        if p.default is inspect.Parameter.empty and pname not in kwargs:
            problems.append(f"missing required argument '{pname}'")
    if problems:
        shown = list(params)
        if where is not None and len(shown) > _LISTED:
            near = [
                m
                for arg in kwargs
                if arg not in params
                for m in difflib.get_close_matches(arg, list(params), n=5, cutoff=0.4)
            ]
            shown = list(dict.fromkeys(near or shown[:_LISTED])) + [
                f"... ({len(params)} in all: help({name}))"
            ]
        accepted = ", ".join(
            n
            if n not in params or params[n].default is inspect.Parameter.empty
            else f"{n}={params[n].default!r}"
            for n in shown
        )
        node = where or f"model.{kind if kind != 'loss' else 'losses'}"
        raise CompositionError(
            f"{kind} '{name}': {'; '.join(problems)}. It accepts: {accepted or '(nothing)'}. "
            f"Fix {node} in your YAML or override it on the command line."
        )


def build_component(kind: str, node: Any) -> nn.Module:
    """Instantiate one plugin of ``kind`` (encoder, temporal, planner, loss) from its node."""
    kwargs = node_dict(node)
    name = kwargs.pop("name", None)
    if not name:
        raise CompositionError(
            f"model.{kind} has no 'name': say which plugin to use, e.g. {kind}: {{name: ...}}; "
            f"`python -m drivelab.plugins` lists the names."
        )
    factory = registry.get(registry.KIND_TO_GROUP[kind], name)
    check_arguments(kind, name, factory, kwargs)
    try:
        obj = factory(**kwargs)
    except DrivelabError:
        raise
    except Exception as exc:  # noqa: BLE001 - any constructor failure names plugin and args
        detail = str(exc) or "(no message)"
        raise CompositionError(
            f"{kind} '{name}' rejected its arguments {kwargs}: {type(exc).__name__}: {detail}. "
            f"Fix model.{kind if kind != 'loss' else 'losses'} in your YAML or on the command "
            f"line."
        ) from exc
    base = KIND_TO_BASE[kind]
    if not isinstance(obj, base):
        raise CompositionError(
            f"{kind} '{name}' built a {type(obj).__name__}, which is not a "
            f"drivelab.contracts.{base.__name__}; plugins of this group must subclass it."
        )
    missing = [w for w in DECLARED_WIDTHS[kind] if not isinstance(getattr(obj, w, None), int)]
    if missing:
        raise CompositionError(
            f"{kind} '{name}' does not declare its width(s) {', '.join(missing)} as int "
            f"attributes; drivelab needs them to check the model before training."
        )
    obj.plugin_name = name  # type: ignore[attr-defined]
    return obj


@dataclass(frozen=True)
class _Port:
    owner: str  # "data" or "encoder 'cnn'"
    attr: str
    value: int

    def __str__(self) -> str:
        return f"{self.owner} {self.attr}={self.value}"


def _label(kind: str, module: nn.Module) -> str:
    return f"{kind} '{getattr(module, 'plugin_name', type(module).__name__)}'"


def check_widths(spec: DataSpec, encoder: nn.Module, temporal: nn.Module, planner: nn.Module):
    """Every declared width against its neighbour's; one error listing each mismatch."""
    enc, tmp, pln = (
        _label("encoder", encoder),
        _label("temporal", temporal),
        _label("planner", planner),
    )

    def port(owner: str, obj: Any, attr: str) -> _Port:
        return _Port(owner, attr, int(getattr(obj, attr)))

    links = [
        (_Port("data", "image_channels", spec.image_channels), port(enc, encoder, "in_channels")),
        (_Port("data", "ego_dim", spec.ego_dim), port(enc, encoder, "ego_dim")),
        (port(enc, encoder, "out_dim"), port(tmp, temporal, "in_dim")),
        (port(tmp, temporal, "out_dim"), port(pln, planner, "in_dim")),
        (_Port("data", "goal_dim", spec.goal_dim), port(pln, planner, "goal_dim")),
        (_Port("data", "ego_dim", spec.ego_dim), port(pln, planner, "ego_dim")),
        (_Port("data", "horizon", spec.horizon), port(pln, planner, "horizon")),
    ]
    bad = [f"{a} but {b}" for a, b in links if a.value != b.value]
    if bad:
        raise CompositionError(
            "Width mismatch: "
            + "; ".join(bad)
            + ". The output width of each component must equal the input width of the next "
            "(and the data's): change one side in the YAML."
        )


#: the BEV raster of the example chunk batch (drivelab.sim.bev's default 64 x 64)
EXAMPLE_BEV_SIZE = (64, 64)


def example_chunk_batch(spec: DataSpec, chunks: int = 2, length: int = 3) -> dict[str, Any]:
    """A zero chunk batch (:data:`drivelab.schema.CHUNK_FIELDS`) of the data's shapes:
    ``chunks`` chunks of ``length`` frames from an episode start, one window at each chunk's
    last frame, for dry runs of recurrent models (BEV included, as ``data.source.bev``)."""
    c, n, h, w = chunks, length, *spec.image_size
    steps = torch.arange(n).repeat(c, 1) * spec.stride
    chunk = {
        "image": torch.zeros(c, n, spec.image_channels, h, w, dtype=torch.uint8),
        "ego": torch.zeros(c, n, spec.ego_dim),
        "goal": torch.zeros(c, n, spec.goal_dim),
        "action": torch.zeros(c, n, 2),
        "action_interval": torch.zeros(c, n, 2),
        "pose": torch.zeros(c, n, 3),
        "perturbed": torch.zeros(c, n, dtype=torch.bool),
        "step": steps,
        "mask": torch.ones(c, n, dtype=torch.bool),
        "first": steps == 0,
        "episode": torch.arange(c),
        "bev": torch.zeros(c, n, len(BEV_CHANNELS), *EXAMPLE_BEV_SIZE, dtype=torch.uint8),
    }
    k = spec.history
    window = torch.arange(c) * n + (n - 1)
    lag = torch.arange(k, 0, -1)  # oldest first
    history_mask = (lag <= n - 1).repeat(c, 1)
    history_index = torch.where(history_mask, window[:, None] - lag[None, :], 0)
    return {
        "chunk": chunk,
        "window_index": window,
        "history_index": history_index,
        "history_mask": history_mask,
        "ego": torch.zeros(c, spec.ego_dim),
        "goal": torch.zeros(c, spec.goal_dim),
        "action": torch.zeros(c, 2),
        "waypoints": torch.zeros(c, spec.horizon, 2),
        "waypoint_mask": torch.ones(c, spec.horizon, dtype=torch.bool),
        "ego_past": torch.zeros(c, PAST_STATES, 3),
        "ego_past_mask": torch.ones(c, PAST_STATES, dtype=torch.bool),
    }


def _describe(batch: Mapping[str, Any]) -> str:
    parts = []
    for k, v in batch.items():
        if isinstance(v, Mapping):
            parts.append(f"{k} {{{_describe(v)}}}")
        else:
            parts.append(f"{k} {list(v.shape)}")
    return ", ".join(parts)


def dry_run(model: nn.Module, spec: DataSpec, losses: nn.Module | None = None) -> None:
    """One forward (and loss) on a zero batch: shapes that contradict the declared widths fail.

    ``model``: a :class:`drivelab.model.DrivingModel` (its ``planner`` is read); not imported
    here, since drivelab.model builds on this module. A recurrent temporal module gets a chunk
    batch (:func:`example_chunk_batch`), every other model a window batch.
    """
    recurrent = bool(getattr(getattr(model, "temporal", None), "recurrent", False))
    batch = example_chunk_batch(spec) if recurrent else spec.example_batch(2)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            outputs = model(batch)
    except Exception as exc:
        raise CompositionError(
            f"The composed model fails on a zero batch of the data's shapes "
            f"({_describe(batch)}): "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    finally:
        model.train(was_training)
    wp = outputs.get("waypoints")
    if model.planner.produces == "waypoints" and (
        wp is None or tuple(wp.shape) != (2, spec.horizon, 2)
    ):
        got = None if wp is None else list(wp.shape)
        raise CompositionError(
            f"{_label('planner', model.planner)} returned waypoints of shape {got}; the contract "
            f"is [B, H={spec.horizon}, 2]."
        )
    if losses is not None:
        try:
            with torch.no_grad():
                losses(batch, outputs)
        except CompositionError:
            raise
        except Exception as exc:
            raise CompositionError(
                f"The losses ({', '.join(getattr(losses, 'names', []))}) fail on the model's "
                f"outputs for a zero batch: {type(exc).__name__}: {exc}"
            ) from exc
